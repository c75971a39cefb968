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
from dataclasses import dataclass

import numpy as np

from sos_safety import Pose2D

from .lidar import LidarScan

#: Slack (m, rad) on the angular windows of :func:`_pairs_within_angle`: far above the rounding
#: of the frame changes and ``arctan2`` (~1e-14), so no pair within the distance is ever missed.
_WINDOW_SLACK = 1e-9


def _half_angle(reach: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Half-width of the bearings a point at distance ``reach`` from a point at ``dist`` from the
    origin can have (``asin(reach / dist)``, widened by the slack); ``pi`` (every bearing) where
    the disk of radius ``reach`` holds the origin."""
    g = reach + _WINDOW_SLACK
    every = g >= dist
    with np.errstate(divide="ignore", invalid="ignore"):
        half = np.arcsin(np.where(every, 0.0, g / np.where(every, 1.0, dist))) + _WINDOW_SLACK
    return np.where(every, np.pi, half)


def _pairs_within_angle(theta_a: np.ndarray, half_a: np.ndarray, theta_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``(ia, ib)``, grouped by ``ia`` in increasing order: every ``b`` whose bearing
    ``theta_b`` (in ``[-pi, pi]``) lies within ``half_a[ia]`` of ``theta_a[ia]``, circularly; a
    half-width of ``pi / 2`` or more takes every ``b``.

    Lidar points are angularly ordered, so this replaces a KD-tree: every point within ``g`` of a
    point at distance ``s > g`` from the origin lies within ``asin(g / s)`` of its bearing, and the
    candidate pairs are a superset of the pairs within ``g`` (the caller tests the distances)."""
    nb = len(theta_b)
    if nb == 0 or len(theta_a) == 0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    order = np.argsort(theta_b, kind="stable")
    s = theta_b[order]
    ext = np.concatenate([s - 2.0 * np.pi, s, s + 2.0 * np.pi])  # windows that wrap around +-pi
    every = half_a >= 0.5 * np.pi  # a window this wide could meet a point twice: take all once
    lo = np.where(every, nb, np.searchsorted(ext, theta_a - half_a, side="left"))
    hi = np.where(every, 2 * nb, np.searchsorted(ext, theta_a + half_a, side="right"))
    count = hi - lo
    ia = np.repeat(np.arange(len(theta_a)), count)
    pos = lo[ia] + np.arange(len(ia)) - np.repeat(np.cumsum(count) - count, count)
    return ia, order[pos % nb]


def _distances(ax: np.ndarray, ay: np.ndarray, bx: np.ndarray, by: np.ndarray) -> np.ndarray:
    """Distances between the points ``(ax, ay)`` and ``(bx, by)`` (coordinate arrays: 1-D indexing is
    far cheaper than rows of an ``(N, 2)`` array), with the arithmetic of
    :class:`scipy.spatial.cKDTree`'s queries (``sqrt(dx * dx + dy * dy)``), to the bit."""
    dx, dy = ax - bx, ay - by
    return np.sqrt(dx * dx + dy * dy)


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
        drift = self.drift if drift is None else float(drift)
        if not np.any(scan.hit):
            if self.trust_empty_scans and not self._expects_returns(odom_pose, scan_time):
                self.informed_time = scan_time
            return
        pts = scan.points
        fresh = odom_pose.transform(pts)
        anchor, anchor_time = fresh.copy(), np.full(len(pts), scan_time)
        if len(self._P):
            q = odom_pose.inverse().transform(self._P)  # the remembered points in the scan's body frame
            theta_q = np.arctan2(q[:, 1], q[:, 0])
            self._inherit(fresh, scan, anchor, anchor_time, q, theta_q)
            self._clear(scan, drift, q, theta_q)
        self._anchor = np.vstack([self._anchor, anchor])
        self._anchor_time = np.concatenate([self._anchor_time, anchor_time])
        self._P = np.vstack([self._P, fresh])
        self._time = np.concatenate([self._time, np.full(len(pts), scan_time)])
        self._drift = np.concatenate([self._drift, np.full(len(pts), drift)])
        self._range = np.concatenate([self._range, scan.hit_ranges])
        self.informed_time = scan_time

    def _inherit(
        self,
        fresh: np.ndarray,
        scan: LidarScan,
        anchor: np.ndarray,
        anchor_time: np.ndarray,
        q: np.ndarray,
        theta_q: np.ndarray,
    ) -> None:
        """A fresh return within a beam gap (at its range) of a remembered point continues the
        chain of its nearest remembered point while that stays within ``static_drift`` of the
        chain's first sighting. ``q``, ``theta_q``: the remembered points in the scan's body frame
        and their bearings (to find the candidates; distances are taken in the odometry frame)."""
        gap = self.beam_spacing * scan.hit_ranges + self.range_tolerance
        px, py = scan.points[:, 0], scan.points[:, 1]
        ia, ib = _pairs_within_angle(np.arctan2(py, px), _half_angle(gap, np.hypot(px, py)), theta_q)
        fx, fy = fresh[:, 0], fresh[:, 1]
        d = _distances(fx[ia], fy[ia], self._P[:, 0][ib], self._P[:, 1][ib])
        close = d <= gap[ia]  # the nearest remembered point counts only within the gap
        if not close.any():
            return
        ia, ib, d = ia[close], ib[close], d[close]
        # Per fresh point (the pairs come grouped by it) the nearest, the lowest index on a tie.
        head = np.concatenate([[True], ia[1:] != ia[:-1]])
        starts = np.flatnonzero(head)
        nearest = np.minimum.reduceat(d, starts)[np.cumsum(head) - 1]
        ib = np.minimum.reduceat(np.where(d == nearest, ib, len(self._P)), starts)
        ia = ia[starts]
        ax, ay = self._anchor[:, 0], self._anchor[:, 1]
        ok = np.hypot(fx[ia] - ax[ib], fy[ia] - ay[ib]) <= self.static_drift
        ia, ib = ia[ok], ib[ok]
        anchor[ia] = self._anchor[ib]
        anchor_time[ia] = self._anchor_time[ib]

    def _expects_returns(self, odom_pose: Pose2D, scan_time: float) -> bool:
        if not len(self._P):
            return False
        q = odom_pose.inverse().transform(self._P)
        slack = self.mover_speed * (scan_time - self._time) + (self.drift - self._drift)
        return bool(np.any(np.hypot(q[:, 0], q[:, 1]) + slack < self.max_range))

    def _clear(self, scan: LidarScan, drift: float, q: np.ndarray, theta_q: np.ndarray) -> None:
        """Forget the remembered points (``q`` in the scan's body frame, bearings ``theta_q``) that
        the scan sees again or sees through."""
        dist = np.hypot(q[:, 0], q[:, 1])
        n = len(self.beam_angles)
        f = (theta_q - self.beam_angles[0]) / self.beam_spacing
        k0 = np.floor(f).astype(int)
        k1 = k0 + 1
        if self.full_circle:
            k0, k1, inside = k0 % n, k1 % n, np.ones(len(q), dtype=bool)
        else:
            inside = (k0 >= 0) & (k1 <= n - 1)
            k0, k1 = np.clip(k0, 0, n - 1), np.clip(k1, 0, n - 1)
        # The point may be this much nearer than the odometry says: drift since it was seen.
        tol = self.range_tolerance + (drift - self._drift)
        returned = scan.hit | self.trust_no_returns  # a no-return beam reads max_range
        seen = returned[k0] & returned[k1] & (scan.ranges[k0] >= dist - tol) & (scan.ranges[k1] >= dist - tol)
        # Seen again: a fresh return next to it (within half the beam gap at that range, so that
        # its disk in the free region covers it), and both beams around it returned: a point whose
        # own beams dropped out is kept (it holds the surface between the sparse fresh returns).
        reach = 0.5 * self.beam_spacing * dist + tol
        px, py = scan.points[:, 0], scan.points[:, 1]
        ia, ib = _pairs_within_angle(theta_q, _half_angle(reach, dist), np.arctan2(py, px))
        close = _distances(q[:, 0][ia], q[:, 1][ia], px[ib], py[ib]) <= reach[ia]
        near = np.bincount(ia[close], minlength=len(q)) > 0
        again = near & scan.hit[k0] & scan.hit[k1]
        self._keep(~(inside & (seen | again)))

    def _keep(self, keep: np.ndarray) -> None:
        self._P, self._time, self._drift, self._range = (
            self._P[keep],
            self._time[keep],
            self._drift[keep],
            self._range[keep],
        )
        self._anchor, self._anchor_time = self._anchor[keep], self._anchor_time[keep]

    # ------------------------------------------------------------------------------------------
    def query(self, odom_pose: Pose2D, now: float, t_end: float) -> FusedPoints:
        """The fused points in the body frame of ``odom_pose`` at time ``now``, each with the
        room it needs until ``t_end`` (the end of the command being chosen). Old and far points
        are dropped here."""
        age = now - self._time
        keep = age <= self.max_age + 1e-9
        moving = now - self._anchor_time < self.static_after - 1e-9
        if self.mover_speed > 0.0:
            keep &= ~moving | (self.mover_speed * (t_end - self._time) <= self.max_inflation)
        q = odom_pose.inverse().transform(self._P)
        keep &= np.hypot(q[:, 0], q[:, 1]) <= self.keep_radius
        if not np.all(keep):
            self._keep(keep)
            q, age, moving = q[keep], age[keep], moving[keep]
        inflation = (self.drift - self._drift) + np.where(moving, self.mover_speed * (t_end - self._time), 0.0)
        informed = self.informed_time is not None
        unseen = self.mover_speed * (t_end - self.informed_time) if informed else math.inf
        return FusedPoints(q, self._range.copy(), inflation, unseen, informed, age)

    def __len__(self) -> int:
        return len(self._P)
