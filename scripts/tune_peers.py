"""The tuning sweep of the DWA and MPPI baselines: the chosen settings beside nav2's shipped
values and one change at a time, on held-out forests (seeds 100+, never the evaluation's 0-29).

    python scripts/tune_peers.py --seeds 3 --workers 2 --out docs/results

Writes ``<out>/peers_tuning.md`` (and ``.csv``). Every row runs the same forests; contacts are
judged as everywhere else (the whole motion between control steps, the true footprint).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_utils import markdown_table, publish, write_csv  # noqa: E402

#: (method, label, parameter overrides, why the row is there)
SETTINGS: tuple[tuple[str, str, dict, str], ...] = (
    ("dwa", "chosen", {}, "the settings of every other report"),
    (
        "dwa",
        "nav2 as shipped",
        {"rate_hz": 20.0, "sim_time": 1.7, "align_off_distance": 0.325, "padding": 0.01, "oscillation_reset_time": 1e9},
        "DWB's defaults where ours differ",
    ),
    ("dwa", "align off at 0.325 m", {"align_off_distance": 0.325}, "DWB's rule for the alignment critics"),
    ("dwa", "sim_time 1.7 s", {"sim_time": 1.7}, "DWB's look-ahead"),
    ("dwa", "sim_time 3.0 s", {"sim_time": 3.0}, "a longer look-ahead"),
    ("dwa", "padding 0.06 m", {"padding": 0.06}, "more margin"),
    ("mppi", "chosen", {}, "the settings of every other report"),
    (
        "mppi",
        "nav2 as shipped",
        {"rate_hz": 20.0, "padding": 0.01, "twirling_weight": 10.0},
        "nav2's defaults where ours differ",
    ),
    ("mppi", "twirling 10", {"twirling_weight": 10.0}, "nav2's twirling critic for holonomic robots"),
    ("mppi", "batch 2000", {"batch_size": 2000}, "more samples"),
    ("mppi", "padding 0.06 m", {"padding": 0.06}, "more margin"),
)


def _run(task: tuple[str, str, dict, int]) -> dict:
    import gymnasium as gym

    import envs  # noqa: F401
    from agents import DWAAgent, MPPIAgent
    from agents.rollout import rollout

    method, label, params, seed = task
    env = gym.make("SOSNav/Forest-v0")
    agent = (DWAAgent if method == "dwa" else MPPIAgent).for_env(env, **params)
    t0 = time.perf_counter()
    ep = rollout(env, agent, seed=seed)
    env.close()
    m = ep.metrics
    return {
        "method": method,
        "setting": label,
        "seed": seed,
        "success": bool(m["success"]),
        "collisions": int(m["collisions"]),
        "traversing_time_s": float(m["traversing_time"]),
        "eta": float(m["eta"]),
        "min_clearance_m": float(m["min_clearance"]),
        "optimization_avg_ms": float(m["optimization_ms"]["avg"]),
        "wall_time_s": time.perf_counter() - t0,
    }


def summarize(rows: list[dict]) -> list[dict]:
    out = []
    for method, label, params, why in SETTINGS:
        runs = [r for r in rows if r["method"] == method and r["setting"] == label]
        if not runs:
            continue
        ok = [r for r in runs if r["success"]]
        out.append(
            {
                "method": method.upper(),
                "setting": label,
                "changes": ", ".join(f"{k}={v:g}" for k, v in params.items()) or "-",
                "why": why,
                "success": f"{len(ok)}/{len(runs)}",
                "collisions": sum(r["collisions"] for r in runs),
                "traversing (s)": f"{np.mean([r['traversing_time_s'] for r in ok]):.1f}" if ok else "-",
                "eta": f"{np.mean([r['eta'] for r in ok]):.3f}" if ok else "-",
                "min clearance (m)": f"{min(r['min_clearance_m'] for r in runs):.3f}",
                "optimization (ms)": f"{np.mean([r['optimization_avg_ms'] for r in runs]):.1f}",
            }
        )
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="held-out forests per setting, seeds 100, 101, ...")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="results")
    ap.add_argument("--only", default="", help="comma-separated methods (dwa, mppi); default both")
    args = ap.parse_args(argv)
    methods = [m for m in args.only.split(",") if m] or ["dwa", "mppi"]
    tasks = [(m, label, p, 100 + s) for m, label, p, _ in SETTINGS if m in methods for s in range(args.seeds)]
    t0 = time.perf_counter()
    with mp.get_context("spawn").Pool(args.workers) as pool:
        rows = list(tqdm(pool.imap(_run, tasks), total=len(tasks), desc="tuning sweep", disable=None))
    wall = time.perf_counter() - t0
    import platform

    from sos_nav.experiments import machine

    table = markdown_table(summarize(rows))
    text = (
        "# DWA and MPPI: the tuning sweep\n\n"
        f"`python scripts/tune_peers.py --seeds {args.seeds} --workers {args.workers} --out <out>`\n\n"
        f"{len(tasks)} runs in {wall:.0f} s on {machine()}, {time.strftime('%Y-%m-%d')} "
        f"({platform.system()}).\n\n"
        f"Forest seeds {100}-{100 + args.seeds - 1} (held out: the evaluation uses 0-29), the rectangle, "
        "the same env, reference and contact judging as every other report. Success counts reaching "
        "the goal within the 300 s limit; collisions are contact onsets of the true footprint on the "
        "whole motion between control steps; traversing time and eta average the successful runs.\n\n"
        f"{table}\n"
    )
    publish(args.out, "peers_tuning.md", text)
    write_csv(Path(args.out) / "peers_tuning.csv", rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
