"""3D solver benchmark: Table I (solve time min / max / avg ms) for a box and an ellipsoid robot in
random free polyhedra of 6-12 faces, with the time split and how often optimality is certified.

Per scenario (``sos_safety.scenarios.scenarios_3d``: references within 1 m and 1 rad of the
robot, 30 % of the regions with a few millimetres of clearance on some faces):

* ``SafeTwistController(robot, ControllerConfig.spatial(...)).solve``: the six-variable moment
  relaxation, candidate axes, polish and the independent check, timed end to end;
* its parts: the relaxation (numbers into the compiled program, Clarabel, reading the
  moments back; ``extras["relaxation_time"]``) and the rest (candidate axes, polish, checks);
* faces no command can reach are dropped from the relaxation first, and for the box the vertex
  certificates implied by another vertex's or beyond reach (exact; ``SpatialSolver.screen_faces``,
  ``screen_vertices``); the table says how many faces were kept;
* the relaxation paths side by side, interleaved scenario by scenario: ``staged`` (the default:
  the unlocalized relaxation first, the localized one only when no candidate meets the first
  bound; ``SpatialSolver.staged``), the localized relaxation alone, the same with Clarabel's
  iterative refinement on, every vertex certified and the polish on differenced gradients (the
  previous default), and the unlocalized relaxation alone
  (``localize_branches=False``); "optimal" always means the cost is within ``1e-6 + 1e-5 |J|``
  of the dual bound of ``SpatialMomentProgram.dual_bound``;
* the independent containment check of the returned pose (``sos_safety.certify``);
* with ``--planar``, the same robots with motion restricted to the plane (``motion="planar"``,
  the exact enumeration) in extruded planar regions, for comparison.

Usage: python scripts/bench_solver_3d.py [--scenarios 200] [--seed 0] [--output-dir results]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from sos_safety import ControllerConfig, Pose3D, SafeTwistController, certify
from sos_safety.scenarios import extrude, extrude_region, named_shapes, named_shapes_3d, scenarios, scenarios_3d
from sos_safety.spatial import KKT_SETTINGS, RELAXATION_SETTINGS

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_solver import machine, stats  # noqa: E402
from report_utils import markdown_table, publish, write_csv  # noqa: E402

CONFIG = ControllerConfig.spatial(dt=0.1, omega_max=1.0, v_max=0.5, Q_p=np.diag([5.0, 2.0, 1.0]), Q_R=0.1 * np.eye(9))


def _median(ms: np.ndarray) -> str:
    return f"{np.median(ms):.1f}" if ms.size else "-"


def variants() -> dict[str, tuple]:
    """``name: (config, SpatialSolver attributes)`` of the paths compared."""
    new = {"relaxation_settings": RELAXATION_SETTINGS}
    return {
        "staged (default)": (CONFIG, {**new, "staged": True}),
        "localized alone": (CONFIG, {**new, "staged": False}),
        "localized alone, all vertices, iterative refinement, differenced polish (old default)": (
            CONFIG,
            {
                "staged": False,
                "screen_vertex_certificates": False,
                "relaxation_settings": KKT_SETTINGS,
                "analytic_polish": False,
            },
        ),
        "unlocalized": (replace(CONFIG, localize_branches=False), new),
    }


def run_spatial(n: int, seed: int) -> list[dict]:
    """Every variant on the same scenarios, interleaved scenario by scenario (the variant order
    rotates) so that machine load falls on all of them alike."""
    rows = []
    for name, robot in named_shapes_3d().items():
        ctls = {}
        for variant, (config, attributes) in variants().items():
            ctl = SafeTwistController(robot, config)
            for key, value in attributes.items():
                assert hasattr(ctl.spatial, key), key
                setattr(ctl.spatial, key, dict(value) if isinstance(value, dict) else value)
            ctls[variant] = ctl
        rec = {
            v: {"total": [], "relax": [], "kept": [], "faces": [], "status": [], "gap": [], "stages": [], "viol": 0}
            for v in ctls
        }
        order = list(ctls)
        for i, case in enumerate(tqdm(scenarios_3d(robot, n, seed), desc=name, file=sys.stderr, leave=False)):
            for variant in order[i % len(order) :] + order[: i % len(order)]:
                r = rec[variant]
                ctls[variant].spatial.prepare(case.region)  # compile its programs, untimed
                t0 = time.perf_counter()
                sol = ctls[variant].solve(case.reference, case.region)
                r["total"].append(time.perf_counter() - t0)
                r["relax"].append(sol.extras.get("relaxation_time", np.nan))
                r["faces"].append(case.region.n_faces)
                r["kept"].append(sol.extras.get("relaxation_faces", case.region.n_faces))
                r["status"].append(sol.status)
                r["stages"].append(sol.extras.get("relaxation_stages", 1))
                r["viol"] += not certify(robot, case.region, sol.pose).contained
                if "gap" in sol.extras:
                    r["gap"].append(sol.extras["gap"])
        for variant, r in rec.items():
            t, rl = 1e3 * np.array(r["total"]), 1e3 * np.array(r["relax"])
            s = stats(t)
            faces_arr = np.array(r["faces"])
            small, large = t[faces_arr <= 8], t[faces_arr >= 10]
            status = r["status"]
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
                    "relaxation median ms": f"{np.nanmedian(rl):.1f}",
                    "rest median ms": f"{np.nanmedian(t - rl):.1f}",
                    "median ms, 6-8 / 10-12 faces": f"{_median(small)} / {_median(large)}",
                    "faces kept in the relaxation (median)": f"{np.median(r['kept']):.0f} of {np.median(faces_arr):.0f}",  # noqa: E501
                    "second relaxation run": f"{100 * r['stages'].count(2) / n:.1f} %",
                    "optimal (certified by the bound)": f"{100 * status.count('optimal') / n:.1f} %",
                    "fallback": f"{100 * status.count('fallback') / n:.1f} %",
                    "stopped": f"{100 * status.count('stopped') / n:.1f} %",
                    "largest gap to bound": f"{max(r['gap']):.2e}" if r["gap"] else "-",
                    "containment violations": r["viol"],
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
        "compiled (once per face and kept-vertex count) before timing; the variants run interleaved "
        "on each scenario.\n\n"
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
