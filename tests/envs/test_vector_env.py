"""``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")`` against single envs.

Truth: ``gym.make`` of the same id and kwargs, seeded ``seed + i`` and stepped with world ``i``'s
actions, reset (unseeded) after each episode end as ``AutoresetMode.NEXT_STEP`` prescribes.
The vector env runs the very same per-world code with the lidar cast in one batch, so every
observation, reward, flag and info must be *equal* (no tolerance).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, VectorEnv

import envs  # noqa: F401
from envs import OccupancyMap
from envs.analytic_scene import AnalyticScene
from envs.vector import PlanarNavVectorEnv, batch_infos
from sos_safety import ConfigError, InputError, Polytope, Pose2D

SMALL_FOREST = {"length": 12.0, "width": 5.0}


def _equal(a, b, where=""):
    if isinstance(a, Pose2D):
        np.testing.assert_array_equal(a.as_array(), b.as_array(), err_msg=where)
    elif isinstance(a, Polytope):
        np.testing.assert_array_equal(a.A, b.A, err_msg=where)
        np.testing.assert_array_equal(a.b, b.b, err_msg=where)
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _equal(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, Mapping):  # StageTimings: wall-clock, compares by its stages
        assert a == b, where
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=where)
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for x, y in zip(a, b, strict=True):
            _equal(x, y, where)
    else:
        assert a == b, (where, a, b)


def _check_infos(vinfos: dict, i: int, info: dict):
    """World ``i``'s entries of the batched infos equal the single env's ``info``."""
    for key, value in info.items():
        assert vinfos["_" + key][i], key
        if isinstance(value, dict):
            _check_infos(vinfos[key], i, value)
        else:
            _equal(vinfos[key][i], value, key)


def _actions(n_steps: int, n_envs: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    a = np.zeros((n_steps, n_envs, 3))
    a[..., 0] = rng.uniform(0.1, 0.5, (n_steps, n_envs))
    a[..., 1] = rng.uniform(-0.2, 0.2, (n_steps, n_envs))
    a[..., 2] = rng.uniform(-0.5, 0.5, (n_steps, n_envs))
    return a


def _compare(env_id: str, n: int, seed: int, steps: int, workers: int = 1, **kwargs):
    vec = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", workers=workers, **kwargs)
    physics = kwargs.pop("physics", "analytic")
    singles = [gym.make(env_id, physics=physics, **kwargs) for _ in range(n)]
    ends = 0
    try:
        assert isinstance(vec, VectorEnv) and vec.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
        assert vec.single_observation_space == singles[0].observation_space
        assert vec.single_action_space == singles[0].action_space
        assert vec.observation_space.shape == (n, *singles[0].observation_space.shape)
        obs, infos = vec.reset(seed=seed)
        outs = [s.reset(seed=seed + i) for i, s in enumerate(singles)]
        for i, (o, info) in enumerate(outs):
            np.testing.assert_array_equal(obs[i], o)
            _check_infos(infos, i, info)
        done = np.zeros(n, dtype=bool)
        for t, act in enumerate(_actions(steps, n, seed)):
            obs, rew, term, trunc, infos = vec.step(act)
            for i, s in enumerate(singles):
                if done[i]:
                    o, info = s.reset()
                    r, te, tr = 0.0, False, False
                else:
                    o, r, te, tr, info = s.step(act[i])
                np.testing.assert_array_equal(obs[i], o, err_msg=f"step {t} world {i}")
                assert (rew[i], term[i], trunc[i]) == (r, te, tr), (t, i)
                _check_infos(infos, i, info)
                done[i] = te or tr
                ends += te or tr
        assert isinstance(infos["free_region"], np.ndarray) and infos["free_region"].dtype == object
        assert all(isinstance(r, Polytope) for r in infos["free_region"])
    finally:
        vec.close()
        for s in singles:
            s.close()
    return ends


def test_one_world_equals_the_single_env():
    _compare("SOSNav/Forest-v0", 1, 3, 60, **SMALL_FOREST)


def test_three_worlds_equal_three_single_envs_with_autoreset(monkeypatch):
    import envs.vector as vector_module

    batches = []
    real = vector_module.cast_batch

    def counting(lidars, poses):
        batches.append(len(lidars))
        return real(lidars, poses)

    monkeypatch.setattr(vector_module, "cast_batch", counting)
    # Short episodes (truncation at 25 steps, termination at contact) so that worlds end at
    # different steps and are reset on the next one.
    ends = _compare("SOSNav/Forest-v0", 3, 11, 90, max_episode_steps=25, terminate_on_collision=True, **SMALL_FOREST)
    assert ends >= 6
    assert len(batches) >= 80 and max(batches) == 3  # the scans were cast in batches of all worlds


def test_lturn_and_map_vector_envs():
    assert _compare("SOSNav/LTurn-v0", 2, 0, 40, max_episode_steps=15) >= 2
    grid = np.zeros((40, 60), dtype=bool)
    grid[10:14, 20:40] = True
    omap = OccupancyMap.from_array(grid, 0.1)
    _compare("SOSNav/Map-v0", 2, 5, 20, occupancy_map=omap, start=(0.5, 0.5, 0.0), goal=(5.5, 3.5, 0.0))


def test_movers_faults_and_noise():
    kw = dict(SMALL_FOREST, movers=2, mover_speed=0.4, lidar_noise=0.01)
    kw["faults"] = {"beam_dropout": 0.1, "scan_latency": 0.04, "twist_error": 0.05, "odometry_noise": 0.02}
    _compare("SOSNav/Forest-v0", 2, 7, 40, **kw)


def test_batched_fusion_with_lost_scans_low_scan_rate_and_no_memory(monkeypatch):
    """Worlds whose scans are lost, late, sparse or spurious (and single-scan perception) are fused
    in batches (:func:`envs.obstacle_memory.add_scans`) exactly as each single env fuses them."""
    import envs.vector as vector_module

    sizes = []
    real = vector_module.add_scans

    def counting(memories, *args):
        sizes.append(len(memories))
        return real(memories, *args)

    monkeypatch.setattr(vector_module, "add_scans", counting)
    faults = {"scan_blackout": 0.3, "beam_dropout": 0.3, "spurious_returns": 0.05, "scan_rate": 25.0}
    _compare("SOSNav/Forest-v0", 3, 2, 40, faults={**faults, "scan_latency": 0.03}, **SMALL_FOREST)
    assert max(sizes) == 3
    _compare("SOSNav/Forest-v0", 2, 4, 30, faults=faults, obstacle_memory=False, **SMALL_FOREST)


def test_worker_processes_equal_the_single_envs():
    """Worlds stepped in worker processes (``workers=3``: this process and two workers, shares
    of 2, 2 and 1 worlds) equal the single envs, autoresets, movers and faults included."""
    kw = dict(SMALL_FOREST, movers=1, faults={"beam_dropout": 0.2, "twist_error": 0.05})
    assert _compare("SOSNav/Forest-v0", 5, 11, 60, workers=3, max_episode_steps=20, terminate_on_collision=True, **kw)


def test_worker_processes_reach_every_world_and_raise_their_errors():
    vec = gym.make_vec(
        "SOSNav/LTurn-v0", num_envs=3, vectorization_mode="vector_entry_point", workers=2, render_mode="rgb_array"
    )
    one = gym.make_vec("SOSNav/LTurn-v0", num_envs=3, vectorization_mode="vector_entry_point")
    try:
        assert len(vec.envs) == 2  # this process's share
        obs, _ = vec.reset(seed=4)
        obs1, _ = one.reset(seed=4)
        np.testing.assert_array_equal(obs, obs1)
        assert len(vec.get_attr("robot")) == 3 and vec.get_attr("steps") == (0, 0, 0)
        frames = vec.render()
        assert len(frames) == 3 and all(f.ndim == 3 for f in frames)
        for _ in range(3):
            vec.step(np.full((3, 3), 0.1))
            one.step(np.full((3, 3), 0.1))
        mask = np.array([False, False, True])  # a world of the worker's share alone
        obs, infos = vec.reset(seed=[None, None, 9], options={"reset_mask": mask})
        obs1, infos1 = one.reset(seed=[None, None, 9], options={"reset_mask": mask})
        np.testing.assert_array_equal(obs, obs1)
        np.testing.assert_array_equal(infos["_pose"], mask)
        assert vec.call("steps") == one.call("steps") == (3, 3, 0)
        bad = np.zeros((3, 3))
        bad[2, 0] = np.inf
        with pytest.raises(InputError, match=r"worlds \[2\] contain NaN"):
            vec.step(bad)
        assert vec.get_attr("steps") == (3, 3, 0)  # no world moved
        with pytest.raises(AttributeError):
            vec.get_attr("no_such_attribute")
        assert vec.get_attr("steps") == (3, 3, 0)  # the pipes stay in step after an error
    finally:
        vec.close()
        one.close()
    with pytest.raises(ConfigError, match="workers"):
        gym.make_vec("SOSNav/LTurn-v0", num_envs=2, vectorization_mode="vector_entry_point", workers=3)
    with pytest.raises(ConfigError, match="start_method"):
        gym.make_vec("SOSNav/LTurn-v0", num_envs=2, vectorization_mode="vector_entry_point", workers=2,
                     start_method="teleport")  # fmt: skip


def test_bullet_physics_vector_env():
    vec = gym.make_vec("SOSNav/LTurn-v0", num_envs=2, vectorization_mode="vector_entry_point", physics="bullet")
    try:
        assert not isinstance(vec.envs[0]._scene, AnalyticScene)
    finally:
        vec.close()
    _compare("SOSNav/LTurn-v0", 2, 1, 15, physics="bullet")


def test_analytic_is_the_default_backend():
    vec = gym.make_vec("SOSNav/Forest-v0", num_envs=2, vectorization_mode="vector_entry_point", **SMALL_FOREST)
    try:
        assert isinstance(vec, PlanarNavVectorEnv)
        assert all(isinstance(e._scene, AnalyticScene) for e in vec.envs)
        assert vec.robot is vec.envs[0].robot and vec.control_dt == vec.envs[0].control_dt
    finally:
        vec.close()


@pytest.mark.parametrize(
    "kwargs",
    [{"control_rate": -1.0}, {"robot": "no-such-robot"}, {"lidar_beams": 2}, {"global_path": "zigzag"}, {"movers": -1}],
)
def test_bad_kwargs_raise_the_single_envs_errors(kwargs):
    with pytest.raises(Exception) as single:
        gym.make("SOSNav/Forest-v0", **kwargs)
    for workers in (1, 2):  # raised in this process, or in a worker and re-raised here
        with pytest.raises(type(single.value)) as vector:
            gym.make_vec(
                "SOSNav/Forest-v0", num_envs=2, vectorization_mode="vector_entry_point", workers=workers, **kwargs
            )
        assert str(vector.value) == str(single.value)


def test_bad_vector_arguments():
    with pytest.raises(ConfigError, match="num_envs"):
        gym.make_vec("SOSNav/LTurn-v0", num_envs=0, vectorization_mode="vector_entry_point")
    with pytest.raises(ConfigError, match="window"):
        gym.make_vec("SOSNav/LTurn-v0", num_envs=2, vectorization_mode="vector_entry_point", render_mode="human")
    vec = gym.make_vec("SOSNav/LTurn-v0", num_envs=2, vectorization_mode="vector_entry_point")
    try:
        with pytest.raises(Exception, match="reset"):
            vec.step(np.zeros((2, 3)))
        vec.reset(seed=0)
        with pytest.raises(Exception, match="shape"):
            vec.step(np.zeros(3))
        before = [e.pose for e in vec.envs]
        bad = np.zeros((2, 3))
        bad[1, 0] = np.nan
        with pytest.raises(InputError, match=r"worlds \[1\] contain NaN"):
            vec.step(bad)
        assert [e.pose for e in vec.envs] == before  # no world moved
    finally:
        vec.close()


def _batch_infos_before(infos: Sequence[dict | None], n: int) -> dict:
    """envs.vector.batch_infos as it was at 30703ee, verbatim but for its name (the truth)."""
    keys: dict[str, None] = {}
    for info in infos:
        for k in info or {}:
            keys.setdefault(k, None)
    out: dict = {}
    for key in keys:
        have = np.array([info is not None and key in info for info in infos])
        values = [info[key] if h else None for info, h in zip(infos, have, strict=True)]
        present = [v for v, h in zip(values, have, strict=True) if h]
        sample = next(v for v, h in zip(values, have, strict=True) if h)
        if isinstance(sample, dict):
            array: Any = _batch_infos_before([v if h else None for v, h in zip(values, have, strict=True)], n)
        elif type(sample) in (int, float, bool) or isinstance(sample, np.number):
            array = np.zeros(n, dtype=type(sample))
            for i in np.flatnonzero(have):
                array[i] = values[i]
        elif isinstance(sample, np.ndarray) and all(
            isinstance(v, np.ndarray) and v.shape == sample.shape and v.dtype == sample.dtype for v in present
        ):
            array = np.zeros((n, *sample.shape), dtype=sample.dtype)
            for i in np.flatnonzero(have):
                array[i] = values[i]
        else:
            array = np.full(n, None, dtype=object)
            for i in np.flatnonzero(have):
                array[i] = values[i]
        out[key], out["_" + key] = array, have
    return out


def _same_batch(a, b, where=""):
    assert type(a) is type(b), where
    if isinstance(a, dict):
        assert list(a) == list(b), where
        for k in a:
            _same_batch(a[k], b[k], f"{where}.{k}")
    else:
        assert a.dtype == b.dtype and a.shape == b.shape, where
        if a.dtype == object:
            for x, y in zip(a, b, strict=True):
                assert x is y, where
        else:
            np.testing.assert_array_equal(a, b, err_msg=where)


def test_batch_infos_equals_the_earlier_batching():
    """Random infos (numbers of several types, mixed types under one key, equal and unequal
    arrays, objects, nested dicts, keys and worlds missing): the same arrays, dtypes and masks."""
    rng = np.random.default_rng(0)
    pool = [
        lambda: int(rng.integers(-5, 5)),
        lambda: float(rng.normal()),
        lambda: bool(rng.random() < 0.5),
        lambda: np.float32(rng.normal()),
        lambda: np.bool_(rng.random() < 0.5),
        lambda: rng.normal(size=3),
        lambda: rng.normal(size=int(rng.integers(1, 4))),
        lambda: Pose2D(0.0, 1.0, 2.0),
        lambda: {"a": float(rng.normal()), "b": int(rng.integers(3))},
    ]
    compared = 0
    for trial in range(300):
        n = int(rng.integers(1, 6))
        makers = {}
        for j in range(6):
            usual, other = (int(rng.integers(len(pool))) for _ in range(2))
            # A key holds dicts in every world or in none (as the envs' infos do).
            makers[f"k{j}"] = (pool[usual], pool[usual if len(pool) - 1 in (usual, other) else other])
        infos = []
        for _ in range(n):
            if trial % 3 == 0 and rng.random() < 0.2:
                infos.append(None)
                continue
            info = {}
            for key, (usual, other) in makers.items():
                if trial % 2 == 0 or rng.random() < 0.9:  # every world has every key half the time
                    info[key] = (other if rng.random() < 0.1 else usual)()
            infos.append(info)
        if all(info is None for info in infos):
            continue
        try:
            want = _batch_infos_before(infos, n)
        except (ValueError, TypeError) as refused:  # e.g. an array where the first world had a number
            with pytest.raises(type(refused)):
                batch_infos(infos, n)
            continue
        _same_batch(batch_infos(infos, n), want, f"trial {trial}")
        compared += 1
    assert compared > 200
