"""A planar description of a world's obstacles, shared by PyBullet scene building, route checks,
occupancy grids and rendering.

Every sos-nav world is a set of vertical prisms standing on the ground: circles (tree trunks,
posts) and oriented boxes (walls, furniture), inside a rectangular area. ``WorldMap`` holds
them as arrays so that geometric queries are vectorized:

* ``circles``: ``(n, 3)`` rows ``(x, y, radius)``;
* ``boxes``: ``(m, 5)`` rows ``(x, y, half_x, half_y, yaw)``, half extents along the box's own axes.

All distances are Euclidean, in metres, in the world frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sos_safety import GeometryError


def obstacle_rows(owner: str, name: str, value, cols: int) -> np.ndarray:
    """``value`` as a fresh ``(n, cols)`` float array of finite obstacle rows (``None`` or empty:
    no rows); :class:`~sos_safety.GeometryError` naming ``owner`` and ``name`` otherwise."""
    arr = np.asarray(value if value is not None else np.zeros((0, cols)), dtype=float)
    if arr.size == 0:
        return np.zeros((0, cols))
    if arr.ndim != 2 or arr.shape[1] != cols:
        raise GeometryError(f"{owner} {name} must have shape (n, {cols}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise GeometryError(f"{owner} {name} contains NaN or inf")
    return arr.copy()


@dataclass(frozen=True, eq=False)
class WorldMap:
    """Obstacles of a planar world.

    Attributes:
        bounds: ``(x_min, x_max, y_min, y_max)`` of the area the robot may use.
        circles: ``(n, 3)`` array of ``(x, y, radius)``.
        boxes: ``(m, 5)`` array of ``(x, y, half_x, half_y, yaw)``.
    """

    bounds: tuple[float, float, float, float]
    circles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))

    def __post_init__(self) -> None:
        b = tuple(float(v) for v in self.bounds)
        if len(b) != 4 or not all(np.isfinite(b)) or b[1] <= b[0] or b[3] <= b[2]:
            raise GeometryError(f"WorldMap bounds must be (x_min, x_max, y_min, y_max) with min < max, got {b}")
        object.__setattr__(self, "bounds", b)
        circles = obstacle_rows("WorldMap", "circles", self.circles, 3)
        boxes = obstacle_rows("WorldMap", "boxes", self.boxes, 5)
        if np.any(circles[:, 2] <= 0):
            raise GeometryError("WorldMap circle radii must be positive")
        if np.any(boxes[:, 2:4] <= 0):
            raise GeometryError("WorldMap box half extents must be positive")
        circles.setflags(write=False)
        boxes.setflags(write=False)
        object.__setattr__(self, "circles", circles)
        object.__setattr__(self, "boxes", boxes)

    @property
    def n_obstacles(self) -> int:
        return len(self.circles) + len(self.boxes)

    def box_corners(self) -> np.ndarray:
        """``(m, 4, 2)`` corners of every box, counter-clockwise."""
        B = self.boxes
        signs = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=float)
        local = signs[None, :, :] * B[:, None, 2:4]
        c, s = np.cos(B[:, 4]), np.sin(B[:, 4])
        R = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (m, 2, 2)
        return np.einsum("mij,mkj->mki", R, local) + B[:, None, 0:2]

    def obstacle_distances(self, points: np.ndarray) -> np.ndarray:
        """``(N, n_obstacles)`` signed distances from each point to each obstacle (negative
        inside), circles first, then boxes (exact rotated-frame box formula)."""
        P = np.atleast_2d(np.asarray(points, dtype=float))
        C, B = self.circles, self.boxes
        dc = np.linalg.norm(P[:, None, :] - C[None, :, :2], axis=2) - C[None, :, 2]
        rel = P[:, None, :] - B[None, :, :2]
        c, s = np.cos(B[:, 4]), np.sin(B[:, 4])
        qx = np.abs(rel[..., 0] * c + rel[..., 1] * s) - B[:, 2]
        qy = np.abs(-rel[..., 0] * s + rel[..., 1] * c) - B[:, 3]
        db = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0)) + np.minimum(np.maximum(qx, qy), 0)
        return np.concatenate([dc, db], axis=1)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance from each point ``(N, 2)`` to the nearest obstacle (negative inside);
        ``inf`` where the map has no obstacles."""
        P = np.atleast_2d(np.asarray(points, dtype=float))
        if self.n_obstacles == 0:
            return np.full(len(P), np.inf)
        return self.obstacle_distances(P).min(axis=1)

    def occupancy(self, resolution: float, inflation: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Boolean grid over ``bounds``: cell centres within ``inflation`` of an obstacle.

        Returns ``(grid, origin)``: ``grid[i, j]`` is the cell whose centre is
        ``origin + ((i + 0.5) * resolution, (j + 0.5) * resolution)`` (index ``i`` along x).
        """
        if not resolution > 0:
            raise GeometryError(f"resolution must be positive, got {resolution}")
        x0, x1, y0, y1 = self.bounds
        nx, ny = int(np.ceil((x1 - x0) / resolution)), int(np.ceil((y1 - y0) / resolution))
        xs = x0 + (np.arange(nx) + 0.5) * resolution
        ys = y0 + (np.arange(ny) + 0.5) * resolution
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        pts = np.stack([X.ravel(), Y.ravel()], axis=1)
        grid = np.zeros(len(pts), dtype=bool)
        # Chunked so that (cells x obstacles) stays small in memory.
        for k in range(0, len(pts), 20000):
            grid[k : k + 20000] = self.distance(pts[k : k + 20000]) <= inflation
        return grid.reshape(nx, ny), np.array([x0, y0])
