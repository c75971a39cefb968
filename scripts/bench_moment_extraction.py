"""Moment-path extraction benchmark: does ``method="moment"`` stand on its own?

For each robot shape and for ``localize_branches`` True and False, over random scenarios (the
distribution of :mod:`sos_safety.scenarios`, as in ``scripts/bench_solver.py``), each scenario is
solved by ``method="moment"`` and by ``method="branch"`` (the exact fast path), and the table
reports:

* how often flat truncation holds: per branch carrying mass for the localized relaxation (the
  localized moment matrix ``L_y(ell_b [u] [u]^T) / L_y(ell_b)``), of the global moment matrix
  otherwise; and how often the command came from a rank-one (point-mass) extraction;
* how often the command is certified optimal (its cost meets the relaxation bound within
  ``optimality_tolerance``), the largest optimality gap ``J - bound`` among those (must be at
  most the tolerance) and overall;
* ``max |J_moment - J_branch|`` over the solves reported optimal, and how often the moment
  command costs more than the branch path's by more than the tolerance.

Usage: python scripts/bench_moment_extraction.py [--scenarios 500] [--seed 0]
       [--out docs/results/moment_extraction.md]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from sos_safety import ControllerConfig, SafeTwistController
from sos_safety.controller import OPTIMALITY_TOL_ABS, OPTIMALITY_TOL_REL, optimality_tolerance
from sos_safety.moment_relaxation import BRANCH_MASS_TOL
from sos_safety.scenarios import named_shapes, scenarios

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_solver import machine  # noqa: E402

SHAPES = ("triangle", "diamond", "hexagon", "rectangle", "ellipse")
#: Branches heavier than this carry a real share of the measure (the others are interior-point
#: residue of order 1e-6, whose normalized moments are mostly noise).
HEAVY = 1e-3


@dataclass
class Tally:
    """What one (shape, localize) setting accumulates over its scenarios."""

    shape: str
    localize: bool
    n: int = 0
    flat: list[bool] = field(default_factory=list)  # per branch with mass, or global
    flat_heavy: list[bool] = field(default_factory=list)  # branches with mass > HEAVY only
    rank_one: int = 0  # commands from a rank-one extraction (point mass)
    statuses: dict[str, int] = field(default_factory=dict)
    gap_optimal: list[float] = field(default_factory=list)
    gap_ratio_optimal: list[float] = field(default_factory=list)  # gap / tolerance
    gap_all: list[float] = field(default_factory=list)
    diff_optimal: list[float] = field(default_factory=list)  # |J_moment - J_branch|
    worse: int = 0  # J_moment - J_branch > tolerance
    times: list[float] = field(default_factory=list)

    def add(self, a, b) -> None:
        """``a`` from method="branch", ``b`` from method="moment"."""
        self.n += 1
        self.statuses[b.status] = self.statuses.get(b.status, 0) + 1
        self.times.append(b.solve_time)
        x = b.extras
        if "relaxation_bound" not in x or not math.isfinite(x["relaxation_bound"]):
            return
        flat = x.get("flat")
        if isinstance(flat, dict):
            self.flat.extend(flat.values())
            self.flat_heavy.extend(f for w, f in flat.items() if x["branches"][w]["mass"] > HEAVY)
        elif flat is not None:
            self.flat.append(bool(flat))
        self.rank_one += x.get("extraction") in ("localized_atom", "global_atom")
        if "optimality_gap" not in x:
            return
        gap, tol = x["optimality_gap"], optimality_tolerance(x["relaxation_bound"])
        self.gap_all.append(gap)
        if b.status == "optimal":
            self.gap_optimal.append(gap)
            self.gap_ratio_optimal.append(gap / tol)
            self.diff_optimal.append(abs(b.cost - a.cost))
        self.worse += b.cost - a.cost > tol

    def row(self) -> dict[str, str]:
        def pct(k: float, n: int) -> str:
            return f"{100.0 * k / n:.1f} %" if n else "-"

        def mx(v: list[float]) -> str:
            return f"{max(v):.2e}" if v else "-"

        return {
            "robot": self.shape,
            "localize": str(self.localize),
            "flat truncation": f"{pct(sum(self.flat), len(self.flat))} of {len(self.flat)}",
            f"flat, mass > {HEAVY:g}": (
                f"{pct(sum(self.flat_heavy), len(self.flat_heavy))} of {len(self.flat_heavy)}" if self.localize else "-"
            ),
            "rank-one extraction": pct(self.rank_one, self.n),
            "optimal": pct(self.statuses.get("optimal", 0), self.n),
            "fallback": pct(self.statuses.get("fallback", 0), self.n),
            "stopped": str(self.statuses.get("stopped", 0)),
            "max gap (optimal)": mx(self.gap_optimal),
            "max gap / tol (optimal)": f"{max(self.gap_ratio_optimal):.3f}" if self.gap_ratio_optimal else "-",
            "max gap (all)": mx(self.gap_all),
            "max abs(J_m - J_b) (optimal)": mx(self.diff_optimal),
            "worse than branch by > tol": f"{self.worse} ({pct(self.worse, self.n)})",
            "moment median ms": f"{1e3 * float(np.median(self.times)):.1f}",
        }


def run(n: int, seed: int) -> list[Tally]:
    tallies = []
    bar = tqdm(total=2 * len(SHAPES) * n, desc="moment extraction", file=sys.stderr, unit="solve")
    for name in SHAPES:
        robot = named_shapes()[name]
        cases = scenarios(robot, n, seed)
        branch = SafeTwistController(robot, ControllerConfig(method="branch"))
        for localize in (True, False):
            moment = SafeTwistController(robot, ControllerConfig(method="moment", localize_branches=localize))
            tally = Tally(name, localize)
            for case in cases:
                tally.add(branch.solve(case.reference, case.region), moment.solve(case.reference, case.region))
                bar.update()
            tallies.append(tally)
    bar.close()
    return tallies


def markdown(tallies: list[Tally], n: int, command: str) -> str:
    rows = [t.row() for t in tallies]
    cols = list(rows[0])
    table = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    table += ["| " + " | ".join(r[c] for c in cols) + " |" for r in rows]
    return "\n".join(
        [
            "# Moment-path extraction",
            "",
            f"`{command}`: {n} random scenarios per shape (`sos_safety.scenarios`: convex free polygons "
            "of 3-16 faces containing the robot, 30 % of them with a few millimetres of clearance on "
            "some faces; references within 1.5 m and +-1 rad), default `ControllerConfig` "
            "(dt = 0.1 s, omega_max = 1 rad/s, v_max = 0.5 m/s, Q_p = diag(5, 2), Q_R = 0.1 I, "
            'relaxation order l_0 = 2 modulo w^3 = w), each scenario solved by `method="moment"` '
            'and by `method="branch"` (the exact fast path).',
            "",
            f"Machine: {platform.platform()}, {os.cpu_count()} CPUs; {machine()}.",
            "",
            *table,
            "",
            "* flat truncation: `localize=True`, share of the branches with mass "
            f"`L_y(ell_b) > {BRANCH_MASS_TOL:g}` (count after `of`) whose localized moment matrix "
            "`L_y(ell_b [u]_1 [u]_1^T) / L_y(ell_b)` has the rank of its order-0 block (one); "
            "`localize=False`, share of solves with `rank M_2 = rank M_1` (of any rank). "
            f"`flat, mass > {HEAVY:g}`: the same over the branches that carry a real share of "
            "the measure (the rest hold interior-point residue, ~1e-6, and give no winning command).",
            "* rank-one extraction: the command is a point-mass atom (`localized_atom`, or "
            "`global_atom` when `M_2` and `M_1` have rank one); otherwise a branch's conditional "
            "mean or the paper's normalize-and-scale fallback.",
            f"* optimal: `J(u) - bound <= tol = {OPTIMALITY_TOL_ABS:g} + {OPTIMALITY_TOL_REL:g} |bound|` "
            "(`sos_safety.controller.optimality_tolerance`), the gap being `J(u) - bound` with "
            "`bound` the relaxation's value (min of Clarabel's primal and dual objectives); "
            "negative gaps are the bound's own solver error.",
            "* worse than branch: `J_moment - J_branch > tol`, over all solves (the branch path is "
            "the exact optimum of the same certified problem).",
            "",
        ]
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", type=int, default=500, help="scenarios per shape (>= 1)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("docs/results/moment_extraction.md"))
    args = parser.parse_args(argv)
    if args.scenarios < 1:
        parser.error("--scenarios must be at least 1")
    given = sys.argv[1:] if argv is None else argv
    command = " ".join(["python scripts/bench_moment_extraction.py", *given])
    text = markdown(run(args.scenarios, args.seed), args.scenarios, command)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)
    print(f"report written to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
