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


def _pad_rows(rows: list[np.ndarray], cols: int, fill: float) -> tuple[np.ndarray, np.ndarray]:
    n = max((len(r) for r in rows), default=0)
    out = np.full((len(rows), n, cols), fill)
    valid = np.zeros((len(rows), n), dtype=bool)
    for i, r in enumerate(rows):
        out[i, : len(r)] = r
        valid[i, : len(r)] = True
    return out, valid


def prism_clearances(scenes: list[AnalyticScene], poses: list[Pose2D]) -> np.ndarray:
    """``(W,)`` :meth:`AnalyticScene.clearance` of ``scenes[i]`` at ``poses[i]``, in one batch.

    Only the obstacles that can be nearest are measured: with ``d_k`` the pose origin's signed
    distance to obstacle ``k`` (the origin is inside the prism) and ``rho`` the prism's
    circumradius, the prism lies in the disk of radius ``rho`` about the origin, so its clearance
    to ``k`` is at least ``d_k - rho - 2 m`` (margins ``m``; a box's core is inside the box),
    while the clearance to the obstacle of the least ``d_j`` is at most ``d_j`` (the origin is
    in the prism; the core is within ``m sqrt 2`` of the box). An obstacle with
    ``d_k - rho - 2 m > min_j d_j`` is therefore skipped: the minimum is the same.
    """
    W = len(scenes)
    out = np.full(W, np.inf)
    live = [i for i, sc in enumerate(scenes) if sc.world is not None and sc.world.n_obstacles]
    if not live:
        return out
    circles, boxes, polys = [], [], []
    keep, n_circles = _candidates([scenes[i] for i in live], [poses[i] for i in live])
    for k, i in enumerate(live):
        sc, pose = scenes[i], poses[i]
        nc, nb = len(sc._circles), len(sc._cores)
        circles.append(sc._circles[keep[k, :nc]])
        boxes.append(sc._cores[keep[k, n_circles : n_circles + nb]])
        polys.append(pose.transform(sc._footprint))
    K = max(len(P) for P in polys)
    if any(len(P) != K for P in polys):  # different robots: one at a time
        for i in live:
            out[i] = prism_clearances([scenes[i]], [poses[i]])[0]
        return out
    P = np.stack(polys)  # (L, K, 2)
    C, cvalid = _pad_rows(circles, 3, 0.0)
    B, bvalid = _pad_rows(boxes, 5, 1.0)
    best = np.full(len(live), np.inf)
    if C.shape[1]:
        dc = _polygons_disks(P, C) - BULLET_MARGIN
        best = np.minimum(best, np.where(cvalid, dc, np.inf).min(axis=1))
    if B.shape[1]:
        L, M = B.shape[:2]
        A = np.broadcast_to(P[:, None], (L, M, K, 2)).reshape(L * M, K, 2)
        db = convex_polygon_distance(A, _box_corners(B.reshape(L * M, 5))).reshape(L, M) - 2.0 * BULLET_MARGIN
        best = np.minimum(best, np.where(bvalid, db, np.inf).min(axis=1))
    out[live] = best
    return out


#: The padded obstacles of the last scenes :func:`_candidates` saw (they change only at a build).
_PADDED: dict = {}


def _candidates(scenes: list[AnalyticScene], poses: list[Pose2D]) -> tuple[np.ndarray, int]:
    """Per scene the obstacles :func:`prism_clearances` measures (its culling rule, with the signed
    distances of :meth:`envs.world_map.WorldMap.obstacle_distances` computed for all scenes at
    once, element by element the same arithmetic): ``(L, Nc + Nb)`` masks over the scenes'
    circles padded to ``Nc`` columns, then their boxes, and ``Nc``."""
    key = [(sc.world.circles, sc.world.boxes) for sc in scenes]
    if len(_PADDED.get("key", ())) != len(key) or any(
        a is not c or b is not d for (a, b), (c, d) in zip(_PADDED["key"], key, strict=True)
    ):
        C, cvalid = _pad_rows([c for c, _ in key], 3, 0.0)
        B, bvalid = _pad_rows([b for _, b in key], 5, 1.0)
        _PADDED.update(key=key, C=C, cvalid=cvalid, B=B, bvalid=bvalid)
    C, cvalid, B, bvalid = _PADDED["C"], _PADDED["cvalid"], _PADDED["B"], _PADDED["bvalid"]
    O = np.array([[po.x, po.y] for po in poses])[:, None, :]  # (L, 1, 2)
    dc = np.linalg.norm(O - C[:, :, :2], axis=2) - C[:, :, 2]
    rel = O - B[:, :, :2]
    c, s = np.cos(B[:, :, 4]), np.sin(B[:, :, 4])
    qx = np.abs(rel[..., 0] * c + rel[..., 1] * s) - B[:, :, 2]
    qy = np.abs(-rel[..., 0] * s + rel[..., 1] * c) - B[:, :, 3]
    db = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0)) + np.minimum(np.maximum(qx, qy), 0)
    d = np.concatenate([np.where(cvalid, dc, np.inf), np.where(bvalid, db, np.inf)], axis=1)
    reach = np.array([sc._reach for sc in scenes])[:, None]
    return d - reach - 2.0 * BULLET_MARGIN <= d.min(axis=1, keepdims=True), C.shape[1]


def _polygons_disks(P: np.ndarray, C: np.ndarray) -> np.ndarray:
    """``(L, N)`` signed distance from the convex ccw polygons ``P`` ``(L, K, 2)`` to the disks
    ``C`` ``(L, N, 3)`` (:func:`envs.movers.polygon_circle_distance`, batched)."""
    Vx, Vy = P[:, None, :, 0], P[:, None, :, 1]  # (L, 1, K)
    nxt = np.r_[1 : P.shape[1], 0]
    Ex, Ey = Vx[..., nxt] - Vx, Vy[..., nxt] - Vy
    L2 = Ex * Ex + Ey * Ey
    rx, ry = C[:, :, 0, None] - Vx, C[:, :, 1, None] - Vy  # (L, N, K)
    s = np.clip((rx * Ex + ry * Ey) / L2, 0.0, 1.0)
    dx, dy = rx - s * Ex, ry - s * Ey
    seg = np.sqrt((dx * dx + dy * dy).min(axis=2))
    inside = (Ex * ry - Ey * rx >= 0).all(axis=2)
    return np.where(inside, -seg, seg) - C[:, :, 2]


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
        self._reach = 0.0
        self._prefetched: tuple[Pose2D, float] | None = None

    def prefetch(self, pose: Pose2D, clearance: float) -> None:
        """Keep a clearance already computed at ``pose`` (by :func:`prism_clearances`): the next
        :meth:`clearance` query at that very pose object returns it."""
        self._prefetched = (pose, float(clearance))

    def build(self, world: WorldMap, robot: Shape) -> None:
        """Use the obstacles of ``world`` and the footprint prism of ``robot``."""
        self.world = world
        self._footprint = footprint_polygon(robot)
        self._reach = float(np.linalg.norm(self._footprint, axis=1).max())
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
        pre, self._prefetched = self._prefetched, None
        if pre is not None and pre[0] is pose:
            return pre[1]
        return float(prism_clearances([self], [pose])[0])

    def close(self) -> None:
        self.world = None
