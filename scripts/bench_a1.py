"""Real-time factor of the PyBullet A1 with the trot controller (simulated s per wall s).

    python scripts/bench_a1.py [--seconds 10] [--repeats 3]

Times, after the stand-up, three loops of ``--seconds`` simulated seconds each at 500 Hz:
physics only (zero torques), physics + controller standing, physics + controller trotting
(0.3 m/s forward, 0.5 rad/s). Reports the best of ``--repeats`` (shared machines are noisy).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import pybullet as p

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_utils import markdown_table, publish  # noqa: E402

from envs.a1 import A1Simulation  # noqa: E402


def _time_loop(sim: A1Simulation, steps: int, controller: bool) -> float:
    t0 = time.perf_counter()
    if controller:
        for _ in range(steps):
            sim.step()
    else:
        zeros = np.zeros(12)
        for _ in range(steps):
            sim.robot.apply_torques(zeros)
            p.stepSimulation(physicsClientId=sim.client)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per timed loop")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default="results", help="report folder (writes bench_a1.md)")
    args = parser.parse_args(argv)
    if args.seconds <= 0 or args.repeats < 1:
        parser.error("--seconds must be > 0 and --repeats >= 1")
    rows = []
    cases = [
        ("physics only (zero torques)", None),
        ("physics + controller, standing", (0.0, 0.0, 0.0)),
        ("physics + controller, trotting 0.3 m/s, 0.5 rad/s", (0.3, 0.0, 0.5)),
    ]
    for label, command in cases:
        best = np.inf
        for _ in range(args.repeats):
            with A1Simulation() as sim:
                sim.reset()
                for _ in range(750):
                    sim.step()
                if command is not None:
                    sim.controller.set_command(*command)
                    for _ in range(250):
                        sim.step()
                steps = round(args.seconds / sim.time_step)
                best = min(best, _time_loop(sim, steps, command is not None))
        rows.append(
            {
                "loop": label,
                "sim s": f"{args.seconds:g}",
                "wall s (best)": f"{best:.2f}",
                "real-time factor": f"{args.seconds / best:.2f}",
                "us / step": f"{best / steps * 1e6:.0f}",
            }
        )
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    machine = (
        f"Machine: {platform.machine()} {platform.processor() or ''}, {os.cpu_count()} CPUs, "
        f"load average {load:.2f}, Python {platform.python_version()}, physics 500 Hz"
    )
    command = "python scripts/bench_a1.py " + " ".join(argv if argv is not None else sys.argv[1:])
    text = "\n".join(
        [
            "# A1 real-time factor",
            "",
            f"`{command.strip()}`, {time.strftime('%Y-%m-%d')}. {machine}.",
            "",
            f"Best of {args.repeats} per loop, after the stand-up.",
            "",
            markdown_table(rows),
            "",
        ]
    )
    publish(args.out, "bench_a1.md", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
