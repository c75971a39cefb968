"""A PyBullet-free kinematic backend: the robot prism's clearance in closed form.

:class:`AnalyticScene` stands in for :class:`envs.scene.BulletScene` in a kinematic
:class:`~envs.base.PlanarNavEnv` (``physics="analytic"``): the same ``build``,
``set_robot_pose``, ``clearance`` and ``close``, with the lidar cast by
:class:`envs.raycast.AnalyticLidar`.

The bodies are those PyBullet uses, margins included. Every obstacle spans every height of the
robot prism (``ROBOT_Z``), so distances are planar. Bullet's GJK treats a convex shape with
collision margin ``m`` as its core dilated by a disk of radius ``m`` (measured in
``tests/envs/test_analytic_scene.py``):

* the robot mesh (:func:`envs.robots.prism_vertices`): the footprint polygon ``P`` is the core,
  margin ``BULLET_MARGIN`` (1 mm): the body is ``P + B(1 mm)``;
* a box: core ``(hx - 1 mm, hy - 1 mm)``, margin 1 mm: the box with corners rounded to 1 mm;
* a capsule (trunk): the segment with margin ``r``: exactly the cylinder at these heights.

For convex ``A + B(a)`` and ``C + B(c)`` the signed distance is ``sd(A, C) - a - c``, so the
clearance is ``sd(P, disk) - 1 mm`` for trunks and ``sd(P, core box) - 2 mm`` for boxes, with
``sd`` the exact signed distance of convex polygons: the least vertex-edge distance when they
are apart; minus the penetration depth (the least overlap over the edge normals of both, the
separating axis theorem's minimum translation) when they overlap.

Where PyBullet differs: its convex hull computer works in fixed point and moves the mesh's
vertices by up to 6e-5 m (hexagon, 24-gon footprints; 0 for the rectangle and the triangle),
so apart the two clearances agree to that (1e-15 m for the rectangle); in penetration Bullet's
depth comes from its penetration solvers, which can be far off (0.5 m measured for deep
overlaps), and only the sign is shared. Contact onsets (``clearance <= 0``) therefore agree
except within 6e-5 m of contact for the polygons Bullet rounds.
"""

from __future__ import annotations

import numpy as np

from sos_safety import ConfigError, InputError, Pose2D, Shape

from .movers import MOVER_HEIGHT, polygon_circle_distance
from .raycast import AnalyticLidar
from .robots import footprint_polygon
from .world_map import WorldMap

#: Bullet's collision margin on the robot mesh and on boxes, m (pybullet's default for them).
BULLET_MARGIN = 1e-3


def _box_corners(boxes: np.ndarray) -> np.ndarray:
    """``(M, 4, 2)`` counter-clockwise corners of the oriented boxes ``(x, y, hx, hy, yaw)``."""
    signs = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=float)
    local = signs[None] * boxes[:, None, 2:4]
    c, s = np.cos(boxes[:, 4]), np.sin(boxes[:, 4])
    x = c[:, None] * local[..., 0] - s[:, None] * local[..., 1] + boxes[:, None, 0]
    y = s[:, None] * local[..., 0] + c[:, None] * local[..., 1] + boxes[:, None, 1]
    return np.stack([x, y], axis=-1)


def _segment_distances(points: np.ndarray, polys: np.ndarray) -> np.ndarray:
    """``(M,)`` least distance from the points ``points[m]`` ``(M, K, 2)`` to the edges of the
    closed polygons ``polys[m]`` ``(M, L, 2)``."""
    A = polys
    E = np.roll(A, -1, axis=1) - A  # (M, L, 2)
    rel = points[:, :, None, :] - A[:, None, :, :]  # (M, K, L, 2)
    L2 = (E * E).sum(-1)[:, None, :]
    s = np.clip((rel * E[:, None]).sum(-1) / L2, 0.0, 1.0)
    d = rel - s[..., None] * E[:, None]
    return np.sqrt((d * d).sum(-1)).min(axis=(1, 2))


def _sat_gap(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``(M,)`` the largest gap, over the outward edge normals ``n`` of the ccw polygons
    ``A[m]``, between ``A[m]`` and ``B[m]`` along ``n``: ``min_b n.b - max_a n.a``."""
    E = np.roll(A, -1, axis=1) - A
    N = np.stack([E[..., 1], -E[..., 0]], axis=-1)
    N /= np.linalg.norm(N, axis=-1, keepdims=True)  # (M, L, 2) outward for ccw
    hA = (N * A).sum(-1)  # the edge's own offset is A's support along its normal
    minB = np.einsum("mlj,mkj->mlk", N, B).min(axis=2)
    return (minB - hA).max(axis=1)


def convex_polygon_distance(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Exact signed distance between convex polygons ``A[m]`` ``(M, K, 2)`` and ``B[m]``
    ``(M, L, 2)`` (both counter-clockwise): the distance when apart, minus the penetration depth
    when they overlap (0 when they touch)."""
    gap = np.maximum(_sat_gap(A, B), _sat_gap(B, A))
    apart = np.minimum(_segment_distances(A, B), _segment_distances(B, A))
    return np.where(gap > 0.0, apart, gap)


def polygon_box_distance(polygon: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """``(M,)`` exact signed distance from a convex ccw polygon ``(K, 2)`` to each box ``(M, 5)``."""
    B = np.asarray(boxes, dtype=float).reshape(-1, 5)
    if not len(B):
        return np.zeros(0)
    P = np.asarray(polygon, dtype=float)
    return convex_polygon_distance(np.broadcast_to(P, (len(B), *P.shape)), _box_corners(B))


class AnalyticMoverBodies:
    """The movers as the lidar sees them (capsules of ``MOVER_HEIGHT``); :class:`envs.movers.MoverBodies`'
    interface without a physics client."""

    def __init__(self, lidar: AnalyticLidar, count: int, radius: float, *, height: float = MOVER_HEIGHT):
        self._lidar, self.count, self.radius, self.height = lidar, int(count), float(radius), float(height)

    def set_positions(self, P: np.ndarray) -> None:
        P = np.asarray(P, dtype=float)
        if P.shape != (self.count, 2) or not np.all(np.isfinite(P)):
            raise InputError(f"mover positions must be a finite ({self.count}, 2) array, got shape {P.shape}")
        self._lidar.set_movers(P, self.radius, self.height)


class AnalyticScene:
    """:class:`envs.scene.BulletScene`'s interface for a kinematic robot, in closed form."""

    def __init__(self, lidar: AnalyticLidar, gui: bool = False):
        if gui:
            raise ConfigError("physics='analytic' has no window: use render_mode='rgb_array' or physics='bullet'")
        self.gui = False
        self.client = None
        self.robot_id = None
        self.lidar = lidar
        self.world: WorldMap | None = None
        self._footprint = np.zeros((0, 2))
        self._circles = np.zeros((0, 3))
        self._cores = np.zeros((0, 5))

    def build(self, world: WorldMap, robot: Shape) -> None:
        """Use the obstacles of ``world`` and the footprint prism of ``robot``."""
        self.world = world
        self._footprint = footprint_polygon(robot)
        self._circles = world.circles.copy()
        cores = world.boxes.copy()
        cores[:, 2:4] = np.maximum(cores[:, 2:4] - BULLET_MARGIN, 0.0)
        self._cores = cores
        self.lidar.set_world(world)

    def set_robot_pose(self, pose: Pose2D) -> None:
        """Nothing to move: clearances take the pose."""

    def obstacle_clearances(self, pose: Pose2D) -> np.ndarray:
        """``(n_obstacles,)`` the prism's signed distance at ``pose`` to each obstacle (circles
        first, then boxes), as PyBullet's closest points would give it."""
        P = pose.transform(self._footprint)
        dc = polygon_circle_distance(P, self._circles[:, :2], self._circles[:, 2]) if len(self._circles) else []
        db = polygon_box_distance(P, self._cores) - 2.0 * BULLET_MARGIN if len(self._cores) else []
        return np.concatenate([np.asarray(dc, dtype=float) - BULLET_MARGIN, np.asarray(db, dtype=float)])

    def clearance(self, pose: Pose2D, robot_radius: float | None = None) -> float:
        """Distance from the robot prism at ``pose`` to the nearest obstacle (negative: the
        penetration depth); ``inf`` in an empty world."""
        if self.world is None or self.world.n_obstacles == 0:
            return float("inf")
        return float(self.obstacle_clearances(pose).min())

    def close(self) -> None:
        self.world = None
