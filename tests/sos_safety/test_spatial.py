"""The 3D controller against independent truths: the planar controller on extruded worlds, cvxpy
for the pure translations and for fixed rotation axes (brute force over the sphere), scipy's
SE(3) exponential and dense containment checks."""

import math

import numpy as np
import pytest

from sos_safety import (
    Box,
    ConfigError,
    ControllerConfig,
    Ellipsoid,
    InputError,
    Polygon,
    Polynomial,
    Polytope,
    Pose2D,
    Pose3D,
    SafeTwistController,
    SemialgebraicSet,
    SemialgebraicSet3D,
    certify,
    se3_exp,
)
from sos_safety.geometry3d import fibonacci_sphere
from sos_safety.scenarios import (
    extrude,
    extrude_region,
    named_shapes,
    named_shapes_3d,
    random_region_3d,
    scenarios,
    scenarios_3d,
)

from .truth import fixed_axis_optimum_3d, se3_step

CONFIG_3D = ControllerConfig.spatial(Q_p=np.diag([5.0, 2.0, 1.0]))
CUBE_A = np.vstack([np.eye(3), -np.eye(3)])


def dense_contained(robot, region, pose, tol=1e-9) -> bool:
    """Containment from points filling the shape (grid for a box, the surface otherwise)."""
    if isinstance(robot, Box):
        axes = [np.linspace(-s / 2, s / 2, 9) for s in robot.size]
        pts = np.stack(np.meshgrid(*axes), axis=-1).reshape(-1, 3)
    else:
        pts = robot.boundary(4000)
    Z = pose.transform(pts)
    return bool(np.all(Z @ region.A.T <= region.b + tol))


# ----------------------------------------------------------------------------------------------
# Planar restriction == planar controller
# ----------------------------------------------------------------------------------------------
def _planar_pairs(n_per_shape, seed, method="auto"):
    c2 = ControllerConfig()
    c3 = ControllerConfig.spatial(Q_p=np.diag([5.0, 2.0, 1.0]), motion="planar", method=method)
    for name, robot in named_shapes().items():
        k2 = SafeTwistController(robot, c2)
        k3 = SafeTwistController(extrude(robot, 0.2), c3)
        for case in scenarios(robot, n_per_shape, seed):
            yield name, k2, k3, case


def _check_planar_restriction(n_per_shape, seed, method):
    count = 0
    for _name, k2, k3, case in _planar_pairs(n_per_shape, seed, method):
        s2 = k2.solve(case.reference, case.region)
        region3 = extrude_region(case.region, 0.05, 0.2)
        s3 = k3.solve(Pose3D.from_pose2d(case.reference), region3)
        assert s3.status == s2.status
        assert abs(s3.cost - s2.cost) <= 1e-5 * max(1.0, abs(s2.cost))
        # Same command: (v_x, v_y, w_z) planar is (0, 0, w_z, v_x, v_y, 0) in 3D.
        np.testing.assert_allclose(s3.twist, [0, 0, s2.twist[2], s2.twist[0], s2.twist[1], 0], atol=1e-7)
        assert s3.certified and dense_contained(k3.robot, region3, s3.pose)
        if method == "moment":
            bound = s3.extras["relaxation_bound"]
            assert not math.isfinite(bound) or bound <= s3.cost + 1e-6
        count += 1
    return count


def test_planar_restriction_matches_planar_controller_on_200_scenarios():
    assert _check_planar_restriction(40, seed=3, method="auto") == 200


def test_planar_restriction_through_the_relaxation():
    assert _check_planar_restriction(8, seed=4, method="moment") == 40


@pytest.mark.slow
def test_planar_restriction_through_the_relaxation_200():
    assert _check_planar_restriction(40, seed=5, method="moment") == 200


def test_spatial_motion_is_never_worse_than_planar_motion():
    """Planar motion is a subset of spatial motion, so the spatial optimum is never higher."""
    spatial = ControllerConfig.spatial(Q_p=np.diag([5.0, 2.0, 1.0]))
    robot = Polygon.rectangle()
    k2 = SafeTwistController(robot)
    k3 = SafeTwistController(extrude(robot, 0.2), spatial)
    for case in scenarios(robot, 12, seed=8):
        s2 = k2.solve(case.reference, case.region)
        s3 = k3.solve(Pose3D.from_pose2d(case.reference), extrude_region(case.region, 0.05, 0.2))
        assert s3.certified
        assert s3.cost <= s2.cost + 1e-6


# ----------------------------------------------------------------------------------------------
# Containment and optimality in 3D
# ----------------------------------------------------------------------------------------------
def _check_random_3d(robot, n, seed):
    ctl = SafeTwistController(robot, CONFIG_3D)
    statuses = {}
    for case in scenarios_3d(robot, n, seed):
        sol = ctl.solve(case.reference, case.region)
        statuses[sol.status] = statuses.get(sol.status, 0) + 1
        assert sol.certified and sol.status in ("optimal", "fallback")
        assert dense_contained(robot, case.region, sol.pose)
        # The command is what it says: holding the twist for dt reaches the pose.
        np.testing.assert_allclose(se3_exp(sol.twist, CONFIG_3D.dt).as_matrix(), sol.pose.as_matrix(), atol=1e-9)
        w = np.asarray(sol.w)
        assert np.linalg.norm(w) == pytest.approx(1.0, abs=1e-9) or not w.any()
        assert np.linalg.norm(sol.v_hat) <= CONFIG_3D.v_limit + 1e-12
        assert sol.cost == pytest.approx(ctl.cost(w, sol.v_hat, case.reference), abs=1e-12)
        # A lower bound to the solver's accuracy (the tolerance of the "optimal" test).
        assert sol.extras["relaxation_bound"] <= sol.cost + 1e-6 + 1e-5 * sol.cost
    return statuses


@pytest.mark.parametrize("name", ["box", "ellipsoid"])
def test_random_3d_scenarios_are_certified(name):
    statuses = _check_random_3d(named_shapes_3d()[name], 25, seed=11)
    assert statuses.get("optimal", 0) >= 20


@pytest.mark.slow
@pytest.mark.parametrize("name", ["box", "ellipsoid"])
def test_2000_random_3d_scenarios_are_certified(name):
    statuses = _check_random_3d(named_shapes_3d()[name], 1000, seed=12)
    assert sum(statuses.values()) == 1000


@pytest.mark.parametrize("name", ["box", "ellipsoid"])
def test_against_brute_force_over_the_sphere(name):
    """cvxpy on 150 fixed axes (Fibonacci lattice) and omega_hat = 0: every such value is a
    feasible cost, so the relaxation bound is below all of them, and the returned command is at
    least as good as the best of them."""
    robot = named_shapes_3d()[name]
    ctl = SafeTwistController(robot, CONFIG_3D)
    axes = np.vstack([np.zeros((1, 3)), fibonacci_sphere(150)])
    for case in scenarios_3d(robot, 3, seed=21):
        sol = ctl.solve(case.reference, case.region)
        grid = min(fixed_axis_optimum_3d(robot, case.region, case.reference, CONFIG_3D, w) for w in axes)
        assert sol.extras["relaxation_bound"] <= grid + 1e-6
        assert sol.cost <= grid + 1e-6


def test_face_screening_is_exact():
    """Dropping the faces no command can reach leaves the relaxation's bound and the command
    unchanged, and the faces it drops are slack for every command it could return."""
    robot = named_shapes_3d()["box"]
    screened, full = SafeTwistController(robot, CONFIG_3D), SafeTwistController(robot, CONFIG_3D)
    full.spatial.screen = False
    dropped = 0
    for case in scenarios_3d(robot, 12, seed=41):
        a, b = screened.solve(case.reference, case.region), full.solve(case.reference, case.region)
        assert a.extras["relaxation_bound"] == pytest.approx(b.extras["relaxation_bound"], abs=1e-6, rel=1e-6)
        assert a.cost == pytest.approx(b.cost, abs=1e-6, rel=1e-6)
        assert b.extras["relaxation_faces"] == case.region.n_faces
        dropped += case.region.n_faces - a.extras["relaxation_faces"]
        near = screened.spatial.screen_faces(case.region)
        far = [i for i in range(case.region.n_faces) if not any(np.array_equal(case.region.A[i], r) for r in near.A)]
        # Brute force: random commands in G never bring a dropped face within reach.
        rng = np.random.default_rng(0)
        for _ in range(200):
            w = rng.normal(size=3)
            w = w / np.linalg.norm(w) if rng.random() < 0.8 else np.zeros(3)
            v = rng.normal(size=3)
            v *= CONFIG_3D.v_limit * rng.random() ** (1 / 3) / np.linalg.norm(v)
            R, M = se3_step(w, CONFIG_3D.theta)
            Z = robot.vertices @ R.T + M @ v
            assert np.all(Z @ case.region.A[far].T <= case.region.b[far])
    assert dropped > 0


def test_pure_translation_matches_the_convex_problem():
    """With R_r = I, omega_hat = 0 is a convex program (cvxpy). Any rotation costs at least
    lambda_min(Q_R) |R - I|_F^2 = 4 lambda_min(Q_R) (1 - cos theta), so whenever the convex
    optimum is below that, it is the global optimum and the controller must match it."""
    cfg = ControllerConfig.spatial(Q_p=np.diag([5.0, 2.0, 1.0]), Q_R=5.0 * np.eye(9))
    rotation_floor = 4.0 * 5.0 * (1.0 - math.cos(cfg.theta))
    rng = np.random.default_rng(31)
    matched = 0
    for robot in named_shapes_3d().values():
        ctl = SafeTwistController(robot, cfg)
        for _ in range(15):
            region = random_region_3d(robot, rng, tight=bool(rng.random() < 0.3))
            d = rng.normal(size=3)
            reference = Pose3D(d / np.linalg.norm(d) * rng.uniform(0.0, 0.25))
            sol = ctl.solve(reference, region)
            convex = fixed_axis_optimum_3d(robot, region, reference, cfg, np.zeros(3))
            assert sol.cost <= convex + 1e-6
            if convex < rotation_floor - 1e-6:
                assert sol.cost == pytest.approx(convex, abs=1e-6)
                assert not np.asarray(sol.w).any()
                matched += 1
    assert matched >= 20


def test_fixed_axis_truth_uses_the_same_kinematics():
    """The cvxpy truth's expm-based step equals the controller's closed form."""
    from sos_safety.kinematics3d import screw_rotation3, screw_translation_matrix3

    for w in (np.zeros(3), np.array([0.0, 0.0, 1.0]), fibonacci_sphere(5)[2]):
        R, M = se3_step(w, 0.3)
        np.testing.assert_allclose(R, screw_rotation3(w, 0.3), atol=1e-12)
        np.testing.assert_allclose(M, screw_translation_matrix3(w, 0.3), atol=1e-12)


# ----------------------------------------------------------------------------------------------
# Safe statuses and errors
# ----------------------------------------------------------------------------------------------
def test_default_config_for_a_3d_robot_and_api_example():
    cfg = ControllerConfig(dt=0.1, omega_max=1.0, v_max=0.5, Q_p=np.diag([5.0, 2.0, 1.0]), Q_R=0.1 * np.eye(9))
    region = Polytope(CUBE_A, np.ones(6))
    R = se3_step(np.array([0.0, 0.6, 0.8]), 0.05)[0]
    sol = SafeTwistController(Box(size=(0.6, 0.3, 0.2)), cfg).solve(
        reference=Pose3D((0.1, 0.0, 0.02), R), region=region
    )
    assert sol.twist.shape == (6,) and sol.certified and sol.status == "optimal"
    default = SafeTwistController(Ellipsoid(semi_axes=(0.3, 0.2, 0.1)))
    assert default.config.dim == 3
    assert default.solve(Pose3D((0.2, 0.0, 0.0)), region).certified


def test_unsafe_start_and_no_motion_statuses():
    ctl = SafeTwistController(Box((0.6, 0.3, 0.2)), CONFIG_3D)
    outside = Polytope(CUBE_A, np.array([0.2, 1, 1, 1, 1, 1.0]))  # the box pokes out of +x
    sol = ctl.solve(Pose3D((0.5, 0, 0)), outside)
    assert sol.status == "unsafe_start" and not sol.certified and not sol.twist.any()
    # A box that exactly fits: no motion at all is certified, so it stays.
    snug = Polytope(CUBE_A, np.array([0.3, 0.15, 0.1, 0.3, 0.15, 0.1]))
    sol = ctl.solve(Pose3D((0.5, 0, 0)), snug)
    assert sol.status == "stopped" and sol.certified and not sol.twist.any()


def test_a_bad_command_is_never_returned(monkeypatch):
    ctl = SafeTwistController(Box((0.6, 0.3, 0.2)), CONFIG_3D)
    region = Polytope(CUBE_A, np.array([0.32, 1, 1, 1, 1, 1.0]))  # 2 cm ahead; the command moves 5 cm
    monkeypatch.setattr(ctl.spatial, "solve", lambda *a, **k: (np.zeros(3), np.array([0.5, 0, 0]), "optimal", {}))
    sol = ctl.solve(Pose3D((1.0, 0, 0)), region)
    assert sol.status == "stopped" and not sol.twist.any() and "rejected_margin" in sol.extras

    def boom(*a, **k):
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(ctl.spatial, "solve", boom)
    sol = ctl.solve(Pose3D((1.0, 0, 0)), region)
    assert sol.status == "stopped" and sol.certified


def test_general_semialgebraic_robot():
    a = (0.3, 0.2, 0.1)
    f = Polynomial({(0, 0, 0): 1.0, (4, 0, 0): -(a[0] ** -4), (0, 4, 0): -(a[1] ** -4), (0, 0, 4): -(a[2] ** -4)})
    robot = SemialgebraicSet3D([f])
    ctl = SafeTwistController(robot, CONFIG_3D)
    region = Polytope(CUBE_A, np.array([0.6, 0.4, 0.3, 0.5, 0.4, 0.3]))
    sol = ctl.solve(Pose3D((0.5, 0.1, 0.0), se3_step(np.array([0, 0, 1.0]), 0.2)[0]), region)
    assert sol.certified and sol.status in ("optimal", "fallback")
    assert certify(robot, region, sol.pose).margin >= 0


@pytest.mark.parametrize(
    "make, error, match",
    [
        (lambda: SafeTwistController(Box(), ControllerConfig()), ConfigError, "robot is 3D"),
        (lambda: SafeTwistController(Polygon.rectangle(), CONFIG_3D), ConfigError, "robot is 2D"),
        (lambda: ControllerConfig(Q_p=np.eye(3)), ConfigError, r"Q_R must have shape \(9, 9\)"),
        (lambda: ControllerConfig(Q_p=np.eye(4), Q_R=np.eye(16)), ConfigError, "Q_p must have shape"),
        (lambda: ControllerConfig.spatial(certify_sweep=True, sweep_substeps=2), ConfigError, "sweep_substeps=1"),
        (lambda: ControllerConfig.spatial(motion="flying"), ConfigError, "motion"),
        (lambda: SafeTwistController(Box(), ControllerConfig.spatial(method="branch")), ConfigError, "finite"),
    ],
)
def test_bad_configuration(make, error, match):
    with pytest.raises(error, match=match):
        make()


def test_mixed_dimensions_at_solve_time():
    ctl = SafeTwistController(Box(), CONFIG_3D)
    region3 = Polytope(CUBE_A, np.ones(6))
    region2 = Polytope.from_vertices([[1, 1], [-1, 1], [-1, -1], [1, -1]])
    with pytest.raises(InputError, match="Pose2D"):
        ctl.solve(Pose2D(0, 0, 0), region3)
    with pytest.raises(InputError, match="region is 2D"):
        ctl.solve(Pose3D(), region2)
    with pytest.raises(InputError, match="4x4"):
        ctl.solve((0.0, 0.0, 0.0), region3)
    planar = SafeTwistController(Polygon.rectangle())
    with pytest.raises(InputError, match="region is 3D"):
        planar.solve(Pose2D(0, 0, 0), region3)


@pytest.mark.parametrize(
    "make_robot, config, cases",
    [
        (lambda: Box((0.5, 0.5, 0.15)), CONFIG_3D, lambda r: scenarios_3d(r, 12, 5)),
        (lambda: Ellipsoid((0.3, 0.2, 0.1)), CONFIG_3D, lambda r: scenarios_3d(r, 12, 6)),
        (lambda: named_shapes()["hexagon"], ControllerConfig(method="moment"), lambda r: scenarios(r, 12, 7)),
        (SemialgebraicSet.superellipse, ControllerConfig(method="moment"), lambda r: scenarios(r, 8, 8)),
    ],
    ids=["box", "ellipsoid", "planar-moment", "superellipse-moment"],
)
def test_a_solve_does_not_depend_on_what_was_solved_before(make_robot, config, cases):
    """The compiled relaxations are built once and then updated in place (or, for a general
    polynomial shape, built anew on each solve's data): the same scenario solved by a fresh
    controller and by one that solved others first must return the same command, bit for bit
    (else closed loops do not repeat across processes and runs)."""
    robot = make_robot()
    cases = cases(robot)
    used = SafeTwistController(robot, config)
    history = [used.solve(case.reference, case.region) for case in cases]
    for case, before in list(zip(cases, history, strict=True))[1::2]:
        fresh = SafeTwistController(robot, config).solve(case.reference, case.region)
        assert fresh.status == before.status
        np.testing.assert_array_equal(fresh.twist, before.twist)
        assert fresh.cost == before.cost
