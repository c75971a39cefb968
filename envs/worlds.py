"""World generators: the L-turn corridor and the seeded forest.

Each returns a :class:`World`: the obstacles as a :class:`~envs.world_map.WorldMap`, the start
and goal poses, the global path (a polyline used for progress, local references and the
tracking-error metric) and a few facts about the world.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from sos_safety import ConfigError, Pose2D, Shape

from .route import find_route
from .world_map import WorldMap

logger = logging.getLogger(__name__)

WALL_THICKNESS = 0.1


@dataclass(frozen=True, eq=False)
class World:
    """A generated world.

    Attributes:
        map: the obstacles.
        start, goal: world poses.
        path: ``(K, 2)`` global path from start to goal.
        facts: world statistics (tree count, narrowest gap, generation attempts, ...).
    """

    map: WorldMap
    start: Pose2D
    goal: Pose2D
    path: np.ndarray
    facts: dict = field(default_factory=dict)


def _box(x0: float, x1: float, y0: float, y1: float) -> list[float]:
    return [(x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 2, (y1 - y0) / 2, 0.0]


def lturn_world(corridor_width: float = 0.68, first_leg: float = 3.0, second_leg: float = 3.0) -> World:
    """A corridor along +x that turns 90 degrees left into a corridor along +y.

    The first leg spans ``x in [0, first_leg]``, ``y in [0, w]``; the corner square is
    ``[first_leg, first_leg + w] x [0, w]``; the second leg rises to ``y = second_leg``. Start:
    0.6 m into the first leg facing +x; goal: 0.6 m before the end of the second leg facing +y.
    The default width 0.68 m is below 0.63 m plus the default free-region margin on both sides
    (0.69 m), so the 0.63 m x 0.3 m rectangle cannot travel the second leg sideways: it has to
    turn in the corner, where only a diagonal convex region leaves it room.
    """
    w, L1, L2, t = float(corridor_width), float(first_leg), float(second_leg), WALL_THICKNESS
    if not (math.isfinite(w) and 0.2 <= w <= 5.0):
        raise ConfigError(f"corridor_width must be in [0.2, 5] m, got {corridor_width!r}")
    for name, value in (("first_leg", L1), ("second_leg", L2)):
        if not (math.isfinite(value) and value >= w + 1.5):
            raise ConfigError(f"{name} must be at least corridor_width + 1.5 m, got {value!r}")
    boxes = [
        _box(-t, L1 + w + t, -t, 0.0),  # outer wall of the first leg and the corner
        _box(-t, L1, w, w + t),  # inner wall of the first leg
        _box(-t, 0.0, 0.0, w),  # cap behind the start
        _box(L1 + w, L1 + w + t, 0.0, L2 + t),  # outer wall of the second leg
        _box(L1 - t, L1, w, L2 + t),  # inner wall of the second leg
        _box(L1, L1 + w, L2, L2 + t),  # cap beyond the goal
    ]
    world = WorldMap((-t, L1 + w + t, -t, L2 + t), boxes=np.array(boxes))
    start = Pose2D(0.6, w / 2, 0.0)
    goal = Pose2D(L1 + w / 2, L2 - 0.6, math.pi / 2)
    path = np.array([[start.x, start.y], [L1 + w / 2, w / 2], [goal.x, goal.y]])
    return World(world, start, goal, path, {"corridor_width": w})


def _sample_linear_density(rng: np.random.Generator, n: int, length: float, d0: float, d1: float) -> np.ndarray:
    """``n`` samples of ``x in [0, length]`` with density proportional to ``d0 + (d1 - d0) x / length``."""
    u = rng.random(n)
    if math.isclose(d0, d1):
        return u * length
    # CDF F(x) = (d0 x + (d1 - d0) x^2 / (2 L)) / ((d0 + d1) L / 2); solve F(x) = u for x.
    a = (d1 - d0) / (2 * length)
    c = -u * (d0 + d1) * length / 2
    return (-d0 + np.sqrt(d0 * d0 - 4 * a * c)) / (2 * a)


def check_forest_options(length, width, density, tree_radius, min_gap, **_) -> None:
    """Raise :class:`~sos_safety.ConfigError` naming the first invalid forest option."""
    try:
        L, W = float(length), float(width)
        d0, d1 = (float(v) for v in density)
        r0, r1 = (float(v) for v in tree_radius)
        gap = float(min_gap)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"forest options must be numbers (density and tree_radius pairs): {exc}") from exc
    if not (math.isfinite(L) and math.isfinite(W) and L >= 6 and W >= 2):
        raise ConfigError(f"forest length and width must be at least 6 m and 2 m, got {length!r}, {width!r}")
    if not (d0 >= 0 and d1 >= 0 and math.isfinite(d0 + d1)):
        raise ConfigError(f"density must be two finite numbers >= 0 (trees per m^2), got {density!r}")
    if not (0 < r0 <= r1 and math.isfinite(r1)):
        raise ConfigError(f"tree_radius must be (min, max) with 0 < min <= max, got {tree_radius!r}")
    if not (math.isfinite(gap) and gap > 0):
        raise ConfigError(f"min_gap must be a positive number, got {min_gap!r}")
    if 2 * (r1 + gap) >= W:
        raise ConfigError(f"tree_radius and min_gap leave no room across a {W} m wide forest")


def forest_world(
    rng: np.random.Generator,
    robot: Shape,
    *,
    length: float = 36.0,
    width: float = 8.0,
    density: tuple[float, float] = (0.1, 0.6),
    tree_radius: tuple[float, float] = (0.1, 0.25),
    min_gap: float = 0.4,
    clear_radius: float = 1.5,
    route_clearance: float = 0.05,
    max_attempts: int = 20,
) -> World:
    """An 8 m x 36 m forest: cylinders whose density rises linearly along the path.

    Trees are drawn one at a time with ``x`` from the linear density ``density[0] -> density[1]``
    trees per square metre (start to goal end) and ``y`` uniform; a tree is kept only if every
    gap to other trees and to the boundary is at least ``min_gap`` (the narrowest passage) and
    it is ``clear_radius`` away from the start and the goal. The expected count is the integral
    of the density. The world is accepted only if :func:`envs.route.find_route` finds a
    collision-free route for ``robot`` (with ``route_clearance``, the room the controller keeps
    from obstacles) from start to goal; otherwise a new forest is drawn, up to ``max_attempts``.
    Start ``(1, width / 2)`` and goal ``(length - 1, width / 2)`` face +x; the global path is the
    straight line between them.
    """
    check_forest_options(length, width, density, tree_radius, min_gap)
    L, W = float(length), float(width)
    d0, d1 = (float(v) for v in density)
    r0, r1 = (float(v) for v in tree_radius)
    start, goal = Pose2D(1.0, W / 2, 0.0), Pose2D(L - 1.0, W / 2, 0.0)
    t = WALL_THICKNESS
    walls = np.array(
        [
            _box(-t, L + t, -t, 0.0),
            _box(-t, L + t, W, W + t),
            _box(-t, 0.0, 0.0, W),
            _box(L, L + t, 0.0, W),
        ]
    )
    expected = 0.5 * (d0 + d1) * L * W
    for attempt in range(1, max_attempts + 1):
        target = int(rng.poisson(expected))
        trees = np.zeros((0, 3))
        tries = 0
        while len(trees) < target and tries < 50 * max(target, 1):
            tries += 1
            x = float(_sample_linear_density(rng, 1, L, d0, d1)[0])
            r = float(rng.uniform(r0, r1))
            y = float(rng.uniform(r + min_gap, W - r - min_gap))
            if not (r + min_gap <= x <= L - r - min_gap):
                continue
            if min(math.hypot(x - start.x, y - start.y), math.hypot(x - goal.x, y - goal.y)) < clear_radius + r:
                continue
            if len(trees) and np.min(np.hypot(trees[:, 0] - x, trees[:, 1] - y) - trees[:, 2] - r) < min_gap:
                continue
            trees = np.vstack([trees, [x, y, r]])
        world = WorldMap((0.0, L, 0.0, W), circles=trees, boxes=walls)
        route = find_route(world, robot, (start.x, start.y), (goal.x, goal.y), clearance=route_clearance)
        if route.exists:
            facts = {
                "trees": len(trees),
                "narrowest_gap": _narrowest_gap(world),
                "attempts": attempt,
                "density": (d0, d1),
            }
            return World(world, start, goal, np.array([[start.x, start.y], [goal.x, goal.y]]), facts)
        logger.info("forest attempt %d has no route for the robot; drawing another", attempt)
    raise ConfigError(
        f"no forest with a collision-free route for this robot in {max_attempts} attempts: "
        "lower the density or min_gap, or use a smaller robot"
    )


def _narrowest_gap(world: WorldMap) -> float:
    """Smallest free distance between a tree and any other obstacle (trees and walls)."""
    C = world.circles
    if len(C) == 0:
        return float("inf")
    gaps = world.obstacle_distances(C[:, :2]) - C[:, 2:3]  # circles come first: the diagonal is self
    gaps[np.arange(len(C)), np.arange(len(C))] = np.inf
    return float(gaps.min())


def indoor_world(
    rng: np.random.Generator,
    robot: Shape,
    *,
    length: float = 12.0,
    width: float = 3.0,
    n_obstacles: tuple[int, int] = (6, 10),
    box_size: tuple[float, float] = (0.2, 0.7),
    clear_radius: float = 1.0,
    route_clearance: float = 0.05,
    max_attempts: int = 40,
) -> World:
    """A ``width`` x ``length`` room (3 m x 12 m, the paper's indoor experiment) with box obstacles.

    Walls bound the room. ``n_obstacles`` boxes (a count drawn uniformly from the inclusive
    range) with sides uniform in ``box_size`` and uniform yaw are placed uniformly in the room,
    each keeping ``clear_radius`` plus its half-diagonal from the start and the goal. The room
    is accepted only if :func:`envs.route.find_route` finds a collision-free route for
    ``robot`` with ``route_clearance``; otherwise a new room is drawn, up to ``max_attempts``.
    Start ``(0.8, width / 2)`` and goal ``(length - 0.8, width / 2)`` face +x; the global path is
    the straight line between them.
    """
    L, W = float(length), float(width)
    lo, hi = (int(v) for v in n_obstacles)
    s0, s1 = (float(v) for v in box_size)
    if not (math.isfinite(L) and math.isfinite(W) and L >= 4 and W >= 1.5):
        raise ConfigError(f"room length and width must be at least 4 m and 1.5 m, got {length!r}, {width!r}")
    if not (0 <= lo <= hi):
        raise ConfigError(f"n_obstacles must be (min, max) with 0 <= min <= max, got {n_obstacles!r}")
    if not (0 < s0 <= s1 < W / 2):
        raise ConfigError(f"box_size must be (min, max) with 0 < min <= max < width / 2, got {box_size!r}")
    start, goal = Pose2D(0.8, W / 2, 0.0), Pose2D(L - 0.8, W / 2, 0.0)
    t = WALL_THICKNESS
    walls = [_box(-t, L + t, -t, 0.0), _box(-t, L + t, W, W + t), _box(-t, 0.0, 0.0, W), _box(L, L + t, 0.0, W)]
    for attempt in range(1, max_attempts + 1):
        boxes = list(walls)
        target = int(rng.integers(lo, hi + 1))
        tries = 0
        while len(boxes) - len(walls) < target and tries < 200:
            tries += 1
            hx, hy = (float(v) for v in rng.uniform(s0, s1, 2) / 2)
            half_diag = math.hypot(hx, hy)
            x, y = float(rng.uniform(half_diag, L - half_diag)), float(rng.uniform(0.0, W))
            if min(math.hypot(x - start.x, y - start.y), math.hypot(x - goal.x, y - goal.y)) < clear_radius + half_diag:
                continue
            boxes.append([x, y, hx, hy, float(rng.uniform(-math.pi, math.pi))])
        world = WorldMap((0.0, L, 0.0, W), boxes=np.array(boxes))
        route = find_route(world, robot, (start.x, start.y), (goal.x, goal.y), clearance=route_clearance)
        if route.exists:
            facts = {"obstacles": len(boxes) - len(walls), "attempts": attempt}
            return World(world, start, goal, np.array([[start.x, start.y], [goal.x, goal.y]]), facts)
        logger.info("room attempt %d has no route for the robot; drawing another", attempt)
    raise ConfigError(
        f"no room with a collision-free route for this robot in {max_attempts} attempts: "
        "use fewer or smaller obstacles, or a smaller robot"
    )
