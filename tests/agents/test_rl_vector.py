"""The Gymnasium-vector-env adapter for SB3 against SB3's own DummyVecEnv over the same envs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from stable_baselines3.common.vec_env import DummyVecEnv

from agents.rl.vector import SB3VectorEnv, unbatch_infos
from sos_safety import ConfigError


class Walk(gym.Env):
    """A random walk that ends at random (terminated) or after 7 steps (truncated by TimeLimit);
    its info carries the step count, a nested dict and an entry present only on some steps."""

    observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float64)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float64)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = self.np_random.normal(size=2), 0
        return self.x.copy(), {"t": 0, "nested": {"a": 0.0}}

    def step(self, action):
        self.t += 1
        self.x = self.x + float(action[0]) + self.np_random.normal(size=2)
        info = {"t": self.t, "nested": {"a": float(self.x[0])}}
        if self.t % 3 == 0:
            info["sometimes"] = self.t
        return self.x.copy(), float(self.x.sum()), bool(self.np_random.random() < 0.15), False, info


def make():
    return gym.wrappers.TimeLimit(Walk(), max_episode_steps=7)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_adapter_steps_like_sb3s_dummy_vec_env(mode):
    n = 3
    ours = SB3VectorEnv(SyncVectorEnv([make] * n, autoreset_mode=mode))
    reference = DummyVecEnv([make] * n)
    ours.seed(11)
    reference.seed(11)
    assert np.array_equal(ours.reset(), reference.reset())
    rng = np.random.default_rng(0)
    finished = 0
    for _ in range(60):
        actions = rng.uniform(-1, 1, (n, 1))
        obs, rewards, dones, infos = ours.step(actions)
        obs_r, rewards_r, dones_r, infos_r = reference.step(actions)
        assert np.array_equal(obs, obs_r)
        assert np.allclose(rewards, rewards_r.astype(np.float32))
        assert np.array_equal(dones, dones_r)
        for i in range(n):
            assert infos[i]["t"] == infos_r[i]["t"]
            assert infos[i]["nested"] == infos_r[i]["nested"]
            assert infos[i].get("sometimes") == infos_r[i].get("sometimes")
            assert infos[i]["TimeLimit.truncated"] == infos_r[i]["TimeLimit.truncated"]
            if dones[i]:
                finished += 1
                assert np.array_equal(infos[i]["terminal_observation"], infos_r[i]["terminal_observation"])
    assert finished >= 10  # both episode ends were exercised
    ours.close()


def test_unbatch_infos_follows_the_masks():
    infos = {
        "a": np.array([1, 2, 3]),
        "_a": np.array([True, False, True]),
        "d": {"b": np.zeros(3), "_b": np.ones(3, bool)},
    }
    infos["_d"] = np.array([False, True, True])
    out = unbatch_infos(infos, 3)
    assert out == [{"a": 1}, {"d": {"b": 0.0}}, {"a": 3, "d": {"b": 0.0}}]


def test_adapter_refuses_what_it_cannot_drive():
    with pytest.raises(ConfigError, match="VectorEnv"):
        SB3VectorEnv(make())
    with pytest.raises(ConfigError, match="autoreset"):
        SB3VectorEnv(SyncVectorEnv([make] * 2, autoreset_mode=AutoresetMode.DISABLED))


@pytest.mark.parametrize(("filtered", "workers"), [(False, 1), (True, 1), (True, 2)])
def test_task_vector_env_rows_are_the_single_task_envs(filtered, workers):
    """Row i of the batched task stack is the single stack (analytic physics, as the vector env
    uses) seeded seed + i: the same compact observations, rewards and ends, step by step; also
    with the worlds stepped in two processes."""
    from dataclasses import replace

    from agents.rl import ForestTask, make_task_env
    from agents.rl.vector import make_task_vector_env

    task = replace(ForestTask(), length=6.0, max_episode_steps=15)
    n, seed = 2, 21
    vec = make_task_vector_env(task, filtered, n, workers=workers)
    singles = [make_task_env(task, filtered, physics="analytic") for _ in range(n)]
    try:
        obs, _ = vec.reset(seed=seed)
        for i, env in enumerate(singles):
            assert np.array_equal(obs[i], env.reset(seed=seed + i)[0])
        rng = np.random.default_rng(5)
        for _ in range(14):  # within one episode: no autoreset step to line up
            actions = rng.uniform(-1, 1, (n, 3)).astype(np.float32)
            obs, rewards, terminated, truncated, infos = vec.step(actions)
            for i, env in enumerate(singles):
                o, r, term, trunc, info = env.step(actions[i])
                assert np.array_equal(obs[i], o)
                assert rewards[i] == pytest.approx(r, abs=1e-12)
                assert (terminated[i], truncated[i]) == (term, trunc)
                if filtered:
                    assert np.allclose(infos["filtered_action"][i], info["filtered_action"], atol=1e-9)
                    assert infos["certified"][i] == info["certified"]
            if np.any(terminated | truncated):
                break
    finally:
        vec.close()
        for env in singles:
            env.close()


def test_sac_trains_on_the_batched_filtered_stack():
    """SB3's off-policy path (replay buffer, several envs) through the adapter: episodes are
    recorded from VecMonitor and no filtered training step collides or goes uncertified."""
    from dataclasses import replace

    from agents.rl import ForestTask, algo_config, train

    task = replace(ForestTask(), length=8.0, max_episode_steps=30)
    hparams = algo_config("sac", learning_starts=50, buffer_size=1000, batch_size=32, net_arch=(16, 16))
    run = train(
        "sac", True, task=task, hyperparameters=hparams, timesteps=200, n_envs=2, vec_env="vector", progress=False
    )
    assert run.timesteps >= 200 and len(run.episodes) >= 2
    assert all(e.length <= 30 for e in run.episodes)
    assert run.collisions == 0 and run.uncertified == 0
