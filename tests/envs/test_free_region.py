"""Free regions from lidar scans: checked against the exact geometry of random worlds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from envs.free_region import FreeRegionExtractor, _sweep_polygon
from envs.robots import densify
from envs.world_map import WorldMap
from sos_safety import Ellipse, GeometryError, Polygon, Pose2D, SemialgebraicSet, certify

ROBOTS = {
    "rectangle": Polygon.rectangle(),
    "triangle": Polygon.triangle(),
    "ellipse": Ellipse((0.3, 0.15)),
    "superellipse": SemialgebraicSet.superellipse(0.32, 0.16, 4),
}
N_BEAMS = 360
ANGLES = np.arange(N_BEAMS) * (2 * math.pi / N_BEAMS) - math.pi


def _scan(world: WorldMap, max_range: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    """Exact lidar returns from the origin (points and ranges), circles only."""
    D = np.stack([np.cos(ANGLES), np.sin(ANGLES)], axis=1)
    C = world.circles
    b = D @ C[:, :2].T
    disc = b * b - (np.sum(C[:, :2] ** 2, axis=1) - C[:, 2] ** 2)
    t = np.where(disc >= 0, b - np.sqrt(np.maximum(disc, 0)), np.inf)
    t = np.where(t > 0, t, np.inf).min(axis=1)
    hit = t < max_range
    return D[hit] * t[hit, None], t[hit]


def _outline(robot, n: int = 1024) -> np.ndarray:
    """Dense boundary samples (a polygon's boundary() gives only its vertices)."""
    B = robot.boundary(n)
    return densify(B, max(2, n // len(B)))


def _circles_to_polygon(circles: np.ndarray, V: np.ndarray) -> float:
    """Exact distance from disks ``(x, y, r)`` to the boundary of the polygon ``V`` (closed form:
    centre-to-segment distances minus the radius; sampling the outline overestimates it on long
    edges)."""
    C, E0 = circles[:, :2], V
    E = np.roll(V, -1, axis=0) - V
    t = np.clip(np.einsum("cek,ek->ce", C[:, None, :] - E0[None], E) / np.einsum("ek,ek->e", E, E), 0.0, 1.0)
    nearest = E0[None] + t[..., None] * E[None]
    return float((np.linalg.norm(C[:, None, :] - nearest, axis=2).min(axis=1) - circles[:, 2]).min())


def _random_world(rng: np.random.Generator, robot, clearance: float) -> WorldMap:
    circles = []
    outline = _outline(robot)
    while len(circles) < 40:
        c = rng.uniform(-5, 5, 2)
        r = rng.uniform(0.05, 0.35)
        placed = WorldMap((-6, 6, -6, 6), circles=np.array([[*c, r]]))
        if placed.distance(outline).min() > clearance and not robot.contains(c[None])[0]:
            circles.append([*c, r])
    return WorldMap((-6, 6, -6, 6), circles=np.array(circles))


def _region_samples(region, rng, n=3000) -> np.ndarray:
    V = region.vertices
    pts = rng.uniform(V.min(0), V.max(0), (n, 2))
    edges = densify(V, 60)
    return np.vstack([pts[region.contains(pts)], edges])


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    name=st.sampled_from(sorted(ROBOTS)),
    clearance=st.sampled_from([0.005, 0.02, 0.1]),
)
def test_region_contains_footprint_and_no_obstacle(seed, name, clearance):
    robot = ROBOTS[name]
    rng = np.random.default_rng(seed)
    world = _random_world(rng, robot, clearance)
    points, ranges = _scan(world)
    extractor = FreeRegionExtractor(robot, margin=0.03, beam_spacing=2 * math.pi / N_BEAMS)
    target = rng.uniform(-3, 3, 2)
    result = extractor.extract(points, target, ranges)
    region = result.region
    assert result.status == "ok"
    # The footprint is inside (exact check of the true shape).
    assert certify(robot, region).contained
    # No lidar point is inside, and the region keeps the margin from every point unless the
    # robot itself is closer (then every margin is capped at the robot's own clearance).
    slack = (region.A @ points.T - region.b[:, None]).max(axis=0)  # distance outside, >= 0
    # (Clearance of the outer polygon F the extractor works with, which contains the shape.)
    outer_clear = _circles_to_polygon(world.circles, extractor.V)
    # (General shapes are certified on boundary samples: faces keep that spacing, extractor._pad.)
    assert slack.min() >= min(0.03, outer_clear) - extractor._pad - 1e-9
    # And the region is free: no sample of it lies in an obstacle (the scan saw what matters).
    assert world.distance(_region_samples(region, rng)).min() >= -1e-9


def test_region_grows_towards_the_reference():
    robot = Polygon.rectangle()
    # A corridor along x: walls at y = +-0.6 sampled densely.
    xs = np.linspace(-4, 4, 400)
    points = np.concatenate([np.stack([xs, np.full_like(xs, 0.6)], 1), np.stack([xs, np.full_like(xs, -0.6)], 1)])
    extractor = FreeRegionExtractor(robot, margin=0.03, beam_spacing=0.0)
    ahead = extractor.extract(points, np.array([3.0, 0.0]))
    assert ahead.seed_length == pytest.approx(1.5)  # the seed sweeps to its maximum length
    assert ahead.region.vertices[:, 0].max() > 2.5
    np.testing.assert_allclose(ahead.region.vertices[:, 1].max(), 0.57, atol=1e-9)  # wall minus margin
    # A wall across the corridor 1 m ahead stops the sweep before it, by the back-off.
    blocked = np.vstack([points, np.stack([np.full(50, 1.0), np.linspace(-0.6, 0.6, 50)], 1)])
    result = extractor.extract(blocked, np.array([3.0, 0.0]))
    assert result.seed_length == pytest.approx(1.0 - 0.315 - 0.03 - 0.1, abs=1e-9)
    assert result.region.vertices[:, 0].max() <= 1.0 - 0.03 + 1e-9


def test_robot_closer_than_margin_keeps_a_region():
    robot = Polygon.rectangle()
    # A wall 1 cm above the robot's top edge.
    xs = np.linspace(-3, 3, 300)
    points = np.stack([xs, np.full_like(xs, 0.16)], 1)
    result = FreeRegionExtractor(robot, margin=0.03, beam_spacing=0.0).extract(points, np.array([2.0, 0.0]))
    assert result.status == "ok"
    assert certify(robot, result.region).contained
    assert result.region.vertices[:, 1].max() <= 0.16 + 1e-9


def test_overlapping_scan_falls_back_to_last_valid_region():
    robot = Polygon.rectangle()
    extractor = FreeRegionExtractor(robot)
    xs = np.linspace(-3, 3, 300)
    wall = np.stack([xs, np.full_like(xs, 0.5)], 1)
    pose = Pose2D(2.0, 1.0, 0.3)
    first = extractor.extract(wall, np.array([1.0, 0.0]), world_pose=pose)
    assert first.status == "ok"
    # A point inside the footprint: this scan's region cannot be valid.
    bad = np.vstack([wall, [[0.1, 0.05]]])
    moved = pose.compose(Pose2D(0.05, 0.0, 0.02))
    second = extractor.extract(bad, np.array([1.0, 0.0]), world_pose=moved)
    assert second.status == "last_valid"
    # It is the first region, expressed in the new body frame.
    corner_world = pose.transform(first.region.vertices)
    np.testing.assert_allclose(moved.transform(second.region.vertices), corner_world, atol=1e-9)
    extractor.reset()
    third = extractor.extract(bad, np.array([1.0, 0.0]), world_pose=moved)
    assert third.status == "invalid" and not certify(robot, third.region).contained
    from sos_safety import SafeTwistController

    sol = SafeTwistController(robot).solve(Pose2D(1.0, 0.0, 0.0), third.region)
    assert sol.status == "unsafe_start" and not np.any(sol.twist) and not sol.certified


def test_sweep_polygon_is_the_minkowski_sum():
    rng = np.random.default_rng(0)
    for V in (Polygon.hexagon().vertices, Polygon.triangle().vertices, Polygon.rectangle().vertices):
        for _ in range(50):
            a = rng.uniform(0, 2 * math.pi)
            d = np.array([math.cos(a), math.sin(a)])
            S = _sweep_polygon(V, np.roll(V, -1, axis=0) - V, d, 0.7)
            both = np.vstack([V, V + 0.7 * d])
            D = rng.normal(size=(40, 2))
            np.testing.assert_allclose((D @ S.T).max(1), (D @ both.T).max(1), atol=1e-12)


def test_bad_options_raise():
    with pytest.raises(GeometryError, match="margin"):
        FreeRegionExtractor(Polygon.rectangle(), margin=-1.0)
    with pytest.raises(GeometryError, match="max_range"):
        FreeRegionExtractor(Polygon.rectangle(), max_range=0.0)
    with pytest.raises(GeometryError, match="shape"):
        FreeRegionExtractor("rectangle")


@pytest.mark.parametrize("name", ["ellipse", "rectangle", "superellipse"])
def test_clearance_never_ratchets_down_when_pushed_against_obstacles(name):
    """Controller, scan and region in a loop, the reference behind a row of posts: the robot
    slides along them but its clearance stays at the margin (or at its start clearance)."""
    from sos_safety import ControllerConfig, SafeTwistController

    robot = ROBOTS[name]
    posts = np.array([[x, 0.45, 0.05] for x in np.arange(-4.0, 8.0, 0.12)])
    world = WorldMap((-6, 10, -6, 6), circles=posts)
    extractor = FreeRegionExtractor(robot, margin=0.03, beam_spacing=2 * math.pi / N_BEAMS)
    ctrl = SafeTwistController(robot, ControllerConfig(dt=0.05, certify_sweep=True))
    pose = Pose2D(0.0, 0.0, 0.3)
    outline = _outline(robot)
    start = world.distance(pose.transform(outline)).min()
    lowest = start
    for _ in range(400):
        local = WorldMap(
            (-20, 20, -20, 20), circles=np.column_stack([pose.inverse().transform(posts[:, :2]), posts[:, 2]])
        )
        points, ranges = _scan(local)
        goal = Pose2D(pose.x + 1.0, 3.0, 1.2).relative_to(pose)  # beyond the posts: it presses on them
        region = extractor.extract(points, goal.translation, ranges).region
        sol = ctrl.solve(goal, region)
        pose = pose.compose(sol.pose)
        lowest = min(lowest, world.distance(pose.transform(outline)).min())
    assert lowest >= min(0.03, start) - 2e-3  # 2 mm: the sagitta between beams at these ranges
    assert lowest < 0.06  # it did press against the posts
