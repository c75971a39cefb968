"""The obstacle memory against its code before the compiled kernels (``obstacle_memory_reference``).

Truth: the verbatim earlier memory. Random episodes drive several worlds of random disks (some
moving) with odometry error, scan noise, beam dropout, lost (empty) scans, late scans (taken
earlier, from an older odometry pose and drift bound), full and partial fields of view, and
memories of different rules and beam counts side by side. Every step the same scans are fused
into both memories and both are queried, one world at a time and in batches of several worlds
(different point counts, empty scans and empty memories among them); every remembered array and
every query output must be equal *bit for bit* (same dtype, shape and bytes).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs import obstacle_memory
from envs.lidar import LidarScan
from envs.obstacle_memory import ObstacleMemory, add_scans, query_batch
from envs.raycast import cast_rays
from sos_safety import Pose2D, se2_exp

from . import obstacle_memory_reference as reference

_STATE = ("_P", "_time", "_drift", "_range", "_anchor", "_anchor_time")


def _same_bits(a: np.ndarray, b: np.ndarray, where: str) -> None:
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape, f"{where}: {a.dtype}{a.shape} != {b.dtype}{b.shape}"
    assert np.ascontiguousarray(a).tobytes() == np.ascontiguousarray(b).tobytes(), f"{where}: values differ"


def _same_state(new, old, where: str) -> None:
    for name in _STATE:
        _same_bits(getattr(new, name), getattr(old, name), f"{name} {where}")
    assert new.informed_time == old.informed_time, where
    assert new.drift == old.drift, where


def _same_fused(new, old, where: str) -> None:
    for name in ("points", "ranges", "inflation", "ages"):
        _same_bits(getattr(new, name), getattr(old, name), f"query {name} {where}")
    assert (new.unseen, new.informed) == (old.unseen, old.informed), where


def _beams(n: int, fov: float) -> tuple[np.ndarray, float, bool]:
    full = math.isclose(fov, 2 * math.pi)
    angles = np.arange(n) * (fov / n) - math.pi if full else np.linspace(-fov / 2, fov / 2, n)
    return angles, fov / n if full else fov / (n - 1), full


class _World:
    """A robot driving with odometry error through random disks (a share moving), scanned with
    noise, beam dropout and lost scans; scans may arrive late (taken a few steps earlier)."""

    def __init__(self, rng, *, n_beams, fov, dropout, blackout, noise, odometry_error, mover_speed, latency, n_disks):
        self.rng, self.n_beams, self.dropout, self.blackout, self.noise = rng, n_beams, dropout, blackout, noise
        self.odometry_error, self.latency = odometry_error, latency
        self.angles, self.spacing, self.full = _beams(n_beams, fov)
        self.dirs = np.stack([np.cos(self.angles), np.sin(self.angles)], axis=1)
        disks = np.column_stack([rng.uniform(-6, 6, (n_disks, 2)), rng.uniform(0.05, 0.4, n_disks)])
        self.disks = disks[np.hypot(disks[:, 0], disks[:, 1]) > disks[:, 2] + 0.6]
        self.velocity = rng.normal(0, mover_speed, (len(self.disks), 2)) * (rng.random((len(self.disks), 1)) < 0.3)
        self.true_pose = self.odom = Pose2D(rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-math.pi, math.pi))
        self.disks[:, :2] += [self.true_pose.x, self.true_pose.y]
        self.history: list[tuple[float, Pose2D, Pose2D]] = []  # (time, true pose, odometry pose)

    def scan(self, t: float, true_pose: Pose2D) -> LidarScan:
        rng, n = self.rng, self.n_beams
        now = self.disks.copy()
        now[:, :2] += self.velocity * t
        D = (self.dirs @ true_pose.rotation.T)[None]
        ranges, hit = cast_rays(np.array([true_pose.translation]), D, 4.0, now[None],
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
        rng, e = self.rng, self.odometry_error
        step = np.array([rng.uniform(-0.1, 0.5), rng.uniform(-0.2, 0.2), rng.uniform(-1.5, 1.5)]) * 0.02
        measured = step * (1.0 + rng.uniform(-e, e, 3))
        self.true_pose = self.true_pose.compose(se2_exp(step, 1.0))
        self.odom = self.odom.compose(se2_exp(measured, 1.0))
        return measured


CASES = {
    "clean": dict(n_beams=360, fov=2 * math.pi, dropout=0.0, blackout=0.0, noise=0.0, odometry_error=0.0,
                  mover_speed=0.0, latency=0, rules=dict(max_age=0.5)),
    "faults": dict(n_beams=360, fov=2 * math.pi, dropout=0.2, blackout=0.15, noise=0.01, odometry_error=0.03,
                   mover_speed=0.5, latency=2, rules=dict(trust_no_returns=False, trust_empty_scans=False)),
    "partial": dict(n_beams=181, fov=1.5 * math.pi, dropout=0.05, blackout=0.1, noise=0.02, odometry_error=0.0,
                    mover_speed=0.8, latency=1, rules=dict(range_tolerance=0.08, max_inflation=0.2)),
    "narrow": dict(n_beams=64, fov=math.pi, dropout=0.0, blackout=0.2, noise=0.0, odometry_error=0.05,
                   mover_speed=0.0, latency=0, rules=dict(static_drift=0.5, max_age=1.0)),
    "movers": dict(n_beams=240, fov=2 * math.pi, dropout=0.1, blackout=0.05, noise=0.005, odometry_error=0.01,
                   mover_speed=1.0, latency=3, rules=dict(static_after=0.3, max_inflation=0.6, trust_no_returns=False)),
}  # fmt: skip


def _memories(case: dict, world: _World) -> tuple[ObstacleMemory, reference.ObstacleMemory]:
    args = dict(beam_angles=world.angles, beam_spacing=world.spacing, max_range=4.0, full_circle=world.full,
                odometry_error=case["odometry_error"], mover_speed=case["mover_speed"], **case["rules"])  # fmt: skip
    return ObstacleMemory(**args), reference.ObstacleMemory(**args)


def _run(seed: int, cases: list[str], *, steps: int, batched: bool) -> dict:
    """Step one world per entry of ``cases`` (memories of different rules side by side), fusing and
    querying them one at a time or in batches; returns counts of what was exercised."""
    rng, other = np.random.default_rng(seed), np.random.default_rng(seed + 1000)
    worlds, mems = [], []
    for name in cases:
        case = CASES[name]
        w = _World(rng, n_disks=int(rng.integers(5, 60)), **{k: v for k, v in case.items() if k != "rules"})
        worlds.append(w)
        mems.append(_memories(case, w))
    seen = {"inherited": 0, "cleared": 0, "dropped": 0, "empty": 0, "points": 0}
    for k in range(steps):
        t = 0.02 * k
        for w in worlds:
            w.history.append((t, w.true_pose, w.odom))
        group = []  # (world index, scan, odometry pose, time, drift)
        for i, w in enumerate(worlds):
            lag = int(rng.integers(0, w.latency + 1)) if w.latency else 0
            t_s, true_s, odom_s = w.history[max(0, len(w.history) - 1 - lag)]
            scan = w.scan(t_s, true_s)
            drift = None if lag == 0 and rng.random() < 0.5 else mems[i][1].drift - 1e-3 * lag * (lag > 0)
            drift = None if drift is None else max(0.0, drift)
            group.append((i, scan, odom_s, t_s, drift))
            seen["empty"] += not scan.hit.any()
        if rng.random() < 0.1:  # single-scan perception now and then
            for i in range(len(worlds)):
                if rng.random() < 0.5:
                    mems[i][0].forget_points()
                    mems[i][1].forget_points()
        if other.random() < 0.1:  # a memory's arrays replaced by equal copies (no longer the batch's views)
            i = int(other.integers(len(worlds)))
            name = _STATE[int(other.integers(len(_STATE)))]
            setattr(mems[i][0], name, getattr(mems[i][0], name).copy())
        before = [len(m[1]) for m in mems]
        if batched:
            order = rng.permutation(len(group))
            chosen = [group[j] for j in order]
            args = [[g[1] for g in chosen], [g[2] for g in chosen], [g[3] for g in chosen], [g[4] for g in chosen]]
            add_scans([mems[g[0]][0] for g in chosen], *args)
            reference.add_scans([mems[g[0]][1] for g in chosen], *args)
        else:
            for i, scan, pose, t_s, drift in group:
                mems[i][0].add_scan(scan, pose, t_s, drift)
                mems[i][1].add_scan(scan, pose, t_s, drift)
        for i, (new, old) in enumerate(mems):
            _same_state(new, old, f"fused {k} world {i}")
            n_hit = int(group[i][1].hit.sum())
            seen["cleared"] += before[i] + n_hit - len(old) if group[i][1].hit.any() else 0
            if n_hit:
                seen["inherited"] += int(np.sum(old._anchor_time[len(old) - n_hit :] < group[i][3]))
        t_end = t + 0.04 + 0.02 * rng.random()
        poses = [w.odom for w in worlds]
        before = [len(m[1]) for m in mems]
        if batched:
            pick = [j for j in range(len(worlds)) if rng.random() < 0.9] or [0]
            new_f = query_batch(
                [mems[j][0] for j in pick], [poses[j] for j in pick], [t] * len(pick), [t_end] * len(pick)
            )
            old_f = reference.query_batch([mems[j][1] for j in pick], [poses[j] for j in pick], [t] * len(pick),
                                          [t_end] * len(pick))  # fmt: skip
        else:
            pick = list(range(len(worlds)))
            new_f = [mems[j][0].query(poses[j], t, t_end) for j in pick]
            old_f = [mems[j][1].query(poses[j], t, t_end) for j in pick]
        for j, a, b in zip(pick, new_f, old_f, strict=True):
            _same_fused(a, b, f"{k} world {j}")
            seen["points"] += len(b.points)
        for i, (new, old) in enumerate(mems):
            _same_state(new, old, f"queried {k} world {i}")
            seen["dropped"] += before[i] - len(old)
        for i, w in enumerate(worlds):
            measured = w.drive()
            mems[i][0].add_motion(measured)
            mems[i][1].add_motion(measured)
    return seen


@pytest.mark.parametrize("name", sorted(CASES))
@pytest.mark.parametrize("seed", [0, 1])
def test_single_memory_equals_the_reference(name, seed):
    seen = _run(seed, [name], steps=80, batched=False)
    assert seen["inherited"] > 0 and seen["cleared"] > 0 and seen["points"] > 0
    if name in ("faults", "narrow"):
        assert seen["empty"] > 0


@pytest.mark.parametrize("name", ["clean", "partial", "narrow"])
def test_batches_of_one_rule_equal_the_reference(name):
    """Eight worlds of the same rules, fused and queried in batches (random order, a world left
    out of a query now and then)."""
    seen = _run(10 + sorted(CASES).index(name), [name] * 8, steps=80, batched=True)
    assert seen["inherited"] > 0 and seen["cleared"] > 0 and seen["dropped"] > 0


@pytest.mark.parametrize("seed", [0, 1])
def test_batches_of_mixed_rules_equal_the_reference(seed):
    """Worlds of every case (different beams, fields of view and rules) in one batch."""
    seen = _run(20 + seed, sorted(CASES) * 2, steps=80, batched=True)
    assert seen["inherited"] > 0 and seen["cleared"] > 0 and seen["dropped"] > 0 and seen["empty"] > 0


def test_batch_of_one_world_equals_the_reference():
    seen = _run(30, ["faults"], steps=40, batched=True)
    assert seen["inherited"] > 0


def _scan_from_points(angles: np.ndarray, pts: np.ndarray, max_range: float) -> LidarScan:
    """A scan whose returns are the given body-frame points on the beams nearest their bearings."""
    n = len(angles)
    ranges, hit = np.full(n, max_range), np.zeros(n, dtype=bool)
    spacing = angles[1] - angles[0]
    for x, y in pts:
        k = int(round((math.atan2(y, x) - angles[0]) / spacing)) % n
        r = math.hypot(x, y)
        if r < max_range and not hit[k]:
            ranges[k], hit[k] = r, True
    return LidarScan(
        ranges, hit, angles, np.stack([np.cos(angles[hit]), np.sin(angles[hit])], axis=1) * ranges[hit, None]
    )


@pytest.mark.parametrize("full", [True, False])
def test_edge_bearings_and_points_near_the_robot(full):
    """Returns on bearings of exactly +-pi and next to them, on the edges of a partial field of
    view, and points next to the robot (windows over every bearing), with duplicated memories in
    one query (answered one after the other)."""
    rng = np.random.default_rng(5)
    angles, spacing, _ = _beams(90, 2 * math.pi) if full else _beams(61, 1.2 * math.pi)
    args = dict(beam_angles=angles, beam_spacing=spacing, max_range=3.0, full_circle=full, mover_speed=0.3,
                odometry_error=0.02, max_age=0.2)  # fmt: skip
    pairs = [(ObstacleMemory(**args), reference.ObstacleMemory(**args)) for _ in range(3)]
    for k in range(30):
        scans, poses = [], []
        for _ in pairs:
            r = rng.uniform(0.005, 2.9, 12)
            b = np.concatenate([[math.pi, -math.pi, math.pi - 1e-12, -math.pi + 1e-12], angles[[0, -1]],
                                rng.uniform(-math.pi, math.pi, 6)]) + rng.normal(0, 1e-3, 12) * (k % 2)  # fmt: skip
            pts = np.stack([r * np.cos(b), r * np.sin(b)], axis=1)
            scans.append(_scan_from_points(angles, pts, 3.0))
            poses.append(Pose2D(rng.normal(0, 0.05), rng.normal(0, 0.05), rng.normal(0, 0.1)))
        drifts = [float(0.01 * k)] * len(pairs)
        add_scans([p[0] for p in pairs], scans, poses, [0.02 * k] * len(pairs), drifts)
        reference.add_scans([p[1] for p in pairs], scans, poses, [0.02 * k] * len(pairs), drifts)
        for i, (new, old) in enumerate(pairs):
            _same_state(new, old, f"fused {k} {i}")
        twice = [0, 1, 0, 2]
        q_pose = Pose2D(0.01, -0.01, 0.05)
        new_f = query_batch([pairs[i][0] for i in twice], [q_pose] * 4, [0.02 * k] * 4, [0.02 * k + 0.1] * 4)
        old_f = reference.query_batch([pairs[i][1] for i in twice], [q_pose] * 4, [0.02 * k] * 4, [0.02 * k + 0.1] * 4)
        for j, (a, b) in enumerate(zip(new_f, old_f, strict=True)):
            _same_fused(a, b, f"{k} {j}")
        for i, (new, old) in enumerate(pairs):
            _same_state(new, old, f"queried {k} {i}")
            new.add_motion(np.array([0.01, 0.0, 0.02]))
            old.add_motion(np.array([0.01, 0.0, 0.02]))


@pytest.mark.parametrize("cells", [16, 4096])
def test_neighbour_searches_with_coarse_and_fine_bearing_cells(monkeypatch, cells):
    """The searches take their candidates from bearing cells (about one per beam): with cells far
    finer than the windows, a window too narrow would miss pairs; with coarse ones every cell
    holds many candidates. Either way the memories equal the reference."""
    monkeypatch.setattr(obstacle_memory, "_cells_for", lambda spacing: cells)
    seen = _run(40, ["clean", "faults", "partial", "narrow"], steps=60, batched=True)
    assert seen["inherited"] > 0 and seen["cleared"] > 0


def _rotate(v: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def _tangent_scan(rng, angles, spacing, rt, old: np.ndarray, max_range: float) -> LidarScan:
    """A scan (body frame = the frame of ``old``) whose returns lie on the edges of the searches'
    windows: for a remembered point ``q`` a return at the tangent of the circle of radius
    ``reach`` (half a beam gap plus the tolerance) about ``q``, just inside or just outside it, the
    beams around ``q`` returning short (so only that return can clear it); a return ``a`` that
    has a remembered point at the tangent of its own circle (radius a beam gap at its range)."""
    n = len(angles)
    ranges, hit, pts = np.full(n, max_range), np.zeros(n, dtype=bool), {}
    for q in old[rng.permutation(len(old))[: max(1, len(old) // 2)]]:
        d = math.hypot(q[0], q[1])
        k0 = int(math.floor((math.atan2(q[1], q[0]) - angles[0]) / spacing)) % n
        side = 1.0 - 1e-7 if rng.random() < 0.7 else 1.0 + 1e-7
        if rng.random() < 0.5:  # the clearing's window, about q
            reach = (0.5 * spacing * d + rt) * side
            if reach >= d:
                continue
            p = _rotate(q, rng.choice([-1.0, 1.0]) * math.asin(reach / d)) * (math.sqrt(d * d - reach * reach) / d)
            for k in (k0, (k0 + 1) % n):
                if k not in pts:
                    ranges[k], hit[k], pts[k] = 0.5 * d, True, p
                    p = rng.uniform(-0.2, 0.2, 2)  # the other beam's return: near the robot
        else:  # the chain's window, about a fresh return a
            k = int(rng.integers(n))
            if k in pts:
                continue
            r = float(rng.uniform(0.2, max_range - 0.1))
            gap = (spacing * r + rt) * side
            ranges[k], hit[k], pts[k] = r, True, q + gap * rng.choice([-1.0, 1.0]) * _rotate(q / d, 0.5 * math.pi)
    if not hit.any():
        hit[0], pts[0] = True, np.array([1.0, 0.0])
    keys = np.flatnonzero(hit)
    return LidarScan(ranges, hit, angles, np.array([pts[k] for k in keys]))


@pytest.mark.parametrize("cells", [None, 4096])
@pytest.mark.parametrize("full", [True, False])
def test_returns_on_the_edges_of_the_windows(monkeypatch, full, cells):
    """Pairs just inside and just outside the distances, at the widest bearing offset they can
    have (the tangent of the circle): every search finds those inside (both clear and chain as
    the reference does), including across +-pi."""
    rng = np.random.default_rng(11 + full)
    angles, spacing, _ = _beams(360, 2 * math.pi) if full else _beams(121, 1.5 * math.pi)
    args = dict(beam_angles=angles, beam_spacing=spacing, max_range=4.0, full_circle=full, range_tolerance=0.03,
                trust_no_returns=False)  # fmt: skip
    for trial in range(60):
        mems = [(ObstacleMemory(**args), reference.ObstacleMemory(**args)) for _ in range(1 + trial % 3)]
        pose = Pose2D(0.0, 0.0, 0.0)
        for step in range(3):
            scans = []
            for new, _ in mems:
                if not len(new):
                    r = rng.uniform(0.1, 3.8, 40)
                    b = rng.uniform(-math.pi, math.pi, 40)
                    b[:8] = rng.choice([-1.0, 1.0], 8) * (math.pi - rng.uniform(0, 0.05, 8))  # around +-pi
                    scans.append(_scan_from_points(angles, np.stack([r * np.cos(b), r * np.sin(b)], axis=1), 4.0))
                else:
                    scans.append(_tangent_scan(rng, angles, spacing, 0.03, new._P, 4.0))
            t = 0.02 * step
            add_scans([m[0] for m in mems], scans, [pose] * len(mems), [t] * len(mems), [None] * len(mems))
            reference.add_scans([m[1] for m in mems], scans, [pose] * len(mems), [t] * len(mems), [None] * len(mems))
            for i, (new, old) in enumerate(mems):
                _same_state(new, old, f"trial {trial} step {step} world {i}")


def test_a_tie_for_the_nearest_goes_to_the_lowest_index():
    """Two remembered points exactly as far from a fresh return, on either side of its bearing,
    the later one (higher index) at the lower bearing: the chain continues from the earlier one,
    as the reference's ``np.minimum.reduceat`` over the indices picks it."""
    angles, spacing, _ = _beams(360, 2 * math.pi)
    args = dict(beam_angles=angles, beam_spacing=spacing, max_range=4.0, full_circle=True, trust_no_returns=False)

    def scan(beam: int, point: tuple[float, float]) -> LidarScan:
        ranges, hit = np.full(360, 4.0), np.zeros(360, dtype=bool)
        ranges[beam], hit[beam] = math.hypot(*point), True
        return LidarScan(ranges, hit, angles, np.array([point]))

    new, old = ObstacleMemory(**args), reference.ObstacleMemory(**args)
    pose = Pose2D(0.0, 0.0, 0.0)
    for t, (beam, point) in enumerate([(181, (2.0, 0.03)), (179, (2.0, -0.03)), (180, (2.0, 0.0))]):
        new.add_scan(scan(beam, point), pose, 0.02 * t)
        old.add_scan(scan(beam, point), pose, 0.02 * t)
        _same_state(new, old, f"scan {t}")
    assert old._anchor_time[-1] == 0.0 and old._anchor[-1].tolist() == [2.0, 0.03]  # the first point's chain


def test_scans_of_other_beam_counts_than_the_memory():
    """A scan of fewer beams than the memory's fuses into an empty memory as the reference fuses
    it (no beam is looked up); with points remembered whose beams the scan lacks, both raise
    IndexError; a scan of more beams is read in its first ones."""
    angles, spacing, _ = _beams(360, 2 * math.pi)
    args = dict(beam_angles=angles, beam_spacing=spacing, max_range=4.0, full_circle=True)
    short = LidarScan(np.array([2.0]), np.array([True]), np.array([0.0]), np.array([[2.0, 0.5]]))
    new, old = ObstacleMemory(**args), reference.ObstacleMemory(**args)
    for mem, module in ((new, obstacle_memory), (old, reference)):
        module.add_scans([mem], [short], [Pose2D(0.0, 0.0, 0.0)], [0.0], [None])
    _same_state(new, old, "short scan, empty memory")
    for mem, module in ((new, obstacle_memory), (old, reference)):
        with pytest.raises(IndexError):
            module.add_scans([mem], [short], [Pose2D(0.0, 0.0, 0.0)], [0.02], [None])
    rng = np.random.default_rng(9)
    r = rng.uniform(0.5, 3.5, 400)
    b = rng.uniform(-3, 3, 400)
    long = LidarScan(r, np.ones(400, dtype=bool), np.zeros(400), np.stack([r * np.cos(b), r * np.sin(b)], axis=1))
    new, old = ObstacleMemory(**args), reference.ObstacleMemory(**args)
    for t in range(3):
        new.add_scan(long, Pose2D(0.01 * t, 0.0, 0.0), 0.02 * t)
        old.add_scan(long, Pose2D(0.01 * t, 0.0, 0.0), 0.02 * t)
        _same_state(new, old, f"long scan {t}")
