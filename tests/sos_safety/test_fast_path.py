"""The compiled planar fast path against the numpy reference paths, on random inputs.

* the compiled independent checks (:func:`sos_safety.certify.certify_twists` with
  ``backend="numba"``, :func:`sos_safety.certify.start_margins`) against the numpy ones;
* :meth:`SafeTwistController.solve` (one compiled call, :func:`sos_safety.controller._solve_one_kernel`)
  against the numpy path (``_solve_from(..., fast=False)``: ``certify``, ``ScrewBranches.solve``,
  ``certify_screw_motion``), every field and extra;
* :meth:`SafeTwistController.solve_batch_arrays` against its ``backend="numpy"`` path;
* the kernel's own check rejects a command that the solver's (tampered) tables let through: the
  check does not use the solver's tables.

Equalities to 1e-12 (margins, costs of order 1) and exact statuses, faces and branches: both sides
compute the same formulas, in another order of floating-point operations.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sos_safety import ControllerConfig, Polytope, Pose2D, SafeTwistController, certify
from sos_safety.branches import _T_MARGIN
from sos_safety.certificates import support_evaluator
from sos_safety.certify import certify_twists, planar_slacks, start_margins
from sos_safety.scenarios import named_shapes

from .test_batch import CONFIGS, SHAPES, controller, random_batch, shape

TOL = 1e-12


def close(a, b, tol=TOL):
    return (math.isinf(a) and a == b) or abs(a - b) <= tol * max(1.0, abs(b))


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(SHAPES), st.sampled_from([None, 1, 3]), st.integers(1, 30))
def test_compiled_twist_checks_equal_the_numpy_ones(seed, name, substeps, n):
    robot = shape(name)
    rng = np.random.default_rng(seed)
    _, regions = random_batch(robot, rng, n)
    A, b = SafeTwistController.stack_regions(regions)
    twists = rng.normal(size=(n, 3)) * [0.4, 0.4, 1.0]
    twists[rng.random(n) < 0.3, 2] = 0.0  # translations
    twists[rng.random(n) < 0.1, 2] = 1e-12  # below the series threshold of se2_exp
    margin, face = certify_twists(robot, A, b, twists, 0.1, substeps)
    margin_ref, face_ref = certify_twists(robot, A, b, twists, 0.1, substeps, backend="numpy")
    assert margin.shape == margin_ref.shape == (n,) and face.dtype == face_ref.dtype
    np.testing.assert_allclose(margin, margin_ref, rtol=0, atol=TOL)
    np.testing.assert_array_equal(face, face_ref)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(SHAPES), st.integers(1, 30))
def test_compiled_start_certificates_equal_the_numpy_ones(seed, name, n):
    robot = shape(name)
    _, regions = random_batch(robot, np.random.default_rng(seed), n)
    A, b = SafeTwistController.stack_regions(regions)
    margin, face = start_margins(robot, A, b)
    slack = planar_slacks(robot, A, b, np.broadcast_to(np.eye(2), (n, 1, 2, 2)), np.zeros((n, 1, 2)))[:, 0]
    np.testing.assert_allclose(margin, slack.min(axis=1), rtol=0, atol=TOL)
    np.testing.assert_array_equal(face, slack.argmin(axis=1))
    for k, region in enumerate(regions):  # and certify itself, on the unpadded region
        c = certify(robot, region)
        assert abs(c.margin - margin[k]) <= TOL and c.face == face[k]


def assert_same(a, b):
    """Every field of two Solutions, to TOL (solve_time aside)."""
    assert a.status == b.status and a.certified == b.certified and a.method == b.method
    assert a.w == b.w and isinstance(a.w, int)
    assert a.twist.shape == (3,) and a.v_hat.shape == (2,) and isinstance(a.pose, Pose2D)
    np.testing.assert_allclose(a.twist, b.twist, rtol=0, atol=TOL)
    np.testing.assert_allclose(a.v_hat, b.v_hat, rtol=0, atol=TOL)
    np.testing.assert_allclose(a.pose.as_array(), b.pose.as_array(), rtol=0, atol=TOL)
    assert close(a.cost, b.cost) and close(a.margin, b.margin)
    assert isinstance(a.cost, float) and isinstance(a.margin, float) and isinstance(a.certified, bool)
    assert a.extras.keys() == b.extras.keys()
    for key, value in b.extras.items():
        if key == "branch_costs":
            assert list(value) == list(a.extras[key])
            assert all(close(a.extras[key][w], c) for w, c in value.items())
        else:
            assert close(a.extras[key], value)
    assert a.solve_time > 0


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(SHAPES), st.sampled_from(sorted(CONFIGS)), st.integers(1, 20))
def test_compiled_solve_equals_the_numpy_path(seed, name, config, n):
    ctrl = controller(name, config)
    refs, regions = random_batch(ctrl.robot, np.random.default_rng(seed), n)
    for ref, region in zip(refs, regions, strict=True):
        fast = ctrl.solve(ref, region)
        slow = ctrl._solve_from(ref, region, certify(ctrl.robot, region), time.perf_counter(), fast=False)
        assert_same(fast, slow)
        # the filter's entry, with the start certificate given
        start = certify(ctrl.robot, region)
        assert_same(ctrl._solve_from(ref, region, start, time.perf_counter()), slow)


def test_the_fast_path_covers_every_outcome_and_the_robots_it_should():
    ctrl = controller("rectangle", "slow")
    assert ctrl._fast is not None
    assert controller("superellipse", "paper")._fast is None  # no exact support table: numpy path
    assert SafeTwistController(shape("ellipse"), ControllerConfig(method="moment"))._fast is None
    refs, regions = random_batch(ctrl.robot, np.random.default_rng(11), 60)
    statuses = {ctrl.solve(r, g).status for r, g in zip(refs, regions, strict=True)}
    assert statuses == {"optimal", "stopped", "unsafe_start"}


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(SHAPES), st.sampled_from(sorted(CONFIGS)), st.integers(1, 40))
def test_compiled_solve_batch_arrays_equals_the_numpy_path(seed, name, config, n):
    ctrl = controller(name, config)
    refs, regions = random_batch(ctrl.robot, np.random.default_rng(seed), n)
    R = np.array([r.as_array() for r in refs])
    A, b = ctrl.stack_regions(regions)
    a = ctrl.solve_batch_arrays(R, A, b)
    ref = ctrl.solve_batch_arrays(R, A, b, backend="numpy")
    np.testing.assert_array_equal(a.status, ref.status)
    assert a.status.dtype == ref.status.dtype and a.w.dtype == ref.w.dtype
    np.testing.assert_array_equal(a.certified, ref.certified)
    np.testing.assert_array_equal(a.w, ref.w)
    for field in ("twist", "v_hat", "cost", "margin"):
        x, y = getattr(a, field), getattr(ref, field)
        assert x.shape == y.shape and x.flags.c_contiguous
        np.testing.assert_allclose(x, y, rtol=0, atol=TOL)


def test_unknown_backend_raises():
    ctrl = controller("triangle", "paper")
    A, b = ctrl.stack_regions(random_batch(ctrl.robot, np.random.default_rng(0), 2)[1])
    with pytest.raises(ValueError, match="backend"):
        ctrl.solve_batch_arrays(np.zeros((2, 3)), A, b, backend="c")
    with pytest.raises(ValueError, match="backend"):
        certify_twists(ctrl.robot, A, b, np.zeros((2, 3)), 0.1, backend="c")


@pytest.mark.parametrize("name", sorted(named_shapes()))
def test_the_kernels_check_rejects_what_tampered_solver_tables_let_through(name):
    """Loosen every face of the solver's rows by 5 cm (its step margins): its commands now leave
    the region, and the kernel's check, which reads only the robot's geometry and the SE(2)
    exponential, rejects them (stop, ``rejected_margin``) as the numpy path's check would."""
    ctrl = SafeTwistController(named_shapes()[name])
    T, C, F = ctrl._fast
    tampered = T.copy()
    o = int(T[_T_MARGIN])
    tampered[o : o + int(T[1])] -= 0.05
    tampered.setflags(write=False)
    ctrl._fast = (tampered, C, F)
    robot = ctrl.robot
    # a corridor with 1 cm of clearance ahead, the reference far ahead: the loosened program
    # drives through the face
    A = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    region = Polytope(A, support_evaluator(robot)(A) + np.array([0.01, 1.0, 1.0, 1.0]))
    sol = ctrl.solve(Pose2D(1.0, 0.0, 0.0), region)
    assert sol.status == "stopped" and sol.certified and np.all(sol.twist == 0)
    assert sol.extras["rejected_margin"] < 0
    assert abs(sol.margin - certify(robot, region).margin) <= TOL


def test_non_contiguous_regions_take_the_same_result():
    """A region whose arrays the kernel's signature does not take (a trusted region built on
    strided views) is copied, not refused."""
    ctrl = controller("hexagon", "paper")
    refs, regions = random_batch(ctrl.robot, np.random.default_rng(3), 5)
    for ref, region in zip(refs, regions, strict=True):
        A2 = np.repeat(region.A, 2, axis=0)[::2]  # strided view, same values
        b2 = np.repeat(region.b, 2)[::2]
        assert not A2.flags.c_contiguous
        odd = Polytope._trusted(A2, b2)
        assert_same(ctrl.solve(ref, odd), ctrl.solve(ref, region))


def test_stale_numba_caches_of_a_caller_are_dropped(tmp_path):
    """numba keys a kernel's disk cache on its own file: the caches of a file whose kernels
    compile in another's are dropped when that other file is newer, and kept otherwise."""
    import os

    from sos_safety.qp2d import drop_stale_caches

    (tmp_path / "caller.py").write_text("")
    (tmp_path / "callee.py").write_text("")
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    names = ("caller.kernel-10.py311.nbi", "caller.kernel-10.py311.1.nbc", "other.k-1.py311.nbi")
    files = [cache / name for name in names]
    for f in files:
        f.write_text("")
        os.utime(f, (1000.0, 1000.0))
    os.utime(tmp_path / "callee.py", (500.0, 500.0))
    assert drop_stale_caches(str(tmp_path / "caller.py"), "callee.py") == 0  # the callee is older
    assert all(f.exists() for f in files)
    os.utime(tmp_path / "callee.py", (2000.0, 2000.0))  # the callee was edited after they were cached
    assert drop_stale_caches(str(tmp_path / "caller.py"), "callee.py") == 2
    assert not files[0].exists() and not files[1].exists() and files[2].exists()  # another file's: kept
    assert drop_stale_caches(str(tmp_path / "caller.py"), "missing.py") == 0  # unreadable: nothing done
