"""Micro-benchmark of the obstacle memory: the frozen reference (``tests/envs/obstacle_memory_reference.py``,
the numpy code before the compiled kernels) beside :mod:`envs.obstacle_memory`, on the same inputs.

The inputs are captured from the real workload: the vector forest env (``SOSNav/Forest-v0``,
``vectorization_mode="vector_entry_point"``) stepped with scripted actions, every
:func:`~envs.obstacle_memory.add_scans` and :func:`~envs.obstacle_memory.query_batch` call recorded
with the state of its memories just before it. Each call is then replayed from that state by
both implementations, in alternating blocks of steps (reference first, then new, then the other
way round), batched as the vector env calls them (all worlds in one call) and one world at a
time (the single env's ``add_scan`` and ``query``); every replayed result is checked equal to the
bit between the two. Prints a markdown table of microseconds per world-step (median and p99
over the steps; fusion: the step's ``add_scans`` calls, query: its ``query_batch`` call).

    PYTHONPATH=. python scripts/bench_obstacle_memory.py [--num-envs 32] [--steps 100] [--repeats 3]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gymnasium as gym  # noqa: E402

import envs  # noqa: E402, F401  (registers the ids)
import envs.vector as vector  # noqa: E402
from envs import obstacle_memory as new  # noqa: E402
from tests.envs import obstacle_memory_reference as ref  # noqa: E402

_STATE = ("_P", "_time", "_drift", "_range", "_anchor", "_anchor_time", "drift", "informed_time")
_RULES = ("beam_angles", "beam_spacing", "max_range", "full_circle", "max_age", "mover_speed", "max_inflation",
          "odometry_error", "range_tolerance", "trust_empty_scans", "trust_no_returns", "static_after",
          "static_drift")  # fmt: skip


def _snapshot(mem) -> dict:
    return {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in ((k, getattr(mem, k)) for k in _STATE)}


def capture(num_envs: int, steps: int, seed: int) -> tuple[list[list[tuple]], list[dict]]:
    """Per step, the memory calls of the vector forest env: ``("fuse", worlds, states, scans,
    poses, times, drifts)`` and ``("query", worlds, states, poses, nows, t_ends)``; and each
    world's memory rules."""
    env = gym.make_vec("SOSNav/Forest-v0", num_envs=num_envs, vectorization_mode="vector_entry_point")
    worlds = {id(e._memory): i for i, e in enumerate(env.envs)}
    rules = [{k: getattr(e._memory, k) for k in _RULES} for e in env.envs]
    calls: list[tuple] = []
    fuse, query = vector.add_scans, vector.query_batch

    def record_fuse(mems, scans, poses, times, drifts):
        calls.append(("fuse", [worlds[id(m)] for m in mems], [_snapshot(m) for m in mems], list(scans), list(poses),
                      list(times), list(drifts)))  # fmt: skip
        return fuse(mems, scans, poses, times, drifts)

    def record_query(mems, poses, nows, t_ends):
        calls.append(("query", [worlds[id(m)] for m in mems], [_snapshot(m) for m in mems], list(poses), list(nows),
                      list(t_ends)))  # fmt: skip
        return query(mems, poses, nows, t_ends)

    vector.add_scans, vector.query_batch = record_fuse, record_query
    try:
        _, info = env.reset(seed=seed)
        per_step = []
        for _ in range(steps):
            calls.clear()
            actions = np.where((info["clearance"] > 0.15)[:, None], [0.4, 0.0, 0.1], [0.0, 0.0, 0.5])
            _, _, _, _, info = env.step(actions)
            per_step.append(list(calls))
    finally:
        vector.add_scans, vector.query_batch = fuse, query
        env.close()
    return per_step, rules


def _load(mem, state: dict) -> None:
    """Put ``mem`` in the recorded ``state``. Where its arrays already hold it (the replay went as
    the recording), only the clocks are set, so that a memory keeps its arrays from one call to
    the next as in the env (the new memory reads them in place then)."""
    same = (
        getattr(mem, k).shape == state[k].shape and getattr(mem, k).tobytes() == state[k].tobytes() for k in _STATE[:6]
    )
    if not all(same):
        for k in _STATE[:6]:
            setattr(mem, k, state[k].copy())
    mem.drift, mem.informed_time = state["drift"], state["informed_time"]


def _result(mems, out) -> list:
    """What a call leaves: every memory's state and the query outputs, as bytes."""
    got = [tuple(np.ascontiguousarray(getattr(m, k)).tobytes() for k in _STATE[:6]) + (m.informed_time,) for m in mems]
    for f in out or []:
        arrays = (f.points, f.ranges, f.inflation, f.ages)
        got.append(tuple(np.ascontiguousarray(a).tobytes() for a in arrays) + (f.unseen, f.informed))
    return got


def replay(module, mems: list, step_calls: list[tuple], batched: bool) -> tuple[float, float, list]:
    """Replay one step's calls on ``mems`` (one memory per world) from the recorded states:
    seconds in fusion, seconds in the query, and what the calls left."""
    t_fuse = t_query = 0.0
    results = []
    for call in step_calls:
        kind, worlds, states = call[:3]
        group = [mems[w] for w in worlds]
        for m, s in zip(group, states, strict=True):
            _load(m, s)
        if kind == "fuse":
            scans, poses, times, drifts = call[3:]
            t0 = time.perf_counter()
            if batched:
                module.add_scans(group, scans, poses, times, drifts)
            else:
                for m, *a in zip(group, scans, poses, times, drifts, strict=True):
                    m.add_scan(*a)
            t_fuse += time.perf_counter() - t0
            results += _result(group, None)
        else:
            poses, nows, t_ends = call[3:]
            t0 = time.perf_counter()
            if batched:
                out = module.query_batch(group, poses, nows, t_ends)
            else:
                out = [m.query(*a) for m, *a in zip(group, poses, nows, t_ends, strict=True)]
            t_query += time.perf_counter() - t0
            results += _result(group, out)
    return t_fuse, t_query, results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--num-envs", type=int, default=32)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3, help="passes over the captured steps")
    parser.add_argument("--block", type=int, default=10, help="steps per alternating block")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    steps, rules = capture(args.num_envs, args.steps, args.seed)
    n_worlds = args.num_envs
    impls = {"reference": ref, "new": new}
    mems = {name: [mod.ObstacleMemory(**r) for r in rules] for name, mod in impls.items()}
    for name, mod in impls.items():  # warm up (first calls, caches)
        for batched in (True, False):
            replay(mod, mems[name], steps[0], batched)
    times: dict[tuple[str, bool], list[tuple[float, float]]] = {(n, b): [] for n in impls for b in (True, False)}
    mismatches = 0
    for rep in range(args.repeats):
        for b0 in range(0, len(steps), args.block):
            block = steps[b0 : b0 + args.block]
            order = list(impls) if (rep + b0 // args.block) % 2 == 0 else list(impls)[::-1]
            for batched in (True, False):
                got = {}
                for name in order:
                    got[name] = []
                    for step in block:
                        tf, tq, res = replay(impls[name], mems[name], step, batched)
                        times[name, batched].append((tf, tq))
                        got[name].append(res)
                mismatches += sum(a != b for a, b in zip(got["reference"], got["new"], strict=True))
    print(f"Obstacle memory, vector forest env, N = {n_worlds} worlds, {len(steps)} captured steps x {args.repeats}")
    print("(us per world-step; batched: one add_scans / query_batch call for all worlds, as the vector env;")
    print(" single: add_scan / query per world, as the single env)\n")
    print("| path | part | reference median | reference p99 | new median | new p99 | speed-up (median) |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for batched in (True, False):
        for part, pick in (("fusion", 0), ("query", 1), ("fusion + query", None)):
            row = []
            for name in impls:
                t = np.array(times[name, batched])
                per = (t.sum(axis=1) if pick is None else t[:, pick]) / n_worlds * 1e6
                row.append((np.median(per), np.percentile(per, 99)))
            (rm, rp), (nm, np_) = row
            print(f"| {'batched' if batched else 'single'} | {part} | {rm:.1f} | {rp:.1f} | {nm:.1f} | {np_:.1f} | "
                  f"{rm / nm:.1f}x |")  # fmt: skip
    print(f"\nreplayed steps whose results differ between the two: {mismatches}")
    if mismatches:
        sys.exit(1)


if __name__ == "__main__":
    main()
