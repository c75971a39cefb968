"""The moment path on its own: the command comes from the relaxation's moments, is corrected only
inside the relaxation's own certificates, and is "optimal" only when its cost meets the bound."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sos_safety import ControllerConfig, Polygon, Polytope, Pose2D, SafeTwistController, SemialgebraicSet
from sos_safety.branches import FEASIBILITY_SHRINK
from sos_safety.certificates import SOS_BOUND_PAD, SOSUpperBound
from sos_safety.controller import OPTIMALITY_TOL_ABS, OPTIMALITY_TOL_REL, optimality_tolerance
from sos_safety.kinematics import SCREW_W_VALUES
from sos_safety.moment_relaxation import MomentProgram
from sos_safety.scenarios import named_shapes, random_region, scenarios, superellipse

from .truth import contained, rot


def _pairs(localize: bool, per_shape: int, seed: int, **cfg):
    for name, robot in named_shapes().items():
        branch = SafeTwistController(robot, ControllerConfig(**cfg))
        moment = SafeTwistController(robot, ControllerConfig(method="moment", localize_branches=localize, **cfg))
        for case in scenarios(robot, per_shape, seed):
            a = branch.solve(case.reference, case.region)
            yield name, robot, case, a, moment.solve(case.reference, case.region)


def _check_status_logic(a, b):
    """``a`` from method="branch" (the exact optimum), ``b`` from method="moment"."""
    assert b.certified and b.status in ("optimal", "fallback")
    bound = b.extras["relaxation_bound"]
    tol = optimality_tolerance(bound)
    assert b.extras["optimality_tol"] == tol
    assert b.extras["optimality_gap"] == pytest.approx(b.cost - bound, abs=1e-12)
    assert bound <= a.cost + tol  # a relaxation: never above the optimum (at solver accuracy)
    # The command lies in the same certified set as the branch path's optimum.
    assert b.cost >= a.cost - 1e-7
    if b.status == "optimal":
        assert b.cost - bound <= tol
        assert abs(b.cost - a.cost) <= tol
    else:
        assert b.cost - bound > tol


@pytest.mark.parametrize("localize", [True, False])
def test_optimal_means_the_bound_is_met(localize):
    n, optimal, flat = 0, 0, []
    for _name, _robot, _case, a, b in _pairs(localize, 10, seed=41):
        _check_status_logic(a, b)
        n += 1
        optimal += b.status == "optimal"
        f = b.extras["flat"]
        if localize:
            assert isinstance(f, dict) and set(f) <= set(SCREW_W_VALUES)
            assert set(f) == set(b.extras["branches"])
            assert b.extras["extraction"] in ("localized_atom", "localized_mean")
            flat.append(f[b.w])
        else:
            assert isinstance(f, bool)
            assert b.extras["extraction"] in ("global_atom", "paper_fallback")
            if b.extras["extraction"] == "global_atom":
                assert b.extras["rank"] == b.extras["rank_lower"] == 1
    assert n == 50
    if localize:
        assert optimal >= 0.95 * n
        assert np.mean(flat) >= 0.95  # the winning branch's localized moment matrix is flat
    else:
        # the paper's relaxation as written is loose where the optimum mixes branches
        assert 0 < optimal < n


def test_a_small_polynomial_shape_through_the_relaxation():
    """A superellipse 3.2 cm x 1.6 cm: its certificates' Gram blocks carry coefficients of order
    1e7, so its programs need Clarabel's equilibration (unequilibrated, 13 of these 15 solves
    stopped); equilibrated, each meets its relaxation's bound and the body stays inside. (Its
    certificates are not the branch path's support table, so the two optima may differ.)"""
    robot = SemialgebraicSet.superellipse(0.032, 0.016, 4)
    moment = SafeTwistController(robot, ControllerConfig(method="moment"))
    for case in scenarios(robot, 15, 3):
        sol = moment.solve(case.reference, case.region)
        assert sol.status == "optimal" and sol.certified
        assert sol.cost - sol.extras["relaxation_bound"] <= optimality_tolerance(sol.extras["relaxation_bound"])
        assert contained(robot, case.region, rot(sol.pose.yaw), sol.pose.translation)


def test_sweep_certificate_through_the_relaxation():
    n = optimal = 0
    cfg = {"dt": 0.2, "omega_max": 1.5, "v_max": 0.6, "certify_sweep": True, "sweep_substeps": 2}
    for _name, _robot, _case, a, b in _pairs(True, 6, seed=5, **cfg):
        _check_status_logic(a, b)
        n += 1
        optimal += b.status == "optimal"
    assert optimal >= 0.9 * n


def test_tolerance_constants():
    assert OPTIMALITY_TOL_ABS > 0 and OPTIMALITY_TOL_REL > 0
    assert optimality_tolerance(-3.0) == OPTIMALITY_TOL_ABS + 3.0 * OPTIMALITY_TOL_REL


# ----------------------------------------------------------------------------------------------
# The relaxation's own certificate set
# ----------------------------------------------------------------------------------------------
CONFIGS = [
    {},
    {"margin": 0.01},
    {"dt": 0.25, "omega_max": 2.0, "v_max": 0.8},
    {"certify_sweep": True, "sweep_substeps": 3},
    {"certify_sweep": True, "sweep_substeps": 2, "margin": 0.005, "dt": 0.2, "omega_max": 1.5},
]


@pytest.mark.parametrize("cfg", CONFIGS)
def test_point_constraints_equal_the_branch_constraints(cfg):
    """Computed from the moment program (its polynomials, margins and quadratic module), the
    certificate set of a point measure equals the fast path's, face by face; where the
    relaxation adds rows (every sub-step of the w = 0 branch when the sweep is certified) the
    sets agree whenever the start clears the margin."""
    rng = np.random.default_rng(17)
    config = ControllerConfig(**cfg)
    n_sub = config.sweep_substeps if config.certify_sweep else 1
    for robot in named_shapes().values():
        ctrl = SafeTwistController(robot, config)
        for _ in range(6):
            region = random_region(robot, rng, tight=bool(rng.random() < 0.5))
            m = region.n_faces
            ours = MomentProgram(robot, config, m).point_constraints(region)
            theirs = ctrl.branches.constraints(region)
            for w in SCREW_W_VALUES:
                G, h = ours[w]
                Gb, hb = theirs[w]
                assert G.shape == (n_sub * m, 2)
                if w == 0 and n_sub > 1:
                    # the branch path imposes only the end pose of a translation
                    G_end, h_end = G[-m:], h[-m:]
                    np.testing.assert_allclose(G_end, Gb, atol=1e-12)
                    np.testing.assert_allclose(h_end - FEASIBILITY_SHRINK, hb, atol=1e-12)
                    v = rng.uniform(-1, 1, (400, 2)) * config.v_limit
                    start_clear = np.all(region.b - robot.support(region.A) >= config.margin)
                    if start_clear:
                        np.testing.assert_array_equal(
                            np.all(v @ G.T <= h - FEASIBILITY_SHRINK, 1), np.all(v @ Gb.T <= hb, 1)
                        )
                else:
                    np.testing.assert_allclose(G, Gb, atol=1e-12)
                    np.testing.assert_allclose(h - FEASIBILITY_SHRINK, hb, atol=1e-12)


@pytest.mark.parametrize("name", ["triangle", "hexagon", "ellipse"])
def test_closed_form_support_is_the_quadratic_module_bound(name):
    """For polygons (Farkas) and ellipses (S-lemma) ``h_QM`` is the support function: checked
    against the SOS program on the relaxation's own quadratic module."""
    robot = named_shapes()[name]
    prog = MomentProgram(robot, ControllerConfig(), 4)
    phi = np.random.default_rng(3).uniform(0, 2 * np.pi, 24)
    D = np.stack([np.cos(phi), np.sin(phi)], 1) * np.random.default_rng(4).uniform(0.2, 2.0, (24, 1))
    coefs = np.zeros((24, len(prog.qm.coef_basis)))
    coefs[:, prog.qm.coef_basis.index((1, 0))] = D[:, 0]
    coefs[:, prog.qm.coef_basis.index((0, 1))] = D[:, 1]
    h_sos = SOSUpperBound(robot, 24).solve(coefs) - SOS_BOUND_PAD
    np.testing.assert_allclose(prog.qm_support(D), h_sos, atol=1e-6)


def test_general_set_support_comes_from_the_quadratic_module():
    robot = superellipse()
    config = ControllerConfig()
    ctrl = SafeTwistController(robot, config)
    region = random_region(robot, np.random.default_rng(2), n_faces=5)
    ours = MomentProgram(robot, config, 5).point_constraints(region)
    theirs = ctrl.branches.constraints(region)
    for w in SCREW_W_VALUES:
        np.testing.assert_allclose(ours[w][0], theirs[w][0], atol=1e-12)
        # the fast path interpolates a table of the same bound (never below it), the
        # relaxation side solves it per direction: equal to the table's interpolation error
        diff = ours[w][1] - FEASIBILITY_SHRINK - theirs[w][1]
        assert np.all(diff >= -1e-7) and np.all(diff <= 5e-5)


# ----------------------------------------------------------------------------------------------
# Localized moment matrices
# ----------------------------------------------------------------------------------------------
def _point_moments(prog: MomentProgram, points, weights) -> np.ndarray:
    mb = prog.basis
    y = np.zeros(mb.size)
    for (w, vx, vy), c in zip(points, weights, strict=True):  # y = sum_j c_j [u_j]_{2l}
        y += c * np.array([w ** e[0] * vx ** e[1] * vy ** e[2] for e in mb.exponents])
    return y


@pytest.mark.parametrize("reduce_radical", [True, False])
def test_localized_moment_matrices_of_known_measures(reduce_radical):
    robot = Polygon.rectangle()
    cfg = ControllerConfig(reduce_radical=reduce_radical)
    prog = MomentProgram(robot, cfg, 4)
    # one atom per branch, masses 0.5 / 0.3 / 0.2, a second atom on w = 1
    pts = [(0, 0.1, -0.2), (1, 0.3, 0.1), (-1, -0.2, 0.25), (1, -0.1, 0.3)]
    wts = [0.5, 0.2, 0.2, 0.1]
    by_w = {b.w: b for b in prog._branch_moments(_point_moments(prog, pts, wts))}
    assert set(by_w) == {0, 1, -1}
    b0, b1, bm = by_w[0], by_w[1], by_w[-1]
    assert b0.mass == pytest.approx(0.5) and b1.mass == pytest.approx(0.3) and bm.mass == pytest.approx(0.2)
    assert b0.flat_rank_one and bm.flat_rank_one
    np.testing.assert_allclose(b0.v_hat, [0.1, -0.2], atol=1e-12)
    np.testing.assert_allclose(bm.v_hat, [-0.2, 0.25], atol=1e-12)
    assert bm.w_read == pytest.approx(-1.0) and b0.w_read == pytest.approx(0.0)
    # two atoms on one branch: rank two, not flat at order 1 over order 0, mean is the candidate
    assert b1.rank == 2 and not b1.flat_rank_one
    np.testing.assert_allclose(b1.v_hat, (0.2 * np.array([0.3, 0.1]) + 0.1 * np.array([-0.1, 0.3])) / 0.3)
    # a massless branch gives nothing
    assert {b.w for b in prog._branch_moments(_point_moments(prog, pts[:1], [1.0]))} == {0}


# ----------------------------------------------------------------------------------------------
# Constructed cases: the polish moves the iterate, the status logic still holds
# ----------------------------------------------------------------------------------------------
def _corridor():
    """A rectangle robot in a corridor, the reference far ahead: the optimum pushes the front
    face (``w = 0``, ``v_hat`` on an active certificate)."""
    robot = Polygon.rectangle(0.63, 0.3)
    A = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    region = Polytope(A, np.array([0.315 + 0.01, 0.5, 0.3, 0.3]))
    return robot, region, Pose2D(2.0, 0.0, 0.0)


def _patched(ctrl, region, edit):
    prog = ctrl._moment_program(region.n_faces)
    solve = prog.solve
    prog.solve = lambda ref, reg: edit(prog, solve(ref, reg))
    return prog


def _move_atom(delta):
    def edit(prog, sol):
        branches = [dataclasses.replace(b, v_hat=b.v_hat + delta) if b.w == 0 else b for b in sol.branches]
        return dataclasses.replace(sol, branches=branches)

    return edit


def test_corridor_optimum_is_on_an_active_face():
    robot, region, ref = _corridor()
    a = SafeTwistController(robot, ControllerConfig(method="branch")).solve(ref, region)
    b = SafeTwistController(robot, ControllerConfig(method="moment")).solve(ref, region)
    assert a.w == b.w == 0 and b.status == "optimal"
    assert a.pose.x == pytest.approx(0.01, abs=1e-8)  # the front face is active
    assert abs(b.cost - a.cost) <= b.extras["optimality_tol"]


def test_outward_perturbation_projects_back_to_the_optimum():
    """Pushed 0.02 across the active face, the atom is projected back onto it: the polish moves
    it far, yet the cost meets the bound, so the command is still optimal (the old rule,
    "optimal iff the polish moved <= 1e-6", would have called it a fallback)."""
    robot, region, ref = _corridor()
    a = SafeTwistController(robot, ControllerConfig(method="branch")).solve(ref, region)
    ctrl = SafeTwistController(robot, ControllerConfig(method="moment"))
    _patched(ctrl, region, _move_atom(np.array([0.02, 0.0])))
    b = ctrl.solve(ref, region)
    assert b.extras["polish_distance"] == pytest.approx(0.02, abs=1e-6)
    assert b.status == "optimal" and b.certified
    assert abs(b.cost - a.cost) <= b.extras["optimality_tol"]


@pytest.mark.parametrize("delta", [(-0.05, 0.0), (0.0, 0.04), (0.03, 0.05)])
def test_suboptimal_atom_is_a_fallback(delta):
    """An atom moved inward (no polish at all) or along the face costs more than the bound:
    "fallback", certified, never "optimal"."""
    robot, region, ref = _corridor()
    ctrl = SafeTwistController(robot, ControllerConfig(method="moment"))
    _patched(ctrl, region, _move_atom(np.array(delta)))
    b = ctrl.solve(ref, region)
    assert b.status == "fallback" and b.certified
    assert b.extras["optimality_gap"] > b.extras["optimality_tol"]
    if delta[0] < 0:
        assert b.extras["polish_distance"] == 0.0


def test_global_atom_polish_and_status():
    """Paper path: a rank-one u* moved out across the face is projected back (optimal); moved
    inward it stays a safe fallback. (With the default Q_R the paper's relaxation mixes the
    rotating branches here, rank two: a heavier Q_R makes it exact.)"""
    robot, region, ref = _corridor()
    Q_R = 10.0 * np.eye(4)
    cfg = ControllerConfig(method="moment", localize_branches=False, Q_R=Q_R)
    a = SafeTwistController(robot, ControllerConfig(Q_R=Q_R)).solve(ref, region)
    for dx, expect in ((0.02, "optimal"), (-0.05, "fallback")):
        ctrl = SafeTwistController(robot, cfg)
        _patched(ctrl, region, lambda prog, sol, dx=dx: dataclasses.replace(sol, u=sol.u + [0.0, dx, 0.0]))
        b = ctrl.solve(ref, region)
        assert b.extras["extraction"] == "global_atom" and b.certified
        assert b.status == expect
        if expect == "optimal":
            assert abs(b.cost - a.cost) <= b.extras["optimality_tol"]


def test_paper_relaxation_mixing_branches_is_a_fallback():
    """The default corridor: the paper's relaxation certifies only the average over w = +-1 and
    its bound drops below the optimum, so even a command of optimal cost is not certified
    optimal."""
    robot, region, ref = _corridor()
    a = SafeTwistController(robot, ControllerConfig()).solve(ref, region)
    b = SafeTwistController(robot, ControllerConfig(method="moment", localize_branches=False)).solve(ref, region)
    assert b.extras["rank"] > 1 and b.extras["extraction"] == "paper_fallback"
    assert b.extras["relaxation_bound"] < a.cost - 1e-3
    assert b.status == "fallback" and b.certified


def test_solver_failure_stops():
    robot, region, ref = _corridor()
    ctrl = SafeTwistController(robot, ControllerConfig(method="moment"))
    _patched(ctrl, region, lambda prog, sol: dataclasses.replace(sol, status="NumericalError", bound=math.nan))
    b = ctrl.solve(ref, region)
    assert b.status == "stopped" and b.certified and np.all(b.twist == 0)


def test_polish_happens_on_real_solves():
    """On tight regions the interior-point atom sits off its active faces and is projected; the
    status logic holds there too."""
    robot = named_shapes()["rectangle"]
    branch = SafeTwistController(robot, ControllerConfig())
    moment = SafeTwistController(robot, ControllerConfig(method="moment"))
    rng = np.random.default_rng(12)
    moved = 0
    for _ in range(30):
        region = random_region(robot, rng, tight=True)
        ref = Pose2D(*rng.uniform(-2, 2, 2), rng.uniform(-1, 1))
        a, b = branch.solve(ref, region), moment.solve(ref, region)
        _check_status_logic(a, b)
        moved += b.extras["polish_distance"] > 0
    assert moved >= 5


# ----------------------------------------------------------------------------------------------
# Property test
# ----------------------------------------------------------------------------------------------
_CTRLS: dict = {}


def _controllers(name, localize):
    key = (name, localize)
    if key not in _CTRLS:
        robot = named_shapes()[name]
        _CTRLS[key] = (
            robot,
            SafeTwistController(robot, ControllerConfig()),
            SafeTwistController(robot, ControllerConfig(method="moment", localize_branches=localize)),
        )
    return _CTRLS[key]


@settings(max_examples=40, deadline=None)
@given(
    st.sampled_from(list(named_shapes())),
    st.booleans(),
    st.integers(0, 2**31),
    st.floats(-2, 2),
    st.floats(-2, 2),
    st.floats(-3.1, 3.1),
    st.booleans(),
)
def test_status_property(name, localize, seed, x, y, yaw, tight):
    robot, branch, moment = _controllers(name, localize)
    region = random_region(robot, np.random.default_rng(seed), tight=tight)
    ref = Pose2D(x, y, yaw)
    a, b = branch.solve(ref, region), moment.solve(ref, region)
    _check_status_logic(a, b)
    assert contained(robot, region, rot(b.pose.yaw), b.pose.translation, tol=0.0)
