"""Polylines in the plane, with their segment data computed once."""

from __future__ import annotations

import math

import numpy as np

from sos_safety import GeometryError


class Polyline:
    """A path through ``points`` ``(K, 2)``, ``K >= 2``, parametrized by arc length ``s``."""

    __slots__ = ("points", "_a", "_ab", "_L2", "_seg", "_cum")

    def __init__(self, points: np.ndarray):
        P = np.asarray(points, dtype=float)
        if P.ndim != 2 or P.shape[1] != 2 or len(P) < 2 or not np.all(np.isfinite(P)):
            raise GeometryError(f"a polyline needs finite points of shape (K >= 2, 2), got {P.shape}")
        self.points = P
        self._a = P[:-1]
        self._ab = P[1:] - P[:-1]
        self._L2 = np.maximum(np.einsum("ij,ij->i", self._ab, self._ab), 1e-18)
        self._seg = np.sqrt(self._L2)
        self._cum = np.concatenate([[0.0], np.cumsum(self._seg)])

    @property
    def length(self) -> float:
        return float(self._cum[-1])

    def project(self, point: np.ndarray) -> tuple[float, float]:
        """``(s, distance)`` of the point of the polyline nearest to ``point``."""
        rx, ry = point[0] - self._a[:, 0], point[1] - self._a[:, 1]
        t = np.minimum(np.maximum((rx * self._ab[:, 0] + ry * self._ab[:, 1]) / self._L2, 0.0), 1.0)
        d2 = (rx - t * self._ab[:, 0]) ** 2 + (ry - t * self._ab[:, 1]) ** 2
        k = int(np.argmin(d2))
        return float(self._cum[k] + t[k] * self._seg[k]), math.sqrt(d2[k])

    def project_many(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`project` for many points ``(T, 2)`` at once: arrays ``s`` and ``distance``."""
        P = np.asarray(points, dtype=float).reshape(-1, 2)
        s_out, d_out = np.empty(len(P)), np.empty(len(P))
        for k in range(0, len(P), 512):  # chunks keep the (points x segments) arrays small
            R = P[k : k + 512, None, :] - self._a
            t = np.clip(np.einsum("pij,ij->pi", R, self._ab) / self._L2, 0.0, 1.0)
            d2 = np.sum((R - t[..., None] * self._ab) ** 2, axis=-1)
            j = np.argmin(d2, axis=1)
            rows = np.arange(len(j))
            s_out[k : k + 512] = self._cum[j] + t[rows, j] * self._seg[j]
            d_out[k : k + 512] = np.sqrt(d2[rows, j])
        return s_out, d_out

    def segment_at(self, s: float) -> int:
        """Index of the segment that holds arc length ``s`` (clamped)."""
        return min(max(int(np.searchsorted(self._cum, s, side="right")) - 1, 0), len(self._seg) - 1)

    def point_at(self, s: float) -> tuple[np.ndarray, float]:
        """Point at arc length ``s`` (clamped to the ends) and the heading of its segment."""
        s = min(max(float(s), 0.0), self.length)
        k = self.segment_at(s)
        while self._seg[k] < 1e-9 and k > 0:  # a repeated point has no heading
            k -= 1
        d = self._ab[k]
        return self._a[k] + (s - self._cum[k]) / self._seg[k] * d, math.atan2(d[1], d[0])

    def near(self, points: np.ndarray, radius: float, s_from: float = 0.0) -> bool:
        """Some point lies within ``radius`` of the part of the polyline beyond arc length ``s_from``."""
        if len(points) == 0:
            return False
        k = self.segment_at(s_from)
        a, ab, L2 = self._a[k:], self._ab[k:], self._L2[k:]
        t_min = np.zeros(len(a))
        t_min[0] = min(max((s_from - self._cum[k]) / self._seg[k], 0.0), 1.0)
        # Points outside the bounding box of that part, grown by the radius, cannot be near it.
        lo = np.minimum(a.min(axis=0), self.points[-1]) - radius
        hi = np.maximum(a.max(axis=0), self.points[-1]) + radius
        points = points[
            (points[:, 0] >= lo[0]) & (points[:, 0] <= hi[0]) & (points[:, 1] >= lo[1]) & (points[:, 1] <= hi[1])
        ]
        if len(points) == 0:
            return False
        rx = points[:, :1] - a[:, 0]  # (N, K), components kept apart: cheaper than (N, K, 2)
        ry = points[:, 1:] - a[:, 1]
        t = np.minimum(np.maximum((rx * ab[:, 0] + ry * ab[:, 1]) / L2, t_min), 1.0)
        return bool(np.any((rx - t * ab[:, 0]) ** 2 + (ry - t * ab[:, 1]) ** 2 < radius * radius))
