"""SOSNav/Forest3D-v0: the Gymnasium contract, contacts on the true body's whole motion, and the
SE(3) controller and filter through it.

Truths: the exact box-to-obstacle distance of WorldMap3D for a level box (products of a planar
set and an interval), the closed-form time at which a translating box meets a sphere, and the
Gymnasium checker.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs  # noqa: F401
from agents import SOSTrackerAgent
from envs.forest3d import Forest3DEnv, World3D
from envs.planner3d import plan_route3d
from envs.world_map3d import WorldMap3D
from sos_safety import ConfigError, InputError, Polynomial, Polytope, Pose3D, SafetyFilter, SemialgebraicSet3D, certify

SHORT = {"length": 12.0, "world_options": {"gate_x": 6.0}}


def test_check_env_and_same_seed_same_episode():
    env = gym.make("SOSNav/Forest3D-v0", **SHORT)
    check_env(env.unwrapped, skip_render_check=True)

    def episode(seed):
        e = gym.make("SOSNav/Forest3D-v0", **SHORT)
        obs, info = e.reset(seed=seed)
        rng = np.random.default_rng(1)
        out = [obs]
        for _ in range(8):
            obs, _, _, _, info = e.step(rng.uniform(-1, 1, 6))
            out.append(obs)
        e.close()
        return np.array(out), info["pose"].as_matrix()

    a, pa = episode(4)
    b, pb = episode(4)
    c, _ = episode(5)
    assert np.array_equal(a, b) and np.array_equal(pa, pb)
    assert not np.array_equal(a[0], c[0])  # another forest


def test_info_interface():
    env = gym.make("SOSNav/Forest3D-v0", **SHORT)
    _, info = env.reset(seed=0)
    u = env.unwrapped
    assert isinstance(info["pose"], Pose3D) and isinstance(info["reference"], Pose3D)
    region = info["free_region"]
    assert isinstance(region, Polytope) and region.dim == 3
    assert info["free_region_status"] == "ok" and certify(u.robot, region).contained
    m = u.world.map
    assert m.cylinders.shape[1] == 5 and m.spheres.shape[1] == 4
    assert env.action_space.shape == (6,)
    # the free region holds no lidar return of this step (the scan of the true world)
    scan = u.lidar.scan(u._scene, u.pose, np.random.default_rng(0))
    pts = scan.points_body
    assert not np.any(np.all(pts @ region.A.T < region.b - 1e-9, axis=1))
    env.close()


def test_bad_options_raise():
    with pytest.raises(ConfigError, match="robot"):
        Forest3DEnv(robot="rectangle")
    with pytest.raises(ConfigError, match="command_latency"):
        Forest3DEnv(faults={"command_latency": 0.05})
    with pytest.raises(ConfigError, match="odometry"):
        Forest3DEnv(faults={"odometry_noise": 0.05})
    with pytest.raises(ConfigError, match="memory_age"):
        Forest3DEnv(faults={"beam_dropout": 0.3}, memory_age=0.0)
    with pytest.raises(ConfigError, match="v_max"):
        Forest3DEnv(v_max=-1)
    env = Forest3DEnv(**SHORT)
    env.reset(seed=0)
    with pytest.raises(InputError, match="shape"):
        env.step(np.zeros(3))
    with pytest.raises(InputError, match="NaN"):
        env.step(np.full(6, np.nan))
    env.close()


def _open_world(env: Forest3DEnv, spheres) -> None:
    """Put ``env`` in a 10 m x 4 m x 3 m box with the given spheres, body at (1, 2, 1.5)."""
    world_map = WorldMap3D([[0, 0, 0], [10, 4, 3]], spheres=spheres)
    start, goal = Pose3D((1.0, 2.0, 1.5)), Pose3D((9.0, 2.0, 1.5))
    route = plan_route3d(world_map, env.robot, start.translation, goal.translation, clearance=0.05)
    env._routes = {0: World3D(world_map, start, goal, route, 0)}
    env.world_seed = 0


def test_contact_between_control_steps_is_counted_once():
    """At 1 Hz and 1 m/s the box passes a 0.1 m sphere within one step: the step's end poses
    are both clear, the motion is not, and the contact is counted (once)."""
    env = Forest3DEnv(control_rate=1.0, omega_max=0.5, lidar_azimuth_beams=90, lidar_elevation_beams=4)
    _open_world(env, [[1.5, 2.0, 1.5, 0.05]])
    env.reset(seed=0)
    half = 0.5 * np.asarray(env.robot.size)  # the default body is a Box
    start_gap = env.world.map.box_clearance([[1.0, 2.0, 1.5]], half)[0]
    end_gap = env.world.map.box_clearance([[2.0, 2.0, 1.5]], half)[0]
    assert start_gap > 0 and end_gap > 0  # the sphere sits between the two control poses
    _, _, _, _, info = env.step(np.array([0, 0, 0, 1.0, 0, 0]))
    assert info["collision"] and info["collisions"] == 1 and info["clearance"] <= 0.0
    _, _, _, _, info = env.step(np.array([0, 0, 0, 1.0, 0, 0]))
    assert info["collisions"] == 1  # clear again: no new onset
    env.close()


def test_clearance_matches_exact_geometry_for_a_level_box():
    env = Forest3DEnv(lidar_azimuth_beams=90, lidar_elevation_beams=4)
    _open_world(env, [[3.0, 2.0, 1.5, 0.3], [5.0, 1.0, 2.2, 0.2]])
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(30):
        p = rng.uniform([1, 0.5, 0.4], [7, 3.5, 2.6])
        pose = Pose3D(p)
        env._scene.set_robot_pose(pose)
        truth = env.world.map.box_clearance([p], 0.5 * np.asarray(env.robot.size))[0]
        got = env._scene.clearance(pose)
        if truth > 0:
            assert got == pytest.approx(truth, abs=2e-3)
        else:
            assert got <= 2e-3
    env.close()


@pytest.mark.parametrize("robot", ["box", "ellipsoid"])
def test_tracker_crosses_the_gate_rolled_without_contact(robot):
    env = gym.make("SOSNav/Forest3D-v0", robot=robot, **SHORT)
    agent = SOSTrackerAgent.for_env(env)
    obs, info = env.reset(seed=1)
    u = env.unwrapped
    rolls, uncertified = [], 0
    for _ in range(400):
        action, sol = agent.predict(obs, info)
        uncertified += int(not sol.certified)
        obs, _, terminated, truncated, info = env.step(action)
        x = info["pose"].translation[0]
        if abs(x - 6.0) < 0.3:
            rolls.append(abs(info["pose"].rotation[2, 1]))
        if terminated or truncated:
            break
    assert info["is_success"], f"stopped at {info['pose']} after {u.steps} steps"
    assert info["collisions"] == 0 and uncertified == 0
    assert rolls and max(rolls) > np.sin(np.radians(60))  # it rolled to pass the slot
    env.close()


def test_random_policy_behind_the_filter_never_touches():
    env = SafetyFilter(gym.make("SOSNav/Forest3D-v0", **SHORT))
    env.reset(seed=2)
    rng = np.random.default_rng(2)
    high = env.action_space.high.astype(float)
    for _ in range(150):
        _, _, terminated, truncated, info = env.step(rng.uniform(-high, high))
        assert info["certified"] and not info["collision"]
        if terminated or truncated:
            env.reset()
    env.close()


def test_a_general_polynomial_body_behind_the_filter():
    """A body given only by a polynomial (no closed-form support function): the env plans with
    its circumscribed ball (so the 0.4 m gate is refused with the narrowest passage named) and,
    with a gate it fits, the filter keeps it off the trunks."""
    a = (0.25, 0.2, 0.1)
    f = Polynomial({(0, 0, 0): 1.0, (4, 0, 0): -(a[0] ** -4), (0, 4, 0): -(a[1] ** -4), (0, 0, 4): -(a[2] ** -4)})
    body = SemialgebraicSet3D([f])
    with pytest.raises(ConfigError, match="no route for the body"):
        gym.make("SOSNav/Forest3D-v0", robot=body, **SHORT).reset(seed=3)
    wide = {**SHORT, "world_options": {**SHORT["world_options"], "gate_width": 0.9}}
    env = SafetyFilter(gym.make("SOSNav/Forest3D-v0", robot=body, **wide))
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    high = env.action_space.high.astype(float)
    for _ in range(40):
        action = rng.uniform(-high, high)
        action[3] = abs(action[3])  # forwards, into the forest
        _, _, terminated, truncated, info = env.step(action)
        assert info["certified"] and not info["collision"]
        if terminated or truncated:
            env.reset()
    env.close()


def test_tracker_under_sensor_faults_keeps_clear():
    """Range noise and bias (covered by the region's margin) and ghost returns (they only shrink
    the region): still no contact, every command certified."""
    faults = {"range_noise": 0.01, "range_bias": 0.01, "spurious_returns": 40.0}
    env = gym.make("SOSNav/Forest3D-v0", faults=faults, **SHORT)
    agent = SOSTrackerAgent.for_env(env)
    obs, info = env.reset(seed=3)
    assert env.unwrapped.effective_margin > env.unwrapped.region_margin + 0.03  # the declared noise is kept
    for _ in range(400):
        action, sol = agent.predict(obs, info)
        assert sol.certified
        obs, _, terminated, truncated, info = env.step(action)
        assert not info["collision"]
        if terminated or truncated:
            break
    assert info["collisions"] == 0
    env.close()


def test_tracker_with_lost_beams_and_scans_keeps_clear():
    """Half the beams lost and one scan in five: the region comes from the remembered returns
    too, a lost first scan stops the body (nothing known yet), and nothing is touched."""
    faults = {"beam_dropout": 0.5, "scan_blackout": 0.2}
    env = gym.make("SOSNav/Forest3D-v0", faults=faults, **SHORT)
    u = env.unwrapped
    assert u.obstacle_memory
    agent = SOSTrackerAgent.for_env(env)
    obs, info = env.reset(seed=3)
    stops = 0
    for _ in range(500):
        action, sol = agent.predict(obs, info)
        assert sol.certified or info["free_region_status"] == "invalid"
        if info["free_region_status"] == "invalid":
            stops += 1
            assert not np.any(action)
        obs, _, terminated, truncated, info = env.step(action)
        assert not info["collision"]
        if terminated or truncated:
            break
    assert info["is_success"] and info["collisions"] == 0
    # a blacked-out first scan: nothing remembered, so the documented stop
    u.faults = type(u.faults)(scan_blackout=0.999999)
    _, info = env.reset(seed=4)
    assert info["free_region_status"] == "invalid" and not certify(u.robot, info["free_region"]).contained
    env.close()
