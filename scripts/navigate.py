"""Drive the SOS tracker through the L-turn or the forest and report the paper's metrics.

Examples::

    python scripts/navigate.py --env lturn --robots all          # the five shapes round the corner
    python scripts/navigate.py --env forest --seeds 10 --workers 2
    python scripts/navigate.py --env indoor --seeds 10 --workers 2  # the walking A1

Writes ``<out>/<name>.md``, ``.csv`` and ``.png`` (trajectories with footprints) and prints the
table. Every run is an independent process-level job (``--workers``).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_utils import plot_trajectories, write_csv  # noqa: E402

ENV_IDS = {"lturn": "SOSNav/LTurn-v0", "forest": "SOSNav/Forest-v0", "indoor": "SOSNav/IndoorA1-v0"}
ROBOTS = ("rectangle", "triangle", "diamond", "hexagon", "ellipse")


def run_one(job: tuple[str, str, int, dict, int | None]) -> dict:
    """One episode (in a worker process): returns metrics, poses and the world for plotting."""
    import gymnasium as gym

    import envs  # noqa: F401  (registers the ids)
    from agents import SOSTrackerAgent
    from agents.rollout import rollout

    env_id, robot, seed, env_kwargs, max_steps = job
    env = gym.make(env_id, robot=robot, **env_kwargs)
    try:
        agent = SOSTrackerAgent.for_env(env)
        t0 = time.perf_counter()
        episode = rollout(env, agent, seed=seed, max_steps=max_steps)
        wall = time.perf_counter() - t0
        world = env.unwrapped.world
        return {
            "robot": robot,
            "seed": seed,
            "metrics": episode.metrics,
            "statuses": episode.statuses,
            "uncertified": episode.uncertified_commands,
            "poses": episode.poses,
            "wall_time": wall,
            "circles": np.asarray(world.map.circles),
            "boxes": np.asarray(world.map.boxes),
            "bounds": world.map.bounds,
            "footprint": env.unwrapped._footprint,
            "goal": world.goal.as_array(),
        }
    finally:
        env.close()


def _row(result: dict) -> dict:
    m = result["metrics"]
    return {
        "robot": result["robot"],
        "seed": result["seed"],
        "success": int(m["success"]),
        "collisions": m["collisions"],
        "tracking_error_m": round(m["tracking_error"], 4),
        "eta": round(m["eta"], 4),
        "traversing_time_s": round(m["traversing_time"], 2),
        "average_speed_m_s": round(m["average_speed"], 3),
        "falls": m["falls"],
        "optimization_avg_ms": round(m["optimization_ms"]["avg"], 3),
        "optimization_max_ms": round(m["optimization_ms"]["max"], 3),
        "map_processing_avg_ms": round(m["map_processing_ms"]["avg"], 3),
        "min_clearance_m": round(m["min_clearance"], 4),
        "uncertified_commands": result["uncertified"],
        "statuses": json.dumps(result["statuses"], sort_keys=True),
        "wall_time_s": round(result["wall_time"], 1),
    }


def _markdown(rows: list[dict], title: str, command: str) -> str:
    cols = [c for c in rows[0] if c != "statuses"]
    lines = [f"# {title}", "", f"`{command}`", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(r[c]) for c in cols) + " |" for r in rows]
    n = len(rows)
    succ = sum(r["success"] for r in rows)
    coll = [r["collisions"] for r in rows]
    err = [r["tracking_error_m"] for r in rows]
    lines += [
        "",
        f"Runs: {n}; success {succ}/{n} ({100.0 * succ / n:.0f} %); collisions per run "
        f"min / max / avg {min(coll)} / {max(coll)} / {np.mean(coll):.2f}; tracking error min / max / avg "
        f"{min(err):.3f} / {max(err):.3f} / {np.mean(err):.3f} m; average speed "
        f"{np.mean([r['average_speed_m_s'] for r in rows]):.3f} m/s; falls {sum(r['falls'] for r in rows)}; "
        f"uncertified commands {sum(r['uncertified_commands'] for r in rows)}.",
    ]
    return "\n".join(lines) + "\n"


def _parse_env_args(items: list[str]) -> dict:
    out = {}
    for item in items:
        if "=" not in item:
            raise SystemExit(f"--env-arg expects key=value, got {item!r}")
        key, value = item.split("=", 1)
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", choices=sorted(ENV_IDS), default="forest")
    parser.add_argument("--robots", default="rectangle", help="comma-separated names, or 'all'")
    parser.add_argument("--seeds", type=int, default=1, help="number of seeds (0 .. N-1)")
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--max-steps", type=int, default=None, help="cap on steps per episode")
    parser.add_argument("--env-arg", action="append", default=[], help="constructor option key=value (JSON value)")
    parser.add_argument("--out", default="results")
    parser.add_argument("--name", default=None, help="report file stem (default: navigate_<env>)")
    parser.add_argument("--footprint-every", type=int, default=50, help="draw a footprint every N steps")
    args = parser.parse_args(argv)

    robots = list(ROBOTS) if args.robots == "all" else [r.strip() for r in args.robots.split(",") if r.strip()]
    unknown = [r for r in robots if r not in ROBOTS]
    if unknown:
        parser.error(f"unknown robot(s) {unknown}; choose from {ROBOTS} or 'all'")
    env_kwargs = _parse_env_args(args.env_arg)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    jobs = [(ENV_IDS[args.env], robot, seed, env_kwargs, args.max_steps) for robot in robots for seed in seeds]

    results: list[dict] = []
    bar = tqdm(total=len(jobs), desc=f"{args.env} runs", unit="run")
    if args.workers > 1:
        with mp.get_context("spawn").Pool(min(args.workers, len(jobs))) as pool:
            for result in pool.imap_unordered(run_one, jobs):
                results.append(result)
                bar.update()
    else:
        for job in jobs:
            results.append(run_one(job))
            bar.update()
    bar.close()
    results.sort(key=lambda r: (robots.index(r["robot"]), r["seed"]))

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = args.name or f"navigate_{args.env}"
    rows = [_row(r) for r in results]
    command = "python scripts/navigate.py " + " ".join(argv if argv is not None else sys.argv[1:])
    report = _markdown(rows, f"SOS tracker, {ENV_IDS[args.env]}", command)
    (out / f"{stem}.md").write_text(report)
    write_csv(out / f"{stem}.csv", rows)
    for r in results:
        r["label"] = f"{r['robot']} seed {r['seed']}"
    plot_trajectories(results, out / f"{stem}.png", args.footprint_every)
    print(report)
    print(f"report: {out / stem}.md (.csv, .png)")
    return rows


if __name__ == "__main__":
    main()
