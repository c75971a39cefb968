"""The safety filter core (:mod:`sos_safety.action_filter`) and :func:`sos_safety.certify_twist`
against independent truths: the constant-twist motion in closed form, sampled densely; exact
support functions of the shapes; a brute-force grid over the screw set for optimality."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sos_safety.action_filter as action_filter
import sos_safety.controller as controller_module
from sos_safety import (
    ActionCertifier,
    ControllerConfig,
    Ellipse,
    FilterResult,
    InputError,
    Polygon,
    Polytope,
    SafeTwistController,
    certify_action,
    certify_screw_motion,
    certify_twist,
    se2_exp,
)
from sos_safety.action_filter import FILTER_STATUSES
from sos_safety.scenarios import named_shapes, random_region, superellipse

from .truth import motion_matrix, rot

SHAPES = {**named_shapes(), "superellipse": superellipse()}
EXACT_SHAPES = named_shapes()  # polygons and the ellipse: closed-form support functions


# ----------------------------------------------------------------------------------------------
# Independent truth: the motion in closed form, containment by exact support functions
# ----------------------------------------------------------------------------------------------
def pose_along(twist, t):
    """(R, p) after holding the body twist (v_x, v_y, omega_z) for t seconds (written out, not via
    se2_exp): every point turns by phi = omega_z t about the centre c = (-v_y, v_x) / omega_z, so
    p = c - R(phi) c = t [[sin phi / phi, -(1 - cos phi) / phi], [(1 - cos phi) / phi, sin phi / phi]] v,
    evaluated with 1 - cos phi = 2 sin^2(phi / 2) to stay accurate for tiny phi."""
    vx, vy, wz = (float(c) for c in twist)
    phi = wz * t
    if phi == 0.0:
        return rot(0.0), np.array([vx * t, vy * t])
    a, b = math.sin(phi) / phi, 2.0 * math.sin(0.5 * phi) ** 2 / phi
    return rot(phi), t * np.array([a * vx - b * vy, b * vx + a * vy])


_BOUNDARY: dict[int, np.ndarray] = {}


def support(robot, D):
    """max_{x in robot} d^T x for rows d: exact for polygons (vertices) and the ellipse (closed
    form); from 4000 boundary samples otherwise (the superellipse: within 5e-7 m of the true
    support, far below the ~1e-3 m sampling resolution that certify subtracts for it)."""
    D = np.atleast_2d(D)
    if isinstance(robot, Polygon):
        return (D @ robot.vertices.T).max(axis=1)
    if isinstance(robot, Ellipse):
        a, b = robot.semi_axes
        return np.hypot(a * D[:, 0], b * D[:, 1])
    if id(robot) not in _BOUNDARY:
        _BOUNDARY[id(robot)] = robot.boundary(4000)
    return (D @ _BOUNDARY[id(robot)].T).max(axis=1)


def slack(robot, region, R, p):
    """min_i b_i - max_{x in robot} a_i^T (R x + p): distance of the placed robot to the nearest face."""
    return float((region.b - region.A @ p - support(robot, region.A @ R)).min())


def motion_slacks(robot, region, twist, dt, n=200):
    """slack at n + 1 poses t = 0 .. dt along the exact constant-twist motion."""
    out = np.empty(n + 1)
    poses = [pose_along(twist, t) for t in np.linspace(0.0, dt, n + 1)]
    # all directions R(t)^T a_i at once
    D = np.concatenate([region.A @ R for R, _ in poses])
    h = support(robot, D).reshape(n + 1, region.n_faces)
    for k, (_, p) in enumerate(poses):
        out[k] = (region.b - region.A @ p - h[k]).min()
    return out


def arc_bound(robot, twist, dt, substeps):
    """0.5 r Delta^2 with r = robot radius + |v| / |omega| and Delta = |omega| dt / substeps
    (|s''| <= r for a point on a circle of radius <= r): what each sub-step pose must clear."""
    vx, vy, wz = twist
    if wz == 0:
        return 0.0
    r = robot.radius + math.hypot(vx, vy) / abs(wz)
    return 0.5 * r * (abs(wz) * dt / substeps) ** 2


def truth_cost(w, v_hat, reference, cfg):
    """J = e_p^T Q_p e_p + vec(e_R)^T Q_R vec(e_R) from the closed-form screw pose."""
    theta = cfg.omega_max * cfg.dt
    e_p = motion_matrix(w, theta) @ np.asarray(v_hat, dtype=float) - reference.translation
    e_R = (rot(w * theta) - reference.rotation).reshape(-1, order="F")
    return float(e_p @ cfg.Q_p @ e_p + e_R @ cfg.Q_R @ e_R)


# ----------------------------------------------------------------------------------------------
# certify_twist
# ----------------------------------------------------------------------------------------------
@settings(max_examples=150, deadline=None)
@given(
    st.sampled_from(list(SHAPES)),
    st.integers(0, 2**31),
    st.booleans(),
    st.floats(-0.8, 0.8),
    st.floats(-0.8, 0.8),
    # subnormal yaw rates give a NaN margin (see test_subnormal_yaw_rate_is_a_translation)
    st.floats(-3.0, 3.0, allow_subnormal=False),
    st.floats(0.02, 0.3),
    st.sampled_from([1, 2, 3, 5]),
)
def test_certify_twist_with_substeps_covers_the_whole_motion(name, seed, tight, vx, vy, wz, dt, substeps):
    robot = SHAPES[name]
    region = random_region(robot, np.random.default_rng(seed), tight=tight)
    twist = (vx, vy, wz)
    cert = certify_twist(robot, region, np.array(twist), dt, substeps)
    dense = motion_slacks(robot, region, twist, dt)
    start = dense[0]  # the robot is inside at t = 0 (random_region)
    assert start >= 0
    tol = 1e-6 if name == "superellipse" else 1e-9
    if cert.contained:
        assert dense.min() >= -tol, (name, twist, dt, substeps, cert)
    # Sharper: the clearance along the motion is at least the smaller of the start's and the
    # certified one (the sub-step margin is a lower bound on the whole arc between sub-steps).
    assert dense.min() >= min(start, cert.margin) - tol
    # The end pose is one of the sub-step poses and the arc bound is nonnegative.
    R, p = pose_along(twist, dt)
    if name != "superellipse":
        assert cert.margin <= slack(robot, region, R, p) + 1e-9


@settings(max_examples=100, deadline=None)
@given(
    st.sampled_from(list(EXACT_SHAPES)),
    st.integers(0, 2**31),
    st.floats(-0.8, 0.8),
    st.floats(-0.8, 0.8),
    st.floats(-3.0, 3.0, allow_subnormal=False).filter(lambda w: w != 0),
    st.floats(0.02, 0.3),
    st.sampled_from([1, 2, 4]),
)
def test_certify_twist_margin_is_the_substep_clearance_minus_the_arc_bound(name, seed, vx, vy, wz, dt, substeps):
    """Closed form of the reported margin, and exactness without sub-steps (end pose only)."""
    robot = EXACT_SHAPES[name]
    region = random_region(robot, np.random.default_rng(seed), tight=True)
    twist = (vx, vy, wz)
    end = slack(robot, region, *pose_along(twist, dt))
    plain = certify_twist(robot, region, twist, dt)
    assert plain.margin == pytest.approx(end, abs=1e-9)
    assert plain.contained == (end >= 0) or abs(end) < 1e-9
    expected = min(slack(robot, region, *pose_along(twist, dt * k / substeps)) for k in range(1, substeps + 1))
    expected -= arc_bound(robot, twist, dt, substeps)
    swept = certify_twist(robot, region, twist, dt, substeps)
    assert swept.margin == pytest.approx(expected, abs=1e-9)
    assert swept.contained == (swept.margin >= 0)


def test_certify_twist_pure_translation_needs_no_arc_bound():
    robot = Polygon.rectangle()
    region = Polytope.from_vertices(np.array([[1.0, -1.0], [1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0]]))
    # x extent 0.315: a 0.5 m/s translation for 1 s ends 0.185 m from the face x = 1.
    for substeps in (None, 1, 7):
        cert = certify_twist(robot, region, (0.5, 0.0, 0.0), 1.0, substeps)
        assert cert.contained and cert.margin == pytest.approx(1.0 - 0.315 - 0.5)
    assert not certify_twist(robot, region, (0.7, 0.0, 0.0), 1.0, 3).contained


def test_subnormal_yaw_rate_is_a_translation():
    robot = Polygon.rectangle()
    region = Polytope.from_vertices(np.array([[1.0, -1.0], [1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0]]))
    translation = certify_twist(robot, region, (0.3, 0.0, 0.0), 0.1, 2)
    assert translation.contained and translation.margin == pytest.approx(1.0 - 0.315 - 0.03)
    nearly = certify_twist(robot, region, (0.3, 0.0, 5e-324), 0.1, 2)
    assert nearly.contained and nearly.margin == pytest.approx(translation.margin)


def test_sweep_certificate_is_needed_and_sufficient_on_random_twists():
    """Non-vacuity of the property above: the end pose alone often misses a collision during the
    step (the arc bulges out), the sub-step certificate never does."""
    rng = np.random.default_rng(2024)
    missed_by_end_pose = missed_by_sweep = certified_sweeps = 0
    shapes = list(EXACT_SHAPES.values())
    for k in range(400):
        robot = shapes[k % len(shapes)]
        region = random_region(robot, rng, tight=k % 2 == 0)
        twist = (*rng.uniform(-0.3, 0.3, 2), rng.uniform(-3.0, 3.0))
        dt = 0.2
        dense = motion_slacks(robot, region, twist, dt, n=100).min()
        missed_by_end_pose += certify_twist(robot, region, twist, dt).contained and dense < 0
        swept = certify_twist(robot, region, twist, dt, 2)
        certified_sweeps += swept.contained
        missed_by_sweep += swept.contained and dense < -1e-9
    assert missed_by_sweep == 0
    assert missed_by_end_pose > 0
    assert certified_sweeps > 50


@settings(max_examples=120, deadline=None)
@given(
    st.sampled_from(list(SHAPES)),
    st.integers(0, 2**31),
    st.sampled_from([-1, 0, 1]),
    st.floats(0.0, 1.0),
    st.floats(-math.pi, math.pi),
    st.floats(0.3, 2.0),
    st.floats(0.02, 0.3),
    st.sampled_from([None, 1, 3]),
)
def test_certify_twist_agrees_with_certify_screw_motion(name, seed, w, r, phi, omega_max, dt, substeps):
    robot = SHAPES[name]
    region = random_region(robot, np.random.default_rng(seed), tight=True)
    v_hat = 0.5 * r * np.array([math.cos(phi), math.sin(phi)])
    theta = omega_max * dt
    a = certify_screw_motion(robot, region, w, v_hat, theta, substeps)
    b = certify_twist(robot, region, omega_max * np.array([v_hat[0], v_hat[1], w]), dt, substeps)
    assert a.contained == b.contained or abs(a.margin) < 1e-9
    assert a.margin == pytest.approx(b.margin, abs=1e-9)
    if name != "superellipse" and substeps is None:
        # and both are the exact clearance of the closed-form screw pose (p = M(w) v_hat)
        end = slack(robot, region, rot(w * theta), motion_matrix(w, theta) @ v_hat)
        assert a.margin == pytest.approx(end, abs=1e-9)


# ----------------------------------------------------------------------------------------------
# ActionCertifier on random scenarios
# ----------------------------------------------------------------------------------------------
CONFIGS = {
    # what config_for_env gives for the sos-nav envs at 10 Hz
    "env10hz": ControllerConfig(dt=0.1, Q_p=np.diag([5.0, 2.0]), Q_R=np.eye(4), certify_sweep=True),
    "substeps_margin": ControllerConfig(
        dt=0.2, omega_max=1.5, v_max=0.6, certify_sweep=True, sweep_substeps=3, margin=0.01
    ),
    "end_pose_only": ControllerConfig(dt=0.15, omega_max=1.2, v_max=0.4, margin=0.005),
    # long fast turns: the arc bulges by up to ~0.1 m between the start and the end pose
    "big_arc": ControllerConfig(dt=0.3, omega_max=2.0, v_max=0.5, certify_sweep=True),
}


def random_proposal(rng, cfg):
    """A twist in (and sometimes beyond) the command box, with any yaw rate."""
    scale = 1.0 if rng.random() < 0.7 else 2.5
    return scale * rng.uniform(-1, 1, 3) * np.array([cfg.v_max, cfg.v_max, cfg.omega_max])


def motion_is_safe(robot, region, twist, cfg, tol=1e-9):
    """What `certified` promises: the end pose (certify_sweep off) or the whole motion over dt."""
    if cfg.certify_sweep:
        return motion_slacks(robot, region, twist, cfg.dt).min() >= -tol
    return slack(robot, region, *pose_along(twist, cfg.dt)) >= -tol


V_GRID_N = 121


def v_grid(v_limit):
    g = np.linspace(-v_limit, v_limit, V_GRID_N)
    V = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    return V[np.hypot(V[:, 0], V[:, 1]) <= v_limit + 1e-12]


def grid_margins(robot, region, w, V, cfg):
    """The certifier's own check, vectorised over v_hat: min over the checked poses of the
    clearance minus the arc bound (each sub-step pose with the sweep certificate on, the end pose
    otherwise; the start is inside by construction). Returns the margin of each row of V."""
    theta = cfg.theta
    n = cfg.sweep_substeps if (cfg.certify_sweep and w != 0) else 1
    if cfg.certify_sweep and w != 0:
        need = 0.5 * (robot.radius + np.hypot(V[:, 0], V[:, 1])) * (theta / n) ** 2
    else:
        need = np.zeros(len(V))  # translations: the segment stays in the convex region
    worst = np.full(len(V), np.inf)
    for k in range(1, n + 1):
        ang = theta * k / n
        h = support(robot, region.A @ rot(w * ang))
        P = V @ motion_matrix(w, ang).T
        s = (region.b - h)[None, :] - P @ region.A.T
        worst = np.minimum(worst, s.min(axis=1) - need)
    return worst


def grid_costs(w, V, reference, cfg):
    theta = cfg.theta
    e_p = V @ motion_matrix(w, theta).T - reference.translation
    e_R = (rot(w * theta) - reference.rotation).reshape(-1, order="F")
    return np.einsum("ij,jk,ik->i", e_p, cfg.Q_p, e_p) + float(e_R @ cfg.Q_R @ e_R)


def program_gap(V, w, cfg):
    """The program imposes the arc bound at the worst case |v_hat| = v_limit (to keep its
    constraints linear in v_hat), the check at the actual |v_hat|: the extra clearance it asks."""
    if not (cfg.certify_sweep and w != 0):
        return np.zeros(len(V))
    return 0.5 * (cfg.v_limit - np.hypot(V[:, 0], V[:, 1])) * (cfg.theta / cfg.sweep_substeps) ** 2


def check_filter_case(robot, region, a, cfg, cert: ActionCertifier, program_set=True):
    res = cert(region, a)
    assert isinstance(res, FilterResult) and res.status in FILTER_STATUSES
    assert res.action.dtype == np.float64 and res.action.shape == (3,)
    np.testing.assert_array_equal(res.proposed, a)
    assert res.correction == pytest.approx(np.linalg.norm(res.action - a), abs=0.0)
    assert res.active == bool(np.any(res.action != a))
    assert res.solve_time >= 0
    # The start is inside (random_region), so the filter always answers with a certified twist.
    assert res.certified
    assert motion_is_safe(robot, region, res.action, cfg), (res.status, res.action)

    # A proposal whose exact motion clears every face by margin + arc bound must pass unchanged.
    if cfg.certify_sweep:
        clear = motion_slacks(robot, region, a, cfg.dt).min()
        need = arc_bound(robot, a, cfg.dt, cfg.sweep_substeps)
    else:
        clear, need = slack(robot, region, *pose_along(a, cfg.dt)), 0.0
    if clear >= cfg.margin + need + 1e-3:
        assert res.status == "passed"
    if res.status == "passed":
        assert not res.active and res.correction == 0.0 and res.solution is None
        np.testing.assert_array_equal(res.action, a)
        # passed means the proposal itself keeps the configured margin (from a start that may have less)
        if cfg.certify_sweep:
            start = motion_slacks(robot, region, a, cfg.dt)[0]
            assert clear >= min(start, cfg.margin) - 1e-9
        else:
            assert clear >= cfg.margin - 1e-9
        return res, None

    # Otherwise the program ran: the command is the screw (w, v_hat) and nothing in the screw set
    # that the program certifies costs less (brute force over w in {-1, 0, 1} and a v_hat grid).
    sol = res.solution
    assert sol is not None and res.status in ("optimal", "fallback", "stopped")
    reference = se2_exp(a, cfg.dt)
    np.testing.assert_allclose(res.action, cfg.omega_max * np.array([*sol.v_hat, sol.w]), atol=1e-15)
    assert np.hypot(*sol.v_hat) <= cfg.v_limit * (1 + 1e-9)
    J = truth_cost(sol.w, sol.v_hat, reference, cfg)
    assert J == pytest.approx(cert.controller.cost(sol.w, sol.v_hat, reference), rel=1e-9, abs=1e-12)
    V = v_grid(cfg.v_limit)
    best = math.inf
    for w in (-1, 0, 1):
        gap = program_gap(V, w, cfg) + 1e-8 if program_set else 0.0
        ok = grid_margins(robot, region, w, V, cfg) >= cfg.margin + gap
        if ok.any():
            best = min(best, float(grid_costs(w, V[ok], reference, cfg).min()))
    if res.status == "stopped":
        assert best == math.inf  # the certified set is empty: not even staying put keeps the margin
    else:
        assert J <= best + 1e-7 * (1 + best), (res.status, J, best)
    return res, best


@pytest.mark.parametrize("seed, cfg_name", list(enumerate(CONFIGS)))
def test_action_certifier_on_random_scenarios(seed, cfg_name):
    cfg = CONFIGS[cfg_name]
    rng = np.random.default_rng(1000 + seed)
    statuses = {}
    for robot in EXACT_SHAPES.values():
        cert = ActionCertifier(robot, cfg)
        for _ in range(16):
            region = random_region(robot, rng, tight=rng.random() < 0.4)
            a = random_proposal(rng, cfg)
            res, _ = check_filter_case(robot, region, a, cfg, cert)
            statuses[res.status] = statuses.get(res.status, 0) + 1
    # both paths were exercised
    assert statuses.get("passed", 0) >= 10
    assert statuses.get("optimal", 0) >= 10


@pytest.mark.xfail(
    strict=True,
    reason="known, documented gap (sos_safety.action_filter docstring): with certify_sweep the program "
    "(sos_safety/branches.py, ScrewBranches.__init__) imposes the "
    "arc bound sweep_margin at |v_hat| = v_limit, the independent check (certify_twist, also used for pass-through) "
    "at the actual |v_hat|: screws that the filter's own check certifies can cost less than the returned command",
)
def test_filter_is_optimal_over_everything_its_own_check_certifies():
    cfg = CONFIGS["env10hz"]
    rng = np.random.default_rng(1)
    robot = EXACT_SHAPES["hexagon"]
    cert = ActionCertifier(robot, cfg)
    for _ in range(60):
        region = random_region(robot, rng, tight=rng.random() < 0.5)
        check_filter_case(robot, region, random_proposal(rng, cfg), cfg, cert, program_set=False)


def test_grid_check_is_the_certifiers_sweep_check():
    """The vectorised brute-force check above is certify_screw_motion (spot check)."""
    rng = np.random.default_rng(3)
    for cfg in CONFIGS.values():
        substeps = cfg.sweep_substeps if cfg.certify_sweep else None
        for robot in EXACT_SHAPES.values():
            region = random_region(robot, rng, tight=True)
            V = v_grid(cfg.v_limit)[rng.choice(len(v_grid(cfg.v_limit)), 20, replace=False)]
            for w in (-1, 0, 1):
                m = grid_margins(robot, region, w, V, cfg)
                ref = [certify_screw_motion(robot, region, w, v, cfg.theta, substeps).margin for v in V]
                np.testing.assert_allclose(m, ref, atol=1e-9)


def test_without_pass_through_the_filter_is_the_controller():
    rng = np.random.default_rng(77)
    for cfg in CONFIGS.values():
        for robot in EXACT_SHAPES.values():
            cert = ActionCertifier(robot, cfg, pass_through=False)
            ctrl = SafeTwistController(robot, cfg)
            for _ in range(6):
                region = random_region(robot, rng)
                a = random_proposal(rng, cfg)
                res = cert(region, a)
                sol = ctrl.solve(se2_exp(a, cfg.dt), region)
                np.testing.assert_array_equal(res.action, sol.twist)
                assert res.status == sol.status and res.certified == sol.certified
                assert res.solution is not None and res.solution.cost == pytest.approx(sol.cost)
                # even a tiny proposal in open space is replaced by a screw-set command
                assert res.status != "passed"


def test_yaw_rates_outside_the_screw_set_pass_in_open_space():
    """Pass-through: w = 0.3 rad/s is not in {0, +-omega_max}; without pass-through it changes."""
    robot = Polygon.rectangle()
    region = Polytope.from_vertices(np.array([[3.0, -3.0], [3.0, 3.0], [-3.0, 3.0], [-3.0, -3.0]]))
    cfg = CONFIGS["env10hz"]
    a = np.array([0.2, -0.1, 0.3])
    res = ActionCertifier(robot, cfg)(region, a)
    assert res.status == "passed" and not res.active and res.correction == 0.0
    assert res.margin == pytest.approx(certify_twist(robot, region, a, cfg.dt, 1).margin)
    other = ActionCertifier(robot, cfg, pass_through=False)(region, a)
    assert other.active and other.status == "optimal" and abs(other.action[2]) in (0.0, cfg.omega_max)


def test_pass_through_checks_the_swept_arc_not_only_the_end_pose():
    """Region: convex hull of the robot at yaw 0 and at yaw 0.6 (plus 1 mm). Turning in place by
    0.6 rad ends inside it, but half way the corners are r (1 - cos 0.3) ~ 15 mm outside."""
    from scipy.spatial import ConvexHull

    robot = Polygon.rectangle()
    hull = ConvexHull(np.concatenate([robot.vertices, robot.vertices @ rot(0.6).T]))
    region = Polytope(hull.equations[:, :2], -hull.equations[:, 2] + 1e-3)
    spin = np.array([0.0, 0.0, 2.0])
    cfg = ControllerConfig(dt=0.3, omega_max=2.0, v_max=0.5, certify_sweep=True)  # one sub-step: the arc bound
    assert slack(robot, region, *pose_along(spin, 0.3)) >= 0 > motion_slacks(robot, region, spin, 0.3).min()
    res = ActionCertifier(robot, cfg)(region, spin)
    assert res.status != "passed" and res.active and res.certified
    assert motion_slacks(robot, region, res.action, cfg.dt).min() >= -1e-9
    # the paper's end-pose check alone lets it through
    end_only = ActionCertifier(robot, ControllerConfig(dt=0.3, omega_max=2.0, v_max=0.5))(region, spin)
    assert end_only.status == "passed"


def test_unsafe_start_gives_the_zero_twist_uncertified():
    robot = Polygon.rectangle()
    region = Polytope(np.array([[1.0, 0], [-1, 0], [0, 1], [0, -1]]), np.array([0.2, 0.2, 1, 1]))  # too short
    for pass_through in (True, False):
        res = ActionCertifier(robot, CONFIGS["env10hz"], pass_through=pass_through)(region, [0.1, 0.0, 0.0])
        assert res.status == "unsafe_start" and not res.certified
        np.testing.assert_array_equal(res.action, np.zeros(3))
        assert res.active and res.correction == pytest.approx(0.1)


def test_the_margin_shrinks_what_passes():
    """Same proposal, same region: passes with margin 0, is changed with a margin larger than its
    clearance; the changed command keeps that margin at its end pose."""
    robot = Polygon.rectangle()
    region = Polytope.from_vertices(np.array([[1.0, -1.0], [1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0]]))
    a = np.array([0.5, 0.0, 0.0])  # ends 0.635 m from the face x = 1 after 0.1 s: clearance 0.635
    loose = ActionCertifier(robot, ControllerConfig(dt=0.1))(region, a)
    assert loose.status == "passed" and loose.margin == pytest.approx(1 - 0.315 - 0.05)
    strict_cfg = ControllerConfig(dt=0.1, margin=0.65)
    strict = ActionCertifier(robot, strict_cfg)(region, a)
    assert strict.status == "optimal" and strict.active
    assert slack(robot, region, *pose_along(strict.action, 0.1)) >= 0.65 - 1e-9


# ----------------------------------------------------------------------------------------------
# Clipping, bad input, solver failure
# ----------------------------------------------------------------------------------------------
@pytest.fixture
def empty_cache(monkeypatch):
    """certify_action's module cache, emptied for the test (and restored after it)."""
    monkeypatch.setattr(action_filter, "_CACHE", type(action_filter._CACHE)())
    return action_filter._CACHE


BOX = Polytope.from_vertices(np.array([[2.0, -2.0], [2.0, 2.0], [-2.0, 2.0], [-2.0, -2.0]]))
LOW, HIGH = np.array([-0.5, -0.4, -1.0]), np.array([0.5, 0.4, 1.0])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-5, 5), min_size=3, max_size=3))
def test_proposals_are_clipped_componentwise_first(values):
    cert = ActionCertifier(Polygon.rectangle(), ControllerConfig(dt=0.1, v_max=0.4), low=LOW, high=HIGH)
    res = cert(BOX, np.array(values))
    expected = np.minimum(np.maximum(values, LOW), HIGH)
    np.testing.assert_array_equal(res.proposed, expected)
    # in a 4 m box every clipped proposal is safe for 0.1 s, so it passes as clipped
    assert res.status == "passed" and not res.active
    np.testing.assert_array_equal(res.action, expected)


def test_an_upper_bound_alone_is_applied():
    res = ActionCertifier(Polygon.rectangle(), ControllerConfig(dt=0.1), high=HIGH)(BOX, [3.0, 0.0, 0.0])
    np.testing.assert_array_equal(res.proposed, [0.5, 0.0, 0.0])


def test_the_result_does_not_alias_the_callers_array(empty_cache):
    twist = np.array([0.1, 0.0, 0.0])
    res = certify_action(Polygon.rectangle(), BOX, twist)
    assert res.status == "passed"
    twist[0] = 5.0  # e.g. a policy that reuses its output buffer
    np.testing.assert_array_equal(res.action, [0.1, 0.0, 0.0])


@pytest.mark.parametrize(
    "bad, match",
    [
        ([np.nan, 0.0, 0.0], "NaN or inf"),
        ([0.0, np.inf, 0.0], "NaN or inf"),
        ([0.0, 0.0, -np.inf], "NaN or inf"),
        ([0.1, 0.2], "shape"),
        (np.zeros(4), "shape"),
        (np.zeros((2, 3)), "shape"),
        ("abc", "numeric"),
        ([[0.1], [0.2, 0.3]], "numeric"),
        (None, "NaN or inf|shape|numeric"),
    ],
)
def test_bad_twists_raise_input_error(bad, match, empty_cache):
    robot = Polygon.rectangle()
    cert = ActionCertifier(robot, low=LOW, high=HIGH)
    with pytest.raises(InputError, match=match):
        cert(BOX, bad)
    with pytest.raises(InputError, match=match):
        certify_action(robot, BOX, bad)


@pytest.mark.parametrize("region", [(BOX.A, BOX.b), BOX.vertices, None, "box"])
def test_non_polytope_region_raises_input_error(region, empty_cache):
    robot = Polygon.rectangle()
    with pytest.raises(InputError, match="Polytope"):
        ActionCertifier(robot)(region, [0.1, 0.0, 0.0])
    with pytest.raises(InputError, match="Polytope"):
        certify_action(robot, region, [0.1, 0.0, 0.0], pass_through=False)


def _raise(*args, **kwargs):
    raise RuntimeError("solver exploded")


@pytest.mark.parametrize("pass_through", [True, False])
def test_solver_exception_gives_a_certified_stop(monkeypatch, pass_through):
    robot = Polygon.rectangle()
    cert = ActionCertifier(robot, CONFIGS["env10hz"], pass_through=pass_through, low=LOW, high=HIGH)
    monkeypatch.setattr(cert.controller, "_solve_from", _raise)
    unsafe = np.array([9.0, 0.0, 0.0])  # clipped to 0.5 m/s: 0.05 m into a face 0.02 m away
    tight = Polytope(np.array([[1.0, 0], [-1, 0], [0, 1], [0, -1]]), np.array([0.335, 0.335, 0.5, 0.5]))
    res = cert(tight, unsafe)
    assert res.status == "failed" and res.failed
    np.testing.assert_array_equal(res.action, np.zeros(3))
    np.testing.assert_array_equal(res.proposed, [0.5, 0.0, 0.0])
    assert res.certified and res.margin == pytest.approx(0.02)
    assert res.active and res.correction == pytest.approx(0.5)
    # robot outside the region: still no exception, the stop is not certified
    outside = Polytope(np.array([[1.0, 0], [-1, 0], [0, 1], [0, -1]]), np.array([0.2, 0.2, 1, 1]))
    res = cert(outside, unsafe)
    assert res.status == "failed" and not res.certified
    np.testing.assert_array_equal(res.action, np.zeros(3))


def test_exception_inside_the_controllers_solver_is_reported_as_failed(monkeypatch):
    robot = Polygon.rectangle()
    cert = ActionCertifier(robot, CONFIGS["env10hz"], pass_through=False)
    monkeypatch.setattr(cert.controller.branches, "solve", _raise)
    monkeypatch.setattr(controller_module, "_solve_one_kernel", _raise)  # the compiled path's solve
    res = cert(BOX, [0.3, 0.0, 0.5])
    assert res.status == "failed" and res.certified
    np.testing.assert_array_equal(res.action, np.zeros(3))


def test_failure_while_certifying_the_start_never_raises(monkeypatch):
    robot = Polygon.rectangle()
    cert = ActionCertifier(robot, CONFIGS["env10hz"])
    monkeypatch.setattr(cert.controller, "_solve_from", _raise)
    monkeypatch.setattr(action_filter, "certify", _raise)
    res = cert(BOX, [0.3, 0.0, 0.5])
    assert res.status == "failed" and not res.certified and res.margin == -math.inf
    np.testing.assert_array_equal(res.action, np.zeros(3))


# ----------------------------------------------------------------------------------------------
# certify_action: the functional form and its cache
# ----------------------------------------------------------------------------------------------
def test_certify_action_equals_the_certifier(empty_cache):
    rng = np.random.default_rng(5)
    cfg = CONFIGS["substeps_margin"]
    for robot in EXACT_SHAPES.values():
        cert = ActionCertifier(robot, cfg)
        for _ in range(4):
            region = random_region(robot, rng, tight=True)
            a = random_proposal(rng, cfg)
            x, y = certify_action(robot, region, a, cfg), cert(region, a)
            np.testing.assert_array_equal(x.action, y.action)
            assert (x.status, x.certified, x.margin) == (y.status, y.certified, y.margin)


def test_certify_action_reuses_one_certifier_per_robot_and_config(empty_cache):
    robot = Polygon.rectangle()
    cfg = ControllerConfig(dt=0.1)
    certify_action(robot, BOX, [0.1, 0.0, 0.0], cfg)
    assert len(empty_cache) == 1
    ((key, first),) = empty_cache.items()
    assert key == (id(robot), id(cfg), True)
    assert first.robot is robot and first.config is cfg
    for _ in range(3):
        certify_action(robot, BOX, [0.2, 0.1, -0.3], cfg)
    assert len(empty_cache) == 1 and empty_cache[key] is first
    # pass_through is part of the key; so is the config object (an equal copy is another entry)
    certify_action(robot, BOX, [0.1, 0.0, 0.0], cfg, pass_through=False)
    certify_action(robot, BOX, [0.1, 0.0, 0.0], ControllerConfig(dt=0.1))
    assert len(empty_cache) == 3 and empty_cache[key] is first
    # config=None: one default certifier
    certify_action(robot, BOX, [0.1, 0.0, 0.0])
    certify_action(robot, BOX, [0.1, 0.0, 0.0])
    assert len(empty_cache) == 4
    assert isinstance(empty_cache[(id(robot), id(None), True)].config, ControllerConfig)


def test_certify_action_cache_is_bounded_and_lru(empty_cache):
    robot = Polygon.rectangle()
    configs = [ControllerConfig(dt=0.1 + 0.01 * k) for k in range(action_filter._CACHE_SIZE + 1)]
    for cfg in configs[:-1]:
        certify_action(robot, BOX, [0.1, 0.0, 0.0], cfg)
    first = empty_cache[(id(robot), id(configs[0]), True)]
    certify_action(robot, BOX, [0.1, 0.0, 0.0], configs[0])  # touch: now most recently used
    certify_action(robot, BOX, [0.1, 0.0, 0.0], configs[-1])  # evicts configs[1]
    assert len(empty_cache) == action_filter._CACHE_SIZE
    assert (id(robot), id(configs[1]), True) not in empty_cache
    assert empty_cache[(id(robot), id(configs[0]), True)] is first


def test_certify_action_results_follow_the_config(empty_cache):
    """Different config objects give the results of their own settings."""
    robot = Polygon.rectangle()
    region = Polytope.from_vertices(np.array([[1.0, -1.0], [1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0]]))
    a = [0.5, 0.0, 0.0]
    loose, strict = ControllerConfig(dt=0.1), ControllerConfig(dt=0.1, margin=0.65)
    long_step = ControllerConfig(dt=1.5)  # 0.75 m ahead: leaves the region
    r1 = certify_action(robot, region, a, loose)
    r2 = certify_action(robot, region, a, strict)
    r3 = certify_action(robot, region, a, long_step)
    assert r1.status == "passed" and not r1.active
    assert r2.status == "optimal" and r2.active
    assert r3.active and slack(robot, region, *pose_along(r3.action, 1.5)) >= -1e-9
    # asking again with the first config gives its answer again (no state leaks between entries)
    again = certify_action(robot, region, a, loose)
    assert again.status == "passed"
    assert len(empty_cache) == 3


def test_a_new_robot_object_gets_its_own_certifier(empty_cache):
    cfg = ControllerConfig(dt=0.1)
    small, big = Polygon.rectangle(0.3, 0.2), Polygon.rectangle(1.95, 0.2)
    region = Polytope.from_vertices(np.array([[1.0, -1.0], [1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0]]))
    assert certify_action(small, region, [0.1, 0.0, 0.0], cfg).status == "passed"
    assert certify_action(big, region, [0.5, 0.0, 0.0], cfg).status != "passed"  # 0.975 + 0.05 > 1
    assert {c.robot for c in empty_cache.values()} == {small, big}
