"""The obstacle memory's angular-window neighbour search against the KD-tree version it replaced.

Truth: :class:`KDTreeMemory` below is the obstacle memory as it was before the windows (its
``add_scan``, ``_inherit`` and ``_clear`` verbatim, with ``scipy.spatial.cKDTree`` queries). Both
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
from envs.obstacle_memory import ObstacleMemory, _half_angle, _pairs_within_angle
from envs.raycast import cast_rays
from sos_safety import Pose2D, se2_exp


class KDTreeMemory(ObstacleMemory):
    """The memory with the KD-tree neighbour queries (the code before the angular windows)."""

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


def _run(rng: np.random.Generator, *, n_beams: int, fov: float, steps: int, dropout: float, blackout: float,
         noise: float, odometry_error: float, mover_speed: float, **kw) -> int:  # fmt: skip
    """Step both memories through one random episode; returns how many points they inherited."""
    angles, spacing, full = _beams(n_beams, fov)
    args = dict(beam_angles=angles, beam_spacing=spacing, max_range=4.0, full_circle=full,
                odometry_error=odometry_error, mover_speed=mover_speed, **kw)  # fmt: skip
    fast, truth = ObstacleMemory(**args), KDTreeMemory(**args)
    disks = np.column_stack([rng.uniform(-6, 6, (40, 2)), rng.uniform(0.05, 0.4, 40)])
    disks = disks[np.hypot(disks[:, 0], disks[:, 1]) > disks[:, 2] + 0.6]  # the robot starts free
    velocity = rng.normal(0, mover_speed, (len(disks), 2)) * (rng.random((len(disks), 1)) < 0.3)
    true_pose = odom = Pose2D(0.0, 0.0, rng.uniform(-math.pi, math.pi))
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    inherited = 0
    for k in range(steps):
        t = 0.02 * k
        now = disks.copy()
        now[:, :2] += velocity * t
        R = true_pose.rotation
        ranges, hit = cast_rays(np.array([true_pose.translation]), (dirs @ R.T)[None], 4.0, now[None],
                                np.ones((1, len(now)), bool), np.zeros((1, 0, 5)), np.zeros((1, 0), bool))  # fmt: skip
        ranges, hit = ranges[0], hit[0]
        if noise:
            ranges = np.where(hit, np.clip(ranges + rng.normal(0, noise, n_beams), 0.0, 4.0), ranges)
        hit &= rng.random(n_beams) >= dropout
        if rng.random() < blackout:
            hit[:] = False
        ranges = np.where(hit, ranges, 4.0)
        scan = LidarScan(ranges, hit, angles, dirs[hit] * ranges[hit, None])
        for mem in (fast, truth):
            mem.add_scan(scan, odom, t)
        if hit.any():  # fresh points (appended last) that continue an older chain
            inherited += int(np.sum(truth._anchor_time[len(truth) - int(hit.sum()) :] < t))
        for name in ("_P", "_time", "_drift", "_range", "_anchor", "_anchor_time"):
            np.testing.assert_array_equal(getattr(fast, name), getattr(truth, name), err_msg=f"{name} step {k}")
        assert fast.informed_time == truth.informed_time
        qf, qt = fast.query(odom, t, t + 0.04), truth.query(odom, t, t + 0.04)
        for name in ("points", "ranges", "inflation", "ages"):
            np.testing.assert_array_equal(getattr(qf, name), getattr(qt, name), err_msg=f"query {name} step {k}")
        assert (qf.unseen, qf.informed) == (qt.unseen, qt.informed)
        # Drive on: a twist with odometry error (the measured one goes into the drift bound).
        twist = np.array([rng.uniform(0.0, 0.5), rng.uniform(-0.2, 0.2), rng.uniform(-1.0, 1.0)])
        step = twist * 0.02
        measured = step * (1.0 + rng.uniform(-odometry_error, odometry_error, 3))
        true_pose = true_pose.compose(se2_exp(step, 1.0))
        odom = odom.compose(se2_exp(measured, 1.0))
        for mem in (fast, truth):
            mem.add_motion(measured)
    return inherited


@pytest.mark.parametrize(
    "case",
    [
        dict(n_beams=360, fov=2 * math.pi, dropout=0.0, blackout=0.0, noise=0.0, odometry_error=0.0, mover_speed=0.0),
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
    ],
)
def test_angular_windows_equal_the_kdtree_memory(case):
    rng = np.random.default_rng(hash(tuple(sorted(case.items()))) % 2**32)
    inherited = sum(_run(rng, steps=60, **case) for _ in range(3))
    assert inherited > 0  # the chains were exercised, not only the clearing


def test_pairs_within_angle_hold_every_close_pair():
    """Every pair within the distance is a candidate (against brute force), and none repeats."""
    rng = np.random.default_rng(0)
    for _ in range(200):
        a = rng.uniform(-3, 3, (rng.integers(0, 40), 2))
        b = rng.uniform(-3, 3, (rng.integers(0, 40), 2))
        if rng.random() < 0.3:  # points close to the origin: windows take every bearing
            a *= 0.05
        reach = rng.uniform(0.0, 1.0, len(a))
        dist = np.hypot(a[:, 0], a[:, 1])
        ia, ib = _pairs_within_angle(
            np.arctan2(a[:, 1], a[:, 0]), _half_angle(reach, dist), np.arctan2(b[:, 1], b[:, 0])
        )
        pairs = set(zip(ia.tolist(), ib.tolist(), strict=True))
        assert len(pairs) == len(ia)
        assert np.all(np.diff(ia) >= 0)
        d = (
            np.hypot(*(a[:, None, :] - b[None, :, :]).transpose(2, 0, 1))
            if len(a) and len(b)
            else np.zeros((len(a), len(b)))
        )
        close = set(zip(*np.nonzero(d <= reach[:, None]), strict=True))
        assert close <= pairs
