"""Small helpers shared by the report-writing scripts."""

from __future__ import annotations

import csv
from pathlib import Path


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


def plot_trajectories(results: list[dict], path: Path, footprint_every: int = 50) -> None:
    """Top-down figure of driven paths with footprints drawn along them.

    Each result needs ``poses`` (T, 3), ``footprint`` (body-frame polygon), ``label``, ``seed``,
    ``goal`` and its world as ``circles``, ``boxes`` and ``bounds``. Results on the same world
    share a panel; one panel per distinct world.
    """
    import matplotlib

    from envs.world_map import WorldMap
    from sos_safety import Pose2D

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon

    worlds = {r["seed"]: r for r in results}
    n_panels = len(worlds) if len({(r["circles"].tobytes(), r["boxes"].tobytes()) for r in results}) > 1 else 1
    panels = list(worlds.values())[:n_panels] if n_panels > 1 else [results[0]]
    x0, x1, y0, y1 = results[0]["bounds"]
    aspect = (y1 - y0) / (x1 - x0)
    fig, axes = plt.subplots(len(panels), 1, figsize=(12, max(2.5, 12 * aspect) * len(panels) + 0.5), squeeze=False)
    colors = plt.cm.tab10.colors
    for ax, world in zip(axes[:, 0], panels, strict=True):
        obstacles = WorldMap(world["bounds"], world["circles"], world["boxes"])
        for x, y, r in obstacles.circles:
            ax.add_patch(Circle((x, y), r, color="0.3"))
        for corners in obstacles.box_corners():
            ax.add_patch(Polygon(corners, color="0.3"))
        same = [r for r in results if r["seed"] == world["seed"]] if n_panels > 1 else results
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
        ax.legend(loc="upper left", fontsize=7, ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
