"""Does the footprint cover the walking A1? Every link, every physics step, several commands.

    python scripts/a1_footprint_coverage.py [--duration 4] [--length 0.63 --width 0.3]
                                            [--margin 0.015] [--out docs/results]

For each command (standing; vx = 0.1, 0.3, 0.5 m/s; vy = +-0.3 m/s; wz = +-1 rad/s; a combined
one; the edges of IndoorA1-v0's action box: vx = -0.5, vy = +-0.5, vx = 0.5 with vy = 0.5 or
wz = +-1, and a three-way one; and commands switched at random every 0.4 s within that box) the A1 stands
up on a flat plane and walks ``--duration`` s (8 trot cycles of 0.5 s by default). After every
physics step (500 Hz) the ``--length`` x ``--width`` rectangle is placed at the trunk's planar
pose (the trunk link origin and heading, where IndoorA1-v0 puts its footprint) and the largest
signed distance of any point of any link's collision geometry outside it is taken (exact for the
A1's boxes, convex hulls and spheres: :mod:`envs.a1.body`); negative means the whole group stays
inside with that margin. Also measured: how far the body reaches front, rear, left and right of
the trunk frame, and the largest displacement of a geometry point in one physics step (what a
contact check run once per physics step can miss). The footprint proposed is the rectangle on
the trunk frame that covers the largest reach in each direction with ``--margin`` to spare (sides
rounded up to 5 mm; front and rear apart, left and right equal); the report also gives the margin
that IndoorA1-v0's default footprint leaves on every run.

Writes ``a1_footprint_coverage.md`` and ``.csv`` under ``--out``.
"""

from __future__ import annotations

import argparse
import logging
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_utils import markdown_table, write_csv  # noqa: E402

from envs.a1.body import LINK_GROUPS  # noqa: E402
from envs.a1.coverage import DIRECTIONS, Coverage, measure_walk, random_schedule  # noqa: E402
from envs.indoor import A1_FOOTPRINT_EXTENTS  # noqa: E402

#: label, (vx, vy, wz)
COMMANDS: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("stand", (0.0, 0.0, 0.0)),
    ("vx 0.1", (0.1, 0.0, 0.0)),
    ("vx 0.3", (0.3, 0.0, 0.0)),
    ("vx 0.5", (0.5, 0.0, 0.0)),
    ("vy +0.3", (0.0, 0.3, 0.0)),
    ("vy -0.3", (0.0, -0.3, 0.0)),
    ("wz +1", (0.0, 0.0, 1.0)),
    ("wz -1", (0.0, 0.0, -1.0)),
    ("vx 0.4, vy 0.2, wz 0.6", (0.4, 0.2, 0.6)),
    # The edges of IndoorA1-v0's action box: what a controller may ask for.
    ("vx -0.5", (-0.5, 0.0, 0.0)),
    ("vy +0.5", (0.0, 0.5, 0.0)),
    ("vy -0.5", (0.0, -0.5, 0.0)),
    ("vx 0.5, vy 0.5", (0.5, 0.5, 0.0)),
    ("vx 0.5, wz +1", (0.5, 0.0, 1.0)),
    ("vx 0.5, wz -1", (0.5, 0.0, -1.0)),
    ("vx 0.5, vy -0.3, wz +1", (0.5, -0.3, 1.0)),
)
#: IndoorA1-v0's action box (v_max, v_max, omega_max), for the switching commands.
ACTION_LIMITS = (0.5, 0.5, 1.0)
SWITCH_EVERY = 0.4


def proposed_footprint(extent: np.ndarray, margin: float) -> tuple[float, float, float]:
    """``(front, rear, half_width)`` of the rectangle on the trunk frame that covers ``extent``
    (front, rear, left, right reach) with ``margin`` on every side, each rounded up to 5 mm.
    Front and rear differ (the A1's knees point backwards); left and right are made equal."""

    def up(v: float) -> float:
        return math.ceil(v / 0.005 - 1e-9) * 0.005

    return up(extent[0] + margin), up(extent[1] + margin), up(max(extent[2], extent[3]) + margin)


def inner_margin(extent: np.ndarray, front: float, rear: float, half_width: float) -> float:
    """Smallest margin from the body to the sides of the rectangle ``[-rear, front] x
    [-half_width, half_width]`` (exact while the body is inside: the signed distance inside a
    rectangle is the largest of the per-side ones); negative: the body reaches out by at least
    that much."""
    return float(min(front - extent[0], rear - extent[1], half_width - extent[2], half_width - extent[3]))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=4.0, help="seconds walked per command (default: 4)")
    parser.add_argument("--switching-duration", type=float, default=8.0, help="seconds of switched commands")
    parser.add_argument("--length", type=float, default=0.63, help="footprint length assessed, m (default: 0.63)")
    parser.add_argument("--width", type=float, default=0.3, help="footprint width assessed, m (default: 0.3)")
    parser.add_argument("--margin", type=float, default=0.015, help="margin of the proposed footprint, m")
    parser.add_argument("--seed", type=int, default=0, help="seed of the switched commands")
    parser.add_argument("--out", default="docs/results", help="report folder (default: docs/results)")
    args = parser.parse_args(argv)
    given = list(argv if argv is not None else sys.argv[1:])
    if min(args.duration, args.switching_duration, args.length, args.width) <= 0 or args.margin < 0:
        parser.error("--duration, --switching-duration, --length, --width must be > 0 and --margin >= 0")
    logging.basicConfig(level=logging.WARNING)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    runs = [(label, [(args.duration, cmd)]) for label, cmd in COMMANDS]
    switching = random_schedule(args.switching_duration, SWITCH_EVERY, ACTION_LIMITS, np.random.default_rng(args.seed))
    runs.append((f"switching every {SWITCH_EVERY:g} s", switching))
    total = round(sum(d for _, sched in runs for d, _ in sched) * 500)
    results: list[tuple[str, Coverage]] = []
    wall0 = time.perf_counter()
    with tqdm(total=total, desc="coverage", unit="step", mininterval=1.0) as bar:
        for label, schedule in runs:
            results.append((label, measure_walk(schedule, (args.length, args.width), on_step=lambda: bar.update(1))))
    wall = time.perf_counter() - wall0

    rows = []
    for label, cov in results:
        row = {"command": label}
        row.update({g: f"{cov.excess[g]:+.3f}" for g in (*LINK_GROUPS, "all")})
        row.update({d: f"{v:.3f}" for d, v in zip(DIRECTIONS, cov.extent, strict=True)})
        row["worst link"] = cov.worst_link
        row["step motion (mm)"] = f"{1e3 * cov.step_motion:.2f}"
        row["falls"] = str(cov.falls)
        rows.append(row)
    extent = np.max(np.stack([cov.extent for _, cov in results]), axis=0)
    step_motion = max(cov.step_motion for _, cov in results)
    worst = max(results, key=lambda r: r[1].excess["all"])
    front, rear, half_width = proposed_footprint(extent, args.margin)
    default = A1_FOOTPRINT_EXTENTS
    write_csv(out / "a1_footprint_coverage.csv", rows)

    group_rows = []
    for g in LINK_GROUPS:
        ge = np.max(np.stack([cov.group_extent[g] for _, cov in results]), axis=0)
        group_rows.append({"group": g, **{d: f"{v:.3f}" for d, v in zip(DIRECTIONS, ge, strict=True)}})
    assessed = (args.length / 2, args.length / 2, args.width / 2)
    margin_rows = [
        {
            "command": label,
            f"{args.length:g} x {args.width:g} centred": f"{inner_margin(cov.extent, *assessed):+.3f}",
            "IndoorA1-v0 default": f"{inner_margin(cov.extent, *default):+.3f}",
        }
        for label, cov in results
    ]
    text = "\n\n".join(
        [
            "# A1 footprint coverage",
            f"Footprint assessed: {args.length:g} m x {args.width:g} m rectangle centred on the trunk's planar "
            "pose (trunk link origin, heading), as IndoorA1-v0 places it. Each command walked from a fresh "
            f"stand-up on a flat plane for {args.duration:g} s ({args.switching_duration:g} s of commands drawn "
            f"uniformly in [-0.5, 0.5] m/s x [-0.5, 0.5] m/s x [-1, 1] rad/s, switched every {SWITCH_EVERY:g} s, "
            f"seed {args.seed}); every physics step (500 Hz) measured. Geometry: every collision shape of every "
            "link (boxes by their corners, the convex hulls Bullet makes of the URDF cylinders by their "
            "vertices, the toe spheres by centre and radius), projected to the floor; Bullet's ~1 mm collision "
            "margin is not included.",
            "## Largest distance outside the footprint (m; negative: inside with that margin), and reach",
            "Columns trunk ... all: max over the walk of the signed distance outside the rectangle per link "
            "group. front / rear / left / right: how far the body reaches from the trunk origin along +x, -x, "
            "+y, -y (m). Step motion: largest displacement of a geometry point in one physics step.",
            markdown_table(rows),
            "## Reach per link group, all commands (m)",
            markdown_table(group_rows),
            "## Margin left by each footprint (m; negative: the body reaches out by at least that much)",
            f"IndoorA1-v0's default footprint: the rectangle from {default[1]:.3f} m behind to {default[0]:.3f} m "
            f"ahead of the trunk origin, {2 * default[2]:.3f} m wide "
            f"({default[0] + default[1]:.3f} m x {2 * default[2]:.3f} m).",
            markdown_table(margin_rows),
            "## Verdict",
            f"Worst against the {args.length:g} m x {args.width:g} m rectangle: {worst[1].excess['all']:+.3f} m "
            f"({worst[1].worst_link}, command {worst[0]!r}). Over all commands the body reaches {extent[0]:.3f} m "
            f"forward, {extent[1]:.3f} m back, {extent[2]:.3f} m left and {extent[3]:.3f} m right of the trunk "
            f"origin (the knees point backwards: the rear ones set the rear reach). The smallest rectangle on the "
            f"trunk frame with a {args.margin:g} m margin on every side (sides rounded up to 5 mm) runs from "
            f"**{rear:.3f} m behind to {front:.3f} m ahead, {2 * half_width:.3f} m wide** "
            f"({front + rear:.3f} m x {2 * half_width:.3f} m); IndoorA1-v0's default leaves "
            f"{inner_margin(extent, *default):+.3f} m. A link point moves at most {1e3 * step_motion:.2f} mm in one "
            "physics step, so a contact check run every physics step misses no penetration deeper than half that, "
            f"{0.5e3 * step_motion:.2f} mm.",
            "## Run",
            f"{sum(cov.steps for _, cov in results)} physics steps in {wall:.0f} s wall, Python "
            f"{platform.python_version()}, {platform.machine()}. Command: "
            f"`{' '.join(['python scripts/a1_footprint_coverage.py', *given])}`.",
        ]
    )
    (out / "a1_footprint_coverage.md").write_text(text + "\n")
    print(markdown_table(rows))
    print(
        f"proposed footprint: {rear:.3f} m behind to {front:.3f} m ahead, {2 * half_width:.3f} m wide; "
        f"default leaves {inner_margin(extent, *default):+.3f} m; max step motion {1e3 * step_motion:.2f} mm"
    )
    print(f"report: {out / 'a1_footprint_coverage.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
