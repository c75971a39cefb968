"""The environment stack the RL agents see: ``gym.make`` -> optional :class:`sos_safety.SafetyFilter`
-> actions rescaled to ``[-1, 1]`` -> :class:`CompactObservation`."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.wrappers import RescaleAction

import envs  # noqa: F401  (registers the SOSNav ids)
from sos_safety import ConfigError, SafetyFilter

from .config import ForestTask

#: Positions in the observation are divided by this (m), so most lie in [-1, 1].
POSITION_SCALE = 5.0


def compact_observation_space(n_beams: int, n_sectors: int) -> spaces.Box:
    """The space of :func:`compact_observation`'s rows (``n_sectors + 11`` entries in [-10, 10])."""
    if not isinstance(n_sectors, int) or n_sectors < 1 or n_beams % n_sectors:
        raise ConfigError(f"n_sectors must be a positive divisor of the {n_beams} lidar beams, got {n_sectors!r}")
    k = n_sectors + 11
    return spaces.Box(-np.ones(k, np.float32) * 10, np.ones(k, np.float32) * 10, dtype=np.float32)


def compact_observation(
    observation: np.ndarray, n_beams: int, n_sectors: int, lidar_range: float, twist_scale: np.ndarray
) -> np.ndarray:
    """One sos-nav observation ``(n_beams + 11,)`` or a batch ``(N, n_beams + 11)``, compacted
    as :class:`CompactObservation` says."""
    o = np.asarray(observation, dtype=np.float64)
    n = n_beams
    sectors = o[..., :n].reshape(o.shape[:-1] + (n_sectors, -1)).min(axis=-1) / lidar_range
    ref, goal, twist = o[..., n : n + 4].copy(), o[..., n + 4 : n + 8].copy(), o[..., n + 8 : n + 11]
    ref[..., :2] /= POSITION_SCALE
    goal[..., :2] /= POSITION_SCALE
    out = np.concatenate([sectors, ref, goal, twist / twist_scale], axis=-1)
    return np.clip(out, -10.0, 10.0).astype(np.float32)


class CompactObservation(gym.ObservationWrapper):
    """Min-pools the lidar ranges into ``n_sectors`` sectors and scales every entry to about [-1, 1].

    Input: a sos-nav observation ``[ranges (n), reference (4), goal (4), twist (3)]`` (see
    :class:`envs.ForestEnv`). Output, float32: ``n_sectors`` values ``min(range in sector) /
    lidar_range``, then reference and goal positions divided by :data:`POSITION_SCALE` (m) with
    their cos/sin unchanged, then the last twist divided by the action bounds. Min-pooling keeps
    the nearest return of each sector, the one that matters for avoidance.
    """

    def __init__(self, env: gym.Env, n_sectors: int = 36):
        super().__init__(env)
        u = env.unwrapped
        n_beams = env.observation_space.shape[0] - 11
        self.observation_space = compact_observation_space(n_beams, n_sectors)
        self.n_beams, self.n_sectors = n_beams, n_sectors
        self._range = float(u.lidar_range)
        self._twist_scale = np.array([u.v_max, u.v_max, u.omega_max])

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return compact_observation(observation, self.n_beams, self.n_sectors, self._range, self._twist_scale)


class CorrectionPenalty(gym.Wrapper):
    """Subtracts ``weight * info["filter_correction"]`` from each reward (see :class:`ForestTask`)."""

    def __init__(self, env: gym.Env, weight: float):
        super().__init__(env)
        if not np.isfinite(weight) or weight < 0:
            raise ConfigError(f"correction_penalty must be a finite number >= 0, got {weight!r}")
        self.weight = float(weight)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward - self.weight * float(info.get("filter_correction", 0.0)), terminated, truncated, info


def make_task_env(task: ForestTask, filtered: bool, render_mode: str | None = None, **env_overrides: Any) -> gym.Env:
    """One environment of ``task``, behind the safety filter when ``filtered``.

    The filter sits directly on the sos-nav env so that it certifies the twist in the env's own
    units; the policy's ``[-1, 1]`` actions are rescaled to the twist box before the filter.
    """
    kwargs = task.env_kwargs()
    kwargs.update(env_overrides)
    env = gym.make(task.env_id, max_episode_steps=task.max_episode_steps, render_mode=render_mode, **kwargs)
    if filtered:
        env = CorrectionPenalty(SafetyFilter(env), task.correction_penalty)
    unit = np.ones(3, dtype=np.float32)
    env = RescaleAction(env, -unit, unit)
    return CompactObservation(env, task.lidar_sectors)
