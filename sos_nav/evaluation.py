"""Evaluation sweeps: many independent episodes of (world, method, robot, seed), run in parallel.

A :class:`Job` names one episode; :func:`run_job` runs it (in whatever process it lands in) and
returns a plain, picklable :class:`RunResult`; :func:`run_jobs` runs a list of jobs on a backend:

* ``"process"`` (default): a ``spawn`` process pool of ``workers`` processes on this machine
  (``workers=1`` runs in this process);
* ``"ray"``: one Ray task per job (``pip install 'sos-nav[cluster]'``). It connects to the
  cluster named by the ``RAY_ADDRESS`` environment variable, or starts a local Ray with
  ``workers`` CPUs when none is set; an already initialised Ray is used as it is.

Every method is scored by the same function, :func:`envs.episode_metrics`, through
:func:`agents.rollout.rollout`. Results come back in the order of the jobs whatever the backend,
and an episode depends only on its job (the world and the lidar are seeded from it), so the
backends give the same per-seed results.
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

logger = logging.getLogger(__name__)

#: World name -> gymnasium id.
WORLDS: dict[str, str] = {
    "lturn": "SOSNav/LTurn-v0",
    "forest": "SOSNav/Forest-v0",
    "indoor": "SOSNav/IndoorA1-v0",
    "crowd": "SOSNav/Crowd-v0",
}

#: Method name -> (label in tables, how the agent is built from the env).
METHODS: dict[str, tuple[str, Callable]] = {}


def _register(name: str, label: str):
    def deco(factory: Callable) -> Callable:
        METHODS[name] = (label, factory)
        return factory

    return deco


@_register("sos", "Ours (SOS)")
def _sos(env):
    from agents import SOSTrackerAgent

    return SOSTrackerAgent.for_env(env)


@_register("sos_paper", "Ours (paper weights, end pose only)")
def _sos_paper(env):
    """The paper's settings as written: ``Q_R = 0.1 I`` and only the end pose certified."""
    from agents import SOSTrackerAgent

    return SOSTrackerAgent.for_env(env, Q_R=0.1 * np.eye(4), certify_sweep=False, sweep_substeps=1)


@_register("rmp_conservative", "RMP (cons.)")
def _rmp_conservative(env):
    from agents import RMPAgent

    return RMPAgent.for_env(env, preset="conservative")


@_register("rmp_aggressive", "RMP (agg.)")
def _rmp_aggressive(env):
    from agents import RMPAgent

    return RMPAgent.for_env(env, preset="aggressive")


@_register("cbf", "Circle CBF")
def _cbf(env):
    from agents import CircleCBFAgent

    return CircleCBFAgent.for_env(env, circles=1)


@_register("cbf3", "3-circle CBF")
def _cbf3(env):
    from agents import CircleCBFAgent

    return CircleCBFAgent.for_env(env, circles=3)


@_register("dwa", "DWA (footprint)")
def _dwa(env):
    from agents import DWAAgent

    return DWAAgent.for_env(env)


@_register("mppi", "MPPI (footprint)")
def _mppi(env):
    from agents import MPPIAgent

    return MPPIAgent.for_env(env)


BACKENDS = ("process", "ray")


@dataclass(frozen=True)
class Job:
    """One episode: ``world`` (a :data:`WORLDS` key), ``method`` (a :data:`METHODS` key), robot
    shape name, seed, extra env constructor options and an optional step cap."""

    world: str
    method: str
    robot: str
    seed: int
    env_kwargs: dict = field(default_factory=dict)
    max_steps: int | None = None

    def __post_init__(self):
        if self.world not in WORLDS:
            raise ValueError(f"unknown world {self.world!r}; choose one of {sorted(WORLDS)}")
        if self.method not in METHODS:
            raise ValueError(f"unknown method {self.method!r}; choose one of {sorted(METHODS)}")

    @property
    def label(self) -> str:
        return METHODS[self.method][0]


@dataclass
class RunResult:
    """What one episode leaves for reports: its metrics, the driven poses and the world drawn."""

    job: Job
    metrics: dict
    statuses: dict
    uncertified: int  # moving commands that leave the step's free region (independent check)
    poses: np.ndarray
    wall_time: float
    circles: np.ndarray
    boxes: np.ndarray
    bounds: tuple
    footprint: np.ndarray
    goal: np.ndarray
    reference_path: np.ndarray
    false_claims: int = 0  # commands the agent called certified that fail the independent check
    visible_excursions: int = 0  # commands leaving the free region by more than 1 mm
    deepest_excursion: float = 0.0  # m, the most any command left it by

    def per_seed(self) -> dict:
        """The numbers two runs of the same job must agree on (used to compare backends)."""
        keep = ("success", "reached_goal", "collisions", "tracking_error", "eta", "traversing_time", "steps")
        return {"seed": self.job.seed, "method": self.job.method, **{k: self.metrics[k] for k in keep}}


def run_job(job: Job) -> RunResult:
    """Run one episode of ``job`` (imports inside: this runs in worker processes and Ray tasks)."""
    import gymnasium as gym

    import envs  # noqa: F401  (registers the ids)
    from agents.rollout import rollout

    env = gym.make(WORLDS[job.world], robot=job.robot, **job.env_kwargs)
    try:
        agent = METHODS[job.method][1](env)
        t0 = time.perf_counter()
        episode = rollout(env, agent, seed=job.seed, max_steps=job.max_steps)
        wall = time.perf_counter() - t0
        u = env.unwrapped
        world = u.world
        return RunResult(
            job=job,
            metrics=episode.metrics,
            statuses=episode.statuses,
            uncertified=episode.uncertified_commands,
            poses=episode.poses,
            wall_time=wall,
            circles=np.asarray(world.map.circles),
            boxes=np.asarray(world.map.boxes),
            bounds=tuple(world.map.bounds),
            footprint=np.asarray(u._footprint),
            goal=world.goal.as_array(),
            reference_path=np.asarray(world.path),
            false_claims=episode.false_claims,
            visible_excursions=episode.visible_excursions,
            deepest_excursion=episode.deepest_excursion,
        )
    finally:
        env.close()


def make_jobs(
    world: str,
    methods: Sequence[str],
    robots: Sequence[str],
    seeds: Iterable[int],
    env_kwargs: dict | None = None,
    max_steps: int | None = None,
) -> list[Job]:
    """The full grid method x robot x seed (every method on the same seeds)."""
    seeds = list(seeds)
    return [Job(world, m, r, int(s), dict(env_kwargs or {}), max_steps) for m in methods for r in robots for s in seeds]


def run_jobs(
    jobs: Sequence[Job],
    workers: int = 1,
    backend: str = "process",
    progress: bool | None = True,
    desc: str = "runs",
) -> list[RunResult]:
    """Run ``jobs`` on ``backend`` with ``workers`` parallel workers; results in job order.

    ``progress``: show a bar (True), none (False), or one only when stderr is a terminal (None,
    what the CLI uses)."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {BACKENDS}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    jobs = list(jobs)
    if not jobs:
        return []
    bar = tqdm(total=len(jobs), desc=desc, unit="run", disable=None if progress is None else not progress)
    try:
        if backend == "ray":
            return _run_ray(jobs, workers, bar)
        return _run_processes(jobs, workers, bar)
    finally:
        bar.close()


def _run_processes(jobs: list[Job], workers: int, bar: tqdm) -> list[RunResult]:
    results: list[RunResult | None] = [None] * len(jobs)
    if workers == 1:
        for i, job in enumerate(jobs):
            results[i] = run_job(job)
            bar.update()
        return results
    with mp.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
        for i, result in pool.imap_unordered(_indexed, list(enumerate(jobs))):
            results[i] = result
            bar.update()
    return results


def _indexed(item: tuple[int, Job]) -> tuple[int, RunResult]:
    return item[0], run_job(item[1])


def _run_ray(jobs: list[Job], workers: int, bar: tqdm) -> list[RunResult]:
    try:
        import ray
    except ImportError as err:
        raise RuntimeError("the ray backend needs Ray: pip install 'sos-nav[cluster]'") from err
    if not ray.is_initialized():
        address = os.environ.get("RAY_ADDRESS")
        if address:
            logger.info("connecting to the Ray cluster at %s", address)
            ray.init(address=address)
        else:
            ray.init(num_cpus=workers, include_dashboard=False)
    remote = ray.remote(num_cpus=1)(run_job)
    pending = {remote.remote(job): i for i, job in enumerate(jobs)}
    results: list[RunResult | None] = [None] * len(jobs)
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            results[pending.pop(ref)] = ray.get(ref)
            bar.update()
    return results


def env_options(env_id: str) -> tuple[str, ...]:
    """The keyword arguments ``gym.make(env_id, ...)`` accepts (its constructor's, with those of
    :class:`envs.base.PlanarNavEnv` when it passes ``**kwargs`` on), plus gymnasium's own."""
    import inspect

    import gymnasium as gym

    import envs  # noqa: F401  (registers the ids)
    from envs.base import PlanarNavEnv

    entry = gym.spec(env_id).entry_point
    cls = gym.envs.registration.load_env_creator(entry) if isinstance(entry, str) else entry
    names: set[str] = set()
    for klass in (cls, PlanarNavEnv):
        params = inspect.signature(klass.__init__).parameters
        names |= {n for n, p in params.items() if n != "self" and p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL)}
        if not any(p.kind == p.VAR_KEYWORD for p in params.values()):
            break
    return tuple(sorted(names | {"max_episode_steps", "disable_env_checker"}))


def check_env_args(env_kwargs: dict, env_ids: Iterable[str]) -> None:
    """``ValueError`` naming every key of ``env_kwargs`` that one of ``env_ids`` does not take,
    with the ones it does take."""
    for env_id in env_ids:
        valid = env_options(env_id)
        unknown = sorted(set(env_kwargs) - set(valid))
        if unknown:
            raise ValueError(
                f"unknown env option(s) {', '.join(unknown)} for {env_id}; valid options: {', '.join(valid)}"
            )


def parse_env_args(items: Iterable[str]) -> dict:
    """``["key=value", ...]`` as env constructor options (values read as JSON, else as text)."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"env options are key=value, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out
