"""Checks of the footprint-aware sampling baselines (DWA, MPPI) and their local costmap.

Truths used: brute-force distances between the footprint outline and the points, the SE(2)
exponential of :mod:`sos_safety`, exact point-in-polygon tests, and the limits themselves.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import envs  # noqa: F401  (registers the ids)
from agents import DWAAgent, DWAParams, MPPIAgent, MPPIParams
from agents.costmap import LocalCostmap, footprint_outline, inflation_cost, integrate_twists
from agents.sampling import LocalView, path_distance
from sos_safety import Ellipse, InputError, Polygon, Pose2D, se2_exp

N_BEAMS = 360
ANGLES = -math.pi + 2 * math.pi * np.arange(N_BEAMS) / N_BEAMS
LOW, HIGH = np.array([-0.5, -0.5, -1.0]), np.array([0.5, 0.5, 1.0])


def rectangle() -> Polygon:
    return Polygon(np.array([[0.315, 0.15], [-0.315, 0.15], [-0.315, -0.15], [0.315, -0.15]]))


def inside_rectangle(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Exact: which world points lie inside the 0.63 x 0.3 rectangle at ``pose``."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    d = points - pose[:2]
    bx, by = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
    return (np.abs(bx) <= 0.315) & (np.abs(by) <= 0.15)


def wall_view(x: float, twist=(0.0, 0.0, 0.0), reference=(2.0, 0.0, 0.0)) -> LocalView:
    """A wall of points across the way at ``x`` metres ahead, the reference beyond it."""
    ys = np.linspace(-1.5, 1.5, 121)
    pts = np.stack([np.full_like(ys, x), ys], axis=1)
    ref = Pose2D(*reference)
    return LocalView(pts, ref, np.array([[0.0, 0.0], ref.translation]), Pose2D(10.0, 0.0, 0.0), np.array(twist, float))


# ----------------------------------------------------------------------------------------------
# costmap


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_costmap_clearance_against_brute_force(seed):
    rng = np.random.default_rng(seed)
    robot = rectangle()
    cm = LocalCostmap(robot, resolution=0.025, half_size=2.0, spacing=0.05, cutoff=0.5)
    points = rng.uniform(-1.8, 1.8, size=(rng.integers(1, 60), 2))
    cm.update(points)
    poses = np.column_stack([rng.uniform(-1, 1, 50), rng.uniform(-1, 1, 50), rng.uniform(-math.pi, math.pi, 50)])
    got = cm.clearance(poses)
    for pose, g in zip(poses, got, strict=True):
        c, s = math.cos(pose[2]), math.sin(pose[2])
        outline = cm.outline @ np.array([[c, s], [-s, c]]) + pose[:2]
        exact = float(np.min(np.linalg.norm(outline[:, None, :] - points[None, :, :], axis=2)))
        # the field is the distance to some return: never below the exact value, at most 2 sqrt 2 cells above
        assert g >= min(exact, 0.5) - 1e-5
        assert g <= min(exact + 2 * math.sqrt(2) * 0.025, 0.5) + 1e-5


def test_outline_spacing_and_shape():
    robot = rectangle()
    B = footprint_outline(robot, 0.05)
    gaps = np.linalg.norm(np.roll(B, -1, axis=0) - B, axis=1)
    assert gaps.max() <= 0.05 + 1e-12
    assert np.all(np.isin(robot.vertices.round(9), B.round(9)).all(axis=1))  # corners kept
    E = footprint_outline(Ellipse((0.4, 0.2)), 0.05)
    assert np.allclose((E[:, 0] / 0.4) ** 2 + (E[:, 1] / 0.2) ** 2, 1.0)
    assert np.linalg.norm(np.roll(E, -1, axis=0) - E, axis=1).max() <= 0.05
    with pytest.raises(InputError):
        footprint_outline(robot, 0.0)


def test_inflation_cost_is_monotone_and_lethal_inside_padding():
    d = np.linspace(0.0, 0.6, 200)
    c = inflation_cost(d, 0.03, 0.33, 3.0)
    assert np.all(np.diff(c) <= 0)
    assert np.all(c[d < 0.03] == 254.0) and np.all(c[d >= 0.33] == 0.0)


@settings(max_examples=30, deadline=None)
@given(
    vx=st.floats(-0.5, 0.5),
    vy=st.floats(-0.5, 0.5),
    w=st.floats(-1.0, 1.0),
    dt=st.floats(0.01, 0.2),
)
def test_integrate_twists_is_the_se2_exponential(vx, vy, w, dt):
    twists = np.array([[[vx, vy, w], [-vy, vx, -w], [vx, 0.0, 0.5 * w]]])
    poses = integrate_twists(twists, dt)[0]
    pose = Pose2D(0.0, 0.0, 0.0)
    for k in range(3):
        pose = pose.compose(se2_exp(twists[0, k], dt))
        assert poses[k, :2] == pytest.approx(pose.translation, abs=1e-12)
        assert math.remainder(poses[k, 2] - pose.yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)


def test_path_distance_closed_form():
    path = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]])
    q = np.array([[1.0, 0.5], [3.0, 1.0], [-1.0, 0.0], [2.5, 3.0]])
    assert path_distance(q, path) == pytest.approx([0.5, 1.0, 1.0, math.hypot(0.5, 1.0)])


# ----------------------------------------------------------------------------------------------
# DWA


def dwa(**params) -> DWAAgent:
    return DWAAgent(rectangle(), ANGLES, 5.0, LOW, HIGH, DWAParams(**params), control_dt=0.02)


@settings(max_examples=50, deadline=None)
@given(vx=st.floats(-0.5, 0.5), vy=st.floats(-0.5, 0.5), w=st.floats(-1.0, 1.0))
def test_dynamic_window_respects_the_limits(vx, vy, w):
    agent = dwa()
    u0 = np.array([vx, vy, w])
    V = agent.window(u0)
    p = agent.params
    reach = np.array([p.acc_lim_xy, p.acc_lim_xy, p.acc_lim_theta]) / p.rate_hz
    assert np.all(V >= LOW - 1e-12) and np.all(V <= HIGH + 1e-12)
    assert np.all(np.hypot(V[:, 0], V[:, 1]) <= 0.5 + 1e-9)
    moving = np.any(V != 0.0, axis=1)  # the zero twist (braking) is always offered
    assert np.all(np.abs(V[moving] - u0) <= reach + 1e-9)
    assert np.any(~moving)


def test_dwa_rejects_every_footprint_colliding_trajectory():
    agent = dwa()
    view = wall_view(0.8, twist=(0.5, 0.0, 0.0))
    agent.costmap.update(view.points)
    action, diag = agent.choose(view)
    assert diag.status == "ok" and diag.rejected > 0
    # the chosen twist, held for the whole simulated horizon, keeps every wall point out of the body
    for t in np.linspace(0.0, agent.params.sim_time, 171):
        pose = se2_exp(action, t)
        assert not inside_rectangle(view.points, np.array([pose.x, pose.y, pose.yaw])).any()
    # and the colliding fast straight-ahead twist is never chosen, though the critics prefer it
    assert action[0] < 0.5 - 1e-9


def test_dwa_with_no_valid_trajectory_stops():
    agent = dwa(acc_lim_xy=0.1, acc_lim_theta=0.1)  # cannot brake in time
    view = wall_view(0.5, twist=(0.5, 0.0, 0.0))
    agent.costmap.update(view.points)
    # remove the braking sample's room: a wall inside the stopping reach of every sample but zero
    action, diag = agent.choose(view)
    if diag.status == "ok":  # only the zero twist survives
        assert np.allclose(action, 0.0)
    else:
        assert diag.status == "no_valid_trajectory" and np.allclose(action, 0.0)


def test_dwa_critic_signs():
    agent = dwa()
    view = wall_view(50.0)  # nothing near
    end = np.array([[1.0, 0.0, 0.0], [0.5, 0.0, 0.0], [1.0, 0.5, 0.0], [1.0, 0.0, 1.0]])
    s = agent.partial_scores(view, end)
    assert s["goal_dist"][0] < s["goal_dist"][1]  # nearer the reference scores lower
    assert s["path_dist"][0] < s["path_dist"][2]  # off the path scores higher
    assert s["goal_align"][0] < s["goal_align"][3]  # facing away from the reference scores higher
    assert all(np.all(v >= 0) for v in s.values())


def test_dwa_oscillation_critic_forbids_flipping_back():
    agent = dwa()
    odom = np.zeros(3)
    agent._update_oscillation(np.array([0.3, 0.0, 0.0]), odom)
    agent._update_oscillation(np.array([-0.1, 0.0, 0.0]), odom)  # flipped x
    V = np.array([[0.2, 0.0, 0.0], [-0.2, 0.0, 0.0], [0.0, 0.0, 0.0]])
    assert agent._allowed(V).tolist() == [False, True, True]
    agent._update_oscillation(np.array([-0.1, 0.0, 0.0]), odom + np.array([0.06, 0.0, 0.0]))  # moved: reset
    assert agent._allowed(V).all()


def test_dwa_params_are_checked():
    with pytest.raises(InputError, match="sim_time"):
        DWAParams(sim_time=0.0)
    with pytest.raises(InputError, match="padding"):
        DWAParams(padding=float("nan"))


# ----------------------------------------------------------------------------------------------
# MPPI


def mppi(seed: int = 0, **params) -> MPPIAgent:
    return MPPIAgent(rectangle(), ANGLES, 5.0, LOW, HIGH, MPPIParams(**params), control_dt=0.02, seed=seed)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_mppi_motion_model_respects_the_limits(seed):
    agent = mppi(batch_size=50, time_steps=20)
    rng = np.random.default_rng(seed)
    u0 = rng.uniform(LOW, HIGH) * np.array([0.7, 0.7, 1.0])
    V = agent.apply_limits(rng.normal(0.0, 1.0, (50, 20, 3)), u0)
    p = agent.params
    acc = np.array([p.ax_max, p.ay_max, p.az_max]) * p.model_dt
    assert np.all(V >= LOW - 1e-12) and np.all(V <= HIGH + 1e-12)
    assert np.all(np.hypot(V[..., 0], V[..., 1]) <= 0.5 + 1e-9)
    prev = np.concatenate([np.broadcast_to(u0, (50, 1, 3)), V[:, :-1]], axis=1)
    assert np.all(np.abs(V - prev) <= acc + 1e-9)


def test_mppi_weights_out_colliding_trajectories():
    agent = mppi()
    view = wall_view(0.9)
    agent.costmap.update(view.points)
    rng = np.random.default_rng(1)
    V = agent.apply_limits(rng.normal(0.3, 0.3, (200, agent.params.time_steps, 3)), np.zeros(3))
    poses = integrate_twists(V, agent.params.model_dt)
    cost, colliding = agent.costs(view, V, poses)
    # independent truth: a trajectory collides iff a checked pose holds a wall point inside the body
    step = agent.params.trajectory_point_step
    truth = np.array(
        [any(inside_rectangle(view.points, pose).any() for pose in traj[step - 1 :: step]) for traj in poses]
    )
    assert truth.any() and (~truth).any()
    assert np.all(colliding[truth])  # every true collision is caught
    assert np.all(cost[colliding] >= agent.params.collision_cost)
    w = np.exp(-(cost - cost.min()) / agent.params.temperature)
    w /= w.sum()
    assert w[colliding].sum() < 1e-100


def test_mppi_critic_signs():
    agent = mppi(batch_size=1, time_steps=10)
    view = wall_view(50.0)
    straight = np.tile([0.5, 0.0, 0.0], (1, 10, 1))
    sideways = np.tile([0.0, 0.5, 0.0], (1, 10, 1))
    spinning = np.tile([0.5, 0.0, 1.0], (1, 10, 1))
    agent.costmap.update(view.points)
    dt = agent.params.model_dt
    costs = [agent.costs(view, V, integrate_twists(V, dt))[0][0] for V in (straight, sideways, spinning)]
    assert costs[0] < costs[1]  # towards the reference beats away from it
    assert costs[0] < costs[2]  # spinning costs (twirling, heading)
    near = wall_view(0.5)  # about 0.16 m of clearance: inside the inflation radius
    agent.costmap.update(near.points)
    slow = np.tile([0.05, 0.0, 0.0], (1, 10, 1))
    c_near = agent.costs(near, slow, integrate_twists(slow, agent.params.model_dt))[0][0]
    agent.costmap.update(view.points)
    c_far = agent.costs(view, slow, integrate_twists(slow, agent.params.model_dt))[0][0]
    assert c_near > c_far  # the same motion nearer an obstacle costs more


def lturn_actions(agent, steps: int = 60) -> np.ndarray:
    env = gym.make("SOSNav/LTurn-v0")
    agent.reset()
    obs, info = env.reset(seed=0)
    actions = []
    for _ in range(steps):
        a, _ = agent.predict(obs, info)
        actions.append(a)
        obs, *_, info = env.step(a)
    env.close()
    return np.array(actions)


def test_mppi_is_deterministic_with_a_seed_and_dwa_always():
    env = gym.make("SOSNav/LTurn-v0")
    m0, m0b, m1 = (MPPIAgent.for_env(env, seed=s, batch_size=200) for s in (0, 0, 1))
    a, b, c = lturn_actions(m0), lturn_actions(m0b), lturn_actions(m1)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    d = DWAAgent.for_env(env)
    assert np.array_equal(lturn_actions(d), lturn_actions(d))
    env.close()


@pytest.mark.parametrize("method", ["dwa", "mppi"])
def test_registered_and_runs_in_the_box(method):
    from agents.rollout import rollout
    from sos_nav.evaluation import METHODS

    env = gym.make("SOSNav/LTurn-v0")
    agent = METHODS[method][1](env)
    ep = rollout(env, agent, seed=0, max_steps=40)
    assert ep.steps == 40 and ep.metrics["collisions"] == 0
    assert set(ep.statuses) <= {"ok", "held", "no_valid_trajectory", "all_in_collision"}
    assert ep.false_claims == 0  # they never claim a certificate
    env.close()
