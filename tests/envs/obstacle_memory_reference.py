"""The obstacle memory as it was before the compiled kernels: ``envs/obstacle_memory.py`` at commit
c76117c, verbatim below this docstring (its own docstring dropped, the one relative import made
absolute). The truth that ``tests/envs/test_obstacle_memory_reference.py`` holds the faster one to,
bit for bit, and the baseline of ``scripts/bench_obstacle_memory.py``."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from envs.lidar import LidarScan
from sos_safety import Pose2D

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


def _pairs_within_angle(
    theta_a: np.ndarray,
    half_a: np.ndarray,
    theta_b: np.ndarray,
    world_a: np.ndarray | None = None,
    world_b: np.ndarray | None = None,
    n_worlds: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``(ia, ib)``, grouped by ``ia`` in increasing order: every ``b`` of the same
    world (``world_a``, ``world_b``: the world of each point, ``0 .. n_worlds - 1``; one world
    without them) whose bearing ``theta_b`` (in ``[-pi, pi]``) lies within ``half_a[ia]`` of
    ``theta_a[ia]``, circularly; a half-width of ``pi / 2`` or more takes every ``b`` of the world.

    Lidar points are angularly ordered, so this replaces a KD-tree: every point within ``g`` of a
    point at distance ``s > g`` from the origin lies within ``asin(g / s)`` of its bearing, and the
    candidate pairs are a superset of the pairs within ``g`` (the caller tests the distances)."""
    nb = len(theta_b)
    if nb == 0 or len(theta_a) == 0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    if world_a is None or world_b is None:
        world_a, world_b = np.zeros(len(theta_a), dtype=int), np.zeros(nb, dtype=int)
    # Each world's bearings on their own stretch of the line, 8 pi apart, with copies one turn down
    # of those a window may reach past -pi and one turn up of those it may reach past +pi: no two
    # worlds' stretches meet. The shift rounds by ~1e-13 rad, far below the windows' slack.
    every = half_a >= 0.5 * np.pi  # a window this wide could meet a point twice: take the world once
    reach = float(half_a[~every].max()) + _WINDOW_SLACK if not every.all() else 0.0
    shift = 8.0 * np.pi
    tb = theta_b + shift * world_b
    up = np.flatnonzero(theta_b >= np.pi - reach)  # copied one turn down
    down = np.flatnonzero(theta_b <= reach - np.pi)  # copied one turn up
    src = np.concatenate([up, np.arange(nb), down])
    ext = np.concatenate([tb[up] - 2.0 * np.pi, tb, tb[down] + 2.0 * np.pi])
    order = np.argsort(ext, kind="stable")
    s = ext[order]
    ta = theta_a + shift * world_a
    # A window over every bearing takes its world's points straight from a by-world listing
    # (appended after the sorted line), so ties at +-pi never matter.
    per_world = np.bincount(world_b, minlength=n_worlds)
    start = len(s) + np.cumsum(per_world) - per_world
    lookup = np.concatenate([src[order], np.argsort(world_b, kind="stable")])
    lo = np.where(every, start[world_a], np.searchsorted(s, ta - half_a, side="left"))
    hi = np.where(every, start[world_a] + per_world[world_a], np.searchsorted(s, ta + half_a, side="right"))
    count = hi - lo
    ia = np.repeat(np.arange(len(theta_a)), count)
    pos = lo[ia] + np.arange(len(ia)) - np.repeat(np.cumsum(count) - count, count)
    return ia, lookup[pos]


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
        add_scans([self], [scan], [odom_pose], [scan_time], [drift])

    def _expects_returns(self, odom_pose: Pose2D, scan_time: float) -> bool:
        if not len(self._P):
            return False
        q = odom_pose.inverse().transform(self._P)
        slack = self.mover_speed * (scan_time - self._time) + (self.drift - self._drift)
        return bool(np.any(np.hypot(q[:, 0], q[:, 1]) + slack < self.max_range))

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
        return query_batch([self], [odom_pose], [now], [t_end])[0]

    def __len__(self) -> int:
        return len(self._P)


def _inherit(
    rules: ObstacleMemory,
    fresh: np.ndarray,
    px: np.ndarray,
    py: np.ndarray,
    theta_p: np.ndarray,
    hit_ranges: np.ndarray,
    P: np.ndarray,
    theta_q: np.ndarray,
    old_anchor: np.ndarray,
    w_fresh: np.ndarray,
    w_old: np.ndarray,
    n_worlds: int,
) -> tuple[np.ndarray, np.ndarray]:
    """The fresh returns (``fresh`` odometry frame, ``px, py`` and bearings ``theta_p`` in the scan's
    body frame) that continue a chain: the nearest remembered point (``P`` odometry frame, bearings
    ``theta_q`` in the scan frame) of the same world lies within a beam gap (at the return's range)
    and within ``static_drift`` of its chain's first sighting ``old_anchor``. Returns the pairs
    ``(fresh index, remembered index)``; the distances are taken in the odometry frame."""
    gap = rules.beam_spacing * hit_ranges + rules.range_tolerance
    ia, ib = _pairs_within_angle(theta_p, _half_angle(gap, np.hypot(px, py)), theta_q, w_fresh, w_old, n_worlds)
    fx, fy = fresh[:, 0], fresh[:, 1]
    d = _distances(fx[ia], fy[ia], P[:, 0][ib], P[:, 1][ib])
    close = d <= gap[ia]  # the nearest remembered point counts only within the gap
    if not close.any():
        return ia[:0], ib[:0]
    ia, ib, d = ia[close], ib[close], d[close]
    # Per fresh point (the pairs come grouped by it) the nearest, the lowest index on a tie.
    head = np.concatenate([[True], ia[1:] != ia[:-1]])
    starts = np.flatnonzero(head)
    nearest = np.minimum.reduceat(d, starts)[np.cumsum(head) - 1]
    ib = np.minimum.reduceat(np.where(d == nearest, ib, len(P)), starts)
    ia = ia[starts]
    ok = np.hypot(fx[ia] - old_anchor[:, 0][ib], fy[ia] - old_anchor[:, 1][ib]) <= rules.static_drift
    return ia[ok], ib[ok]


def _clear(
    rules: ObstacleMemory,
    q: np.ndarray,
    theta_q: np.ndarray,
    w_old: np.ndarray,
    old_drift: np.ndarray,
    drift: np.ndarray,
    ranges: np.ndarray,
    hits: np.ndarray,
    px: np.ndarray,
    py: np.ndarray,
    theta_p: np.ndarray,
    w_fresh: np.ndarray,
    n_worlds: int,
) -> np.ndarray:
    """Which remembered points (``q`` in their world's scan frame, bearings ``theta_q``, drift bound
    ``old_drift`` when seen, ``drift`` at the scan) to keep: those the scan (``ranges``, ``hits``
    ``(n_worlds, n_beams)``; returns ``px, py``) neither sees again nor sees through."""
    dist = np.hypot(q[:, 0], q[:, 1])
    n = len(rules.beam_angles)
    f = (theta_q - rules.beam_angles[0]) / rules.beam_spacing
    k0 = np.floor(f).astype(int)
    k1 = k0 + 1
    if rules.full_circle:
        k0, k1, inside = k0 % n, k1 % n, np.ones(len(q), dtype=bool)
    else:
        inside = (k0 >= 0) & (k1 <= n - 1)
        k0, k1 = np.clip(k0, 0, n - 1), np.clip(k1, 0, n - 1)
    # The point may be this much nearer than the odometry says: drift since it was seen.
    tol = rules.range_tolerance + (drift - old_drift)
    returned = hits | rules.trust_no_returns  # a no-return beam reads max_range
    r0, r1 = ranges[w_old, k0], ranges[w_old, k1]
    seen = returned[w_old, k0] & returned[w_old, k1] & (r0 >= dist - tol) & (r1 >= dist - tol)
    # Seen again: a fresh return next to it (within half the beam gap at that range, so that
    # its disk in the free region covers it), and both beams around it returned: a point whose
    # own beams dropped out is kept (it holds the surface between the sparse fresh returns).
    reach = 0.5 * rules.beam_spacing * dist + tol
    ia, ib = _pairs_within_angle(theta_q, _half_angle(reach, dist), theta_p, w_old, w_fresh, n_worlds)
    close = _distances(q[:, 0][ia], q[:, 1][ia], px[ib], py[ib]) <= reach[ia]
    near = np.bincount(ia[close], minlength=len(q)) > 0
    again = near & hits[w_old, k0] & hits[w_old, k1]
    return ~(inside & (seen | again))


def _same_rules(memories: Sequence[ObstacleMemory]) -> bool:
    """The memories fuse scans by the same rules and beams (one batch can serve them all)."""
    first = memories[0]
    key = (
        first.beam_spacing, first.full_circle, first.range_tolerance, first.trust_no_returns, first.static_drift,
    )  # fmt: skip
    return all(
        (m.beam_spacing, m.full_circle, m.range_tolerance, m.trust_no_returns, m.static_drift) == key
        and np.array_equal(m.beam_angles, first.beam_angles)
        for m in memories[1:]
    )


def add_scans(
    memories: Sequence[ObstacleMemory],
    scans: Sequence[LidarScan],
    odom_poses: Sequence[Pose2D],
    scan_times: Sequence[float],
    drifts: Sequence[float | None],
) -> None:
    """``memories[i].add_scan(scans[i], odom_poses[i], scan_times[i], drifts[i])`` for every ``i``
    (distinct memories), the neighbour searches and the clearing of all of them in one set of
    numpy calls. Each memory ends exactly as its own ``add_scan`` leaves it: every number is
    computed by the same operations on the same values, only laid end to end across memories
    (the frame changes, matrix products whose rounding depends on the BLAS kernel, stay per memory).
    """
    if len({id(m) for m in memories}) != len(memories):
        raise ValueError("add_scans needs distinct memories (fuse a memory's scans in order, one call each)")
    if len(memories) > 1 and not _same_rules(memories):
        for args in zip(memories, scans, odom_poses, scan_times, drifts, strict=True):
            add_scans(*([a] for a in args))
        return
    batch = []
    for mem, scan, pose, t, drift in zip(memories, scans, odom_poses, scan_times, drifts, strict=True):
        drift = mem.drift if drift is None else float(drift)
        if not np.any(scan.hit):
            if mem.trust_empty_scans and not mem._expects_returns(pose, t):
                mem.informed_time = t
            continue
        batch.append((mem, scan, pose, float(t), drift))
    if not batch:
        return
    first = batch[0][0]
    W = len(batch)
    n_fresh = np.array([len(scan.points) for _, scan, _, _, _ in batch])
    n_old = np.array([len(mem._P) for mem, _, _, _, _ in batch])
    fresh = np.concatenate([pose.transform(scan.points) for _, scan, pose, _, _ in batch])
    anchor = fresh.copy()
    anchor_time = np.repeat([t for _, _, _, t, _ in batch], n_fresh)
    pts = np.concatenate([scan.points for _, scan, _, _, _ in batch])
    hit_ranges = np.concatenate([scan.hit_ranges for _, scan, _, _, _ in batch])
    old = [mem for mem, _, _, _, _ in batch]
    if n_old.any():
        P = np.concatenate([m._P for m in old])
        # The remembered points in each scan's body frame (where the beams are).
        q = np.concatenate([pose.inverse().transform(m._P) for m, (_, _, pose, _, _) in zip(old, batch, strict=True)])
        theta_q = np.arctan2(q[:, 1], q[:, 0])
        w_old = np.repeat(np.arange(W), n_old)
        w_fresh = np.repeat(np.arange(W), n_fresh)
        px, py = pts[:, 0], pts[:, 1]
        theta_p = np.arctan2(py, px)
        old_anchor = np.concatenate([m._anchor for m in old])
        old_anchor_time = np.concatenate([m._anchor_time for m in old])
        ia, ib = _inherit(first, fresh, px, py, theta_p, hit_ranges, P, theta_q, old_anchor, w_fresh, w_old, W)
        if len(ia):
            anchor[ia] = old_anchor[ib]
            anchor_time[ia] = old_anchor_time[ib]
        ranges = np.stack([scan.ranges for _, scan, _, _, _ in batch])
        hits = np.stack([scan.hit for _, scan, _, _, _ in batch])
        drift_now = np.array([d for _, _, _, _, d in batch])[w_old]
        old_drift = np.concatenate([m._drift for m in old])
        keep = _clear(first, q, theta_q, w_old, old_drift, drift_now, ranges, hits, px, py, theta_p, w_fresh, W)
        # What every memory keeps, in one selection per field (then each memory's slice).
        kept = (
            P[keep], np.concatenate([m._time for m in old])[keep], old_drift[keep],
            np.concatenate([m._range for m in old])[keep], old_anchor[keep], old_anchor_time[keep],
        )  # fmt: skip
        n_kept = np.bincount(w_old[keep], minlength=W)
    else:
        empty, empty_xy = np.zeros(0), np.zeros((0, 2))  # every memory is empty
        kept = (empty_xy, empty, empty, empty, empty_xy, empty)
        n_kept = np.zeros(W, dtype=int)
    fresh_time = np.repeat([t for _, _, _, t, _ in batch], n_fresh)
    fresh_drift = np.repeat([d for _, _, _, _, d in batch], n_fresh)
    added = (fresh, fresh_time, fresh_drift, hit_ranges, anchor, anchor_time)
    o_fresh, o_kept = np.cumsum(n_fresh) - n_fresh, np.cumsum(n_kept) - n_kept
    for k, mem in enumerate(old):
        a, b = o_fresh[k], o_fresh[k] + n_fresh[k]
        c, e = o_kept[k], o_kept[k] + n_kept[k]
        mem._P, mem._time, mem._drift, mem._range, mem._anchor, mem._anchor_time = (
            np.concatenate([was[c:e], new[a:b]]) for was, new in zip(kept, added, strict=True)
        )
        mem.informed_time = batch[k][3]


def query_batch(
    memories: Sequence[ObstacleMemory],
    odom_poses: Sequence[Pose2D],
    nows: Sequence[float],
    t_ends: Sequence[float],
) -> list[FusedPoints]:
    """``[memories[i].query(odom_poses[i], nows[i], t_ends[i])]`` (distinct memories), the ageing,
    the reach test and the inflations of all of them in one set of numpy calls; each result and
    each memory as its own ``query`` leaves them (the same operations on the same values)."""
    if len(memories) > 1:
        first = memories[0]
        key = (first.max_age, first.static_after, first.mover_speed, first.max_inflation, first.keep_radius)
        rules = [(m.max_age, m.static_after, m.mover_speed, m.max_inflation, m.keep_radius) for m in memories]
        if any(r != key for r in rules) or len({id(m) for m in memories}) != len(memories):
            return [
                query_batch([m], [p], [n], [t])[0]
                for m, p, n, t in zip(memories, odom_poses, nows, t_ends, strict=True)
            ]
    first = memories[0]
    counts = np.array([len(m._P) for m in memories])
    now = np.repeat(np.asarray(nows, dtype=float), counts)
    t_end = np.repeat(np.asarray(t_ends, dtype=float), counts)
    seen = np.concatenate([m._time for m in memories])
    age = now - seen
    keep = age <= first.max_age + 1e-9
    moving = now - np.concatenate([m._anchor_time for m in memories]) < first.static_after - 1e-9
    if first.mover_speed > 0.0:
        keep &= ~moving | (first.mover_speed * (t_end - seen) <= first.max_inflation)
    q = np.concatenate([pose.inverse().transform(m._P) for m, pose in zip(memories, odom_poses, strict=True)])
    keep &= np.hypot(q[:, 0], q[:, 1]) <= first.keep_radius
    drift = np.repeat([m.drift for m in memories], counts)
    inflation = (drift - np.concatenate([m._drift for m in memories])) + np.where(
        moving, first.mover_speed * (t_end - seen), 0.0
    )
    everything = bool(keep.all())
    if not everything:
        q, age, inflation = q[keep], age[keep], inflation[keep]
    ranges = np.concatenate([m._range for m in memories])
    ranges = ranges if everything else ranges[keep]
    kept = (
        counts if everything else np.bincount(np.repeat(np.arange(len(memories)), counts)[keep], minlength=len(counts))
    )
    out = []
    start = start_all = 0
    for m, n_all, n, t_e in zip(memories, counts, kept, t_ends, strict=True):
        if n != n_all:
            m._keep(keep[start_all : start_all + n_all])
        sl = slice(start, start + n)
        informed = m.informed_time is not None
        unseen = m.mover_speed * (t_e - m.informed_time) if informed else math.inf
        out.append(FusedPoints(q[sl], ranges[sl], inflation[sl], unseen, informed, age[sl]))
        start, start_all = start + n, start_all + n_all
    return out
