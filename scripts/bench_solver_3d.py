"""3D solver benchmark: Table I (solve time min / max / avg ms) for a box and an ellipsoid robot in
random free polyhedra of 6-12 faces, with the time split and how often optimality is certified.

Per scenario (``sos_safety.scenarios.scenarios_3d``: references within 1 m and 1 rad of the
robot, 30 % of the regions with a few millimetres of clearance on some faces):

* ``SafeTwistController(robot, ControllerConfig.spatial(...)).solve``: the six-variable moment
  relaxation, candidate axes, polish and the independent check, timed end to end;
* its parts: the relaxation (numbers into the compiled program, Clarabel, reading the
  moments back; ``extras["relaxation_time"]``) and the rest (candidate axes, polish, checks);
* faces no command can reach are dropped from the relaxation first (exact;
  ``SpatialSolver.screen_faces``), and the table says how many were kept;
* both relaxations: face certificates localized by ``z = (1, omega_hat)`` (the default) and
  imposed alone (``localize_branches=False``, smaller);
* the independent containment check of the returned pose (``sos_safety.certify``);
* with ``--planar``, the same robots with motion restricted to the plane (``motion="planar"``,
  the exact enumeration) in extruded planar regions, for comparison.

Usage: python scripts/bench_solver_3d.py [--scenarios 200] [--seed 0] [--output-dir results]
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from sos_safety import ControllerConfig, Pose3D, SafeTwistController, certify
from sos_safety.scenarios import extrude, extrude_region, named_shapes, named_shapes_3d, scenarios, scenarios_3d

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_solver import machine, stats  # noqa: E402
from report_utils import markdown_table, publish, write_csv  # noqa: E402

CONFIG = ControllerConfig.spatial(dt=0.1, omega_max=1.0, v_max=0.5, Q_p=np.diag([5.0, 2.0, 1.0]), Q_R=0.1 * np.eye(9))


def _median(ms: np.ndarray) -> str:
    return f"{np.median(ms):.1f}" if ms.size else "-"


def run_spatial(n: int, seed: int) -> list[dict]:
    rows = []
    variants = {"localized (default)": CONFIG, "unlocalized": replace(CONFIG, localize_branches=False)}
    for (name, robot), (variant, config) in itertools.product(named_shapes_3d().items(), variants.items()):
        ctl = SafeTwistController(robot, config)
        cases = scenarios_3d(robot, n, seed)
        for m in range(6, 13):  # compile every face count once, untimed
            ctl.spatial.program(m)
        total, relax, faces, kept, statuses, violations, gaps = [], [], [], [], {}, 0, []
        for case in tqdm(cases, desc=f"{name} {variant}", file=sys.stderr, leave=False):
            t0 = time.perf_counter()
            sol = ctl.solve(case.reference, case.region)
            total.append(time.perf_counter() - t0)
            relax.append(sol.extras.get("relaxation_time", np.nan))
            faces.append(case.region.n_faces)
            kept.append(sol.extras.get("relaxation_faces", case.region.n_faces))
            statuses[sol.status] = statuses.get(sol.status, 0) + 1
            violations += not certify(robot, case.region, sol.pose).contained
            if "gap" in sol.extras:
                gaps.append(sol.extras["gap"])
        t, r = 1e3 * np.array(total), 1e3 * np.array(relax)
        s = stats(t)
        faces_arr = np.array(faces)
        small, large = t[faces_arr <= 8], t[faces_arr >= 10]
        rows.append(
            {
                "robot": name,
                "relaxation": variant,
                "scenarios": n,
                "min ms": f"{s['min']:.1f}",
                "max ms": f"{s['max']:.1f}",
                "avg ms": f"{s['avg']:.1f}",
                "median ms": f"{s['median']:.1f}",
                "p99 ms": f"{s['p99']:.1f}",
                "relaxation median ms": f"{np.nanmedian(r):.1f}",
                "rest median ms": f"{np.nanmedian(t - r):.1f}",
                "median ms, 6-8 / 10-12 faces": f"{_median(small)} / {_median(large)}",
                "faces kept in the relaxation (median)": f"{np.median(kept):.0f} of {np.median(faces_arr):.0f}",
                "optimal (certified by the bound)": f"{100 * statuses.get('optimal', 0) / n:.1f} %",
                "fallback": f"{100 * statuses.get('fallback', 0) / n:.1f} %",
                "stopped": f"{100 * statuses.get('stopped', 0) / n:.1f} %",
                "largest gap to bound": f"{max(gaps):.2e}" if gaps else "-",
                "containment violations": violations,
            }
        )
    return rows


def run_planar(n: int, seed: int) -> list[dict]:
    cfg = ControllerConfig.spatial(Q_p=np.diag([5.0, 2.0, 1.0]), motion="planar")
    rows = []
    for name in ("rectangle", "ellipse"):
        robot2 = named_shapes()[name]
        robot = extrude(robot2, 0.2)
        ctl = SafeTwistController(robot, cfg)
        times = []
        for case in scenarios(robot2, n, seed):
            ref, region = Pose3D.from_pose2d(case.reference), extrude_region(case.region, 0.05, 0.2)
            t0 = time.perf_counter()
            ctl.solve(ref, region)
            times.append(time.perf_counter() - t0)
        s = stats(1e3 * np.array(times))
        rows.append(
            {
                "robot": f"{name} extruded ({type(robot).__name__}), planar motion",
                "scenarios": n,
                "min ms": f"{s['min']:.2f}",
                "max ms": f"{s['max']:.2f}",
                "avg ms": f"{s['avg']:.2f}",
                "median ms": f"{s['median']:.2f}",
            }
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", type=int, default=200, help="scenarios per robot (>= 1)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--planar", action="store_true", help="also time planar motion of extruded robots")
    parser.add_argument("--output-dir", type=Path, default=Path("results"))
    args = parser.parse_args(argv)
    if args.scenarios < 1:
        parser.error("--scenarios must be at least 1")
    rows = run_spatial(args.scenarios, args.seed)
    text = (
        "# 3D solver benchmark\n\n"
        f"`python scripts/bench_solver_3d.py --scenarios {args.scenarios}"
        f"{' --planar' if args.planar else ''}`: random free polyhedra of 6-12 faces containing the "
        "robot (30 % with millimetre clearances), references within 1 m and 1 rad; dt = 0.1 s, "
        "omega_max = 1 rad/s, v_max = 0.5 m/s, Q_p = diag(5, 2, 1), Q_R = 0.1 I_9. Programs are "
        "compiled once per face count before timing.\n\n"
        f"Machine: {machine()}\n\n{markdown_table(rows)}\n"
    )
    if args.planar:
        text += "\n" + markdown_table(run_planar(args.scenarios, args.seed)) + "\n"
    args.output_dir.mkdir(parents=True, exist_ok=True)
    write_csv(args.output_dir / "bench_solver_3d.csv", rows)
    publish(args.output_dir, "bench_solver_3d.md", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
