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

import math

import numba
import numpy as np

from sos_safety import ConfigError, InputError, Pose2D, Shape
from sos_safety.qp2d import RO1, RO2, RO3, W1, _njit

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


_I1 = numba.types.Array(numba.int64, 1, "C", readonly=True)


@_njit()
def _origin_box_distance(ox, oy, cores, k):
    """Signed distance of ``(ox, oy)`` to box ``k`` (:meth:`WorldMap.obstacle_distances`' formula)."""
    rx, ry = ox - cores[k, 0], oy - cores[k, 1]
    c, s = cores[k, 4], cores[k, 5]
    qx = abs(rx * c + ry * s) - cores[k, 2]
    qy = abs(-rx * s + ry * c) - cores[k, 3]
    return math.hypot(max(qx, 0.0), max(qy, 0.0)) + min(max(qx, qy), 0.0)


@_njit()
def _sat_gap_one(A, B):
    """:func:`_sat_gap` of one pair of ccw polygons."""
    L = A.shape[0]
    out = -math.inf
    for j in range(L):
        ex, ey = A[(j + 1) % L, 0] - A[j, 0], A[(j + 1) % L, 1] - A[j, 1]
        nx, ny = ey, -ex
        norm = math.sqrt(nx * nx + ny * ny)
        nx, ny = nx / norm, ny / norm
        h = nx * A[j, 0] + ny * A[j, 1]
        low = math.inf
        for i in range(B.shape[0]):
            low = min(low, nx * B[i, 0] + ny * B[i, 1])
        out = max(out, low - h)
    return out


@_njit()
def _segment_distance_one(P, A):
    """:func:`_segment_distances` of one pair: the least distance from the points ``P`` to the
    edges of the closed polygon ``A``."""
    L = A.shape[0]
    best = math.inf
    for j in range(L):
        ex, ey = A[(j + 1) % L, 0] - A[j, 0], A[(j + 1) % L, 1] - A[j, 1]
        L2 = ex * ex + ey * ey
        for i in range(P.shape[0]):
            rx, ry = P[i, 0] - A[j, 0], P[i, 1] - A[j, 1]
            t = min(max((rx * ex + ry * ey) / L2, 0.0), 1.0)
            dx, dy = rx - t * ex, ry - t * ey
            best = min(best, math.sqrt(dx * dx + dy * dy))
    return best


@_njit(numba.void(RO2, _I1, RO2, RO2, _I1, RO2, RO3, _I1, RO1, W1))
def _clearance_kernel(origins, poly_start, polys, circles, circle_start, cores, core_corners, core_start, reach, out):
    """:func:`prism_clearances` of ``W`` scenes in one compiled pass: scene ``w``'s footprint
    (world frame, ccw) is rows ``poly_start[w]:poly_start[w + 1]`` of ``polys``, its circles
    and box cores (``(x, y, hx, hy, cos yaw, sin yaw)`` with their corners) likewise; ``origins``
    the poses' positions. Every distance is the numpy functions' operations in their order
    (:func:`envs.movers.polygon_circle_distance`, :func:`convex_polygon_distance`), so the
    clearance equals :meth:`AnalyticScene.obstacle_clearances`' minimum bit for bit; the origin's
    distances that the culling compares are :meth:`envs.world_map.WorldMap.obstacle_distances`'."""
    m = BULLET_MARGIN
    for w in range(origins.shape[0]):
        ox, oy = origins[w, 0], origins[w, 1]
        p0, p1 = poly_start[w], poly_start[w + 1]
        K = p1 - p0
        c0, c1, b0, b1 = circle_start[w], circle_start[w + 1], core_start[w], core_start[w + 1]
        # The origin's signed distance to every obstacle, and the least one (the culling bound).
        d_min = math.inf
        for k in range(c0, c1):
            dx, dy = ox - circles[k, 0], oy - circles[k, 1]
            d_min = min(d_min, math.sqrt(dx * dx + dy * dy) - circles[k, 2])
        for k in range(b0, b1):
            d_min = min(d_min, _origin_box_distance(ox, oy, cores, k))
        best = math.inf
        for k in range(c0, c1):
            dx, dy = ox - circles[k, 0], oy - circles[k, 1]
            if math.sqrt(dx * dx + dy * dy) - circles[k, 2] - reach[w] - 2.0 * m > d_min:
                continue
            cx, cy = circles[k, 0], circles[k, 1]
            seg2, inside = math.inf, True
            for j in range(K):
                vx, vy = polys[p0 + j, 0], polys[p0 + j, 1]
                nx, ny = polys[p0 + (j + 1) % K, 0], polys[p0 + (j + 1) % K, 1]
                ex, ey = nx - vx, ny - vy
                rx, ry = cx - vx, cy - vy
                t = min(max((rx * ex + ry * ey) / (ex * ex + ey * ey), 0.0), 1.0)
                qx, qy = rx - t * ex, ry - t * ey
                seg2 = min(seg2, qx * qx + qy * qy)
                inside = inside and ex * ry - ey * rx >= 0
            seg = math.sqrt(seg2)
            best = min(best, (-seg if inside else seg) - circles[k, 2] - m)
        for k in range(b0, b1):
            if _origin_box_distance(ox, oy, cores, k) - reach[w] - 2.0 * m > d_min:
                continue
            B = core_corners[k]
            gap = max(_sat_gap_one(polys[p0:p1], B), _sat_gap_one(B, polys[p0:p1]))
            if gap > 0.0:
                d = min(_segment_distance_one(polys[p0:p1], B), _segment_distance_one(B, polys[p0:p1]))
            else:
                d = gap
            best = min(best, d - 2.0 * m)
        out[w] = best

def prism_clearances(scenes: list[AnalyticScene], poses: list[Pose2D]) -> np.ndarray:
    """``(W,)`` :meth:`AnalyticScene.clearance` of ``scenes[i]`` at ``poses[i]``, in one batch.

    Only the obstacles that can be nearest are measured: with ``d_k`` the pose origin's signed
    distance to obstacle ``k`` (the origin is inside the prism) and ``rho`` the prism's
    circumradius, the prism lies in the disk of radius ``rho`` about the origin, so its clearance
    to ``k`` is at least ``d_k - rho - 2 m`` (margins ``m``; a box's core is inside the box),
    while the clearance to the obstacle of the least ``d_j`` is at most ``d_j`` (the origin is
    in the prism; the core is within ``m sqrt 2`` of the box). An obstacle with
    ``d_k - rho - 2 m > min_j d_j`` is therefore skipped: the minimum is the same.

    One compiled pass over all scenes (:func:`_clearance_kernel`), with the obstacles of the
    scenes stacked once per set of worlds (they change only at a build).
    """
    W = len(scenes)
    out = np.full(W, np.inf)
    live = [i for i, sc in enumerate(scenes) if sc.world is not None and sc.world.n_obstacles]
    if not live:
        return out
    stacked = _stacked([scenes[i] for i in live])
    polys = [poses[i].transform(scenes[i]._footprint) for i in live]
    poly_start = np.zeros(len(live) + 1, dtype=np.int64)
    np.cumsum([len(P) for P in polys], out=poly_start[1:])
    origins = np.array([[poses[i].x, poses[i].y] for i in live])
    best = np.empty(len(live))
    _clearance_kernel(origins, poly_start, np.concatenate(polys), *stacked, best)
    out[live] = best
    return out


#: The stacked obstacles of the last scenes :func:`_stacked` saw, keyed by their arrays.
_STACKED: dict = {}


def _stacked(scenes: list[AnalyticScene]) -> tuple:
    """The kernel's obstacle arguments for ``scenes``: circles, box cores (with cos, sin) and
    their corners stacked, with each scene's start rows, and the scenes' reaches."""
    if len(scenes) == 1:  # a scene's own arrays (the contact check's queries between steps)
        return scenes[0]._kernel_args
    key = [(sc._circles, sc._cores) for sc in scenes]
    cached = _STACKED.get("key")
    if cached is None or len(cached) != len(key) or any(
        a is not c or b is not d for (a, b), (c, d) in zip(cached, key, strict=True)
    ):
        circle_start = np.zeros(len(scenes) + 1, dtype=np.int64)
        core_start = np.zeros(len(scenes) + 1, dtype=np.int64)
        np.cumsum([len(c) for c, _ in key], out=circle_start[1:])
        np.cumsum([len(b) for _, b in key], out=core_start[1:])
        circles = np.concatenate([c for c, _ in key]).reshape(-1, 3)
        cores = np.concatenate([b for _, b in key]).reshape(-1, 5)
        args = (np.ascontiguousarray(circles), circle_start, *_core_rows(cores), core_start)
        _STACKED.update(key=key, args=(*args, np.array([sc._reach for sc in scenes])))
    return _STACKED["args"]


def _core_rows(cores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The kernel's rows of box cores ``(x, y, hx, hy, cos yaw, sin yaw)`` and their corners."""
    cores6 = np.column_stack([cores[:, :4], np.cos(cores[:, 4]), np.sin(cores[:, 4])])
    corners = _box_corners(cores) if len(cores) else np.zeros((0, 4, 2))
    return np.ascontiguousarray(cores6), np.ascontiguousarray(corners)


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
        self._kernel_args = (
            np.ascontiguousarray(self._circles), np.array([0, len(self._circles)], dtype=np.int64),
            *_core_rows(cores), np.array([0, len(cores)], dtype=np.int64), np.array([self._reach]),
        )  # fmt: skip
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
