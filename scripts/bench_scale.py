"""Speed at scale, every comparison side by side in one run: what the RL and sweep workloads need.

1. Environments: the forest vector env (``gym.make_vec(..., num_envs=N,
   vectorization_mode="vector_entry_point")``, scripted actions) against the single PyBullet env,
   bare (:func:`bench_envs.bench_vector`) and behind the safety filter (the single
   :class:`sos_safety.SafetyFilter` against :class:`sos_safety.VectorSafetyFilter` on the vector
   env), in alternating blocks.
2. The single planar solve against the paper's relaxation rebuilt every call, in alternating
   blocks (:func:`bench_solver.run`), and ``solve_batch`` against single solves
   (:func:`bench_solver.run_batch`).
3. The SE(3) solve (:func:`bench_solver_3d.run_spatial`).

Usage: python scripts/bench_scale.py [--num-envs 32] [--blocks 5] [--scenarios 200] [--out results]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import envs  # noqa: F401  (registers the SOSNav ids)
from sos_safety import SafetyFilter, VectorSafetyFilter

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_envs import _scripted, bench_vector  # noqa: E402
from bench_solver import batch_markdown, machine, run, run_batch  # noqa: E402
from bench_solver import markdown as solver_markdown  # noqa: E402
from bench_solver_3d import run_spatial  # noqa: E402
from report_utils import markdown_table, publish  # noqa: E402

ENV_ID = "SOSNav/Forest-v0"


def _filtered_block(env, state: dict, n_steps: int, vector: bool) -> tuple[float, int, int, int]:
    """``n_steps`` scripted steps; wall time, world-steps, projected commands, uncertified ones."""
    obs, info = state["last"]
    projected = uncertified = 0
    t0 = time.perf_counter()
    for _ in range(n_steps):
        clearance = info["clearance"] if vector else [info["clearance"]]
        action = _scripted(clearance) if vector else _scripted(clearance)[0]
        obs, _, term, trunc, info = env.step(action)
        mask = info.get("_filter_active", np.ones(1, bool)) if vector else np.ones(1, bool)
        active = np.atleast_1d(info["filter_active"])[mask] if "filter_active" in info else np.zeros(0, bool)
        certified = np.atleast_1d(info["certified"])[mask] if "certified" in info else np.zeros(0, bool)
        projected += int(np.sum(active))
        uncertified += int(np.sum(~certified.astype(bool)))
        if not vector and (term or trunc):
            obs, info = env.reset()
    wall = time.perf_counter() - t0
    state["last"] = (obs, info)
    return wall, n_steps * (env.num_envs if vector else 1), projected, uncertified


def bench_filtered(num_envs: int, vector_steps: int, blocks: int, seed: int, workers: int = 1) -> list[dict]:
    """The single filtered PyBullet env against the batched filter on the vector env (and on the
    vector env stepping its worlds in ``workers`` processes, the filter in this one)."""

    def vector(w: int) -> VectorSafetyFilter:
        return VectorSafetyFilter(
            gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point", workers=w)
        )

    kinds = {
        "single, PyBullet, SafetyFilter": (SafetyFilter(gym.make(ENV_ID)), False),
        f"vector N={num_envs}, VectorSafetyFilter": (vector(1), True),
    }
    if workers > 1:
        kinds[f"vector N={num_envs}, {workers} processes, VectorSafetyFilter"] = (vector(workers), True)
    single_steps = max(1, num_envs * vector_steps // 4)
    try:
        states = {name: {"last": env.reset(seed=seed)} for name, (env, _) in kinds.items()}
        rates: dict[str, list[float]] = {name: [] for name in kinds}
        counts = {name: [0, 0, 0] for name in kinds}
        for _ in tqdm(range(blocks), desc="filtered envs", leave=False, disable=None):
            for name, (env, vector) in kinds.items():
                wall, steps, projected, uncertified = _filtered_block(
                    env, states[name], vector_steps if vector else single_steps, vector
                )
                rates[name].append(steps / wall)
                c = counts[name]
                c[0], c[1], c[2] = c[0] + steps, c[1] + projected, c[2] + uncertified
        base = float(np.median(rates["single, PyBullet, SafetyFilter"]))
        return [
            {
                "env": name,
                "steps/s (aggregate)": f"{np.median(rates[name]):.0f}",
                "x single filtered": f"{np.median(rates[name]) / base:.2f}",
                "ms per world-step": f"{1e3 / np.median(rates[name]):.3f}",
                "world-steps": counts[name][0],
                "projected %": f"{100 * counts[name][1] / max(counts[name][0], 1):.1f}",
                "not certified": counts[name][2],
            }
            for name in kinds
        ]
    finally:
        for env, _ in kinds.values():
            env.close()


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--num-envs", type=int, default=32)
    parser.add_argument("--vector-steps", type=int, default=100, help="vector steps per block")
    parser.add_argument("--blocks", type=int, default=5)
    parser.add_argument("--scenarios", type=int, default=200, help="solver scenarios per shape")
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2, help="processes of the multi-process vector rows")
    parser.add_argument("--out", default="results")
    args = parser.parse_args(argv)
    if min(args.num_envs, args.vector_steps, args.blocks, args.scenarios, args.batch, args.workers) < 1:
        parser.error("--num-envs, --vector-steps, --blocks, --scenarios, --batch and --workers must be positive")

    t0 = time.perf_counter()
    bare = bench_vector(
        ENV_ID, args.num_envs, args.vector_steps, args.num_envs * args.vector_steps // 4, args.blocks, args.seed,
        args.workers,
    )  # fmt: skip
    filtered = bench_filtered(args.num_envs, args.vector_steps, args.blocks, args.seed, args.workers)
    solver_rows, machine_line = run(args.scenarios, args.seed)
    batch_rows = run_batch(args.scenarios, args.seed, args.batch)
    spatial_rows = run_spatial(args.scenarios, args.seed)
    command = "python scripts/bench_scale.py " + " ".join(argv if argv is not None else sys.argv[1:])
    solver_section = solver_markdown(solver_rows, machine_line, args.scenarios).split("\n")
    report = "\n".join(
        [
            "# Speed at scale",
            "",
            f"Command: `{command.strip()}` ({(time.perf_counter() - t0) / 60:.1f} min). Machine: {machine()}.",
            "",
            f"## The forest vector env, N = {args.num_envs}, scripted actions",
            "",
            f"Alternating blocks ({args.blocks}) of {args.vector_steps} vector steps and "
            f"{args.num_envs * args.vector_steps // 4} single steps; medians of the blocks. The single envs "
            f"run in one process; the `{args.workers} processes` rows step the same worlds over this process and "
            f"{args.workers - 1} worker process(es) (`workers={args.workers}`), one per core of this machine, "
            "their stage columns being each process's time per world-step, spent side by side.",
            "",
            markdown_table(bare),
            "",
            "## The same behind the safety filter",
            "",
            markdown_table(filtered),
            "",
            *["#" + line if line.startswith("#") else line for line in solver_section],
            "",
            *batch_markdown(batch_rows, args.batch),
            "",
            "## The SE(3) solve",
            "",
            markdown_table(spatial_rows),
            "",
        ]
    )
    publish(args.out, "bench_scale.md", report)
    print(report)
    return report


if __name__ == "__main__":
    main()
