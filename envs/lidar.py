"""A planar 2-D lidar cast with PyBullet's ``rayTestBatch``."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from sos_safety import ConfigError, Pose2D

from .options import check_number


@dataclass(frozen=True, eq=False)
class LidarScan:
    """One scan.

    Attributes:
        ranges: ``(n_beams,)`` measured range per beam, metres; ``max_range`` where nothing was hit.
        hit: ``(n_beams,)`` bool, the beam returned an obstacle within range.
        angles: ``(n_beams,)`` beam angles in the body frame, radians.
        points: ``(n_hits, 2)`` hit points in the body frame (beams with ``hit``).
    """

    ranges: np.ndarray
    hit: np.ndarray
    angles: np.ndarray
    points: np.ndarray

    @property
    def hit_ranges(self) -> np.ndarray:
        return self.ranges[self.hit]


class BeamPattern:
    """What every planar lidar here shares: ``n_beams`` beams over ``fov`` radians centred on the
    body x axis (evenly spaced around the circle for a full turn, end to end otherwise), the
    range, the height and the noise model (:meth:`finish`)."""

    def __init__(
        self,
        *,
        n_beams: int = 360,
        fov: float = 2.0 * math.pi,
        max_range: float = 5.0,
        height: float = 0.2,
        noise_std: float = 0.0,
    ):
        if not isinstance(n_beams, int) or isinstance(n_beams, bool) or n_beams < 3:
            raise ConfigError(f"lidar_beams must be an integer >= 3, got {n_beams!r}")
        self.n_beams = n_beams
        self.fov = fov = check_number("lidar_fov", fov, maximum=2.0 * math.pi)
        self.max_range = check_number("lidar_range", max_range)
        self.noise_std = check_number("lidar_noise", noise_std, allow_zero=True)
        self.height = float(height)
        full = math.isclose(fov, 2.0 * math.pi)
        self.angles = (
            np.arange(n_beams) * (fov / n_beams) - math.pi if full else np.linspace(-fov / 2, fov / 2, n_beams)
        )
        self.beam_spacing = fov / n_beams if full else fov / (n_beams - 1)
        self._dirs = np.stack([np.cos(self.angles), np.sin(self.angles)], axis=1)

    def finish(self, ranges: np.ndarray, hit: np.ndarray, rng: np.random.Generator | None) -> LidarScan:
        """The scan from noise-free ``ranges`` and ``hit``: Gaussian noise on the returns (one
        ``rng.normal`` draw of ``n_beams`` values, only when ``noise_std > 0``), clipped to
        ``[0, max_range]``, and the hit points in the body frame."""
        if self.noise_std > 0 and rng is not None:
            noisy = ranges + rng.normal(0.0, self.noise_std, self.n_beams)
            ranges = np.where(hit, np.clip(noisy, 0.0, self.max_range), ranges)
        points = self._dirs[hit] * ranges[hit, None]
        return LidarScan(ranges, hit, self.angles, points)


class Lidar(BeamPattern):
    """``n_beams`` rays over ``fov`` radians (centred on the body x axis), at ``height`` metres.

    Gaussian range noise of standard deviation ``noise_std`` (metres) is added to returns, drawn
    from the generator passed to :meth:`scan` so that episodes stay reproducible; noisy ranges are
    clipped to ``[0, max_range]``. Rays ignore the robot itself (its collision filter group).
    """

    def __init__(
        self,
        client: int,
        *,
        n_beams: int = 360,
        fov: float = 2.0 * math.pi,
        max_range: float = 5.0,
        height: float = 0.2,
        noise_std: float = 0.0,
        ignore_group: int = 0,
        threads: int = 0,
    ):
        super().__init__(n_beams=n_beams, fov=fov, max_range=max_range, height=height, noise_std=noise_std)
        self.client = client
        self._mask = 0xFFFF & ~ignore_group if ignore_group else -1
        self._threads = threads

    def scan(self, pose: Pose2D, rng: np.random.Generator | None = None) -> LidarScan:
        """Cast all beams from ``pose`` (world frame)."""
        to = np.empty((self.n_beams, 3))
        to[:, :2] = self._dirs @ (self.max_range * pose.rotation.T) + pose.translation
        to[:, 2] = self.height
        results = p.rayTestBatch(
            [[pose.x, pose.y, self.height]] * self.n_beams,
            to.tolist(),
            numThreads=self._threads,
            collisionFilterMask=self._mask,
            physicsClientId=self.client,
        )
        fraction = np.fromiter((r[2] for r in results), dtype=float, count=self.n_beams)
        hit = np.fromiter((r[0] >= 0 for r in results), dtype=bool, count=self.n_beams)
        return self.finish(np.where(hit, fraction * self.max_range, self.max_range), hit, rng)
