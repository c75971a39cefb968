"""The fault matrix (``sos-nav stress``): every method under each fault of :mod:`envs.faults`, and among movers.

:data:`STRESS_MATRIX` lists the :class:`Scenario` s: the nominal forest; each fault at two levels;
the six worst settings at once (``combined``); the forest with people walking through it
(``forest_movers``) and the crowded plaza (``crowd``, ``SOSNav/Crowd-v0``). :func:`run_stress`
runs methods x scenarios x seeds through :func:`sos_nav.evaluation.run_jobs` (the process pool
or Ray, with its progress bar) and aggregates per (scenario, method); :func:`write_stress_report`
writes ``<out>/<name>.md`` (an overview and one table per scenario group, methods side by side),
``<name>.csv`` (one row per scenario x method), ``<name>_runs.csv`` (one row per run) and
``<name>.png`` (success and collisions per scenario, grouped by method).

Definitions (per scenario and method, over its runs; every number from :func:`envs.episode_metrics`):

* **collisions**: contact onsets of the robot's body, all of them (``collisions``), and the runs
  with at least one;
* **at-fault collisions**: contacts with static obstacles, and with movers while the robot was
  moving (``at_fault_collisions``); **not-at-fault contacts**: movers walking into the stopped
  robot (``not_at_fault_collisions``); **mover contacts**: all contacts with movers;
* **success**: the goal was reached with no at-fault collision and no fall (``success``). Without
  movers every collision is at fault; among movers a person walking into the stopped robot does
  not fail the run (it is counted apart, as a not-at-fault contact);
* **mean time to goal**: the simulated traversing time, averaged over the successful runs;
* **min clearance**: the smallest clearance of any step of any run, m; **max penetration**: the
  deepest penetration of any run, mm;
* **uncertified commands**: moving commands that leave that step's free region by the
  independent check (:func:`agents.rollout.command_certified`), summed over the runs.
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .evaluation import METHODS, WORLDS, Job, RunResult, run_jobs
from .reports import markdown_table

#: The methods a stress sweep runs unless told otherwise.
DEFAULT_METHODS = ("sos", "rmp_aggressive", "cbf")

#: Scenario groups, in report order, with their section titles.
GROUPS: dict[str, str] = {
    "nominal": "Nominal (no fault)",
    "sensor": "Sensor faults",
    "timing": "Timing faults",
    "actuation": "Actuation and odometry faults",
    "combined": "Combined faults",
    "movers": "Moving people",
    "legged": "The A1 pushed, loaded, on slippery ground",
}

#: Legged worlds: their runs can fall, so their tables show falls.
LEGGED_WORLDS = ("indoor",)


@dataclass(frozen=True)
class Scenario:
    """One column of the matrix: a world, its env options (``faults``, ``movers`` ...) and the robot."""

    name: str
    group: str
    world: str
    env_kwargs: dict = field(default_factory=dict)
    robot: str = "rectangle"

    def __post_init__(self):
        if self.world not in WORLDS:
            raise ValueError(f"scenario {self.name!r}: unknown world {self.world!r}; choose one of {sorted(WORLDS)}")
        if self.group not in GROUPS:
            raise ValueError(f"scenario {self.name!r}: unknown group {self.group!r}; choose one of {list(GROUPS)}")

    @property
    def faults(self) -> dict:
        """The fault settings (``env_kwargs["faults"]``; empty: none)."""
        return dict(self.env_kwargs.get("faults") or {})

    def describe(self) -> str:
        """The world and its options in words, for the report."""
        opts = ", ".join(f"{k}={json.dumps(v, sort_keys=True)}" for k, v in self.env_kwargs.items())
        return f"{WORLDS[self.world]} ({self.robot})" + (f", {opts}" if opts else ", defaults")


def _fault_name(faults: dict) -> str:
    return "+".join(f"{k}={v:g}" for k, v in faults.items())


def _fault(group: str, **faults: float) -> Scenario:
    return Scenario(_fault_name(faults), group, "forest", {"faults": faults})


#: Each fault at two levels (the second one on a scan as late as the 0.1 s latency needs to be
#: realistic: 10 Hz scans), in report order.
FAULT_LEVELS: dict[str, tuple[str, tuple[dict, dict]]] = {
    "beam_dropout": ("sensor", ({"beam_dropout": 0.3}, {"beam_dropout": 0.6})),
    "scan_blackout": ("sensor", ({"scan_blackout": 0.1}, {"scan_blackout": 0.2})),
    "spurious_returns": ("sensor", ({"spurious_returns": 5}, {"spurious_returns": 20})),
    "range_noise": ("sensor", ({"range_noise": 0.01}, {"range_noise": 0.03})),
    "range_bias": ("sensor", ({"range_bias": 0.02}, {"range_bias": 0.05})),
    "scan_latency": ("timing", ({"scan_latency": 0.05}, {"scan_latency": 0.1, "scan_rate": 10})),
    "scan_rate": ("timing", ({"scan_rate": 20}, {"scan_rate": 10})),
    "command_latency": ("timing", ({"command_latency": 0.03}, {"command_latency": 0.06})),
    "twist_error": ("actuation", ({"twist_error": 0.08}, {"twist_error": 0.15})),
    "odometry_noise": ("actuation", ({"odometry_noise": 0.02}, {"odometry_noise": 0.05})),
}

#: The worst level of the faults a real robot meets most, all at once.
COMBINED_FAULTS = {
    "beam_dropout": 0.6,
    "scan_blackout": 0.2,
    "scan_latency": 0.1,
    "scan_rate": 10,
    "command_latency": 0.06,
    "twist_error": 0.15,
}

#: The walking A1 pushed, loaded and on slippery ground (IndoorA1-v0).
A1_DISTURBANCES = {"push": 3.0, "push_interval": 2.0, "payload": 5.0, "friction": 0.5}

STRESS_MATRIX: tuple[Scenario, ...] = (
    Scenario("nominal", "nominal", "forest", {}),
    *(_fault(group, **level) for group, levels in FAULT_LEVELS.values() for level in levels),
    Scenario("combined", "combined", "forest", {"faults": dict(COMBINED_FAULTS)}),
    Scenario("forest_movers", "movers", "forest", {"movers": 10, "mover_speed": 0.8}),
    Scenario("crowd", "movers", "crowd", {}),
    Scenario("a1_disturbed", "legged", "indoor", {"faults": dict(A1_DISTURBANCES)}, robot="a1"),
)
SCENARIOS: dict[str, Scenario] = {s.name: s for s in STRESS_MATRIX}

#: The acceptance settings: each of these with 0 collisions and >= 90 % success for ours.
ACCEPTANCE_FAULTS = (
    "beam_dropout=0.6",
    "scan_blackout=0.2",
    "scan_latency=0.1+scan_rate=10",
    "command_latency=0.06",
    "twist_error=0.15",
    "combined",
)

#: Names that select several scenarios (besides the group names).
SELECTIONS: dict[str, tuple[str, ...]] = {
    "all": tuple(SCENARIOS),
    "faults": tuple(s.name for s in STRESS_MATRIX if s.group in ("sensor", "timing", "actuation", "combined")),
    "acceptance": (*ACCEPTANCE_FAULTS, "forest_movers", "crowd"),
    **{g: tuple(s.name for s in STRESS_MATRIX if s.group == g) for g in GROUPS},
    **{fault: tuple(_fault_name(level) for level in levels) for fault, (_, levels) in FAULT_LEVELS.items()},
}


# ----------------------------------------------------------------------------------------------
def parse_seeds(text: str | int | Iterable[int]) -> list[int]:
    """Seeds from ``"10"`` (a count: 0-9), ``"0-9"`` (a range, inclusive) or ``"0,3,7-9"`` (a list).

    A lone number is a count; a single seed is ``"5-5"`` (or ``"5,"``). Raises ``ValueError``
    naming the bad item.
    """
    if isinstance(text, int) and not isinstance(text, bool):
        text = str(text)
    if not isinstance(text, str):
        seeds = [int(s) for s in text]
        if not seeds:
            raise ValueError("seeds: no seeds given")
        return seeds
    raw = text.strip()
    if not raw:
        raise ValueError("seeds: none given; use a count (10), a range (0-9) or a list (0,3,7-9)")
    items = [t.strip() for t in raw.split(",")]
    if items[-1] == "" and len(items) > 1:  # "5," is the one seed 5
        items.pop()
    if len(items) == 1 and "," not in raw and "-" not in raw.lstrip("-"):
        try:
            count = int(raw)
        except ValueError:
            raise ValueError(f"seeds: {raw!r} is not a count (10), a range (0-9) or a list (0,3,7-9)") from None
        if count < 1:
            raise ValueError(f"seeds: a count must be >= 1, got {raw!r}")
        return list(range(count))
    seeds: list[int] = []
    for item in items:
        if not item:
            raise ValueError(f"seeds: empty item in {raw!r}")
        lo, sep, hi = item.partition("-")
        try:
            a = int(lo)
            b = int(hi) if sep else a
        except ValueError:
            raise ValueError(
                f"seeds: bad item {item!r} in {raw!r}; use a count (10), a range (0-9) or a list (0,3,7-9)"
            ) from None
        if a < 0:
            raise ValueError(f"seeds: seeds are >= 0, got {item!r}")
        if b < a:
            raise ValueError(f"seeds: range {item!r} ends before it starts")
        seeds.extend(s for s in range(a, b + 1) if s not in seeds)
    if not seeds:
        raise ValueError(f"seeds: no seeds in {raw!r}")
    return seeds


def parse_scenarios(text: str | Iterable[str]) -> list[Scenario]:
    """Scenarios from comma-separated names: scenario names, group names (``sensor``, ``timing``,
    ``actuation``, ``movers``, ``combined``, ``nominal``), a fault's name (both its levels),
    ``faults``, ``acceptance`` or ``all``. In matrix order, each once; ``ValueError`` names an
    unknown one."""
    names = [t.strip() for t in text.split(",")] if isinstance(text, str) else [str(t).strip() for t in text]
    names = [n for n in names if n]
    if not names:
        raise ValueError("scenarios: none given")
    unknown = [n for n in names if n not in SCENARIOS and n not in SELECTIONS]
    if unknown:
        raise ValueError(
            f"unknown scenario(s) {unknown}; choose scenario names ({', '.join(SCENARIOS)}) "
            f"or selections ({', '.join(SELECTIONS)})"
        )
    chosen = set()
    for n in names:
        chosen.update(SELECTIONS.get(n, (n,)))
    return [s for s in STRESS_MATRIX if s.name in chosen]


# ----------------------------------------------------------------------------------------------
@dataclass
class StressResult:
    """A finished sweep: the per-(scenario, method) :attr:`rows`, every run, and how it was run."""

    scenarios: list[Scenario]
    methods: list[str]
    seeds: list[int]
    runs: list[tuple[Scenario, RunResult]]
    rows: list[dict]
    wall_time: float
    workers: int
    backend: str
    max_steps: int | None = None
    env_kwargs: dict = field(default_factory=dict)  # extra options given to every scenario


def _check_scenario(s: Scenario, env_kwargs: dict) -> None:
    """Fail before any run on a world that is not registered or a fault the model rejects."""
    import gymnasium as gym

    import envs  # noqa: F401  (registers the ids)
    from envs.faults import Faults

    try:
        gym.spec(WORLDS[s.world])
    except gym.error.Error as err:
        raise ValueError(f"scenario {s.name!r}: {WORLDS[s.world]} is not registered ({err})") from None
    faults = env_kwargs.get("faults")
    if faults is not None:
        try:
            Faults.coerce(faults)
        except ValueError as err:
            raise ValueError(f"scenario {s.name!r}: {err}") from None


def make_stress_jobs(
    methods: Sequence[str],
    scenarios: Sequence[Scenario],
    seeds: Iterable[int],
    env_kwargs: dict | None = None,
    max_steps: int | None = None,
) -> list[tuple[Scenario, Job]]:
    """Scenario x method x seed, every method on the same seeds; ``env_kwargs`` (extra options for
    every scenario) are overridden by a scenario's own."""
    methods, seeds, scenarios = list(methods), [int(s) for s in seeds], list(scenarios)
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise ValueError(f"unknown or no method(s) {unknown}; choose from {', '.join(METHODS)}")
    if not seeds:
        raise ValueError("seeds: no seeds given")
    if not scenarios:
        raise ValueError("scenarios: none given")
    if "faults" in (env_kwargs or {}):
        raise ValueError("the faults come from the scenarios: give them as a Scenario, not as an extra env option")
    names = [s.name for s in scenarios]
    if len(set(names)) != len(names):
        raise ValueError(f"scenario names must be distinct, got {names}")
    out = []
    for s in scenarios:
        kwargs = {**(env_kwargs or {}), **s.env_kwargs}
        _check_scenario(s, kwargs)
        out += [(s, Job(s.world, m, s.robot, seed, dict(kwargs), max_steps)) for m in methods for seed in seeds]
    return out


def run_stress(
    methods: Sequence[str] = DEFAULT_METHODS,
    scenarios: Sequence[Scenario] = STRESS_MATRIX,
    seeds: Iterable[int] = range(10),
    workers: int = 1,
    backend: str = "process",
    progress: bool = True,
    *,
    env_kwargs: dict | None = None,
    max_steps: int | None = None,
) -> StressResult:
    """Run every method in every scenario on the same ``seeds`` (one pool for the whole matrix)."""
    methods, scenarios, seeds = list(methods), list(scenarios), [int(s) for s in seeds]
    pairs = make_stress_jobs(methods, scenarios, seeds, env_kwargs, max_steps)
    t0 = time.perf_counter()
    results = run_jobs([job for _, job in pairs], workers, backend, progress, desc="stress runs")
    wall = time.perf_counter() - t0
    runs = [(s, r) for (s, _), r in zip(pairs, results, strict=True)]
    rows = stress_rows(runs)
    return StressResult(
        scenarios, methods, seeds, runs, rows, wall, workers, backend, max_steps, dict(env_kwargs or {})
    )


# ----------------------------------------------------------------------------------------------
def summarize_stress(scenario: Scenario, method: str, results: Sequence[RunResult]) -> dict:
    """The aggregate row of one (scenario, method) (see the module docs for each column)."""
    if not results:
        raise ValueError(f"no runs for scenario {scenario.name!r}, method {method!r}")
    m = [r.metrics for r in results]
    ok = [x for x in m if x["success"]]
    return {
        "scenario": scenario.name,
        "group": scenario.group,
        "world": scenario.world,
        "method": method,
        "label": METHODS[method][0],
        "runs": len(m),
        "collisions": int(sum(x["collisions"] for x in m)),
        "runs_with_collision": int(sum(x["collisions"] > 0 for x in m)),
        "at_fault_collisions": int(sum(x["at_fault_collisions"] for x in m)),
        "mover_collisions": int(sum(x["mover_collisions"] for x in m)),
        "not_at_fault_collisions": int(sum(x["not_at_fault_collisions"] for x in m)),
        "max_penetration_mm": 1e3 * float(max(x["max_penetration"] for x in m)),
        "successes": len(ok),
        "success_rate": len(ok) / len(m),
        "reached_goal_rate": sum(bool(x["reached_goal"]) for x in m) / len(m),
        "mean_time_to_goal_s": float(np.mean([x["traversing_time"] for x in ok])) if ok else float("nan"),
        "min_clearance_m": float(min(x["min_clearance"] for x in m)),
        "uncertified_commands": int(sum(r.uncertified for r in results)),
        "falls": int(sum(x["falls"] for x in m)),
        "env_kwargs": json.dumps(results[0].job.env_kwargs, sort_keys=True),  # as the runs were made
    }


def stress_rows(runs: Sequence[tuple[Scenario, RunResult]]) -> list[dict]:
    """One aggregate row per (scenario, method), in first-seen order."""
    groups: dict[tuple[str, str], tuple[Scenario, list[RunResult]]] = {}
    for s, r in runs:
        groups.setdefault((s.name, r.job.method), (s, []))[1].append(r)
    return [summarize_stress(s, method, rs) for (_, method), (s, rs) in groups.items()]


def stress_run_rows(runs: Sequence[tuple[Scenario, RunResult]]) -> list[dict]:
    """One row per run (full precision: the aggregates can be recomputed from it)."""
    rows = []
    for s, r in runs:
        m = r.metrics
        rows.append(
            {
                "scenario": s.name,
                "group": s.group,
                "world": s.world,
                "method": r.job.method,
                "robot": r.job.robot,
                "seed": r.job.seed,
                "reached_goal": int(m["reached_goal"]),
                "success": int(m["success"]),
                "collisions": int(m["collisions"]),
                "at_fault_collisions": int(m["at_fault_collisions"]),
                "mover_collisions": int(m["mover_collisions"]),
                "not_at_fault_collisions": int(m["not_at_fault_collisions"]),
                "max_penetration_m": float(m["max_penetration"]),
                "traversing_time_s": float(m["traversing_time"]),
                "min_clearance_m": float(m["min_clearance"]),
                "uncertified_commands": int(r.uncertified),
                "falls": int(m["falls"]),
                "steps": int(m["steps"]),
                "wall_time_s": round(r.wall_time, 2),
            }
        )
    return rows


# ----------------------------------------------------------------------------------------------
def _pct(x: float) -> str:
    return f"{100 * x:.0f} %"


def _num(x: float, digits: int) -> str:
    return "-" if not np.isfinite(x) else f"{x:.{digits}f}"


#: The rows of a group's table: (metric, how a cell reads its aggregate row).
DETAIL_ROWS = (
    ("runs", lambda r: str(r["runs"])),
    ("success (goal, no at-fault collision)", lambda r: f"{_pct(r['success_rate'])} ({r['successes']}/{r['runs']})"),
    ("reached goal", lambda r: _pct(r["reached_goal_rate"])),
    ("collisions, total (runs with any)", lambda r: f"{r['collisions']} ({r['runs_with_collision']})"),
    ("at-fault collisions", lambda r: str(r["at_fault_collisions"])),
    ("not-at-fault contacts (mover into the stopped robot)", lambda r: str(r["not_at_fault_collisions"])),
    ("max penetration (mm)", lambda r: _num(r["max_penetration_mm"], 1)),
    ("mean time to goal, successful runs (s)", lambda r: _num(r["mean_time_to_goal_s"], 1)),
    ("min clearance over all runs (m)", lambda r: _num(r["min_clearance_m"], 3)),
    ("uncertified commands", lambda r: f"{r['uncertified_commands']:,}"),
)
FALLS_ROW = ("falls", lambda r: str(r["falls"]))


def overview_table(result: StressResult) -> str:
    """Scenario rows, method columns: success / collisions / at-fault collisions."""
    by = {(r["scenario"], r["method"]): r for r in result.rows}
    rows = []
    for s in result.scenarios:
        row = {"scenario": s.name, "group": s.group}
        for m in result.methods:
            r = by[(s.name, m)]
            row[METHODS[m][0]] = f"{_pct(r['success_rate'])} / {r['collisions']} / {r['at_fault_collisions']}"
        rows.append(row)
    return markdown_table(rows)


def group_tables(result: StressResult) -> str:
    """One table per scenario group: a row per (scenario, metric), the methods side by side."""
    by = {(r["scenario"], r["method"]): r for r in result.rows}
    parts = []
    for group, title in GROUPS.items():
        scenarios = [s for s in result.scenarios if s.group == group]
        if not scenarios:
            continue
        legged = any(s.world in LEGGED_WORLDS for s in scenarios) or any(
            by[(s.name, m)]["falls"] for s in scenarios for m in result.methods
        )
        metrics = DETAIL_ROWS + (FALLS_ROW,) * legged
        rows = []
        for s in scenarios:
            for k, (metric, cell) in enumerate(metrics):
                row = {"scenario": s.name if k == 0 else "", "metric": metric}
                row.update({METHODS[m][0]: cell(by[(s.name, m)]) for m in result.methods})
                rows.append(row)
        parts += [f"## {title}", "", markdown_table(rows), ""]
    return "\n".join(parts).rstrip() + "\n"


def scenario_table(scenarios: Sequence[Scenario]) -> str:
    """The scenarios' worlds and options."""
    return markdown_table(
        [{"scenario": s.name, "group": s.group, "world and options": s.describe()} for s in scenarios]
    )


def plot_stress(result: StressResult, path: Path) -> None:
    """Grouped bars per scenario, one bar per method: success rate (top) and collisions (bottom:
    at-fault ones solid, not-at-fault ones hatched above them, the total written on the bar)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch
    from matplotlib.ticker import MaxNLocator

    by = {(r["scenario"], r["method"]): r for r in result.rows}
    names = [s.name for s in result.scenarios]
    x = np.arange(len(names))
    width = 0.8 / len(result.methods)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(max(8.0, 0.55 * len(names) + 3.0), 7.5), sharex=True)
    colors = plt.cm.tab10.colors
    most = 0.0
    for k, m in enumerate(result.methods):
        rows = [by[(n, m)] for n in names]
        xs = x - 0.4 + width * (k + 0.5)
        color = colors[k % len(colors)]
        top.bar(xs, [100 * r["success_rate"] for r in rows], width, color=color, label=METHODS[m][0])
        total = np.array([r["collisions"] for r in rows], dtype=float)
        at_fault = np.array([r["at_fault_collisions"] for r in rows], dtype=float)
        bottom.bar(xs, at_fault, width, color=color)
        bottom.bar(xs, total - at_fault, width, bottom=at_fault, color=color, alpha=0.35, hatch="//")
        for xi, n in zip(xs, total, strict=True):
            if n > 0:
                bottom.text(xi, n, f"{n:.0f}", ha="center", va="bottom", fontsize=6)
        most = max(most, float(total.max(initial=0.0)))
    top.set_ylabel("success (%)")
    top.set_ylim(0, 105)
    top.axhline(90, color="0.5", lw=0.6, ls="--")
    top.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), fontsize=8, ncol=len(result.methods), frameon=False)
    bottom.set_ylabel(f"collisions (sum over {len(result.seeds)} seeds)")
    bottom.set_ylim(0, max(1.0, 1.15 * most))
    bottom.yaxis.set_major_locator(MaxNLocator(integer=True))
    bottom.legend(
        handles=[
            Patch(color="0.4", label="at fault"),
            Patch(facecolor="0.4", alpha=0.35, hatch="//", label="not at fault"),
        ],
        loc="upper right",
        fontsize=7,
    )
    bottom.set_xticks(x)
    bottom.set_xticklabels(names, rotation=55, ha="right", fontsize=8)
    for ax in (top, bottom):
        ax.grid(axis="y", lw=0.3)
        for edge in x[1:] - 0.5:
            ax.axvline(edge, color="0.85", lw=0.5)
    fig.suptitle(f"Fault matrix: {len(result.runs)} runs, seeds {_seed_text(result.seeds)}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _seed_text(seeds: Sequence[int]) -> str:
    seeds = list(seeds)
    if seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}" if len(seeds) > 1 else str(seeds[0])
    return ",".join(map(str, seeds))


@dataclass
class StressReport:
    """Where :func:`write_stress_report` wrote its files, its Markdown text and the sweep."""

    markdown: Path
    csv: Path
    runs_csv: Path
    figure: Path
    text: str
    result: StressResult

    @property
    def results(self) -> list[RunResult]:
        return [r for _, r in self.result.runs]


def _write_csv(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


NOTES = (
    "Each cell of the overview reads success / collisions / at-fault collisions, summed over the seeds. "
    "Success: the goal reached with no at-fault collision and no fall. At-fault collisions are contacts "
    "with static obstacles and with movers while the robot was moving; a mover walking into the stopped "
    "robot is a not-at-fault contact (counted in the collisions, not against success). Mean time to goal "
    "averages the successful runs. Every method sees the same faults on the same seeds (every random "
    "draw comes from the env's seeded generator, envs.faults), and every executed command goes through "
    "the same independent check (agents.rollout.command_certified) against the free region of the "
    "scan the robot received: 'uncertified commands' counts those that would have left it."
)


def write_stress_report(
    result: StressResult, out: str | Path = "results/stress", name: str = "stress", command: str = "sos-nav stress"
) -> StressReport:
    """Markdown + CSV (aggregates) + CSV (every run) + PNG under ``out`` (see the module docs)."""
    from .experiments import machine

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    md, csv_path = out / f"{name}.md", out / f"{name}.csv"
    runs_csv, png = out / f"{name}_runs.csv", out / f"{name}.png"
    _write_csv(csv_path, result.rows)
    _write_csv(runs_csv, stress_run_rows(result.runs))
    plot_stress(result, png)
    labels = ", ".join(METHODS[m][0] for m in result.methods)
    cap = f", at most {result.max_steps} steps per run" if result.max_steps is not None else ""
    if result.env_kwargs:
        extra = ", ".join(f"{k}={json.dumps(v)}" for k, v in result.env_kwargs.items())
        cap += f"; every scenario also with {extra}"
    text = "\n".join(
        [
            f"# Fault matrix: {len(result.scenarios)} scenarios x {len(result.methods)} methods "
            f"x {len(result.seeds)} seeds",
            "",
            f"`{command}`",
            "",
            f"{len(result.runs)} runs in {result.wall_time:.0f} s on {machine()}, {result.workers} worker(s) "
            f"({result.backend} backend), {time.strftime('%Y-%m-%d')}. Methods: {labels}; seeds "
            f"{_seed_text(result.seeds)}{cap}.",
            "",
            "## Overview: success / collisions / at-fault collisions",
            "",
            overview_table(result),
            "",
            NOTES,
            "",
            f"![success and collisions per scenario]({png.name})",
            "",
            group_tables(result),
            "## Scenarios",
            "",
            scenario_table(result.scenarios),
            "",
            f"Every run: [{runs_csv.name}]({runs_csv.name}); these tables: [{csv_path.name}]({csv_path.name}).",
            "",
        ]
    )
    md.write_text(text)
    return StressReport(md, csv_path, runs_csv, png, text, result)


def stress(
    scenarios: Sequence[Scenario] = STRESS_MATRIX,
    methods: Sequence[str] = DEFAULT_METHODS,
    seeds: Iterable[int] = range(10),
    *,
    workers: int = 1,
    backend: str = "process",
    out: str | Path = "results/stress",
    name: str = "stress",
    command: str = "sos-nav stress",
    progress: bool = True,
    env_kwargs: dict | None = None,
    max_steps: int | None = None,
) -> StressReport:
    """:func:`run_stress` then :func:`write_stress_report` (what ``sos-nav stress`` does)."""
    result = run_stress(
        methods, scenarios, seeds, workers, backend, progress, env_kwargs=env_kwargs, max_steps=max_steps
    )
    return write_stress_report(result, out, name, command)
