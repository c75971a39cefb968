"""The paper's experiments as one call each: run the sweep, write Markdown + CSV + PNG, return them.

* :func:`reproduce_lturn`: Table I, the L-turn with the triangle, diamond, hexagon and ellipse;
* :func:`reproduce_forest`: Tables II and III, 30 forests per method on the same seeds;
* :func:`reproduce_indoor`: the walking A1 through random rooms.

Each writes ``<out>/<name>.md`` (the tables beside the paper's, the figure, every run),
``<name>.csv`` (one row per run) and ``<name>.png`` (trajectories with footprints).
"""

from __future__ import annotations

import logging
import os
import platform
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from .evaluation import METHODS, RunResult, make_jobs, run_jobs
from .reports import (
    forest_tables,
    group_by,
    indoor_table,
    lturn_table,
    markdown_table,
    plot_trajectories,
    run_rows,
    track,
)
from .reports import write_csv as _write_csv

logger = logging.getLogger(__name__)

LTURN_ROBOTS = ("triangle", "diamond", "hexagon", "ellipse", "rectangle")
FOREST_METHODS = ("sos", "sos_paper", "rmp_conservative", "rmp_aggressive", "cbf", "dwa", "mppi")


@dataclass
class Report:
    """Where a reproduction wrote its files, its Markdown text and the runs behind it."""

    markdown: Path
    csv: Path
    figure: Path
    text: str
    results: list[RunResult]


def machine() -> str:
    """One line describing this machine (the tables' timings depend on it)."""
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}"


def _sweep(world, methods, robots, seeds, env_kwargs, max_steps, workers, backend, progress, desc):
    """Every method on the same robots and seeds; returns ``(results, wall seconds)``."""
    methods, seeds = list(methods), list(seeds)
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise ValueError(f"unknown or no method(s) {unknown}; choose from {sorted(METHODS)}")
    if not seeds:
        raise ValueError("runs must be >= 1")
    jobs = make_jobs(world, methods, robots, seeds, env_kwargs, max_steps)
    t0 = time.perf_counter()
    results = run_jobs(jobs, workers, backend, progress, desc=desc)
    return results, time.perf_counter() - t0


def _write(
    out: str | Path,
    name: str,
    title: str,
    command: str,
    tables: str,
    notes: str,
    results: list[RunResult],
    shown: list[RunResult],
    wall: float,
    footprint_every: int,
) -> Report:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    md, csv_path, png = out / f"{name}.md", out / f"{name}.csv", out / f"{name}.png"
    rows = run_rows(results)
    _write_csv(csv_path, rows)
    several_robots = len({r.job.robot for r in shown}) > 1
    several_methods = len({r.job.method for r in shown}) > 1 or not several_robots

    def label(r: RunResult) -> str:
        parts = [METHODS[r.job.method][0]] * several_methods + [r.job.robot] * several_robots
        return ", ".join(parts)

    tracks = [track(r, label(r)) for r in shown]
    plot_trajectories(tracks, png, footprint_every)
    text = "\n".join(
        [
            f"# {title}",
            "",
            f"`{command}`",
            "",
            f"{len(results)} runs in {wall:.0f} s on {machine()}, {time.strftime('%Y-%m-%d')}.",
            "",
            tables,
            "",
            notes,
            "",
            f"![trajectories]({png.name})",
            "",
            "## Every run",
            "",
            markdown_table([{k: v for k, v in r.items() if k != "statuses"} for r in rows]),
            "",
        ]
    )
    md.write_text(text)
    return Report(md, csv_path, png, text, results)


def reproduce_lturn(
    robots: Sequence[str] = LTURN_ROBOTS,
    methods: Sequence[str] = ("sos",),
    *,
    workers: int = 1,
    backend: str = "process",
    out: str | Path = "results",
    name: str = "lturn",
    command: str = "sos-nav lturn",
    progress: bool = True,
    env_kwargs: dict | None = None,
    footprint_every: int = 40,
) -> Report:
    """Table I: each robot geometry through the L-turn; solve time per step beside the paper's."""
    results, wall = _sweep("lturn", methods, robots, [0], env_kwargs, None, workers, backend, progress, "L-turn runs")
    tables = "## Table I: optimization time per control step\n\n" + "\n\n".join(
        f"### {METHODS[m][0]}\n\n" + lturn_table(rs) for m, rs in group_by(results, "method").items()
    )
    notes = (
        "The paper solves its moment relaxation (an SDP) every step on an i7-1195G7 laptop; ours solves "
        "the same certified problem exactly by its three screw branches (method='auto'), timed per step "
        "on the machine above."
    )
    return _write(out, name, "L-turn, Table I", command, tables, notes, results, results, wall, footprint_every)


def reproduce_forest(
    runs: int = 30,
    methods: Sequence[str] = FOREST_METHODS,
    *,
    first_seed: int = 0,
    robot: str = "rectangle",
    workers: int = 1,
    backend: str = "process",
    out: str | Path = "results",
    name: str = "forest",
    command: str = "sos-nav forest",
    progress: bool = True,
    env_kwargs: dict | None = None,
    max_steps: int | None = None,
    figure_seeds: int = 2,
    footprint_every: int = 100,
) -> Report:
    """Tables II and III: every method on the same ``runs`` forests (seeds ``first_seed`` ...)."""
    seeds = range(first_seed, first_seed + runs)
    results, wall = _sweep("forest", methods, [robot], seeds, env_kwargs, max_steps, workers, backend, progress,
                           "forest runs")  # fmt: skip
    shown = [r for r in results if r.job.seed in set(seeds[:figure_seeds])]
    notes = (
        "Success rate counts runs that reached the goal, as the paper does (its RMP (agg.) has 100 % "
        "success with 1.27 collisions per run); collision-free success also needs zero contacts. "
        "Traversing time averages the runs that reached the goal. Contacts are judged on the whole "
        "motion between control steps (envs.base.PlanarNavEnv._judge_contact, 1 mm depth), for every "
        "method alike. Every executed command of every method goes through the same independent check "
        "(agents.rollout.command_certified: start pose and swept motion inside that step's free region); "
        "the row counts those that would have left it. 'Ours (paper weights, end pose only)' is the "
        "paper's setting as written: Q_R = 0.1 I and only the pose at t + dt certified; the default "
        "uses Q_R = I and certifies the whole motion over the step. The paper's "
        "forest was never released: ours is generated from the seed with the same size, rising "
        "density and 0.4 m narrowest passage, so rows compare in kind, not world for world."
    )
    return _write(
        out,
        name,
        f"Forest, {runs} runs per method ({robot})",
        command,
        forest_tables(results),
        notes,
        results,
        shown,
        wall,
        footprint_every,
    )


def reproduce_indoor(
    runs: int = 20,
    methods: Sequence[str] = ("sos",),
    *,
    first_seed: int = 0,
    workers: int = 1,
    backend: str = "process",
    out: str | Path = "results",
    name: str = "indoor_a1",
    command: str = "sos-nav a1",
    progress: bool = True,
    env_kwargs: dict | None = None,
    max_steps: int | None = None,
    figure_seeds: int = 3,
    footprint_every: int = 75,
    robot: str = "a1",
) -> Report:
    """The Unitree A1 walking through ``runs`` random rooms: contacts of any link, falls, speed.

    ``robot`` is the footprint the controller certifies: ``"a1"``, the env's default that covers
    every link of the walking A1 (``envs.indoor.a1_footprint``), or a shape name.
    """
    seeds = range(first_seed, first_seed + runs)
    results, wall = _sweep("indoor", methods, [robot], seeds, env_kwargs, max_steps, workers, backend,
                           progress, "A1 runs")  # fmt: skip
    shown = [r for r in results if r.job.seed in set(seeds[:figure_seeds])]
    tables = "## IndoorA1 traversal\n\n" + indoor_table(results)
    notes = (
        "The A1 walks on the PyBullet trot controller (envs.a1). Contacts are those of every link of the "
        "URDF A1 with every obstacle, at every physics step (IndoorA1Env docs, 'Contacts'); footprint "
        f"contacts are those of the certified footprint ({robot!r}) at the trunk's pose. The paper "
        "reports 0.4 m/s on average and a 21 ms average solve on its laptop."
    )
    return _write(out, name, f"IndoorA1, {runs} rooms", command, tables, notes, results, shown, wall, footprint_every)
