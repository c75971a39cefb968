"""Vector versions of the planar envs: ``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")``.

:class:`PlanarNavVectorEnv` steps ``N`` kinematic worlds. It runs the single env's own logic per
world (so every option works: faults, movers, obstacle memory, the local planner) and batches
what is the same computation in every world: each step it casts the lidar scans of all worlds
due a scan in one numpy call (:func:`envs.raycast.cast_batch`), the end-pose clearance of
every contact check in another (:func:`envs.analytic_scene.prism_clearances`), and fuses the
arrived scans into the worlds' obstacle memories and queries them in two more
(:func:`envs.obstacle_memory.add_scans`, :func:`envs.obstacle_memory.query_batch`). The sub-envs
use the closed-form backend (``physics="analytic"``, :mod:`envs.analytic_scene`) unless
``physics`` is given; with ``physics="bullet"`` each world keeps its PyBullet client and scans
on its own.

Semantics are :class:`gymnasium.vector.SyncVectorEnv`'s over ``gym.make`` of the same id and
kwargs: ``reset(seed=s)`` seeds world ``i`` with ``s + i``; observations are stacked, infos are
dicts of arrays with ``_key`` masks (``infos["free_region"]`` a length-``N`` object array of
:class:`sos_safety.Polytope`); episodes are truncated at the registered ``max_episode_steps``;
``metadata["autoreset_mode"]`` is ``AutoresetMode.NEXT_STEP``: the step after a world's episode
ends resets it (its action ignored, reward 0, not terminated or truncated).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from sos_safety import ConfigError, InputError

from .analytic_scene import AnalyticScene, prism_clearances
from .base import PlanarNavEnv
from .forest import ForestEnv
from .lturn import LTurnEnv
from .map_env import MapEnv
from .obstacle_memory import add_scans, query_batch
from .raycast import AnalyticLidar, cast_batch

logger = logging.getLogger(__name__)


def batch_infos(infos: Sequence[dict | None], n: int) -> dict:
    """Infos of ``n`` worlds as :class:`gymnasium.vector.SyncVectorEnv` batches them: per key an
    array over the worlds and a ``_key`` mask of the worlds that have it; numbers in arrays of
    their type, equal-shaped arrays stacked, dicts recursively, anything else (poses, polytopes,
    arrays whose shapes differ between worlds such as ``local_path``) in object arrays."""
    keys: dict[str, None] = {}
    for info in infos:
        for k in info or {}:
            keys.setdefault(k, None)
    out: dict = {}
    full = all(info is not None for info in infos)
    for key in keys:
        if full and all(key in info for info in infos):
            out[key], out["_" + key] = _batch_full([info[key] for info in infos], n), np.ones(n, dtype=bool)
            continue
        have = np.array([info is not None and key in info for info in infos])
        values = [info[key] if h else None for info, h in zip(infos, have, strict=True)]
        present = [v for v, h in zip(values, have, strict=True) if h]
        sample = next(v for v, h in zip(values, have, strict=True) if h)
        if isinstance(sample, dict):
            array: Any = batch_infos([v if h else None for v, h in zip(values, have, strict=True)], n)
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


def _batch_full(values: list, n: int) -> Any:
    """One key that every world's info has: :func:`batch_infos`' array for it, built in one call
    where the values are all numbers of one type or equal-shaped arrays."""
    sample = values[0]
    kind = type(sample)
    if isinstance(sample, dict):
        return batch_infos(values, n)
    if (kind in (int, float, bool) or isinstance(sample, np.number)) and all(type(v) is kind for v in values):
        return np.array(values, dtype=kind)
    if isinstance(sample, np.ndarray) and all(
        isinstance(v, np.ndarray) and v.shape == sample.shape and v.dtype == sample.dtype for v in values
    ):
        return np.stack(values)
    if kind in (int, float, bool) or isinstance(sample, np.number):  # mixed number types: cast as assigned
        array = np.zeros(n, dtype=kind)
    else:
        array = np.full(n, None, dtype=object)
    for i, v in enumerate(values):
        array[i] = v
    return array


class PlanarNavVectorEnv(VectorEnv):
    """``num_envs`` copies of a :class:`~envs.base.PlanarNavEnv` subclass, stepped together.

    Args:
        env_class: the single env's class.
        num_envs: ``N >= 1``.
        max_episode_steps: truncation (``None``: never), as ``gym.make``'s ``TimeLimit``.
        **kwargs: the single env's arguments, validated by it; ``physics`` defaults to ``"analytic"``.
    """

    def __init__(
        self, env_class: type[PlanarNavEnv], num_envs: int, max_episode_steps: int | None = None, **kwargs: Any
    ):
        if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
            raise ConfigError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if max_episode_steps is not None and (not isinstance(max_episode_steps, int) or max_episode_steps < 1):
            raise ConfigError(f"max_episode_steps must be a positive integer or None, got {max_episode_steps!r}")
        if kwargs.get("render_mode") == "human":
            raise ConfigError("a vector env has no window: use render_mode='rgb_array' (render() returns N frames)")
        kwargs.setdefault("physics", "analytic")
        self.envs: list[PlanarNavEnv] = []
        try:
            for _ in range(num_envs):
                self.envs.append(env_class(**kwargs))
        except Exception:
            for env in self.envs:
                env.close()
            raise
        first = self.envs[0]
        self.num_envs = num_envs
        self.max_episode_steps = max_episode_steps
        self.metadata = {**first.metadata, "autoreset_mode": AutoresetMode.NEXT_STEP}
        self.render_mode = first.render_mode
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._batched = all(
            isinstance(env._lidar, AnalyticLidar) and isinstance(env._scene, AnalyticScene) for env in self.envs
        )
        self._elapsed = np.zeros(num_envs, dtype=int)
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self._started = False

    # ------------------------------------------------------------------------------------------
    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict | None = None):
        """Reset every world (or those of ``options["reset_mask"]``); ``seed=s`` gives world ``i``
        the seed ``s + i``, a list one seed each."""
        if seed is None:
            seeds: list[int | None] = [None] * self.num_envs
        elif isinstance(seed, int) and not isinstance(seed, bool):
            seeds = [seed + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise InputError(f"seed must be an int or {self.num_envs} seeds, got {len(seeds)}")
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
        else:
            mask = np.asarray(mask)
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_ or not mask.any():
                raise InputError(f"options['reset_mask'] must be a ({self.num_envs},) bool array with a True")
        if not self._started and not mask.all():
            raise InputError("the first reset must reset every world (no reset_mask)")
        obs = self._obs if self._started else np.zeros(self.observation_space.shape, self.observation_space.dtype)
        out_infos: list[dict | None] = [None] * self.num_envs
        for i in np.flatnonzero(mask):
            obs[i], out_infos[i] = self.envs[i].reset(seed=seeds[i], options=options or None)
            self._elapsed[i] = 0
            self._autoreset[i] = False
        self._obs, self._started = obs, True
        return obs.copy(), batch_infos(out_infos, self.num_envs)

    def step(self, actions):
        """Step every world: act per world, cast all due scans in one batch, then observe."""
        if not self._started:
            raise InputError("call reset() before step()")
        A = np.asarray(actions, dtype=float)
        if A.shape != (self.num_envs, 3):
            raise InputError(f"actions must have shape ({self.num_envs}, 3), got {A.shape}")
        bad = ~np.isfinite(A).all(axis=1) & ~self._autoreset  # checked before any world moves
        if bad.any():
            raise InputError(f"actions of worlds {np.flatnonzero(bad).tolist()} contain NaN or inf")
        rewards = np.zeros(self.num_envs)
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = np.zeros(self.num_envs, dtype=bool)
        out_infos: list[dict | None] = [None] * self.num_envs
        acted: dict[int, dict] = {}
        moved = {}
        for i, env in enumerate(self.envs):
            if self._autoreset[i]:
                self._obs[i], out_infos[i] = env.reset()
                self._elapsed[i] = 0
            else:
                moved[i] = env._step_move(A[i])
        if self._batched and moved:
            # The end-pose clearance every contact check queries, for all worlds at once.
            envs = [self.envs[i] for i in moved]
            for e, c in zip(envs, prism_clearances([e._scene for e in envs], [e.pose for e in envs]), strict=True):
                e._scene.prefetch(e.pose, c)
        for i, m in moved.items():
            acted[i] = self.envs[i]._step_contact(m)
        if self._batched:
            due = [i for i in acted if self.envs[i]._scan_due()]
            if due:
                envs = [self.envs[i] for i in due]
                ranges, hit = cast_batch([e._lidar for e in envs], [e.pose for e in envs])
                for k, e in enumerate(envs):
                    e._lidar.prefetch(e.pose, ranges[k], hit[k])
        self._fuse_scans(list(acted))
        queried = [self.envs[i] for i in acted]
        args = [env._query_args() for env in queried]
        poses, nows, t_ends = [a[0] for a in args], [a[1] for a in args], [a[2] for a in args]
        fused = query_batch([env._memory for env in queried], poses, nows, t_ends) if queried else []
        for (i, a), f in zip(acted.items(), fused, strict=True):
            self._obs[i], rewards[i], terminated[i], _, out_infos[i] = self.envs[i]._step_observe(a, fused=f)
            self._elapsed[i] += 1
            truncated[i] = self.max_episode_steps is not None and self._elapsed[i] >= self.max_episode_steps
        self._autoreset = terminated | truncated
        return self._obs.copy(), rewards, terminated, truncated, batch_infos(out_infos, self.num_envs)

    def _fuse_scans(self, worlds: list[int]) -> None:
        """Take the due scans of ``worlds`` and fuse every arrived scan into its world's obstacle
        memory: the ``k``-th arrived scans of all worlds in one batch (:func:`add_scans`), in order."""
        pending = {i: self.envs[i]._take_scans() for i in worlds}
        for k in range(max((len(p) for p in pending.values()), default=0)):
            group = [(self.envs[i], p[k]) for i, p in pending.items() if len(p) > k]
            for env, _ in group:
                env._before_fusing()
            add_scans(
                [env._memory for env, _ in group],
                [p.scan for _, p in group],
                [p.odom_pose for _, p in group],
                [p.taken for _, p in group],
                [p.drift for _, p in group],
            )
            for env, p in group:
                env._fused(p)

    def render(self):
        return tuple(env.render() for env in self.envs)

    def close_extras(self, **kwargs: Any) -> None:
        for env in self.envs:
            env.close()

    # ------------------------------------------------------------------------------------------
    def get_attr(self, name: str) -> tuple:
        """The attribute ``name`` of every world (e.g. ``robot``, ``control_dt``)."""
        return tuple(getattr(env, name) for env in self.envs)

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple:
        """Call the method ``name`` of every world (or read the attribute)."""
        out = []
        for env in self.envs:
            f = getattr(env, name)
            out.append(f(*args, **kwargs) if callable(f) else f)
        return tuple(out)

    @property
    def robot(self):
        """The sub-envs' robot shape (the same in every world)."""
        return self.envs[0].robot

    @property
    def control_dt(self) -> float:
        return self.envs[0].control_dt


def forest_vector_env(num_envs: int = 1, **kwargs: Any) -> PlanarNavVectorEnv:
    """``SOSNav/Forest-v0``'s vector entry point."""
    return PlanarNavVectorEnv(ForestEnv, num_envs, **kwargs)


def lturn_vector_env(num_envs: int = 1, **kwargs: Any) -> PlanarNavVectorEnv:
    """``SOSNav/LTurn-v0``'s vector entry point."""
    return PlanarNavVectorEnv(LTurnEnv, num_envs, **kwargs)


def map_vector_env(num_envs: int = 1, **kwargs: Any) -> PlanarNavVectorEnv:
    """``SOSNav/Map-v0``'s vector entry point."""
    return PlanarNavVectorEnv(MapEnv, num_envs, **kwargs)
