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
on its own. ``workers=K`` spreads the worlds over this process and ``K - 1`` worker processes
that step their shares at the same time (one per core: the batched step is single-threaded).

Semantics are :class:`gymnasium.vector.SyncVectorEnv`'s over ``gym.make`` of the same id and
kwargs: ``reset(seed=s)`` seeds world ``i`` with ``s + i``; observations are stacked, infos are
dicts of arrays with ``_key`` masks (``infos["free_region"]`` a length-``N`` object array of
:class:`sos_safety.Polytope`); episodes are truncated at the registered ``max_episode_steps``;
``metadata["autoreset_mode"]`` is ``AutoresetMode.NEXT_STEP``: the step after a world's episode
ends resets it (its action ignored, reward 0, not terminated or truncated).
"""

from __future__ import annotations

import logging
import multiprocessing
import pickle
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


class _Worlds:
    """The worlds that one process steps: the single env's own logic per world, with the same
    computation of every world batched (the scans' cast, the end-pose clearances, the obstacle
    memories' fusion and query)."""

    def __init__(self, env_class: type[PlanarNavEnv], n: int, max_episode_steps: int | None, kwargs: dict):
        self.envs: list[PlanarNavEnv] = []
        try:
            for _ in range(n):
                self.envs.append(env_class(**kwargs))
        except Exception:
            self.close()
            raise
        self.max_episode_steps = max_episode_steps
        self.batched = all(
            isinstance(env._lidar, AnalyticLidar) and isinstance(env._scene, AnalyticScene) for env in self.envs
        )
        first = self.envs[0]
        self._obs = np.zeros((n, *first.observation_space.shape), first.observation_space.dtype)
        self._elapsed = np.zeros(n, dtype=int)
        self._autoreset = np.zeros(n, dtype=bool)

    def spaces(self) -> tuple:
        first = self.envs[0]
        return first.observation_space, first.action_space, first.metadata, first.render_mode

    def reset(self, seeds: list, mask: np.ndarray, options: dict | None) -> tuple[np.ndarray, list]:
        """Reset the worlds of ``mask``; the observations of all worlds and the infos (``None``
        for those not reset)."""
        infos: list[dict | None] = [None] * len(self.envs)
        for i in np.flatnonzero(mask):
            self._obs[i], infos[i] = self.envs[i].reset(seed=seeds[i], options=options)
            self._elapsed[i] = 0
            self._autoreset[i] = False
        return self._obs.copy(), infos

    def step(self, A: np.ndarray) -> tuple:
        """Step every world with its row of ``A`` (validated by the caller); worlds whose episode
        ended on the previous step are reset instead."""
        n = len(self.envs)
        rewards = np.zeros(n)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        infos: list[dict | None] = [None] * n
        acted: dict[int, dict] = {}
        moved = {}
        for i, env in enumerate(self.envs):
            if self._autoreset[i]:
                self._obs[i], infos[i] = env.reset()
                self._elapsed[i] = 0
            else:
                moved[i] = env._step_move(A[i])
        if self.batched and moved:
            # The end-pose clearance every contact check queries, for all worlds at once.
            envs = [self.envs[i] for i in moved]
            for e, c in zip(envs, prism_clearances([e._scene for e in envs], [e.pose for e in envs]), strict=True):
                e._scene.prefetch(e.pose, c)
        for i, m in moved.items():
            acted[i] = self.envs[i]._step_contact(m)
        if self.batched:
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
            self._obs[i], rewards[i], terminated[i], _, infos[i] = self.envs[i]._step_observe(a, fused=f)
            self._elapsed[i] += 1
            truncated[i] = self.max_episode_steps is not None and self._elapsed[i] >= self.max_episode_steps
        self._autoreset = terminated | truncated
        return self._obs.copy(), rewards, terminated, truncated, infos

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

    def render(self) -> tuple:
        return tuple(env.render() for env in self.envs)

    def get_attr(self, name: str) -> tuple:
        return tuple(getattr(env, name) for env in self.envs)

    def call(self, name: str, args: tuple, kwargs: dict) -> tuple:
        out = []
        for env in self.envs:
            f = getattr(env, name)
            out.append(f(*args, **kwargs) if callable(f) else f)
        return tuple(out)

    def close(self) -> None:
        for env in self.envs:
            env.close()


def _serve(conn, env_class: type[PlanarNavEnv], n: int, max_episode_steps: int | None, kwargs: dict) -> None:
    """A worker process: build ``n`` worlds and answer the parent's ``(method, args)`` calls on
    them with ``("ok", result)`` or ``("error", exception)`` until ``close``."""
    try:
        worlds = _Worlds(env_class, n, max_episode_steps, kwargs)
    except BaseException as exc:  # noqa: BLE001  (re-raised in the parent)
        conn.send(("error", _picklable(exc)))
        conn.close()
        return
    conn.send(("ok", None))
    while True:
        try:
            method, args = conn.recv()
        except (EOFError, KeyboardInterrupt):
            break
        try:
            conn.send(("ok", getattr(worlds, method)(*args)))
        except BaseException as exc:  # noqa: BLE001  (re-raised in the parent)
            conn.send(("error", _picklable(exc)))
        if method == "close":
            break
    conn.close()


def _picklable(exc: BaseException) -> BaseException:
    """``exc`` if it survives pickling, else a RuntimeError carrying its type and message."""
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:  # noqa: BLE001
        return RuntimeError(f"{type(exc).__name__}: {exc}")


class _RemoteWorlds:
    """:class:`_Worlds` in a worker process."""

    def __init__(
        self,
        env_class: type[PlanarNavEnv],
        n: int,
        max_episode_steps: int | None,
        kwargs: dict,
        start_method: str | None,
    ):
        ctx = multiprocessing.get_context(start_method)
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(
            target=_serve, args=(child, env_class, n, max_episode_steps, kwargs), daemon=True, name="sos-nav-worlds"
        )
        self.process.start()
        child.close()
        self.closed = False
        self.receive()

    def send(self, method: str, *args: Any) -> None:
        self.conn.send((method, args))

    def receive(self) -> Any:
        try:
            status, value = self.conn.recv()
        except EOFError as exc:
            raise RuntimeError(f"a worker process of the vector env died (exit code {self.process.exitcode})") from exc
        if status == "error":
            raise value
        return value

    def __getattr__(self, method: str):
        if method.startswith("_"):
            raise AttributeError(method)

        def remote(*args: Any) -> Any:
            self.send(method, *args)
            return self.receive()

        return remote

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            self.send("close")
            self.receive()
        except Exception:  # noqa: BLE001  (a dead worker is closed already)
            pass
        self.process.join(timeout=5)
        if self.process.is_alive():
            self.process.terminate()
        self.conn.close()


class PlanarNavVectorEnv(VectorEnv):
    """``num_envs`` copies of a :class:`~envs.base.PlanarNavEnv` subclass, stepped together.

    Args:
        env_class: the single env's class.
        num_envs: ``N >= 1``.
        max_episode_steps: truncation (``None``: never), as ``gym.make``'s ``TimeLimit``.
        workers: processes that step the worlds (``1 <= workers <= N``): this one steps the first
            ``ceil(N / workers)`` worlds and each of ``workers - 1`` worker processes a share of
            the rest, all at the same time, each share batched as above. The results
            equal ``workers=1``'s bit for bit (each world's episode depends on its own seed
            only); use one worker per core. With ``workers > 1``, :attr:`envs` holds this
            process's worlds only; :meth:`get_attr` and :meth:`call` reach all of them.
        start_method: how the worker processes start (:mod:`multiprocessing`'s ``"fork"``,
            ``"spawn"`` or ``"forkserver"``; ``None``: the platform's default). With ``"spawn"``
            and ``"forkserver"`` the script that makes the env needs the
            ``if __name__ == "__main__":`` guard, as for any spawned process.
        **kwargs: the single env's arguments, validated by it; ``physics`` defaults to ``"analytic"``.
    """

    def __init__(
        self,
        env_class: type[PlanarNavEnv],
        num_envs: int,
        max_episode_steps: int | None = None,
        workers: int = 1,
        start_method: str | None = None,
        **kwargs: Any,
    ):
        if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
            raise ConfigError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if max_episode_steps is not None and (not isinstance(max_episode_steps, int) or max_episode_steps < 1):
            raise ConfigError(f"max_episode_steps must be a positive integer or None, got {max_episode_steps!r}")
        if not isinstance(workers, int) or isinstance(workers, bool) or not 1 <= workers <= num_envs:
            raise ConfigError(f"workers must be an integer from 1 to num_envs = {num_envs}, got {workers!r}")
        if kwargs.get("render_mode") == "human":
            raise ConfigError("a vector env has no window: use render_mode='rgb_array' (render() returns N frames)")
        kwargs.setdefault("physics", "analytic")
        # World i lives in share k for bounds[k] <= i < bounds[k + 1]; share 0 in this process.
        sizes = [len(part) for part in np.array_split(np.arange(num_envs), workers)]
        self._bounds = np.concatenate([[0], np.cumsum(sizes)]).tolist()
        if start_method is not None and start_method not in multiprocessing.get_all_start_methods():
            raise ConfigError(
                f"start_method must be one of {multiprocessing.get_all_start_methods()} or None, got {start_method!r}"
            )
        # The workers first: a forked one then copies no world of this process.
        self._local: _Worlds | None = None
        self._remote: list[_RemoteWorlds] = []
        try:
            for size in sizes[1:]:
                self._remote.append(_RemoteWorlds(env_class, size, max_episode_steps, kwargs, start_method))
            self._local = _Worlds(env_class, sizes[0], max_episode_steps, kwargs)
        except Exception:
            self.close_extras()
            raise
        self.envs = self._local.envs
        single_obs, single_act, metadata, render_mode = self._local.spaces()
        self.num_envs = num_envs
        self.workers = workers
        self.max_episode_steps = max_episode_steps
        self.metadata = {**metadata, "autoreset_mode": AutoresetMode.NEXT_STEP}
        self.render_mode = render_mode
        self.single_observation_space = single_obs
        self.single_action_space = single_act
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self._started = False

    def _shares(self) -> list[tuple[_Worlds | _RemoteWorlds, slice]]:
        b = self._bounds
        return [(w, slice(b[k], b[k + 1])) for k, w in enumerate([self._local, *self._remote])]

    def _gather(self, method: str, per_share) -> list:
        """Call ``method`` on every share, the workers' first (they run while this process works
        on its own share); ``per_share(slice)`` gives each its arguments."""
        shares = self._shares()
        for worlds, part in shares[1:]:
            worlds.send(method, *per_share(part))
        error = None
        results = []
        try:
            results.append(getattr(self._local, method)(*per_share(shares[0][1])))
        except Exception as exc:  # receive every answer before raising, so the pipes stay in step
            error = exc
        for worlds, _ in shares[1:]:
            try:
                results.append(worlds.receive())
            except Exception as exc:
                error = error or exc
        if error is not None:
            raise error
        return results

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
        results = self._gather("reset", lambda part: (seeds[part], mask[part], options or None))
        self._autoreset[mask] = False
        self._started = True
        obs = np.concatenate([r[0] for r in results])
        return obs, batch_infos([info for r in results for info in r[1]], self.num_envs)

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
        results = self._gather("step", lambda part: (A[part],))
        if len(results) == 1:
            obs, rewards, terminated, truncated, infos = results[0]
        else:
            obs, rewards, terminated, truncated = (np.concatenate([r[j] for r in results]) for j in range(4))
            infos = [info for r in results for info in r[4]]
        self._autoreset = terminated | truncated
        return obs, rewards, terminated, truncated, batch_infos(infos, self.num_envs)

    def render(self):
        return tuple(frame for frames in self._gather("render", lambda part: ()) for frame in frames)

    def close_extras(self, **kwargs: Any) -> None:
        for worlds in getattr(self, "_remote", []):
            worlds.close()
        if getattr(self, "_local", None) is not None:
            self._local.close()

    # ------------------------------------------------------------------------------------------
    def get_attr(self, name: str) -> tuple:
        """The attribute ``name`` of every world (e.g. ``robot``, ``control_dt``)."""
        return tuple(v for values in self._gather("get_attr", lambda part: (name,)) for v in values)

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple:
        """Call the method ``name`` of every world (or read the attribute)."""
        return tuple(v for values in self._gather("call", lambda part: (name, args, kwargs)) for v in values)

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
