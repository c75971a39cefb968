"""Closed-form planar lidar: rays at the lidar height against the world's prisms, in numpy.

Every obstacle of a planar world is a vertical prism, so a horizontal ray at height ``h`` meets
it where the ray's planar line meets the prism's cross-section at ``h``:

* a tree trunk or a mover is a capsule (:mod:`envs.scene`, :mod:`envs.movers`) whose straight
  part spans ``0 <= z <= TRUNK_HEIGHT`` (``MOVER_HEIGHT``): there the section is the disk of
  radius ``r``; above it, ``sqrt(r^2 - (h - TRUNK_HEIGHT)^2)`` (the cap), below the floor likewise;
* a box spans ``0 <= z <= OBSTACLE_HEIGHT``: its section is the oriented rectangle at those
  heights and nothing elsewhere.

Ray ``o + t d`` (``|d| = 1``, ``0 <= t <= R``) against the disk ``|x - c| <= r``: with
``m = o - c``, ``b = m . d``, ``q = |m|^2 - r^2`` the entry is ``t = -b - sqrt(b^2 - q)``,
computed as ``q / (-b + sqrt(b^2 - q))`` (no cancellation when the origin is near the surface);
no hit when ``b^2 < q`` or the disk is behind (``b >= 0``, ``q > 0``). Against a box, the slab
method in the box frame: ``t_near = max_i min((+-h_i - o_i) / d_i)``,
``t_far = min_i max(...)``, a hit when ``t_near <= t_far`` and ``t_far >= 0``. A ray whose
origin lies inside or on a section returns range 0 (a hit). Tangent rays (``b^2 = q``, a ray
along a box face) count as hits at the touching point: the closed set is hit.

How this compares with PyBullet's ``rayTestBatch`` (measured in ``tests/envs/test_raycast.py``)
-------------------------------------------------------------------------------------------
Bullet casts rays against convex shapes with ``btSubsimplexConvexCast`` (its default: "an
approximate but faster ray versus convex intersection algorithm"), a conservative advancement
that stops once the squared distance between the ray point and the shape is below ``1e-4``,
that is within ``BULLET_RAY_TOLERANCE = 1 cm``. Its ray point never enters the shape, so
Bullet's hit ``t_B`` lies between the entry into the shape dilated by 1 cm and the exact entry
``t``; it can report a hit for a ray passing within 1 cm of a shape and miss one that only clips
1 cm of a corner or a rim. On a disk it is exact only for the ray through the centre (the
error is 1.8e-4 m at half the radius off centre and ~1 cm for tangent rays); on box faces it is
usually exact but not always (1-9 % of the face hits of the test's rays differ by more than
1e-6 m, where the cast passed within 1 cm of another shape or a corner on the way).
Bullet's 1 mm collision margins play no part in ray tests.
Rays that start inside a shape are ill-defined in Bullet (from a trunk's centre it sees through the
trunk; from elsewhere inside, range 0); here they return 0.

Batched use: :func:`cast_rays` takes ``W`` origins and padded obstacle arrays ``(W, N, .)``
with masks, so the rays of ``W`` worlds are one numpy call (every ray against every obstacle);
:func:`cast_batch` casts the evenly spaced beams of ``W`` lidars in one compiled pass that
tests each disk only on the beams that can reach it, with the same arithmetic per pair.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numba
import numpy as np

from sos_safety import InputError, Pose2D
from sos_safety.qp2d import RO1, RO2, RO3, W2, _njit

from .lidar import BeamPattern, LidarScan
from .scene import OBSTACLE_HEIGHT, TRUNK_HEIGHT
from .world_map import WorldMap

#: Bullet's ray-convex cast tolerance (``btSubsimplexConvexCast``: squared distance 1e-4), m.
BULLET_RAY_TOLERANCE = 1e-2


def capsule_section_radius(radius: np.ndarray, height: float, length: float) -> np.ndarray:
    """Radius of the section at ``height`` of a vertical capsule of ``radius`` whose straight
    part spans ``0 .. length`` (0 where the plane misses it)."""
    r = np.asarray(radius, dtype=float)
    dz = max(0.0 - height, height - length, 0.0)
    return np.sqrt(np.maximum(r * r - dz * dz, 0.0)) if dz > 0.0 else r.copy()


def _ray_disks(O: np.ndarray, D: np.ndarray, C: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``(W, B)`` nearest entry ``t >= 0`` of the rays ``O[w] + t D[w, b]`` into the disks
    ``C[w, k] = (x, y, r)`` where ``valid[w, k]``; ``inf`` without a hit."""
    mx = O[:, None, 0] - C[:, :, 0]  # (W, N)
    my = O[:, None, 1] - C[:, :, 1]
    r = C[:, :, 2]
    q = mx * mx + my * my - r * r
    b = D[:, :, None, 0] * mx[:, None, :] + D[:, :, None, 1] * my[:, None, :]  # (W, B, N)
    disc = b * b - q[:, None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        root = np.sqrt(disc)
        t = q[:, None, :] / (root - b)  # = -b - root, without cancellation
    inside = q <= 0.0
    t = np.where(inside[:, None, :], 0.0, t)
    ok = valid[:, None, :] & (inside[:, None, :] | ((disc >= 0.0) & (b < 0.0)))
    t = np.where(ok, t, np.inf)
    return t.min(axis=2) if t.shape[2] else np.full(t.shape[:2], np.inf)


def _ray_boxes(O: np.ndarray, D: np.ndarray, Bx: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``(W, B)`` nearest entry ``t >= 0`` into the oriented boxes ``Bx[w, k] = (x, y, hx, hy,
    yaw)`` where ``valid[w, k]`` (slab method in each box's frame); ``inf`` without a hit."""
    c, s = np.cos(Bx[:, :, 4]), np.sin(Bx[:, :, 4])
    rx, ry = O[:, None, 0] - Bx[:, :, 0], O[:, None, 1] - Bx[:, :, 1]
    ox, oy = rx * c + ry * s, -rx * s + ry * c  # origin in the box frame, (W, N)
    dx = D[:, :, None, 0] * c[:, None, :] + D[:, :, None, 1] * s[:, None, :]  # (W, B, N)
    dy = -D[:, :, None, 0] * s[:, None, :] + D[:, :, None, 1] * c[:, None, :]
    near = far = None
    for o, d, h in ((ox, dx, Bx[:, :, 2]), (oy, dy, Bx[:, :, 3])):
        o3, h3 = o[:, None, :], h[:, None, :]
        par = d == 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-h3 - o3) / d, (h3 - o3) / d
        lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
        if par.any():  # a ray parallel to the slab: inside it for all t, or never
            in_slab = np.abs(o3) <= h3
            lo = np.where(par, np.where(in_slab, -np.inf, np.inf), lo)
            hi = np.where(par, np.where(in_slab, np.inf, -np.inf), hi)
        # The first slab's interval is the ray's (max(-inf, lo) is lo, NaN included).
        near, far = (lo, hi) if near is None else (np.maximum(near, lo), np.minimum(far, hi))
    ok = valid[:, None, :] & (near <= far) & (far >= 0.0)
    t = np.where(ok, np.maximum(near, 0.0), np.inf)
    return t.min(axis=2) if t.shape[2] else np.full(t.shape[:2], np.inf)


_I1 = numba.types.Array(numba.int64, 1, "C", readonly=True)


@_njit(
    numba.void(RO2, RO3, RO1, numba.float64, numba.float64, numba.boolean, numba.float64, RO2, _I1, RO2, RO2, _I1, W2)
)
def _cast_kernel(O, D, yaw, angle0, spacing, full, max_range, disks, disk_start, boxes, box_cs, box_start, T):
    """:func:`cast_rays` for ``W`` worlds of evenly spaced beams in one compiled loop: ``T (W, B)``
    the nearest entries (``inf`` without a hit). World ``w``'s disks are rows
    ``disk_start[w]:disk_start[w + 1]`` of ``disks``, its boxes likewise (``box_cs``: their yaws'
    cosines and sines, from numpy as :func:`_ray_boxes` takes them). Each evaluated (ray,
    obstacle) pair uses :func:`_ray_disks`' and :func:`_ray_boxes`' operations in their order, so
    the ranges equal theirs bit for bit. A disk is evaluated only on the beams that can reach it:
    seen from the origin at distance ``s`` a disk of radius ``r`` spans the bearings within
    ``asin(r / s)`` of its centre's, widened by one beam each side (the beam directions carry
    ~1e-16 rad of rounding; ``yaw (W,)`` the headings, ``angle0`` the first beam's body angle,
    ``full`` whether the beams close the circle, else each bearing's other turns are tried too:
    a disk behind may reach both ends of a wide view). Boxes are evaluated on every beam."""
    W, n = T.shape
    two_pi = 2.0 * math.pi
    for w in range(W):
        ox, oy = O[w, 0], O[w, 1]
        for j in range(n):
            T[w, j] = math.inf
        for k in range(disk_start[w], disk_start[w + 1]):
            cx, cy, r = disks[k, 0], disks[k, 1], disks[k, 2]
            mx, my = ox - cx, oy - cy
            dist = math.hypot(mx, my)
            if dist - r > max_range:  # out of reach (as _nearby_disks)
                continue
            q = mx * mx + my * my - r * r
            half = math.asin(min(max(r / max(dist, 1e-300), 0.0), 1.0))
            x = math.atan2(-my, -mx) - yaw[w] + math.pi
            rel = x - two_pi * math.floor(x / two_pi) - math.pi - angle0
            for shift in (-two_pi, 0.0, two_pi):
                if full and shift != 0.0:
                    continue
                c = rel + shift
                lo = int(math.floor((c - half) / spacing)) - 1
                count = int(math.ceil((c + half) / spacing)) + 1 - lo + 1
                if q <= 0.0 or count >= n:  # origin inside, or the disk fills the view
                    lo, count = 0, n
                for i in range(count):
                    b = lo + i
                    if full:
                        b %= n
                    elif b < 0 or b >= n:
                        continue
                    bb = D[w, b, 0] * mx + D[w, b, 1] * my
                    disc = bb * bb - q
                    if q <= 0.0:
                        t = 0.0
                    elif disc >= 0.0 and bb < 0.0:
                        t = q / (math.sqrt(disc) - bb)
                    else:
                        continue
                    if t < T[w, b]:
                        T[w, b] = t
        for k in range(box_start[w], box_start[w + 1]):
            bx, by, hx, hy = boxes[k, 0], boxes[k, 1], boxes[k, 2], boxes[k, 3]
            c, s = box_cs[k, 0], box_cs[k, 1]
            rx, ry = ox - bx, oy - by
            px, py = rx * c + ry * s, -rx * s + ry * c
            gx = max(abs(px) - hx, 0.0)
            gy = max(abs(py) - hy, 0.0)
            if math.hypot(gx, gy) > max_range + 1e-6:  # out of reach (as _nearby_boxes)
                continue
            for b in range(n):
                d0, d1 = D[w, b, 0], D[w, b, 1]
                near, far = -math.inf, math.inf
                for axis in range(2):
                    if axis == 0:
                        o, d, h = px, d0 * c + d1 * s, hx
                    else:
                        o, d, h = py, -d0 * s + d1 * c, hy
                    if d == 0.0:  # parallel to the slab: inside it for all t, or never
                        if abs(o) <= h:
                            lo_t, hi_t = -math.inf, math.inf
                        else:
                            lo_t, hi_t = math.inf, -math.inf
                    else:
                        t1, t2 = (-h - o) / d, (h - o) / d
                        lo_t, hi_t = min(t1, t2), max(t1, t2)
                    if axis == 0:
                        near, far = lo_t, hi_t
                    else:
                        near, far = max(near, lo_t), min(far, hi_t)
                if near <= far and far >= 0.0:
                    t = max(near, 0.0)
                    if t < T[w, b]:
                        T[w, b] = t


def cast_rays(
    origins: np.ndarray,
    directions: np.ndarray,
    max_range: float,
    disks: np.ndarray,
    disk_valid: np.ndarray,
    boxes: np.ndarray,
    box_valid: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Cast ``B`` planar rays from each of ``W`` origins against padded obstacle sets.

    Args:
        origins: ``(W, 2)`` ray origins (world frame).
        directions: ``(W, B, 2)`` unit directions (world frame).
        max_range: ray length ``R``, m.
        disks: ``(W, N, 3)`` rows ``(x, y, r)`` (the sections at the lidar height).
        disk_valid: ``(W, N)`` bool, which rows are real (padding is ignored).
        boxes: ``(W, M, 5)`` rows ``(x, y, hx, hy, yaw)``; ``box_valid``: ``(W, M)``.

    Returns:
        ``ranges`` ``(W, B)`` (``R`` where nothing is hit within ``R``) and ``hit`` ``(W, B)``.
    """
    O = np.asarray(origins, dtype=float)
    D = np.asarray(directions, dtype=float)
    if O.ndim != 2 or O.shape[1] != 2 or D.ndim != 3 or D.shape[0] != len(O) or D.shape[2] != 2:
        raise InputError(f"origins must be (W, 2) and directions (W, B, 2), got {O.shape} and {D.shape}")
    near_disks = _nearby_disks(O, disks, disk_valid, max_range)
    t = np.minimum(
        _ray_disks(O, D, *near_disks),
        _ray_boxes(O, D, *_nearby_boxes(O, boxes, box_valid, max_range)),
    )
    hit = t <= max_range
    return np.where(hit, t, max_range), hit


def _compact(rows: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The kept rows of each world first, padded to the largest count (fewer columns to test)."""
    n = int(keep.sum(axis=1).max()) if keep.size else 0
    order = np.argsort(~keep, axis=1, kind="stable")[:, :n]
    return np.take_along_axis(rows, order[:, :, None], axis=1), np.take_along_axis(keep, order, axis=1)


def _nearby_disks(O, disks, valid, max_range):
    d = np.hypot(disks[:, :, 0] - O[:, None, 0], disks[:, :, 1] - O[:, None, 1]) - disks[:, :, 2]
    return _compact(disks, valid & (d <= max_range))


def _nearby_boxes(O, boxes, valid, max_range):
    """The boxes within ``max_range`` of the origins (distance from the origin to the rectangle,
    with a slack far above its rounding): a box farther away returns no hit within range, so
    leaving it out changes nothing. The forest's long boundary walls are mostly out of reach."""
    c, s = np.cos(boxes[:, :, 4]), np.sin(boxes[:, :, 4])
    rx, ry = O[:, None, 0] - boxes[:, :, 0], O[:, None, 1] - boxes[:, :, 1]
    gx = np.maximum(np.abs(rx * c + ry * s) - boxes[:, :, 2], 0.0)
    gy = np.maximum(np.abs(-rx * s + ry * c) - boxes[:, :, 3], 0.0)
    return _compact(boxes, valid & (np.hypot(gx, gy) <= max_range + 1e-6))


def _pad(rows: Sequence[np.ndarray], cols: int) -> tuple[np.ndarray, np.ndarray]:
    n = max((len(r) for r in rows), default=0)
    out = np.zeros((len(rows), n, cols))
    valid = np.zeros((len(rows), n), dtype=bool)
    for i, r in enumerate(rows):
        out[i, : len(r)] = r
        valid[i, : len(r)] = True
    return out, valid


class AnalyticLidar(BeamPattern):
    """The closed-form counterpart of :class:`envs.lidar.Lidar` (same arguments but the client,
    same beams, same ``scan(pose, rng)`` -> :class:`~envs.lidar.LidarScan`, same noise: one
    ``rng.normal`` draw of ``n_beams`` values per scan, only when ``noise_std > 0``).

    The world is set with :meth:`set_world` and the movers (capsules of ``MOVER_HEIGHT``) with
    :meth:`set_movers`; :func:`scan_batch` casts the scans of several lidars in one call.
    """

    def __init__(
        self,
        *,
        n_beams: int = 360,
        fov: float = 2.0 * math.pi,
        max_range: float = 5.0,
        height: float = 0.2,
        noise_std: float = 0.0,
    ):
        super().__init__(n_beams=n_beams, fov=fov, max_range=max_range, height=height, noise_std=noise_std)
        self._static_disks = np.zeros((0, 3))
        self._boxes = np.zeros((0, 5))
        self._box_cs = np.zeros((0, 2))
        self._mover_disks = np.zeros((0, 3))
        self._prefetched: tuple[Pose2D, np.ndarray, np.ndarray] | None = None

    def prefetch(self, pose: Pose2D, ranges: np.ndarray, hit: np.ndarray) -> None:
        """Keep ranges and hits already cast from ``pose`` (by :func:`cast_batch`): the next
        :meth:`scan` from that very pose object uses them (noise is still drawn there)."""
        self._prefetched = (pose, ranges, hit)

    def set_world(self, world: WorldMap | None) -> None:
        """Use the obstacles of ``world`` (their sections at the lidar height); clears the movers."""
        h = self.height
        if world is None:
            self._static_disks, self._boxes = np.zeros((0, 3)), np.zeros((0, 5))
        else:
            C = world.circles.copy()
            C[:, 2] = capsule_section_radius(C[:, 2], h, TRUNK_HEIGHT)
            self._static_disks = C[C[:, 2] > 0.0]
            self._boxes = world.boxes.copy() if 0.0 <= h <= OBSTACLE_HEIGHT else np.zeros((0, 5))
        # the yaws' cosines and sines :func:`cast_batch` hands its kernel (the boxes do not move)
        self._box_cs = np.column_stack([np.cos(self._boxes[:, 4]), np.sin(self._boxes[:, 4])])
        self._mover_disks = np.zeros((0, 3))

    def set_movers(self, positions: np.ndarray, radius: float, height: float) -> None:
        """Movers at ``positions`` ``(N, 2)``: capsules of ``radius`` whose straight part spans
        ``0 .. height``."""
        P = np.asarray(positions, dtype=float).reshape(-1, 2)
        r = float(capsule_section_radius(np.array(radius), self.height, height))
        self._mover_disks = np.column_stack([P, np.full(len(P), r)]) if r > 0.0 else np.zeros((0, 3))

    @property
    def disks(self) -> np.ndarray:
        """``(N, 3)`` every disk the beams can hit now (trunks, then movers)."""
        return np.concatenate([self._static_disks, self._mover_disks])

    @property
    def boxes(self) -> np.ndarray:
        return self._boxes

    def ray_directions(self, pose: Pose2D) -> np.ndarray:
        """``(n_beams, 2)`` world-frame beam directions at ``pose``."""
        return self._dirs @ pose.rotation.T

    def scan(self, pose: Pose2D, rng: np.random.Generator | None = None) -> LidarScan:
        """Cast all beams from ``pose`` (world frame)."""
        pre, self._prefetched = self._prefetched, None
        if pre is not None and pre[0] is pose:
            return self.finish(pre[1].copy(), pre[2].copy(), rng)
        return scan_batch([self], [pose], [rng])[0]


def cast_batch(lidars: Sequence[AnalyticLidar], poses: Sequence[Pose2D]) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free ``ranges`` and ``hit`` ``(W, n_beams)`` of ``lidars[i]`` from ``poses[i]``, each
    in its own world, in one batched call (all lidars must have the same beam count and range)."""
    if len(lidars) != len(poses):
        raise InputError(f"lidars and poses must have one entry each, got {len(lidars)} and {len(poses)}")
    if not lidars:
        return np.zeros((0, 0)), np.zeros((0, 0), dtype=bool)
    first = lidars[0]
    if any(li.n_beams != first.n_beams or li.max_range != first.max_range for li in lidars[1:]):
        raise InputError("cast_batch needs lidars with the same beam count and range")
    O = np.array([[po.x, po.y] for po in poses])
    D = np.stack([li.ray_directions(po) for li, po in zip(lidars, poses, strict=True)])
    if any(li.fov != first.fov for li in lidars[1:]):
        disks, disk_valid = _pad([li.disks for li in lidars], 3)
        boxes, box_valid = _pad([li.boxes for li in lidars], 5)
        return cast_rays(O, D, first.max_range, disks, disk_valid, boxes, box_valid)
    # One compiled pass over every world: the obstacles of all worlds stacked, each world's
    # rows from its start offset (no padding).
    disks = [li.disks for li in lidars]
    boxes = [li.boxes for li in lidars]
    disk_start = np.zeros(len(lidars) + 1, dtype=np.int64)
    box_start = np.zeros(len(lidars) + 1, dtype=np.int64)
    np.cumsum([len(d) for d in disks], out=disk_start[1:])
    np.cumsum([len(b) for b in boxes], out=box_start[1:])
    all_disks = np.concatenate(disks) if disk_start[-1] else np.zeros((0, 3))
    all_boxes = np.concatenate(boxes) if box_start[-1] else np.zeros((0, 5))
    box_cs = np.concatenate([li._box_cs for li in lidars]) if box_start[-1] else np.zeros((0, 2))
    T = np.empty((len(lidars), first.n_beams))
    full = math.isclose(first.fov, 2 * math.pi)
    yaw = np.array([po.yaw for po in poses])
    _cast_kernel(
        O, D, yaw, float(first.angles[0]), float(first.beam_spacing), full, float(first.max_range),
        np.ascontiguousarray(all_disks, dtype=float), disk_start, np.ascontiguousarray(all_boxes, dtype=float),
        box_cs, box_start, T,
    )  # fmt: skip
    hit = T <= first.max_range
    return np.where(hit, T, first.max_range), hit


def scan_batch(
    lidars: Sequence[AnalyticLidar], poses: Sequence[Pose2D], rngs: Sequence[np.random.Generator | None]
) -> list[LidarScan]:
    """The scans of ``lidars[i]`` from ``poses[i]`` (each with its own world), cast in one
    batched call when all lidars have the same range and beam count; noise from ``rngs[i]``
    in order, as ``lidars[i].scan(poses[i], rngs[i])`` would draw it."""
    if not (len(lidars) == len(poses) == len(rngs)):
        raise InputError(
            f"lidars, poses and rngs must have one entry each, got {len(lidars)}, {len(poses)}, {len(rngs)}"
        )
    if not lidars:
        return []
    first = lidars[0]
    if any(li.n_beams != first.n_beams or li.max_range != first.max_range for li in lidars[1:]):
        return [scan_batch([li], [po], [g])[0] for li, po, g in zip(lidars, poses, rngs, strict=True)]
    ranges, hit = cast_batch(lidars, poses)
    return [li.finish(ranges[i], hit[i], g) for i, (li, g) in enumerate(zip(lidars, rngs, strict=True))]
