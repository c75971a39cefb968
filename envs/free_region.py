"""Convex free regions from a lidar scan, grown around the robot's footprint.

The decomposition of Liu et al. 2017 (DecompUtil) fits a polygon around one path segment of a
*point* robot: an ellipse seeded on the segment, then one half-plane through each remaining
obstacle point, closest first, dropping every point beyond it. The controller here needs more:
the region must contain the robot's whole current footprint, or no command can be certified.
So the seed is the footprint swept along the segment towards the local reference:

1. ``F`` is an outer polygon of the footprint (the polygon itself, or supporting half-planes of
   an ellipse or general set on ``n_directions`` directions).
2. Seed ``S = F (+) [0, t*] d`` with ``d`` the unit vector towards the reference and ``t*`` the
   largest sweep (up to the reference, at most ``seed_length``, backed off by
   ``seed_backoff``) that touches no obstacle point; computed exactly per point from the
   interval of ``s`` with ``p - s d`` in ``F``.
3. Each obstacle point ``p`` is treated as a disk of radius ``m_p = margin + range_p * dphi / 2``
   (the distance a convex surface between two beams can bulge towards the sensor grows with
   the beam spacing ``range_p * dphi``). Disks are taken closest to ``S`` first; for the disk of
   ``p`` with ``q`` its nearest point of ``S``, the face has normal ``n = (p - q) / |p - q|`` and
   offset ``n.p - m_p`` (tangent to the disk, separating it from ``S``: ``S`` lies in
   ``n.x <= n.q``). Every disk lying beyond the new face is dropped; repeat until none is left.
4. Four faces of a box aligned with ``d`` around ``S`` (``box_margin`` beyond it, inside the lidar
   range) bound the region where the scan says nothing.

The margin is never allowed to cut the footprint: when the robot is closer than ``m_p`` to some
points, the disks whose face would cut the shape have their ``m_p`` capped at the robot's
clearance ``d_min`` (of the shape itself, which lies up to ``delta_F`` inside ``F``), so the
robot keeps a region it may stay in or leave, but its clearance cannot shrink below
``min(margin, d_min)`` step after step; every other disk keeps its full margin. The result is
checked: no obstacle point lies inside, and :func:`sos_safety.certify` confirms that the
footprint is contained; ``status`` says what happened (see :class:`FreeRegion`).

The arithmetic runs in compiled kernels (:mod:`envs.free_region_kernels`) that give the numpy
code's results bit for bit; the numpy code below is kept, and used where the kernels cannot
promise that (numpy's products round in a way the kernels do not know, or non-contiguous points).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from sos_safety import GeometryError, InputError, Polygon, Polytope, Shape, certify
from sos_safety.certificates import support_evaluator
from sos_safety.certify import sampling_resolution

from . import free_region_kernels as kernels
from .robots import footprint_polygon

logger = logging.getLogger(__name__)

#: Statuses of :class:`FreeRegion`.
REGION_STATUSES = ("ok", "last_valid", "invalid")

#: A face resting on the footprint keeps this clearance, so that rounding never uncertifies it.
_CONTAIN_PAD = 1e-9


@dataclass(frozen=True, eq=False)
class FreeRegion:
    """A free region in the body frame and how it was obtained.

    Attributes:
        region: the convex polygon ``{x : A x <= b}`` (body frame), always a valid
            :class:`~sos_safety.Polytope`.
        status: ``"ok"`` (extracted from this scan, contains the footprint and no obstacle
            point), ``"last_valid"`` (this scan's region failed its checks; the last valid region
            moved into the current body frame is returned instead and contains the footprint) or
            ``"invalid"`` (neither is usable: the robot overlaps a sensed obstacle). The documented
            stop: ``region`` is then the footprint's outer polygon scaled by one half, which does
            not contain the robot, so :class:`~sos_safety.SafeTwistController` returns the zero
            twist with status ``"unsafe_start"``, never a certified motion.
        seed_length: the sweep ``t*`` of the seed towards the reference, metres.
        n_points: obstacle points that were considered (inside the box).
        footprint_margin: distance from the footprint to the nearest face (``certify`` margin).
        time: extraction wall time, seconds.
    """

    region: Polytope
    status: str
    seed_length: float
    n_points: int
    footprint_margin: float
    time: float


def _sweep_polygon(V: np.ndarray, E: np.ndarray, d: np.ndarray, t: float) -> np.ndarray:
    """Vertices (CCW) of the Minkowski sum of the convex polygon ``V`` (CCW, edges ``E``) and
    ``[0, t d]``.

    Edge ``k`` (from ``v_k`` to ``v_k+1``) moves by ``t d`` when its outward normal faces ``d``;
    each vertex contributes its copies at the ends of its two edges, joined by a segment along
    ``d`` where the two edges disagree. (A few vertices: plain floats, the same IEEE operations
    as the array version, are several times cheaper than numpy calls here.)
    """
    d0, d1 = float(d[0]), float(d[1])
    t = float(t)
    faces = [ey * d0 - ex * d1 >= 0 for ex, ey in E.tolist()]  # outward normal (E_y, -E_x) . d >= 0
    out = []
    before = faces[-1]  # edge k-1, which ends at v_k
    for (vx, vy), face in zip(V.tolist(), faces, strict=True):
        s = t if before else 0.0
        out.append((vx + s * d0, vy + s * d1))
        if before != face:
            s = t if face else 0.0
            out.append((vx + s * d0, vy + s * d1))
        before = face
    return np.array(out)


def _sweep_interval(m: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row of ``m`` (points x faces), the interval ``[lo, hi]`` of ``s`` with ``-s k <= m``
    on every face (empty when ``lo > hi``)."""
    n = len(m)
    pos, neg = k > 1e-12, k < -1e-12
    lo = (-m[:, pos] / k[pos]).max(axis=1) if pos.any() else np.full(n, -np.inf)
    hi = (-m[:, neg] / k[neg]).min(axis=1) if neg.any() else np.full(n, np.inf)
    parallel = ~(pos | neg)
    if parallel.any():  # a face parallel to d is never crossed: outside it, never inside
        out = (m[:, parallel] < 0).any(axis=1)
        lo, hi = np.where(out, np.inf, lo), np.where(out, -np.inf, hi)
    return lo, hi


def _all_columns(M: np.ndarray) -> np.ndarray:
    """``M.all(axis=1)`` for a boolean ``(N, K)`` with few columns, as ``K - 1`` elementwise ands
    (a reduction over a short axis costs several times more)."""
    out = M[:, 0].copy()
    for k in range(1, M.shape[1]):
        out &= M[:, k]
    return out


def _project_to_polygon(P: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest points ``(N, 2)`` on the boundary of convex polygon ``V`` and their distances."""
    Ex = np.concatenate([V[1:, 0], V[:1, 0]]) - V[:, 0]
    Ey = np.concatenate([V[1:, 1], V[:1, 1]]) - V[:, 1]
    inv = 1.0 / (Ex * Ex + Ey * Ey)
    rx = P[:, :1] - V[:, 0]  # (N, K): from each vertex to each point
    ry = P[:, 1:] - V[:, 1]
    t = np.minimum(np.maximum((rx * Ex + ry * Ey) * inv, 0.0), 1.0)
    dx, dy = rx - t * Ex, ry - t * Ey  # from the nearest point of each edge to p
    d2 = dx * dx + dy * dy
    k = np.argmin(d2, axis=1)
    rows = np.arange(len(P))
    D = np.stack([dx[rows, k], dy[rows, k]], axis=1)
    return P - D, np.sqrt(d2[rows, k])


class FreeRegionExtractor:
    """Builds free regions for one robot shape (precomputes its outer polygon).

    Args:
        robot: the sos_safety shape, body frame.
        margin: distance in metres every face keeps from every obstacle point (on top of the
            beam-spacing term); a pose certified on the boundary then does not touch anything
            that the scan can miss between beams.
        beam_spacing: angle between lidar beams, radians (``dphi``; 0 disables the range term).
        max_range: lidar range; the bounding box stays inside this disk.
        seed_length: longest sweep of the seed towards the reference, metres.
        seed_backoff: the sweep stops this far before the first obstacle point it would touch.
        box_margin: the bounding box extends this far beyond the seed, metres (clipped so that
            its corners stay within ``max_range``).
        n_directions: directions of the outer polygon of non-polygonal shapes.
        noise_floor: the cap on margins near the robot never goes below this (metres): with noisy
            ranges a point may lie behind the true surface, so capping at the measured clearance
            alone would let the noise walk the robot closer. Three range-noise deviations.
    """

    def __init__(
        self,
        robot: Shape,
        *,
        margin: float = 0.03,
        beam_spacing: float = 2.0 * math.pi / 360,
        max_range: float = 5.0,
        seed_length: float = 1.5,
        seed_backoff: float = 0.1,
        box_margin: float = 2.0,
        n_directions: int = 24,
        noise_floor: float = 0.0,
    ):
        for name, value, lo in (
            ("margin", margin, 0.0),
            ("noise_floor", noise_floor, 0.0),
            ("beam_spacing", beam_spacing, 0.0),
            ("seed_length", seed_length, 0.0),
            ("seed_backoff", seed_backoff, 0.0),
        ):
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= lo):
                raise GeometryError(f"FreeRegionExtractor {name} must be a finite number >= {lo}, got {value!r}")
        for name, value in (("max_range", max_range), ("box_margin", box_margin)):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise GeometryError(f"FreeRegionExtractor {name} must be a positive finite number, got {value!r}")
        if not isinstance(robot, Shape):
            raise GeometryError(f"robot must be a sos_safety shape, got {type(robot).__name__}")
        self.robot = robot
        self.margin, self.beam_spacing, self.max_range = float(margin), float(beam_spacing), float(max_range)
        self.seed_length, self.seed_backoff, self.box_margin = (
            float(seed_length),
            float(seed_backoff),
            float(box_margin),
        )
        self.noise_floor = float(noise_floor)
        outer = Polygon(footprint_polygon(robot, n_directions))  # F, contains the robot
        self.G, self.h, self.V = outer.normals, outer.offsets, outer.vertices
        self._E = np.roll(self.V, -1, axis=0) - self.V
        # The documented stop: inside the footprint, so the controller can only stop.
        stop = Polytope(self.G, 0.5 * self.h)
        self._stop = (stop, certify(robot, stop).margin)
        self._reach = float(np.hypot(self.V[:, 0], self.V[:, 1]).max()) + self.margin
        # h_A: the support function the controller certifies with (exact for polygons and
        # ellipses, an SOS upper bound otherwise), and delta_F = max (h_F - h_A), how far the
        # outer polygon F pokes out of it (0 for polygons).
        self._support = support_evaluator(robot)
        phi = np.linspace(0.0, 2.0 * math.pi, 1440, endpoint=False)
        dirs = np.stack([np.cos(phi), np.sin(phi)], axis=1)
        self._delta_F = max(float(np.max((dirs @ self.V.T).max(axis=1) - self._support(dirs))), 0.0)
        # certify() checks general shapes on boundary samples less their spacing: keep that much.
        self._pad = sampling_resolution(robot) + _CONTAIN_PAD
        if box_margin + robot.radius >= max_range:
            raise GeometryError("FreeRegionExtractor box_margin + robot radius must be below max_range")
        self._last_valid = None  # (region, world pose of its body frame) of the last valid extraction
        # The compiled path (envs.free_region_kernels): where numpy's roundings are known, and on the
        # layout they were measured on. Work buffers make an extractor not reentrant.
        self._fast = kernels.MODES is not None and all(
            a.dtype == np.float64 and a.flags.c_contiguous for a in (self.G, self.h, self.V)
        )
        K = len(self.V)
        self._F = np.zeros((K, 8))  # rows (V, E, 1 / |E|^2, G, h) of the outer polygon
        self._F[:, :2], self._F[:, 5:7], self._F[:, 7] = self.V, self.G, self.h
        kernels.edge_terms(self._F, K)
        self._par = np.array(
            [self.margin, self._reach, self.seed_length, self.seed_backoff, self.box_margin, self.max_range,
             0.5 * self.beam_spacing, 0.0]
        )  # fmt: skip
        self._par_faces = np.array([self._reach, self._delta_F, self.noise_floor, self._pad, 2.0])
        self._S, self._box = np.empty((2 * K, 5)), np.empty((4, 3))
        self._capacity = -1
        self._reserve(512)

    def _reserve(self, n: int) -> None:
        """Work buffers of the kernels for ``n`` points (grown by doubling)."""
        n = max(n, 2 * self._capacity, 1)
        self._capacity = n
        self._rows, self._normals, self._key = np.empty((n, 8)), np.empty((n, 2)), np.empty(n)
        self._rem = np.empty(n, dtype=np.int64)
        self._zeros = np.zeros(n)

    def reset(self) -> None:
        """Forget the last valid region (call at episode start)."""
        self._last_valid = None

    # ------------------------------------------------------------------------------------------
    def sweep_length(self, points: np.ndarray, d: np.ndarray, limit: float) -> float:
        """Largest ``t <= limit`` such that the sweep ``F (+) [0, t] d`` comes no closer than
        ``margin`` to any point it approaches, minus the back-off.

        For each point, ``s`` in ``[lo, hi]`` is when ``p - s d`` lies in ``F`` grown by the
        margin; the sweep must stop at ``lo`` if ``lo > 0``. A point already within the margin
        (``lo <= 0``) blocks only when the sweep would reach it, at the ``lo`` of ``F`` itself.
        """
        if limit <= 0 or len(points) == 0:
            return max(limit, 0.0)
        # Only points in the corridor that F grown by the margin sweeps through can stop it.
        e = np.array([-d[1], d[0]])
        along, side = points @ d, points @ e
        width = self.V @ e
        corridor = (side <= width.max() + self.margin) & (side >= width.min() - self.margin)
        corridor &= (along >= -self._reach) & (along <= limit + self._reach)
        points = points[corridor]
        if len(points) == 0:
            return float(limit)
        k = self.G @ d  # (K,)
        m = self.h[None, :] - points @ self.G.T  # h - g.p, (N, K): p - s d in F iff -s k <= m
        lo_F, hi_F = _sweep_interval(m, k)
        lo_c, hi_c = _sweep_interval(m + self.margin, k)
        block = np.where(lo_c > 0, lo_c, np.where(lo_F > 0, lo_F, np.inf))
        block = np.where((lo_c <= hi_c) & (hi_c >= 0), block, np.inf)
        block = np.where((lo_c <= 0) & ~((lo_F <= hi_F) & (lo_F > 0)), np.inf, block)
        t_hit = float(block.min())
        return float(np.clip(min(t_hit - self.seed_backoff, limit), 0.0, limit))

    def build(
        self,
        points: np.ndarray,
        target: np.ndarray,
        ranges: np.ndarray | None = None,
        inflation: np.ndarray | None = None,
        unseen: float = 0.0,
    ) -> tuple[Polytope, float, int]:
        """The region for obstacle ``points`` (body frame) and the reference position ``target``.

        ``inflation`` (per point, m) and ``unseen`` (m, every face) are extra room that is never
        capped at the robot's clearance (what may have moved or drifted since a point was seen,
        :mod:`envs.obstacle_memory`): a face they push into the robot leaves a region that does
        not contain it, and :meth:`extract` reports that.

        Returns ``(region, seed_length, n_points_considered)``. Points inside the footprint (the
        robot overlaps them) cannot be separated and are ignored here; :meth:`extract` reports
        such a region as not valid.
        """
        P = np.asarray(points, dtype=float).reshape(-1, 2)
        if self._fast and P.flags.c_contiguous:
            return self._build_fast(P, target, ranges, inflation, unseen)
        return self._build_numpy(P, target, ranges, inflation, unseen)

    def _build_fast(self, P: np.ndarray, target, ranges, inflation, unseen: float) -> tuple[Polytope, float, int]:
        """:meth:`build` by the kernels (``P``: C-contiguous ``(N, 2)`` float64): the same results."""
        n = len(P)
        if n > self._capacity:
            self._reserve(n)
        target = np.ascontiguousarray(target, dtype=float).reshape(2)
        ranges = np.hypot(P[:, 0], P[:, 1]) if ranges is None else np.ascontiguousarray(ranges, dtype=float).ravel()
        extra = self._zeros[:n] if inflation is None else np.ascontiguousarray(inflation, dtype=float).ravel()
        if len(ranges) != n or len(extra) != n:
            raise InputError(f"{n} points but {len(ranges)} ranges and {len(extra)} inflations")
        par, modes, rows, normals, box, key = self._par, kernels.MODES, self._rows, self._normals, self._box, self._key
        par[7] = unseen
        t, n_box, k = kernels.seed_and_points(
            P, ranges, extra, target, self._F, par, modes, self._S, box, rows, normals
        )
        if k == 0:
            return Polytope._trusted(box[:, :2].copy(), box[:, 2].copy()), t, n_box
        support = self._support(normals[:k])  # the shape's own evaluator, as in the numpy code
        A, b = kernels.faces(rows, normals, support, k, self._F, box, self._par_faces, modes, key, self._rem)
        if not len(b):  # tied keys: np.argsort orders them, as in the numpy code
            A, b = kernels.greedy_faces(np.argsort(key[:k]), rows, normals, box, modes, self._rem)
        return Polytope._trusted(A, b), t, n_box

    def _build_numpy(self, P: np.ndarray, target, ranges, inflation, unseen: float) -> tuple[Polytope, float, int]:
        """:meth:`build` in numpy (the code the kernels reproduce)."""
        target = np.asarray(target, dtype=float).reshape(2)
        r = np.hypot(*target)
        d = target / r if r > 1e-9 else np.array([1.0, 0.0])
        if ranges is None:
            ranges = np.hypot(P[:, 0], P[:, 1])
        m_p = self.margin + 0.5 * self.beam_spacing * np.asarray(ranges, dtype=float).reshape(-1)
        extra = np.zeros(len(P)) if inflation is None else np.asarray(inflation, dtype=float).reshape(-1)
        t = self.sweep_length(P, d, min(r, self.seed_length))
        S = _sweep_polygon(self.V, self._E, d, t) if t > 1e-9 else self.V

        # Bounding box aligned with d around S, its corners inside the lidar disk.
        d0, d1 = float(d[0]), float(d[1])
        box_dirs = np.array([[d0, d1], [-d0, -d1], [-d1, d0], [d1, -d0]])  # d, -d, e, -e with e = d rotated
        h_S = (box_dirs @ S.T).max(axis=1)
        reach = np.hypot(max(h_S[0], h_S[1]), max(h_S[2], h_S[3]))
        grow = min(self.box_margin, max((self.max_range - 1e-3 - reach) / math.sqrt(2.0), 0.0))
        box_b = h_S + grow - unseen

        # Only disks that reach into the box matter.
        inside_box = _all_columns(P @ box_dirs.T - (m_p + extra)[:, None] < box_b[None, :])
        P, m_p, extra = P[inside_box], m_p[inside_box], extra[inside_box]
        in_F = _all_columns(P @ self.G.T <= self.h[None, :])
        if in_F.any():
            P, m_p, extra = P[~in_F], m_p[~in_F], extra[~in_F]
        faces_A, faces_b = [box_dirs], [box_b]
        if len(P):
            Q, dist = _project_to_polygon(P, S)
            touching = dist < 1e-9  # on the seed's boundary: no usable normal, treat as overlap
            if touching.any():
                P, m_p, extra, Q, dist = P[~touching], m_p[~touching], extra[~touching], Q[~touching], dist[~touching]
        if len(P):
            N = (P - Q) / dist[:, None]
            proj = np.einsum("ij,ij->i", N, P)
            h_A = self._support(N) + self._pad  # a face never comes closer to the shape
            # A robot already closer than its margin to some points: the disks of the points whose
            # face would cut the shape get their margin capped at the robot's current clearance
            # c (of the shape itself, which lies up to delta_F inside F). No face then rests
            # on the robot at a tilt, which would let it slide along and creep closer step after
            # step: its clearance cannot shrink below min(margin, c). Points farther away keep
            # their full margin (the protection against what the scan misses between beams).
            cut = proj - m_p < h_A
            if np.any(cut):
                near = np.einsum("ij,ij->i", P, P) <= (self._reach + m_p.max()) ** 2
                c = _project_to_polygon(P[near], self.V)[1].min() + self._delta_F if np.any(near) else np.inf
                m_p = np.where(cut, np.minimum(m_p, max(c, self.noise_floor)), m_p)
            reach = m_p + extra  # each disk's full radius
            remaining = np.argsort(dist - reach)  # disks closest to the seed first
            chosen, offsets = [], []
            # The face arithmetic on plain floats (the same IEEE operations as on numpy scalars).
            proj_l, m_l, h_l, extra_l = proj.tolist(), m_p.tolist(), h_A.tolist(), extra.tolist()
            while remaining.size:
                i = int(remaining[0])
                # The margin never cuts the shape; the uncapped extra may (then extract() fails it).
                off = max(proj_l[i] - m_l[i], h_l[i]) - extra_l[i]
                chosen.append(i)
                offsets.append(off)
                rest = remaining[1:]
                # Drop disks beyond the face (P[rest] as one contiguous block: the same product).
                keep = np.take(P, rest, axis=0) @ N[i] - np.take(reach, rest) < off - 1e-12
                remaining = rest[keep]
            faces_A.append(N[chosen])
            faces_b.append(np.array(offsets))
        A = np.vstack(faces_A)
        b = np.concatenate(faces_b)
        # Unit normals, finite, bounded by the box; extract() certifies that it holds the robot.
        return Polytope._trusted(A, b), t, int(inside_box.sum())

    def extract(
        self,
        points: np.ndarray,
        target: np.ndarray,
        ranges: np.ndarray | None = None,
        world_pose=None,
        inflation: np.ndarray | None = None,
        unseen: float = 0.0,
        reuse_last_valid: bool = True,
    ) -> FreeRegion:
        """Build and check the region; fall back to the last valid one if the check fails.

        Args:
            points: ``(N, 2)`` obstacle points in the body frame (lidar hits).
            target: the local reference position in the body frame (the seed's direction).
            ranges: ``(N,)`` measured ranges of the points (default ``|p|``), for the beam term.
            world_pose: the robot's world :class:`~sos_safety.Pose2D`; needed to keep and reuse
                the last valid region across steps (without it there is no fallback).
            inflation, unseen: uncapped extra room per point and on every face, m (see
                :meth:`build`); ``unseen = inf`` means nothing is known yet: "invalid".
            reuse_last_valid: fall back to the last valid region (a static world's region stays
                free; with moving obstacles it does not, and the robot must stop instead).
        """
        t0 = time.perf_counter()
        P = np.asarray(points, dtype=float).reshape(-1, 2)
        if not math.isfinite(unseen):
            stop, stop_margin = self._stop
            return FreeRegion(stop, "invalid", 0.0, len(P), stop_margin, time.perf_counter() - t0)
        fast = self._fast and P.flags.c_contiguous
        build = self._build_fast if fast else self._build_numpy
        region, seed, n = build(P, target, ranges, inflation, unseen)
        cert = certify(self.robot, region)
        if fast:
            no_point_inside = not kernels.any_point_inside(P, region.A, region.b, -1e-9, kernels.MODES)
        else:
            no_point_inside = not np.any(region.contains(P, tol=-1e-9))
        if cert.contained and no_point_inside:
            if world_pose is not None:
                self._last_valid = (region, world_pose)  # moved into a new frame only when needed
            return FreeRegion(region, "ok", seed, n, cert.margin, time.perf_counter() - t0)
        if reuse_last_valid and self._last_valid is not None and world_pose is not None:
            last_region, last_pose = self._last_valid
            last = last_region.transform(world_pose.relative_to(last_pose))
            last_cert = certify(self.robot, last)
            if last_cert.contained:
                logger.debug("free region failed its check; reusing the last valid region")
                return FreeRegion(last, "last_valid", seed, n, last_cert.margin, time.perf_counter() - t0)
        logger.debug("no valid free region: the robot overlaps the scan (footprint margin %.3g m)", cert.margin)
        stop, stop_margin = self._stop
        return FreeRegion(stop, "invalid", seed, n, stop_margin, time.perf_counter() - t0)
