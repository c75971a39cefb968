"""Gymnasium 1.x vector environments for stable-baselines3.

SB3 trains on its own :class:`~stable_baselines3.common.vec_env.VecEnv` interface (reset returns
observations only, ``step`` returns a list of info dicts, a finished env is reset in the same
step with its last observation in ``info["terminal_observation"]``). :class:`SB3VectorEnv`
presents any :class:`gymnasium.vector.VectorEnv` that way, for both of Gymnasium's autoreset
modes:

* ``SAME_STEP``: the vector env already resets in the step; its ``infos["final_obs"]`` /
  ``infos["final_info"]`` become ``terminal_observation`` and the finished env's info;
* ``NEXT_STEP`` (Gymnasium's default): the finished envs are reset at once with
  ``reset(options={"reset_mask": done})`` (what ``SyncVectorEnv`` and the sos-nav vector envs
  accept), so that no step of the budget is spent on Gymnasium's ignored reset step.

:func:`make_task_vector_env` builds the RL forest task as one vector env: the batched sos-nav
env, :class:`sos_safety.VectorSafetyFilter` when filtered, actions rescaled from ``[-1, 1]`` and
:class:`VectorCompactObservation`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.wrappers.vector import RescaleAction
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvObs, VecEnvStepReturn

from sos_safety import ConfigError

from .config import ForestTask
from .env import compact_observation, compact_observation_space


def unbatch_infos(infos: dict[str, Any], num_envs: int) -> list[dict[str, Any]]:
    """Gymnasium's batched infos (``{key: values, "_key": mask}``, nested for dict entries) as
    one dict per env: env ``i`` gets ``key`` where ``infos["_key"][i]`` is true."""
    out: list[dict[str, Any]] = [{} for _ in range(num_envs)]
    for key, values in infos.items():
        if key.startswith("_"):
            continue
        mask = infos.get(f"_{key}", np.ones(num_envs, dtype=bool))
        if isinstance(values, dict):
            for i, sub in enumerate(unbatch_infos(values, num_envs)):
                if mask[i]:
                    out[i][key] = sub
            continue
        for i in range(num_envs):
            if mask[i]:
                out[i][key] = values[i]
    return out


class SB3VectorEnv(VecEnv):
    """A Gymnasium :class:`~gymnasium.vector.VectorEnv` behind SB3's ``VecEnv`` interface.

    Episode statistics (``info["episode"]``) come from wrapping it in SB3's ``VecMonitor``.
    """

    def __init__(self, env: VectorEnv):
        if not isinstance(env, VectorEnv):
            raise ConfigError(f"SB3VectorEnv wraps a gymnasium.vector.VectorEnv, got {type(env).__name__}")
        mode = env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        mode = AutoresetMode(mode) if isinstance(mode, str) else mode
        if mode not in (AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP):
            raise ConfigError(f"SB3VectorEnv needs a SAME_STEP or NEXT_STEP autoreset vector env, got {mode}")
        self.env, self.autoreset_mode = env, mode
        super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)
        self._actions: np.ndarray | None = None
        self._seed: int | None = None

    def reset(self) -> VecEnvObs:
        obs, infos = self.env.reset(seed=self._seed)
        self._seed = None  # seeded once; later resets continue the sub-envs' generators
        self.reset_infos = unbatch_infos(infos, self.num_envs)
        return obs

    def seed(self, seed: int | None = None) -> Sequence[None | int]:
        self._seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, terminated, truncated, infos = self.env.step(self._actions)
        done = np.logical_or(terminated, truncated)
        if self.autoreset_mode == AutoresetMode.SAME_STEP:
            final_obs = infos.pop("final_obs", None)
            final_info = infos.pop("final_info", None)
            infos.pop("_final_obs", None)
            infos.pop("_final_info", None)
            out = unbatch_infos(infos, self.num_envs)
            finals = unbatch_infos(final_info, self.num_envs) if final_info is not None else out
            for i in np.flatnonzero(done):
                out[i] = dict(finals[i])
                out[i]["terminal_observation"] = final_obs[i]
        else:
            out = unbatch_infos(infos, self.num_envs)
            if done.any():
                for i in np.flatnonzero(done):
                    out[i]["terminal_observation"] = obs[i].copy()
                reset_obs, _ = self.env.reset(options={"reset_mask": done})
                obs = np.where(done.reshape((-1,) + (1,) * (obs.ndim - 1)), reset_obs, obs)
        for i in range(self.num_envs):
            out[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return obs, np.asarray(rewards, dtype=np.float32), done, out

    def close(self) -> None:
        self.env.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [self._unwrapped_attr(attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        raise ConfigError("SB3VectorEnv does not set attributes of the batched env's worlds")

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        raise ConfigError("SB3VectorEnv does not call methods of the batched env's worlds")

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices=None) -> list[bool]:
        return [False] * len(self._get_indices(indices))

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None] * self.num_envs

    def _unwrapped_attr(self, name: str) -> Any:
        env = self.env
        while True:
            if name in vars(env) or hasattr(type(env), name):
                return getattr(env, name)
            inner = getattr(env, "env", None)
            if inner is None:
                raise AttributeError(f"the vector env has no attribute {name!r}")
            env = inner


class VectorCorrectionPenalty(gym.vector.VectorWrapper):
    """:class:`agents.rl.env.CorrectionPenalty` on a batch: each world's reward less ``weight``
    times its filter correction (none for a world being reset)."""

    def __init__(self, env: VectorEnv, weight: float):
        super().__init__(env)
        if not np.isfinite(weight) or weight < 0:
            raise ConfigError(f"correction_penalty must be a finite number >= 0, got {weight!r}")
        self.weight = float(weight)

    def step(self, actions):
        obs, rewards, terminated, truncated, infos = self.env.step(actions)
        if "filter_correction" in infos:
            correction = np.where(infos["_filter_correction"], infos["filter_correction"], 0.0)
            rewards = np.asarray(rewards, dtype=float) - self.weight * correction.astype(float)
        return obs, rewards, terminated, truncated, infos


class VectorCompactObservation(gym.vector.VectorObservationWrapper):
    """:class:`agents.rl.env.CompactObservation` on a batch: the same pooling and scaling, row by row."""

    def __init__(self, env: VectorEnv, n_sectors: int, lidar_range: float, twist_scale: np.ndarray):
        super().__init__(env)
        n_beams = env.single_observation_space.shape[0] - 11
        self.n_beams, self.n_sectors = n_beams, n_sectors
        self._range, self._twist_scale = float(lidar_range), np.asarray(twist_scale, dtype=float)
        self.single_observation_space = compact_observation_space(n_beams, n_sectors)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, env.num_envs)

    def observations(self, observations: np.ndarray) -> np.ndarray:
        return compact_observation(observations, self.n_beams, self.n_sectors, self._range, self._twist_scale)


def _sub_env_attr(env: VectorEnv, name: str) -> Any:
    """An attribute every world of ``env`` shares (the sos-nav vector envs carry it themselves;
    Gymnasium's Sync/AsyncVectorEnv answer ``get_attr``)."""
    value = getattr(env.unwrapped, name, None)
    if value is None:
        value = env.get_attr(name)[0]
    return value


def make_task_vector_env(
    task: ForestTask, filtered: bool, num_envs: int, vectorization_mode: str = "vector_entry_point", workers: int = 1
) -> VectorEnv:
    """``num_envs`` worlds of ``task`` as one vector env: ``gym.make_vec`` (the batched sos-nav
    env by default; ``"sync"`` steps single PyBullet envs in turn), then the batched safety
    filter when ``filtered``, actions rescaled from ``[-1, 1]`` and the compact observation; the
    same stack as :func:`agents.rl.env.make_task_env`, row by row. ``workers``: processes that
    step the batched env's worlds (:class:`envs.vector.PlanarNavVectorEnv`; the filter and the
    learner stay in this one)."""
    if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
        raise ConfigError(f"num_envs must be a positive integer, got {num_envs!r}")
    if workers != 1 and vectorization_mode != "vector_entry_point":
        raise ConfigError(
            'workers is an option of the batched sos-nav vector env (vectorization_mode="vector_entry_point")'
        )
    extra = {"workers": workers} if vectorization_mode == "vector_entry_point" else {}
    env = gym.make_vec(
        task.env_id,
        num_envs=num_envs,
        vectorization_mode=vectorization_mode,
        max_episode_steps=task.max_episode_steps,
        **extra,
        **task.env_kwargs(),
    )
    twist_scale = np.array([_sub_env_attr(env, "v_max")] * 2 + [_sub_env_attr(env, "omega_max")], dtype=float)
    lidar_range = float(_sub_env_attr(env, "lidar_range"))
    if filtered:
        from sos_safety import VectorSafetyFilter

        env = VectorCorrectionPenalty(VectorSafetyFilter(env), task.correction_penalty)
    unit = np.ones(3, dtype=np.float32)
    env = RescaleAction(env, -unit, unit)
    return VectorCompactObservation(env, task.lidar_sectors, lidar_range, twist_scale)
