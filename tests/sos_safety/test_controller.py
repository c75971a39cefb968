"""The controller against independent truths: cvxpy's exact optimum per screw branch, brute-force
containment, exact SE(2) integration between samples."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sos_safety import (
    ConfigError,
    ControllerConfig,
    GeometryError,
    InputError,
    Polygon,
    Polytope,
    Pose2D,
    SafeTwistController,
    se2_exp,
)
from sos_safety import controller as controller_module
from sos_safety.scenarios import named_shapes, random_region, scenarios, superellipse

from .truth import contained, exact_optimum, rot

TOL_ABS, TOL_REL = 1e-6, 1e-4


def within(a, b):
    return abs(a - b) <= TOL_ABS + TOL_REL * abs(b)


def exactness(shape_name, n, seed):
    robot = named_shapes()[shape_name]
    cfg = ControllerConfig()
    ctrl = SafeTwistController(robot, cfg)
    ok, below = 0, 0
    for case in scenarios(robot, n, seed):
        sol = ctrl.solve(case.reference, case.region)
        truth = exact_optimum(robot, case.region, case.reference, cfg)
        assert sol.status == "optimal" and sol.certified
        ok += within(sol.cost, truth)
        below += sol.cost < truth - (TOL_ABS + TOL_REL * abs(truth))
    return ok / n, below


def test_default_method_is_the_exact_optimum(shape_name):
    share, below = exactness(shape_name, 40, seed=7)
    assert below == 0
    assert share >= 0.99


@pytest.mark.slow
def test_default_method_is_the_exact_optimum_500(shape_name):
    share, below = exactness(shape_name, 500, seed=2024)
    print(f"{shape_name}: {100 * share:.1f} % within tolerance")
    assert below == 0 and share >= 0.99


def moment_agreement(shape_name, n, seed):
    robot = named_shapes()[shape_name]
    fast = SafeTwistController(robot, ControllerConfig())
    moment = SafeTwistController(robot, ControllerConfig(method="moment"))
    agree = 0
    for case in scenarios(robot, n, seed):
        a = fast.solve(case.reference, case.region)
        b = moment.solve(case.reference, case.region)
        assert b.certified
        assert b.extras["relaxation_bound"] <= a.cost + TOL_ABS + TOL_REL * abs(a.cost)
        agree += within(b.cost, a.cost)
    return agree / n


def test_moment_path_agrees_with_default(shape_name):
    assert moment_agreement(shape_name, 15, seed=11) >= 0.99


@pytest.mark.slow
def test_moment_path_agrees_with_default_500(shape_name):
    share = moment_agreement(shape_name, 500, seed=99)
    print(f"{shape_name}: moment agrees in {100 * share:.1f} %")
    assert share >= 0.99


def test_paper_relaxation_is_a_lower_bound_and_falls_back_safely():
    robot = named_shapes()["rectangle"]
    fast = SafeTwistController(robot, ControllerConfig())
    paper = SafeTwistController(robot, ControllerConfig(method="moment", localize_branches=False, reduce_radical=False))
    statuses = set()
    for case in scenarios(robot, 25, seed=5):
        a, b = fast.solve(case.reference, case.region), paper.solve(case.reference, case.region)
        assert b.extras["relaxation_bound"] <= a.cost + 1e-6  # a relaxation
        assert b.cost >= a.cost - 1e-6 and b.certified  # never better than the optimum, safe
        statuses.add(b.status)
        if b.status == "optimal":
            assert within(b.cost, a.cost)
    assert statuses <= {"optimal", "fallback", "stopped"}


def test_safety_on_10000_random_scenarios():
    """0 certified commands that leave the region, 0 uncertified commands marked optimal."""
    rng = np.random.default_rng(31337)
    shapes = list(named_shapes().values())
    ctrls = [SafeTwistController(s, ControllerConfig()) for s in shapes]
    bad_certified = bad_optimal = 0
    for k in range(10_000):
        robot, ctrl = shapes[k % 5], ctrls[k % 5]
        region = random_region(robot, rng, tight=rng.random() < 0.5)
        ref = Pose2D(*rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi))
        sol = ctrl.solve(ref, region)
        truly_inside = contained(robot, region, rot(sol.pose.yaw), sol.pose.translation, tol=0.0)
        bad_certified += sol.certified and not truly_inside
        bad_optimal += sol.status == "optimal" and not sol.certified
        assert np.linalg.norm(sol.twist[:2]) <= ctrl.config.v_max * (1 + 1e-9)
    assert bad_certified == 0 and bad_optimal == 0


@settings(max_examples=150, deadline=None)
@given(
    st.sampled_from(list(named_shapes())),
    st.integers(0, 2**31),
    st.floats(-2, 2),
    st.floats(-2, 2),
    st.floats(-3.1, 3.1),
    st.booleans(),
)
def test_safety_property(name, seed, x, y, yaw, tight):
    robot = named_shapes()[name]
    region = random_region(robot, np.random.default_rng(seed), tight=tight)
    sol = SafeTwistController(robot, ControllerConfig()).solve(Pose2D(x, y, yaw), region)
    assert sol.certified
    assert contained(robot, region, rot(sol.pose.yaw), sol.pose.translation, tol=0.0)


def test_sweep_certificate_covers_the_whole_motion():
    """With certify_sweep, the exactly integrated motion stays inside at every sub-step."""
    rng = np.random.default_rng(8)
    cfg = ControllerConfig(dt=0.2, omega_max=1.5, v_max=0.6, certify_sweep=True, sweep_substeps=2)
    checked = 0
    for name, robot in named_shapes().items():
        ctrl = SafeTwistController(robot, cfg)
        for _ in range(150):
            region = random_region(robot, rng, tight=True)
            ref = Pose2D(*rng.uniform(-1.5, 1.5, 2), rng.uniform(-1, 1))
            sol = ctrl.solve(ref, region)
            assert sol.certified, name
            for tau in np.linspace(0, cfg.dt, 101):
                pose = se2_exp(sol.twist, tau)
                assert contained(robot, region, rot(pose.yaw), pose.translation, tol=1e-12), name
            checked += sol.w != 0
    assert checked > 100  # the rotating branch, where the arc bulges, was exercised


def test_unsafe_start_returns_zero_twist_uncertified():
    robot = Polygon.rectangle()
    region = Polytope(np.array([[1.0, 0], [-1, 0], [0, 1], [0, -1]]), np.array([0.2, 0.2, 1, 1]))
    sol = SafeTwistController(robot).solve(Pose2D(1, 0, 0), region)
    assert sol.status == "unsafe_start" and not sol.certified
    assert np.all(sol.twist == 0)


def test_general_semialgebraic_robot_is_certified():
    robot = superellipse()
    ctrl = SafeTwistController(robot, ControllerConfig())
    moment = SafeTwistController(robot, ControllerConfig(method="moment"))
    for case in scenarios(robot, 8, seed=3):
        a = ctrl.solve(case.reference, case.region)
        b = moment.solve(case.reference, case.region)
        assert a.certified and b.certified
        assert abs(a.cost - b.cost) <= 1e-3 * (1 + abs(a.cost))  # table vs exact SOS bound
        assert contained(robot, case.region, rot(a.pose.yaw), a.pose.translation)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"dt": 0.0}, "dt"),
        ({"omega_max": -1.0}, "omega_max"),
        ({"v_max": np.nan}, "v_max"),
        ({"Q_p": np.diag([1.0, -1.0])}, "positive semidefinite"),
        ({"Q_p": np.eye(3)}, "shape"),
        ({"Q_R": np.array([[1.0, 2], [0, 1]])}, "shape"),
        ({"Q_R": np.eye(4) + np.diag([1.0, 0, 0], 1)}, "symmetric"),
        ({"method": "fast"}, "method"),
        ({"moment_order": 1}, "moment_order"),
        ({"margin": -0.1}, "margin"),
        ({"sweep_substeps": 0}, "sweep_substeps"),
        ({"dt": 4.0}, "pi"),
    ],
)
def test_bad_config_raises(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        ControllerConfig(**kwargs)


def test_bad_runtime_input_raises():
    ctrl = SafeTwistController(Polygon.rectangle())
    region = Polytope.from_vertices(np.array([[1.0, -1], [1, 1], [-1, 1], [-1, -1]]))
    with pytest.raises(InputError, match="finite"):
        ctrl.solve((np.nan, 0.0, 0.0), region)
    with pytest.raises(InputError, match="reference"):
        ctrl.solve(np.zeros(4), region)
    with pytest.raises(InputError, match="Polytope"):
        ctrl.solve(Pose2D(0, 0, 0), (region.A, region.b))
    with pytest.raises(GeometryError, match="shape"):
        SafeTwistController("rectangle")
    with pytest.raises(ConfigError):
        SafeTwistController(Polygon.rectangle(), config={"dt": 0.1})


def test_solver_failure_stops_safely(monkeypatch):
    ctrl = SafeTwistController(Polygon.rectangle())
    region = Polytope.from_vertices(np.array([[1.0, -1], [1, 1], [-1, 1], [-1, -1]]))

    def boom(*args, **kwargs):
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(ctrl.branches, "solve", boom)
    monkeypatch.setattr(controller_module, "_solve_one_kernel", boom)  # the compiled path's solve
    sol = ctrl.solve(Pose2D(1, 0, 0), region)
    assert sol.status == "stopped" and sol.certified and np.all(sol.twist == 0)
