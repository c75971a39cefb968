"""``physics="analytic"``: the PyBullet-free single env runs the same episodes as the PyBullet one.

Same seed, same actions. What must agree and why:

* poses (and odometry) exactly: the kinematic robot integrates the actions on SE(2), whatever
  the backend, and every rng draw (faults, noise, movers) happens in the same order;
* contact: the closed-form clearance is Bullet's to 1e-9 m when apart for the rectangle
  (tests/envs/test_analytic_scene.py), and of the same sign in penetration, so the collision
  counts, onsets, success and termination agree, and the clearances agree wherever positive;
* lidar ranges: Bullet's lie between the entries into the world grown and shrunk by its 1 cm
  ray tolerance (tests/envs/test_raycast.py), ours at the world itself; with the closed-form
  lidar put into the PyBullet env as well, the two episodes are identical in every observation.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401
from envs.raycast import BULLET_RAY_TOLERANCE, AnalyticLidar, cast_rays
from sos_safety import ConfigError

SMALL_FOREST = {"length": 12.0, "width": 5.0}


def _actions(n: int, seed: int) -> np.ndarray:
    """Forward drives with turns, some straight into obstacles (collisions happen)."""
    rng = np.random.default_rng(seed)
    a = np.zeros((n, 3))
    a[:, 0] = rng.choice([0.5, 0.3, 0.0, -0.2], n, p=[0.5, 0.3, 0.1, 0.1])
    a[:, 1] = rng.uniform(-0.2, 0.2, n)
    a[:, 2] = np.repeat(rng.uniform(-1.0, 1.0, n // 25 + 1), 25)[:n]
    return a


def _forward(n: int, seed: int) -> np.ndarray:
    """Mostly forward with gentle turns: in the forest this runs into trees."""
    a = _actions(n, seed)
    a[:, 0] = np.abs(a[:, 0]) + 0.2
    a[:, 2] *= 0.3
    return a


def _run(env_id: str, seed: int, actions: np.ndarray, **kwargs):
    env = gym.make(env_id, **kwargs)
    try:
        obs, info = env.reset(seed=seed)
        out = [(obs, 0.0, False, False, info)]
        for a in actions:
            obs, r, term, trunc, info = env.step(a)
            out.append((obs, r, term, trunc, info))
            if term or trunc:
                break
        return out, env.unwrapped.world.map, env.unwrapped._lidar
    finally:
        env.close()


def _bracket(world, lidar, pose, grow: float) -> np.ndarray:
    """Closed-form ranges from ``pose`` in ``world`` grown by ``grow`` (boxes as square boxes)."""
    C = world.circles.copy()
    C[:, 2] += grow
    B = world.boxes.copy()
    B[:, 2:4] += grow
    dirs = lidar._dirs @ pose.rotation.T
    r, _ = cast_rays(
        pose.translation[None], dirs[None], lidar.max_range, C[None], (C[:, 2] > 0)[None], B[None],
        (B[:, 2:4] > 0).all(axis=1)[None],
    )  # fmt: skip
    return r[0]


def _compare(bullet, analytic, world, lidar, *, ranges_exact: bool):
    assert len(bullet) == len(analytic)
    n = lidar.n_beams
    collided = 0
    for (ob, rb, tb, trb, ib), (oa, ra, ta, tra, ia) in zip(bullet, analytic, strict=True):
        for key in ("pose", "odometry_pose"):
            np.testing.assert_array_equal(ib[key].as_array(), ia[key].as_array())
        for key in ("collision", "collisions", "footprint_collisions", "at_fault_collisions", "mover_collisions",
                    "is_success", "footprint_collision"):  # fmt: skip
            assert ib[key] == ia[key], key
        assert (tb, trb) == (ta, tra)
        assert (ib["clearance"] > 0) == (ia["clearance"] > 0)
        if ib["clearance"] > 0:
            assert ia["clearance"] == pytest.approx(ib["clearance"], abs=1e-9)
        collided += ib["collision"]
        if ranges_exact:
            np.testing.assert_array_equal(ob, oa)
            assert rb == ra
            np.testing.assert_array_equal(ib["free_region"].A, ia["free_region"].A)
        else:
            # Bullet's ranges inside its own tolerance bracket of the exact (ours) ones.
            lo = _bracket(world, lidar, ib["pose"], BULLET_RAY_TOLERANCE)
            hi = _bracket(world, lidar, ib["pose"], -BULLET_RAY_TOLERANCE)
            got = ob[:n].astype(float)
            f32 = 5.0 * 2**-23  # the observation's float32 rounding at <= 5 m
            assert np.all(got >= lo - f32) and np.all(got <= hi + f32)
            ours = oa[:n].astype(float)
            assert np.all(ours >= lo - f32) and np.all(ours <= hi + f32)
            np.testing.assert_array_equal(ob[n + 4 :], oa[n + 4 :])  # goal and twist: pose-only
    return collided


def test_lturn_episode_matches_pybullet():
    actions = _actions(300, 0)
    b, world, lidar = _run("SOSNav/LTurn-v0", 3, actions)
    a, _, _ = _run("SOSNav/LTurn-v0", 3, actions, physics="analytic")
    assert _compare(b, a, world, lidar, ranges_exact=False) > 0  # the script does hit the walls
    # L-turn: the reference is the goal (no planner), so it is pose-only too.
    for (ob, *_), (oa, *_) in zip(b, a, strict=True):
        np.testing.assert_array_equal(ob[360:], oa[360:])


def test_forest_episode_matches_pybullet_with_movers_and_noise():
    actions = _forward(400, 1)
    kw = dict(SMALL_FOREST, movers=2, lidar_noise=0.01, faults={"twist_error": 0.05, "odometry_noise": 0.02})
    b, world, lidar = _run("SOSNav/Forest-v0", 5, actions, **kw)
    a, _, _ = _run("SOSNav/Forest-v0", 5, actions, physics="analytic", **kw)
    assert len(b) == len(a)
    for (_, _, _, _, ib), (_, _, _, _, ia) in zip(b, a, strict=True):
        np.testing.assert_array_equal(ib["pose"].as_array(), ia["pose"].as_array())
        np.testing.assert_array_equal(ib["movers"], ia["movers"])
        for key in ("collisions", "mover_collisions", "at_fault_collisions", "is_success"):
            assert ib[key] == ia[key], key
        assert (ib["clearance"] > 0) == (ia["clearance"] > 0)
        if ib["clearance"] > 0:
            assert ia["clearance"] == pytest.approx(ib["clearance"], abs=1e-9)
    assert b[-1][4]["collisions"] > 0


def test_forest_episode_identical_with_the_closed_form_lidar_in_both():
    """The contact backend alone differs: every observation, reward and free region is equal."""
    actions = _forward(300, 1)

    class _Swap(gym.Wrapper):
        """Give the PyBullet env the closed-form lidar of its world after each reset."""

        def reset(self, **kw):
            u = self.env.unwrapped
            u._lidar = AnalyticLidar()
            orig = u._scene.build

            def build(world, robot):
                orig(world, robot)
                u._lidar.set_world(world)

            u._scene.build = build
            return self.env.reset(**kw)

    env = _Swap(gym.make("SOSNav/Forest-v0", **SMALL_FOREST))
    try:
        obs, info = env.reset(seed=4)
        b = [(obs, 0.0, False, False, info)]
        for act in actions:
            step = env.step(act)
            b.append(step)
            if step[2] or step[3]:
                break
        world, lidar = env.unwrapped.world.map, env.unwrapped._lidar
    finally:
        env.close()
    a, _, _ = _run("SOSNav/Forest-v0", 4, actions, physics="analytic", **SMALL_FOREST)
    _compare(b, a, world, lidar, ranges_exact=True)


def test_bad_physics_is_rejected():
    with pytest.raises(ConfigError, match="physics"):
        gym.make("SOSNav/Forest-v0", physics="mujoco")
    with pytest.raises(ConfigError, match="no window"):
        gym.make("SOSNav/LTurn-v0", physics="analytic", render_mode="human")
    env = gym.make("SOSNav/LTurn-v0", physics="analytic", render_mode="rgb_array")
    try:
        env.reset(seed=0)
        assert env.render().ndim == 3
    finally:
        env.close()


@pytest.mark.parametrize("env_id", ["SOSNav/LTurn-v0", "SOSNav/Forest-v0"])
def test_check_env_passes_with_the_analytic_backend(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, physics="analytic")
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()
