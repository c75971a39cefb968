"""Footprint-aware global paths on a known map, and the reasons when there is none.

:func:`plan_route` searches the robot's configuration space ``(x, y, heading)`` built from its
real shape (:func:`envs.route.configuration_space`: the rotated footprint, conservatively
padded, against the exact obstacles), so a route it returns goes through doors at the robot's
real size and with the headings the robot must take there. The route is a breadth-first path
over the cells at which the robot fits at some heading of the free component that joins start
and goal (Jump Point Search, first keeping ``PREFER_CLEARANCE`` more room, then without),
shortened by line of sight. It is a guide for the local planner
and the certified controller, which still check every command against what the lidar sees.

Starts and goals near a wall: the configuration space is padded (about ``h / sqrt(2) +
max(h / sqrt(2), r pi / n)``, 0.1 m at the defaults), so a pose that is free may lie in a
blocked cell. The search then starts from the nearest cell within ``snap`` metres at which the
robot fits (the controller closes that last stretch). A goal whose position lies inside an
obstacle is refused outright.

When no route exists, :class:`NoRouteError` says why in one line: the point is inside an
obstacle, the regions are not connected at all, or the narrowest passage on the widest way
(the bottleneck of the max-min path through the exact clearance of the free space) is narrower
than the robot, with where it is and both widths.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from sos_safety import InputError, Polygon, Shape
from sos_safety.certificates import support_evaluator

from .planning import OccupancyGrid, plan
from .route import _check_point, _components, _grid_size, configuration_space
from .world_map import WorldMap

logger = logging.getLogger(__name__)

__all__ = [
    "GlobalRoute",
    "NoRouteError",
    "Passage",
    "RouteMap",
    "check_goal",
    "narrowest_passage",
    "plan_route",
    "robot_width",
]

#: Extra room (m) the route first tries to keep beyond where the padded robot fits.
PREFER_CLEARANCE = 0.15

#: Headings searched by default: the turn step then costs a 0.35 m robot 3.4 cm of padding.
N_HEADINGS = 32


class NoRouteError(InputError):
    """No route for this robot between two points of a map (the message says why)."""

    def __init__(self, message: str, passage: Passage | None = None):
        super().__init__(message)
        self.passage = passage


@dataclass(frozen=True)
class Passage:
    """The narrowest point of the widest way between two points of the free space.

    Attributes:
        where: ``(x, y)`` of the bottleneck, metres.
        width: its width as the cell centres see it, metres
            (``width <= true width < width + sqrt(2) h``).
        resolution: the cell size ``h`` it was measured at.
    """

    where: np.ndarray
    width: float
    resolution: float

    def describe(self) -> str:
        lo, hi = self.width, self.width + math.sqrt(2.0) * self.resolution
        return f"{lo:.2f}-{hi:.2f} m wide at ({self.where[0]:.2f}, {self.where[1]:.2f})"


@dataclass(frozen=True, eq=False)
class GlobalRoute:
    """A route from :func:`plan_route`.

    Attributes:
        path: ``(K, 2)`` polyline from start to goal.
        length: length of ``path``, metres.
        padding: the configuration space's footprint padding, metres.
        time: wall time, seconds.
    """

    path: np.ndarray
    length: float
    padding: float
    time: float


def robot_width(robot: Shape, n_directions: int = 360) -> float:
    """The footprint's smallest width (the narrowest slot it passes through straight), metres.

    For a polygon the minimum over its edge normals (exact: the minimum width of a convex body
    is attained orthogonal to an edge); otherwise over ``n_directions`` directions of the support
    function, ``min_d h(d) + h(-d)``.
    """
    if isinstance(robot, Polygon):
        V = robot.vertices
        E = np.roll(V, -1, axis=0) - V
        N = np.column_stack([E[:, 1], -E[:, 0]]) / np.linalg.norm(E, axis=1, keepdims=True)
        proj = V @ N.T
        return float(np.min(proj.max(axis=0) - proj.min(axis=0)))
    phi = np.arange(n_directions) * (math.pi / n_directions)
    D = np.column_stack([np.cos(phi), np.sin(phi)])
    h = support_evaluator(robot)
    return float(np.min(np.asarray(h(D)) + np.asarray(h(-D))))


def _clearance_field(world: WorldMap, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact distance from every cell centre to the nearest obstacle or the area's edge, and the
    grid origin (cell ``(i, j)`` has centre ``origin + ((i, j) + 0.5) h``)."""
    nx, ny = _grid_size(world, h)
    x0, x1, y0, y1 = world.bounds
    origin = np.array([x0, y0])
    ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    centres = origin + (np.stack([ii.ravel(), jj.ravel()], axis=1) + 0.5) * h
    d = np.minimum.reduce([centres[:, 0] - x0, x1 - centres[:, 0], centres[:, 1] - y0, y1 - centres[:, 1]])
    for k in range(0, len(centres), 20_000):  # (points x obstacles) kept small in memory
        d[k : k + 20_000] = np.minimum(d[k : k + 20_000], world.distance(centres[k : k + 20_000]))
    return d.reshape(nx, ny), origin


def narrowest_passage(
    world: WorldMap, start: Sequence[float] | np.ndarray, goal: Sequence[float] | np.ndarray, resolution: float = 0.05
) -> Passage | None:
    """The bottleneck of the widest way from ``start`` to ``goal`` through the free space.

    The exact clearance of every cell centre (its distance to the nearest obstacle or the area's
    edge) is thresholded at the values it takes (a binary search over them): the largest
    threshold ``r`` at which the start's and the goal's cells are still 8-connected is the
    bottleneck's half width as the cell centres see it, and the bottleneck is the cell at that
    value which joins the two sides. The passage is at least ``2 r`` wide and, the best point
    being within ``h / sqrt(2)`` of a centre, less than ``2 r + sqrt(2) h``. ``None`` when start
    and goal are not connected at all (or one of them is in an obstacle).
    """
    h = float(resolution)
    clear, origin = _clearance_field(world, h)
    free = clear > 0.0
    nx, ny = free.shape

    def cell(p) -> tuple[int, int]:
        ij = np.floor((np.asarray(p, dtype=float) - origin) / h).astype(int)
        return int(np.clip(ij[0], 0, nx - 1)), int(np.clip(ij[1], 0, ny - 1))

    sc, gc = cell(start), cell(goal)
    if not (free[sc] and free[gc]):
        return None
    eight = np.ones((3, 3), dtype=bool)

    def joined(r: float) -> tuple[bool, np.ndarray]:
        labels, _ = ndimage.label(clear >= r, structure=eight)
        return bool(labels[sc] and labels[sc] == labels[gc]), labels

    levels = np.unique(clear[free])
    if not joined(levels[0])[0]:
        return None
    lo, hi = 0, len(levels) - 1  # joined at levels[lo]; find the largest such index
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if joined(levels[mid])[0]:
            lo = mid
        else:
            hi = mid - 1
    r_star = float(levels[lo])
    at = (clear == r_star) & free
    if lo + 1 < len(levels):
        # One level up the two sides split; the bottleneck is the part of the level-r set that
        # touches both (a door's middle), or the start / goal itself when that is the tightest.
        _, above = joined(levels[lo + 1])
        a, b = above[sc], above[gc]
        if not a or not b:
            at = np.zeros_like(at)
            at[sc if not a else gc] = True
        else:
            # Bridges: parts of the level set that touch two or more sides; the one leaving the
            # start's side first (then the goal's), so that a series of doors names the first.
            parts, _ = ndimage.label(at, structure=eight)
            touching: dict[int, set[int]] = {}
            for lab, box in enumerate(ndimage.find_objects(parts), start=1):
                # The part's bounding box grown by one cell holds its whole ring of neighbours.
                box = tuple(slice(max(sl.start - 1, 0), sl.stop + 1) for sl in box)
                mask = parts[box] == lab
                ring = ndimage.binary_dilation(mask, structure=eight) & ~mask
                touching[lab] = set(np.unique(above[box][ring]).tolist()) - {0}
            bridges = [lab for lab, t in touching.items() if len(t) >= 2]
            for side in (a, b):
                chosen = [lab for lab in bridges if side in touching[lab]]
                if chosen:
                    at = np.isin(parts, chosen[:1])
                    break
    ii, jj = np.nonzero(at)
    centres = origin + (np.column_stack([ii, jj]) + 0.5) * h
    k = int(np.argmin(np.linalg.norm(centres - centres.mean(axis=0), axis=1)))  # the part's middle cell
    return Passage(where=centres[k], width=2.0 * r_star, resolution=h)


def _nearest_reachable(comp: np.ndarray, cell: tuple[int, int], radius_cells: int) -> list[tuple[int, int]]:
    """Cells within ``radius_cells`` of ``cell`` that hold a free configuration, nearest first."""
    nx, ny, _ = comp.shape
    i0, j0 = cell
    r = radius_cells
    ii, jj = np.mgrid[max(0, i0 - r) : min(nx, i0 + r + 1), max(0, j0 - r) : min(ny, j0 + r + 1)]
    d2 = (ii - i0) ** 2 + (jj - j0) ** 2
    ok = (d2 <= radius_cells**2) & (comp[ii, jj] >= 0).any(axis=-1)
    order = np.argsort(d2[ok], kind="stable")
    return list(zip(ii[ok][order].tolist(), jj[ok][order].tolist(), strict=True))


def _shortest_path(fits: np.ndarray, a: np.ndarray, b: np.ndarray, origin: np.ndarray, h: float) -> np.ndarray:
    """Jump Point Search from ``a`` to ``b`` over the cells of ``fits``, shortened by line of sight;
    first on ``fits`` shrunk by ``PREFER_CLEARANCE`` (a path through the middle of doors and
    corridors rather than along the padded walls), then on ``fits`` itself."""
    k = int(round(PREFER_CLEARANCE / h))
    for mask in (ndimage.binary_erosion(fits, iterations=k, border_value=0), fits):
        if not (mask[tuple(((a - origin) / h).astype(int))] and mask[tuple(((b - origin) / h).astype(int))]):
            continue
        path = plan(OccupancyGrid(~mask, origin, h), a, b, start_radius=0.0)
        if path is not None:
            return path
    # The component joins a and b, so the plain mask always has a path; kept as a guard.
    path = plan(OccupancyGrid(~fits, origin, h), a, b, start_radius=h)
    return np.array([a, b]) if path is None else path


def check_goal(world: WorldMap, goal) -> None:
    """:class:`NoRouteError` when the goal position lies inside an obstacle."""
    p = np.asarray(getattr(goal, "translation", goal), dtype=float).reshape(2)
    if float(world.distance(p[None, :])[0]) <= 0.0:
        raise NoRouteError(f"the goal ({p[0]:.2f}, {p[1]:.2f}) is inside an obstacle")


class RouteMap:
    """The robot's configuration space on one map, built once and asked for many routes.

    Args:
        world: the obstacles and the area.
        robot: the footprint.
        resolution: configuration-space cell size, metres.
        n_headings: headings searched.
        clearance: extra distance to keep from obstacles, metres.
        snap: how far (m) a start or goal in a padded cell may be moved to a free one; default
            the padding plus one cell.
    """

    def __init__(
        self,
        world: WorldMap,
        robot: Shape,
        *,
        resolution: float = 0.05,
        n_headings: int = N_HEADINGS,
        clearance: float = 0.0,
        snap: float | None = None,
    ):
        t0 = time.perf_counter()
        self.world, self.robot = world, robot
        cs = configuration_space(world, robot, resolution=resolution, n_headings=n_headings, clearance=clearance)
        labels, merged = _components(cs.free)
        self.space = cs
        self._comp = np.where(labels > 0, merged[labels], -1)  # (nx, ny, n) component of each configuration
        self.snap = cs.padding + cs.resolution if snap is None else float(snap)
        self.width = robot_width(robot)
        self.build_time = time.perf_counter() - t0

    def _nearby(self, p: np.ndarray, name: str) -> list[tuple[int, int]]:
        h = self.space.resolution
        cells = _nearest_reachable(self._comp, self.space.cell_of(p), max(1, int(math.ceil(self.snap / h))))
        if not cells:
            raise NoRouteError(
                f"the robot ({self.width:.2f} m wide at its narrowest) fits nowhere within {self.snap:.2f} m of the "
                f"{name} ({p[0]:.2f}, {p[1]:.2f}) at any heading: it is too close to an obstacle"
            )
        return cells

    def _point(self, point, name: str) -> np.ndarray:
        p = _check_point(self.world, point, name)
        if float(self.world.distance(p[None, :])[0]) <= 0.0:
            raise NoRouteError(f"the {name} ({p[0]:.2f}, {p[1]:.2f}) is inside an obstacle")
        return p

    def _cell_components(self, cell: tuple[int, int]) -> set[int]:
        c = self._comp[cell[0], cell[1]]
        return set(c[c >= 0].tolist())

    def route(self, start: Sequence[float] | np.ndarray, goal: Sequence[float] | np.ndarray) -> GlobalRoute:
        """A route from ``start`` to ``goal`` (``(x, y)``); see :func:`plan_route`."""
        t0 = time.perf_counter()
        s, g = self._point(start, "start"), self._point(goal, "goal")
        s_cells, g_cells = self._nearby(s, "start"), self._nearby(g, "goal")
        # The first pair of nearby cells (nearest first) that share a component.
        g_sets = [(gc, self._cell_components(gc)) for gc in g_cells]
        choice = None
        for sc in s_cells:
            s_set = self._cell_components(sc)
            choice = next(((sc, gc, min(s_set & gs)) for gc, gs in g_sets if s_set & gs), None)
            if choice:
                break
        if choice is None:
            raise self._no_route(s, g)
        sc, gc, c = choice
        cs = self.space
        fits = (self._comp == c).any(axis=2)  # cells where the robot fits at some heading of this component
        path = _shortest_path(fits, cs.centres(*sc), cs.centres(*gc), cs.origin, cs.resolution)
        path = np.vstack([s, path, g])
        path = path[np.concatenate([[True], np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-9])]
        if len(path) < 2:
            path = np.array([s, g])
        length = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
        elapsed = time.perf_counter() - t0
        logger.debug("route %s -> %s: %d waypoints, %.2f m, %.3f s", s.tolist(), g.tolist(), len(path), length, elapsed)
        return GlobalRoute(path=path, length=length, padding=cs.padding, time=elapsed)

    def repair(self, points: np.ndarray) -> np.ndarray:
        """A polyline through ``points`` ``(K, 2)`` (a reference's path) where the robot fits
        along it, with every stretch where it does not (through furniture, a wall) replaced by
        a route around it; ends at the last point, or the route raises when none exists."""
        P = np.asarray(points, dtype=float)
        s = self._point(P[0], "start")
        comps = set().union(*(self._cell_components(c) for c in self._nearby(s, "start")))
        fits = np.isin(self._comp, list(comps)).any(axis=2)
        cs = self.space
        ij = np.array([cs.cell_of(p) for p in P])
        ok = fits[ij[:, 0], ij[:, 1]]
        ok[0] = True
        out: list[np.ndarray] = [P[:1]]
        k = 1
        while k < len(P):
            if ok[k]:
                out.append(P[k : k + 1])
                k += 1
                continue
            j = k
            while j < len(P) and not ok[j]:
                j += 1
            a = out[-1][-1]
            b = P[j] if j < len(P) else P[-1]
            out.append(self.route(a, b).path[1:])
            k = j + 1
        path = np.vstack(out)
        return path[np.concatenate([[True], np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-9])]

    def _no_route(self, s: np.ndarray, g: np.ndarray) -> NoRouteError:
        h = self.space.resolution
        head = f"no route for this robot from ({s[0]:.2f}, {s[1]:.2f}) to ({g[0]:.2f}, {g[1]:.2f})"
        passage = narrowest_passage(self.world, s, g, h)
        if passage is None:
            msg = f"{head}: the two are in separate parts of the map (no free passage joins them)"
        elif passage.width + math.sqrt(2.0) * h < self.width:
            msg = (
                f"{head}: the narrowest passage on the way is {passage.describe()}; the robot is {self.width:.2f} m "
                "wide at its narrowest"
            )
        else:
            msg = (
                f"{head}: the narrowest passage on the widest way is {passage.describe()} and the robot is "
                f"{self.width:.2f} m wide, but it cannot get through at any heading with the check's "
                f"{self.space.padding:.2f} m of padding (too tight to turn, or within the padding of fitting)"
            )
        return NoRouteError(msg, passage)


def plan_route(
    world: WorldMap,
    robot: Shape,
    start: Sequence[float] | np.ndarray,
    goal: Sequence[float] | np.ndarray,
    **options,
) -> GlobalRoute:
    """A footprint-aware route from ``start`` to ``goal`` (``(x, y)``) through ``world``.

    ``options`` are :class:`RouteMap`'s (resolution, n_headings, clearance, snap).

    Raises:
        NoRouteError: (an :class:`~sos_safety.InputError`) the goal or start is inside an
            obstacle or the robot fits nowhere near it, or no route exists (the message names
            the narrowest passage and the robot's width).
        InputError: bad arguments (see :func:`envs.route.find_route`).
    """
    return RouteMap(world, robot, **options).route(start, goal)
