"""Tests of envs.route: geometric truths, conservativeness of free cells and routes, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs import route
from envs.route import configuration_space, conservative_padding, find_route
from envs.world_map import WorldMap
from sos_safety import Ellipse, Polygon, Shape

RECT = Polygon.rectangle(0.63, 0.3)


# --------------------------------------------------------------------------------------------
# Independent geometric oracle: dense samples of the placed footprint against the exact map
# --------------------------------------------------------------------------------------------
def _footprint_samples(robot: Shape) -> np.ndarray:
    """Boundary (dense along polygon edges) and interior points of the footprint, body frame."""
    if isinstance(robot, Polygon):
        V = robot.vertices
        t = np.linspace(0.0, 1.0, 64, endpoint=False)[:, None, None]
        edge = (V[None] + t * (np.roll(V, -1, axis=0) - V)[None]).reshape(-1, 2)
    else:
        edge = robot.boundary(256)
    r = robot.radius
    g = np.linspace(-r, r, 25)
    grid = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    return np.vstack([edge, grid[robot.contains(grid)]])


def _placement_clearance(world: WorldMap, robot: Shape, poses: np.ndarray) -> np.ndarray:
    """Per pose ``(x, y, yaw)``: min over footprint samples of the distance to obstacles and to
    the edge of the area (negative when a sample is inside an obstacle or outside the area)."""
    q = _footprint_samples(robot)
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    wx = poses[:, None, 0] + c[:, None] * q[:, 0] - s[:, None] * q[:, 1]
    wy = poses[:, None, 1] + s[:, None] * q[:, 0] + c[:, None] * q[:, 1]
    pts = np.stack([wx, wy], axis=-1).reshape(-1, 2)
    x0, x1, y0, y1 = world.bounds
    edge = np.minimum.reduce([pts[:, 0] - x0, x1 - pts[:, 0], pts[:, 1] - y0, y1 - pts[:, 1]])
    d = np.minimum(world.distance(pts), edge)
    return d.reshape(len(poses), -1).min(axis=1)


def _wall_with_gap(gap: float, thickness: float = 0.1) -> WorldMap:
    """A 4 x 3 m area cut at x = 2 by a wall with one gap of width ``gap`` centred at y = 1.5."""
    H, yc = 3.0, 1.5
    lo, hi = yc - gap / 2, yc + gap / 2
    boxes = [[2.0, lo / 2, thickness / 2, lo / 2, 0.0], [2.0, (hi + H) / 2, thickness / 2, (H - hi) / 2, 0.0]]
    return WorldMap((0.0, 4.0, 0.0, H), boxes=np.array(boxes))


def _l_corridor(width: float) -> WorldMap:
    """3 x 3 m area whose only free part is an L: y < width (along x), then x > 3 - width (up)."""
    half = (3.0 - width) / 2
    return WorldMap((0.0, 3.0, 0.0, 3.0), boxes=np.array([[half, 3.0 - half, half, half, 0.0]]))


#: Start and goal in the random worlds, clear of the area's edges.
A, B = (0.6, 0.6), (3.4, 2.4)


def _random_world(rng: np.random.Generator) -> WorldMap:
    """4 x 3 m with 4-9 trees and 1-2 rotated boxes, kept off the start and goal."""
    n = int(rng.integers(4, 10))
    circles = np.column_stack([rng.uniform(0, 4, n), rng.uniform(0, 3, n), rng.uniform(0.08, 0.3, n)])
    m = int(rng.integers(1, 3))
    boxes = np.column_stack(
        [rng.uniform(0, 4, m), rng.uniform(0, 3, m), rng.uniform(0.05, 0.4, m), rng.uniform(0.05, 0.4, m)]
        + [rng.uniform(-math.pi, math.pi, m)]
    )
    keep = np.minimum(np.hypot(*(circles[:, :2] - A).T), np.hypot(*(circles[:, :2] - B).T)) > 0.7
    keep_b = np.minimum(np.hypot(*(boxes[:, :2] - A).T), np.hypot(*(boxes[:, :2] - B).T)) > 0.9
    return WorldMap((0.0, 4.0, 0.0, 3.0), circles=circles[keep], boxes=boxes[keep_b])


def _forest(rng: np.random.Generator) -> WorldMap:
    n = 150
    trees = np.column_stack([rng.uniform(0, 8, n), rng.uniform(2, 34, n), rng.uniform(0.1, 0.25, n)])
    return WorldMap((0.0, 8.0, 0.0, 36.0), circles=trees)


# --------------------------------------------------------------------------------------------
# Geometric truths
# --------------------------------------------------------------------------------------------
def test_oracle_sees_collisions():
    """The oracle used below must itself be able to report a collision."""
    world = _wall_with_gap(0.25)
    inside_wall = np.array([[2.0, 0.5, 0.0]])
    across_edge = np.array([[0.1, 1.0, 0.0]])  # the rectangle pokes out of the area
    free = np.array([[1.0, 1.0, 0.0]])
    assert _placement_clearance(world, RECT, inside_wall)[0] < 0
    assert _placement_clearance(world, RECT, across_edge)[0] < 0
    assert _placement_clearance(world, RECT, free)[0] > 0


def test_wide_gap_passes_lengthwise_narrow_gap_does_not():
    wide = find_route(_wall_with_gap(0.6), RECT, (0.8, 0.8), (3.2, 2.2))
    assert wide.exists
    narrow = find_route(_wall_with_gap(0.25), RECT, (0.8, 0.8), (3.2, 2.2))
    assert not narrow.exists
    # Both sides are roomy: the robot may stand there at every heading.
    assert len(narrow.start_headings) == 16 and len(narrow.goal_headings) == 16


def test_wide_gap_route_goes_through_the_gap_lengthwise():
    res = find_route(_wall_with_gap(0.6), RECT, (0.8, 0.8), (3.2, 2.2), compute_path=True)
    assert res.exists and res.path is not None
    # Interpolate the path at the wall (x = 2): the heading there is along x (0 or pi).
    p = res.path
    crossing = np.flatnonzero((p[:-1, 0] - 2.0) * (p[1:, 0] - 2.0) <= 0)
    assert crossing.size
    yaw = p[crossing, 2]
    assert np.all(np.abs(np.sin(yaw)) < 1e-9)


def test_empty_world_has_route_and_start_in_obstacle_has_none():
    empty = WorldMap((0.0, 3.0, 0.0, 2.0))
    res = find_route(empty, RECT, (0.5, 0.5), (2.5, 1.5))
    assert res.exists and len(res.start_headings) == 16
    tree = WorldMap((0.0, 3.0, 0.0, 2.0), circles=np.array([[0.5, 0.5, 0.2]]))
    res = find_route(tree, RECT, (0.5, 0.5), (2.5, 1.5))
    assert not res.exists and res.start_headings.size == 0
    # Standing on the edge of the area: the footprint would leave it.
    res = find_route(empty, RECT, (0.0, 1.0), (2.5, 1.5))
    assert not res.exists


def test_l_corridor_needs_rotation():
    """A 0.55 m L-corridor: the rectangle fits each leg only along it, so it has to turn at the
    corner (it can: L/2 + w = 0.615 < 0.55 sqrt 2 = 0.778 leaves room for the padding); a disc of
    diameter 0.6 cannot enter at all.

    The 0.45 m corridor of the brief is left out on purpose: turning there leaves the rectangle
    9 mm (L/2 + w + rho (1 + sqrt 2) <= W sqrt 2), less than any practical padding.
    """
    width = 0.55
    world = _l_corridor(width)
    start, goal = (0.5, width / 2), (3.0 - width / 2, 2.5)
    res = find_route(world, RECT, start, goal, resolution=0.02, n_headings=32, compute_path=True)
    assert res.exists
    # At the start only headings along x fit, at the goal only headings along y.
    assert res.start_headings.size and np.all(np.abs(np.sin(res.start_headings)) < 0.5)
    assert res.goal_headings.size and np.all(np.abs(np.cos(res.goal_headings)) < 0.5)
    assert np.ptp(res.path[:, 2]) >= math.pi / 3  # the route turns from one leg into the other
    disc = find_route(world, Ellipse((0.3, 0.3)), start, goal, resolution=0.02, n_headings=32)
    assert not disc.exists


# --------------------------------------------------------------------------------------------
# Conservativeness
# --------------------------------------------------------------------------------------------
CASES = [
    (RECT, 0.05, 16, 0.0),
    (Polygon.triangle(), 0.05, 16, 0.0),  # no central symmetry: catches a kernel not reflected
    (Ellipse((0.3, 0.15)), 0.05, 12, 0.0),
    (RECT, 0.1, 8, 0.05),  # coarse grid: large padding terms, with a clearance
]


@pytest.mark.parametrize("robot, h, n, clearance", CASES)
def test_free_cells_are_free_and_far_cells_are_not_blocked(robot, h, n, clearance):
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(4):
        world = _random_world(rng)
        res = find_route(world, robot, A, B, resolution=h, n_headings=n, clearance=clearance)
        cs = configuration_space(world, robot, resolution=h, n_headings=n, clearance=clearance)
        idx = np.argwhere(cs.free)
        idx = idx[rng.choice(len(idx), size=min(200, len(idx)), replace=False)]
        centre = cs.centres(idx[:, 0], idx[:, 1])
        yaw = cs.headings[idx[:, 2]]
        # The guarantee covers the cell centre at the grid heading, any position within half a
        # cell diagonal at that heading, and half a heading step either way at the centre.
        shift = rng.uniform(-h / 2, h / 2, (len(idx), 2))
        turn = rng.uniform(-math.pi / n, math.pi / n, len(idx))
        poses = np.vstack(
            [
                np.column_stack([centre, yaw]),
                np.column_stack([centre + shift, yaw]),
                np.column_stack([centre, yaw + turn]),
            ]
        )
        assert np.all(_placement_clearance(world, robot, poses) >= clearance - 1e-9)
        checked += len(poses)

        # Two-sided: a cell whose footprint is clearly away from everything must be free (the
        # blocking raster centre is within h / sqrt 2 of an obstacle, the kernel within rho).
        nx, ny, _ = cs.shape
        ii, jj, kk = rng.integers(0, nx, 400), rng.integers(0, ny, 400), rng.integers(0, n, 400)
        far_poses = np.column_stack([cs.centres(ii, jj), cs.headings[kk]])
        far = _placement_clearance(world, robot, far_poses) > cs.padding + h / math.sqrt(2) + 0.02
        assert far.any()
        assert np.all(cs.free[ii[far], jj[far], kk[far]])
        assert res.cells_free_fraction == pytest.approx(cs.free.mean())
    assert checked > 0


@pytest.mark.parametrize("robot", [RECT, Polygon.triangle()])
def test_found_paths_are_collision_free_along_the_whole_motion(robot):
    rng = np.random.default_rng(11)
    found = 0
    for _ in range(6):
        world = _random_world(rng)
        res = find_route(world, robot, A, B, compute_path=True)
        if not res.exists:
            assert res.path is None
            continue
        found += 1
        p = res.path
        assert np.allclose(p[0, :2], A) and np.allclose(p[-1, :2], B)
        moves = np.diff(p, axis=0)
        # Each segment is a pure translation or a pure rotation.
        assert np.all((np.abs(moves[:, 2]) < 1e-12) | (np.linalg.norm(moves[:, :2], axis=1) < 1e-12))
        n_sub = np.maximum(np.ceil(np.linalg.norm(moves[:, :2], axis=1) / 0.01), np.ceil(np.abs(moves[:, 2]) / 0.02))
        poses = np.vstack([p[i] + np.linspace(0.0, 1.0, int(m) + 1)[:, None] * moves[i] for i, m in enumerate(n_sub)])
        assert np.all(_placement_clearance(world, robot, poses) >= 0.0)
    assert found >= 2


def test_unpadded_kernel_is_caught(monkeypatch):
    """Mutation check: without the padding the free cells are no longer free, and the property
    test above notices (so it can fail)."""
    monkeypatch.setattr(route, "conservative_padding", lambda *args, **kwargs: 0.0)
    rng = np.random.default_rng(7)
    h, n = 0.1, 8
    worst = np.inf
    for _ in range(4):
        world = _random_world(rng)
        cs = configuration_space(world, RECT, resolution=h, n_headings=n)
        idx = np.argwhere(cs.free)
        idx = idx[rng.choice(len(idx), size=min(1500, len(idx)), replace=False)]
        centre = cs.centres(idx[:, 0], idx[:, 1])
        turn = rng.uniform(-math.pi / n, math.pi / n, len(idx))
        poses = np.column_stack([centre, cs.headings[idx[:, 2]] + turn])
        worst = min(worst, _placement_clearance(world, RECT, poses).min())
    assert worst < 0


def test_padding_formula():
    h, n = 0.05, 16
    expected = 0.1 + h / math.sqrt(2) + max(h / math.sqrt(2), RECT.radius * math.pi / n)
    assert conservative_padding(RECT, h, n, 0.1) == pytest.approx(expected)
    # Fine grids: the rotation term dominates.
    assert conservative_padding(RECT, 0.01, 16) == pytest.approx(0.01 / math.sqrt(2) + RECT.radius * math.pi / 16)


# --------------------------------------------------------------------------------------------
# Symmetry and world-generation scale
# --------------------------------------------------------------------------------------------
def test_swapping_start_and_goal_gives_the_same_answer():
    rng = np.random.default_rng(3)
    answers = set()
    for _ in range(8):
        world = _random_world(rng)
        # A wall across the area at x = 2 with a gap from hopeless to roomy.
        gap, yc = rng.uniform(0.3, 0.9), rng.uniform(0.8, 2.2)
        lo, hi = yc - gap / 2, yc + gap / 2
        wall = [[2.0, lo / 2, 0.05, lo / 2, 0.0], [2.0, (hi + 3.0) / 2, 0.05, (3.0 - hi) / 2, 0.0]]
        world = WorldMap(world.bounds, circles=world.circles, boxes=np.vstack([world.boxes, wall]))
        a, b = (rng.uniform(0.5, 1.5), rng.uniform(0.5, 2.5)), (rng.uniform(2.5, 3.5), rng.uniform(0.5, 2.5))
        fwd = find_route(world, RECT, a, b)
        bwd = find_route(world, RECT, b, a)
        assert fwd.exists == bwd.exists
        assert np.array_equal(fwd.start_headings, bwd.goal_headings)
        assert np.array_equal(fwd.goal_headings, bwd.start_headings)
        answers.add(fwd.exists)
    assert answers == {True, False}  # the sample exercises both answers


def test_forest_world_generation_case():
    world = _forest(np.random.default_rng(0))
    res = find_route(world, RECT, (4.0, 1.0), (4.0, 35.0))
    assert res.exists
    assert 0.0 < res.cells_free_fraction < 1.0
    assert res.padding == pytest.approx(conservative_padding(RECT, 0.05, 16))
    # A wall of trees across the forest closes it.
    wall = np.column_stack([np.arange(0.1, 8.0, 0.3), np.full(27, 18.0), np.full(27, 0.2)])
    closed = WorldMap(world.bounds, circles=np.vstack([world.circles, wall]))
    assert not find_route(closed, RECT, (4.0, 1.0), (4.0, 35.0)).exists


# --------------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------------
WORLD = WorldMap((0.0, 3.0, 0.0, 2.0))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"resolution": 0.0}, "resolution"),
        ({"resolution": -0.05}, "resolution"),
        ({"resolution": float("nan")}, "resolution"),
        ({"resolution": float("inf")}, "resolution"),
        ({"resolution": "0.05"}, "resolution"),
        ({"n_headings": 3}, "n_headings"),
        ({"n_headings": 8.0}, "n_headings"),
        ({"n_headings": True}, "n_headings"),
        ({"clearance": -0.1}, "clearance"),
        ({"clearance": float("nan")}, "clearance"),
        ({"start": (-0.1, 1.0)}, "outside"),
        ({"goal": (1.0, 2.5)}, "outside"),
        ({"start": (float("nan"), 1.0)}, "finite"),
        ({"goal": (1.0, float("inf"))}, "finite"),
        ({"start": (1.0, 1.0, 0.0)}, "two numbers"),
        ({"start": "ab"}, "two numbers"),
        ({"resolution": 1e-4}, "exceeds"),
        ({"world": "map"}, "WorldMap"),
        ({"robot": (0.3, 0.15)}, "Shape"),
    ],
)
def test_bad_input_raises_value_error(kwargs, message):
    args = {"world": WORLD, "robot": RECT, "start": (0.5, 0.5), "goal": (2.5, 1.5)}
    for key in ("world", "robot", "start", "goal"):
        if key in kwargs:
            args[key] = kwargs.pop(key)
    with pytest.raises(ValueError, match=message):
        find_route(args["world"], args["robot"], args["start"], args["goal"], **kwargs)
