"""Solver benchmark: the paper's Table I (min / max / avg ms) per robot shape, ours beside the
naive baseline, measured side by side in one run.

* ``default``: ``SafeTwistController`` with ``method="auto"`` (the exact screw-branch path);
* ``moment``: the moment relaxation, compiled once per face count (``method="moment"``);
* ``naive``: the paper's formulation as written, a full-degree order-3 moment relaxation in
  ``(w, v_x, v_y)`` (20x20 moment matrix, screw equality as localizing equalities, certificates
  on the average measure), rebuilt from scratch and handed to Clarabel at every call.

The three are timed in alternating blocks (``--block`` scenarios by the default path, the same
ones by the moment path, then by the naive baseline, then the next block), so that machine noise
hits them alike and the fast path is not timed only on caches that an SDP solve just evicted.
``--batch`` adds the batched solve (:meth:`SafeTwistController.solve_batch`) beside single solves.

Usage: python scripts/bench_solver.py [--scenarios 200] [--seed 0] [--block 5] [--batch 64]
[--output results/bench_solver.md]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import clarabel
import numpy as np
from tqdm import tqdm

from sos_safety import ControllerConfig, SafeTwistController
from sos_safety.moment_relaxation import MomentProgram
from sos_safety.scenarios import named_shapes, scenarios

PAPER_TABLE_I = {  # ms: min, max, avg (L-turn, the paper's laptop)
    "triangle": (8.71, 42.66, 15.36),
    "diamond": (10.35, 32.08, 16.14),
    "hexagon": (10.29, 63.27, 16.51),
    "ellipse": (10.93, 73.13, 22.53),
}


def naive_solve(robot, config, scenario) -> float:
    """Build and solve the paper's relaxation from nothing; returns its optimal value."""
    program = MomentProgram(robot, config, scenario.region.n_faces, order=3, reduce_radical=False, localize=False)
    return program.solve(scenario.reference, scenario.region).bound


def machine() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (
        f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"numpy {np.__version__}, clarabel {clarabel.__version__}"
    )


def stats(ms: np.ndarray) -> dict[str, float]:
    return {
        "min": ms.min(),
        "max": ms.max(),
        "avg": ms.mean(),
        "median": float(np.median(ms)),
        "p99": float(np.percentile(ms, 99)),
    }


def run(n: int, seed: int, block: int = 5) -> tuple[list[dict], str]:
    rows = []
    config = ControllerConfig()
    for name, robot in named_shapes().items():
        cases = scenarios(robot, n, seed)
        default = SafeTwistController(robot, config)
        moment = SafeTwistController(robot, ControllerConfig(method="moment"))
        for case in cases[:5]:  # warm caches (compiled programs), not timed
            default.solve(case.reference, case.region)
            moment.solve(case.reference, case.region)
        t_def, t_mom, t_naive, gap_naive, agree_mom, tight = [], [], [], [], [], []
        # Alternating blocks: `block` scenarios by the default path, the same by the moment
        # path, the same by the naive baseline, then the next block; each call is timed around
        # the call itself, so that both sides pay the same overheads and see the same caches.
        bar = tqdm(total=len(cases), desc=f"{name:9s}", file=sys.stderr, leave=False)
        for start in range(0, len(cases), block):
            chunk = cases[start : start + block]
            sols = []
            for case in chunk:
                t0 = time.perf_counter()
                sols.append(default.solve(case.reference, case.region))
                t_def.append(time.perf_counter() - t0)
            moms = []
            for case in chunk:
                t0 = time.perf_counter()
                moms.append(moment.solve(case.reference, case.region))
                t_mom.append(time.perf_counter() - t0)
            bounds = []
            for case in chunk:
                t0 = time.perf_counter()
                bounds.append(naive_solve(robot, config, case))
                t_naive.append(time.perf_counter() - t0)
            for a, b, bound in zip(sols, moms, bounds, strict=True):
                tol = 1e-6 + 1e-4 * abs(a.cost)
                agree_mom.append(abs(b.cost - a.cost) <= tol)
                gap_naive.append(a.cost - bound)
                tight.append(abs(a.cost - bound) <= tol)
            bar.update(len(chunk))
        bar.close()
        d, m, nv = (stats(1e3 * np.array(t)) for t in (t_def, t_mom, t_naive))
        gap = np.array(gap_naive)
        # Where in its block each default solve ran: the first one follows an SDP solve.
        us = 1e6 * np.array(t_def)
        position = np.arange(len(us)) % block
        first = float(np.median(us[position == 0]))
        rest = float(np.median(us[position > 0])) if block > 1 else float("nan")
        # The control loop's view: the same scenarios solved back to back, nothing in between.
        t_loop = []
        for k in range(LOOP_PASSES + 1):  # the first pass, after the SDP blocks, warms the caches
            for case in cases:
                t0 = time.perf_counter()
                default.solve(case.reference, case.region)
                if k:
                    t_loop.append(time.perf_counter() - t0)
        loop = stats(1e6 * np.array(t_loop))  # us
        # each scenario's fastest pass: the solver's own tail, without the machine's jitter
        fastest = np.array(t_loop).reshape(LOOP_PASSES, len(cases)).min(axis=0)
        loop["own_tail"] = float(np.percentile(fastest, 99) / np.median(fastest))
        # A trivial call (a 2x2 product) timed first after an SDP solve and warm: the cost of
        # evicted caches that the first solve of each block pays, whatever code it runs.
        probe_cold, probe_warm = _cache_probe(robot, config, cases)
        rows.append(
            {
                "shape": name,
                "default": d,
                "moment": m,
                "naive": nv,
                "speedup": nv["median"] / d["median"],
                "moment_agree": float(np.mean(agree_mom)),
                "naive_tight": float(np.mean(tight)),
                "naive_gap_max": float(gap.max()),
                "first_in_block_us": first,
                "rest_of_block_us": rest,
                "loop_us": loop,
                "probe_cold_us": 1e6 * probe_cold,
                "probe_warm_us": 1e6 * probe_warm,
            }
        )
    return rows, machine()


#: timed back-to-back passes over the scenarios (after one untimed) for the control loop's view
LOOP_PASSES = 5


def _cache_probe(robot, config, cases, blocks: int = 12, block: int = 5) -> tuple[float, float]:
    """Median time of a 2x2 matrix product right after a block of naive SDP solves, and warm."""
    M = np.eye(2)
    cold, warm = [], []
    for start in range(0, min(len(cases), blocks * block), block):
        for case in cases[start : start + block]:
            naive_solve(robot, config, case)
        t0 = time.perf_counter()
        M @ M
        cold.append(time.perf_counter() - t0)
        for _ in range(5):
            t0 = time.perf_counter()
            M @ M
            warm.append(time.perf_counter() - t0)
    return float(np.median(cold)), float(np.median(warm))


#: Acceptance goals of the default path: median speed-up over the naive baseline per shape, and
#: the largest p99 / median.
SPEEDUP_GOAL = {"ellipse": 100.0}
SPEEDUP_GOAL_DEFAULT = 150.0
TAIL_GOAL = 3.0


#: Acceptance goal of the batched solve: per-scenario time at most this fraction of a single solve.
BATCH_GOAL = 0.1


def run_batch(n: int, seed: int, size: int, repeats: int = 15) -> list[dict]:
    """Per-scenario time of ``solve_batch`` (Solution objects) and of ``solve_batch_arrays``
    (arrays in and out, the regions stacked inside the timing by ``stack_regions``) on ``size``
    scenarios beside ``size`` single solves of the same scenarios, alternating (batch, arrays,
    singles, batch, ...) ``repeats`` times per group of ``size`` scenarios."""
    rows = []
    config = ControllerConfig()
    for name, robot in named_shapes().items():
        cases = scenarios(robot, max(n, size), seed + 1)
        ctrl = SafeTwistController(robot, config)
        t_batch, t_arrays, t_single, worst = [], [], [], 0.0
        groups = [cases[i : i + size] for i in range(0, len(cases) - size + 1, size)]
        for group in groups:
            refs = [c.reference for c in group]
            regions = [c.region for c in group]
            rows_ref = np.array([r.as_array() for r in refs])
            ctrl.solve_batch(refs, regions)  # warm (not timed)
            ctrl.solve_batch_arrays(rows_ref, *ctrl.stack_regions(regions))
            for _ in range(repeats):
                t0 = time.perf_counter()
                batch = ctrl.solve_batch(refs, regions)
                t_batch.append((time.perf_counter() - t0) / size)
                t0 = time.perf_counter()
                arrays = ctrl.solve_batch_arrays(rows_ref, *ctrl.stack_regions(regions))
                t_arrays.append((time.perf_counter() - t0) / size)
                t0 = time.perf_counter()
                singles = [ctrl.solve(r, g) for r, g in zip(refs, regions, strict=True)]
                t_single.append((time.perf_counter() - t0) / size)
            for k, (a, b) in enumerate(zip(batch, singles, strict=True)):
                same = a.status == b.status == arrays.status[k] and a.certified == b.certified == arrays.certified[k]
                diff = max(
                    float(np.abs(a.twist - b.twist).max()),
                    abs(a.cost - b.cost),
                    float(np.abs(arrays.twist[k] - b.twist).max()),
                    abs(float(arrays.cost[k]) - b.cost),
                )
                worst = max(worst, diff) if same else np.inf
        b_us, a_us, s_us = (1e6 * float(np.median(t)) for t in (t_batch, t_arrays, t_single))
        rows.append(
            {
                "shape": name,
                "batch_us": b_us,
                "arrays_us": a_us,
                "single_us": s_us,
                "ratio": b_us / s_us,
                "arrays_ratio": a_us / s_us,
                "worst": worst,
            }
        )
    return rows


def batch_markdown(rows: list[dict], size: int) -> list[str]:
    out = [
        "",
        f"## Batched solve (N = {size}) beside single solves, one run",
        "",
        "Per-scenario wall time, median over alternating repeats (a batch of N with `solve_batch`, which "
        "returns a `Solution` per scenario; the same with `solve_batch_arrays`, arrays in and out, the regions "
        "stacked by `stack_regions` inside the timing; then the same N one by one); `max difference` is the "
        "largest |twist| or |cost| difference of either batch from the single solves (statuses and "
        "certification must match, else inf).",
        "",
        "| robot | solve_batch us / scenario | solve_batch_arrays us / scenario | single us / scenario "
        "| solve_batch / single | arrays / single | goal | max difference |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        met = "met" if r["arrays_ratio"] <= BATCH_GOAL and r["worst"] <= 1e-9 else "NOT met"
        out.append(
            f"| {r['shape']} | {r['batch_us']:.1f} | {r['arrays_us']:.1f} | {r['single_us']:.1f} | {r['ratio']:.3f} "
            f"| {r['arrays_ratio']:.3f} | arrays <= {BATCH_GOAL:g}: {met} | {r['worst']:.2g} |"
        )
    return out


def markdown(rows: list[dict], machine_line: str, n: int, block: int = 5) -> str:
    out = [
        "# Solver benchmark",
        "",
        f"`python scripts/bench_solver.py --scenarios {n}`: {n} random scenarios per shape "
        "(convex free polygons of 3-16 faces containing the robot, 30 % of them with a few "
        "millimetres of clearance on some faces; references within 1.5 m and +-1 rad), "
        "dt = 0.1 s, omega_max = 1 rad/s, v_max = 0.5 m/s, Q_p = diag(5, 2), Q_R = 0.1 I.",
        "",
        f"Machine: {machine_line}.",
        "",
        f"## Table I (solve time, ms): ours beside the naive baseline, one run, alternating blocks of {block}",
        "",
        "| robot | default min | max | avg | median | p99 | p99 / median | naive min | max | avg | median | p99 "
        "| speed-up (median) | goal | paper min / max / avg |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    tail_rows = []
    for r in rows:
        d, nv = r["default"], r["naive"]
        paper = PAPER_TABLE_I.get(r["shape"])
        paper_s = " / ".join(f"{x:.2f}" for x in paper) if paper else "-"
        goal = SPEEDUP_GOAL.get(r["shape"], SPEEDUP_GOAL_DEFAULT)
        tail = d["p99"] / d["median"]
        met = "met" if r["speedup"] >= goal and tail <= TAIL_GOAL else "NOT met"
        loop = r["loop_us"]
        loop_tail = loop["p99"] / loop["median"]
        tail_rows.append(
            f"| {r['shape']} | {tail:.2f} | {r['first_in_block_us']:.1f} | {r['rest_of_block_us']:.1f} "
            f"| {r['probe_cold_us']:.1f} / {r['probe_warm_us']:.2f} | {loop['median']:.1f} "
            f"| {loop['p99']:.1f} | {loop['max']:.1f} | {loop_tail:.2f} "
            f"| {'met' if loop_tail <= TAIL_GOAL else 'NOT met'} | {loop['own_tail']:.2f} |"
        )
        out.append(
            f"| {r['shape']} | {d['min']:.3f} | {d['max']:.3f} | {d['avg']:.3f} | {d['median']:.3f} "
            f"| {d['p99']:.3f} | {tail:.2f} | {nv['min']:.2f} | {nv['max']:.2f} | {nv['avg']:.2f} | "
            f"{nv['median']:.2f} | {nv['p99']:.2f} | {r['speedup']:.1f}x | >= {goal:.0f}x, p99/median <= "
            f"{TAIL_GOAL:.0f}: {met} | {paper_s} |"
        )
    out += [
        "",
        "## The tail: the first solve after an SDP, and the control loop's view",
        "",
        f"In the alternating blocks the first default solve of each block (1 in {block} of the samples) runs "
        "right after the naive SDP solves, on caches they evicted; a 2x2 numpy product timed the same way "
        "shows what that costs any code. `back to back`: the same scenarios solved one after the other "
        f"({LOOP_PASSES} passes after an untimed one, nothing in between), as in a control loop that runs "
        "the solver alone; its tail "
        "is the hardest scenarios' own cost (every face in reach of the step in all three branches) "
        "plus the machine's jitter; the last column, over each scenario's fastest pass, is the former alone.",
        "",
        "| robot | alternating p99 / median | first of block median us | rest of block median us "
        "| 2x2 product after SDP / warm us | back to back median us | p99 us | max us | p99 / median "
        f"| back to back p99 / median <= {TAIL_GOAL:.0f} | p99 / median of each scenario's fastest pass |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        *tail_rows,
    ]
    out += [
        "",
        "## The moment path (compiled once per face count) and exactness",
        "",
        "| robot | moment median ms | moment p99 ms | moment = default (1e-6 abs + 1e-4 rel) "
        "| naive relaxation tight | naive bound below optimum by up to |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        m = r["moment"]
        out.append(
            f"| {r['shape']} | {m['median']:.2f} | {m['p99']:.2f} | {100 * r['moment_agree']:.1f} % "
            f"| {100 * r['naive_tight']:.1f} % | {r['naive_gap_max']:.3g} |"
        )
    out += [
        "",
        "The naive relaxation certifies containment only for the average over the screw "
        "branches, so where the optimum would mix branches its bound drops below the true "
        "optimum and the paper's fallback takes over; the default and moment paths solve the "
        "certified problem exactly.",
        "",
    ]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", type=int, default=200, help="scenarios per shape (>= 1)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--block", type=int, default=5, help="scenarios per alternating block (>= 1)")
    parser.add_argument("--batch", type=int, default=0, help="also time solve_batch of this size (0: skip)")
    parser.add_argument("--only-batch", action="store_true", help="skip Table I (with --batch)")
    parser.add_argument("--output", type=Path, default=Path("results/bench_solver.md"))
    args = parser.parse_args(argv)
    if args.batch < 0:
        parser.error("--batch must be >= 0")
    if args.scenarios < 1:
        parser.error("--scenarios must be at least 1")
    if args.block < 1:
        parser.error("--block must be at least 1")
    if args.only_batch and not args.batch:
        parser.error("--only-batch needs --batch N")
    if args.only_batch:
        text = "\n".join(["# Solver benchmark", "", f"Machine: {machine()}."])
    else:
        rows, machine_line = run(args.scenarios, args.seed, args.block)
        text = markdown(rows, machine_line, args.scenarios, args.block)
    if args.batch:
        text += "\n".join(batch_markdown(run_batch(args.scenarios, args.seed, args.batch), args.batch)) + "\n"
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(text)
    print(text)
    print(f"report written to {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
