"""The free-region extractor against its code before the speed-ups (``free_region_reference``).

Truth: the verbatim earlier extractor. On random scans of random worlds, from every robot shape,
with targets in every direction, points inside, on and near the footprint, per-point inflation
and unseen-space margins, both must return *equal* regions (every face coefficient), seeds, point
counts and statuses, also through the last-valid fallback across poses.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs.free_region import FreeRegionExtractor
from envs.robots import make_robot
from sos_safety import Pose2D, SemialgebraicSet

from . import free_region_reference as reference

ROBOT_NAMES = ("rectangle", "triangle", "hexagon", "ellipse", "superellipse")


def _scan_points(rng: np.random.Generator, n_disks: int) -> tuple[np.ndarray, np.ndarray]:
    """Lidar returns (body frame) of random disks from the origin, 360 beams, range 5 m."""
    angles = np.arange(360) * (2 * math.pi / 360) - math.pi
    D = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    C = np.column_stack([rng.uniform(-4.5, 4.5, (n_disks, 2)), rng.uniform(0.05, 0.4, n_disks)])
    b = D @ C[:, :2].T
    disc = b * b - (np.sum(C[:, :2] ** 2, axis=1) - C[:, 2] ** 2)
    t = np.where(disc >= 0, b - np.sqrt(np.maximum(disc, 0)), np.inf)
    t = np.where(t > 0, t, np.inf).min(axis=1)
    hit = t < 5.0
    return D[hit] * t[hit, None], t[hit]


def _case(rng: np.random.Generator):
    points, ranges = _scan_points(rng, int(rng.integers(1, 60)))
    extra = rng.uniform(-0.5, 0.5, (int(rng.integers(0, 6)), 2))  # near, on or inside the footprint
    points = np.vstack([points, extra])
    ranges = np.concatenate([ranges, np.hypot(extra[:, 0], extra[:, 1])])
    target = rng.uniform(-3, 3, 2) * (rng.random() < 0.95)  # sometimes (0, 0): the default direction
    inflation = rng.uniform(0, 0.1, len(points)) if rng.random() < 0.5 else None
    unseen = float(rng.uniform(0, 0.2)) if rng.random() < 0.3 else 0.0
    return points, target, (ranges if rng.random() < 0.8 else None), inflation, unseen


def _equal_polytopes(a, b, where):
    np.testing.assert_array_equal(a.A, b.A, err_msg=where)
    np.testing.assert_array_equal(a.b, b.b, err_msg=where)


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_build_and_extract_equal_the_reference(name):
    robot = SemialgebraicSet.superellipse(0.32, 0.16, 4) if name == "superellipse" else make_robot(name)
    rng = np.random.default_rng(ROBOT_NAMES.index(name))
    kw = dict(margin=0.03, noise_floor=0.01, beam_spacing=2 * math.pi / 360, max_range=5.0, seed_length=1.5,
              box_margin=2.0)  # fmt: skip
    fast, truth = FreeRegionExtractor(robot, **kw), reference.FreeRegionExtractor(robot, **kw)
    pose = Pose2D(0.0, 0.0, 0.0)
    statuses = set()
    for k in range(150):
        points, target, ranges, inflation, unseen = _case(rng)
        got, want = (
            fast.build(points, target, ranges, inflation, unseen),
            truth.build(points, target, ranges, inflation, unseen),
        )
        _equal_polytopes(got[0], want[0], f"build {k}")
        assert got[1:] == want[1:], k
        # extract() along a path of poses, so that the last-valid fallback is exercised too.
        pose = pose.compose(Pose2D(*rng.uniform(-0.05, 0.05, 3)))
        reuse = bool(rng.random() < 0.8)
        got = fast.extract(points, target, ranges, pose, inflation, unseen, reuse)
        want = truth.extract(points, target, ranges, pose, inflation, unseen, reuse)
        _equal_polytopes(got.region, want.region, f"extract {k}")
        assert (got.status, got.seed_length, got.n_points, got.footprint_margin) == (
            want.status, want.seed_length, want.n_points, want.footprint_margin,
        ), k  # fmt: skip
        statuses.add(got.status)
    assert statuses >= {"ok", "invalid"}  # both outcomes were compared
