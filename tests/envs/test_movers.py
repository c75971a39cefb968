"""Moving obstacles (envs.movers) and the plaza world (envs.crowd): the exact guarantees checked
densely in time against an independent distance oracle, determinism, validation, the
polygon-disk distance against brute force, lidar hits, and the plaza's start, goal and route."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from matplotlib.path import Path
from scipy.spatial import ConvexHull

from envs.crowd import check_crowd_options, crowd_world
from envs.lidar import Lidar
from envs.movers import MoverBodies, Movers, _StaticDistance, polygon_circle_distance
from envs.route import find_route
from envs.scene import ROBOT_GROUP, BulletScene
from envs.world_map import WorldMap
from sos_safety import ConfigError, InputError, Polygon, Pose2D

RECT = Polygon.rectangle(0.63, 0.3)


# --------------------------------------------------------------------------------------------
# Independent oracle: WorldMap's own distances and the edge of the bounds
# --------------------------------------------------------------------------------------------
def _static_clearance(world: WorldMap, P: np.ndarray) -> np.ndarray:
    x0, x1, y0, y1 = world.bounds
    edge = np.minimum.reduce([P[:, 0] - x0, x1 - P[:, 0], P[:, 1] - y0, y1 - P[:, 1]])
    return np.minimum(world.distance(P), edge)


def _check_guarantees(world: WorldMap, movers: Movers, horizon: float, rng: np.random.Generator) -> None:
    """Speed bound, continuity and static clearance at the knots, at 7 points inside every
    segment and at random times through the public queries."""
    R = movers.radius + movers.clearance
    vmax = movers.max_speed
    T, K = movers.knots(horizon)  # (k,), (k, N, 2)
    n = movers.count
    step = np.linalg.norm(np.diff(K, axis=0), axis=2)
    assert np.all(step <= vmax * movers.dt * (1 + 1e-9))
    at_knots = _static_clearance(world, K.reshape(-1, 2)).reshape(K.shape[:2])
    assert np.all(at_knots >= R - 1e-9)
    # Inside the segments: 7 points each on every segment with an end within 5 cm of the
    # margin (elsewhere the oracle's own 1-Lipschitz bound already clears the whole segment).
    close = np.minimum(at_knots[:-1], at_knots[1:]) < R + step + 0.05
    f = np.linspace(0.0, 1.0, 9)[1:-1, None, None]
    inner = K[:-1][close][None] + f * (K[1:][close] - K[:-1][close])[None]
    assert np.all(_static_clearance(world, inner.reshape(-1, 2)) >= R - 1e-9)
    # ... and through state(t) at random times (between knots, in random order) and at knots.
    times = np.concatenate([rng.uniform(0.0, horizon, 1500), T[:200], T[:200] + 0.5 * movers.dt])
    states = np.array([movers.state(t) for t in times])  # (m, N, 5)
    assert states.shape == (len(times), n, 5)
    assert np.all(states[..., 2] == movers.radius)
    speed = np.hypot(states[..., 3], states[..., 4])
    assert np.all(speed <= vmax)  # exact, no tolerance
    assert np.all(_static_clearance(world, states[..., :2].reshape(-1, 2)) >= R - 1e-9)
    np.testing.assert_allclose(np.array([movers.positions(t) for t in times[:50]]), states[:50, :, :2])
    # Continuity and the speed bound between arbitrary times: |x(t2) - x(t1)| <= vmax |t2 - t1|.
    order = np.argsort(times)
    ts, xs = times[order], states[order][..., :2]
    dt = np.diff(ts)
    dx = np.linalg.norm(np.diff(xs, axis=0), axis=2)
    assert np.all(dx <= vmax * dt[:, None] * (1 + 1e-9) + 1e-12)
    # The reported velocity is the motion's derivative inside a segment.
    t0 = float(rng.uniform(0.0, horizon - 1.0))
    k0 = math.floor(t0 / movers.dt)
    a, b = (k0 + 0.25) * movers.dt, (k0 + 0.75) * movers.dt
    v = (movers.positions(b) - movers.positions(a)) / (b - a)
    np.testing.assert_allclose(v, movers.state(a)[:, 3:], atol=1e-9)


@st.composite
def worlds(draw):
    L = draw(st.floats(4.0, 14.0))
    W = draw(st.floats(3.0, 9.0))
    seed = draw(st.integers(0, 2**32 - 1))
    g = np.random.default_rng(seed)
    nc, nb = draw(st.integers(0, 10)), draw(st.integers(0, 4))
    circles = np.column_stack([g.uniform(0, L, nc), g.uniform(0, W, nc), g.uniform(0.1, 0.6, nc)])
    half = g.uniform(0.1, 1.0, (nb, 2))
    boxes = np.column_stack([g.uniform(0, L, nb), g.uniform(0, W, nb), half, g.uniform(-3, 3, nb)])
    return WorldMap((0.0, L, 0.0, W), circles=circles, boxes=boxes), seed


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    world_seed=worlds(),
    count=st.integers(0, 8),
    speed=st.floats(0.2, 3.0),
    radius=st.floats(0.1, 0.5),
    clearance=st.floats(0.0, 0.2),
)
def test_speed_bound_and_static_clearance_on_random_worlds(world_seed, count, speed, radius, clearance):
    world, seed = world_seed
    try:
        movers = Movers(world, count, speed, radius, clearance, rng=np.random.default_rng(seed))
    except ConfigError:
        assume(False)
    _check_guarantees(world, movers, 12.0, np.random.default_rng(seed + 1))


def test_guarantees_where_movers_press_against_obstacles():
    """A cluttered room: many knots are repaired (slid or stopped), and the margins still hold."""
    g = np.random.default_rng(3)
    circles = np.column_stack([g.uniform(0, 8, 40), g.uniform(0, 5, 40), g.uniform(0.1, 0.3, 40)])
    boxes = np.array([[4.0, 2.5, 1.5, 0.1, 0.4], [2.0, 1.0, 0.1, 0.8, 0.0]])
    world = WorldMap((0.0, 8.0, 0.0, 5.0), circles=circles, boxes=boxes)
    movers = Movers(world, 10, 2.0, 0.2, 0.05, rng=np.random.default_rng(4))
    _check_guarantees(world, movers, 30.0, np.random.default_rng(5))
    assert movers.slides + movers.stops > 0  # the repair path ran


def test_static_distance_with_cell_lists_is_exact():
    """The per-cell obstacle lists of a cluttered map lose nothing: D equals the oracle."""
    g = np.random.default_rng(8)
    circles = np.column_stack([g.uniform(-1, 21, 120), g.uniform(-1, 9, 120), g.uniform(0.05, 0.5, 120)])
    boxes = np.column_stack(
        [g.uniform(0, 20, 12), g.uniform(0, 8, 12), g.uniform(0.05, 2.0, (12, 2)), g.uniform(-3, 3, 12)]
    )
    world = WorldMap((0.0, 20.0, 0.0, 8.0), circles=circles, boxes=boxes)
    field = _StaticDistance(world)
    assert field._shape != (1, 1)
    P = np.vstack([g.uniform([0, 0], [20, 8], (20000, 2)), np.array([[0.0, 0.0], [20.0, 8.0], [13.0, 8.0]])])
    np.testing.assert_allclose(field(P), _static_clearance(world, P), rtol=0, atol=1e-12)
    d, n = field.detail(P[:500])
    np.testing.assert_allclose(d.min(axis=1), _static_clearance(world, P[:500]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(n, axis=2), 1.0)
    outside = g.uniform([-3, -3], [23, 11], (3000, 2))
    outside = outside[(outside[:, 0] < 0) | (outside[:, 0] > 20) | (outside[:, 1] < 0) | (outside[:, 1] > 8)]
    assert np.all(field(outside) < 0)


def test_movers_walk_smoothly_in_the_plaza():
    world = crowd_world(np.random.default_rng(0), RECT).map
    movers = Movers(world, 15, 1.4, rng=np.random.default_rng(1))
    _, K = movers.knots(60.0)
    V = np.diff(K, axis=0) / movers.dt
    speed = np.linalg.norm(V, axis=2)
    accel = np.linalg.norm(np.diff(V, axis=0), axis=2) / movers.dt
    assert speed.mean() > 0.6 * 0.6 * 1.4  # they walk, mostly near their preferred speed
    assert np.percentile(accel, 99.5) < 6.0  # turn-rate and acceleration limits; repairs are rare
    assert np.linalg.norm(K[-1] - K[0], axis=1).max() > 2.0


def test_determinism_and_query_order_independence():
    world = WorldMap((0.0, 10.0, 0.0, 6.0), circles=np.array([[5.0, 3.0, 0.5], [2.0, 2.0, 0.3]]))
    a = Movers(world, 6, 1.2, rng=np.random.default_rng(11))
    b = Movers(world, 6, 1.2, rng=np.random.default_rng(11))
    c = Movers(world, 6, 1.2, rng=np.random.default_rng(12))
    ts = [0.0, 0.013, 1.0, 4.567, 9.99, 20.0]
    late = b.state(33.3)  # b computes far ahead first, a goes step by step
    for t in ts:
        np.testing.assert_array_equal(a.state(t), b.state(t))
    np.testing.assert_array_equal(a.state(33.3), late)
    assert not np.allclose(a.state(5.0), c.state(5.0))
    # The caller's generator is drawn from once: using it afterwards changes nothing.
    g1, g2 = np.random.default_rng(5), np.random.default_rng(5)
    m1 = Movers(world, 3, 1.0, rng=g1)
    m2 = Movers(world, 3, 1.0, rng=g2)
    g1.random(1000)
    np.testing.assert_array_equal(m1.state(7.0), m2.state(7.0))


def test_keep_out_at_start_and_shapes():
    world = WorldMap((0.0, 12.0, 0.0, 6.0), circles=np.array([[6.0, 3.0, 0.4]]))
    keep = np.array([[1.0, 3.0, 2.0], [11.0, 3.0, 1.5]])
    for seed in range(5):
        m = Movers(world, 12, 1.0, 0.3, keep_out=keep, rng=np.random.default_rng(seed))
        P = m.positions(0.0)
        gap = np.hypot(P[:, None, 0] - keep[None, :, 0], P[:, None, 1] - keep[None, :, 1]) - keep[:, 2] - 0.3
        assert gap.min() >= 0.0
    assert m.max_speed == 1.0 and m.count == 12
    empty = Movers(world, 0, 1.0, rng=np.random.default_rng(0))
    assert empty.state(3.0).shape == (0, 5) and empty.positions(0.5).shape == (0, 2)
    with pytest.raises(InputError):
        m.state(-1.0)
    with pytest.raises(InputError):
        m.state(float("nan"))


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"count": -1}, "movers"),
        ({"count": 2.5}, "movers"),
        ({"count": True}, "movers"),
        ({"count": "3"}, "movers"),
        ({"max_speed": 0.0}, "mover_speed"),
        ({"max_speed": -1.0}, "mover_speed"),
        ({"max_speed": float("inf")}, "mover_speed"),
        ({"max_speed": float("nan")}, "mover_speed"),
        ({"radius": 0.0}, "mover_radius"),
        ({"radius": float("nan")}, "mover_radius"),
        ({"radius": -0.2}, "mover_radius"),
    ],
)
def test_config_errors_name_the_option(kwargs, name):
    args = {"count": 3, "max_speed": 1.0, "radius": 0.25} | kwargs
    world = WorldMap((0.0, 5.0, 0.0, 5.0))
    with pytest.raises(ConfigError, match=name):
        Movers(world, args["count"], args["max_speed"], args["radius"], rng=np.random.default_rng(0))


def test_config_error_when_free_space_is_too_small():
    tiny = WorldMap((0.0, 1.0, 0.0, 1.0))
    with pytest.raises(ConfigError, match="free space is too small"):
        Movers(tiny, 1, 1.0, radius=0.6, rng=np.random.default_rng(0))
    full = WorldMap((0.0, 4.0, 0.0, 4.0), boxes=np.array([[2.0, 2.0, 1.9, 1.9, 0.0]]))
    with pytest.raises(ConfigError, match="free space is too small"):
        Movers(full, 2, 1.0, rng=np.random.default_rng(0))
    room = WorldMap((0.0, 4.0, 0.0, 4.0))
    with pytest.raises(ConfigError, match="free space is too small"):  # all of it kept out
        Movers(room, 1, 1.0, keep_out=[(2.0, 2.0, 3.0)], rng=np.random.default_rng(0))


# --------------------------------------------------------------------------------------------
# polygon_circle_distance against brute force
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(6))
def test_polygon_circle_distance_matches_dense_sampling(seed):
    g = np.random.default_rng(seed)
    pts = g.normal(size=(int(g.integers(3, 12)), 2)) * g.uniform(0.2, 1.5, 2)
    V = pts[ConvexHull(pts).vertices]  # counter-clockwise
    centres = g.uniform(V.min(0) - 1.0, V.max(0) + 1.0, (200, 2))
    radii = g.uniform(0.0, 0.5, 200)
    d = polygon_circle_distance(V, centres, radii)
    # Brute force: the boundary sampled every ~1 mm and an independent inside test.
    E = np.roll(V, -1, axis=0) - V
    per = np.maximum((np.linalg.norm(E, axis=1) / 1e-3).astype(int), 2)
    boundary = np.vstack([V[i] + np.linspace(0, 1, per[i], endpoint=False)[:, None] * E[i] for i in range(len(V))])
    dist = np.min(np.linalg.norm(centres[:, None, :] - boundary[None], axis=2), axis=1)
    inside = Path(V).contains_points(centres)
    brute = np.where(inside, -dist, dist) - radii
    np.testing.assert_allclose(d, brute, atol=5e-4)
    assert np.all(d[~inside] <= brute[~inside] + 1e-12)  # a sample is never nearer than the polygon
    # Clockwise input, a scalar radius and vertices are handled too.
    np.testing.assert_allclose(polygon_circle_distance(V[::-1], centres, radii), d)
    np.testing.assert_allclose(polygon_circle_distance(V, V, 0.0), 0.0, atol=1e-12)


def test_polygon_circle_distance_rejects_bad_input():
    sq = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    assert polygon_circle_distance(sq, [[0.5, 0.5]], [0.1])[0] == pytest.approx(-0.6)
    assert polygon_circle_distance(sq, [[3.0, 0.5]], [0.5])[0] == pytest.approx(1.5)
    for bad in (
        (sq[:2], [[0.0, 0.0]], [0.1]),
        (np.zeros((3, 2)), [[0.0, 0.0]], [0.1]),
        (sq, [[np.nan, 0.0]], [0.1]),
        (sq, [[0.0, 0.0]], [-0.1]),
        (sq, [[0.0, 0.0]], [0.1, 0.2]),
    ):
        with pytest.raises(InputError):
            polygon_circle_distance(*bad)


# --------------------------------------------------------------------------------------------
# PyBullet bodies and the lidar
# --------------------------------------------------------------------------------------------
def test_lidar_sees_mover_bodies_and_follows_them():
    world = WorldMap((0.0, 10.0, 0.0, 10.0))
    scene = BulletScene()
    try:
        scene.build(world, RECT)
        scene.set_robot_pose(Pose2D(5.0, 5.0, 0.0))
        bodies = MoverBodies(scene.client, 2, 0.25)
        lidar = Lidar(scene.client, n_beams=360, max_range=5.0, ignore_group=ROBOT_GROUP)
        pose = Pose2D(5.0, 5.0, 0.0)
        assert not lidar.scan(pose).hit.any()  # parked below the floor
        bodies.set_positions(np.array([[7.0, 5.0], [5.0, 8.0]]))
        scan = lidar.scan(pose)
        front, left = 180, 270  # beams at body angles 0 and +pi/2
        assert scan.hit[front] and scan.hit[left]
        assert scan.ranges[front] == pytest.approx(2.0 - 0.25, abs=2e-3)
        assert scan.ranges[left] == pytest.approx(3.0 - 0.25, abs=2e-3)
        assert np.count_nonzero(scan.hit) < 60  # only the two narrow bodies
        bodies.set_positions(np.array([[3.0, 5.0], [5.0, 2.0]]))  # now behind and to the right
        scan = lidar.scan(pose)
        assert not scan.hit[front] and not scan.hit[left]
        assert scan.hit[0] and scan.ranges[0] == pytest.approx(1.75, abs=2e-3)
        assert scan.hit[90] and scan.ranges[90] == pytest.approx(2.75, abs=2e-3)
        with pytest.raises(InputError):
            bodies.set_positions(np.zeros((3, 2)))
        bodies.remove()
        assert not lidar.scan(pose).hit.any()
        assert len(MoverBodies(scene.client, 0, 0.25).ids) == 0
    finally:
        scene.close()


def test_query_cost_at_50_hz():
    world = crowd_world(np.random.default_rng(2), RECT).map
    movers = Movers(world, 20, 1.5, rng=np.random.default_rng(3))
    t0 = time.perf_counter()
    for k in range(3000):  # 60 s of simulation at 50 Hz, computing the knots as it goes
        movers.state(k * 0.02)
    mean = (time.perf_counter() - t0) / 3000
    assert mean < 1e-3


# --------------------------------------------------------------------------------------------
# The plaza
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1])
def test_crowd_world_start_goal_route_and_gaps(seed):
    w = crowd_world(np.random.default_rng(seed), RECT)
    L, W = 20.0, 10.0
    assert w.map.bounds == (0.0, L, 0.0, W)
    assert (w.start.x, w.start.y, w.start.yaw) == (1.0, W / 2, 0.0)
    assert (w.goal.x, w.goal.y, w.goal.yaw) == (L - 1.0, W / 2, 0.0)
    np.testing.assert_array_equal(w.path, [[1.0, W / 2], [L - 1.0, W / 2]])
    ends = w.path
    n_c = len(w.map.circles)
    inner = np.delete(w.map.obstacle_distances(ends), np.arange(n_c, n_c + 4), axis=1)  # not the walls
    assert inner.min() >= 1.5  # clear_radius around start and goal
    assert 4 <= w.facts["pillars"] <= 8 and 1 <= w.facts["benches"] <= 3
    C = w.map.circles
    assert np.all((C[:, 2] >= 0.2) & (C[:, 2] <= 0.4))
    assert find_route(w.map, RECT, ends[0], ends[1], clearance=0.05).exists
    # Gaps >= 1 m between obstacles and to the walls: sample each obstacle's outline densely.
    outlines = []
    for x, y, r in C:
        a = np.linspace(0, 2 * np.pi, 400, endpoint=False)
        outlines.append(np.column_stack([x + r * np.cos(a), y + r * np.sin(a)]))
    corners = w.map.box_corners()[4:]  # the first four boxes are the walls
    for cs in corners:
        E = np.roll(cs, -1, axis=0) - cs
        outlines.append(np.vstack([cs[i] + np.linspace(0, 1, 200, endpoint=False)[:, None] * E[i] for i in range(4)]))
    for i, o in enumerate(outlines):
        assert np.min(np.minimum.reduce([o[:, 0], L - o[:, 0], o[:, 1], W - o[:, 1]])) >= 1.0 - 1e-9
        for o2 in outlines[i + 1 :]:
            assert np.min(np.linalg.norm(o[:, None] - o2[None], axis=2)) >= 1.0 - 1e-9
    # Same seed, same plaza.
    again = crowd_world(np.random.default_rng(seed), RECT)
    np.testing.assert_array_equal(again.map.circles, w.map.circles)
    np.testing.assert_array_equal(again.map.boxes, w.map.boxes)


def test_crowd_options_are_checked():
    good = {"length": 20.0, "width": 10.0, "n_pillars": (4, 8), "pillar_radius": (0.2, 0.4)}
    check_crowd_options(**good)
    for bad, word in (
        ({"length": 3.0}, "length"),
        ({"n_pillars": (5, 2)}, "n_pillars"),
        ({"pillar_radius": (0.0, 0.4)}, "pillar_radius"),
        ({"n_pillars": "many"}, "numbers"),
        ({"width": 4.0, "pillar_radius": (0.2, 2.0)}, "no room"),
    ):
        with pytest.raises(ConfigError, match=word):
            check_crowd_options(**(good | bad))
    with pytest.raises(ConfigError, match="min_gap"):
        crowd_world(np.random.default_rng(0), RECT, min_gap=0.0)
