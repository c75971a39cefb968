"""The obstacle memory's angular-window neighbour search and batches against the code they replaced.

Truth: :class:`KDTreeMemory` below is the obstacle memory as it was before (its ``add_scan``,
``_inherit``, ``_clear`` and ``query`` verbatim, with ``scipy.spatial.cKDTree`` queries). Both
are fed the same random scans of a random world of disks seen from a moving robot (noise, beam
dropout, lost scans, odometry error, movers, full and partial fields of view); every remembered
array and every query must be *equal*.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from envs.lidar import LidarScan
from envs.obstacle_memory import FusedPoints, ObstacleMemory, add_scans, query_batch
from envs.raycast import cast_rays
from sos_safety import Pose2D, se2_exp

from .obstacle_memory_reference import ObstacleMemory as ReferenceMemory
from .obstacle_memory_reference import _half_angle, _pairs_within_angle


class KDTreeMemory(ObstacleMemory):
    """The memory with the KD-tree neighbour queries (the code before the angular windows)."""

    _keep = ReferenceMemory._keep  # the compaction of the code it was written against

    def add_scan(self, scan, odom_pose, scan_time, drift=None):
        drift = self.drift if drift is None else float(drift)
        if not np.any(scan.hit):
            if self.trust_empty_scans and not self._expects_returns(odom_pose, scan_time):
                self.informed_time = scan_time
            return
        pts = scan.points
        fresh = odom_pose.transform(pts)
        anchor, anchor_time = fresh.copy(), np.full(len(pts), scan_time)
        if len(self._P):
            self._kd_inherit(fresh, scan, anchor, anchor_time)
            self._kd_clear(scan, odom_pose, drift)
        self._anchor = np.vstack([self._anchor, anchor])
        self._anchor_time = np.concatenate([self._anchor_time, anchor_time])
        self._P = np.vstack([self._P, fresh])
        self._time = np.concatenate([self._time, np.full(len(pts), scan_time)])
        self._drift = np.concatenate([self._drift, np.full(len(pts), drift)])
        self._range = np.concatenate([self._range, scan.hit_ranges])
        self.informed_time = scan_time

    def query(self, odom_pose, now, t_end):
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

    def _kd_inherit(self, fresh, scan, anchor, anchor_time):
        gap = self.beam_spacing * scan.hit_ranges + self.range_tolerance
        d, i = cKDTree(self._P).query(fresh, distance_upper_bound=float(gap.max()) + 1e-9)
        ok = np.isfinite(d)
        ok[ok] &= (d[ok] <= gap[ok]) & (np.hypot(*(fresh[ok] - self._anchor[i[ok]]).T) <= self.static_drift)
        anchor[ok] = self._anchor[i[ok]]
        anchor_time[ok] = self._anchor_time[i[ok]]

    def _kd_clear(self, scan, odom_pose, drift):
        q = odom_pose.inverse().transform(self._P)
        dist = np.hypot(q[:, 0], q[:, 1])
        n = len(self.beam_angles)
        f = (np.arctan2(q[:, 1], q[:, 0]) - self.beam_angles[0]) / self.beam_spacing
        k0 = np.floor(f).astype(int)
        k1 = k0 + 1
        if self.full_circle:
            k0, k1, inside = k0 % n, k1 % n, np.ones(len(q), dtype=bool)
        else:
            inside = (k0 >= 0) & (k1 <= n - 1)
            k0, k1 = np.clip(k0, 0, n - 1), np.clip(k1, 0, n - 1)
        tol = self.range_tolerance + (drift - self._drift)
        returned = scan.hit | self.trust_no_returns
        seen = returned[k0] & returned[k1] & (scan.ranges[k0] >= dist - tol) & (scan.ranges[k1] >= dist - tol)
        reach = float(np.max(0.5 * self.beam_spacing * dist + tol)) + 1e-9
        near, _ = cKDTree(scan.points).query(q, distance_upper_bound=reach)
        again = np.isfinite(near) & (near <= 0.5 * self.beam_spacing * dist + tol) & scan.hit[k0] & scan.hit[k1]
        self._keep(~(inside & (seen | again)))


def _beams(n: int, fov: float) -> tuple[np.ndarray, float, bool]:
    full = math.isclose(fov, 2 * math.pi)
    angles = np.arange(n) * (fov / n) - math.pi if full else np.linspace(-fov / 2, fov / 2, n)
    return angles, fov / n if full else fov / (n - 1), full


def _same_state(f: ObstacleMemory, tr: ObstacleMemory, where: str) -> None:
    for name in ("_P", "_time", "_drift", "_range", "_anchor", "_anchor_time"):
        np.testing.assert_array_equal(getattr(f, name), getattr(tr, name), err_msg=f"{name} {where}")
    assert f.informed_time == tr.informed_time, where


class _Episode:
    """A robot driving with odometry error through a random world of disks (some moving), scanned
    with noise, beam dropout and lost scans."""

    def __init__(self, rng, *, n_beams, fov, dropout, blackout, noise, odometry_error, mover_speed):
        self.rng, self.n_beams, self.dropout, self.blackout, self.noise = rng, n_beams, dropout, blackout, noise
        self.odometry_error = odometry_error
        self.angles, self.spacing, self.full = _beams(n_beams, fov)
        self.dirs = np.stack([np.cos(self.angles), np.sin(self.angles)], axis=1)
        disks = np.column_stack([rng.uniform(-6, 6, (40, 2)), rng.uniform(0.05, 0.4, 40)])
        self.disks = disks[np.hypot(disks[:, 0], disks[:, 1]) > disks[:, 2] + 0.6]  # the robot starts free
        self.velocity = rng.normal(0, mover_speed, (len(self.disks), 2)) * (rng.random((len(self.disks), 1)) < 0.3)
        self.true_pose = self.odom = Pose2D(0.0, 0.0, rng.uniform(-math.pi, math.pi))

    def scan(self, t: float) -> LidarScan:
        rng, n = self.rng, self.n_beams
        now = self.disks.copy()
        now[:, :2] += self.velocity * t
        D = (self.dirs @ self.true_pose.rotation.T)[None]
        ranges, hit = cast_rays(np.array([self.true_pose.translation]), D, 4.0, now[None],
                                np.ones((1, len(now)), bool), np.zeros((1, 0, 5)), np.zeros((1, 0), bool))  # fmt: skip
        ranges, hit = ranges[0], hit[0]
        if self.noise:
            ranges = np.where(hit, np.clip(ranges + rng.normal(0, self.noise, n), 0.0, 4.0), ranges)
        hit &= rng.random(n) >= self.dropout
        if rng.random() < self.blackout:
            hit[:] = False
        ranges = np.where(hit, ranges, 4.0)
        return LidarScan(ranges, hit, self.angles, self.dirs[hit] * ranges[hit, None])

    def drive(self) -> np.ndarray:
        """One 20 ms step; returns the measured increment (it goes into the drift bound)."""
        rng, e = self.rng, self.odometry_error
        step = np.array([rng.uniform(0.0, 0.5), rng.uniform(-0.2, 0.2), rng.uniform(-1.0, 1.0)]) * 0.02
        measured = step * (1.0 + rng.uniform(-e, e, 3))
        self.true_pose = self.true_pose.compose(se2_exp(step, 1.0))
        self.odom = self.odom.compose(se2_exp(measured, 1.0))
        return measured


def _run(rng: np.random.Generator, *, steps: int, n_worlds: int = 1, batched: bool = False, **case) -> tuple[int, int]:
    """Step the memories of ``n_worlds`` random episodes (each fused alone, or all in one
    :func:`add_scans` call) beside the KD-tree memory; returns how many points inherited a chain and
    how many the queries forgot (aged out, out of reach, too uncertain)."""
    kw = {k: case.pop(k) for k in list(case) if k not in ("n_beams", "fov", "dropout", "blackout", "noise",
                                                           "odometry_error", "mover_speed")}  # fmt: skip
    episodes = [_Episode(rng, **case) for _ in range(n_worlds)]
    e0 = episodes[0]
    args = dict(beam_angles=e0.angles, beam_spacing=e0.spacing, max_range=4.0, full_circle=e0.full,
                odometry_error=case["odometry_error"], mover_speed=case["mover_speed"], **kw)  # fmt: skip
    fast = [ObstacleMemory(**args) for _ in episodes]
    truth = [KDTreeMemory(**args) for _ in episodes]
    inherited = dropped = 0
    for k in range(steps):
        t = 0.02 * k
        scans = [ep.scan(t) for ep in episodes]
        if batched:
            add_scans(fast, scans, [ep.odom for ep in episodes], [t] * n_worlds, [None] * n_worlds)
        else:
            for mem, scan, ep in zip(fast, scans, episodes, strict=True):
                mem.add_scan(scan, ep.odom, t)
        for w, (f, tr, scan, ep) in enumerate(zip(fast, truth, scans, episodes, strict=True)):
            tr.add_scan(scan, ep.odom, t)
            n_hit = int(scan.hit.sum())
            if n_hit:  # fresh points (appended last) that continue an older chain
                inherited += int(np.sum(tr._anchor_time[len(tr) - n_hit :] < t))
            _same_state(f, tr, f"fused {k} {w}")
        poses = [ep.odom for ep in episodes]
        if batched:  # the queries of all worlds in one call, too
            fused = query_batch(fast, poses, [t] * n_worlds, [t + 0.04] * n_worlds)
        else:
            fused = [f.query(pose, t, t + 0.04) for f, pose in zip(fast, poses, strict=True)]
        for w, (f, tr, ep, qf) in enumerate(zip(fast, truth, episodes, fused, strict=True)):
            before = len(tr)
            qt = tr.query(ep.odom, t, t + 0.04)
            dropped += before - len(tr)
            for name in ("points", "ranges", "inflation", "ages"):
                np.testing.assert_array_equal(getattr(qf, name), getattr(qt, name), err_msg=f"query {name} {k} {w}")
            assert (qf.unseen, qf.informed) == (qt.unseen, qt.informed)
            _same_state(f, tr, f"queried {k} {w}")
            measured = ep.drive()
            f.add_motion(measured)
            tr.add_motion(measured)
    return inherited, dropped


CASES = [
    dict(
        n_beams=360,
        fov=2 * math.pi,
        dropout=0.0,
        blackout=0.0,
        noise=0.0,
        odometry_error=0.0,
        mover_speed=0.0,
        max_age=0.5,
    ),  # fmt: skip
    dict(
        n_beams=360,
        fov=2 * math.pi,
        dropout=0.2,
        blackout=0.1,
        noise=0.01,
        odometry_error=0.03,
        mover_speed=0.5,
        trust_no_returns=False,
        trust_empty_scans=False,
    ),  # fmt: skip
    dict(
        n_beams=181,
        fov=1.5 * math.pi,
        dropout=0.05,
        blackout=0.0,
        noise=0.02,
        odometry_error=0.0,
        mover_speed=0.8,
        range_tolerance=0.08,
        max_inflation=0.2,
    ),  # fmt: skip
    dict(
        n_beams=64,
        fov=math.pi,
        dropout=0.0,
        blackout=0.2,
        noise=0.0,
        odometry_error=0.05,
        mover_speed=0.0,
        static_drift=0.5,
    ),  # fmt: skip
]


@pytest.mark.parametrize("index", range(len(CASES)))
def test_angular_windows_equal_the_kdtree_memory(index):
    case = CASES[index]
    rng = np.random.default_rng(index)
    runs = [_run(rng, steps=60, **dict(case)) for _ in range(3)]
    assert sum(r[0] for r in runs) > 0  # the chains were exercised, not only the clearing
    if index in (0, 2):  # short memories: the queries' forgetting was exercised too
        assert sum(r[1] for r in runs) > 0


@pytest.mark.parametrize("index", range(3))
def test_batched_fusion_of_several_memories_equals_each_alone(index):
    """:func:`add_scans` over four memories (worlds with lost scans and empty memories among them)
    leaves each as the KD-tree memory fused alone."""
    rng = np.random.default_rng(7 + index)
    inherited, dropped = _run(rng, steps=40, n_worlds=4, batched=True, **dict(CASES[index]))
    assert inherited > 0 and (dropped > 0 or index == 1)


def test_pairs_within_angle_hold_every_close_pair():
    """Every pair of the same world within the distance is a candidate (against brute force), no
    pair repeats and none joins two worlds."""
    rng = np.random.default_rng(0)
    for trial in range(300):
        n_worlds = 1 if trial < 100 else int(rng.integers(1, 6))
        a = rng.uniform(-3, 3, (rng.integers(0, 40), 2))
        b = rng.uniform(-3, 3, (rng.integers(0, 40), 2))
        if rng.random() < 0.3:  # points close to the origin: windows take every bearing
            a *= 0.05
        if rng.random() < 0.3:  # bearings of exactly +pi and -pi (-0.0), and next to them
            b = np.vstack([b, [[-1.0, 0.0], [-2.0, -0.0], [-1.5, 1e-12], [-1.5, -1e-12]]])
            a = np.vstack([a, [[-1.2, 0.0], [-0.8, -0.0]]])
        wa, wb = rng.integers(0, n_worlds, len(a)), rng.integers(0, n_worlds, len(b))
        reach = rng.uniform(0.0, 1.0, len(a))
        half = _half_angle(reach, np.hypot(a[:, 0], a[:, 1]))
        theta_a, theta_b = np.arctan2(a[:, 1], a[:, 0]), np.arctan2(b[:, 1], b[:, 0])
        if n_worlds == 1:
            ia, ib = _pairs_within_angle(theta_a, half, theta_b)
        else:
            ia, ib = _pairs_within_angle(theta_a, half, theta_b, wa, wb, n_worlds)
        pairs = set(zip(ia.tolist(), ib.tolist(), strict=True))
        assert len(pairs) == len(ia)
        assert np.all(np.diff(ia) >= 0)
        assert np.all(wa[ia] == wb[ib])
        d = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
        close = set(zip(*np.nonzero((d <= reach[:, None]) & (wa[:, None] == wb[None, :])), strict=True))
        assert close <= pairs
