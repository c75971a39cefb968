"""The batched planar paths against the single ones and against independent truths.

* :meth:`SafeTwistController.solve_batch` equals :meth:`~SafeTwistController.solve` on every
  scenario of random batches with mixed face counts, unsafe starts and infeasible branches (the
  single solve is checked against cvxpy's exact optimum in ``test_controller.py``), and every
  command it certifies keeps the robot inside by brute-force containment (``truth.contained``).
* :func:`sos_safety.certify.certify_twists` equals :func:`sos_safety.certify_twist` (its margin is
  also compared with a brute-force sweep of the motion) and is unchanged by padding a region.
* :meth:`ActionCertifier.certify_batch` equals the single filter call.
* :class:`~sos_safety.wrappers.VectorSafetyFilter` on ``gym.make_vec("SOSNav/LTurn-v0", 3)``
  equals three :class:`SafetyFilter` envs in a ``SyncVectorEnv`` (same seeds, same actions),
  through autoresets.

Equalities are asked to 1e-9: the batched code computes the same formulas on stacked arrays, so
the only differences are the order of floating-point sums (a few ulps of quantities of order 1;
measured: 2e-15).
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import envs  # noqa: F401  (registers the ids)
from sos_safety import (
    ActionCertifier,
    ConfigError,
    ControllerConfig,
    InputError,
    Polytope,
    Pose2D,
    SafeTwistController,
    SafetyFilter,
    certify,
    certify_twist,
)
from sos_safety import controller as controller_module
from sos_safety.certificates import support_evaluator
from sos_safety.certify import certify_twists
from sos_safety.scenarios import named_shapes, random_region, superellipse
from sos_safety.wrappers import VectorSafetyFilter

from .test_wrappers import FILTER_KEYS, RoomEnv
from .truth import contained, rot

EQ = 1e-9
CONFIGS = {
    "paper": ControllerConfig(),
    "sweep": ControllerConfig(certify_sweep=True, sweep_substeps=3, margin=0.01, Q_R=np.eye(4)),
    "slow": ControllerConfig(dt=0.2, omega_max=1.5, v_max=0.3, margin=0.02),
}
SHAPES = [*named_shapes(), "superellipse"]
_SHAPES: dict = {}


def shape(name):
    if name not in _SHAPES:
        _SHAPES[name] = superellipse() if name == "superellipse" else named_shapes()[name]
    return _SHAPES[name]


_CONTROLLERS: dict = {}


def controller(name, config):
    key = (name, config)
    if key not in _CONTROLLERS:
        _CONTROLLERS[key] = SafeTwistController(shape(name), CONFIGS[config])
    return _CONTROLLERS[key]


def random_batch(robot, rng, n):
    """Regions of 3-16 faces (some tight, some cutting into the robot: unsafe starts), references
    within 1.5 m and +-1 rad."""
    regions, refs = [], []
    support = support_evaluator(robot)
    for _ in range(n):
        region = random_region(robot, rng, n_faces=int(rng.integers(3, 17)), tight=bool(rng.random() < 0.4))
        if rng.random() < 0.15:  # one face 1 cm into the robot
            b = region.b.copy()
            b[0] = float(support(region.A[:1])[0]) - 0.01
            region = Polytope(region.A, b)
        regions.append(region)
        r, phi = 1.5 * math.sqrt(rng.random()), rng.uniform(-math.pi, math.pi)
        refs.append(Pose2D(r * math.cos(phi), r * math.sin(phi), rng.uniform(-1, 1)))
    return refs, regions


def assert_same_solution(a, b):
    assert a.status == b.status and a.certified == b.certified and a.method == b.method
    assert a.w == b.w
    np.testing.assert_allclose(a.twist, b.twist, rtol=0, atol=EQ)
    np.testing.assert_allclose(a.v_hat, b.v_hat, rtol=0, atol=EQ)
    np.testing.assert_allclose(a.pose.as_array(), b.pose.as_array(), rtol=0, atol=EQ)
    assert abs(a.cost - b.cost) <= EQ * max(1.0, abs(b.cost))
    assert abs(a.margin - b.margin) <= EQ
    assert a.extras.keys() == b.extras.keys()
    for key, value in b.extras.items():
        if key == "branch_costs":
            assert value.keys() == a.extras[key].keys()
            for w, c in value.items():
                d = a.extras[key][w]
                assert (math.isinf(c) and d == c) or abs(d - c) <= EQ * max(1.0, abs(c))
        else:
            assert abs(a.extras[key] - value) <= EQ


@settings(max_examples=40, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.sampled_from(SHAPES),
    st.sampled_from(sorted(CONFIGS)),
    st.integers(1, 40),  # from 16 scenarios on, the 2-D QP batch drops far faces and may split
)
def test_solve_batch_equals_single_solves(seed, name, config, n):
    ctrl = controller(name, config)
    rng = np.random.default_rng(seed)
    refs, regions = random_batch(ctrl.robot, rng, n)
    batch = ctrl.solve_batch(refs, regions)
    assert len(batch) == n
    for ref, region, sol in zip(refs, regions, batch, strict=True):
        assert_same_solution(sol, ctrl.solve(ref, region))
        assert sol.solve_time > 0
        if sol.certified and sol.status == "optimal":
            # independent truth: the reached pose keeps every robot point inside (brute force)
            assert contained(ctrl.robot, region, rot(sol.pose.yaw), sol.pose.translation)


def test_solve_batch_covers_every_outcome():
    """A fixed batch that has moving commands, stops (no certified branch) and unsafe starts."""
    ctrl = controller("rectangle", "slow")
    rng = np.random.default_rng(11)
    refs, regions = random_batch(ctrl.robot, rng, 60)
    # a region whose faces all sit 1 mm off the robot, inside the 2 cm margin: nothing is
    # certified, not even standing still with the margin, so the robot stops
    robot = ctrl.robot
    A = np.array([[1.0, 0], [0, 1], [-1, 0], [0, -1]])
    regions.append(Polytope(A, support_evaluator(robot)(A) + 1e-3))
    refs.append(Pose2D(1.0, 0.5, 0.3))
    batch = ctrl.solve_batch(refs, regions)
    assert {s.status for s in batch} == {"optimal", "stopped", "unsafe_start"}
    for ref, region, sol in zip(refs, regions, batch, strict=True):
        assert_same_solution(sol, ctrl.solve(ref, region))


def test_solve_batch_takes_an_array_of_references_and_validates_its_input():
    ctrl = controller("hexagon", "paper")
    rng = np.random.default_rng(2)
    refs, regions = random_batch(ctrl.robot, rng, 5)
    arr = np.array([r.as_array() for r in refs])
    for a, b in zip(ctrl.solve_batch(arr, regions), ctrl.solve_batch(refs, regions), strict=True):
        assert_same_solution(a, b)
    assert ctrl.solve_batch([], []) == []
    with pytest.raises(InputError, match="5 references but 4 regions"):
        ctrl.solve_batch(refs, regions[:4])
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        ctrl.solve_batch(arr[:, :2], regions)
    with pytest.raises(InputError, match="references\\[1\\]"):
        ctrl.solve_batch([refs[0], (1.0, 2.0), *refs[2:]], regions)
    with pytest.raises(InputError, match="regions\\[2\\].*Polytope"):
        ctrl.solve_batch(refs, [*regions[:2], (regions[2].A, regions[2].b), *regions[3:]])
    cube = Polytope(np.vstack([np.eye(3), -np.eye(3)]), np.ones(6))
    with pytest.raises(InputError, match="regions\\[0\\] is 3D"):
        ctrl.solve_batch(refs[:1], [cube])


def test_solve_batch_of_the_moment_method_loops_over_solve():
    robot = shape("diamond")
    ctrl = SafeTwistController(robot, ControllerConfig(method="moment"))
    refs, regions = random_batch(robot, np.random.default_rng(5), 3)
    for ref, region, sol in zip(refs, regions, ctrl.solve_batch(refs, regions), strict=True):
        other = ctrl.solve(ref, region)
        assert sol.status == other.status and sol.w == other.w
        np.testing.assert_allclose(sol.twist, other.twist, atol=EQ)


def test_solver_failure_inside_the_batch_stops_every_scenario_safely(monkeypatch):
    ctrl = SafeTwistController(shape("rectangle"))
    refs, regions = random_batch(ctrl.robot, np.random.default_rng(8), 12)

    def boom(*args, **kwargs):
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(ctrl.branches, "solve_arrays", boom)
    monkeypatch.setattr(controller_module, "_solve_batch_kernel", boom)  # the compiled path's solve
    for region, sol in zip(regions, ctrl.solve_batch(refs, regions), strict=True):
        assert np.all(sol.twist == 0)
        start = certify(ctrl.robot, region)
        assert sol.status == ("stopped" if start.contained else "unsafe_start")
        assert sol.certified == start.contained
        assert ("error" in sol.extras) == start.contained


# ----------------------------------------------------------------------------------------------
# The batched independent check
# ----------------------------------------------------------------------------------------------
def brute_force_slacks(robot, region, twist, dt, n=400):
    """Face slacks of the robot's points at ``n`` poses along the motion, from the closed-form
    SE(2) motion (polygons: the vertices, exact; otherwise 720 boundary points)."""
    vx, vy, wz = twist
    pts = robot.vertices if hasattr(robot, "vertices") else robot.boundary(720)
    out = []
    for t in np.linspace(0.0, dt, n + 1)[1:]:
        phi = wz * t
        if phi == 0.0:
            p = np.array([vx * t, vy * t])
        else:
            a, b = math.sin(phi) / phi, 2.0 * math.sin(0.5 * phi) ** 2 / phi
            p = t * np.array([a * vx - b * vy, b * vx + a * vy])
        Z = pts @ rot(phi).T + p
        out.append(float((region.b[:, None] - region.A @ Z.T).min()))
    return np.array(out)


#: 720 samples of the ellipse overestimate a slack by at most a (1 - cos(pi / 720)) <= 0.3 *
#: (pi / 720)^2 / 2 = 2.9e-6 m (the support in a direction is rho cos(t - t*), rho <= a |d|,
#: and a sample lies within pi / 720 of t*); polygons are exact up to rounding.
SAMPLING = 3e-6


@settings(max_examples=60, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.sampled_from(SHAPES),
    st.sampled_from([None, 1, 4]),
    st.integers(1, 8),
)
def test_certify_twists_equals_certify_twist(seed, name, substeps, n):
    robot = shape(name)
    rng = np.random.default_rng(seed)
    regions = [random_region(robot, rng, n_faces=int(rng.integers(3, 17))) for _ in range(n)]
    twists = rng.uniform(-1, 1, (n, 3)) * np.array([0.6, 0.6, 2.0])
    twists[rng.random(n) < 0.3, 2] = 0.0  # translations
    dt = float(rng.uniform(0.02, 0.4))
    A, b = SafeTwistController._stack_regions(regions)
    margins, faces = certify_twists(robot, A, b, twists, dt, substeps)
    for k, region in enumerate(regions):
        ref = certify_twist(robot, region, twists[k], dt, substeps)
        assert abs(margins[k] - ref.margin) <= EQ and faces[k] == ref.face
    if name == "superellipse":
        return  # its boundary samples are certify's own: no independent truth here
    for k, region in enumerate(regions):
        slacks = brute_force_slacks(robot, region, twists[k], dt)
        if substeps is None:  # the end pose only: its slack
            assert abs(margins[k] - slacks[-1]) <= SAMPLING + EQ
        elif margins[k] >= 0.0 and certify(robot, region).contained:
            # soundness of the sweep certificate: nothing along the motion leaves the region
            assert slacks.min() >= -(SAMPLING + EQ)


def test_padding_a_region_changes_no_check():
    robot = shape("triangle")
    rng = np.random.default_rng(4)
    region = random_region(robot, rng, n_faces=5)
    twist = np.array([[0.3, -0.1, 0.7]])
    A, b = region.A[None], region.b[None]
    pad = lambda x: np.concatenate([x, np.repeat(x[:, -1:], 6, axis=1)], axis=1)  # noqa: E731
    for substeps in (None, 3):
        m1, f1 = certify_twists(robot, A, b, twist, 0.2, substeps)
        m2, f2 = certify_twists(robot, pad(A), pad(b), twist, 0.2, substeps)
        assert m1[0] == m2[0] and f1[0] == f2[0]


# ----------------------------------------------------------------------------------------------
# The batched filter
# ----------------------------------------------------------------------------------------------
@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(SHAPES), st.sampled_from(["paper", "sweep"]), st.booleans())
def test_certify_batch_equals_the_single_filter(seed, name, config, pass_through):
    robot = shape(name)
    high = np.array([0.5, 0.5, 1.0])
    cert = ActionCertifier(robot, CONFIGS[config], pass_through=pass_through, low=-high, high=high)
    rng = np.random.default_rng(seed)
    _, regions = random_batch(robot, rng, 10)
    props = rng.uniform(-1, 1, (10, 3)) * np.array([0.8, 0.8, 1.5])
    props[rng.random(10) < 0.4] *= 0.05  # small proposals: most pass as they are
    for region, a, res in zip(regions, props, cert.certify_batch(regions, props), strict=True):
        one = cert(region, a)
        assert res.status == one.status and res.certified == one.certified and res.active == one.active
        np.testing.assert_allclose(res.action, one.action, rtol=0, atol=EQ)
        np.testing.assert_array_equal(res.proposed, one.proposed)
        assert abs(res.margin - one.margin) <= EQ and abs(res.correction - one.correction) <= EQ


def test_certify_batch_validates_its_input():
    cert = ActionCertifier(shape("rectangle"))
    _, regions = random_batch(cert.robot, np.random.default_rng(1), 3)
    with pytest.raises(InputError, match=r"shape \(N, 3\)"):
        cert.certify_batch(regions, np.zeros((3, 2)))
    with pytest.raises(InputError, match="3 twists but 2 regions"):
        cert.certify_batch(regions[:2], np.zeros((3, 3)))
    with pytest.raises(InputError, match="NaN"):
        cert.certify_batch(regions, np.full((3, 3), np.nan))
    with pytest.raises(InputError, match="regions\\[1\\]"):
        cert.certify_batch([regions[0], None, regions[2]], np.zeros((3, 3)))
    assert cert.certify_batch([], np.zeros((0, 3))) == []


# ----------------------------------------------------------------------------------------------
# VectorSafetyFilter
# ----------------------------------------------------------------------------------------------
def _same_infos(ref: dict, ours: dict) -> None:
    assert set(ref) == set(ours), set(ref) ^ set(ours)
    for key, x in ref.items():
        y = ours[key]
        if key in ("solve_time", "timings", "free_region", "commands_in_flight"):
            continue  # wall-clock times; regions are compared through the commands they give
        if isinstance(x, dict):
            _same_infos(x, y)
        elif isinstance(x, np.ndarray) and x.dtype != object:
            assert x.dtype == y.dtype and x.shape == y.shape, key
            if x.dtype.kind == "f":
                np.testing.assert_allclose(y, x, rtol=0, atol=EQ, err_msg=key)
            else:
                np.testing.assert_array_equal(y, x, err_msg=key)
        elif isinstance(x, np.ndarray):
            assert len(x) == len(y), key
            for p, q in zip(x, y, strict=True):
                if isinstance(p, np.ndarray):
                    np.testing.assert_allclose(q, p, rtol=0, atol=EQ, err_msg=key)
                elif key == "pose" and p is not None:
                    np.testing.assert_allclose(q.as_array(), p.as_array(), rtol=0, atol=EQ)
                elif key not in ("reference",):
                    assert p == q, (key, p, q)


def test_vector_filter_equals_single_filters_on_the_lturn():
    """Three L-turn envs: the vector filter against three SafetyFilter envs in a SyncVectorEnv,
    with the same seeds and actions, through two autoresets (episodes of 40 steps)."""
    kwargs = dict(num_envs=3, vectorization_mode="sync", max_episode_steps=40)
    ref = gym.make_vec("SOSNav/LTurn-v0", wrappers=[SafetyFilter], **kwargs)
    ours = VectorSafetyFilter(gym.make_vec("SOSNav/LTurn-v0", **kwargs))
    try:
        o1, i1 = ref.reset(seed=[3, 4, 5])
        o2, i2 = ours.reset(seed=[3, 4, 5])
        np.testing.assert_array_equal(o1, o2)
        rng = np.random.default_rng(0)
        statuses, resets = set(), 0
        base = np.array([[0.5, 0.5, 0.0], [0.5, -0.5, 1.0], [1.0, 0.0, -1.0]])
        for _ in range(90):
            a = base + rng.normal(0.0, 0.2, (3, 3))
            r1, r2 = ref.step(a), ours.step(a)
            np.testing.assert_array_equal(r1[0], r2[0])
            for x, y in zip(r1[1:4], r2[1:4], strict=True):
                np.testing.assert_array_equal(x, y)
            _same_infos(r1[4], r2[4])
            info = r2[4]
            resets += int((~info.get("_filter_status", np.zeros(3, bool))).sum())
            if "filter_status" in info:
                statuses |= set(info["filter_status"][info["_filter_status"]])
            if "certified" in info:
                assert all(info["certified"][info["_certified"]])
        assert {"passed", "optimal"} <= statuses and resets == 6
    finally:
        ref.close()
        ours.close()


def test_vector_filter_checks_its_env_and_actions():
    def make_vec(**room):
        return gym.vector.SyncVectorEnv([lambda: RoomEnv(**room) for _ in range(2)])

    with pytest.raises(ConfigError, match="same_step"):
        VectorSafetyFilter(
            gym.vector.SyncVectorEnv([RoomEnv, RoomEnv], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        )
    env = VectorSafetyFilter(make_vec())
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros((2, 3)))
    obs, _ = env.reset(seed=0)
    with pytest.raises(InputError, match=r"\(2, 3\)"):
        env.step(np.zeros(3))
    with pytest.raises(InputError, match="NaN"):
        env.step(np.full((2, 3), np.nan))
    _, _, _, _, info = env.step(np.array([[0.3, 0.0, 0.5], [9.0, 0.0, 0.0]]))
    assert all(k in info and f"_{k}" in info for k in FILTER_KEYS)
    assert list(info["filter_status"]) == ["passed", "passed"] and not info["filter_active"].any()
    # clipped to the action box first (as the env would), then certified as it is
    np.testing.assert_array_equal(info["proposed_action"][1], [0.5, 0.0, 0.0])
    np.testing.assert_array_equal(info["filtered_action"][1], [0.5, 0.0, 0.0])
    with pytest.raises(ConfigError, match="free_region"):
        VectorSafetyFilter(make_vec(region="never")).reset(seed=0)

    class NoRobot(RoomEnv):
        def __init__(self):
            super().__init__()
            del self.robot

    with pytest.raises(ConfigError, match="robot and control_dt"):
        VectorSafetyFilter(gym.vector.SyncVectorEnv([NoRobot, NoRobot]))


# ----------------------------------------------------------------------------------------------
# The compiled branch rows against the numpy ones
# ----------------------------------------------------------------------------------------------
@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(SHAPES), st.sampled_from(sorted(CONFIGS)), st.integers(1, 9))
def test_compiled_branch_rows_equal_the_numpy_ones(seed, name, config, n):
    """ScrewBranches.branch_rows: the compiled pass (exact support tables: polygons, ellipse) and
    the numpy reference compute the same sums of two products per entry, for stacked regions
    padded to a common face count, with and without sweep sub-steps. Entries are of order
    1 + |b| + the robot's radius; rounding differs by a few ulps of that (1e-13 leaves ~100x)."""
    rng = np.random.default_rng(seed)
    ctrl = controller(name, config)
    _, regions = random_batch(shape(name), rng, n)
    A, b = SafeTwistController._stack_regions(regions)
    G, h = ctrl.branches.branch_rows(A, b)
    G_ref, h_ref = ctrl.branches.branch_rows(A, b, backend="numpy")
    assert G.shape == G_ref.shape and h.shape == h_ref.shape
    tol = 1e-13 * (1.0 + np.abs(b).max() + shape(name).radius)
    np.testing.assert_allclose(G, G_ref, rtol=0, atol=tol)
    np.testing.assert_allclose(h, h_ref, rtol=0, atol=tol)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(SHAPES), st.sampled_from(sorted(CONFIGS)), st.integers(1, 9))
def test_compiled_branch_solve_equals_the_numpy_one(seed, name, config, n):
    """ScrewBranches.solve_arrays: the compiled path (rows, linear terms, constant costs and the
    2-D QPs in two calls) against the numpy reference (numpy rows and solve_qp2_batch with
    backend="numpy"). The branch Hessians M^T Q_p M are positive definite (M invertible), so
    each branch's minimizer is unique and both paths return it, up to rounding (EQ)."""
    rng = np.random.default_rng(seed)
    ctrl = controller(name, config)
    refs, regions = random_batch(shape(name), rng, n)
    A, b = SafeTwistController._stack_regions(regions)
    p_r = np.array([r.translation for r in refs])
    vec_R_r = np.array([r.rotation.reshape(-1, order="F") for r in refs])
    v, J = ctrl.branches.solve_arrays(A, b, p_r, vec_R_r)
    v_ref, J_ref = ctrl.branches.solve_arrays(A, b, p_r, vec_R_r, backend="numpy")
    np.testing.assert_array_equal(np.isfinite(J), np.isfinite(J_ref))
    fin = np.isfinite(J_ref)
    assert np.all(np.isnan(v[~fin]))
    np.testing.assert_allclose(J[fin], J_ref[fin], rtol=EQ, atol=EQ)
    np.testing.assert_allclose(v[fin], v_ref[fin], rtol=0, atol=EQ)


# ----------------------------------------------------------------------------------------------
# Large batches of the 2-D QP (redundant rows dropped, two passes)
# ----------------------------------------------------------------------------------------------
@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(48, 120), st.integers(0, 16))
def test_large_qp_batches_equal_one_problem_at_a_time(seed, B, m):
    """Batches of at least qp2d._SPLIT_MIN_BATCH problems drop the rows no point of the disk can
    violate and may be split by their kept-row counts; each result must be the one the problem
    gets alone (solve_qp2 with backend="numpy", one pass with all rows, itself checked against
    cvxpy in test_qp2d.py); the compiled kernel, which drops the rows of each problem, too.
    Most rows are far (redundant), some problems have many cutting rows, some are infeasible (a
    row that the whole disk violates)."""
    from sos_safety.qp2d import _SPLIT_MIN_BATCH, solve_qp2, solve_qp2_batch

    assert B >= _SPLIT_MIN_BATCH
    rng = np.random.default_rng(seed)
    L = rng.normal(size=(B, 2, 2))
    H = L @ L.transpose(0, 2, 1)
    H[rng.random(B) < 0.2] *= np.array([[1.0, 0.0], [0.0, 0.0]])  # some rank-one H
    g = rng.normal(size=(B, 2))
    G = rng.normal(size=(B, m, 2))
    r = 0.5
    dist = rng.exponential(2.0, (B, m)) + 0.01  # row distances from the origin, mostly > r
    dist[rng.random(B) < 0.2] *= 0.05  # problems with many cutting rows
    h = dist * np.linalg.norm(G, axis=2)
    if m:
        bad = rng.random(B) < 0.05  # some infeasible: a row that every point of the disk violates
        h[bad, 0] = -2.0 * r * np.linalg.norm(G[bad, 0], axis=1)
    # the numpy reference path (which splits and drops rows) and the compiled kernel (which
    # drops rows per problem), each against the numpy path one problem at a time
    for backend in ("numpy", "numba"):
        v, f = solve_qp2_batch(H, g, G, h, r, 4e-10, backend=backend)
        for k in range(B):
            vk, fk = solve_qp2(H[k], g[k], G[k], h[k], r, 4e-10, backend="numpy")
            if vk is None:
                assert np.isinf(f[k]) and np.all(np.isnan(v[k]))
            else:
                # the same candidate by the same formulas: equal up to the order of sums
                assert abs(f[k] - fk) <= EQ * max(1.0, abs(fk))
                np.testing.assert_allclose(v[k], vk, rtol=0, atol=EQ)


def test_vector_filter_with_disabled_autoreset_resets_only_the_masked_envs():
    """autoreset_mode "disabled": the user resets chosen sub-environments with a reset_mask; only
    their counts restart and only their regions are taken from the reset's infos."""
    venv = gym.vector.SyncVectorEnv([RoomEnv, RoomEnv], autoreset_mode=gym.vector.AutoresetMode.DISABLED)
    env = VectorSafetyFilter(venv)
    env.reset(seed=0)
    push = np.array([[0.5, 0.0, 0.0], [0.5, 0.0, 0.0]])
    for _ in range(25):  # into the wall at x = 1: the filter acts on both
        *_, info = env.step(push)
    before = info["filter_interventions"].copy()
    assert np.all(before > 0)
    _, reset_info = env.reset(options={"reset_mask": np.array([True, False])})
    assert reset_info["_free_region"].tolist() == [True, False]
    *_, info = env.step(push)
    # env 0 restarted at the room's centre (its proposal passes); env 1 still at the wall
    assert info["filter_status"][0] == "passed" and info["filter_interventions"][0] == 0
    assert info["filter_status"][1] != "passed" and info["filter_interventions"][1] == before[1] + 1


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(SHAPES), st.sampled_from(sorted(CONFIGS)), st.integers(1, 70))
def test_solve_batch_arrays_equals_single_solves(seed, name, config, n):
    """The arrays API (stacked regions in, arrays out) against :meth:`solve` on each scenario;
    rows given unnormalized (scaled by random factors) are normalized as Polytope does."""
    ctrl = controller(name, config)
    rng = np.random.default_rng(seed)
    refs, regions = random_batch(ctrl.robot, rng, n)
    A, b = SafeTwistController.stack_regions(regions)
    scale = rng.uniform(0.5, 3.0, size=b.shape)
    ref_rows = np.array([r.as_array() for r in refs])
    out = ctrl.solve_batch_arrays(ref_rows, A * scale[..., None], b * scale)
    assert len(out) == n and out.solve_time > 0
    for k, (ref, region) in enumerate(zip(refs, regions, strict=True)):
        sol = ctrl.solve(ref, region)
        assert out.status[k] == sol.status and bool(out.certified[k]) == sol.certified
        assert int(out.w[k]) == sol.w
        np.testing.assert_allclose(out.twist[k], sol.twist, rtol=0, atol=EQ)
        np.testing.assert_allclose(out.v_hat[k], sol.v_hat, rtol=0, atol=EQ)
        assert abs(out.cost[k] - sol.cost) <= EQ * max(1.0, abs(sol.cost))
        assert abs(out.margin[k] - sol.margin) <= EQ


def test_solve_batch_arrays_validates_its_input():
    ctrl = controller("rectangle", "paper")
    A, b = SafeTwistController.stack_regions([Polytope(np.array([[1.0, 0], [0, 1], [-1, 0], [0, -1]]), np.ones(4))])
    refs = np.zeros((1, 3))
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        ctrl.solve_batch_arrays(np.zeros((1, 2)), A, b)
    with pytest.raises(InputError, match="shape"):
        ctrl.solve_batch_arrays(refs, A[:, :, :1], b)
    with pytest.raises(InputError, match="finite"):
        ctrl.solve_batch_arrays(refs, A, b * np.nan)
    with pytest.raises(InputError, match="zero row"):
        ctrl.solve_batch_arrays(refs, A * 0.0, b)
    with pytest.raises(InputError, match="Polytope"):
        SafeTwistController.stack_regions([A])
    with pytest.raises(ConfigError, match="planar"):
        SafeTwistController(ctrl.robot, ControllerConfig(method="moment")).solve_batch_arrays(refs, A, b)
