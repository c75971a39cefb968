"""Obstacle memory: recent lidar points kept in the odometry frame and fused with each new scan.

A single scan is a poor world model on a real robot: beams drop out (glass, dark surfaces, a
driver under load), whole scans are lost, scans arrive late and less often than commands, and
people move. The free region built from the scan alone then opens where the sensor said
nothing, and the certificate is only as good as that region. The memory keeps every return for
a while, in the frame the robot's odometry integrates, and hands the free-region extractor the
fused set with, per point, the extra room that what has happened since the point was seen may
need:

* **Fusion.** Every return of every scan is stored with its odometry position, the time the
  scan was taken and the odometry drift bound at that time.
* **Clearing** (how the map follows a changing world). A remembered point is forgotten when the
  two beams of the new scan that bracket its direction both returned, and either a fresh return
  lies within half a beam spacing (at its range) plus the range tolerance of it (it was seen
  again: the fresh return's disk in the free region covers it) or both returned at least as far
  as the point, less the tolerance (the space is now seen to be free: a mover walked away).
  Where beam dropout may happen (declared ``beam_dropout > 0`` or ``scan_blackout > 0``) a
  beam without a return never clears anything: a dropped beam and an open direction look the
  same. So dropped beams and lost scans never open the region; a point the scan cannot confirm
  (occluded, dropped, out of the field of view) stays until it is ``max_age`` old. Without
  declared dropout a beam without a return sees free space out to the range and clears what
  it passes.
* **Empty scans.** A scan with no return at all adds nothing and clears nothing. It counts as
  evidence of open space (for the unseen-space bound below, and for moving at all before the
  first return) only when whole-scan loss is not declared (``scan_blackout == 0``) and the
  memory holds no point within range that the scan should then have returned.
* **Odometry drift.** With a declared relative odometry error ``e`` (each step's measured
  ``dx, dy, dyaw`` within a factor ``[1 - e, 1 + e]`` of the truth), a point seen at time ``s``
  and used at ``t`` lies within ``D(t) - D(s)`` of where the odometry puts it, where ``D`` sums
  per step ``e / (1 - e) (|dx| + |dy| + |dyaw| rho)`` over the measured motion (``rho`` bounds
  the distance of any kept point, which is dropped beyond it): each step's error moves a point by
  at most its translation error plus its rotation error times the point's distance, and the
  steps' rigid maps preserve earlier errors.
* **Moving obstacles.** With a declared bound ``v`` on the speed of anything that moves, a point
  seen at ``s`` may be anywhere within ``v (t_end - s)`` of it when the command being chosen ends
  at ``t_end``; so may anything hidden at time ``s`` (in the shadow of an obstacle, beyond the
  range): every face of the region moves in by ``v (t_end - s_info)``, ``s_info`` the last
  informative scan. These inflations are never capped at the robot's clearance (a region that
  then leaves the robot no room is "invalid" and the robot holds still: it never drives into
  something that could have moved). With ``v > 0`` points are forgotten at ``max_age`` or when
  their inflation passes ``max_inflation``, whichever is first. A point seen again and again
  (a fresh return within a beam gap of it, scan after scan), never farther than ``static_drift``
  from where its chain was first seen, for ``static_after`` seconds, is static (a tree, a
  wall: as the robot moves, the returns slide along such a surface) and needs no movement
  inflation. The guarantee for moving obstacles then assumes that none stays within
  ``static_drift`` of one place for ``static_after`` (0.15 m for 1 s by default: slower than
  0.15 m/s); a person who stands still longer counts as scenery until it moves again.

What the guarantee needs (the memory cannot know it): every obstacle surface in the lidar's line
of sight returns at least one beam of some scan before the robot can reach it, and moving
obstacles stay below the declared speed.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from itertools import accumulate

import numba
import numpy as np

from sos_safety import Pose2D
from sos_safety.qp2d import _njit

from .lidar import LidarScan

#: Slack (m, rad) on the kernels' angular windows: far
#: above the rounding of the frame changes and ``arctan2`` (~1e-14), so no pair within the
#: distance is ever missed.
_WINDOW_SLACK = 1e-9


@dataclass(frozen=True, eq=False)
class FusedPoints:
    """The memory's points for one query, in the body frame of the query pose.

    Attributes:
        points: ``(N, 2)`` obstacle points, body frame.
        ranges: ``(N,)`` the range each was measured at (for the beam-spacing term).
        inflation: ``(N,)`` extra room each needs, m (drift plus movement since it was seen).
        unseen: m every face must move in (movement of what no scan could see), 0 without movers.
        informed: the memory has had at least one informative scan (else nothing is known).
        ages: ``(N,)`` seconds since each point was seen (at the query's ``now``).
    """

    points: np.ndarray
    ranges: np.ndarray
    inflation: np.ndarray
    unseen: float
    informed: bool
    ages: np.ndarray


class ObstacleMemory:
    """Recent returns in the odometry frame (see the module docs for the rules and bounds).

    Args:
        beam_angles: ``(n,)`` the lidar's beam angles in the body frame, increasing.
        beam_spacing: angle between neighbouring beams, rad.
        max_range: the lidar range, m.
        full_circle: the beams cover 360 degrees (the last and first beams are neighbours).
        max_age: seconds a point not seen again is kept.
        mover_speed: declared bound on the speed of moving obstacles, m/s (0: a static world).
        max_inflation: with movers, a point whose movement inflation passes this is forgotten, m.
        odometry_error: declared relative odometry error bound ``e`` in ``[0, 1)``.
        range_tolerance: how much shorter than a point a new return may be and still count as
            seeing it again (noise and bias of the ranges), m.
        trust_empty_scans: an empty scan may count as open space (no whole-scan loss declared).
        trust_no_returns: a beam without a return saw free space to the range (no dropout declared).
        static_after: seconds a point must stay in place to count as static (with movers).
        static_drift: how far (m) from its first sighting a static point's chain may slide.
    """

    def __init__(
        self,
        *,
        beam_angles: np.ndarray,
        beam_spacing: float,
        max_range: float,
        full_circle: bool,
        max_age: float = 2.0,
        mover_speed: float = 0.0,
        max_inflation: float = 0.5,
        odometry_error: float = 0.0,
        range_tolerance: float = 0.02,
        trust_empty_scans: bool = True,
        trust_no_returns: bool = True,
        static_after: float = 1.0,
        static_drift: float = 0.15,
    ):
        self.beam_angles = np.asarray(beam_angles, dtype=float)
        self.beam_spacing, self.max_range = float(beam_spacing), float(max_range)
        self.full_circle = bool(full_circle)
        self.max_age, self.mover_speed = float(max_age), float(mover_speed)
        self.max_inflation = float(max_inflation)
        self.odometry_error, self.range_tolerance = float(odometry_error), float(range_tolerance)
        self.trust_empty_scans = bool(trust_empty_scans)
        self.trust_no_returns = bool(trust_no_returns)
        self.static_after, self.static_drift = float(static_after), float(static_drift)
        # Points farther than this from the robot are dropped (and bound the drift's lever arm).
        self.keep_radius = self.max_range + 1.0
        self.reset()

    def reset(self) -> None:
        """Forget everything (episode start)."""
        self.forget_points()
        self.drift = 0.0  # D(now): the accumulated odometry drift bound
        self.informed_time: float | None = None  # when the last informative scan was taken

    def forget_points(self) -> None:
        """Drop every point, keep the clocks (single-scan perception calls it before each scan)."""
        self._P = np.zeros((0, 2))  # odometry frame
        self._time = np.zeros(0)  # when each point's scan was taken
        self._drift = np.zeros(0)  # D at that time
        self._range = np.zeros(0)  # measured range
        self._anchor = np.zeros((0, 2))  # where (odometry frame) the point's chain was first seen
        self._anchor_time = np.zeros(0)  # and when
        self._slot: tuple | None = None  # where add_scans / query_batch left these (see _Arena)

    # ------------------------------------------------------------------------------------------
    def add_motion(self, measured_increment: np.ndarray) -> None:
        """Account for one step of measured motion ``(dx, dy, dyaw)`` (body frame of the step's
        start) in the drift bound ``D``."""
        e = self.odometry_error
        if e > 0.0:
            dx, dy, dyaw = (abs(float(v)) for v in measured_increment)
            self.drift += e / (1.0 - e) * (dx + dy + dyaw * self.keep_radius)

    def add_scan(self, scan: LidarScan, odom_pose: Pose2D, scan_time: float, drift: float | None = None) -> None:
        """Fuse ``scan``, taken at ``scan_time`` from ``odom_pose`` (odometry frame), where the
        drift bound was ``drift`` (default: the current one)."""
        add_scans([self], [scan], [odom_pose], [scan_time], [drift])

    def _expects_returns(self, odom_pose: Pose2D, scan_time: float) -> bool:
        if not len(self._P):
            return False
        q = odom_pose.inverse().transform(self._P)
        slack = self.mover_speed * (scan_time - self._time) + (self.drift - self._drift)
        return bool(np.any(np.hypot(q[:, 0], q[:, 1]) + slack < self.max_range))

    # ------------------------------------------------------------------------------------------
    def query(self, odom_pose: Pose2D, now: float, t_end: float) -> FusedPoints:
        """The fused points in the body frame of ``odom_pose`` at time ``now``, each with the
        room it needs until ``t_end`` (the end of the command being chosen). Old and far points
        are dropped here."""
        return query_batch([self], [odom_pose], [now], [t_end])[0]

    def __len__(self) -> int:
        return len(self._P)


# ----------------------------------------------------------------------------------------------
# Compiled kernels (:func:`add_scans`, :func:`query_batch`: every world of a batch in one call,
# each by its own memory's rules). They compute every number the numpy statement of these rules
# (the code at commit c76117c, ``tests/envs/obstacle_memory_reference.py``) computes, by the same
# IEEE operations in the same order, so the results are equal to the bit: no fused multiply-adds
# (numba contracts nothing without ``fastmath``), ``math.hypot`` is the C library's ``hypot``, as
# numpy's is. Two things stay with numpy because their rounding is numpy's own: the frame changes
# (matrix products, whose rounding depends on the BLAS kernel: one ``np.matmul`` per memory, as
# before) and the bearings (``np.arctan2`` runs numpy's SIMD arctangent, which differs from the C
# library's in the last bit); the kernels get their results. A distance that only decides a
# comparison is taken with ``sqrt`` and left to ``hypot`` where the two could decide apart.
# The neighbour searches take candidates from bearing cells covering the angular windows of the
# earlier numpy search (``asin(reach / dist)`` about each bearing, the ``_half_angle`` of
# tests/envs/obstacle_memory_reference.py), widened: every pair within the
# distance is among them, and which candidates beyond are looked at changes nothing, as each is
# tested on its distance. A batch's memories get their arrays as views of one buffer per field
# (:class:`_Arena`), which the next batch over them reads in place.
# ----------------------------------------------------------------------------------------------
def _array(dtype, ndim: int, readonly: bool) -> numba.types.Array:
    return numba.types.Array(dtype, ndim, "C", readonly=readonly)


_F1, _F2 = _array(numba.float64, 1, True), _array(numba.float64, 2, True)
_B1, _I1 = _array(numba.boolean, 1, True), _array(numba.int64, 1, True)
_W1, _W2 = _array(numba.float64, 1, False), _array(numba.float64, 2, False)
_WB1, _WI1 = _array(numba.boolean, 1, False), _array(numba.int64, 1, False)

#: No point (an index past any).
_NONE = 1 << 62
#: Columns of the per-world fusion rules given to :func:`_fuse_kernel`.
_BS, _RT, _SD, _A0, _NB, _FULL, _TRUST, _NC = range(8)
#: Columns of the per-world query arguments given to :func:`_query_kernel`.
_NOW, _TEND, _DRIFT, _AGE, _STATIC, _SPEED, _INFL, _KEEP, _FRAME = range(9)


@_njit()
def _hypot_le(x: float, y: float, bound: float) -> bool:
    """``hypot(x, y) <= bound``, as the C library's ``hypot`` decides it: ``sqrt(x x + y y)``
    lies within a few 1e-16 (relative, and 1e-154 absolute where the squares underflow) of it,
    so where it is farther than that from ``bound`` it decides the same; else ``hypot`` does."""
    s = math.sqrt(x * x + y * y)
    m = 1e-12 * abs(bound) + 1e-150
    if s <= bound - m:
        return True
    if s > bound + m:
        return False
    return math.hypot(x, y) <= bound


#: ``asin(x) <= x + _ASIN3 x^3`` on ``[0, 1]`` (the series of ``asin(x) - x`` has positive
#: coefficients summing to ``pi / 2 - 1``): a window bound without the arcsine.
_ASIN3 = 0.5708


@_njit()
def _windows(theta: np.ndarray, x: np.ndarray, y: np.ndarray, reach: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """For points at bearings ``theta`` and positions ``(x, y)`` (scan frame), the bearings
    ``lo .. hi`` (circularly, possibly past +-pi) holding every point within ``reach`` of each:
    the windows ``asin(reach / dist)`` about each bearing, widened (``asin`` bounded by its cubic), ``lo = -inf`` for a
    window over every bearing. No branches: the loop runs in SIMD."""
    for i in range(len(theta)):
        g = reach[i] + _WINDOW_SLACK
        s = math.sqrt(x[i] * x[i] + y[i] * y[i])
        r = g / s
        half = r + _ASIN3 * r * r * r + _WINDOW_SLACK
        every = not (g < s and half < 0.5 * math.pi)  # (NaN too)
        lo[i] = -math.inf if every else theta[i] - half
        hi[i] = math.inf if every else theta[i] + half


@_njit()
def _cell(x: float, inv: float, nc: int) -> int:
    """The bearing cell of ``x`` (radians, ``[-pi, pi]``): ``floor((x + pi) inv)`` clamped to
    ``0 .. nc - 1`` (NaN: 0). Nondecreasing in ``x``, so a bearing in ``[lo, hi]`` has its cell in
    ``[_cell(lo), _cell(hi)]``."""
    c = math.floor((x + math.pi) * inv)
    if c >= nc - 1:
        return nc - 1
    return int(c) if c > 0.0 else 0


@_njit()
def _vcells(lo: float, hi: float, inv: float, nc: int) -> tuple[int, int]:
    """The bearing cells ``first .. last`` that hold every bearing of the window ``lo .. hi`` (of
    :func:`_windows`), circularly, as virtual cells: ``c < 0`` stands for cell ``c + nc`` and
    ``c >= nc`` for ``c - nc`` (the part of the window past -pi or +pi); ``(0, nc - 1)`` for a
    window over every bearing. Exact where the window passes +-pi too: its part there is mapped
    back by ``-+ 2 pi`` before its cell is taken."""
    if lo == -math.inf:
        return 0, nc - 1
    first = _cell(lo + 2.0 * math.pi, inv, nc) - nc if lo < -math.pi else _cell(lo, inv, nc)
    last = _cell(hi - 2.0 * math.pi, inv, nc) + nc if hi > math.pi else _cell(hi, inv, nc)
    return first, last


@_njit()
def _extend(order, start, nc: int, K: int, x, y, to: int, ex, ey, eidx) -> int:
    """Lay the points bucketed by :func:`_bucket` (``order``, ``start``) out in cell order with
    copies of the last ``K`` cells before and of the first ``K`` after (virtual cells ``-K ..
    nc + K - 1``, each window's candidates one contiguous stretch): ``ex, ey`` their positions
    (``x, y`` at index + ``to``), ``eidx`` their indices. Returns how many copies lead."""
    n = start[nc]
    lead = n - start[nc - K]
    e = 0
    for s in range(start[nc - K], n):
        ex[e], ey[e], eidx[e] = x[order[s] + to], y[order[s] + to], order[s]
        e += 1
    for s in range(n):
        ex[e], ey[e], eidx[e] = x[order[s] + to], y[order[s] + to], order[s]
        e += 1
    for s in range(start[K]):
        ex[e], ey[e], eidx[e] = x[order[s] + to], y[order[s] + to], order[s]
        e += 1
    return lead


@_njit()
def _vpos(c: int, start, nc: int, lead: int) -> int:
    """Where virtual cell ``c`` (``-K .. nc + K``) starts in :func:`_extend`'s layout."""
    if c < 0:
        return lead - (start[nc] - start[nc + c])
    if c <= nc:
        return lead + start[c]
    return lead + start[nc] + start[c - nc]


@_njit()
def _reach_cells(w_lo, w_hi, n: int, inv: float, nc: int, first, last) -> int:
    """:func:`_vcells` of the windows ``w_lo[:n], w_hi[:n]`` into ``first, last``; returns how many
    cells the windows reach past +-pi (the copies :func:`_extend` needs)."""
    K = 1
    for i in range(n):
        a, b = _vcells(w_lo[i], w_hi[i], inv, nc)
        first[i], last[i] = a, b
        K = max(K, -a, b - nc + 1)
    return min(K, nc)


@_njit()
def _bucket(theta: np.ndarray, lo: int, hi: int, nc: int, start: np.ndarray, order: np.ndarray, cell: np.ndarray):
    """Counting sort of the points ``lo .. hi - 1`` by bearing cell (``nc`` cells over
    ``[-pi, pi]``): cell ``c`` holds the points ``order[start[c] : start[c + 1]]``, in order."""
    inv = nc / (2.0 * math.pi)
    for c in range(nc + 1):
        start[c] = 0
    for i in range(lo, hi):
        c = _cell(theta[i], inv, nc)
        cell[i - lo] = c
        start[c + 1] += 1
    for c in range(nc):
        start[c + 1] += start[c]
    fill = start[nc + 1 :]  # the next free slot of each cell
    for c in range(nc):
        fill[c] = start[c]
    for i in range(lo, hi):
        c = cell[i - lo]
        order[fill[c]] = i
        fill[c] += 1


@_njit(numba.void(_W2, _I1, _W2, _I1, _F2))
def _add_translations(fresh: np.ndarray, f_off: np.ndarray, q: np.ndarray, o_off: np.ndarray, T: np.ndarray) -> None:
    """Finish the frame changes: ``fresh += (T[w, 0], T[w, 1])`` and ``q += (T[w, 2], T[w, 3])``
    over each world's rows (the ``+ translation`` of :meth:`Pose2D.transform`)."""
    for w in range(len(f_off) - 1):
        tx, ty, ux, uy = T[w, 0], T[w, 1], T[w, 2], T[w, 3]
        for i in range(f_off[w], f_off[w + 1]):
            fresh[i, 0] = fresh[i, 0] + tx
            fresh[i, 1] = fresh[i, 1] + ty
        for i in range(o_off[w], o_off[w + 1]):
            q[i, 0] = q[i, 0] + ux
            q[i, 1] = q[i, 1] + uy


@_njit(numba.void(_B1, _I1, _WI1))
def _count_hits(hits: np.ndarray, beam_off: np.ndarray, counts: np.ndarray) -> None:
    """``counts[w]``: the hit beams of scan ``w`` (its beams ``beam_off[w] .. beam_off[w + 1] - 1``)."""
    for w in range(len(beam_off) - 1):
        c = 0
        for k in range(beam_off[w], beam_off[w + 1]):
            c += hits[k]
        counts[w] = c


@_njit(
    numba.void(
        _F2, _F2, _F1, _F1, _B1, _I1, _I1, _I1, _I1,  # fresh returns, the scans, offsets
        _F2, _F2, _F1, _F1, _F1, _F1, _F2, _F1, _I1, _I1,  # remembered points, offsets
        _F1, _F1, _F2, _I1,  # times, drifts, rules, output offsets
        _W2, _W1, _W1, _W1, _W2, _W1, _WI1,  # the new memories, their lengths
    )
)  # fmt: skip
def _fuse_kernel(
    fresh, pts, theta_p, ranges, hits, range_lo, hit_lo, beam_n, f_off,
    P, q, theta_q, o_time, o_drift, o_range, o_anchor, o_anchor_time, o_off, s_start,
    times, drifts, rules, out_off,
    out_P, out_time, out_drift, out_range, out_anchor, out_anchor_time, n_out,
):  # fmt: skip
    """:func:`add_scans` for the worlds ``w`` of a batch. World ``w`` has the fresh returns
    ``f_off[w] .. f_off[w + 1] - 1`` (``fresh`` odometry frame, ``pts`` and bearings ``theta_p``
    body frame of its scan), its scan's ``beam_n[w]`` beams (``ranges`` from ``range_lo[w]``,
    ``hits`` from ``hit_lo[w]``), the remembered
    points ``o_off[w] ..`` of ``q`` and bearings ``theta_q`` (the scan's body frame) and
    ``s_start[w] ..`` of ``P`` (odometry frame) and their times, drift bounds, ranges and
    chains, the scan's time and drift
    bound, and its memory's rules (row ``w`` of ``rules``, columns ``_BS ..``). Writes each
    world's new memory, the kept points in order and then the fresh ones, from ``out_off[w]``,
    and its length into ``n_out[w]`` (``-1``: the scan's points are not one per hit beam; ``-2``:
    its memory has more beams than the scan, and a remembered point's beams are past the scan's)."""
    W = len(f_off) - 1
    max_nc, n_fresh, n_old = 1, 1, 1
    for w in range(W):
        max_nc = max(max_nc, int(rules[w, _NC]))
        n_fresh = max(n_fresh, f_off[w + 1] - f_off[w])
        n_old = max(n_old, o_off[w + 1] - o_off[w])
    f_start, o_start = np.empty(2 * max_nc + 1, np.int64), np.empty(2 * max_nc + 1, np.int64)
    f_order, o_order = np.empty(n_fresh, np.int64), np.empty(n_old, np.int64)
    cells = np.empty(max(n_fresh, n_old), np.int64)
    n_ext = 3 * max(n_fresh, n_old)
    ex, ey, eidx = np.empty(n_ext), np.empty(n_ext), np.empty(n_ext, np.int64)  # points in cell order, copies
    c_first, c_last = np.empty(max(n_fresh, n_old), np.int64), np.empty(max(n_fresh, n_old), np.int64)
    hit_ranges, reach = np.empty(n_fresh), np.empty(max(n_fresh, n_old))
    w_lo, w_hi = np.empty(max(n_fresh, n_old)), np.empty(max(n_fresh, n_old))
    inherit = np.empty(n_fresh, np.int64)
    keep = np.empty(n_old, np.bool_)
    k_low, near = np.empty(n_old, np.int64), np.empty(n_old, np.int64)
    nx, ny, nt = np.empty(n_old), np.empty(n_old), np.empty(n_old)
    for w in range(W):
        f0, f1, o0, o1 = f_off[w], f_off[w + 1], o_off[w], o_off[w + 1]
        r0_, h0_, nb = range_lo[w], hit_lo[w], beam_n[w]
        nf, no = f1 - f0, o1 - o0
        to_state = s_start[w] - o0  # q index + to_state: the point's index in the state arrays
        bs, rt, sd, a0 = rules[w, _BS], rules[w, _RT], rules[w, _SD], rules[w, _A0]
        n, nc = int(rules[w, _NB]), int(rules[w, _NC])
        inv = nc / (2.0 * math.pi)
        full, trust = rules[w, _FULL] != 0.0, rules[w, _TRUST] != 0.0
        t, drift = times[w], drifts[w]
        # The ranges of the hit beams, in beam order (``scan.hit_ranges``).
        m = 0
        for k in range(nb):
            if hits[h0_ + k]:
                if m < nf:
                    hit_ranges[m] = ranges[r0_ + k]
                m += 1
        if m != nf:
            n_out[w] = -1
            continue
        # Chains (``_inherit``): the nearest remembered point within a beam gap (at the return's
        # range) of each fresh return, the lowest index on a tie, continues its chain if within
        # static_drift of the chain's first sighting.
        for i in range(nf):
            inherit[i] = -1
        if no:
            _bucket(theta_q, o0, o1, nc, o_start, o_order, cells)
            for i in range(nf):
                reach[i] = bs * hit_ranges[i] + rt
            _windows(theta_p[f0:f1], pts[f0:f1, 0], pts[f0:f1, 1], reach[:nf], w_lo[:nf], w_hi[:nf])
            K = _reach_cells(w_lo, w_hi, nf, inv, nc, c_first, c_last)
            lead = _extend(o_order, o_start, nc, K, P[:, 0], P[:, 1], to_state, ex, ey, eidx)
            for i in range(nf):
                p0, p1 = _vpos(c_first[i], o_start, nc, lead), _vpos(c_last[i] + 1, o_start, nc, lead)
                fx, fy, gap = fresh[f0 + i, 0], fresh[f0 + i, 1], reach[i]
                # sqrt(d2) > gap surely where d2 > gap2 (sqrt rounds correctly): most candidates.
                gap2 = gap * gap * (1.0 + 1e-12) if gap > 1e-100 else math.inf
                best, best_j = math.inf, _NONE
                for s in range(p0, p1):
                    dx, dy = fx - ex[s], fy - ey[s]
                    d2 = dx * dx + dy * dy
                    if d2 > gap2:
                        continue
                    d = math.sqrt(d2)
                    if d <= gap and (d < best or (d == best and eidx[s] < best_j)):
                        best, best_j = d, eidx[s]
                if best_j != _NONE:
                    best_j += to_state
                    if _hypot_le(fx - o_anchor[best_j, 0], fy - o_anchor[best_j, 1], sd):
                        inherit[i] = best_j
        # Clearing (``_clear``): a point both of whose beams returned is forgotten when both
        # returned at least as far as it, less the tolerance, or, both hits, a fresh return lies
        # within half a beam gap (at its range) plus the tolerance of it. Its distance decides by
        # ``sqrt`` where that is far enough from the edge, else by ``hypot`` as numpy's.
        for i in range(no):  # (SIMD)
            k_low[i] = int(math.floor((theta_q[o0 + i] - a0) / bs))
        if nb < n and no:  # the beams every remembered point looks up (numpy's indexing would fail)
            past = False
            for i in range(no):
                k0 = k_low[i] % n if full else min(max(k_low[i], 0), n - 1)
                k1 = (k_low[i] + 1) % n if full else min(max(k_low[i] + 1, 0), n - 1)
                past |= k0 >= nb or k1 >= nb
            if past:
                n_out[w] = -2
                continue
        n_near = 0
        half_bs = 0.5 * bs
        for i in range(no):
            keep[i] = True
            k0 = k_low[i]
            k1 = k0 + 1
            if full:
                if not 0 <= k0 < n - 1:
                    k0, k1 = k0 % n, k1 % n
            elif not (k0 >= 0 and k1 <= n - 1):
                continue
            h0, h1 = hits[h0_ + k0], hits[h0_ + k1]
            if not ((h0 or trust) and (h1 or trust)):
                continue
            qx, qy = q[o0 + i, 0], q[o0 + i, 1]
            tol = rt + (drift - o_drift[o0 + to_state + i])
            r0, r1 = ranges[r0_ + k0], ranges[r0_ + k1]
            # seen = r0 >= dist - tol and r1 >= dist - tol, with dist = hypot(qx, qy)
            v = math.sqrt(qx * qx + qy * qy) - tol
            mv = 1e-12 * (abs(v) + 2.0 * abs(tol)) + 1e-150
            if r0 >= v + mv and r1 >= v + mv:
                seen = True
            elif r0 < v - mv or r1 < v - mv:
                seen = False
            else:
                dist = math.hypot(qx, qy)
                seen = r0 >= dist - tol and r1 >= dist - tol
            if seen:
                keep[i] = False
            elif h0 and h1:  # a fresh return near it? (below)
                near[n_near] = i
                n_near += 1
        if n_near:
            _bucket(theta_p, f0, f1, nc, f_start, f_order, cells)
            for k in range(n_near):
                i = o0 + near[k]
                qx, qy = q[i, 0], q[i, 1]
                tol = rt + (drift - o_drift[i + to_state])
                r = half_bs * math.sqrt(qx * qx + qy * qy) + tol
                nx[k], ny[k], nt[k] = qx, qy, theta_q[i]
                reach[k] = r + 1e-12 * (abs(r) + abs(tol)) + 1e-150  # (holds hypot's reach)
            _windows(nt[:n_near], nx[:n_near], ny[:n_near], reach[:n_near], w_lo[:n_near], w_hi[:n_near])
            K = _reach_cells(w_lo, w_hi, n_near, inv, nc, c_first, c_last)
            lead = _extend(f_order, f_start, nc, K, pts[:, 0], pts[:, 1], 0, ex, ey, eidx)
            for k in range(n_near):
                i = near[k]
                qx, qy = q[o0 + i, 0], q[o0 + i, 1]
                tol = rt + (drift - o_drift[o0 + to_state + i])
                # reach = half_bs * hypot(qx, qy) + tol, told from sqrt's where clear of the edge
                reach_ap = half_bs * math.sqrt(qx * qx + qy * qy) + tol
                mr = 1e-12 * (abs(reach_ap) + abs(tol)) + 1e-150
                exact = False
                for s in range(_vpos(c_first[k], f_start, nc, lead), _vpos(c_last[k] + 1, f_start, nc, lead)):
                    dx, dy = qx - ex[s], qy - ey[s]
                    d = math.sqrt(dx * dx + dy * dy)
                    if not d <= reach_ap + mr:
                        continue
                    if d > reach_ap - mr:  # too close to tell: the exact reach
                        if not exact:
                            reach_ap, mr, exact = half_bs * math.hypot(qx, qy) + tol, 0.0, True
                        if not d <= reach_ap:
                            continue
                    keep[i] = False
                    break
        # The new memory: the kept points in order, then the fresh returns.
        o = out_off[w]
        for i in range(no):
            if keep[i]:
                j = o0 + to_state + i
                out_P[o, 0], out_P[o, 1] = P[j, 0], P[j, 1]
                out_time[o], out_drift[o], out_range[o] = o_time[j], o_drift[j], o_range[j]
                out_anchor[o, 0], out_anchor[o, 1], out_anchor_time[o] = (
                    o_anchor[j, 0],
                    o_anchor[j, 1],
                    o_anchor_time[j],
                )
                o += 1
        for i in range(nf):
            out_P[o, 0], out_P[o, 1] = fresh[f0 + i, 0], fresh[f0 + i, 1]
            out_time[o], out_drift[o], out_range[o] = t, drift, hit_ranges[i]
            j = inherit[i]
            if j >= 0:
                out_anchor[o, 0], out_anchor[o, 1], out_anchor_time[o] = (
                    o_anchor[j, 0],
                    o_anchor[j, 1],
                    o_anchor_time[j],
                )
            else:
                out_anchor[o, 0], out_anchor[o, 1], out_anchor_time[o] = fresh[f0 + i, 0], fresh[f0 + i, 1], t
            o += 1
        n_out[w] = o - out_off[w]


@_njit(numba.void(_F2, _F1, _F1, _F1, _F1, _I1, _I1, _F2, _F2, _W2, _W1, _W1, _W1, _WB1, _WI1))
def _query_kernel(Mq, seen, drift, ranges, anchor_time, off, start, args, shift, q, out_range, inflation, age, keep,
                  n_kept):  # fmt: skip
    """:func:`query_batch` for the worlds ``w`` of a batch: points ``off[w] .. off[w + 1] - 1`` of
    ``Mq`` (their odometry positions rotated into the query frame) and ``keep``, ``start[w] ..``
    of the state arrays; row ``w`` of ``args`` the query and the memory's rules (columns
    ``_NOW ..``), with the row of ``shift`` holding the query pose's inverse translation. Writes
    the kept points' body-frame positions, ranges, inflations and ages, compacted per world from
    ``off[w]``, which points are kept, and how many per world."""
    for w in range(len(off) - 1):
        now, t_end, d_now = args[w, _NOW], args[w, _TEND], args[w, _DRIFT]
        max_age, static_after, v = args[w, _AGE] + 1e-9, args[w, _STATIC] - 1e-9, args[w, _SPEED]
        max_inflation, radius = args[w, _INFL], args[w, _KEEP]
        f = int(args[w, _FRAME])
        tx, ty = shift[f, 2], shift[f, 3]
        o, to_state = off[w], start[w] - off[w]
        for i in range(off[w], off[w + 1]):
            j = i + to_state
            s = seen[j]
            a = now - s
            k = a <= max_age
            moving = now - anchor_time[j] < static_after
            if v > 0.0:
                k = k and (not moving or v * (t_end - s) <= max_inflation)
            qx, qy = Mq[i, 0] + tx, Mq[i, 1] + ty
            k = k and _hypot_le(qx, qy, radius)
            keep[i] = k
            if k:
                q[o, 0], q[o, 1] = qx, qy
                out_range[o] = ranges[j]
                inflation[o] = (d_now - drift[j]) + (v * (t_end - s) if moving else 0.0)
                age[o] = a
                o += 1
        n_kept[w] = o - off[w]


@_njit(numba.void(_B1, _I1, _I1, _F2, _F1, _F1, _F1, _F2, _F1, _W2, _W1, _W1, _W1, _W2, _W1))
def _compact(keep, off, start, P, time, drift, ranges, anchor, anchor_time, P_o, time_o, drift_o, ranges_o, anchor_o,
             anchor_time_o):  # fmt: skip
    """The kept points (``keep[off[w] ..]``) of the state arrays (from ``start[w]``) written end to
    end per world from ``off[w]`` (``_keep`` for every memory of a query batch)."""
    for w in range(len(off) - 1):
        o, to_state = off[w], start[w] - off[w]
        for i in range(off[w], off[w + 1]):
            if keep[i]:
                j = i + to_state
                P_o[o, 0], P_o[o, 1], time_o[o], drift_o[o] = P[j, 0], P[j, 1], time[j], drift[j]
                ranges_o[o], anchor_o[o, 0], anchor_o[o, 1], anchor_time_o[o] = (
                    ranges[j],
                    anchor[j, 0],
                    anchor[j, 1],
                    anchor_time[j],
                )
                o += 1


class _Frames:
    """The frame changes of a batch of poses, built as :meth:`Pose2D.transform` of each pose and
    of its inverse build them: ``rot_t[k]`` (``pose.rotation.T``), ``inv_t[k]``
    (``pose.inverse().rotation.T``) and ``shift[k]`` (both translations). The rotations come from
    ``math.cos`` and ``math.sin`` as the pose's do; the inverse translations ``-R^T t`` from one
    stacked numpy product, which runs numpy's product of each pose on its own."""

    def __init__(self, poses: Sequence[Pose2D]):
        trig = []
        for pose in poses:
            yaw = pose.yaw
            c, s, ic, i_s = math.cos(yaw), math.sin(yaw), math.cos(-yaw), math.sin(-yaw)
            trig += (c, -s, s, c, ic, -i_s, i_s, ic)
        rot = np.array(trig).reshape(len(poses), 2, 2, 2)
        self.rot_t, self.inv_t = rot[:, 0].transpose(0, 2, 1), rot[:, 1].transpose(0, 2, 1)
        t = np.array([(pose.x, pose.y) for pose in poses]).reshape(len(poses), 2, 1)
        p = (-rot[:, 0]).transpose(0, 2, 1) @ t  # Pose2D.inverse's translation, -rot.T @ t, pose by pose
        self.shift = np.concatenate([t[:, :, 0], p[:, :, 0]], axis=1)  # (x, y, inverse x, inverse y)
        self.poses = list(poses)
        self.index = {id(pose): k for k, pose in enumerate(self.poses)}

    def find(self, pose: Pose2D) -> int:
        """The index of ``pose`` (this very object) in the batch, or -1."""
        k = self.index.get(id(pose), -1)
        return k if k >= 0 and self.poses[k] is pose else -1


def _scratch(name: str, n: int, dtype=np.float64, cols: int = 0) -> np.ndarray:
    """A reusable buffer of ``n`` elements (``(n, cols)`` rows), kept per thread between calls:
    the temporaries of a batch are about the same each step, and fresh allocations of this
    size cost page faults."""
    bufs = _SCRATCH.__dict__
    size = n * max(cols, 1)
    buf = bufs.get(name)
    if buf is None or buf.size < size:
        buf = bufs[name] = np.empty(max(size, 256) * 3 // 2, dtype=dtype)
    return buf[:size].reshape(n, cols) if cols else buf[:n]


_SCRATCH = threading.local()
#: The frames of the last batch fused (a scan's pose is mostly the next query's).
_LAST_FRAMES = threading.local()


@lru_cache(maxsize=64)
def _cells_for(spacing: float) -> int:
    """Bearing cells of the neighbour searches: about one per beam."""
    return int(min(max(round(2.0 * math.pi / spacing), 16), 4096)) if spacing > 0.0 else 16


def _offsets(counts: list[int]) -> list[int]:
    return [0, *accumulate(counts)]


def _concatenate(name: str, arrays: list[np.ndarray], n: int, cols: int = 0) -> np.ndarray:
    out = _scratch(name, n, cols=cols)
    return np.concatenate(arrays, out=out) if n else out


class _Arena:
    """The state arrays of a batch of memories, end to end in six buffers: memory ``k`` of the
    batch holds the views ``[start[k], start[k] + n[k])`` of them. The next batch over the same
    memories reads the buffers where they are (:func:`_gather`) instead of gathering the arrays."""

    def __init__(self, total: int):
        self.buffers = (np.empty((total, 2)), np.empty(total), np.empty(total), np.empty(total),
                        np.empty((total, 2)), np.empty(total))  # fmt: skip
        self.views: list[tuple[np.ndarray, ...]] = []
        self.start: list[int] = []

    def hand_out(self, memories: Sequence[ObstacleMemory], start: list[int], lengths: list[int]) -> None:
        """Give memory ``k`` the views ``[start[k], start[k] + lengths[k])`` as its state."""
        P, time, drift, ranges, anchor, anchor_time = self.buffers
        views, starts = self.views, self.start
        for m, a, n in zip(memories, start, lengths, strict=False):
            b = a + n
            v = P[a:b], time[a:b], drift[a:b], ranges[a:b], anchor[a:b], anchor_time[a:b]
            for view in v:  # read-only: the next batch reads the buffers in place, never a stale copy
                view.flags.writeable = False
            m._P, m._time, m._drift, m._range, m._anchor, m._anchor_time = v
            m._slot = (self, len(views))
            views.append(v)
            starts.append(a)


def _gather(memories: Sequence[ObstacleMemory], off: list[int]) -> tuple[tuple[np.ndarray, ...], list[int]]:
    """The memories' state arrays ``(P, time, drift, range, anchor, anchor_time)`` in buffers,
    and where each memory's start: the arena they are all still views of, as handed out, or else
    copies end to end (from ``off``)."""
    slot = memories[0]._slot
    if slot is not None:
        arena, start = slot[0], []
        for m in memories:
            slot = m._slot
            if slot is None or slot[0] is not arena:
                break
            v = arena.views[slot[1]]
            if not (m._P is v[0] and m._time is v[1] and m._drift is v[2] and m._range is v[3] and m._anchor is v[4]
                    and m._anchor_time is v[5]):  # fmt: skip
                break
            start.append(arena.start[slot[1]])
        else:
            return arena.buffers, start
    n = off[-1]
    state = (
        _concatenate("P", [m._P for m in memories], n, 2), _concatenate("t", [m._time for m in memories], n),
        _concatenate("d", [m._drift for m in memories], n), _concatenate("r", [m._range for m in memories], n),
        _concatenate("A", [m._anchor for m in memories], n, 2),
        _concatenate("at", [m._anchor_time for m in memories], n),
    )  # fmt: skip
    return state, off


def _rules(mem: ObstacleMemory) -> tuple:
    """Row of :func:`_fuse_kernel`'s rules for ``mem`` (columns ``_BS ..``), kept while its rules
    and its ``beam_angles`` array (the same object: a change in place to it goes unnoticed) stay."""
    key = (mem.beam_spacing, mem.range_tolerance, mem.static_drift, mem.full_circle, mem.trust_no_returns)
    cached = mem.__dict__.get("_rules_row")
    if cached is not None and cached[0] is mem.beam_angles and cached[1] == key:
        return cached[2]
    bs, rt, sd, full, trust = key
    row = (bs, rt, sd, float(mem.beam_angles[0]), len(mem.beam_angles), full, trust, _cells_for(bs))
    mem._rules_row = (mem.beam_angles, key, row)
    return row


def add_scans(
    memories: Sequence[ObstacleMemory],
    scans: Sequence[LidarScan],
    odom_poses: Sequence[Pose2D],
    scan_times: Sequence[float],
    drifts: Sequence[float | None],
) -> None:
    """``memories[i].add_scan(scans[i], odom_poses[i], scan_times[i], drifts[i])`` for every ``i``
    (distinct memories, of any rules), in one compiled pass over all of them. Each memory ends
    exactly as its own ``add_scan`` leaves it (the frame changes stay per memory)."""
    if len({id(m) for m in memories}) != len(memories):
        raise ValueError("add_scans needs distinct memories (fuse a memory's scans in order, one call each)")
    if not len(scans) == len(memories) == len(odom_poses) == len(scan_times) == len(drifts):
        raise ValueError("add_scans needs one scan, pose, time and drift per memory")
    if not memories:
        return
    beam_lo = _offsets([len(scan.hit) for scan in scans])
    hits = _scratch("hits", beam_lo[-1], np.bool_)
    np.concatenate([scan.hit for scan in scans], out=hits)
    n_hits = _scratch("n_hits", len(scans), np.int64)
    _count_hits(hits, np.array(beam_lo, dtype=np.int64), n_hits)
    batch = []
    for k, (mem, scan, pose, t, drift, n_hit) in enumerate(
        zip(memories, scans, odom_poses, scan_times, drifts, n_hits.tolist(), strict=True)
    ):
        drift = mem.drift if drift is None else float(drift)
        if not n_hit:  # not np.any(scan.hit)
            if mem.trust_empty_scans and not mem._expects_returns(pose, t):
                mem.informed_time = t
            continue
        batch.append((mem, scan, pose, float(t), drift, beam_lo[k]))
    if not batch:
        return
    W = len(batch)
    pts = [np.asarray(scan.points, dtype=float) for _, scan, _, _, _, _ in batch]
    old = [mem for mem, _, _, _, _, _ in batch]
    frames = _LAST_FRAMES.frames = _Frames([b[2] for b in batch])
    f_off, o_off = _offsets([len(p) for p in pts]), _offsets([len(m._P) for m in old])
    fresh, q = _scratch("fresh", f_off[-1], cols=2), _scratch("q", o_off[-1], cols=2)
    rules = []
    for k, (mem, scan, _, _, _, _) in enumerate(batch):
        np.matmul(pts[k], frames.rot_t[k], out=fresh[f_off[k] : f_off[k + 1]])  # pose.transform, less the shift
        if o_off[k + 1] > o_off[k]:
            np.matmul(mem._P, frames.inv_t[k], out=q[o_off[k] : o_off[k + 1]])  # pose.inverse().transform, less it
        if len(scan.ranges) != len(scan.hit):
            raise IndexError(f"a scan of {len(scan.ranges)} ranges and {len(scan.hit)} hits")
        rules += _rules(mem)
    f_off_a, o_off_a = np.array(f_off, dtype=np.int64), np.array(o_off, dtype=np.int64)
    _add_translations(fresh, f_off_a, q, o_off_a, frames.shift)
    state, o_start = _gather(old, o_off)
    theta_q = _scratch("theta_q", o_off[-1])
    np.arctan2(q[:, 1], q[:, 0], out=theta_q)
    range_lo = _offsets([len(b[1].ranges) for b in batch])
    ranges = _scratch("ranges", range_lo[-1])
    np.concatenate([b[1].ranges for b in batch], out=ranges, casting="same_kind")
    out_off = [a + b for a, b in zip(f_off, o_off, strict=True)]
    total = out_off[-1]
    arena = _Arena(total)
    n_out = _scratch("n_out", W, np.int64)
    pts_all = _concatenate("pts", pts, f_off[-1], 2)
    theta_p = _scratch("theta_p", f_off[-1])
    np.arctan2(pts_all[:, 1], pts_all[:, 0], out=theta_p)
    _fuse_kernel(
        fresh, pts_all, theta_p, ranges, hits, np.array(range_lo[:-1], dtype=np.int64),
        np.array([b[5] for b in batch], dtype=np.int64), np.array([len(b[1].hit) for b in batch], dtype=np.int64),
        f_off_a, state[0], q, theta_q, *state[1:], o_off_a, np.array(o_start, dtype=np.int64),
        np.array([b[3] for b in batch]), np.array([b[4] for b in batch]), np.array(rules, dtype=float).reshape(W, 8),
        np.array(out_off, dtype=np.int64), *arena.buffers, n_out,
    )  # fmt: skip
    lengths = n_out.tolist()
    if min(lengths) == -2:
        raise IndexError("a remembered point lies in a beam past the scan's last")
    if min(lengths) < 0:
        raise ValueError("a scan's points must be its hit beams' returns, one each")
    arena.hand_out(old, out_off, lengths)
    for k, mem in enumerate(old):
        mem.informed_time = batch[k][3]


def query_batch(
    memories: Sequence[ObstacleMemory],
    odom_poses: Sequence[Pose2D],
    nows: Sequence[float],
    t_ends: Sequence[float],
) -> list[FusedPoints]:
    """``[memories[i].query(odom_poses[i], nows[i], t_ends[i])]``, in one compiled pass over all of
    them (of any rules; a memory given twice is queried twice, in order); each result and each
    memory as its own ``query`` leaves them."""
    W = len(memories)
    if W > 1 and len({id(m) for m in memories}) != W:
        return [
            query_batch([m], [p], [n], [t])[0] for m, p, n, t in zip(memories, odom_poses, nows, t_ends, strict=True)
        ]
    if not W:
        return []
    # The frames of the poses the last fusion saw (mostly these), the others' anew.
    last = getattr(_LAST_FRAMES, "frames", None)
    found = [last.find(pose) for pose in odom_poses] if last is not None else [-1] * W
    if min(found) < 0:
        frames, found = _Frames(odom_poses), list(range(W))
    else:
        frames = last
    off = _offsets([len(m._P) for m in memories])
    N = off[-1]
    Mq = _scratch("Mq", N, cols=2)
    args = []
    for k, (m, now, t_end, f) in enumerate(zip(memories, nows, t_ends, found, strict=True)):
        if off[k + 1] > off[k]:
            np.matmul(m._P, frames.inv_t[f], out=Mq[off[k] : off[k + 1]])  # pose.inverse().transform, less the shift
        args += (now, t_end, m.drift, m.max_age, m.static_after, m.mover_speed, m.max_inflation, m.keep_radius, f)
    state, start = _gather(memories, off)
    off_a, start_a = np.array(off, dtype=np.int64), np.array(start, dtype=np.int64)
    q, ranges, inflation, age = np.empty((N, 2)), np.empty(N), np.empty(N), np.empty(N)
    keep, n_kept = _scratch("keep", N, np.bool_), _scratch("n_kept", W, np.int64)
    _query_kernel(
        Mq, state[1], state[2], state[3], state[5], off_a, start_a, np.array(args, dtype=float).reshape(W, 9),
        frames.shift, q, ranges, inflation, age, keep, n_kept,
    )  # fmt: skip
    kept = n_kept.tolist()
    if kept != [b - a for a, b in zip(off, off[1:], strict=False)]:  # points forgotten: each memory's _keep
        arena = _Arena(N)
        _compact(keep, off_a, start_a, *state, *arena.buffers)
        arena.hand_out(memories, off, kept)
    out = []
    for m, a, n, t_e in zip(memories, off, kept, t_ends, strict=False):
        informed = m.informed_time is not None
        unseen = m.mover_speed * (t_e - m.informed_time) if informed else math.inf
        b = a + n
        fused = object.__new__(FusedPoints)  # FusedPoints(...) less the frozen dataclass's setattr per field
        fused.__dict__.update(points=q[a:b], ranges=ranges[a:b], inflation=inflation[a:b], unseen=unseen,
                              informed=informed, ages=age[a:b])  # fmt: skip
        out.append(fused)
    return out
