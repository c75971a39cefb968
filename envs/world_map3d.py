"""A 3D description of a world's obstacles: vertical cylinders and spheres inside a box.

The 3D counterpart of :class:`envs.world_map.WorldMap`, shared by the PyBullet scene, the global
planner, the free-region tests and rendering. Arrays, so that queries are vectorized:

* ``bounds``: ``(2, 3)``, the corners ``[[x_min, y_min, z_min], [x_max, y_max, z_max]]`` of the
  volume the robot may use; everything outside it is solid (the ground at ``z_min``, the
  ceiling at ``z_max``, walls on the four sides);
* ``cylinders``: ``(n, 5)`` rows ``(x, y, radius, z_min, z_max)``, vertical (tree trunks);
* ``spheres``: ``(m, 4)`` rows ``(x, y, z, radius)`` (branches as chains of spheres, canopy blobs).

All distances are Euclidean, in metres, in the world frame; "clearance" is the distance to the
nearest solid point, 0 where the sets touch and ``<= 0`` where they overlap.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sos_safety import GeometryError

from .world_map import obstacle_rows


@dataclass(frozen=True, eq=False)
class WorldMap3D:
    """Obstacles of a 3D world (see the module docstring for the arrays).

    Attributes:
        bounds: ``(2, 3)`` lower and upper corners of the free volume.
        cylinders: ``(n, 5)`` rows ``(x, y, radius, z_min, z_max)``.
        spheres: ``(m, 4)`` rows ``(x, y, z, radius)``.
    """

    bounds: np.ndarray
    cylinders: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    spheres: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))

    def __post_init__(self) -> None:
        try:
            bounds = np.array(self.bounds, dtype=float).reshape(2, 3)
        except (TypeError, ValueError) as exc:
            raise GeometryError(f"WorldMap3D bounds must be [[x0, y0, z0], [x1, y1, z1]], got {self.bounds!r}") from exc
        if not np.all(np.isfinite(bounds)) or np.any(bounds[1] <= bounds[0]):
            raise GeometryError(f"WorldMap3D bounds must be finite with lower < upper corner, got {bounds.tolist()}")
        cylinders = obstacle_rows("WorldMap3D", "cylinders", self.cylinders, 5)
        spheres = obstacle_rows("WorldMap3D", "spheres", self.spheres, 4)
        if np.any(cylinders[:, 2] <= 0) or np.any(cylinders[:, 4] <= cylinders[:, 3]):
            raise GeometryError("WorldMap3D cylinders need radius > 0 and z_max > z_min")
        if np.any(spheres[:, 3] <= 0):
            raise GeometryError("WorldMap3D sphere radii must be positive")
        for name, arr in (("bounds", bounds), ("cylinders", cylinders), ("spheres", spheres)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def n_obstacles(self) -> int:
        """Cylinders and spheres (the boundary is not counted)."""
        return len(self.cylinders) + len(self.spheres)

    @property
    def size(self) -> np.ndarray:
        """Edge lengths of the free volume, ``(3,)``."""
        return self.bounds[1] - self.bounds[0]

    def point_clearance(self, points: np.ndarray) -> np.ndarray:
        """``(N,)`` distance from each point to the nearest solid point; negative inside an
        obstacle (minus the distance to its surface, exact for spheres and cylinders) or outside
        the bounds (minus the largest distance past one side)."""
        return self.box_clearance(points, np.zeros(3))

    def box_clearance(self, centers: np.ndarray, half_extents: np.ndarray) -> np.ndarray:
        """``(N,)`` distance from each axis-aligned box (``centers`` ``(N, 3)``, the same
        ``half_extents`` ``(3,)``) to the nearest obstacle or the boundary.

        Exact where the box is clear: a box and a vertical cylinder are both products of a planar
        set and an interval, so their distance is ``hypot(d_xy, d_z)`` with ``d_xy`` the distance
        from the rectangle to the disk and ``d_z`` the gap between the height intervals; to a
        sphere it is the distance from its centre to the box minus its radius. Where they overlap
        the value is ``<= 0`` (a lower bound on minus the penetration, not its exact depth).
        """
        C = np.atleast_2d(np.asarray(centers, dtype=float))
        h = np.asarray(half_extents, dtype=float).reshape(3)
        if C.ndim != 2 or C.shape[1] != 3:
            raise GeometryError(f"centers must have shape (N, 3), got {C.shape}")
        lo, hi = C - h, C + h
        best = np.minimum(lo - self.bounds[0], self.bounds[1] - hi).min(axis=1)
        cyl = self.cylinders
        if len(cyl):
            # planar: distance from each rectangle to each disk centre, minus the radius
            gx = np.maximum(np.abs(cyl[None, :, 0] - C[:, None, 0]) - h[0], 0.0)
            gy = np.maximum(np.abs(cyl[None, :, 1] - C[:, None, 1]) - h[1], 0.0)
            d_xy = np.hypot(gx, gy) - cyl[None, :, 2]
            gap_z = np.maximum(cyl[None, :, 3] - hi[:, None, 2], lo[:, None, 2] - cyl[None, :, 4])
            d_z = np.maximum(gap_z, 0.0)
            # Overlapping: the shallower way out, radially or through a cap (gap_z < 0 is minus
            # the height overlap), so that a point's value is exactly minus its depth.
            inside = np.maximum(d_xy, gap_z)
            d = np.where(d_xy > 0.0, np.hypot(np.maximum(d_xy, 0.0), d_z), np.where(d_z > 0.0, d_z, inside))
            best = np.minimum(best, d.min(axis=1))
        sph = self.spheres
        if len(sph):
            g = np.maximum(np.abs(sph[None, :, :3] - C[:, None, :]) - h, 0.0)
            best = np.minimum(best, (np.linalg.norm(g, axis=2) - sph[None, :, 3]).min(axis=1))
        return best
