"""Tables, CSV and figures for evaluation sweeps (Markdown + CSV + PNG under ``results/``).

Per-run rows come from :func:`run_rows`; per-method aggregates from :func:`summarize`, which
computes every statistic the same way for every method:

* tracking error, collisions: min / max / avg over the runs of each run's value;
* success rate: runs that reached the goal (the paper's definition: its RMP (agg.) has 100 %
  success with 1.27 collisions per run); collision-free success additionally needs 0 collisions
  and no fall (the acceptance criterion for our controller);
* eta, map processing and optimization time: the average over runs of each run's average;
* traversing time: the average over the runs that reached the goal.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from . import paper
from .evaluation import METHODS, RunResult


def markdown_table(rows: list[dict]) -> str:
    """A Markdown table with the keys of the first row as columns."""
    cols = list(rows[0])
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(r[c]) for c in cols) + " |" for r in rows]
    return "\n".join(lines)


def publish(out_dir: str | Path, filename: str, text: str) -> Path:
    """Write ``text`` to ``out_dir/filename`` (creating the folder), print it and where it went."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / filename).write_text(text)
    print(text)
    print(f"report: {out / filename}")
    return out / filename


def write_csv(path: Path, rows: list[dict]) -> None:
    """``rows`` as CSV with a header from the first row's keys."""
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


# ----------------------------------------------------------------------------------------------
def run_rows(results: Sequence[RunResult]) -> list[dict]:
    """One CSV row per run."""
    rows = []
    for r in results:
        m = r.metrics
        rows.append(
            {
                "method": r.job.method,
                "robot": r.job.robot,
                "seed": r.job.seed,
                "reached_goal": int(m["reached_goal"]),
                "success": int(m["success"]),
                "collisions": m["collisions"],
                "falls": m["falls"],
                "tracking_error_m": round(m["tracking_error"], 4),
                "eta": round(m["eta"], 4),
                "traversing_time_s": round(m["traversing_time"], 2),
                "average_speed_m_s": round(m["average_speed"], 3),
                "optimization_avg_ms": round(m["optimization_ms"]["avg"], 3),
                "optimization_max_ms": round(m["optimization_ms"]["max"], 3),
                "map_processing_avg_ms": round(m["map_processing_ms"]["avg"], 3),
                "min_clearance_m": round(m["min_clearance"], 4),
                "uncertified_commands": r.uncertified,
                "commands_leaving_over_1mm": r.visible_excursions,
                "deepest_excursion_m": round(r.deepest_excursion, 5),
                "false_certified_claims": r.false_claims,
                "max_penetration_m": round(m.get("max_penetration", 0.0), 4),
                "statuses": json.dumps(r.statuses, sort_keys=True),
                "wall_time_s": round(r.wall_time, 1),
            }
        )
    return rows


def _mmavg(values) -> tuple[float, float, float]:
    v = np.asarray(list(values), dtype=float)
    if v.size == 0:
        return (float("nan"),) * 3
    return float(v.min()), float(v.max()), float(v.mean())


def summarize(results: Sequence[RunResult]) -> dict:
    """Aggregate statistics of a group of runs (see the module docstring)."""
    m = [r.metrics for r in results]
    reached = [x for x in m if x["reached_goal"]]
    return {
        "runs": len(m),
        "tracking_error": _mmavg(x["tracking_error"] for x in m),
        "collisions": _mmavg(x["collisions"] for x in m),
        "success_rate": sum(x["reached_goal"] for x in m) / len(m),
        "collision_free_success_rate": sum(x["success"] for x in m) / len(m),
        "eta": float(np.mean([x["eta"] for x in m])),
        "map_processing_ms": float(np.mean([x["map_processing_ms"]["avg"] for x in m])),
        "optimization_ms": _mmavg(x["optimization_ms"]["avg"] for x in m),
        "optimization_step_ms": (
            float(np.nanmin([x["optimization_ms"]["min"] for x in m])),
            float(np.nanmax([x["optimization_ms"]["max"] for x in m])),
        ),
        "traversing_time_s": float(np.mean([x["traversing_time"] for x in reached])) if reached else float("nan"),
        "average_speed": float(np.mean([x["average_speed"] for x in m])),
        "falls": int(sum(x["falls"] for x in m)),
        "uncertified": int(sum(r.uncertified for r in results)),
        "false_claims": int(sum(r.false_claims for r in results)),
        "visible_excursions": int(sum(r.visible_excursions for r in results)),
        "deepest_excursion": float(max(r.deepest_excursion for r in results)),
        "commands": int(sum(x["steps"] for x in m)),
        "min_clearance": float(min(x["min_clearance"] for x in m)),
        "max_penetration": float(max(x.get("max_penetration", 0.0) for x in m)),
    }


def group_by(results: Sequence[RunResult], key: str) -> dict[str, list[RunResult]]:
    """Results grouped by a job field (``"method"`` or ``"robot"``), in first-seen order."""
    groups: dict[str, list[RunResult]] = {}
    for r in results:
        groups.setdefault(getattr(r.job, key), []).append(r)
    return groups


def _f(x: float, digits: int = 3) -> str:
    return "-" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{digits}f}"


def _triple(t, digits: int = 3) -> str:
    return " / ".join(_f(v, digits) for v in t)


def _counts(t) -> str:
    """min / max as integers, avg with two decimals (collisions per run)."""
    return f"{t[0]:.0f} / {t[1]:.0f} / {t[2]:.2f}"


def _pct(x: float) -> str:
    return f"{100 * x:.0f} %"


def forest_tables(results: Sequence[RunResult]) -> str:
    """Tables II and III: every method's measured numbers beside the paper's ("-": not in the paper)."""
    groups = group_by(results, "method")
    stats = {name: summarize(rs) for name, rs in groups.items()}
    header = ["metric"]
    for name in groups:
        header += [METHODS[name][0], "paper"]

    def row(metric: str, ours, theirs) -> dict:
        out = {"metric": metric}
        for name in groups:
            p = paper.FOREST.get(name)
            out[METHODS[name][0]] = ours(stats[name])
            out[f"paper {name}"] = theirs(p) if p else "-"
        return out

    table2 = [
        row(
            "pose tracking error min / max / avg (m)",
            lambda s: _triple(s["tracking_error"]),
            lambda p: _triple(p["tracking_error"]),
        ),
        row(
            "collisions per run min / max / avg", lambda s: _counts(s["collisions"]), lambda p: _counts(p["collisions"])
        ),
        row("deepest penetration over all runs (m)", lambda s: _f(s["max_penetration"]), lambda p: "-"),
        row("success rate (goal reached)", lambda s: _pct(s["success_rate"]), lambda p: _pct(p["success_rate"])),
        row("collision-free success", lambda s: _pct(s["collision_free_success_rate"]), lambda p: "-"),
        row("eta = D_a / D_s", lambda s: _f(s["eta"]), lambda p: _f(p["eta"])),
    ]
    table3 = [
        row("map processing (ms)", lambda s: _f(s["map_processing_ms"]), lambda p: _f(p["map_processing_ms"])),
        row("optimization (ms)", lambda s: _f(s["optimization_ms"][2]), lambda p: _f(p["optimization_ms"], 2)),
        row("traversing (s)", lambda s: _f(s["traversing_time_s"], 1), lambda p: _f(p["traversing_time_s"], 1)),
        row(
            "commands leaving the free region (independent check, all runs)",
            lambda s: f"{s['uncertified']:,} of {s['commands']:,}",
            lambda p: "-",
        ),
        row("... of those, by more than 1 mm", lambda s: f"{s['visible_excursions']:,}", lambda p: "-"),
        row("... deepest excursion (m)", lambda s: _f(s["deepest_excursion"], 4), lambda p: "-"),
        row("min clearance over all runs (m)", lambda s: _f(s["min_clearance"]), lambda p: "-"),
    ]
    return "\n".join(
        [
            "## Table II: tracking, safety, success",
            "",
            _relabel(markdown_table(table2), header),
            "",
            "## Table III: computation and traversing time",
            "",
            _relabel(markdown_table(table3), header),
        ]
    )


def _relabel(table: str, header: list[str]) -> str:
    lines = table.split("\n")
    lines[0] = "| " + " | ".join(header) + " |"
    return "\n".join(lines)


def lturn_table(results: Sequence[RunResult]) -> str:
    """Table I: per geometry, the solve time per step min / max / avg beside the paper's."""
    rows = []
    for robot, rs in group_by(results, "robot").items():
        s = summarize(rs)
        lo, hi = s["optimization_step_ms"]
        p = paper.TABLE_I.get(robot)
        rows.append(
            {
                "geometry": robot,
                "runs": s["runs"],
                "collisions": int(sum(r.metrics["collisions"] for r in rs)),
                "deepest penetration (m)": _f(s["max_penetration"]),
                "reached goal": f"{int(round(s['success_rate'] * s['runs']))}/{s['runs']}",
                "solve min / max / avg (ms)": f"{lo:.2f} / {hi:.2f} / {s['optimization_ms'][2]:.2f}",
                "paper min / max / avg (ms)": _triple(p, 2) if p else "-",
                "tracking error (m)": _f(s["tracking_error"][2]),
                "eta": _f(s["eta"]),
                "commands leaving the free region": s["uncertified"],
                "deepest excursion (m)": _f(s["deepest_excursion"], 4),
            }
        )
    return markdown_table(rows)


def indoor_table(results: Sequence[RunResult]) -> str:
    """The IndoorA1 traversal summary per method, with the paper's speed and solve time."""
    rows = []
    for name, rs in group_by(results, "method").items():
        s = summarize(rs)
        is_ours = name == "sos"
        rows.append(
            {
                "method": METHODS[name][0],
                "runs": s["runs"],
                "collision-free success": _pct(s["collision_free_success_rate"]),
                "body contacts min / max / avg": _counts(s["collisions"]),
                "footprint contacts (all runs)": int(sum(r.metrics.get("footprint_collisions", 0) for r in rs)),
                "falls": s["falls"],
                "tracking error min / max / avg (m)": _triple(s["tracking_error"]),
                "average speed (m/s)": _f(s["average_speed"]),
                "paper speed (m/s)": _f(paper.INDOOR_A1["average_speed"], 1) if is_ours else "-",
                "optimization avg (ms)": _f(s["optimization_ms"][2], 2),
                "paper optimization (ms)": _f(paper.INDOOR_A1["optimization_ms"], 1) if is_ours else "-",
                "eta": _f(s["eta"]),
                "commands leaving the free region": s["uncertified"],
                "deepest excursion (m)": _f(s["deepest_excursion"], 4),
            }
        )
    return markdown_table(rows)


# ----------------------------------------------------------------------------------------------
def track(result: RunResult, label: str) -> dict:
    """A result in the form :func:`plot_trajectories` draws."""
    return {
        "poses": result.poses,
        "footprint": result.footprint,
        "label": label,
        "seed": result.job.seed,
        "goal": result.goal,
        "circles": result.circles,
        "boxes": result.boxes,
        "bounds": result.bounds,
        "reference_path": result.reference_path,
    }


def plot_trajectories(results: list[dict], path: Path, footprint_every: int = 50) -> None:
    """Top-down figure of driven paths with footprints drawn along them.

    Each entry needs ``poses`` (T, 3), ``footprint`` (body-frame polygon), ``label``, ``seed``,
    ``goal`` and its world as ``circles``, ``boxes`` and ``bounds``; an optional
    ``reference_path`` (N, 2) is drawn dashed. Entries on the same world share a panel; one
    panel per distinct world.
    """
    import matplotlib

    from envs.world_map import WorldMap
    from sos_safety import Pose2D

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon

    worlds: dict[bytes, list[dict]] = {}
    for r in results:
        key = np.asarray(r["circles"]).tobytes() + np.asarray(r["boxes"]).tobytes()
        worlds.setdefault(key, []).append(r)
    panels = list(worlds.values())
    x0, x1, y0, y1 = results[0]["bounds"]
    aspect = (y1 - y0) / (x1 - x0)
    fig, axes = plt.subplots(len(panels), 1, figsize=(12, max(2.5, 12 * aspect) * len(panels) + 0.5), squeeze=False)
    colors = plt.cm.tab10.colors
    for ax, same in zip(axes[:, 0], panels, strict=True):
        world = same[0]
        obstacles = WorldMap(world["bounds"], world["circles"], world["boxes"])
        for x, y, r in obstacles.circles:
            ax.add_patch(Circle((x, y), r, color="0.3"))
        for corners in obstacles.box_corners():
            ax.add_patch(Polygon(corners, color="0.3"))
        ref = world.get("reference_path")
        if ref is not None and len(ref) >= 2:
            ax.plot(ref[:, 0], ref[:, 1], "k--", lw=0.8, alpha=0.6, label="global path")
        for k, r in enumerate(same):
            color = colors[k % len(colors)]
            P = r["poses"]
            ax.plot(P[:, 0], P[:, 1], color=color, lw=1.2, label=r["label"])
            for pose in P[::footprint_every]:
                fp = Pose2D(*pose).transform(r["footprint"])
                ax.add_patch(Polygon(fp, fill=False, ec=color, lw=0.6, alpha=0.7))
        gx, gy, _ = world["goal"]
        ax.plot(gx, gy, "g*", ms=12)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(f"world seed {world['seed']}", fontsize=9)
        ax.legend(loc="upper left", fontsize=7, ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
