"""The Gymnasium environments: API conformance, determinism, kinematics, sensing, collisions, bad input."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs  # noqa: F401  (registers the ids)
from envs.robots import ROBOT_NAMES, densify
from envs.world_map import WorldMap
from sos_safety import ConfigError, InputError, Polygon, Polytope, Pose2D, certify, se2_exp

IDS = ("SOSNav/LTurn-v0", "SOSNav/Forest-v0")
# A smaller forest keeps the per-test cost low; the default one is exercised in check_env.
SMALL_FOREST = {"length": 12.0, "width": 5.0}


@pytest.mark.parametrize("robot", ROBOT_NAMES)
@pytest.mark.parametrize("env_id", IDS)
def test_check_env_passes(env_id, robot):
    env = gym.make(env_id, robot=robot)
    try:
        # The render check would open a PyBullet GUI window for "human"; rgb_array is tested below.
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


def test_registration_and_interface():
    for env_id in IDS:
        spec = gym.spec(env_id)
        assert isinstance(spec.entry_point, str) and spec.max_episode_steps > 0
    env = gym.make("SOSNav/LTurn-v0", robot="ellipse", control_rate=25.0)
    try:
        u = env.unwrapped
        assert type(u.robot).__name__ == "Ellipse"
        assert u.control_dt == pytest.approx(0.04)
        obs, info = env.reset(seed=0)
        for key in ("pose", "reference", "free_region", "collision", "collisions", "clearance", "timings"):
            assert key in info
        assert isinstance(info["pose"], Pose2D) and isinstance(info["reference"], Pose2D)
        assert isinstance(info["free_region"], Polytope)
        assert info["free_region"].contains(np.zeros((1, 2)))[0]
        # The observation carries the reference and the goal in the body frame.
        n = u._lidar.n_beams
        ref = info["reference"]
        np.testing.assert_allclose(obs[n : n + 4], [ref.x, ref.y, math.cos(ref.yaw), math.sin(ref.yaw)], atol=1e-5)
        goal = info["goal"].relative_to(info["pose"])
        np.testing.assert_allclose(obs[n + 4 : n + 6], [goal.x, goal.y], atol=1e-5)
        # L-turn: the reference is the goal configuration itself.
        assert ref.x == pytest.approx(goal.x) and ref.yaw == pytest.approx(goal.yaw)
    finally:
        env.close()


def test_any_sos_safety_shape_is_accepted():
    shape = Polygon([[0.25, 0.0], [0.0, 0.2], [-0.25, 0.1], [-0.25, -0.1], [0.0, -0.2]])
    env = gym.make("SOSNav/LTurn-v0", robot=shape)
    try:
        assert env.unwrapped.robot is shape
        _, info = env.reset(seed=0)
        assert certify(shape, info["free_region"]).contained
    finally:
        env.close()


def _rollout(env, seed, steps, actions):
    obs, info = env.reset(seed=seed)
    out = [(obs.copy(), info["pose"].as_array())]
    for k in range(steps):
        obs, reward, term, trunc, info = env.step(actions[k])
        out.append((obs.copy(), info["pose"].as_array(), reward, info["collisions"]))
        if term or trunc:
            break
    return out


def _same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        for u, v in zip(x, y, strict=True):
            np.testing.assert_array_equal(u, v)


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_gives_identical_episodes(env_id):
    kwargs = {"lidar_noise": 0.01, **(SMALL_FOREST if "Forest" in env_id else {})}
    actions = np.random.default_rng(5).uniform(-0.5, 0.5, (120, 3))
    env = gym.make(env_id, **kwargs)
    try:
        first = _rollout(env, 7, 120, actions)
        other = _rollout(env, 8, 5, actions)
        second = _rollout(env, 7, 120, actions)
    finally:
        env.close()
    _same(first, second)
    if "Forest" in env_id:  # a different seed draws a different forest
        assert not np.array_equal(first[0][0], other[0][0])


def test_several_envs_in_one_process_do_not_interfere():
    actions = np.random.default_rng(1).uniform(-0.5, 0.5, (60, 3))
    alone = gym.make("SOSNav/Forest-v0", **SMALL_FOREST)
    try:
        reference = _rollout(alone, 3, 60, actions)
    finally:
        alone.close()
    a = gym.make("SOSNav/Forest-v0", **SMALL_FOREST)
    b = gym.make("SOSNav/LTurn-v0")
    try:
        assert a.unwrapped._scene.client != b.unwrapped._scene.client
        a_out = [a.reset(seed=3)]
        b.reset(seed=0)
        steps = []
        for k in range(60):
            steps.append(a.step(actions[k]))
            b.step(actions[::-1][k])
        replay = [(a_out[0][0], a_out[0][1]["pose"].as_array())]
        replay += [(s[0], s[4]["pose"].as_array(), s[1], s[4]["collisions"]) for s in steps]
    finally:
        a.close()
        b.close()
    _same(reference, replay)


def test_actions_are_integrated_exactly_and_clipped_componentwise():
    env = gym.make("SOSNav/LTurn-v0")
    try:
        _, info = env.reset(seed=0)
        u = env.unwrapped
        start = info["pose"]
        twist = np.array([0.3, -0.1, 0.7])
        _, _, _, _, info = env.step(twist)
        expected = start.compose(se2_exp(twist, u.control_dt))
        np.testing.assert_allclose(info["pose"].as_array(), expected.as_array(), atol=1e-12)
        # Outside the box: each component is clipped to its bound.
        before = info["pose"]
        _, _, _, _, info = env.step(np.array([3.0, -2.0, 9.0]))
        clipped = np.array([u.v_max, -u.v_max, u.omega_max])
        np.testing.assert_allclose(info["pose"].as_array(), before.compose(se2_exp(clipped, u.control_dt)).as_array())
        np.testing.assert_allclose(env.unwrapped.twist, clipped)
    finally:
        env.close()


@pytest.mark.parametrize("bad", [[np.nan, 0, 0], [0, np.inf, 0], [0, 0, -np.inf]])
def test_non_finite_actions_raise(bad):
    env = gym.make("SOSNav/LTurn-v0")
    try:
        env.reset(seed=0)
        with pytest.raises(InputError, match="NaN or inf"):
            env.step(np.array(bad, dtype=float))
        with pytest.raises(InputError, match="shape"):
            env.step(np.zeros(2))
    finally:
        env.close()


@pytest.mark.parametrize(
    ("env_id", "kwargs", "name"),
    [
        ("SOSNav/LTurn-v0", {"robot": "square"}, "robot"),
        ("SOSNav/LTurn-v0", {"control_rate": 0}, "control_rate"),
        ("SOSNav/LTurn-v0", {"v_max": -1.0}, "v_max"),
        ("SOSNav/LTurn-v0", {"lidar_beams": 2}, "lidar_beams"),
        ("SOSNav/LTurn-v0", {"lidar_range": float("nan")}, "lidar_range"),
        ("SOSNav/LTurn-v0", {"lidar_noise": -0.1}, "lidar_noise"),
        ("SOSNav/LTurn-v0", {"region_margin": -0.01}, "region_margin"),
        ("SOSNav/LTurn-v0", {"corridor_width": 0.1}, "corridor_width"),
        ("SOSNav/LTurn-v0", {"render_mode": "video"}, "render_mode"),
        ("SOSNav/Forest-v0", {"density": (-1.0, 0.5)}, "density"),
        ("SOSNav/Forest-v0", {"tree_radius": (0.3, 0.1)}, "tree_radius"),
        ("SOSNav/Forest-v0", {"min_gap": 0.0}, "min_gap"),
        ("SOSNav/Forest-v0", {"world_seed": "abc"}, "world_seed"),
    ],
)
def test_invalid_options_name_the_option(env_id, kwargs, name):
    with pytest.raises(ConfigError, match=name):
        gym.make(env_id, **kwargs)


def test_collisions_are_counted_once_per_contact_onset():
    env = gym.make("SOSNav/LTurn-v0", robot="rectangle")
    try:
        _, info = env.reset(seed=0)
        assert info["collisions"] == 0 and info["clearance"] > 0
        counts, contact = [], []
        for _ in range(25):  # drive into the wall beside the start (0.19 m away) and keep pushing
            _, reward, term, _, info = env.step(np.array([0.0, 0.5, 0.0]))
            counts.append(info["collisions"])
            contact.append(info["clearance"] <= 0)
            if info["collision"]:
                assert info["reward_terms"]["collision"] < 0
        assert any(contact) and counts[-1] == 1
        for _ in range(30):  # back off, then touch again: a second onset
            _, _, _, _, info = env.step(np.array([0.0, -0.5, 0.0]))
        assert info["clearance"] > 0
        for _ in range(30):
            _, _, _, _, info = env.step(np.array([0.0, 0.5, 0.0]))
        assert info["collisions"] == 2
    finally:
        env.close()
    env = gym.make("SOSNav/LTurn-v0", terminate_on_collision=True)
    try:
        env.reset(seed=0)
        for _ in range(25):
            _, _, term, _, info = env.step(np.array([0.0, 0.5, 0.0]))
            if term:
                break
        assert term and info["collision"] and not info["is_success"]
    finally:
        env.close()


def test_clearance_matches_geometry():
    env = gym.make("SOSNav/LTurn-v0", robot="rectangle")
    try:
        _, info = env.reset(seed=0)
        u = env.unwrapped
        # Start at y = w/2 = 0.34 facing +x: 0.34 - 0.15 to both long walls; PyBullet keeps a
        # 1 mm convex margin, so it may report up to 1 mm less.
        assert info["clearance"] == pytest.approx(0.34 - 0.15, abs=1.5e-3)
        assert info["clearance"] <= 0.34 - 0.15 + 1e-9
        for _ in range(25):
            _, _, _, _, info = env.step(np.array([0.3, 0.1, 0.4]))
        pose = info["pose"]
        boundary = pose.transform(u.robot.vertices)
        edges = densify(boundary, 400)
        true = u.world.map.distance(edges).min()
        assert info["clearance"] == pytest.approx(true, abs=1.5e-3)
    finally:
        env.close()


def _cast(world: WorldMap, origin: np.ndarray, angles: np.ndarray, max_range: float) -> np.ndarray:
    """Exact first hit of each ray: quadratic for circles, slabs for (rotated) boxes."""
    D = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    best = np.full(len(D), max_range)
    for x, y, r in world.circles:
        rel = origin - (x, y)
        b = D @ rel
        disc = b * b - (rel @ rel - r * r)
        hit = np.where(disc >= 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
        best = np.minimum(best, np.where(hit >= 0, hit, np.inf))
    for x, y, hx, hy, yaw in world.boxes:
        c, s = math.cos(yaw), math.sin(yaw)
        o = np.array([[c, s], [-s, c]]) @ (origin - (x, y))
        d = D @ np.array([[c, -s], [s, c]])
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (np.array([-hx, -hy]) - o) / d
            t2 = (np.array([hx, hy]) - o) / d
        near = np.nanmax(np.minimum(t1, t2), axis=1)
        far = np.nanmin(np.maximum(t1, t2), axis=1)
        best = np.minimum(best, np.where((near <= far) & (near >= 0), near, np.inf))
    return best


def test_lidar_matches_analytic_ray_casting():
    env = gym.make("SOSNav/Forest-v0", **SMALL_FOREST)
    try:
        _, info = env.reset(seed=11)
        u = env.unwrapped
        pose = info["pose"]
        scan = u._lidar.scan(pose)
        world: WorldMap = u.world.map
        t = _cast(world, pose.translation, scan.angles + pose.yaw, u.lidar_range)
        # Bullet reports hits up to about 1 mm before the exact surface (its collision margin),
        # never after it; a grazing beam the exact caster misses may hit within that margin.
        assert np.all(scan.ranges <= t + 1e-6)
        assert np.mean(np.abs(scan.ranges - t) < 2e-3) > 0.97
        world_hits = pose.transform(scan.points)
        assert np.all(np.abs(world.distance(world_hits)) < 2e-3)
        hit = scan.hit
        np.testing.assert_allclose(
            scan.points, scan.ranges[hit, None] * np.stack([np.cos(scan.angles[hit]), np.sin(scan.angles[hit])], 1)
        )
    finally:
        env.close()


def test_reward_terms_sum_to_the_reward_and_progress_is_path_advance():
    env = gym.make("SOSNav/Forest-v0", **SMALL_FOREST)
    try:
        _, info = env.reset(seed=2)
        p0 = info["pose"].x
        _, reward, _, _, info = env.step(np.array([0.5, 0.0, 0.0]))
        assert reward == pytest.approx(sum(info["reward_terms"].values()))
        # Along the straight global path (the x axis), progress is the advance in x.
        assert info["reward_terms"]["progress"] == pytest.approx(info["pose"].x - p0)
        assert info["reward_terms"]["time"] == pytest.approx(-0.1 * env.unwrapped.control_dt)
    finally:
        env.close()


def test_human_render_without_a_display_raises_a_clear_error(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(ConfigError, match="display"):
        gym.make("SOSNav/LTurn-v0", render_mode="human")


def test_rgb_render_draws_the_scene():
    env = gym.make("SOSNav/LTurn-v0", render_mode="rgb_array")
    try:
        env.reset(seed=0)
        img = env.render()
        assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
        assert len(np.unique(img.reshape(-1, 3), axis=0)) > 4  # floor, walls, robot, region, ...
    finally:
        env.close()


def test_forest_world_facts():
    from envs.worlds import forest_world

    robot = Polygon.rectangle()
    world = forest_world(np.random.default_rng(4), robot)
    C = world.map.circles
    assert world.facts["narrowest_gap"] >= 0.4 - 1e-9
    d = np.hypot(*(C[:, None, :2] - C[None, :, :2]).transpose(2, 0, 1)) - C[:, None, 2] - C[None, :, 2]
    np.fill_diagonal(d, np.inf)
    assert d.min() >= 0.4 - 1e-9
    # Density rises along the path: more trees in the last third than in the first.
    x = C[:, 0]
    assert (x > 24).sum() > (x < 12).sum()
    assert world.map.bounds == (0.0, 36.0, 0.0, 8.0)
    again = forest_world(np.random.default_rng(4), robot)
    np.testing.assert_array_equal(again.map.circles, C)


def test_world_seed_fixes_the_forest():
    env = gym.make("SOSNav/Forest-v0", world_seed=3, **SMALL_FOREST)
    try:
        env.reset(seed=0)
        first = env.unwrapped.world.map.circles.copy()
        env.reset(seed=1)
        np.testing.assert_array_equal(env.unwrapped.world.map.circles, first)
    finally:
        env.close()
