"""Regenerate every report that README.md and BENCHMARKS.md cite, into ``docs/results/``.

    python scripts/reproduce_all.py                       # everything (make reproduce), about 4 hours on 2 cores
    python scripts/reproduce_all.py --only forest,a1      # some parts
    python scripts/reproduce_all.py --list                # the parts, their commands and typical wall times

Each part is one command (a ``sos-nav`` subcommand or a script), run in a subprocess in the
order below, writing its Markdown, CSV and figures under ``--out``. ``docs/results/README.md``
is the index: every part with the exact command, when it last ran, its wall time and its
files. A part that fails is reported and the others still run; the exit code is 1 then.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Part:
    name: str
    what: str
    argv: tuple[str, ...]  # "{out}" is replaced by the output folder; "sos-nav" by the CLI module
    files: tuple[str, ...]  # produced under the output folder
    typical_minutes: float  # wall time on the 2-core machine of BENCHMARKS.md, the last full run


PARTS: tuple[Part, ...] = (
    Part(
        "solver",
        "Table I solver benchmark: ours against the paper's relaxation rebuilt per call",
        ("scripts/bench_solver.py", "--scenarios", "300", "--output", "{out}/bench_solver.md"),
        ("bench_solver.md",),
        2,
    ),
    Part(
        "moment",
        "the moment path on its own: flat truncation, certified optimality, gaps (500 scenarios per shape)",
        ("scripts/bench_moment_extraction.py", "--scenarios", "500", "--out", "{out}/moment_extraction.md"),
        ("moment_extraction.md",),
        1,
    ),
    Part(
        "solver3d",
        "the SE(3) solve",
        ("scripts/bench_solver_3d.py", "--scenarios", "200", "--planar", "--output-dir", "{out}"),
        ("bench_solver_3d.md",),
        1,
    ),
    Part(
        "lturn",
        "Table I in the L-turn, every geometry",
        ("sos-nav", "lturn", "--out", "{out}", "--name", "lturn", "--no-progress"),
        ("lturn.md", "lturn.csv", "lturn.png"),
        0.5,
    ),
    Part(
        "peers_tuning",
        "the DWA and MPPI tuning sweep on held-out forests (seeds 100-101)",
        ("scripts/tune_peers.py", "--seeds", "2", "--workers", "2", "--out", "{out}"),
        ("peers_tuning.md", "peers_tuning.csv"),
        15,
    ),
    Part(
        "forest",
        "Tables II and III: 30 forests, every method (ours, the RMP presets, the circle CBF, DWA, MPPI)",
        ("sos-nav", "forest", "--runs", "30", "--workers", "2", "--out", "{out}", "--name", "forest", "--no-progress"),
        ("forest.md", "forest.csv", "forest.png"),
        51,
    ),
    Part(
        "lturn_peers",
        "the L-turn, every geometry: ours beside RMP, the circle CBF, DWA and MPPI",
        (
            "sos-nav", "lturn", "--methods", "sos,rmp_aggressive,cbf,dwa,mppi", "--out", "{out}",
            "--name", "lturn_peers", "--no-progress",
        ),  # fmt: skip
        ("lturn_peers.md", "lturn_peers.csv", "lturn_peers.png"),
        2,
    ),
    Part(
        "a1_peers",
        "the walking A1 through 10 rooms (seeds 0-9): ours beside DWA and MPPI",
        (
            "sos-nav", "a1", "--runs", "10", "--methods", "sos,dwa,mppi", "--workers", "2", "--out", "{out}",
            "--name", "indoor_a1_peers", "--no-progress",
        ),  # fmt: skip
        ("indoor_a1_peers.md", "indoor_a1_peers.csv", "indoor_a1_peers.png"),
        5,
    ),
    Part(
        "a1",
        "the walking A1 through 20 rooms (seeds 0-19)",
        ("sos-nav", "a1", "--runs", "20", "--workers", "2", "--out", "{out}", "--name", "indoor_a1", "--no-progress"),
        ("indoor_a1.md", "indoor_a1.csv", "indoor_a1.png"),
        2,
    ),
    Part(
        "a1_coverage",
        "how well the footprint covers the walking A1's links",
        ("scripts/a1_footprint_coverage.py", "--out", "{out}"),
        ("a1_footprint_coverage.md", "a1_footprint_coverage.csv"),
        1,
    ),
    Part(
        "a1_tracking",
        "the trot controller's twist tracking",
        ("scripts/a1_tracking.py", "--output-dir", "{out}/a1_tracking"),
        ("a1_tracking/report.md",),
        0.5,
    ),
    Part(
        "a1_speed",
        "the A1's real-time factor",
        ("scripts/bench_a1.py", "--seconds", "10", "--repeats", "2", "--out", "{out}"),
        ("bench_a1.md",),
        0.5,
    ),
    *(
        Part(
            f"track_{kind}",
            what,
            (
                "sos-nav", "track", "--trajectory", f"examples/forest_seed3_{kind}.csv", "--world", "forest",
                "--seed", "3", "--out", "{out}", "--name", f"track_{kind}", "--no-progress",
            ),  # fmt: skip
            tuple(f"track_{kind}.{ext}" for ext in ("md", "csv", "png")),
            0.5,
        )
        for kind, what in (
            ("planned", "tracking the collision-free forest reference"),
            ("straight", "tracking a reference straight through the trees"),
        )
    ),
    Part(
        "envs",
        "free-region extraction and env step throughput",
        ("scripts/bench_envs.py", "--scans", "500", "--steps", "3000", "--out", "{out}"),
        ("bench_envs.md",),
        0.5,
    ),
    Part(
        "scale",
        "speed at scale in one run: the vector env bare and filtered, the planar solve, solve_batch, the SE(3) solve",
        ("scripts/bench_scale.py", "--num-envs", "32", "--blocks", "5", "--scenarios", "200", "--out", "{out}"),
        ("bench_scale.md",),
        3,
    ),
    Part(
        "filter",
        "the safety filter's cost against the bare controller",
        ("scripts/bench_filter.py", "--steps", "3000", "--seeds", "3", "--out", "{out}"),
        ("bench_filter.md",),
        0.5,
    ),
    *(
        Part(
            f"stress_{name}",
            what,
            (
                "sos-nav", "stress", "--scenarios", scenarios, "--methods", methods, "--seeds", seeds,
                "--workers", "2", "--out", "{out}/stress", "--name", f"acceptance_{name}", "--no-progress",
            ),  # fmt: skip
            tuple(f"stress/acceptance_{name}{ext}" for ext in (".md", ".csv", "_runs.csv", ".png")),
            minutes,
        )
        for name, what, scenarios, methods, seeds, minutes in (
            (
                "faults",
                "faults: forest seeds 0-9, the six acceptance settings, ours beside RMP and the circle CBF",
                "beam_dropout=0.6,scan_blackout=0.2,scan_latency=0.1+scan_rate=10,command_latency=0.06,"
                "twist_error=0.15,combined",
                "sos,rmp_aggressive,cbf",
                "0-9",
                45,
            ),
            ("forest_movers", "ours among 10 movers at 0.8 m/s in 30 forests", "forest_movers", "sos", "0-29", 12),
            ("crowd", "ours in SOSNav/Crowd-v0, 20 plazas", "crowd", "sos", "0-19", 6),
            (
                "a1",
                "ours on the A1 with 3 N s pushes every 2 s, 5 kg payload and friction 0.5, rooms 0-9",
                "a1_disturbed",
                "sos",
                "0-9",
                5,
            ),
        )
    ),
    Part(
        "stress_matrix",
        "the whole fault matrix (every fault at two levels, combined, movers), two seeds, three methods",
        (
            "sos-nav", "stress", "--scenarios", "all", "--methods", "sos,rmp_aggressive,cbf", "--seeds", "0-1",
            "--workers", "2", "--out", "{out}/stress", "--name", "matrix", "--no-progress",
        ),  # fmt: skip
        tuple(f"stress/matrix{ext}" for ext in (".md", ".csv", "_runs.csv", ".png")),
        25,
    ),
    Part(
        "stress_peers",
        "the whole fault matrix for DWA and MPPI (the scenarios of stress_matrix, its seed 0)",
        (
            "sos-nav", "stress", "--scenarios", "all", "--methods", "dwa,mppi", "--seeds", "0-0",
            "--workers", "2", "--out", "{out}/stress", "--name", "matrix_peers", "--no-progress",
        ),  # fmt: skip
        tuple(f"stress/matrix_peers{ext}" for ext in (".md", ".csv", "_runs.csv", ".png")),
        20,
    ),
    Part(
        "a1_push",
        "how far a 3 N s push moves the walking A1 within the command horizon",
        ("scripts/a1_push_displacement.py", "--out", "{out}"),
        ("a1_push_displacement.md",),
        2,
    ),
    Part(
        "office",
        "a user's office floor plan: sparse waypoints, doors, refusals, chattering, Map-v0, ROS map.yaml",
        ("scripts/office_acceptance.py", "--out", "{out}"),
        ("office.md",),
        2,
    ),
    Part(
        "forest3d",
        "the SE(3) controller through 3D forests: 10 forests per body, random policies behind the filter, speed",
        ("sos-nav", "forest3d", "--runs", "10", "--out", "{out}", "--no-progress"),
        ("forest3d.md", "forest3d.csv", "forest3d.png"),
        6,
    ),
    Part(
        "ppo",
        "PPO with and without the filter on the batched vector env (8 worlds per arm, one arm after the other)",
        (
            "sos-nav", "train", "--algo", "ppo", "--timesteps", "300000", "--vec-env", "vector", "--num-envs", "8",
            "--out", "{out}/rl", "--no-progress",
        ),  # fmt: skip
        ("rl/ppo_forest/report.md",),
        13,
    ),
)
BY_NAME = {part.name: part for part in PARTS}


def command_line(part: Part, out: str) -> list[str]:
    """The argv that runs ``part`` from the repository root."""
    argv = [a.replace("{out}", out) for a in part.argv]
    if argv[0] == "sos-nav":
        return [sys.executable, "-m", "sos_nav.cli", *argv[1:]]
    return [sys.executable, *argv]


def shown(part: Part, out: str) -> str:
    """The command as a person types it."""
    argv = [a.replace("{out}", out) for a in part.argv]
    return " ".join(argv if argv[0] == "sos-nav" else ["python", *argv])


def write_index(out: Path, log: dict) -> Path:
    lines = [
        "# Reports behind README.md and BENCHMARKS.md",
        "",
        "Regenerated by `make reproduce` (`python scripts/reproduce_all.py`); one part alone with",
        "`python scripts/reproduce_all.py --only NAME`. Each row is the last run of that part.",
        "",
        "| part | what | command | ran | wall time | files |",
        "|---|---|---|---|---|---|",
    ]
    for part in PARTS:
        entry = log.get(part.name)
        if entry is None:
            ran, wall = "not yet", "-"
        else:
            ran = entry["date"] + ("" if entry["ok"] else " (FAILED)")
            wall = f"{entry['wall_s'] / 60:.1f} min"
        files = ", ".join(f"[{f}]({f})" if (out / f).exists() else f"{f} (missing)" for f in part.files)
        lines.append(f"| {part.name} | {part.what} | `{shown(part, 'docs/results')}` | {ran} | {wall} | {files} |")
    machines = sorted({entry["machine"] for entry in log.values()})
    total = sum(entry["wall_s"] for entry in log.values()) / 60
    lines += ["", f"All parts' last runs together: {total:.0f} min of wall time."]
    lines += ["", "Machines: " + "; ".join(machines) if machines else "", ""]
    path = out / "README.md"
    path.write_text("\n".join(lines))
    return path


def machine() -> str:
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="docs/results", help="report folder (default: docs/results)")
    parser.add_argument("--only", default=None, help="comma-separated part names (default: all)")
    parser.add_argument("--skip", default="", help="comma-separated part names to leave out")
    parser.add_argument("--list", action="store_true", help="list the parts and exit")
    args = parser.parse_args(argv)
    if args.list:
        for part in PARTS:
            print(f"{part.name:15s} ~{part.typical_minutes:>4g} min  {shown(part, args.out)}")
        print(f"{'all':15s} ~{sum(p.typical_minutes for p in PARTS):>4g} min")
        return 0
    names = [n.strip() for n in (args.only.split(",") if args.only else BY_NAME) if n.strip()]
    names = [n for n in names if n not in {s.strip() for s in args.skip.split(",")}]
    unknown = [n for n in names if n not in BY_NAME]
    if unknown:
        parser.error(f"unknown part(s) {unknown}; choose from {', '.join(BY_NAME)}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log_path = out / "reproduce.json"
    log = json.loads(log_path.read_text()) if log_path.exists() else {}
    failed = []
    for k, name in enumerate(names, 1):
        part = BY_NAME[name]
        print(f"[{k}/{len(names)}] {name}: {shown(part, args.out)}", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.run(command_line(part, args.out), cwd=ROOT).returncode
        wall = time.perf_counter() - t0
        ok = rc == 0 and all((out / f).exists() for f in part.files)
        if not ok:
            failed.append(name)
        log[name] = {"date": time.strftime("%Y-%m-%d %H:%M"), "wall_s": round(wall, 1), "ok": ok, "machine": machine()}
        log_path.write_text(json.dumps(log, indent=1, sort_keys=True) + "\n")
        write_index(out, log)
        print(f"[{k}/{len(names)}] {name}: {'done' if ok else 'FAILED'} in {wall / 60:.1f} min", flush=True)
    print(f"index: {write_index(out, log)}")
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
