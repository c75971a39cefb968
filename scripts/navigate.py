"""Drive any method (the SOS tracker by default) through the L-turn, the forest or the A1 room.

Examples::

    python scripts/navigate.py --env lturn --robots all          # the five shapes round the corner
    python scripts/navigate.py --env forest --seeds 10 --workers 2
    python scripts/navigate.py --env forest --method rmp_aggressive --seeds 3
    python scripts/navigate.py --env indoor --seeds 10 --workers 2  # the walking A1

Writes ``<out>/<name>.md``, ``.csv`` and ``.png`` (trajectories with footprints) and prints the
summary. Runs are independent jobs of :mod:`sos_nav.evaluation` (``--workers``, ``--backend``).
The paper's tables come from ``sos-nav lturn / forest / a1`` (:mod:`sos_nav.experiments`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sos_nav.evaluation import BACKENDS, METHODS, WORLDS, make_jobs, parse_env_args, run_jobs
from sos_nav.reports import markdown_table, plot_trajectories, run_rows, summarize, track, write_csv

ROBOTS = ("rectangle", "triangle", "diamond", "hexagon", "ellipse")


def _summary(results) -> str:
    st = summarize(results)
    n = st["runs"]
    succ = int(round(st["collision_free_success_rate"] * n))
    (c0, c1, c_avg), (e0, e1, e_avg) = st["collisions"], st["tracking_error"]
    return (
        f"Runs: {n}; success {succ}/{n} ({100.0 * succ / n:.0f} %); collisions per run "
        f"min / max / avg {c0:.0f} / {c1:.0f} / {c_avg:.2f}; tracking error min / max / avg "
        f"{e0:.3f} / {e1:.3f} / {e_avg:.3f} m; average speed {st['average_speed']:.3f} m/s; falls {st['falls']}; "
        f"uncertified commands {st['uncertified']}."
    )


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", choices=sorted(WORLDS), default="forest")
    parser.add_argument("--method", choices=sorted(METHODS), default="sos")
    parser.add_argument("--robots", default="rectangle", help="comma-separated names, or 'all'")
    parser.add_argument("--seeds", type=int, default=1, help="number of seeds (0 .. N-1)")
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--backend", choices=BACKENDS, default="process")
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
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    try:
        env_kwargs = parse_env_args(args.env_arg)
    except ValueError as err:
        parser.error(str(err))
    jobs = make_jobs(args.env, [args.method], robots, seeds, env_kwargs, args.max_steps)
    results = run_jobs(jobs, args.workers, args.backend, desc=f"{args.env} runs")

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = args.name or f"navigate_{args.env}"
    rows = run_rows(results)
    command = "python scripts/navigate.py " + " ".join(argv if argv is not None else sys.argv[1:])
    shown = [{k: v for k, v in r.items() if k != "statuses"} for r in rows]
    title = f"{METHODS[args.method][0]}, {WORLDS[args.env]}"
    report = f"# {title}\n\n`{command}`\n\n{markdown_table(shown)}\n\n{_summary(results)}\n"
    (out / f"{stem}.md").write_text(report)
    write_csv(out / f"{stem}.csv", rows)
    plot_trajectories(
        [track(r, f"{r.job.robot} seed {r.job.seed}") for r in results], out / f"{stem}.png", args.footprint_every
    )
    print(report)
    print(f"report: {out / stem}.md (.csv, .png)")
    return rows


if __name__ == "__main__":
    main()
