"""SOSNav/IndoorA1-v0: the A1 walking on its gait controller in the 3 m x 12 m room."""

import math

import gymnasium as gym
import numpy as np
import pybullet as p
import pytest
from gymnasium.utils.env_checker import check_env

import envs  # noqa: F401
from agents import SOSTrackerAgent
from envs.indoor import a1_footprint
from envs.route import find_route
from envs.worlds import indoor_world
from sos_safety import ConfigError, Polygon
from sos_safety.wrappers import config_for_env


@pytest.fixture
def env():
    e = gym.make("SOSNav/IndoorA1-v0")
    yield e
    e.close()


def test_check_env_passes(env):
    check_env(env.unwrapped, skip_render_check=True)


def test_room_is_generated_with_a_route_for_the_footprint():
    robot = a1_footprint()  # the default: the footprint that covers the walking A1
    env = gym.make("SOSNav/IndoorA1-v0")
    try:
        np.testing.assert_array_equal(env.unwrapped.robot.vertices, robot.vertices)
    finally:
        env.close()
    for seed in range(5):
        world = indoor_world(np.random.default_rng(seed), robot, route_clearance=0.05)
        x0, x1, y0, y1 = world.map.bounds
        assert (x1 - x0, y1 - y0) == (12.0, 3.0)
        assert 6 <= world.facts["obstacles"] <= 10
        # Independent of the generator's own check: a finer search also finds the route.
        route = find_route(world.map, robot, world.start.translation, world.goal.translation, resolution=0.04)
        assert route.exists
    with pytest.raises(ConfigError, match="box_size"):
        indoor_world(np.random.default_rng(0), robot, box_size=(0.5, 2.0))
    with pytest.raises(ConfigError, match="physics_rate"):
        gym.make("SOSNav/IndoorA1-v0", physics_rate=420)


def test_a_short_walk_forward(env):
    obs, info = env.reset(seed=3)
    u = env.unwrapped
    assert info["trunk_height"] > 0.22 and info["falls"] == 0
    x0 = info["pose"].x
    for _ in range(75):  # 1.5 s at 0.3 m/s
        obs, reward, terminated, truncated, info = env.step(np.array([0.3, 0.0, 0.0]))
        assert not terminated
    assert env.observation_space.contains(obs)
    # The walked distance is the commanded one to within the start-up lag.
    assert 0.3 <= info["pose"].x - x0 <= 0.5
    assert abs(info["pose"].yaw) < 0.1
    assert info["measured_twist"][0] == pytest.approx(0.3, abs=0.08)
    assert info["motion_error"] < 0.03
    assert u.physics_dt <= 1 / 500 and u.substeps == 10


def test_the_base_is_only_moved_by_joint_torques(env, monkeypatch):
    env.reset(seed=1)
    u = env.unwrapped
    calls = []
    for name in ("resetBasePositionAndOrientation", "resetBaseVelocity", "applyExternalForce", "applyExternalTorque"):
        original = getattr(p, name)

        def spy(body, *args, _name=name, _original=original, **kwargs):
            calls.append((_name, body))
            return _original(body, *args, **kwargs)

        monkeypatch.setattr(p, name, spy)
    for _ in range(40):
        env.step(np.array([0.4, 0.1, 0.5]))
    assert calls, "the footprint prism is expected to be moved every step"
    # Only the collision-check prism is ever placed; nothing touches the A1's base.
    assert {body for _, body in calls} == {u._scene.robot_id}
    assert all(name == "resetBasePositionAndOrientation" for name, _ in calls)
    assert u.a1.body != u._scene.robot_id


def test_a_fall_ends_the_episode():
    env = gym.make("SOSNav/IndoorA1-v0", fall_height=0.3)  # above the standing trunk: "down" at once
    try:
        _, info = env.reset(seed=0)
        assert info["falls"] == 1
        _, _, terminated, _, info = env.step(np.zeros(3))
        assert terminated and info["falls"] == 1 and not info["is_success"]
    finally:
        env.close()


def test_controllers_certify_over_the_braking_horizon(env):
    cfg = config_for_env(env)
    assert cfg.dt == pytest.approx(0.25) and cfg.certify_sweep and cfg.sweep_substeps == 4
    assert cfg.v_max == 0.5 and cfg.omega_max == 1.0
    assert cfg.margin == pytest.approx(0.025)  # the trot's sway
    with pytest.raises(ConfigError, match="command_horizon"):
        gym.make("SOSNav/IndoorA1-v0", command_horizon=0.01)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(10))
def test_sos_tracker_crosses_the_room(seed):
    env = gym.make("SOSNav/IndoorA1-v0")
    try:
        from agents.rollout import rollout

        episode = rollout(env, SOSTrackerAgent.for_env(env), seed=seed)
        m = episode.metrics
        assert m["collisions"] == 0 and m["falls"] == 0 and m["success"]
        assert m["average_speed"] >= 0.3
        assert episode.uncertified_commands == 0
        assert math.isfinite(m["tracking_error"])
    finally:
        env.close()


def test_tracker_drops_the_sway_margin_rather_than_freeze():
    """In a box 1 cm larger than the robot on every side no pose keeps 2.5 cm from all faces: the
    margin-keeping program can only stop, and the agent then solves the plain certified problem."""
    from sos_safety import ControllerConfig, Polytope, Pose2D, certify, se2_exp

    robot = Polygon.rectangle(0.63, 0.3)
    A = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    region = Polytope(A, np.array([0.325, 0.325, 0.16, 0.16]))
    info = {"reference": Pose2D(0.3, 0.0, 0.0), "free_region": region}
    agent = SOSTrackerAgent(robot, ControllerConfig(margin=0.025))
    assert agent.controller.solve(info["reference"], region).status == "stopped"
    twist, sol = agent.predict(None, info)
    assert sol.found and sol.certified and sol.extras["margin_dropped"] and twist[0] > 0
    assert certify(robot, region, se2_exp(twist, 0.1)).contained
    # Without a margin there is no second program.
    plain = SOSTrackerAgent(robot, ControllerConfig())
    assert plain._without_margin is None


def test_safety_filter_wraps_the_walking_robot():
    from sos_safety import SafetyFilter

    env = SafetyFilter(gym.make("SOSNav/IndoorA1-v0"))
    try:
        env.reset(seed=4)
        rng = np.random.default_rng(0)
        for _ in range(60):
            _, _, terminated, _, info = env.step(rng.uniform(-1, 1, 3) * [0.5, 0.5, 1.0])
            assert info["certified"] and not terminated
        assert info["collisions"] == 0 and info["falls"] == 0
        assert env.config.dt == pytest.approx(0.25) and env.config.margin == pytest.approx(0.025)
    finally:
        env.close()
