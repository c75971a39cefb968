"""A memory of recent 3D lidar returns, for the sensor faults that lose returns.

A beam that returns nothing may have missed a trunk (``beam_dropout``) and a lost scan sees
nothing at all (``scan_blackout``), so with either fault the free region is built from this
scan's returns (as they are) together with those of the last ``max_age`` seconds (from
:meth:`PointMemory3D.query`, before this scan is added). The 3D world is static and the 3D env's
pose is exact (it has no odometry fault), so a remembered return is a true surface point:
keeping it can only shrink the region. Returns are kept one per voxel (the newest); each kept
return stands for every return of its voxel, so its allowance grows by the voxel's diagonal
(``spacing + 2 * diagonal`` as the region's per-point spacing: the region keeps half of that
more from it). Returns farther than ``keep_radius`` from the body are dropped.
"""

from __future__ import annotations

import math

import numpy as np

from sos_safety import Pose3D

from .options import check_number


class PointMemory3D:
    """World-frame returns of recent scans, one per voxel.

    Args:
        voxel: voxel edge, m.
        max_age: how long a return is kept, s.
        keep_radius: returns farther than this from the body are dropped, m.
    """

    def __init__(self, *, voxel: float = 0.01, max_age: float = 0.5, keep_radius: float = 9.0):
        self.voxel = check_number("voxel", voxel)
        self.max_age = check_number("max_age", max_age)
        self.keep_radius = check_number("keep_radius", keep_radius)
        self.diagonal = math.sqrt(3.0) * self.voxel
        self.reset()

    def reset(self) -> None:
        self.points = np.zeros((0, 3))
        self.spacing = np.zeros(0)
        self.times = np.zeros(0)

    def __len__(self) -> int:
        return len(self.points)

    def add(self, points_world: np.ndarray, spacing: np.ndarray, t: float, position: np.ndarray) -> None:
        """Remember this scan's returns (world frame, their spacing) taken at time ``t`` with the
        body at ``position``; forget returns older than ``max_age`` or out of reach."""
        P = np.vstack([self.points, points_world])
        S = np.concatenate([self.spacing, spacing])
        T = np.concatenate([self.times, np.full(len(points_world), float(t))])
        keep = (T >= t - self.max_age) & (np.linalg.norm(P - position, axis=1) <= self.keep_radius)
        P, S, T = P[keep], S[keep], T[keep]
        # One return per voxel: the newest (the scan's own, appended last, wins its voxels).
        keys = np.floor(P / self.voxel).astype(np.int64)
        _, first = np.unique(keys[::-1], axis=0, return_index=True)
        idx = len(P) - 1 - first
        self.points, self.spacing, self.times = P[idx], S[idx], T[idx]

    def query(self, pose: Pose3D) -> tuple[np.ndarray, np.ndarray]:
        """The remembered returns in the body frame of ``pose`` and their spacing for the free
        region, grown by the voxel's diagonal (see the module docstring)."""
        body = (self.points - pose.translation) @ pose.rotation
        return body, self.spacing + 2.0 * self.diagonal
