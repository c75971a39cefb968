"""Polylines in the plane, with their segment data computed once.

The per-call work (the projection of a point, the test whether points come near the path) is
compiled (:func:`_project`, :func:`_near`): the local planner asks it several times per step for
every world, and on a path of a few segments numpy's per-call cost was most of the time. The
kernels do numpy's elementwise operations of the earlier code in its order, so the results are
the same floats.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from sos_safety import GeometryError
from sos_safety.qp2d import RO1, RO2, _njit

_F8 = numba.float64


@_njit(numba.types.UniTuple(_F8, 2)(_F8, _F8, RO2, RO2, RO1, RO1, RO1))
def _project(px, py, a, ab, L2, cum, seg):
    """``(s, distance)`` of the point of the polyline (segments ``a + t ab``) nearest to ``(px, py)``;
    the first segment of the smallest distance."""
    best, k_best, t_best = math.inf, 0, 0.0
    for k in range(a.shape[0]):
        rx, ry = px - a[k, 0], py - a[k, 1]
        t = min(max((rx * ab[k, 0] + ry * ab[k, 1]) / L2[k], 0.0), 1.0)
        dx, dy = rx - t * ab[k, 0], ry - t * ab[k, 1]
        d2 = dx * dx + dy * dy
        if d2 < best:
            best, k_best, t_best = d2, k, t
    return cum[k_best] + t_best * seg[k_best], math.sqrt(best)


@_njit(numba.boolean(RO2, _F8, numba.int64, _F8, RO2, RO2, RO1, RO1))
def _near(points, radius, k0, t0, a, ab, L2, last):
    """Some point lies within ``radius`` of segments ``k0..`` (the first from ``t = t0`` on):
    points outside the bounding box of that part grown by the radius are skipped first."""
    lo_x, lo_y, hi_x, hi_y = last[0], last[1], last[0], last[1]
    for k in range(k0, a.shape[0]):
        lo_x, hi_x = min(lo_x, a[k, 0]), max(hi_x, a[k, 0])
        lo_y, hi_y = min(lo_y, a[k, 1]), max(hi_y, a[k, 1])
    lo_x, lo_y, hi_x, hi_y = lo_x - radius, lo_y - radius, hi_x + radius, hi_y + radius
    r2 = radius * radius
    for i in range(points.shape[0]):
        px, py = points[i, 0], points[i, 1]
        if not (px >= lo_x and px <= hi_x and py >= lo_y and py <= hi_y):
            continue
        for k in range(k0, a.shape[0]):
            rx, ry = px - a[k, 0], py - a[k, 1]
            t = min(max((rx * ab[k, 0] + ry * ab[k, 1]) / L2[k], t0 if k == k0 else 0.0), 1.0)
            dx, dy = rx - t * ab[k, 0], ry - t * ab[k, 1]
            if dx * dx + dy * dy < r2:
                return True
    return False


class Polyline:
    """A path through ``points`` ``(K, 2)``, ``K >= 2``, parametrized by arc length ``s``."""

    __slots__ = ("points", "_a", "_ab", "_L2", "_seg", "_cum")

    def __init__(self, points: np.ndarray):
        P = np.asarray(points, dtype=float)
        if P.ndim != 2 or P.shape[1] != 2 or len(P) < 2 or not np.all(np.isfinite(P)):
            raise GeometryError(f"a polyline needs finite points of shape (K >= 2, 2), got {P.shape}")
        self.points = np.ascontiguousarray(P)
        self._a = np.ascontiguousarray(P[:-1])
        self._ab = P[1:] - P[:-1]
        self._L2 = np.maximum(np.einsum("ij,ij->i", self._ab, self._ab), 1e-18)
        self._seg = np.sqrt(self._L2)
        self._cum = np.concatenate([[0.0], np.cumsum(self._seg)])

    @property
    def length(self) -> float:
        return float(self._cum[-1])

    def project(self, point: np.ndarray) -> tuple[float, float]:
        """``(s, distance)`` of the point of the polyline nearest to ``point``."""
        return _project(float(point[0]), float(point[1]), self._a, self._ab, self._L2, self._cum, self._seg)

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
        t0 = min(max((s_from - self._cum[k]) / self._seg[k], 0.0), 1.0)
        P = np.ascontiguousarray(points, dtype=float).reshape(-1, 2)
        return bool(_near(P, float(radius), k, float(t0), self._a, self._ab, self._L2, self.points[-1]))
