"""The gymnasium safety filter (:mod:`sos_safety.wrappers`): protocol and config checks, the info it
adds, the acceptance property (a random or adversarial policy behind the filter never collides),
and stable-baselines3 vectorised envs.

A small pure-geometry env (:class:`RoomEnv`: a polygon robot in a square room) gives an exact
collision truth independent of PyBullet; the sos-nav envs give the real integration."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import envs  # noqa: F401  (registers the ids)
import sos_safety
from sos_safety import ConfigError, ControllerConfig, InputError, Polygon, Polytope, Pose2D, SafetyFilter, se2_exp
from sos_safety.action_filter import FILTER_STATUSES
from sos_safety.wrappers import SafetyFilterEnv, config_for_env

FILTER_KEYS = (
    "filter_active",
    "filter_correction",
    "certified",
    "solve_time",
    "filter_status",
    "proposed_action",
    "filtered_action",
    "filter_interventions",
    "filter_failures",
    "filter_uncertified",
)
SMALL_FOREST = dict(length=12.0, width=4.0, control_rate=10.0, density=(0.15, 0.35), max_episode_steps=300)


# ----------------------------------------------------------------------------------------------
# A pure-geometry SafetyFilterEnv with an exact collision truth
# ----------------------------------------------------------------------------------------------
def pose_along(twist, t):
    """(R, p) after holding the body twist for t seconds, in closed form (not via se2_exp)."""
    vx, vy, wz = (float(c) for c in twist)
    phi = wz * t
    c, s = math.cos(phi), math.sin(phi)
    R = np.array([[c, -s], [s, c]])
    if phi == 0.0:
        return R, np.array([vx * t, vy * t])
    a, b = math.sin(phi) / phi, 2.0 * math.sin(0.5 * phi) ** 2 / phi
    return R, t * np.array([a * vx - b * vy, b * vx + a * vy])


class RoomEnv(gym.Env):
    """A polygon robot in a convex room (the square ``[-half, half]^2`` unless ``room`` is given);
    the free region is the room in the body frame. ``info["collision"]`` is exact: some vertex
    leaves the room at one of 50 poses along the step's motion (vertices suffice for a convex
    polygon in a convex room)."""

    metadata = {"render_modes": []}

    def __init__(self, *, half=1.0, control_dt=0.1, action_space=None, region="always", robot=None, room=None):
        self.robot = Polygon.rectangle() if robot is None else robot
        self.control_dt = control_dt
        square = np.array([[half, -half], [half, half], [-half, half], [-half, -half]])
        self.room = Polytope.from_vertices(square) if room is None else room
        high = np.array([0.5, 0.5, 1.0], dtype=np.float32)
        self.action_space = spaces.Box(-high, high, dtype=np.float32) if action_space is None else action_space
        self.observation_space = spaces.Box(-10.0, 10.0, (3,), dtype=np.float32)
        self.region_mode = region
        self.executed: list[np.ndarray] = []
        self.collisions = 0

    def _obs(self):
        return self.pose.as_array().astype(np.float32)

    def _info(self, collision=False):
        info = {"pose": self.pose, "collision": collision, "collisions": self.collisions}
        if self.region_mode == "always" or (self.region_mode == "reset_only" and not self.executed):
            info["free_region"] = self.room.transform(self.pose)
        elif self.region_mode == "wrong_type":
            info["free_region"] = (self.room.A, self.room.b)
        return info

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pose = Pose2D(*(options or {}).get("start", (0.0, 0.0, 0.0)))
        self.executed, self.collisions = [], 0
        return self._obs(), self._info()

    def step(self, action):
        self.executed.append(np.array(action, copy=True))
        a = np.clip(np.asarray(action, dtype=float), self.action_space.low, self.action_space.high)
        world = []
        for t in np.linspace(0.0, self.control_dt, 50):
            R, p = pose_along(a, t)
            Rw = self.pose.rotation
            world.append((self.robot.vertices @ R.T + p) @ Rw.T + self.pose.translation)
        Z = np.concatenate(world)
        collision = not bool(self.room.contains(Z).all())
        self.collisions += int(collision)
        self.pose = self.pose.compose(se2_exp(a, self.control_dt))
        return self._obs(), -1.0, False, False, self._info(collision)


def drive_into_wall(k, rng):
    """Full speed towards +x most of the time, with random detours (so the filter acts often)."""
    if k % 10 < 7:
        return np.array([0.5, 0.5 * math.sin(0.3 * k), rng.uniform(-1, 1)])
    return rng.uniform(-1, 1, 3) * np.array([0.5, 0.5, 1.0])


# ----------------------------------------------------------------------------------------------
# Protocol and configuration checks
# ----------------------------------------------------------------------------------------------
def _without(name):
    env = RoomEnv()
    delattr(env, name)
    return env


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: RoomEnv(action_space=spaces.Discrete(3)), "Box action space.*Discrete"),
        (lambda: RoomEnv(action_space=spaces.Box(-1.0, 1.0, (2,))), r"Box\(3\).*\(2,\)"),
        (lambda: RoomEnv(action_space=spaces.Box(-1.0, 1.0, (3, 1))), r"Box\(3\)"),
        (lambda: RoomEnv(action_space=spaces.Box(-np.inf, np.inf, (3,))), "finite"),
        (lambda: RoomEnv(action_space=spaces.Box(np.float32([-0.5, -0.5, -1]), np.float32([1, 0.5, 1]))), "symmetric"),
        (lambda: RoomEnv(action_space=spaces.Box(np.zeros(3, np.float32), np.zeros(3, np.float32))), "symmetric"),
        (lambda: _without("robot"), "lacks robot"),
        (lambda: _without("control_dt"), "lacks control_dt"),
        (lambda: RoomEnv(control_dt=0.0), "control_dt"),
        (lambda: RoomEnv(control_dt=-0.1), "control_dt"),
        (lambda: RoomEnv(control_dt=math.nan), "control_dt"),
        (lambda: RoomEnv(control_dt="0.1"), "control_dt"),
        (lambda: RoomEnv(control_dt=True), "control_dt"),
    ],
)
def test_envs_outside_the_protocol_are_rejected(make, match):
    env = make()
    with pytest.raises(ConfigError, match=match):
        SafetyFilter(env)
    with pytest.raises(ConfigError, match=match):
        config_for_env(env)


def test_protocol_is_runtime_checkable():
    assert isinstance(RoomEnv(), SafetyFilterEnv)
    assert not isinstance(_without("robot"), SafetyFilterEnv)
    env = gym.make("SOSNav/LTurn-v0", control_rate=10.0)
    try:
        assert isinstance(env.unwrapped, SafetyFilterEnv)
    finally:
        env.close()


def test_lazy_export():
    assert sos_safety.SafetyFilter is sos_safety.wrappers.SafetyFilter
    with pytest.raises(AttributeError, match="no attribute"):
        sos_safety.NoSuchFilter  # noqa: B018


@pytest.mark.parametrize(
    "region, match",
    [("never", "free_region.*RoomEnv returned no such key"), ("wrong_type", "free_region.*tuple")],
)
def test_missing_free_region_is_a_clear_config_error_at_reset(region, match):
    env = SafetyFilter(RoomEnv(region=region))
    with pytest.raises(ConfigError, match=match):
        env.reset(seed=0)


def test_missing_free_region_after_a_step_is_a_config_error():
    env = SafetyFilter(RoomEnv(region="reset_only"))
    env.reset(seed=0)
    with pytest.raises(ConfigError, match="free_region"):
        env.step(np.zeros(3))


def test_config_for_env_matches_the_env():
    space = spaces.Box(np.array([-0.4, -0.3, -0.8], np.float32), np.array([0.4, 0.3, 0.8], np.float32))
    env = RoomEnv(control_dt=0.05, action_space=space)
    cfg = config_for_env(env)
    assert cfg.dt == 0.05 and cfg.v_max == pytest.approx(0.3) and cfg.omega_max == pytest.approx(0.8)
    assert cfg.certify_sweep
    np.testing.assert_array_equal(cfg.Q_p, np.diag([5.0, 2.0]))
    np.testing.assert_array_equal(cfg.Q_R, np.eye(4))
    over = config_for_env(env, margin=0.02, sweep_substeps=3, v_max=0.1)
    assert (over.margin, over.sweep_substeps, over.v_max, over.dt) == (0.02, 3, 0.1, 0.05)
    forest = gym.make("SOSNav/Forest-v0", **SMALL_FOREST)
    try:
        f = SafetyFilter(forest).config
        assert f.dt == pytest.approx(0.1) and f.v_max == 0.5 and f.omega_max == 1.0 and f.certify_sweep
    finally:
        forest.close()


@pytest.mark.parametrize(
    "config, match",
    [
        (ControllerConfig(dt=0.05), "shorter than the env's control_dt"),
        (ControllerConfig(dt=0.1, v_max=0.6), "exceed the action bounds"),
        (ControllerConfig(dt=0.1, omega_max=1.2), "exceed the action bounds"),
        ({"dt": 0.1}, "ControllerConfig"),
    ],
)
def test_config_that_does_not_match_the_env_is_rejected(config, match):
    with pytest.raises(ConfigError, match=match):
        SafetyFilter(RoomEnv(), config=config)


def test_numpy_control_periods_are_accepted():
    env = SafetyFilter(RoomEnv(control_dt=np.float32(0.1)))
    assert env.config.dt == pytest.approx(0.1)


def test_config_at_or_beyond_the_env_period_and_inside_the_bounds_is_accepted():
    for cfg in (
        ControllerConfig(dt=0.1, certify_sweep=True),
        ControllerConfig(dt=0.1, v_max=0.3, omega_max=0.5),
        ControllerConfig(dt=0.2, v_max=0.3, omega_max=0.5, certify_sweep=True),
    ):
        env = SafetyFilter(RoomEnv(), config=cfg)
        assert env.config is cfg
    # A longer step is only accepted when the whole motion is certified: the end pose alone at
    # 0.2 s says nothing about the pose at control_dt = 0.1 s of a turning command.
    with pytest.raises(ConfigError, match="only the end pose is certified"):
        SafetyFilter(RoomEnv(), config=ControllerConfig(dt=0.2, v_max=0.3, omega_max=0.5))
    # v_max is bounded by the smaller of the two linear bounds (the command disk lies in the box)
    space = spaces.Box(np.array([-0.5, -0.3, -1.0], np.float32), np.array([0.5, 0.3, 1.0], np.float32))
    with pytest.raises(ConfigError, match="exceed"):
        SafetyFilter(RoomEnv(action_space=space), config=ControllerConfig(dt=0.1, v_max=0.4))


def test_step_before_reset_raises_reset_needed():
    env = SafetyFilter(RoomEnv())
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(3))
    assert env.unwrapped.executed == []


@pytest.mark.parametrize("bad", [[np.nan, 0.0, 0.0], [0.0, 0.0, np.inf], [0.1, 0.2], np.zeros(4)])
def test_bad_actions_raise_input_error_before_reaching_the_env(bad):
    env = SafetyFilter(RoomEnv())
    env.reset(seed=0)
    with pytest.raises(InputError):
        env.step(np.array(bad))
    assert env.unwrapped.executed == []


# ----------------------------------------------------------------------------------------------
# The info the filter adds
# ----------------------------------------------------------------------------------------------
def check_filter_info(info, action, space, counts):
    """Per-step invariants; updates the running counts and checks the env's ones against them."""
    for key in FILTER_KEYS:
        assert key in info, key
    proposed, filtered = info["proposed_action"], info["filtered_action"]
    np.testing.assert_array_equal(proposed, np.clip(np.asarray(action, dtype=float), space.low, space.high))
    assert filtered.dtype == np.float64 and filtered.shape == (3,)
    assert info["filter_correction"] == pytest.approx(float(np.linalg.norm(filtered - proposed)), abs=0.0)
    assert info["filter_active"] == bool(np.any(filtered != proposed))
    assert info["filter_status"] in FILTER_STATUSES
    if info["filter_status"] == "passed":
        assert not info["filter_active"]
    if info["filter_status"] in ("stopped", "unsafe_start", "failed"):
        np.testing.assert_array_equal(filtered, np.zeros(3))
    assert isinstance(info["solve_time"], float) and info["solve_time"] >= 0
    counts["filter_interventions"] += int(info["filter_active"])
    counts["filter_failures"] += int(info["filter_status"] == "failed")
    counts["filter_uncertified"] += int(not info["certified"])
    for key, value in counts.items():
        assert info[key] == value, key


def fresh_counts():
    return dict.fromkeys(("filter_interventions", "filter_failures", "filter_uncertified"), 0)


def test_info_keys_are_consistent_and_reset_zeroes_the_counts():
    env = SafetyFilter(RoomEnv())
    room = env.unwrapped
    rng = np.random.default_rng(0)
    for episode in range(2):
        obs, info = env.reset(seed=episode)
        assert env.last_result is None
        counts = fresh_counts()
        for k in range(60):
            action = drive_into_wall(k, rng)
            obs, reward, term, trunc, info = env.step(action)
            check_filter_info(info, action, env.action_space, counts)
            # the env ran exactly the filtered command, in float64, and the filter's last result
            np.testing.assert_array_equal(room.executed[-1], info["filtered_action"])
            assert room.executed[-1].dtype == np.float64
            assert env.last_result.action is info["filtered_action"]
            assert info["certified"] and not info["collision"]
        assert counts["filter_interventions"] >= 10  # the wall was reached: the filter acted
        assert counts["filter_interventions"] < 60  # and it let safe proposals through
    assert room.collisions == 0


def test_fast_turns_next_to_the_wall_stay_inside_during_the_whole_step():
    """Long steps of fast turns: the corners sweep out between poses, which the exact
    along-the-motion collision check of RoomEnv sees; unfiltered they hit the wall."""
    space = spaces.Box(-np.array([0.5, 0.5, 2.0], np.float32), np.array([0.5, 0.5, 2.0], np.float32))
    collisions = {}
    for filtered in (False, True):
        room = RoomEnv(control_dt=0.3, action_space=space, half=0.8)
        env = SafetyFilter(room) if filtered else room
        rng = np.random.default_rng(1)
        env.reset(seed=0)
        for k in range(150):
            heading = rng.uniform(-math.pi, math.pi)
            action = np.array([0.5 * math.cos(heading), 0.5 * math.sin(heading), 2.0 * (-1) ** k])
            _, _, _, _, info = env.step(action)
            if filtered:
                assert info["certified"]
        collisions[filtered] = room.collisions
    assert collisions[False] > 0
    assert collisions[True] == 0


def test_a_turn_whose_end_pose_fits_but_whose_sweep_does_not_is_changed():
    """The room is the convex hull of the robot at yaw 0 and at yaw 0.6 (plus 1 mm): turning in
    place by 0.6 rad ends inside, but the corners leave the hull half way (by ~15 mm)."""
    from scipy.spatial import ConvexHull

    robot = Polygon.rectangle()
    c, s = math.cos(0.6), math.sin(0.6)
    hull = ConvexHull(np.concatenate([robot.vertices, robot.vertices @ np.array([[c, s], [-s, c]])]))
    room = Polytope(hull.equations[:, :2], -hull.equations[:, 2] + 1e-3)
    space = spaces.Box(-np.array([0.5, 0.5, 2.0], np.float32), np.array([0.5, 0.5, 2.0], np.float32))
    spin = np.array([0.0, 0.0, 2.0])
    raw = RoomEnv(control_dt=0.3, action_space=space, room=room)
    raw.reset(seed=0)
    raw.step(spin)
    assert raw.collisions == 1 and raw.room.contains(raw.pose.transform(robot.vertices)).all()
    env = SafetyFilter(RoomEnv(control_dt=0.3, action_space=space, room=room))
    env.reset(seed=0)
    _, _, _, _, info = env.step(spin)
    assert info["filter_active"] and info["certified"] and not info["collision"]
    assert info["filter_status"] in ("optimal", "stopped")


def test_the_filter_is_what_keeps_the_room_env_collision_free():
    """The adversarial script collides without the filter (so the check above can fail)."""
    rng = np.random.default_rng(0)
    env = RoomEnv()
    env.reset(seed=0)
    for k in range(60):
        env.step(drive_into_wall(k, rng))
    assert env.collisions > 0


def test_solver_failures_are_counted_and_answered_with_a_certified_stop(monkeypatch):
    env = SafetyFilter(RoomEnv())
    env.reset(seed=0)

    def boom(*args, **kwargs):
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(env.certifier.controller, "_solve_from", boom)
    counts = fresh_counts()
    statuses = []
    for k in range(30):
        action = np.array([0.5, 0.0, 0.0]) if k < 25 else np.array([-0.5, 0.0, 0.0])
        _, _, _, _, info = env.step(action)
        check_filter_info(info, action, env.action_space, counts)
        statuses.append(info["filter_status"])
        assert info["certified"] and not info["collision"]
    assert statuses[0] == "passed" and "failed" in statuses
    assert counts["filter_failures"] == statuses.count("failed") > 0
    assert statuses[-1] == "passed"  # backing away from the wall is certified as proposed


def test_a_robot_outside_its_region_gets_an_uncertified_stop():
    env = SafetyFilter(RoomEnv())
    env.reset(seed=0, options={"start": (0.9, 0.0, 0.0)})  # the front overlaps the wall by 0.215 m
    counts = fresh_counts()
    for _ in range(3):
        _, _, _, _, info = env.step(np.array([-0.5, 0.0, 0.0]))
        check_filter_info(info, [-0.5, 0.0, 0.0], env.action_space, counts)
        assert info["filter_status"] == "unsafe_start" and not info["certified"]
    assert info["filter_uncertified"] == 3
    np.testing.assert_array_equal(env.unwrapped.executed[-1], np.zeros(3))
    # a reset into the room zeroes the count
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.1, 0.0, 0.0]))
    assert info["filter_uncertified"] == 0 and info["filter_interventions"] == 0


# ----------------------------------------------------------------------------------------------
# The acceptance property in the sos-nav envs
# ----------------------------------------------------------------------------------------------
def test_random_policy_behind_the_filter_never_collides():
    env = SafetyFilter(gym.make("SOSNav/Forest-v0", **SMALL_FOREST))
    try:
        steps = 0
        for seed in (0, 1):
            env.action_space.seed(seed)
            obs, info = env.reset(seed=seed)
            counts = fresh_counts()
            for _ in range(300):
                action = env.action_space.sample()
                obs, reward, term, trunc, info = env.step(action)
                check_filter_info(info, action, env.action_space, counts)
                assert info["certified"], info["filter_status"]
                assert not info["collision"] and info["collisions"] == 0
                assert info["clearance"] > 0
                np.testing.assert_array_equal(env.unwrapped.twist, info["filtered_action"])
                steps += 1
                if term or trunc:
                    break
            assert trunc  # max_episode_steps = 300 ends the episode through the wrapper
        assert steps == 600
    finally:
        env.close()


def nearest_point_ahead(obs, n_beams, v=0.5):
    """Full speed straight at the nearest lidar return in the front half-plane."""
    angles = -math.pi + 2.0 * math.pi * np.arange(n_beams) / n_beams
    ranges = np.where(np.abs(angles) < math.pi / 2, obs[:n_beams], np.inf)
    a = angles[int(np.argmin(ranges))]
    d = np.array([math.cos(a), math.sin(a)])
    d *= v / np.abs(d).max()  # the fastest box command in that direction
    return np.array([d[0], d[1], 0.0])


def run_adversary(env, seed, steps):
    n = env.unwrapped._lidar.n_beams
    obs, info = env.reset(seed=seed)
    collided, all_certified = 0, True
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(nearest_point_ahead(obs, n))
        collided += int(info["collision"])
        all_certified &= bool(info.get("certified", True))
        if term or trunc:
            break
    assert collided == info["collisions"]
    return collided, all_certified, info


@pytest.mark.parametrize("seed", [0, 1])
def test_adversarial_policy_collides_unfiltered_and_never_behind_the_filter(seed):
    raw = gym.make("SOSNav/Forest-v0", **SMALL_FOREST)
    filtered = SafetyFilter(gym.make("SOSNav/Forest-v0", **SMALL_FOREST))
    try:
        hits, _, _ = run_adversary(raw, seed, 80)
        assert hits > 0
        hits, certified, info = run_adversary(filtered, seed, 80)
        assert hits == 0 and certified
        assert info["filter_interventions"] > 20 and info["clearance"] > 0
    finally:
        raw.close()
        filtered.close()


def test_driving_straight_into_the_lturn_wall_is_stopped():
    forward = np.array([0.5, 0.0, 0.0])
    out = {}
    for name in ("raw", "filtered"):
        env = gym.make("SOSNav/LTurn-v0", control_rate=10.0)
        env = SafetyFilter(env) if name == "filtered" else env
        try:
            env.reset(seed=0)
            collisions, min_clearance = 0, math.inf
            for _ in range(100):
                _, _, _, _, info = env.step(forward)
                collisions += int(info["collision"])
                min_clearance = min(min_clearance, info["clearance"])
                if name == "filtered":
                    assert info["certified"]
            out[name] = (collisions, min_clearance, info)
        finally:
            env.close()
    assert out["raw"][0] > 0
    collisions, min_clearance, info = out["filtered"]
    assert collisions == 0 and min_clearance > 0
    assert info["filter_status"] != "passed" and info["filter_interventions"] > 0
    # it drove up to the wall and stopped there, instead of refusing to move
    assert info["pose"].x > 2.5 and np.linalg.norm(info["filtered_action"]) < 1e-6


# ----------------------------------------------------------------------------------------------
# Gymnasium API and determinism of the wrapped env
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ["SOSNav/LTurn-v0", "SOSNav/Forest-v0"])
def test_wrapped_env_follows_the_gymnasium_api(env_id):
    kwargs = SMALL_FOREST if env_id == "SOSNav/Forest-v0" else {"control_rate": 10.0}
    inner = gym.make(env_id, **kwargs)
    env = SafetyFilter(inner)
    try:
        assert env.observation_space == inner.observation_space and env.action_space == inner.action_space
        obs, info = env.reset(seed=3)
        assert env.observation_space.contains(obs) and isinstance(info, dict)
        env.action_space.seed(3)
        for _ in range(25):
            obs, reward, term, trunc, info = env.step(env.action_space.sample())
            assert env.observation_space.contains(obs)
            assert type(reward) is float and math.isfinite(reward)
            assert type(term) is bool and type(trunc) is bool
            assert isinstance(info, dict) and all(k in info for k in FILTER_KEYS)
    finally:
        env.close()


def test_same_seed_and_actions_give_the_same_filtered_episode():
    """Determinism (what gymnasium's checker asks), comparing everything but wall-clock times."""
    runs = []
    for _ in range(2):
        env = SafetyFilter(gym.make("SOSNav/Forest-v0", **SMALL_FOREST))
        try:
            rng = np.random.default_rng(9)
            obs, _ = env.reset(seed=4)
            run = [obs]
            for k in range(40):
                action = nearest_point_ahead(obs, env.unwrapped._lidar.n_beams) if k % 2 else rng.uniform(-1, 1, 3)
                obs, reward, _, _, info = env.step(action)
                run.append((obs, reward, info["filtered_action"], info["filter_status"], info["filter_interventions"]))
            runs.append(run)
        finally:
            env.close()
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    for a, b in zip(runs[0][1:], runs[1][1:], strict=True):
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[2], b[2])
        assert a[1] == b[1] and a[3:] == b[3:]


# ----------------------------------------------------------------------------------------------
# stable-baselines3 vectorised envs
# ----------------------------------------------------------------------------------------------
def _vec_rollout(vec_env_cls, vec_env_kwargs=None, steps=20):
    from stable_baselines3.common.env_util import make_vec_env

    kwargs = {k: v for k, v in SMALL_FOREST.items() if k != "max_episode_steps"}
    # "envs:" makes gymnasium import (and so register) the package in a spawned worker too
    venv = make_vec_env(
        "envs:SOSNav/Forest-v0",
        n_envs=2,
        seed=0,
        env_kwargs=kwargs,
        wrapper_class=SafetyFilter,
        vec_env_cls=vec_env_cls,
        vec_env_kwargs=vec_env_kwargs,
    )
    try:
        obs = venv.reset()
        assert obs.shape == (2, *venv.observation_space.shape)
        venv.action_space.seed(0)
        statuses = set()
        for _ in range(steps):
            actions = np.stack([venv.action_space.sample() for _ in range(2)])
            obs, rewards, dones, infos = venv.step(actions)
            assert obs.shape[0] == 2 and rewards.shape == (2,) and len(infos) == 2
            for info, action in zip(infos, actions, strict=True):
                assert all(k in info for k in FILTER_KEYS)
                np.testing.assert_array_equal(info["proposed_action"], action.astype(float))
                assert info["certified"] and not info["collision"] and info["collisions"] == 0
                statuses.add(info["filter_status"])
        assert statuses <= set(FILTER_STATUSES) and "passed" in statuses
        return infos
    finally:
        venv.close()


def test_filter_under_sb3_dummy_vec_env():
    from stable_baselines3.common.vec_env import DummyVecEnv

    _vec_rollout(DummyVecEnv)


def test_filter_under_sb3_subproc_vec_env():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    # spawn: fresh workers, no PyBullet state inherited through fork
    infos = _vec_rollout(SubprocVecEnv, {"start_method": "spawn"}, steps=15)
    # the region and pose travelled through the pipe intact
    assert isinstance(infos[0]["free_region"], Polytope) and isinstance(infos[0]["pose"], Pose2D)
