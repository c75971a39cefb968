"""stable-baselines3 agents with and without the safety filter: env stack, callbacks, a tiny training."""

from __future__ import annotations

import json
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.logger import Logger  # noqa: E402

from agents.rl import (  # noqa: E402
    CompactObservation,
    ForestTask,
    algo_config,
    evaluate,
    load_run,
    make_task_env,
    make_training_env,
    train,
)
from agents.rl.callbacks import SafetyStatsCallback  # noqa: E402
from sos_safety import ConfigError  # noqa: E402

TINY = replace(ForestTask(), length=8.0, max_episode_steps=40)


def test_compact_observation_min_pools_the_scan_and_scales():
    env = make_task_env(TINY, filtered=False)
    try:
        inner = env.env  # CompactObservation wraps the rest of the stack
        raw, _ = inner.reset(seed=3)
        obs = env.observation(raw)
        n, k = 360, TINY.lidar_sectors
        ranges = raw[:n]
        for s in range(k):  # brute force: the smallest range of each block of n/k beams
            assert obs[s] == pytest.approx(min(ranges[s * n // k : (s + 1) * n // k]) / 5.0, rel=1e-6)
        assert obs[k] == pytest.approx(raw[n] / 5.0, rel=1e-6)  # reference x
        assert obs[k + 2] == pytest.approx(raw[n + 2], rel=1e-6)  # cos of the reference heading
        assert env.observation_space.contains(obs)
    finally:
        env.close()
    with pytest.raises(ConfigError, match="divisor"):
        CompactObservation(make_task_env(TINY, filtered=False).env, n_sectors=7)


def test_task_env_rescales_actions_onto_the_twist_box():
    env = make_task_env(TINY, filtered=True)
    try:
        env.reset(seed=0)
        _, _, _, _, info = env.step(np.array([1.0, 0.0, -1.0], dtype=np.float32))
        # [-1, 1] maps to [-v_max, v_max] x [-omega_max, omega_max] before the filter sees it.
        assert np.allclose(info["proposed_action"], [0.5, 0.0, -1.0])
        assert info["certified"]
    finally:
        env.close()


def test_algo_config_rejects_unknown_settings():
    assert algo_config("ppo", n_steps=64).n_steps == 64
    with pytest.raises(ConfigError, match="unknown ppo hyperparameter"):
        algo_config("ppo", n_step=64)
    with pytest.raises(ConfigError, match="algo must be one of"):
        algo_config("dqn")


def test_safety_stats_callback_counts_what_the_infos_say():
    cb = SafetyStatsCallback()
    infos = [
        {"collision": False, "filter_active": True, "certified": True, "filter_status": "optimal"},
        {"collision": True, "episode": {"r": -3.0, "l": 12}, "is_success": False, "collisions": 1},
        {"collision": False, "filter_active": False, "certified": False, "filter_status": "failed"},
    ]
    cb.locals = {"infos": infos}
    cb.num_timesteps = 3
    cb._on_step()
    assert cb.collisions == 1 and cb.uncertified == 1 and cb.failures == 1
    assert [(e.episode_return, e.length, e.collisions) for e in cb.episodes] == [(-3.0, 12, 1)]
    assert cb._active == 1 and cb._steps == 3
    # ... and records them to the SB3 logger at the end of each rollout.
    logger = Logger(folder=None, output_formats=[])
    cb.model = SimpleNamespace(logger=logger)
    cb._on_rollout_end()
    assert logger.name_to_value["safety/collisions"] == 1
    assert logger.name_to_value["safety/intervention_rate"] == pytest.approx(1 / 3)
    assert logger.name_to_value["safety/uncertified"] == 1 and logger.name_to_value["safety/failures"] == 1
    assert logger.name_to_value["safety/episodes"] == 1


@pytest.mark.parametrize("vec_env", ["dummy", "subproc"])
def test_filter_runs_under_both_vec_envs(vec_env):
    venv = make_training_env(TINY, filtered=True, n_envs=2, seed=5, vec_env=vec_env)
    try:
        venv.reset()
        for _ in range(15):
            _, _, _, infos = venv.step(np.stack([venv.action_space.sample() for _ in range(2)]))
            for info in infos:
                assert info["certified"] and not info["collision"]
                assert "filter_active" in info and "filter_status" in info
    finally:
        venv.close()


def test_tiny_ppo_training_saves_loads_and_evaluates(tmp_path):
    hp = algo_config("ppo", n_steps=64, batch_size=32, n_epochs=1, net_arch=(16, 16))
    run = train("ppo", True, task=TINY, hyperparameters=hp, timesteps=128, n_envs=2, progress=False, out_dir=tmp_path)
    assert run.timesteps >= 128 and run.collisions == 0 and run.uncertified == 0
    assert len(run.episodes) >= 2  # 40-step episodes
    config = json.loads((tmp_path / "config.json").read_text())
    assert config["filtered"] is True and config["hyperparameters"]["n_steps"] == 64
    assert config["task"]["max_episode_steps"] == 40
    lines = (tmp_path / "episodes.csv").read_text().splitlines()
    assert len(lines) == len(run.episodes) + 1
    model, loaded_config, task = load_run(tmp_path)
    assert task == TINY and loaded_config["algo"] == "ppo"
    obs = np.random.default_rng(0).uniform(-1, 1, size=run.model.observation_space.shape).astype(np.float32)
    assert np.allclose(model.predict(obs, deterministic=True)[0], run.model.predict(obs, deterministic=True)[0])
    summary = evaluate(model, task, True, n_episodes=2, first_seed=50)
    assert summary.n_episodes == 2 and summary.collisions == 0 and summary.uncertified == 0
    assert [r["seed"] for r in summary.rows] == [50, 51]
    assert all(r["length"] <= 40 for r in summary.rows)


def test_tiny_sac_training_runs_unfiltered():
    hp = algo_config("sac", learning_starts=32, batch_size=16, buffer_size=1000, net_arch=(16, 16))
    run = train("sac", False, task=TINY, hyperparameters=hp, timesteps=96, n_envs=1, progress=False)
    assert run.timesteps >= 96 and run.algo == "sac"


def test_train_and_load_reject_bad_input(tmp_path):
    with pytest.raises(ConfigError, match="algo must be one of"):
        train("a2c", task=TINY, timesteps=10)
    with pytest.raises(ConfigError, match="timesteps"):
        train("ppo", task=TINY, timesteps=0)
    with pytest.raises(ConfigError, match="vec_env"):
        make_training_env(TINY, True, vec_env="ray")
    with pytest.raises(FileNotFoundError, match="config.json"):
        load_run(tmp_path)


def test_wall_clock_budget_stops_training_early():
    hp = algo_config("ppo", n_steps=32, batch_size=32, n_epochs=1, net_arch=(8,))
    run = train("ppo", True, task=TINY, hyperparameters=hp, timesteps=100_000, max_minutes=0.02, n_envs=1,
                progress=False)  # fmt: skip
    assert run.stopped_early and run.timesteps < 100_000
    assert run.train_time < 30.0


def test_correction_penalty_is_the_weight_times_the_filters_correction():
    weight = 0.7
    penalised = make_task_env(replace(TINY, correction_penalty=weight), filtered=True)
    plain = make_task_env(replace(TINY, correction_penalty=0.0), filtered=True)
    try:
        penalised.reset(seed=4)
        plain.reset(seed=4)
        corrected = 0
        for _ in range(30):  # full speed sideways-and-turning: the filter has to change some of these
            action = np.array([1.0, 1.0, 1.0], dtype=np.float32)
            _, r, term, trunc, info = penalised.step(action)
            _, r0, *_ = plain.step(action)
            assert r == pytest.approx(r0 - weight * info["filter_correction"], abs=1e-12)
            corrected += info["filter_correction"] > 0
            if term or trunc:
                break
        assert corrected > 0
    finally:
        penalised.close()
        plain.close()
    with pytest.raises(ConfigError, match="correction_penalty"):
        make_task_env(replace(TINY, correction_penalty=-1.0), filtered=True)
