"""The fault model, the obstacle memory and the stack that stays certified under faults."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import envs  # noqa: F401  (registers the ids)
from agents import SOSTrackerAgent
from agents.rollout import rollout
from envs import Faults
from envs.fault_injection import CommandPipeline, ScanStream, corrupt_scan
from envs.lidar import LidarScan
from envs.movers import polygon_circle_distance
from envs.obstacle_memory import ObstacleMemory
from sos_safety import ConfigError, Pose2D, se2_exp
from sos_safety.execution import ExecutionModel

# ----------------------------------------------------------------------------------------------
# Bad input: every option named


@pytest.mark.parametrize(
    ("faults", "name"),
    [
        ({"beam_dropout": -0.1}, "beam_dropout"),
        ({"beam_dropout": 1.0}, "beam_dropout"),
        ({"scan_blackout": 1.5}, "scan_blackout"),
        ({"scan_latency": -0.01}, "scan_latency"),
        ({"command_latency": -1}, "command_latency"),
        ({"twist_error": 1.0}, "twist_error"),
        ({"odometry_noise": -0.1}, "odometry_noise"),
        ({"range_noise": float("nan")}, "range_noise"),
        ({"scan_rate": 0}, "scan_rate"),
        ({"spurious_returns": -2}, "spurious_returns"),
        ({"beam_dropuot": 0.1}, "beam_dropuot"),
    ],
)
def test_bad_faults_name_the_option(faults, name):
    with pytest.raises(ConfigError, match=name):
        gym.make("SOSNav/Forest-v0", faults=faults)


def test_scan_rate_above_control_rate_and_legged_faults_are_rejected():
    with pytest.raises(ConfigError, match="scan_rate"):
        gym.make("SOSNav/Forest-v0", faults={"scan_rate": 100.0})
    with pytest.raises(ConfigError, match="push"):
        gym.make("SOSNav/Forest-v0", faults={"push": 3.0})
    with pytest.raises(ConfigError, match="faults must be"):
        gym.make("SOSNav/Forest-v0", faults=[("beam_dropout", 0.1)])


def test_mover_options_are_checked():
    with pytest.raises(ConfigError, match="movers"):
        gym.make("SOSNav/Forest-v0", movers=-1)
    with pytest.raises(ConfigError, match="mover_speed"):
        gym.make("SOSNav/Forest-v0", movers=3, mover_speed=-0.5)
    # A mover that covers more than the memory allows between a scan and the command's end.
    with pytest.raises(ConfigError, match="mover_speed"):
        gym.make("SOSNav/Forest-v0", movers=3, mover_speed=4.0, faults={"scan_latency": 0.1, "scan_rate": 10})


def test_faults_dataclass_round_trip():
    f = Faults.coerce({"beam_dropout": 0.3, "command_latency": 0.04})
    assert f.active == {"beam_dropout": 0.3, "command_latency": 0.04}
    assert Faults.coerce(f) is f and Faults.coerce(None) == Faults()
    assert math.isclose(Faults(scan_rate=10).scan_period(0.02), 0.1)


# ----------------------------------------------------------------------------------------------
# Fault injection, against its definitions


def _scan(n=360, r=3.0):
    angles = np.arange(n) * (2 * math.pi / n) - math.pi
    ranges = np.full(n, r)
    hit = np.ones(n, dtype=bool)
    pts = np.stack([np.cos(angles), np.sin(angles)], axis=1) * r
    return LidarScan(ranges, hit, angles, pts)


def test_dropout_and_blackout_rates():
    rng = np.random.default_rng(0)
    kept = [corrupt_scan(_scan(), Faults(beam_dropout=0.6), rng, 5.0, 0.3).hit.mean() for _ in range(200)]
    assert abs(np.mean(kept) - 0.4) < 0.01
    lost = [not corrupt_scan(_scan(), Faults(scan_blackout=0.2), rng, 5.0, 0.3).hit.any() for _ in range(2000)]
    assert abs(np.mean(lost) - 0.2) < 0.03
    biased = corrupt_scan(_scan(), Faults(range_bias=0.05), rng, 5.0, 0.3)
    assert np.allclose(biased.ranges, 3.05) and np.allclose(np.hypot(*biased.points.T), 3.05)
    ghosts = corrupt_scan(_scan(), Faults(spurious_returns=20), rng, 5.0, 0.3)
    short = ghosts.ranges < 3.0 - 1e-12
    assert 5 <= short.sum() <= 40 and np.all(ghosts.ranges[short] >= 0.3)


def test_scan_stream_latency_and_rate():
    stream = ScanStream(scan_period=0.1, latency=0.05)
    dt, taken, delivered = 0.02, [], []
    for k in range(30):
        now = k * dt
        if stream.due(now):
            stream.push(now, Pose2D(0, 0, 0), 0.0, _scan())
            taken.append(now)
        delivered += [(now, s.taken) for s in stream.deliver(now)]
    assert np.allclose(taken, np.arange(6) * 0.1)
    for now, t in delivered:  # each arrives at the first step at least 0.05 s after it was taken
        assert now - t >= 0.05 - 1e-9 and now - t < 0.05 + dt


def test_command_pipeline_holds_each_command_latency_later():
    pipe = CommandPipeline(latency=0.03)
    dt, executed = 0.02, []
    for k in range(6):
        segments = pipe.segments(k * dt, np.array([float(k + 1), 0.0, 0.0]), dt)
        assert math.isclose(sum(d for _, d in segments), dt)
        executed.append(segments)
        flight = pipe.in_flight((k + 1) * dt)
        assert math.isclose(sum(d for _, d in flight), 0.03)
    # The twist active at time tau is the command given at tau - 0.03 (zero before the first).
    for k, segments in enumerate(executed):
        t = k * dt
        for twist, d in segments:
            mid = t + d / 2
            given_at = math.floor((mid - 0.03) / dt + 1e-9)
            assert twist[0] == (0.0 if given_at < 0 else given_at + 1)
            t += d


# ----------------------------------------------------------------------------------------------
# The obstacle memory


def _memory(**kw):
    n = 360
    angles = np.arange(n) * (2 * math.pi / n) - math.pi
    return ObstacleMemory(beam_angles=angles, beam_spacing=2 * math.pi / n, max_range=5.0, full_circle=True, **kw)


def _wall_scan(x_wall: float, lidar_pose: Pose2D, dropped=None):
    """A scan of the wall x = x_wall (world) from ``lidar_pose``."""
    n = 360
    angles = np.arange(n) * (2 * math.pi / n) - math.pi
    world_dirs = np.stack([np.cos(angles + lidar_pose.yaw), np.sin(angles + lidar_pose.yaw)], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = (x_wall - lidar_pose.x) / world_dirs[:, 0]
    hit = (r > 0) & (r < 5.0)
    if dropped is not None:
        hit &= ~dropped
    ranges = np.where(hit, r, 5.0)
    pts = np.stack([np.cos(angles), np.sin(angles)], axis=1)[hit] * ranges[hit, None]
    return LidarScan(ranges, hit, angles, pts)


def test_dropped_beams_and_lost_scans_never_open_the_memory():
    mem = _memory(trust_no_returns=False, trust_empty_scans=False)
    pose = Pose2D(0, 0, 0)
    mem.add_scan(_wall_scan(2.0, pose), pose, 0.0)
    rng = np.random.default_rng(1)
    mem.add_scan(_wall_scan(2.0, pose, dropped=rng.random(360) < 0.9), pose, 0.02)
    mem.add_scan(_wall_scan(2.0, pose, dropped=np.ones(360, dtype=bool)), pose, 0.04)  # a lost scan
    fused = mem.query(pose, 0.04, 0.06)
    # Every wall direction is still covered (a point within a beam gap of each wall hit).
    wall = _wall_scan(2.0, pose).points
    d = np.min(np.hypot(*(wall[:, None, :] - fused.points[None]).transpose(2, 0, 1)), axis=1)
    assert np.all(d <= 0.5 * 2 * math.pi / 360 * 5.0 + 1e-9)


def test_memory_follows_a_moved_obstacle_and_ages_out():
    mem = _memory(max_age=1.0)
    pose = Pose2D(0, 0, 0)
    mem.add_scan(_wall_scan(1.0, pose), pose, 0.0)
    mem.add_scan(_wall_scan(3.0, pose), pose, 0.02)  # the wall moved away: the beams pass it
    fused = mem.query(pose, 0.02, 0.04)
    assert np.all(fused.points[:, 0] > 2.9)  # the old wall is cleared
    fused = mem.query(pose, 1.5, 1.52)
    assert len(fused.points) == 0  # aged out


def test_memory_drift_bound_covers_odometry_error():
    """A point remembered through noisy odometry lies within its inflation of the truth."""
    rng = np.random.default_rng(3)
    e = 0.05
    mem = _memory(odometry_error=e)
    truth, belief = Pose2D(0, 0, 0), Pose2D(0, 0, 0)
    target = np.array([[2.0, 0.5]])  # a world point
    local = truth.inverse().transform(target)
    mem.add_scan(LidarScan(np.array([np.hypot(*local[0])]), np.array([True]), np.array([0.0]), local), belief, 0.0)
    for _ in range(100):
        step = np.array([0.01, 0.002, 0.02]) * rng.uniform(0.5, 1.0, 3)
        measured = step * (1 + rng.uniform(-e, e, 3))
        truth = truth.compose(se2_exp(step, 1.0))
        belief = belief.compose(se2_exp(measured, 1.0))
        mem.add_motion(measured)
    fused = mem.query(belief, 0.1, 0.12)
    true_local = truth.inverse().transform(target)
    assert np.hypot(*(fused.points[0] - true_local[0])) <= fused.inflation[0] + 1e-12


# ----------------------------------------------------------------------------------------------
# The execution model: the deviation bound against brute force


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-1, 1), st.floats(0.005, 0.04)),
        min_size=1,
        max_size=4,
    ),
    st.floats(0.0, 0.3),
    st.integers(0, 2**31),
)
def test_deviation_bound_holds_for_sampled_errors(pieces, e, seed):
    rng = np.random.default_rng(seed)
    model = ExecutionModel(twist_error=e, body_radius=0.4)
    pieces = [(np.array(p[:3]), p[3]) for p in pieces]
    bound = model.deviation(pieces, 0.0, 0.0, 0.0)
    body = rng.uniform(-0.28, 0.28, (8, 2))  # inside radius 0.4
    for _ in range(20):
        cmd, exe = Pose2D(0, 0, 0), Pose2D(0, 0, 0)
        for twist, d in pieces:
            cmd = cmd.compose(se2_exp(twist, d))
            exe = exe.compose(se2_exp(twist * (1 + rng.uniform(-e, e, 3)), d))
        gap = np.hypot(*(cmd.transform(body) - exe.transform(body)).T).max()
        assert gap <= bound + 1e-12


# ----------------------------------------------------------------------------------------------
# The property: the fused free region never holds a true obstacle at the command's end


def _true_clearance(u, region, t_end: float) -> float:
    """Distance from the believed free region (placed at the true pose) to the true world at
    ``t_end``: static obstacles (circles, box corners sampled on their edges) and movers."""
    V = u.pose.transform(region.vertices)
    world = u.world.map
    best = math.inf
    if len(world.circles):
        best = min(best, float(polygon_circle_distance(V, world.circles[:, :2], world.circles[:, 2]).min()))
    if len(world.boxes):
        corners = world.box_corners()  # (B, 4, 2)
        s = np.linspace(0.0, 1.0, 200)[:, None]
        edges = np.concatenate(
            [corners[:, k, None, :] * (1 - s) + corners[:, (k + 1) % 4, None, :] * s for k in range(4)], axis=1
        ).reshape(-1, 2)
        best = min(best, float(polygon_circle_distance(V, edges, np.zeros(len(edges))).min()))
    if u._movers is not None:
        m = u._movers.state(t_end)
        best = min(best, float(polygon_circle_distance(V, m[:, :2], m[:, 2]).min()))
    return best


@settings(max_examples=10, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    dropout=st.sampled_from([0.0, 0.5]),
    blackout=st.sampled_from([0.0, 0.2]),
    scan_latency=st.sampled_from([0.0, 0.06]),
    scan_rate=st.sampled_from([None, 10.0]),
    movers=st.sampled_from([0, 6]),
    bias=st.sampled_from([0.0, 0.02]),
)
def test_fused_region_never_contains_a_true_obstacle(seed, dropout, blackout, scan_latency, scan_rate, movers, bias):
    faults = {
        "beam_dropout": dropout,
        "scan_blackout": blackout,
        "scan_latency": scan_latency,
        "scan_rate": scan_rate,
        "range_bias": bias,
        "odometry_noise": 0.03,
    }
    env = gym.make("SOSNav/Forest-v0", faults=faults, movers=movers, mover_speed=0.8, length=12.0)
    u = env.unwrapped
    agent = SOSTrackerAgent.for_env(env)
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(150):
        # With beam dropout a single scan's returns can be sparser than the beam spacing the
        # region's margins assume; fused scans fill the gaps within a few tenths of a second
        # (the documented warm-up; a robot that starts moving at once covers 1 cm per step).
        warm = dropout == 0.0 and blackout == 0.0 or u.time >= 0.5
        if info["free_region_status"] == "ok" and warm:
            # No true obstacle, static or moving (where it is when the command ends), inside.
            assert _true_clearance(u, info["free_region"], u.time + u.command_time) >= -1e-9
        action, _ = agent.predict(obs, info)
        if rng.random() < 0.2:  # now and then a random command, certified or not
            action = rng.uniform(-1, 1, 3) * np.array([0.5, 0.5, 1.0])
        obs, _, term, trunc, info = env.step(action)
        if term or trunc:
            break
    env.close()


# ----------------------------------------------------------------------------------------------
# The stack under faults, end to end (short)


@pytest.mark.parametrize(
    "faults",
    [
        {"beam_dropout": 0.6, "scan_blackout": 0.2},
        {"scan_latency": 0.1, "scan_rate": 10, "command_latency": 0.06, "twist_error": 0.15},
    ],
)
def test_tracker_under_faults_keeps_clear(faults):
    env = gym.make("SOSNav/Forest-v0", faults=faults, world_seed=2, length=12.0)
    ep = rollout(env, SOSTrackerAgent.for_env(env), seed=2, max_steps=1500)
    assert ep.metrics["collisions"] == 0 and ep.metrics["max_penetration"] == 0.0
    assert ep.visible_excursions == 0 and ep.false_claims == 0
    assert ep.metrics["path_length"] > 3.0  # it moved
    env.close()


def test_crowd_env_reports_movers_and_never_drives_into_one():
    env = gym.make("SOSNav/Crowd-v0", movers=8)
    ep = rollout(env, SOSTrackerAgent.for_env(env), seed=0, max_steps=1000)
    assert ep.metrics["at_fault_collisions"] == 0
    _, info = env.reset(seed=0)
    assert info["movers"].shape == (8, 5) and np.allclose(info["movers"][:, 2], 0.25)
    assert np.all(np.hypot(info["movers"][:, 3], info["movers"][:, 4]) <= 1.2 + 1e-9)
    env.close()


class _LinearMover:
    """One mover on a straight line at constant velocity (a stand-in for envs.movers.Movers)."""

    def __init__(self, start, velocity, radius=0.25):
        self.start, self.velocity, self.radius = np.asarray(start, float), np.asarray(velocity, float), radius
        self.max_speed = max(float(np.hypot(*self.velocity)), 1e-9)

    def state(self, t):
        p = self.start + t * self.velocity
        return np.array([[p[0], p[1], self.radius, *self.velocity]])

    def positions(self, t):
        return self.state(t)[:, :2]


@pytest.mark.parametrize(
    ("mover_start", "velocity", "action", "at_fault"),
    [
        ((2.0, 4.0), (-1.0, 0.0), (0.0, 0.0, 0.0), False),  # a person walks into the stopped robot
        ((1.6, 4.0), (0.0, 0.0), (0.5, 0.0, 0.0), True),  # the robot drives into a standing person
        ((2.0, 4.0), (-1.0, 0.0), (0.5, 0.0, 0.0), True),  # both move: the robot is moving
    ],
)
def test_mover_contacts_are_judged_on_the_motion_and_blamed_right(mover_start, velocity, action, at_fault):
    env = gym.make("SOSNav/Forest-v0", length=12.0)
    u = env.unwrapped
    env.reset(seed=0, options={"start": (1.0, 4.0, 0.0)})
    u._movers = _LinearMover(mover_start, velocity)
    u._clearance = u._judge_contact_at_rest().clearance
    hit = fault = False
    for _ in range(100):
        _, _, _, _, info = env.step(np.array(action))
        hit |= info["mover_collision"]
        fault |= info["at_fault_collision"]
    assert hit and fault == at_fault
    assert info["mover_collisions"] >= 1 and info["collisions"] >= info["mover_collisions"]
    env.close()


def test_safety_filter_certifies_from_where_the_late_command_takes_effect():
    """Random proposals through the filter with command latency and twist error: no contact, and
    every command certified from the predicted start, by the independent check."""
    from agents.rollout import command_margin
    from sos_safety import SafetyFilter
    from sos_safety.wrappers import execution_model_for_env

    env = SafetyFilter(gym.make("SOSNav/Forest-v0", faults={"command_latency": 0.06, "twist_error": 0.15}, length=12.0))
    u, model = env.unwrapped, execution_model_for_env(env)
    obs, info = env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(300):
        proposal = np.array([0.5, rng.uniform(-0.3, 0.3), rng.uniform(-1.0, 1.0)])
        action = env.action(proposal)
        if np.any(action) and env.last_result.certified:
            in_flight = info["commands_in_flight"]
            region = info["free_region"].transform(model.predicted_start(in_flight))

            def deviation(t, in_flight=in_flight, action=action):
                return model.deviation((*in_flight, (action, t)), 0, 0, 0)

            margin = command_margin(u.robot, region, action, u.control_dt, deviation)
            assert margin >= -1e-3  # within the independent check's piecewise looseness
        obs, _, term, trunc, info = env.step(proposal)
        assert not info["collision"]
        if term or trunc:
            break
    env.close()
