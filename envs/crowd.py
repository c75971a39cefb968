"""The plaza world of ``SOSNav/Crowd-v0``: a walled square with a few pillars and benches.

The people walking through it are :class:`envs.movers.Movers`; this module only generates the
static part (a :class:`~envs.worlds.World`), in the style of :func:`envs.worlds.forest_world`.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from sos_safety import ConfigError, Pose2D, Shape

from .base import PlanarNavEnv
from .movers import polygon_circle_distance
from .route import find_route
from .world_map import WorldMap
from .worlds import WALL_THICKNESS, World

logger = logging.getLogger(__name__)

__all__ = ["CrowdEnv", "check_crowd_options", "crowd_world"]


def check_crowd_options(
    length, width, n_pillars, pillar_radius, n_benches=(1, 3), bench_size=((1.2, 1.8), (0.4, 0.5)),
    min_gap=1.0, clear_radius=1.5, **_,
) -> tuple:  # fmt: skip
    """Raise :class:`~sos_safety.ConfigError` naming the first invalid plaza option; else the
    options as numbers, ``(L, W, (p0, p1), (b0, b1), (r0, r1), ((l0, l1), (w0, w1)), gap, clear)``."""
    try:
        L, W = float(length), float(width)
        p0, p1 = (int(v) for v in n_pillars)
        b0, b1 = (int(v) for v in n_benches)
        r0, r1 = (float(v) for v in pillar_radius)
        (l0, l1), (w0, w1) = ((float(a), float(b)) for a, b in bench_size)
        gap, clear = float(min_gap), float(clear_radius)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"plaza options must be numbers (n_pillars, pillar_radius, ... pairs): {exc}") from exc
    if not (math.isfinite(L) and math.isfinite(W) and L >= 6 and W >= 4):
        raise ConfigError(f"plaza length and width must be at least 6 m and 4 m, got {length!r}, {width!r}")
    if not (0 <= p0 <= p1):
        raise ConfigError(f"n_pillars must be (min, max) with 0 <= min <= max, got {n_pillars!r}")
    if not (0 <= b0 <= b1):
        raise ConfigError(f"n_benches must be (min, max) with 0 <= min <= max, got {n_benches!r}")
    if not (0 < r0 <= r1 and math.isfinite(r1)):
        raise ConfigError(f"pillar_radius must be (min, max) with 0 < min <= max, got {pillar_radius!r}")
    if not (0 < l0 <= l1 and 0 < w0 <= w1 and math.isfinite(l1 + w1)):
        raise ConfigError(f"bench_size must be ((min, max) length, (min, max) depth), all > 0, got {bench_size!r}")
    if not (math.isfinite(gap) and gap > 0):
        raise ConfigError(f"min_gap must be a positive number, got {min_gap!r}")
    if not (math.isfinite(clear) and clear > 0):
        raise ConfigError(f"clear_radius must be a positive number, got {clear_radius!r}")
    if 2 * (max(r1, math.hypot(l1, w1) / 2) + gap) >= W:
        raise ConfigError(f"pillar_radius, bench_size and min_gap leave no room across a {W} m wide plaza")
    return L, W, (p0, p1), (b0, b1), (r0, r1), ((l0, l1), (w0, w1)), gap, clear


def _box_polygon(box: np.ndarray) -> np.ndarray:
    """CCW corners ``(4, 2)`` of a box row ``(x, y, half_x, half_y, yaw)``."""
    x, y, hx, hy, yaw = box
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
    return local @ np.array([[c, s], [-s, c]]) + [x, y]


def _polygon_gap(A: np.ndarray, B: np.ndarray) -> float:
    """Distance between two convex CCW polygons; 0 when they overlap.

    Overlap is decided by the separating-axis test on the edge normals; disjoint convex
    polygons have a closest pair with a vertex of one of them, so the distance is then the
    smallest vertex-to-polygon distance either way.
    """
    for P, Q in ((A, B), (B, A)):
        E = np.roll(P, -1, axis=0) - P
        normals = np.stack([E[:, 1], -E[:, 0]], axis=1)  # outward for CCW
        if np.any(((Q[None, :, :] - P[:, None, :]) * normals[:, None, :]).sum(-1).min(axis=1) > 0):
            break  # a separating axis
    else:
        return 0.0
    return float(min(polygon_circle_distance(A, B, 0.0).min(), polygon_circle_distance(B, A, 0.0).min()))


def _obstacle_gaps(circles: np.ndarray, benches: list[np.ndarray], shape: tuple[str, np.ndarray]) -> float:
    """Smallest distance from a candidate ``("circle", (x, y, r))`` or ``("box", corners)`` to the
    placed pillars and benches."""
    kind, g = shape
    gaps = [math.inf]
    if len(circles):
        if kind == "circle":
            gaps.append(float(np.min(np.hypot(circles[:, 0] - g[0], circles[:, 1] - g[1]) - circles[:, 2] - g[2])))
        else:
            gaps.append(float(polygon_circle_distance(g, circles[:, :2], circles[:, 2]).min()))
    for corners in benches:
        if kind == "circle":
            gaps.append(float(polygon_circle_distance(corners, g[None, :2], g[2:3])[0]))
        else:
            gaps.append(_polygon_gap(corners, g))
    return min(gaps)


def crowd_world(
    rng: np.random.Generator,
    robot: Shape,
    *,
    length: float = 20.0,
    width: float = 10.0,
    n_pillars: tuple[int, int] = (4, 8),
    pillar_radius: tuple[float, float] = (0.2, 0.4),
    n_benches: tuple[int, int] = (1, 3),
    bench_size: tuple[tuple[float, float], tuple[float, float]] = ((1.2, 1.8), (0.4, 0.5)),
    min_gap: float = 1.0,
    clear_radius: float = 1.5,
    route_clearance: float = 0.05,
    max_attempts: int = 20,
) -> World:
    """A ``width`` x ``length`` plaza (10 m x 20 m) with walls, pillars and benches.

    ``n_pillars`` pillars (circles, a count drawn uniformly from the inclusive range, radii
    uniform in ``pillar_radius``) and ``n_benches`` benches (boxes with length and depth uniform
    in ``bench_size`` and uniform yaw) are placed uniformly; a candidate is kept only if it is at
    least ``min_gap`` from every placed obstacle and from the walls (exact circle and convex
    polygon distances) and ``clear_radius`` from the start and the goal. The plaza is accepted
    only if :func:`envs.route.find_route` finds a collision-free route for ``robot`` with
    ``route_clearance``; otherwise a new plaza is drawn, up to ``max_attempts``. Start
    ``(1, width / 2)`` and goal ``(length - 1, width / 2)`` face +x; the global path is the
    straight line between them.
    """
    L, W, (p0, p1), (b0, b1), (r0, r1), ((l0, l1), (w0, w1)), gap, clear = check_crowd_options(
        length, width, n_pillars, pillar_radius, n_benches, bench_size, min_gap, clear_radius
    )
    start, goal = Pose2D(1.0, W / 2, 0.0), Pose2D(L - 1.0, W / 2, 0.0)
    ends = np.array([[start.x, start.y], [goal.x, goal.y]])
    t = WALL_THICKNESS
    walls = np.array(
        [
            [L / 2, -t / 2, L / 2 + t, t / 2, 0.0],
            [L / 2, W + t / 2, L / 2 + t, t / 2, 0.0],
            [-t / 2, W / 2, t / 2, W / 2, 0.0],
            [L + t / 2, W / 2, t / 2, W / 2, 0.0],
        ]
    )
    for attempt in range(1, max_attempts + 1):
        circles = np.zeros((0, 3))
        benches: list[np.ndarray] = []
        bench_rows: list[list[float]] = []
        n_b, n_p = int(rng.integers(b0, b1 + 1)), int(rng.integers(p0, p1 + 1))
        narrowest = math.inf  # the smallest gap between obstacles, walls included
        tries = 0
        # Benches first: they are the larger obstacles, so they find room more easily.
        while len(benches) < n_b and tries < 200:
            tries += 1
            hx, hy = float(rng.uniform(l0, l1)) / 2, float(rng.uniform(w0, w1)) / 2
            row = [float(rng.uniform(0, L)), float(rng.uniform(0, W)), hx, hy, float(rng.uniform(-math.pi, math.pi))]
            corners = _box_polygon(np.array(row))
            to_wall = min(corners[:, 0].min(), L - corners[:, 0].max(), corners[:, 1].min(), W - corners[:, 1].max())
            if to_wall < gap or polygon_circle_distance(corners, ends, 0.0).min() < clear:
                continue
            to_others = _obstacle_gaps(circles, benches, ("box", corners))
            if to_others < gap:
                continue
            benches.append(corners)
            bench_rows.append(row)
            narrowest = min(narrowest, to_wall, to_others)
        tries = 0
        while len(circles) < n_p and tries < 200:
            tries += 1
            r = float(rng.uniform(r0, r1))
            x, y = float(rng.uniform(r + gap, L - r - gap)), float(rng.uniform(r + gap, W - r - gap))
            if np.min(np.hypot(ends[:, 0] - x, ends[:, 1] - y)) < clear + r:
                continue
            to_others = _obstacle_gaps(circles, benches, ("circle", np.array([x, y, r])))
            if to_others < gap:
                continue
            circles = np.vstack([circles, [x, y, r]])
            narrowest = min(narrowest, x - r, L - x - r, y - r, W - y - r, to_others)
        boxes = np.vstack([walls, np.array(bench_rows).reshape(-1, 5)])
        world = WorldMap((0.0, L, 0.0, W), circles=circles, boxes=boxes)
        route = find_route(world, robot, (start.x, start.y), (goal.x, goal.y), clearance=route_clearance)
        if route.exists:
            facts = {
                "pillars": len(circles),
                "benches": len(benches),
                "narrowest_gap": narrowest,
                "attempts": attempt,
                "min_gap": gap,
            }
            return World(world, start, goal, ends.copy(), facts)
        logger.info("plaza attempt %d has no route for the robot; drawing another", attempt)
    raise ConfigError(
        f"no plaza with a collision-free route for this robot in {max_attempts} attempts: "
        "use fewer or smaller pillars and benches, or a smaller robot"
    )


class CrowdEnv(PlanarNavEnv):
    """``SOSNav/Crowd-v0``: a planar robot crosses a plaza where people walk on their own paths.

    A ``width`` x ``length`` plaza (10 m x 20 m) with pillars and benches (:func:`crowd_world`)
    and ``movers`` people (12): disks of radius ``mover_radius`` (0.25 m) walking smooth random
    paths at up to ``mover_speed`` (1.2 m/s), never through a static obstacle, ignoring the
    robot (:class:`envs.movers.Movers`). The lidar sees them like anything else. Everything else
    (spaces, rewards, faults, info) is :class:`envs.ForestEnv`'s; ``info["movers"]`` is their
    state ``(x, y, radius, vx, vy)``. A contact with a person is a collision;
    ``info["at_fault_collision"]`` marks one where the robot was moving: what the default stack
    guarantees never happens (the people are faster than the robot, so it may be walked into
    while it stands still).
    """

    def __init__(
        self,
        *,
        robot: str | Shape = "rectangle",
        movers: int = 12,
        mover_speed: float = 1.2,
        length: float = 20.0,
        width: float = 10.0,
        n_pillars: tuple[int, int] = (4, 8),
        world_seed: int | None = None,
        **kwargs,
    ):
        super().__init__(robot=robot, movers=movers, mover_speed=mover_speed, **kwargs)
        self._set_world_seed(world_seed)
        self._plaza_options = {
            "length": length,
            "width": width,
            "n_pillars": tuple(n_pillars),
            "pillar_radius": (0.2, 0.4),
            "route_clearance": self.effective_margin + 0.02,
        }
        check_crowd_options(**self._plaza_options)

    def _make_world(self, rng: np.random.Generator) -> World:
        return self._seeded_world(rng, lambda g: crowd_world(g, self.robot, **self._plaza_options))
