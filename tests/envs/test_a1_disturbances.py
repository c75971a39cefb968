"""The A1's physical faults (envs.a1.disturbances): the push schedule's statistics, the payload,
the ground friction (Bullet's product rule, checked on a sliding box), and a short walk of
SOSNav/IndoorA1-v0 under pushes, payload and low friction."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pybullet as p
import pybullet_data
import pytest

import envs  # noqa: F401
from agents import SOSTrackerAgent
from envs.a1 import A1Robot, A1Simulation
from envs.a1.disturbances import PushSchedule, apply_payload, contact_friction, set_ground_friction
from envs.faults import Faults


@pytest.fixture
def client():
    c = p.connect(p.DIRECT)
    p.setGravity(0.0, 0.0, -9.81, physicsClientId=c)
    yield c
    p.disconnect(c)


def _pushes(schedule: PushSchedule, duration: float, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step the schedule over ``duration`` s: the start times and forces of the steps that carry
    pushes, and how many pushes each carries."""
    times, forces, counts = [], [], []
    for k in range(int(round(duration / dt))):
        before = schedule.count
        f = schedule.due(k * dt, dt)
        if f is not None:
            times.append(k * dt)
            forces.append(f)
            counts.append(schedule.count - before)
    return np.array(times), np.array(forces), np.array(counts, dtype=int)


# ------------------------------------------------------------------------------ push schedule
def test_push_schedule_impulse_direction_and_interval_statistics():
    from scipy import stats

    dt, impulse, mean, duration = 0.005, 3.0, 2.0, 6000.0
    schedule = PushSchedule(impulse, mean)
    schedule.reset(np.random.default_rng(0))
    times, forces, counts = _pushes(schedule, duration, dt)
    assert counts.sum() == schedule.count and np.all(counts >= 1)
    # Mean interval 2 s: 3000 pushes expected (standard deviation 55).
    assert abs(duration / schedule.count - mean) < 0.12
    # A step with one push carries exactly its impulse, horizontally (a few steps carry two).
    single = counts == 1
    assert single.mean() > 0.99
    np.testing.assert_allclose(np.linalg.norm(forces[single], axis=1) * dt, impulse, rtol=1e-12)
    assert np.all(forces[:, 2] == 0.0)
    # Exponential intervals (between the steps that carry pushes; 5 ms steps against 2 s).
    intervals = np.diff(times[single])
    assert stats.kstest(intervals, "expon", args=(0.0, mean)).pvalue > 1e-3
    # Uniform directions: the mean unit vector vanishes and the angles pass a KS test.
    unit = forces[single, :2] / np.linalg.norm(forces[single, :2], axis=1, keepdims=True)
    assert np.all(np.abs(unit.mean(axis=0)) < 0.05)
    angles = np.arctan2(unit[:, 1], unit[:, 0]) % (2 * math.pi)
    assert stats.kstest(angles, "uniform", args=(0.0, 2 * math.pi)).pvalue > 1e-3


def test_push_schedule_is_reproducible_and_draws_nothing_without_pushes():
    a, b = PushSchedule(3.0, 0.5), PushSchedule(3.0, 0.5)
    a.reset(np.random.default_rng(7))
    b.reset(np.random.default_rng(7))
    ta, fa, _ = _pushes(a, 20.0, 0.002)
    tb, fb, _ = _pushes(b, 20.0, 0.002)
    np.testing.assert_array_equal(ta, tb)
    np.testing.assert_array_equal(fa, fb)
    rng = np.random.default_rng(3)
    state = rng.bit_generator.state
    off = PushSchedule(0.0, 2.0)
    off.reset(rng)
    assert _pushes(off, 10.0, 0.002)[0].size == 0 and off.count == 0
    assert rng.bit_generator.state == state  # nominal episodes keep the env's random stream


def test_push_schedule_sums_pushes_that_share_a_step_and_checks_input():
    s = PushSchedule(1.0, 1e-4)  # far more than one push per 0.01 s step
    s.reset(np.random.default_rng(1))
    f = s.due(0.0, 0.01)
    assert s.count > 10 and np.linalg.norm(f) * 0.01 <= s.count * 1.0 + 1e-9
    with pytest.raises(RuntimeError):
        PushSchedule(1.0, 1.0).due(10.0, 0.01)  # before reset
    for bad in ((-1.0, 1.0), (1.0, 0.0), (math.nan, 1.0)):
        with pytest.raises(ValueError):
            PushSchedule(*bad)


# ------------------------------------------------------------------------------ payload, friction
def test_payload_adds_trunk_mass_and_keeps_its_centre_of_mass(client):
    robot = A1Robot(client)
    before = p.getDynamicsInfo(robot.body, -1, physicsClientId=client)
    assert apply_payload(client, robot.body, 0.0) == pytest.approx(before[0])
    assert apply_payload(client, robot.body, 5.0) == pytest.approx(before[0] + 5.0)
    after = p.getDynamicsInfo(robot.body, -1, physicsClientId=client)
    assert after[0] == pytest.approx(before[0] + 5.0)
    np.testing.assert_allclose(after[2], np.array(before[2]) * (before[0] + 5.0) / before[0], rtol=1e-9)
    np.testing.assert_allclose(after[3], before[3], atol=1e-12)  # the centre of mass stays
    with pytest.raises(ValueError):
        apply_payload(client, robot.body, -1.0)


def test_ground_friction_is_the_foot_floor_coefficient(client):
    floor = p.loadURDF(f"{pybullet_data.getDataPath()}/plane.urdf", physicsClientId=client)
    robot = A1Robot(client, foot_friction=2.0)
    assert set_ground_friction(client, floor, robot.body, 0.5) == pytest.approx(0.25)
    assert p.getDynamicsInfo(floor, -1, physicsClientId=client)[1] == pytest.approx(0.25)
    for toe in robot.toe_link_ids:
        assert contact_friction(client, robot.body, toe, floor, -1) == pytest.approx(0.5)
    with pytest.raises(ValueError):
        set_ground_friction(client, floor, robot.body, 0.0)


def test_bullet_multiplies_friction_coefficients(client):
    """A box (friction 2) sliding on the floor set for mu = 0.5 decelerates at 0.5 g."""
    p.setPhysicsEngineParameter(fixedTimeStep=1 / 500, physicsClientId=client)
    floor = p.loadURDF(f"{pybullet_data.getDataPath()}/plane.urdf", physicsClientId=client)
    shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.1, 0.1, 0.05], physicsClientId=client)
    box = p.createMultiBody(1.0, shape, basePosition=[0, 0, 0.05], physicsClientId=client)
    p.changeDynamics(box, -1, lateralFriction=2.0, linearDamping=0.0, angularDamping=0.0, physicsClientId=client)
    set_ground_friction(client, floor, box, 0.5, foot_links=[-1])
    for _ in range(50):
        p.stepSimulation(physicsClientId=client)
    p.resetBaseVelocity(box, [2.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=client)
    p.stepSimulation(physicsClientId=client)
    v0 = p.getBaseVelocity(box, physicsClientId=client)[0][0]
    for _ in range(100):  # 0.2 s, still sliding (2 m/s needs 0.41 s to stop)
        p.stepSimulation(physicsClientId=client)
    v1 = p.getBaseVelocity(box, physicsClientId=client)[0][0]
    assert (v0 - v1) / 0.2 == pytest.approx(0.5 * 9.81, rel=0.05)


# ------------------------------------------------------------------------------ the gait
def test_mass_estimate_stays_at_the_urdf_mass_without_load():
    with A1Simulation() as sim:
        sim.reset()
        for _ in range(1000):
            sim.step()
        assert sim.controller.mass_estimate == sim.robot.mass  # the nominal gait is unchanged


def test_short_walk_under_pushes_payload_and_low_friction():
    faults = Faults(push=3.0, push_interval=0.5, payload=5.0, friction=0.5)
    env = gym.make("SOSNav/IndoorA1-v0", faults=faults)
    try:
        u = env.unwrapped
        agent = SOSTrackerAgent.for_env(env)
        obs, info = env.reset(seed=0)
        trunk = p.getDynamicsInfo(u.a1.body, -1, physicsClientId=u._scene.client)[0]
        assert trunk == pytest.approx(u.a1.trunk_mass + 5.0)
        assert p.getDynamicsInfo(u.floor_id, -1, physicsClientId=u._scene.client)[1] == pytest.approx(0.5)
        assert info["pushes"] == 0  # none while standing up and settling
        for _ in range(250):  # 5 s
            action, _ = agent.predict(obs, info)
            obs, _, terminated, truncated, info = env.step(action)
            assert info["falls"] == 0
            if terminated or truncated:
                break
        assert info["pushes"] >= 4
        assert u.gait.mass_estimate > u.a1.mass + 3.0  # the load is found
        assert abs(info["trunk_height"] - u.gait.gains.body_height) < 0.03
    finally:
        env.close()
