"""Scripted twist-tracking runs and their metrics (shared by ``scripts/a1_tracking.py`` and tests).

Measured velocities come straight from the simulator: PyBullet's base (trunk COM) velocity, WORLD
frame, rotated by ``-yaw`` into the **heading (yaw) frame** (``A1State.velocity_yaw``), the frame
the commands refer to; the yaw rate is the world-z angular velocity. Errors are instantaneous (no
filtering). Each segment's first ``settle`` seconds are excluded from its error statistics.

A **fall** is any instant with trunk COM height below 0.18 m or ``|roll|`` or ``|pitch|`` above 0.5 rad;
the run stops at the first fall.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .sim import A1Simulation

logger = logging.getLogger(__name__)

FALL_HEIGHT = 0.18  #: m, trunk COM height below which the robot counts as fallen
FALL_ANGLE = 0.5  #: rad, |roll| or |pitch| above which the robot counts as fallen


@dataclass(frozen=True)
class Segment:
    """A constant command held for ``duration`` seconds."""

    label: str
    duration: float
    vx: float
    vy: float
    wz: float


#: The 60 s acceptance sequence: forward 0.2-0.5 m/s, lateral +-0.2 m/s, yaw +-0.8 rad/s,
#: combinations and stops.
DEFAULT_SEQUENCE: tuple[Segment, ...] = (
    Segment("stand", 3.0, 0.0, 0.0, 0.0),
    Segment("forward 0.2", 5.0, 0.2, 0.0, 0.0),
    Segment("forward 0.5", 5.0, 0.5, 0.0, 0.0),
    Segment("forward 0.3", 4.0, 0.3, 0.0, 0.0),
    Segment("stop", 3.0, 0.0, 0.0, 0.0),
    Segment("left 0.2", 5.0, 0.0, 0.2, 0.0),
    Segment("right 0.2", 5.0, 0.0, -0.2, 0.0),
    Segment("turn left 0.8", 5.0, 0.0, 0.0, 0.8),
    Segment("turn right 0.8", 5.0, 0.0, 0.0, -0.8),
    Segment("arc 0.3 / +0.5", 5.0, 0.3, 0.0, 0.5),
    Segment("diagonal arc 0.3, 0.15 / -0.5", 5.0, 0.3, 0.15, -0.5),
    Segment("arc 0.4, -0.1 / +0.3", 5.0, 0.4, -0.1, 0.3),
    Segment("stop", 5.0, 0.0, 0.0, 0.0),
)


def scaled_sequence(duration: float, sequence: Sequence[Segment] = DEFAULT_SEQUENCE) -> list[Segment]:
    """``sequence`` with every segment stretched so that the total lasts ``duration`` seconds."""
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be finite and > 0, got {duration}")
    total = sum(s.duration for s in sequence)
    return [Segment(s.label, s.duration * duration / total, s.vx, s.vy, s.wz) for s in sequence]


def is_fallen(height: float, roll: float, pitch: float) -> bool:
    return height < FALL_HEIGHT or abs(roll) > FALL_ANGLE or abs(pitch) > FALL_ANGLE


def run_sequence(
    segments: Sequence[Segment],
    *,
    settle: float = 0.5,
    stand_up: float = 1.5,
    sim: A1Simulation | None = None,
    progress: Callable[[int], None] | None = None,
) -> dict:
    """Stand up for ``stand_up`` seconds, then play ``segments``. Returns a dict with the time series
    (``t``, ``segment``, ``cmd`` (T, 3), ``meas`` (T, 3) = heading-frame vx, vy and yaw rate,
    ``pos`` (T, 3), ``rpy`` (T, 3), ``settled`` (T,) bool), per-segment ``rows`` and the overall
    metrics ``rms_lin``, ``rms_yaw``, ``falls``, ``min_height``, ``max_roll``, ``max_pitch``,
    ``sim_time``. ``progress(n)`` is called with the number of physics steps done since last call."""
    own = sim is None
    sim = sim or A1Simulation()
    try:
        sim.reset()
        dt = sim.time_step
        for _ in range(round(stand_up / dt)):
            sim.step()
        if progress:
            progress(round(stand_up / dt))
        log: dict[str, list] = {k: [] for k in ("t", "segment", "cmd", "meas", "pos", "rpy", "settled")}
        falls = 0
        t = 0.0
        for k, seg in enumerate(segments):
            sim.controller.set_command(seg.vx, seg.vy, seg.wz)
            n = round(seg.duration / dt)
            for i in range(n):
                sim.step()
                t += dt
                st = sim.robot.read_state()
                log["t"].append(t)
                log["segment"].append(k)
                log["cmd"].append((seg.vx, seg.vy, seg.wz))
                log["meas"].append((st.velocity_yaw[0], st.velocity_yaw[1], st.omega_world[2]))
                log["pos"].append(st.position)
                log["rpy"].append(st.rpy)
                log["settled"].append((i + 1) * dt > settle)
                if is_fallen(st.position[2], st.rpy[0], st.rpy[1]):
                    falls += 1
                    logger.warning("fall at t = %.2f s in segment %r", t, seg.label)
                    break
                if progress and i % 100 == 99:
                    progress(100)
            if falls:
                break
        data = {k: np.asarray(v) for k, v in log.items()}
        data.update(summarise(data, segments))
        data["falls"] = falls
        data["sim_time"] = t
        return data
    finally:
        if own:
            sim.close()


def summarise(data: dict, segments: Sequence[Segment]) -> dict:
    """Per-segment rows and overall RMS errors over the settled samples."""
    err = data["meas"] - data["cmd"]
    lin2 = (err[:, :2] ** 2).sum(axis=1)
    yaw2 = err[:, 2] ** 2
    rows = []
    for k, seg in enumerate(segments):
        mask = (data["segment"] == k) & data["settled"]
        if not np.any(mask):
            continue
        mean = data["meas"][mask].mean(axis=0)
        rows.append(
            {
                "segment": seg.label,
                "cmd vx, vy, wz": f"{seg.vx:+.2f}, {seg.vy:+.2f}, {seg.wz:+.2f}",
                "measured mean": f"{mean[0]:+.3f}, {mean[1]:+.3f}, {mean[2]:+.3f}",
                "RMS lin [m/s]": f"{np.sqrt(lin2[mask].mean()):.3f}",
                "RMS yaw [rad/s]": f"{np.sqrt(yaw2[mask].mean()):.3f}",
            }
        )
    s = data["settled"]
    return {
        "rows": rows,
        "rms_lin": float(np.sqrt(lin2[s].mean())) if np.any(s) else float("nan"),
        "rms_yaw": float(np.sqrt(yaw2[s].mean())) if np.any(s) else float("nan"),
        "min_height": float(data["pos"][:, 2].min()),
        "max_roll": float(np.abs(data["rpy"][:, 0]).max()),
        "max_pitch": float(np.abs(data["rpy"][:, 1]).max()),
    }


def stand_still(duration: float = 10.0, *, stand_up: float = 1.5, sim: A1Simulation | None = None) -> dict:
    """Stand up, then hold a zero command for ``duration`` s. Returns the drift from the start of the
    window: ``drift_xy`` (final horizontal distance, m), ``max_drift_xy``, ``drift_yaw`` (final
    |yaw change|, rad), ``max_drift_yaw``, and ``falls``."""
    own = sim is None
    sim = sim or A1Simulation()
    try:
        sim.reset()
        for _ in range(round(stand_up / sim.time_step)):
            sim.step()
        sim.controller.set_command(0.0, 0.0, 0.0)
        st0 = sim.robot.read_state()
        max_xy = max_yaw = 0.0
        falls = 0
        for _ in range(round(duration / sim.time_step)):
            sim.step()
            st = sim.robot.read_state()
            dxy = float(np.linalg.norm(st.position[:2] - st0.position[:2]))
            dyaw = abs(float((st.rpy[2] - st0.rpy[2] + np.pi) % (2 * np.pi) - np.pi))
            max_xy, max_yaw = max(max_xy, dxy), max(max_yaw, dyaw)
            if is_fallen(st.position[2], st.rpy[0], st.rpy[1]):
                falls = 1
                break
        return {
            "drift_x": float(st.position[0] - st0.position[0]),
            "drift_y": float(st.position[1] - st0.position[1]),
            "drift_xy": dxy,
            "max_drift_xy": max_xy,
            "drift_yaw": dyaw,
            "max_drift_yaw": max_yaw,
            "height": float(st.position[2]),
            "falls": falls,
        }
    finally:
        if own:
            sim.close()
