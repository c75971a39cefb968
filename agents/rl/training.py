"""Train, save, load and evaluate stable-baselines3 agents on the sos-nav forest, with or without
the safety filter."""

from __future__ import annotations

import json
import logging
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import stable_baselines3
import torch
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor

from sos_safety import ConfigError

from .callbacks import EpisodeRecord, ProgressCallback, SafetyStatsCallback, WallClockBudget
from .config import ForestTask, PPOConfig, SACConfig, algo_config, algo_from_dict, task_from_dict, to_jsonable
from .env import make_task_env
from .vector import SB3VectorEnv, make_task_vector_env

logger = logging.getLogger(__name__)

ALGORITHMS: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC}
#: How the training worlds are stepped: SB3's DummyVecEnv / SubprocVecEnv over single PyBullet
#: envs, or ``"vector"``: the batched sos-nav vector env and the batched filter
#: (:func:`agents.rl.vector.make_task_vector_env`).
VEC_ENVS = ("dummy", "subproc", "vector")


@dataclass
class TrainingRun:
    """A trained agent and what happened while it learned."""

    model: BaseAlgorithm
    algo: str
    filtered: bool
    task: ForestTask
    hyperparameters: PPOConfig | SACConfig
    timesteps: int
    train_time: float
    episodes: list[EpisodeRecord]
    collisions: int
    uncertified: int
    failures: int
    stopped_early: bool = False
    path: Path | None = None


def _make_env_fn(task: ForestTask, filtered: bool):
    def make():
        return make_task_env(task, filtered)

    return make


def make_training_env(
    task: ForestTask, filtered: bool, n_envs: int = 1, seed: int = 0, vec_env: str = "dummy", workers: int = 1
):
    """``n_envs`` training worlds as an SB3 ``VecEnv`` with episode statistics: ``make_vec_env``
    over :func:`agents.rl.env.make_task_env` (each env inside a ``Monitor``), or for ``"vector"``
    the batched vector env (its worlds stepped in ``workers`` processes) behind
    :class:`agents.rl.vector.SB3VectorEnv` and a ``VecMonitor``."""
    if vec_env not in VEC_ENVS:
        raise ConfigError(f"vec_env must be one of {list(VEC_ENVS)}, got {vec_env!r}")
    if workers != 1 and vec_env != "vector":
        raise ConfigError(f'workers is for vec_env="vector" (the batched env), got vec_env={vec_env!r}')
    if vec_env == "vector":
        env = SB3VectorEnv(make_task_vector_env(task, filtered, n_envs, workers=workers))
        env.seed(seed)
        return VecMonitor(env)
    cls, kwargs = (SubprocVecEnv, {"start_method": "spawn"}) if vec_env == "subproc" else (DummyVecEnv, None)
    return make_vec_env(_make_env_fn(task, filtered), n_envs=n_envs, seed=seed, vec_env_cls=cls, vec_env_kwargs=kwargs)


def _build_model(algo: str, hparams: PPOConfig | SACConfig, env, seed: int) -> BaseAlgorithm:
    params = asdict(hparams)
    policy_kwargs: dict[str, Any] = {"net_arch": list(params.pop("net_arch"))}
    if algo == "ppo":
        policy_kwargs["log_std_init"] = params.pop("log_std_init")
    return ALGORITHMS[algo]("MlpPolicy", env, seed=seed, policy_kwargs=policy_kwargs, device="cpu", verbose=0, **params)


def train(
    algo: str = "ppo",
    filtered: bool = True,
    *,
    task: ForestTask | None = None,
    hyperparameters: PPOConfig | SACConfig | None = None,
    timesteps: int = 100_000,
    max_minutes: float | None = None,
    n_envs: int = 2,
    vec_env: str = "dummy",
    workers: int = 1,
    seed: int = 0,
    torch_threads: int | None = 1,
    progress: bool = True,
    out_dir: str | Path | None = None,
) -> TrainingRun:
    """Train ``algo`` on ``task`` for ``timesteps`` (or until ``max_minutes`` of wall time).

    With ``out_dir`` the model (``model.zip``), its configuration (``config.json``: algorithm,
    filter, task, hyperparameters, budget, versions) and the training episodes
    (``episodes.csv``) are written there. ``torch_threads`` caps torch's threads so that env
    workers and parallel runs do not fight over the cores (None: torch's default). ``workers``:
    processes stepping the worlds of ``vec_env="vector"``.
    """
    if algo not in ALGORITHMS:
        raise ConfigError(f"algo must be one of {sorted(ALGORITHMS)}, got {algo!r}")
    if not isinstance(timesteps, int) or timesteps < 1:
        raise ConfigError(f"timesteps must be a positive integer, got {timesteps!r}")
    task = ForestTask() if task is None else task
    hparams = algo_config(algo) if hyperparameters is None else hyperparameters
    if torch_threads is not None:
        torch.set_num_threads(torch_threads)
    env = make_training_env(task, filtered, n_envs=n_envs, seed=seed, vec_env=vec_env, workers=workers)
    try:
        model = _build_model(algo, hparams, env, seed)
        stats = SafetyStatsCallback()
        callbacks = [stats]
        budget = WallClockBudget(60.0 * max_minutes) if max_minutes is not None else None
        if budget is not None:
            callbacks.append(budget)
        if progress:
            label = f"{algo} {'filtered' if filtered else 'unfiltered'}"
            callbacks.append(ProgressCallback(timesteps, stats, desc=label))
        t0 = time.perf_counter()
        model.learn(total_timesteps=timesteps, callback=CallbackList(callbacks))
        train_time = time.perf_counter() - t0
    finally:
        env.close()
    run = TrainingRun(
        model=model,
        algo=algo,
        filtered=filtered,
        task=task,
        hyperparameters=hparams,
        timesteps=int(model.num_timesteps),
        train_time=train_time,
        episodes=stats.episodes,
        collisions=stats.collisions,
        uncertified=stats.uncertified,
        failures=stats.failures,
        stopped_early=bool(budget is not None and budget.stopped_early),
    )
    logger.info(
        "%s (%s): %d steps in %.0f s, %d episodes, %d collisions",
        algo,
        "filtered" if filtered else "unfiltered",
        run.timesteps,
        train_time,
        len(run.episodes),
        run.collisions,
    )
    if out_dir is not None:
        save_run(run, out_dir, n_envs=n_envs, vec_env=vec_env, workers=workers, seed=seed)
    return run


def save_run(run: TrainingRun, out_dir: str | Path, **extra: Any) -> Path:
    """Write ``model.zip``, ``config.json`` and ``episodes.csv`` of ``run`` under ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run.model.save(out / "model.zip")
    config = {
        "algo": run.algo,
        "filtered": run.filtered,
        "task": to_jsonable(run.task),
        "hyperparameters": to_jsonable(run.hyperparameters),
        "timesteps": run.timesteps,
        "train_time_s": run.train_time,
        "stopped_early": run.stopped_early,
        "training_collisions": run.collisions,
        "versions": {
            "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__,
            "python": platform.python_version(),
        },
        **extra,
    }
    (out / "config.json").write_text(json.dumps(config, indent=2))
    write_episodes_csv(run.episodes, out / "episodes.csv")
    run.path = out
    return out


def write_episodes_csv(episodes: list[EpisodeRecord], path: Path) -> None:
    names = list(EpisodeRecord.__dataclass_fields__)
    lines = [",".join(names)]
    for e in episodes:
        lines.append(",".join(str(int(v) if isinstance(v, bool) else v) for v in asdict(e).values()))
    path.write_text("\n".join(lines) + "\n")


def load_run(path: str | Path) -> tuple[BaseAlgorithm, dict[str, Any], ForestTask]:
    """The model saved by :func:`save_run`, its config dict and its task."""
    path = Path(path)
    config_file = path / "config.json"
    if not config_file.is_file():
        raise FileNotFoundError(f"{config_file} not found: not a directory written by agents.rl.save_run")
    config = json.loads(config_file.read_text())
    algo = config["algo"]
    if algo not in ALGORITHMS:
        raise ConfigError(f"{config_file}: unknown algo {algo!r}")
    algo_from_dict(algo, config["hyperparameters"])  # validates the saved hyperparameters
    model = ALGORITHMS[algo].load(path / "model.zip", device="cpu")
    return model, config, task_from_dict(config["task"])


@dataclass
class EvaluationSummary:
    """Per-episode results of :func:`evaluate` and their aggregates (``evaluate_policy``-style).

    ``trajectories`` holds, per episode, the driven poses ``(T, 3)`` and the world they were
    driven in (obstacles, bounds, goal, the robot footprint) for plotting.
    """

    rows: list[dict[str, Any]] = field(default_factory=list)
    trajectories: list[dict[str, Any]] = field(default_factory=list)

    def _col(self, key: str) -> np.ndarray:
        return np.array([r[key] for r in self.rows], dtype=float)

    @property
    def n_episodes(self) -> int:
        return len(self.rows)

    @property
    def mean_return(self) -> float:
        return float(self._col("return").mean())

    @property
    def std_return(self) -> float:
        return float(self._col("return").std())

    @property
    def success_rate(self) -> float:
        return float(self._col("success").mean())

    @property
    def collisions(self) -> int:
        return int(self._col("collisions").sum())

    @property
    def collision_episodes(self) -> int:
        return int((self._col("collisions") > 0).sum())

    @property
    def interventions(self) -> int:
        return int(self._col("filter_interventions").sum())

    @property
    def uncertified(self) -> int:
        return int(self._col("uncertified").sum())

    def as_dict(self) -> dict[str, float]:
        return {
            "episodes": self.n_episodes,
            "mean_return": self.mean_return,
            "std_return": self.std_return,
            "success_rate": self.success_rate,
            "collisions": self.collisions,
            "collision_episodes": self.collision_episodes,
            "mean_length": float(self._col("length").mean()),
            "filter_interventions": self.interventions,
            "uncertified": self.uncertified,
        }


def evaluate(
    model: BaseAlgorithm,
    task: ForestTask,
    filtered: bool,
    n_episodes: int = 20,
    first_seed: int = 10_000,
    deterministic: bool = True,
) -> EvaluationSummary:
    """Run ``n_episodes`` on forests ``first_seed, first_seed + 1, ...`` (unseen in training)."""
    if not isinstance(n_episodes, int) or n_episodes < 1:
        raise ConfigError(f"n_episodes must be a positive integer, got {n_episodes!r}")
    env = make_task_env(task, filtered)
    summary = EvaluationSummary()
    try:
        for i in range(n_episodes):
            seed = first_seed + i
            obs, info = env.reset(seed=seed)
            poses = [info["pose"].as_array()]
            total, steps, done = 0.0, 0, False
            while not done:
                action, _ = model.predict(obs, deterministic=deterministic)
                obs, reward, terminated, truncated, info = env.step(action)
                poses.append(info["pose"].as_array())
                total += float(reward)
                steps += 1
                done = terminated or truncated
            world = env.unwrapped.world
            summary.trajectories.append(
                {
                    "seed": seed,
                    "poses": np.asarray(poses),
                    "circles": np.asarray(world.map.circles),
                    "boxes": np.asarray(world.map.boxes),
                    "bounds": world.map.bounds,
                    "goal": world.goal.as_array(),
                    "footprint": env.unwrapped._footprint,
                }
            )
            summary.rows.append(
                {
                    "seed": seed,
                    "return": total,
                    "length": steps,
                    "success": bool(info["is_success"] and info["collisions"] == 0),
                    "collisions": int(info["collisions"]),
                    "filter_interventions": int(info.get("filter_interventions", 0)),
                    "uncertified": int(info.get("filter_uncertified", 0)),
                }
            )
    finally:
        env.close()
    return summary
