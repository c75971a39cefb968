"""How an environment applies its :class:`~envs.faults.Faults`: the corrupted, late, sparse scan
stream and the late, imprecise execution of commands. The truth stays with the env; what comes
out of here is what the robot gets."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from sos_safety import Pose2D

from .faults import Faults
from .lidar import LidarScan

#: Time comparisons of the control clock (multiples of ``control_dt``) tolerate this, s.
TIME_EPS = 1e-9


def corrupt_scan(
    scan: LidarScan, faults: Faults, rng: np.random.Generator, max_range: float, min_range: float
) -> LidarScan:
    """``scan`` as a faulty lidar reports it (the module docs of :mod:`envs.faults`).

    Ghost returns (``spurious_returns``) lie on a random beam at a uniform range between
    ``min_range`` (the robot's own outline) and the beam's true range.
    """
    f = faults
    if not (f.beam_dropout or f.scan_blackout or f.spurious_returns or f.range_noise or f.range_bias):
        return scan
    n = len(scan.ranges)
    ranges, hit = scan.ranges.copy(), scan.hit.copy()
    if f.range_noise or f.range_bias:
        noisy = ranges + f.range_bias + (rng.normal(0.0, f.range_noise, n) if f.range_noise else 0.0)
        hit &= noisy < max_range  # pushed beyond the range: no return
        ranges = np.where(scan.hit, np.clip(noisy, 0.0, max_range), ranges)
    if f.spurious_returns:
        k = int(rng.poisson(f.spurious_returns))
        if k:
            beams = rng.integers(0, n, k)
            ghost = rng.uniform(min_range, np.maximum(ranges[beams], min_range))
            ranges[beams] = np.minimum(np.where(hit[beams], ranges[beams], max_range), ghost)
            hit[beams] = True
    if f.beam_dropout:
        hit &= rng.random(n) >= f.beam_dropout
    if f.scan_blackout and rng.random() < f.scan_blackout:
        hit[:] = False
    ranges = np.where(hit, ranges, max_range)
    dirs = np.stack([np.cos(scan.angles[hit]), np.sin(scan.angles[hit])], axis=1)
    return LidarScan(ranges, hit, scan.angles, dirs * ranges[hit, None])


@dataclass(frozen=True, eq=False)
class PendingScan:
    """A scan taken but not yet delivered."""

    arrival: float
    taken: float
    odom_pose: Pose2D
    drift: float
    scan: LidarScan


class ScanStream:
    """Scans taken every ``scan_period`` seconds and delivered ``latency`` seconds later."""

    def __init__(self, scan_period: float, latency: float):
        self.scan_period, self.latency = float(scan_period), float(latency)
        self.reset()

    def reset(self) -> None:
        self._pending: deque[PendingScan] = deque()
        self._next = 0.0

    def due(self, now: float) -> bool:
        """A scan is to be taken at ``now``."""
        return now + TIME_EPS >= self._next

    def push(self, now: float, odom_pose: Pose2D, drift: float, scan: LidarScan) -> None:
        self._pending.append(PendingScan(now + self.latency, now, odom_pose, drift, scan))
        # The next scan one period after this one was due (no drift of the scan clock).
        while self._next <= now + TIME_EPS:
            self._next += self.scan_period

    def deliver(self, now: float) -> list[PendingScan]:
        """The scans that have arrived by ``now``, oldest first."""
        out = []
        while self._pending and self._pending[0].arrival <= now + TIME_EPS:
            out.append(self._pending.popleft())
        return out


class CommandPipeline:
    """Commands applied ``latency`` seconds after they are given, each held until the next one
    takes over (the zero twist before the first)."""

    def __init__(self, latency: float):
        self.latency = float(latency)
        self.reset()

    def reset(self) -> None:
        self._queue: deque[tuple[float, np.ndarray]] = deque()
        self._active = np.zeros(3)

    def segments(self, now: float, command: np.ndarray, dt: float) -> list[tuple[np.ndarray, float]]:
        """The piecewise-constant twists ``[(twist, duration), ...]`` executed over
        ``[now, now + dt]`` once ``command`` is given at ``now``."""
        if self.latency <= 0.0:
            self._active = command
            return [(command, dt)]
        self._queue.append((now + self.latency, command))
        out: list[tuple[np.ndarray, float]] = []
        t, end = now, now + dt
        while self._queue and self._queue[0][0] < end - TIME_EPS:
            start, twist = self._queue.popleft()
            if start > t + TIME_EPS:
                out.append((self._active, start - t))
                t = start
            self._active = twist
        out.append((self._active, end - t))
        return out

    def in_flight(self, now: float) -> tuple[tuple[np.ndarray, float], ...]:
        """What will execute from ``now`` until a command given now takes effect: ``latency``
        seconds of ``(twist, duration)`` pieces (empty without latency)."""
        if self.latency <= 0.0:
            return ()
        out, t, active = [], now, self._active
        for start, twist in self._queue:
            if start > t + TIME_EPS:
                out.append((active.copy(), start - t))
                t = start
            active = twist
        if now + self.latency > t + TIME_EPS:
            out.append((active.copy(), now + self.latency - t))
        return tuple(out)


def scale_segments(
    segments: list[tuple[np.ndarray, float]], bound: float, rng: np.random.Generator
) -> list[tuple[np.ndarray, float]]:
    """The twists as executed under ``twist_error = bound``: each component scaled by a factor
    uniform in ``[1 - bound, 1 + bound]``, one draw per control step."""
    if bound <= 0.0:
        return segments
    factor = 1.0 + rng.uniform(-bound, bound, 3)
    return [(twist * factor, d) for twist, d in segments]
