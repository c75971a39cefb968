"""What the sampling baselines (:mod:`agents.dwa`, :mod:`agents.mppi`) share: their view of a step
(the scan as points, the reference, the local path and the goal in the body frame), the command
held between updates, and the path-distance critic's geometry."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sos_safety import InputError, Pose2D

from .costmap import scan_points
from .fields import check_observation


@dataclass
class LocalView:
    """One update's inputs, all in the body frame of the robot's odometry pose.

    ``points`` the lidar returns ``(N, 2)``; ``reference`` the env's local reference (the same
    pose :class:`agents.SOSTrackerAgent` tracks); ``path`` the local path polyline ``(P, 2)``;
    ``goal`` the episode's goal pose; ``twist`` the last applied twist.
    """

    points: np.ndarray
    reference: Pose2D
    path: np.ndarray
    goal: Pose2D
    twist: np.ndarray


def local_view(obs: np.ndarray, info: dict, angles: np.ndarray, max_range: float) -> LocalView:
    """The :class:`LocalView` of a sos-nav observation and its info dict."""
    o = check_observation(obs, len(angles))
    reference = Pose2D.coerce(info["reference"], "info['reference']")
    goal = Pose2D(float(o[len(angles) + 4]), float(o[len(angles) + 5]), math.atan2(o[-4], o[-5]))
    odom = info.get("odometry_pose", info.get("pose"))
    world_path = np.asarray(info.get("local_path", np.zeros((0, 2))), dtype=float).reshape(-1, 2)
    if odom is not None and len(world_path):
        odom = Pose2D.coerce(odom, "info['odometry_pose']")
        path = (world_path - odom.translation) @ odom.rotation
    else:
        path = np.zeros((0, 2))
    if len(path) < 2:  # no path: the straight line to the reference stands in for it
        path = np.array([[0.0, 0.0], reference.translation])
    return LocalView(scan_points(o[: len(angles)], angles, max_range), reference, path, goal, o[-3:].copy())


def path_distance(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance (m) from each point ``(..., 2)`` to the polyline ``path (P >= 2, 2)``."""
    q = np.asarray(points, dtype=float)
    a, b = path[:-1], path[1:]
    ab = b - a
    L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    rel = q[..., None, :] - a  # (..., P-1, 2)
    t = np.clip(np.einsum("...ij,ij->...i", rel, ab) / L2, 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.min(np.linalg.norm(q[..., None, :] - closest, axis=-1), axis=-1)


class HeldCommand:
    """A command recomputed at ``rate_hz`` and held over the env steps between (the env steps at
    ``1 / control_dt``); ``control_dt=None`` recomputes every step."""

    def __init__(self, rate_hz: float, control_dt: float | None):
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise InputError(f"rate_hz must be positive, got {rate_hz!r}")
        if control_dt is not None and not (math.isfinite(control_dt) and control_dt > 0):
            raise InputError(f"control_dt must be positive, got {control_dt!r}")
        self.rate_hz = float(rate_hz)
        self.steps = 1 if control_dt is None else max(1, int(round(1.0 / (rate_hz * control_dt))))
        self.period = self.steps * control_dt if control_dt is not None else 1.0 / rate_hz
        self.reset()

    def reset(self) -> None:
        self.held, self.calls = None, 0

    def due(self) -> bool:
        """Whether this step recomputes (counts the call)."""
        due = self.held is None or self.calls % self.steps == 0
        self.calls += 1
        return due
