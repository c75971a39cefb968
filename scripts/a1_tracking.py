"""Twist tracking of the PyBullet Unitree A1 trot controller over a scripted command sequence.

    python scripts/a1_tracking.py [--duration 60] [--settle 0.5] [--stand-duration 10]
                                  [--output-dir results/a1_tracking]

Runs headless: stand-up, then the scripted sequence (forward 0.2-0.5 m/s, lateral +-0.2 m/s, yaw
+-0.8 rad/s, combinations and stops; :data:`envs.a1.evaluation.DEFAULT_SEQUENCE`, stretched to
``--duration``), and a separate stand-still check. Writes ``report.md``, ``timeseries.csv`` and
``tracking.png`` under the output directory and prints a summary.

Measured velocity: the simulator's base velocity (world frame) rotated by ``-yaw`` into the heading
frame, instantaneous; yaw rate: world-z angular rate. The first ``--settle`` seconds of every
segment are excluded from the error statistics.
"""

from __future__ import annotations

import argparse
import logging
import platform
import sys
import time
from pathlib import Path

from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_utils import markdown_table, write_csv  # noqa: E402

from envs.a1.evaluation import FALL_ANGLE, FALL_HEIGHT, run_sequence, scaled_sequence, stand_still  # noqa: E402

TARGETS = {"rms_lin": 0.08, "rms_yaw": 0.15, "drift_xy": 0.05, "drift_yaw": 0.05}


def plot(data: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(12, 8), sharex=True)
    names = ("vx [m/s] (heading frame)", "vy [m/s] (heading frame)", "wz [rad/s]")
    for k, ax in enumerate(axes):
        ax.plot(data["t"], data["meas"][:, k], lw=0.6, color="tab:blue", label="measured")
        ax.plot(data["t"], data["cmd"][:, k], lw=1.5, color="tab:red", label="commanded")
        ax.set_ylabel(names[k])
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("time after stand-up [s]")
    fig.suptitle("Unitree A1 trot: commanded vs measured body twist")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=60.0, help="length of the command sequence, s")
    parser.add_argument("--settle", type=float, default=0.5, help="seconds excluded at each segment start")
    parser.add_argument("--stand-duration", type=float, default=10.0, help="stand-still check length, s")
    parser.add_argument("--output-dir", default="results/a1_tracking")
    args = parser.parse_args(argv)
    if args.duration <= 0 or args.stand_duration <= 0 or args.settle < 0:
        parser.error("--duration and --stand-duration must be > 0, --settle >= 0")
    logging.basicConfig(level=logging.WARNING)
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)

    segments = scaled_sequence(args.duration)
    stand_up = 1.5
    total_steps = round((stand_up + args.duration) * 500)
    wall0 = time.perf_counter()
    with tqdm(total=total_steps, desc="tracking", unit="step", mininterval=1.0) as bar:
        data = run_sequence(segments, settle=args.settle, stand_up=stand_up, progress=bar.update)
    wall_tracking = time.perf_counter() - wall0
    wall0 = time.perf_counter()
    still = stand_still(args.stand_duration)
    wall_still = time.perf_counter() - wall0

    rows = [
        {
            "t": f"{t:.3f}",
            "segment": int(s),
            "cmd_vx": c[0],
            "cmd_vy": c[1],
            "cmd_wz": c[2],
            "vx": f"{m[0]:.5f}",
            "vy": f"{m[1]:.5f}",
            "wz": f"{m[2]:.5f}",
            "x": f"{p[0]:.5f}",
            "y": f"{p[1]:.5f}",
            "z": f"{p[2]:.5f}",
            "roll": f"{r[0]:.5f}",
            "pitch": f"{r[1]:.5f}",
            "yaw": f"{r[2]:.5f}",
            "settled": int(ok),
        }
        for t, s, c, m, p, r, ok in zip(
            data["t"],
            data["segment"],
            data["cmd"],
            data["meas"],
            data["pos"],
            data["rpy"],
            data["settled"],
            strict=True,
        )
    ]
    write_csv(out / "timeseries.csv", rows)
    plot(data, out / "tracking.png")

    def verdict(ok: bool) -> str:
        return "pass" if ok else "FAIL"

    overall = [
        {
            "metric": "RMS body linear velocity error (vx, vy)",
            "value": f"{data['rms_lin']:.3f} m/s",
            "target": f"<= {TARGETS['rms_lin']}",
            "": verdict(data["rms_lin"] <= TARGETS["rms_lin"]),
        },
        {
            "metric": "RMS yaw-rate error",
            "value": f"{data['rms_yaw']:.3f} rad/s",
            "target": f"<= {TARGETS['rms_yaw']}",
            "": verdict(data["rms_yaw"] <= TARGETS["rms_yaw"]),
        },
        {"metric": "falls", "value": str(data["falls"]), "target": "0", "": verdict(data["falls"] == 0)},
        {
            "metric": "min trunk height",
            "value": f"{data['min_height']:.3f} m",
            "target": f">= {FALL_HEIGHT}",
            "": verdict(data["min_height"] >= FALL_HEIGHT),
        },
        {
            "metric": "max abs(roll)",
            "value": f"{data['max_roll']:.3f} rad",
            "target": f"<= {FALL_ANGLE}",
            "": verdict(data["max_roll"] <= FALL_ANGLE),
        },
        {
            "metric": "max abs(pitch)",
            "value": f"{data['max_pitch']:.3f} rad",
            "target": f"<= {FALL_ANGLE}",
            "": verdict(data["max_pitch"] <= FALL_ANGLE),
        },
        {
            "metric": f"stand-still {args.stand_duration:g} s: xy drift (final / max)",
            "value": f"{still['drift_xy'] * 100:.2f} / {still['max_drift_xy'] * 100:.2f} cm",
            "target": "<= 5 cm",
            "": verdict(still["max_drift_xy"] <= TARGETS["drift_xy"]),
        },
        {
            "metric": f"stand-still {args.stand_duration:g} s: yaw drift (final / max)",
            "value": f"{still['drift_yaw']:.4f} / {still['max_drift_yaw']:.4f} rad",
            "target": "<= 0.05 rad",
            "": verdict(still["max_drift_yaw"] <= TARGETS["drift_yaw"]),
        },
    ]
    rtf = data["sim_time"] / wall_tracking if wall_tracking > 0 else float("nan")
    text = "\n\n".join(
        [
            "# Unitree A1 trot: twist tracking",
            f"PyBullet {platform.python_implementation()} {platform.python_version()}, physics 500 Hz, "
            f"sequence {args.duration:g} s after a {stand_up:g} s stand-up, settling {args.settle:g} s per segment. "
            "Measured linear velocity: simulator base velocity rotated into the heading (yaw) frame, "
            "instantaneous; yaw rate: world-z angular velocity. Errors are vector errors of (vx, vy).",
            "## Overall",
            markdown_table(overall),
            "## Per segment (settled samples)",
            markdown_table(data["rows"]) if data["rows"] else "(no settled samples)",
            "## Stand-still check",
            f"x drift {still['drift_x'] * 100:+.2f} cm, y drift {still['drift_y'] * 100:+.2f} cm, "
            f"yaw drift {still['drift_yaw']:.4f} rad, trunk height {still['height']:.3f} m, falls {still['falls']}.",
            "## Run",
            f"Tracking run: {data['sim_time']:.1f} s simulated in {wall_tracking:.1f} s wall "
            f"(x{rtf:.2f} real time, including logging); stand-still run {wall_still:.1f} s wall. "
            f"Machine: {platform.machine()}, {platform.processor() or platform.platform()}.",
            "Files: `timeseries.csv` (time series), `tracking.png` (commanded vs measured vx, vy, wz).",
        ]
    )
    (out / "report.md").write_text(text + "\n")
    print(
        f"RMS lin {data['rms_lin']:.3f} m/s, RMS yaw {data['rms_yaw']:.3f} rad/s, falls {data['falls']}, "
        f"min height {data['min_height']:.3f} m, max |roll| {data['max_roll']:.3f}, "
        f"max |pitch| {data['max_pitch']:.3f} rad; "
        f"stand-still drift {still['max_drift_xy'] * 100:.2f} cm / {still['max_drift_yaw']:.4f} rad"
    )
    print(f"report: {out / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
