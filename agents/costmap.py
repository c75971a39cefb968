"""The local costmap of the sampling baselines (DWA, MPPI): footprint clearance of many poses at once.

What the ROS navigation stack's local controllers check a trajectory against, rebuilt from the
lidar scan every update, in the body frame of the robot at the time of the scan:

* **obstacle cells**: a square grid of ``resolution``-metre cells, ``2 * half_size`` metres wide
  and centred on the robot, marks every cell holding a lidar return, and remembers one return
  per cell (the exact point, not the cell centre);
* **distance field**: for every cell, the index of the nearest obstacle cell
  (:func:`scipy.ndimage.distance_transform_edt` with ``return_indices``), so that the distance
  from a query point ``q`` is ``|q - p|`` with ``p`` the stored return of the obstacle cell
  nearest to ``q``'s cell. It can exceed the exact nearest-return distance by at most
  ``2 sqrt(2) resolution`` (both the query and the return are within half a cell diagonal of
  their cells' centres), by well under a centimetre on most queries; beyond the grid the field
  holds nothing, as nav2's rolling costmap holds nothing beyond its window;
* **footprint clearance** of a pose: the smallest distance field value over the robot's
  outline (the true shape's boundary sampled every ``spacing`` metres, moved to the pose), as
  nav2's footprint checks score the footprint's outline cells. A return inside the outline can
  only get there by crossing it, and the trajectories start from the current pose, so checking
  the outline along a trajectory catches it on the way in.

A pose *collides* when its footprint clearance is below ``padding`` (nav2's
``footprint_padding``; it must exceed half the outline spacing so that a return on the outline
between two samples still counts). Poses whose centre is farther than the footprint's
circumradius plus ``cutoff`` from every return are not checked point by point: their clearance
is at least ``cutoff`` and they are reported as exactly that (the costs built on the clearance
are zero beyond it).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from sos_safety import InputError, Shape

#: nav2's cost of a cell that touches an obstacle (``LETHAL_OBSTACLE``) and the largest
#: inflated cost (``INSCRIBED_INFLATED_OBSTACLE - 1``).
LETHAL_COST = 254.0
MAX_INFLATED_COST = 252.0


def scan_points(ranges: np.ndarray, angles: np.ndarray, max_range: float) -> np.ndarray:
    """Body-frame points ``(N, 2)`` of the beams that returned (range below ``max_range``)."""
    r = np.asarray(ranges, dtype=float)
    hit = r < max_range - 1e-6
    return np.stack([np.cos(angles[hit]), np.sin(angles[hit])], axis=1) * r[hit, None]


def footprint_outline(robot: Shape, spacing: float) -> np.ndarray:
    """Points ``(K, 2)`` on the robot's boundary, at most ``spacing`` metres apart along it.

    Polygons keep their vertices (each edge is cut into equal pieces); curved shapes are sampled
    at the density their perimeter needs.
    """
    if not (math.isfinite(spacing) and spacing > 0):
        raise InputError(f"outline spacing must be positive, got {spacing!r}")
    B = np.asarray(robot.boundary(256), dtype=float)
    if len(B) == 256:  # a curved boundary: sampled densely enough that no two neighbours are farther apart
        n = 16
        while True:
            B = np.asarray(robot.boundary(n), dtype=float)
            gap = float(np.max(np.linalg.norm(np.roll(B, -1, axis=0) - B, axis=1)))
            if gap <= spacing:
                return B
            n = math.ceil(n * gap / spacing) + 1
    pieces = []
    for a, b in zip(B, np.roll(B, -1, axis=0), strict=True):
        n = max(1, math.ceil(float(np.linalg.norm(b - a)) / spacing))
        pieces.append(a + (b - a) * (np.arange(n) / n)[:, None])
    return np.vstack(pieces)


def inflation_cost(clearance: np.ndarray, padding: float, radius: float, scaling: float) -> np.ndarray:
    """nav2's inflation cost of a footprint ``clearance`` (m): :data:`LETHAL_COST` below ``padding``,
    ``252 exp(-scaling (d - padding))`` below ``radius``, 0 from there on."""
    d = np.asarray(clearance, dtype=float)
    cost = MAX_INFLATED_COST * np.exp(-scaling * np.maximum(d - padding, 0.0))
    cost = np.where(d >= radius, 0.0, cost)
    return np.where(d < padding, LETHAL_COST, cost)


def integrate_twists(twists: np.ndarray, dt: float, start: np.ndarray | None = None) -> np.ndarray:
    """Poses ``(S, T, 3)`` (x, y, yaw) after each of ``T`` steps of ``dt`` seconds of the body twists
    ``(S, T, 3)`` held over their step, from ``start`` (default the origin), in closed form
    (the SE(2) exponential of each step composed on the pose before it)."""
    U = np.asarray(twists, dtype=float)
    S, T, _ = U.shape
    out = np.empty((S, T, 3))
    pose = np.zeros((S, 3)) if start is None else np.broadcast_to(np.asarray(start, dtype=float), (S, 3)).copy()
    for k in range(T):
        vx, vy, w = U[:, k, 0], U[:, k, 1], U[:, k, 2]
        th = w * dt
        small = np.abs(th) < 1e-4  # Taylor below: 1 - cos(th) cancels in floating point
        safe = np.where(small, 1.0, th)
        a = np.where(small, 1.0 - th * th / 6.0, np.sin(safe) / safe)  # sin(th)/th
        b = np.where(small, th / 2.0 - th**3 / 24.0, 2.0 * np.sin(0.5 * safe) ** 2 / safe)  # (1 - cos th)/th
        dx, dy = (a * vx - b * vy) * dt, (b * vx + a * vy) * dt
        c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        pose[:, 0] += c * dx - s * dy
        pose[:, 1] += s * dx + c * dy
        pose[:, 2] += th
        out[:, k] = pose
    return out


class LocalCostmap:
    """Footprint clearance of poses against one lidar scan (see the module docstring).

    Args:
        robot: the true body shape (its boundary is the outline checked).
        resolution: cell size, metres (0.025).
        half_size: the grid spans ``[-half_size, half_size]^2`` metres about the robot (2.5).
        spacing: outline sample spacing, metres (0.05).
        cutoff: clearances above this are not resolved (reported as ``cutoff``), metres (0.5).
    """

    def __init__(
        self,
        robot: Shape,
        *,
        resolution: float = 0.025,
        half_size: float = 2.5,
        spacing: float = 0.05,
        cutoff: float = 0.5,
    ):
        for name, value in (("resolution", resolution), ("half_size", half_size), ("cutoff", cutoff)):
            if not (math.isfinite(value) and value > 0):
                raise InputError(f"costmap {name} must be positive, got {value!r}")
        if half_size <= 2 * resolution:
            raise InputError(f"costmap half_size {half_size} must span more than two cells of {resolution}")
        self.resolution, self.cutoff = float(resolution), float(cutoff)
        self.n = 2 * int(round(half_size / resolution)) + 1
        self.origin = -(self.n // 2) * self.resolution  # centre of cell 0 on both axes
        self.outline = footprint_outline(robot, spacing)
        self.circumradius = float(np.max(np.linalg.norm(self.outline, axis=1)))
        self._outline32 = (self.outline[:, 0].astype(np.float32), self.outline[:, 1].astype(np.float32))
        self._nearest: np.ndarray | None = None  # (n*n, 2): the stored return nearest each cell
        self.points = np.zeros((0, 2))

    def update(self, points: np.ndarray) -> None:
        """Rebuild the grid from body-frame points ``(N, 2)`` (returns outside the grid are dropped)."""
        P = np.asarray(points, dtype=float).reshape(-1, 2)
        idx = np.rint((P - self.origin) / self.resolution).astype(int)
        inside = np.all((idx >= 0) & (idx < self.n), axis=1)
        P, idx = P[inside], idx[inside]
        self.points = P
        if not len(P):
            self._nearest = None
            return
        occupied = np.zeros((self.n, self.n), dtype=bool)
        occupied[idx[:, 0], idx[:, 1]] = True
        stored = np.zeros((self.n, self.n, 2))
        stored[idx[:, 0], idx[:, 1]] = P  # one return per cell (the last written)
        _, (ni, nj) = ndimage.distance_transform_edt(~occupied, return_indices=True)
        nearest = stored[ni, nj].reshape(-1, 2)
        self._nearest = (nearest[:, 0].astype(np.float32), nearest[:, 1].astype(np.float32))

    def distance(self, q: np.ndarray) -> np.ndarray:
        """Distance (m) from body-frame points ``q (..., 2)`` to the nearest stored return (``inf``
        with none). Beyond the grid the nearest border cell's return is used: the value is always
        the distance to some return, so never below the exact nearest-return distance by more
        than the bound above."""
        q = np.asarray(q, dtype=float)
        return self._distance_xy(q[..., 0], q[..., 1])

    def _distance_xy(self, qx: np.ndarray, qy: np.ndarray) -> np.ndarray:
        if self._nearest is None:
            return np.full(np.shape(qx), np.inf)
        # float32 and in-place: this is the baselines' hot loop (about a million lookups an update)
        qx = np.asarray(qx, dtype=np.float32)
        qy = np.asarray(qy, dtype=np.float32)
        top = self.n - 1
        i = (qx - np.float32(self.origin)) * np.float32(1.0 / self.resolution) + np.float32(0.5)
        np.clip(i, 0, top, out=i)
        j = (qy - np.float32(self.origin)) * np.float32(1.0 / self.resolution) + np.float32(0.5)
        np.clip(j, 0, top, out=j)
        flat = i.astype(np.intp)
        flat *= self.n
        flat += j.astype(np.intp)
        px, py = self._nearest
        dx = qx - px[flat]
        dy = qy - py[flat]
        return np.hypot(dx, dy, out=dx)

    def clearance(self, poses: np.ndarray) -> np.ndarray:
        """Footprint clearance (m) of body-frame poses ``(..., 3)``, capped at ``cutoff``."""
        X = np.asarray(poses, dtype=float)
        shape = X.shape[:-1]
        X = X.reshape(-1, 3)
        out = np.full(len(X), self.cutoff)
        if self._nearest is None or not len(X):
            return out.reshape(shape)
        near = np.flatnonzero(self._distance_xy(X[:, 0], X[:, 1]) < self.circumradius + self.cutoff)
        if len(near):
            Xn = X[near].astype(np.float32)
            c, s = np.cos(Xn[:, 2:3]), np.sin(Xn[:, 2:3])
            ox, oy = self._outline32
            qx = c * ox
            qx -= s * oy
            qx += Xn[:, 0:1]
            qy = s * ox
            qy += c * oy
            qy += Xn[:, 1:2]
            out[near] = np.minimum(self._distance_xy(qx, qy).min(axis=1), self.cutoff)
        return out.reshape(shape)
