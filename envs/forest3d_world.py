"""The seeded 3D forest of ``SOSNav/Forest3D-v0``: trunks, branches, canopy blobs and a gate.

A free-flying body (by default a 0.5 m x 0.5 m x 0.15 m box) crosses a ``length`` x ``width``
x ``height`` volume along +x. The obstacles, as a :class:`~envs.world_map3d.WorldMap3D`:

* **trunks**: vertical cylinders standing on the ground (``z_min = 0``) up to a random top,
  their density (trunks per square metre) rising linearly along x;
* **branches**: chains of overlapping small spheres growing roughly horizontally out of a trunk;
* **canopy blobs**: one sphere centred on the top of some trunks;
* **the gate**: a row of full-height trunks (ground to ceiling) across the whole width at
  ``gate_x`` whose gaps are all at most ``gate_gap`` (below the body's 0.15 m thickness, so
  closed to it in any attitude) except one vertical slot ``gate_width`` wide (0.3 m: narrower
  than the body's 0.5 m width, wider than its thickness), which the body can only pass rolled
  about 90 degrees about its forward axis. A corridor around the slot is kept free of other
  trees so that the slot can be reached and the roll done.

Spacing: every two obstacles of different trees (a tree is a trunk with its branches and its
canopy; the gate is one obstacle) are at least ``min_gap`` apart, and so are two branches of one
tree and a branch and its tree's canopy; each obstacle keeps ``min_gap`` from the walls, the
ceiling (except trunks that reach it) and the ground (except trunks, which stand on it). Only
deliberate contacts are closer: a branch's spheres overlap each other and their trunk, a canopy
overlaps its trunk's top, the gate's gaps are small on purpose. Nothing comes within
``keep_clear`` of the start and the goal. Exact distances throughout: a vertical cylinder is a
disk times an interval, so two of them are ``hypot(d_xy, d_z)`` apart (see
:func:`point_cylinder_distance`).

The same generator state gives the same world. Whether a route exists is checked by the caller
(with the 3D planner), not here.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sos_safety import ConfigError

from .options import check_real
from .world_map3d import WorldMap3D

logger = logging.getLogger(__name__)

#: Largest angle of a branch above or below the horizontal, radians.
BRANCH_MAX_PITCH = math.radians(20.0)
#: Lowest start of a branch, as a fraction of the world's height.
BRANCH_MIN_HEIGHT = 0.2


# ----------------------------------------------------------------------------------------------
# Exact distances between the primitives (vectorized)
# ----------------------------------------------------------------------------------------------
def point_cylinder_distance(points: np.ndarray, cylinders: np.ndarray) -> np.ndarray:
    """Signed distance from points to vertical finite cylinders.

    Args:
        points: ``(N, 3)`` points.
        cylinders: ``(M, 5)`` rows ``(x, y, radius, z_min, z_max)``.

    Returns:
        ``(N, M)`` distances: the Euclidean distance to the solid cylinder outside it, minus the
        distance to its surface inside it.
    """
    P = np.atleast_2d(np.asarray(points, dtype=float))
    C = np.atleast_2d(np.asarray(cylinders, dtype=float)).reshape(-1, 5)
    d_xy = np.hypot(P[:, None, 0] - C[None, :, 0], P[:, None, 1] - C[None, :, 1]) - C[None, :, 2]
    d_z = np.maximum(C[None, :, 3] - P[:, None, 2], P[:, None, 2] - C[None, :, 4])
    outside = np.hypot(np.maximum(d_xy, 0.0), np.maximum(d_z, 0.0))
    return np.where((d_xy > 0.0) | (d_z > 0.0), outside, np.maximum(d_xy, d_z))


def cylinder_cylinder_distance(a: np.ndarray, cylinders: np.ndarray) -> np.ndarray:
    """Distance from the vertical cylinder ``a`` ``(5,)`` to each of ``cylinders`` ``(M, 5)``
    (``<= 0`` where they overlap: minus the smaller of the planar and vertical overlaps).

    Args:
        a: one row ``(x, y, radius, z_min, z_max)``.
        cylinders: ``(M, 5)`` rows of the same form.

    Returns:
        ``(M,)`` distances.
    """
    C = np.atleast_2d(np.asarray(cylinders, dtype=float)).reshape(-1, 5)
    d_xy = np.hypot(C[:, 0] - a[0], C[:, 1] - a[1]) - C[:, 2] - a[2]
    d_z = np.maximum(C[:, 3] - a[4], a[3] - C[:, 4])
    outside = np.hypot(np.maximum(d_xy, 0.0), np.maximum(d_z, 0.0))
    return np.where((d_xy > 0.0) | (d_z > 0.0), outside, np.maximum(d_xy, d_z))


def _sphere_distances(sphere: np.ndarray, cylinders: np.ndarray, spheres: np.ndarray) -> np.ndarray:
    """Distances from one sphere ``(x, y, z, r)`` to cylinders then spheres (concatenated)."""
    to_cyl = point_cylinder_distance(sphere[None, :3], cylinders)[0] - sphere[3] if len(cylinders) else np.zeros(0)
    to_sph = np.linalg.norm(spheres[:, :3] - sphere[:3], axis=1) - spheres[:, 3] - sphere[3]
    return np.concatenate([to_cyl, to_sph])


def _rect_distance(xy: np.ndarray, rect: tuple[float, float, float, float]) -> np.ndarray:
    """Planar distance from points ``(N, 2)`` to the rectangle ``(x0, x1, y0, y1)`` (0 inside)."""
    gx = np.maximum(np.maximum(rect[0] - xy[:, 0], xy[:, 0] - rect[1]), 0.0)
    gy = np.maximum(np.maximum(rect[2] - xy[:, 1], xy[:, 1] - rect[3]), 0.0)
    return np.hypot(gx, gy)


# ----------------------------------------------------------------------------------------------
# Results
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class GateSlot:
    """The gate's open slot.

    Attributes:
        x: the gate row's x, m.
        y: the slot's centre across the width, m.
        width: the slot's width (the free gap between its two trunks), m.
        trunk_radius: radius of the gate's trunks, m.
        corridor: ``(x0, x1, y0, y1)``, the rectangle (all heights) kept free of other trees.
    """

    x: float
    y: float
    width: float
    trunk_radius: float
    corridor: tuple[float, float, float, float]


@dataclass(frozen=True, eq=False)
class Forest3D:
    """A generated 3D forest.

    Attributes:
        map: the obstacles.
        start: ``(3,)`` start position (world frame).
        goal: ``(3,)`` goal position.
        gate: the gate's slot, or ``None`` without a gate.
        facts: counts (trunks, branches, branch spheres, canopies, gate trunks), the expected
            trunk count, the number of trunk draws.
    """

    map: WorldMap3D
    start: np.ndarray
    goal: np.ndarray
    gate: GateSlot | None
    facts: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------------------------
# Options
# ----------------------------------------------------------------------------------------------
def _positive(name: str, value: Any, *, allow_zero: bool = False) -> float:
    v = check_real(name, value)
    if v < 0 or (v == 0 and not allow_zero):
        raise ConfigError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")
    return v


def _pair(name: str, value: Any, *, allow_zero: bool = False) -> tuple[float, float]:
    try:
        lo, hi = value
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be a pair (min, max), got {value!r}") from exc
    lo, hi = _positive(f"{name}[0]", lo, allow_zero=allow_zero), _positive(f"{name}[1]", hi, allow_zero=allow_zero)
    if lo > hi:
        raise ConfigError(f"{name} must be (min, max) with min <= max, got {value!r}")
    return lo, hi


def _int_pair(name: str, value: Any) -> tuple[int, int]:
    try:
        lo, hi = value
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be a pair of integers (min, max), got {value!r}") from exc
    for v in (lo, hi):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 0:
            raise ConfigError(f"{name} must be two integers >= 0, got {value!r}")
    if lo > hi:
        raise ConfigError(f"{name} must be (min, max) with min <= max, got {value!r}")
    return int(lo), int(hi)


def _point(name: str, value: Any, default: Sequence[float], lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    if value is None:
        return np.array(default, dtype=float)
    try:
        pt = np.array(value, dtype=float).reshape(3)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be a point (x, y, z), got {value!r}") from exc
    if not np.all(np.isfinite(pt)) or np.any(pt <= lo) or np.any(pt >= hi):
        raise ConfigError(f"{name} {pt.tolist()} must lie strictly inside the world {lo.tolist()} .. {hi.tolist()}")
    return pt


@dataclass(frozen=True)
class _Options:
    L: float
    W: float
    H: float
    density: tuple[float, float]
    trunk_radius: tuple[float, float]
    trunk_top: tuple[float, float]
    branches: tuple[int, int]
    branch_length: tuple[float, float]
    branch_radius: tuple[float, float]
    canopy_radius: tuple[float, float]
    canopy_fraction: float
    min_gap: float
    gate_width: float | None
    gate_x: float
    gate_gap: float
    gate_trunk_radius: float
    gate_clear: tuple[float, float]
    gate_wall_margin: float
    slot_y: float | None
    start: np.ndarray
    goal: np.ndarray
    keep_clear: float
    max_draws: int


def check_forest3d_options(
    *,
    width: float = 8.0,
    length: float = 36.0,
    height: float = 4.0,
    density: tuple[float, float] = (0.08, 0.35),
    trunk_radius: tuple[float, float] = (0.08, 0.16),
    trunk_top: tuple[float, float] = (0.6, 1.0),
    branches_per_trunk: tuple[int, int] = (0, 3),
    branch_length: tuple[float, float] = (0.3, 1.2),
    branch_sphere_radius: tuple[float, float] = (0.05, 0.09),
    canopy_radius: tuple[float, float] = (0.35, 0.7),
    canopy_fraction: float = 0.3,
    min_gap: float = 0.3,
    gate_width: float | None = 0.3,
    gate_x: float | None = None,
    gate_gap: float = 0.08,
    gate_trunk_radius: float = 0.1,
    gate_clear: tuple[float, float] = (1.0, 1.2),
    gate_wall_margin: float = 1.0,
    slot_y: float | None = None,
    start: Sequence[float] | None = None,
    goal: Sequence[float] | None = None,
    keep_clear: float = 1.0,
    max_draws: int = 50,
) -> _Options:
    """Validate the options of :func:`forest3d_world` (same keywords, same defaults).

    Args:
        See :func:`forest3d_world`.

    Returns:
        The options, converted to floats and filled in (start, goal, gate_x).

    Raises:
        ConfigError: naming the first invalid option.
    """
    L, W, H = (_positive(n, v) for n, v in (("length", length), ("width", width), ("height", height)))
    if L < 6.0 or W < 2.0 or H < 1.0:
        raise ConfigError(f"the forest must be at least 6 m long, 2 m wide and 1 m high, got {L}, {W}, {H}")
    d = _pair("density", density, allow_zero=True)
    r_trunk = _pair("trunk_radius", trunk_radius)
    top = _pair("trunk_top", trunk_top)
    if top[1] > 1.0:
        raise ConfigError(f"trunk_top is a fraction of the height in (0, 1], got {trunk_top!r}")
    branches = _int_pair("branches_per_trunk", branches_per_trunk)
    b_len = _pair("branch_length", branch_length)
    b_rad = _pair("branch_sphere_radius", branch_sphere_radius)
    canopy = _pair("canopy_radius", canopy_radius)
    frac = _positive("canopy_fraction", canopy_fraction, allow_zero=True)
    if frac > 1.0:
        raise ConfigError(f"canopy_fraction is a probability in [0, 1], got {canopy_fraction!r}")
    gap = _positive("min_gap", min_gap)
    if 2.0 * (r_trunk[1] + gap) >= W:
        raise ConfigError(f"trunk_radius {trunk_radius!r} and min_gap {min_gap!r} leave no room across {W} m")
    keep = _positive("keep_clear", keep_clear, allow_zero=True)
    lo, hi = np.zeros(3), np.array([L, W, H])
    s = _point("start", start, (1.0, W / 2, H / 2), lo, hi)
    g = _point("goal", goal, (L - 1.0, W / 2, H / 2), lo, hi)
    if isinstance(max_draws, bool) or not isinstance(max_draws, int | np.integer) or max_draws < 1:
        raise ConfigError(f"max_draws must be an integer >= 1, got {max_draws!r}")
    g_gap = _positive("gate_gap", gate_gap, allow_zero=True)
    g_r = _positive("gate_trunk_radius", gate_trunk_radius)
    clear = _pair("gate_clear", gate_clear, allow_zero=True)
    margin = _positive("gate_wall_margin", gate_wall_margin)
    gx = 0.55 * L if gate_x is None else check_real("gate_x", gate_x)
    gw = None
    sy = None
    if gate_width is not None:
        gw = _positive("gate_width", gate_width)
        if g_gap >= gw:
            raise ConfigError(f"gate_gap {gate_gap!r} must be smaller than gate_width {gate_width!r}")
        if not (g_r < gx < L - g_r):
            raise ConfigError(f"gate_x {gx!r} must lie inside the forest's length (0, {L})")
        for name, pt in (("start", s), ("goal", g)):
            if abs(pt[0] - gx) < g_r + keep + clear[0]:
                raise ConfigError(
                    f"the gate at x = {gx:g} is within gate_trunk_radius + keep_clear + gate_clear[0] of the {name}"
                )
        if margin < 2.0 * g_r:
            raise ConfigError(f"gate_wall_margin {margin!r} must leave room for a gate trunk (>= 2 gate_trunk_radius)")
        if W - 2.0 * margin < gw:
            raise ConfigError(f"a {gw} m slot does not fit {margin} m from both walls of a {W} m wide forest")
        if slot_y is not None:
            sy = check_real("slot_y", slot_y)
            if not (margin + gw / 2 <= sy <= W - margin - gw / 2):
                raise ConfigError(f"slot_y {slot_y!r} must keep gate_wall_margin {margin} m from both walls")
    return _Options(
        L, W, H, d, r_trunk, top, branches, b_len, b_rad, canopy, frac, gap, gw, float(gx), g_gap, g_r, clear,
        margin, sy, s, g, keep, int(max_draws),
    )  # fmt: skip


# ----------------------------------------------------------------------------------------------
# Generation
# ----------------------------------------------------------------------------------------------
def _linear_density_x(rng: np.random.Generator, length: float, d0: float, d1: float) -> float:
    """One ``x`` in ``[0, length]`` with density proportional to ``d0 + (d1 - d0) x / length``
    (inverse CDF of the linear ramp)."""
    u = float(rng.random())
    if math.isclose(d0, d1):
        return u * length
    a = (d1 - d0) / (2.0 * length)
    c = -u * (d0 + d1) * length / 2.0
    return (-d0 + math.sqrt(d0 * d0 - 4.0 * a * c)) / (2.0 * a)


def _gate_trunks(o: _Options, slot_y: float) -> np.ndarray:
    """The gate row: full-height trunks on both sides of the slot, every gap (to each other and
    to the wall) at most ``gate_gap`` (they overlap where the side is too short for touching
    trunks to fill it evenly)."""
    r, g, s = o.gate_trunk_radius, o.gate_gap, o.gate_width
    rows = []
    for side, a in ((-1.0, slot_y - s / 2), (1.0, o.W - slot_y - s / 2)):  # a: slot edge to wall
        n = max(1, math.ceil(a / (2 * r + g)))
        gap = a / n - 2 * r
        pitch = 2 * r + gap if gap >= 0.0 else (a - 2 * r) / (n - 1)  # overlapping, flush with the wall
        for k in range(n):
            offset = s / 2 + r + k * pitch
            rows.append([o.gate_x, slot_y + side * offset, r, 0.0, o.H])
    return np.array(sorted(rows, key=lambda row: row[1]))


class _Layout:
    """The obstacles drawn so far, each with the id of the tree it belongs to (-1: the gate)."""

    def __init__(self, o: _Options, corridor: tuple[float, float, float, float] | None):
        self.o = o
        self.corridor = corridor
        self.cyl = np.zeros((0, 5))
        self.cyl_tree = np.zeros(0, dtype=int)
        self.sph = np.zeros((0, 4))
        self.sph_tree = np.zeros(0, dtype=int)

    def add_cylinders(self, rows: np.ndarray, tree: int) -> None:
        self.cyl = np.vstack([self.cyl, rows])
        self.cyl_tree = np.concatenate([self.cyl_tree, np.full(len(rows), tree)])

    def add_spheres(self, rows: np.ndarray, tree: int) -> None:
        self.sph = np.vstack([self.sph, rows])
        self.sph_tree = np.concatenate([self.sph_tree, np.full(len(rows), tree)])

    def trunk_fits(self, row: np.ndarray, tree: int) -> bool:
        o = self.o
        x, y, r, _, top = row
        if min(x - r, o.L - x - r, y - r, o.W - y - r) < o.min_gap:
            return False
        if top < o.H and o.H - top < o.min_gap:
            return False
        if np.any(point_cylinder_distance(np.stack([o.start, o.goal]), row[None])[:, 0] < o.keep_clear):
            return False
        if self.corridor is not None and _rect_distance(row[None, :2], self.corridor)[0] - r < o.min_gap:
            return False
        others = self.cyl_tree != tree
        if np.any(cylinder_cylinder_distance(row, self.cyl[others]) < o.min_gap):
            return False
        s = self.sph[self.sph_tree != tree]
        return not (len(s) and np.any(point_cylinder_distance(s[:, :3], row[None])[:, 0] - s[:, 3] < o.min_gap))

    def spheres_fit(self, rows: np.ndarray, tree: int) -> bool:
        """Spheres of one new part (a branch or a canopy) of ``tree``: inside the walls, the
        ground and the ceiling by ``min_gap``, clear of the start and goal, the gate's corridor,
        other trees and the other parts (not the trunk) of their own tree."""
        o = self.o
        c, rad = rows[:, :3], rows[:, 3]
        room = np.minimum(c, np.array([o.L, o.W, o.H]) - c).min(axis=1) - rad
        if np.any(room < o.min_gap):
            return False
        for pt in (o.start, o.goal):
            if np.any(np.linalg.norm(c - pt, axis=1) - rad < o.keep_clear):
                return False
        if self.corridor is not None and np.any(_rect_distance(c[:, :2], self.corridor) - rad < o.min_gap):
            return False
        cyl = self.cyl[self.cyl_tree != tree]  # the own trunk is touched on purpose
        for sphere in rows:
            if np.any(_sphere_distances(sphere, cyl, self.sph) < o.min_gap):
                return False
        return True


def _branch(rng: np.random.Generator, o: _Options, trunk: np.ndarray) -> np.ndarray | None:
    """A chain of overlapping spheres from the trunk's surface outwards (``None`` if the trunk
    is too short for one)."""
    x, y, r, _, top = trunk
    rs = float(rng.uniform(*o.branch_radius))
    length = float(rng.uniform(*o.branch_length))
    azimuth = float(rng.uniform(-math.pi, math.pi))
    pitch = float(rng.uniform(-BRANCH_MAX_PITCH, BRANCH_MAX_PITCH))
    z_lo, z_hi = BRANCH_MIN_HEIGHT * o.H, top - rs
    z0 = float(rng.uniform(z_lo, z_hi)) if z_hi > z_lo else None
    if z0 is None:
        return None
    direction = np.array([math.cos(pitch) * math.cos(azimuth), math.cos(pitch) * math.sin(azimuth), math.sin(pitch)])
    n = max(2, math.ceil(length / rs) + 1)  # neighbours rs apart: each overlaps the next by rs
    s = r + np.linspace(0.0, length, n)
    centres = np.array([x, y, z0]) + s[:, None] * direction
    return np.column_stack([centres, np.full(n, rs)])


def generate_forest3d(rng: np.random.Generator, **options: Any) -> Forest3D:
    """Draw a 3D forest (see :func:`forest3d_world` for the options) with its start, goal and gate.

    Args:
        rng: the generator every random draw comes from.
        **options: the keywords of :func:`forest3d_world`.

    Returns:
        The forest, its start and goal, the gate's slot and counts.

    Raises:
        ConfigError: an invalid option.
    """
    o = check_forest3d_options(**options)
    corridor = None
    gate = None
    layout: _Layout
    if o.gate_width is not None:
        lo, hi = o.gate_wall_margin + o.gate_width / 2, o.W - o.gate_wall_margin - o.gate_width / 2
        slot_y = o.slot_y if o.slot_y is not None else float(rng.uniform(lo, hi))
        cx, cw = o.gate_clear
        corridor = (o.gate_x - cx, o.gate_x + cx, slot_y - cw / 2, slot_y + cw / 2)
        gate = GateSlot(o.gate_x, slot_y, o.gate_width, o.gate_trunk_radius, corridor)
        layout = _Layout(o, corridor)
        layout.add_cylinders(_gate_trunks(o, slot_y), tree=-1)
    else:
        layout = _Layout(o, None)
    n_gate = len(layout.cyl)
    expected = 0.5 * (o.density[0] + o.density[1]) * o.L * o.W
    target = int(rng.poisson(expected))
    trees = draws = branches = canopies = 0
    while trees < target and draws < o.max_draws * max(target, 1):
        draws += 1
        x = _linear_density_x(rng, o.L, *o.density)
        r = float(rng.uniform(*o.trunk_radius))
        y = float(rng.uniform(0.0, o.W))
        top = float(rng.uniform(o.trunk_top[0] * o.H, o.trunk_top[1] * o.H))
        if o.H - top < o.min_gap:
            top = o.H  # a trunk this close to the ceiling reaches it
        trunk = np.array([x, y, r, 0.0, top])
        tree = trees
        if not layout.trunk_fits(trunk, tree):
            continue
        layout.add_cylinders(trunk[None], tree)
        trees += 1
        if top < o.H and rng.random() < o.canopy_fraction:
            rc = min(float(rng.uniform(*o.canopy_radius)), o.H - o.min_gap - top)
            blob = np.array([[x, y, top, rc]])
            if rc >= o.canopy_radius[0] and layout.spheres_fit(blob, tree):
                layout.add_spheres(blob, tree)
                canopies += 1
        for _ in range(int(rng.integers(o.branches[0], o.branches[1] + 1))):
            chain = _branch(rng, o, trunk)
            if chain is not None and layout.spheres_fit(chain, tree):
                layout.add_spheres(chain, tree)
                branches += 1
    if trees < target:
        logger.info("forest3d: placed %d of %d trunks in %d draws (the forest is full)", trees, target, draws)
    world = WorldMap3D(np.array([[0.0, 0.0, 0.0], [o.L, o.W, o.H]]), layout.cyl, layout.sph)
    facts = {
        "trunks": trees,
        "expected_trunks": expected,
        "trunk_draws": draws,
        "branches": branches,
        "branch_spheres": int(len(layout.sph) - canopies),
        "canopies": canopies,
        "gate_trunks": n_gate,
    }
    return Forest3D(world, o.start.copy(), o.goal.copy(), gate, facts)


def forest3d_world(
    rng: np.random.Generator,
    *,
    width: float = 8.0,
    length: float = 36.0,
    height: float = 4.0,
    density: tuple[float, float] = (0.08, 0.35),
    trunk_radius: tuple[float, float] = (0.08, 0.16),
    trunk_top: tuple[float, float] = (0.6, 1.0),
    branches_per_trunk: tuple[int, int] = (0, 3),
    branch_length: tuple[float, float] = (0.3, 1.2),
    branch_sphere_radius: tuple[float, float] = (0.05, 0.09),
    canopy_radius: tuple[float, float] = (0.35, 0.7),
    canopy_fraction: float = 0.3,
    min_gap: float = 0.3,
    gate_width: float | None = 0.3,
    gate_x: float | None = None,
    gate_gap: float = 0.08,
    gate_trunk_radius: float = 0.1,
    gate_clear: tuple[float, float] = (1.0, 1.2),
    gate_wall_margin: float = 1.0,
    slot_y: float | None = None,
    start: Sequence[float] | None = None,
    goal: Sequence[float] | None = None,
    keep_clear: float = 1.0,
    max_draws: int = 50,
) -> WorldMap3D:
    """A seeded 3D forest (the module docs describe it); bounds ``[[0, 0, 0], [length, width, height]]``.

    Trunks are drawn one at a time (a Poisson count with the ramp's integral as its mean): ``x``
    from the linear density, ``y`` uniform, the radius uniform in ``trunk_radius``, the top
    uniform in ``trunk_top`` times ``height`` (a top within ``min_gap`` of the ceiling is raised
    to it). A trunk that breaks a spacing rule is dropped and another drawn; a branch or canopy
    that does is left out. Every draw is from ``rng``: the same state gives the same world.

    Args:
        rng: the random generator.
        width: y extent, m.
        length: x extent (the direction of travel), m.
        height: z extent (ground to ceiling), m.
        density: trunks per square metre at ``x = 0`` and at ``x = length`` (linear in between).
        trunk_radius: (min, max) trunk radius, m.
        trunk_top: (min, max) trunk top as a fraction of ``height`` (at most 1).
        branches_per_trunk: (min, max) branches per trunk, inclusive integers.
        branch_length: (min, max) length of a branch from the trunk's surface, m.
        branch_sphere_radius: (min, max) radius of a branch's spheres (one radius per branch;
            neighbouring centres are one radius apart), m. Branches start between
            ``BRANCH_MIN_HEIGHT * height`` and the trunk's top, within ``BRANCH_MAX_PITCH`` of
            the horizontal, in a uniform direction.
        canopy_radius: (min, max) radius of a canopy blob (a sphere centred on the trunk's
            top; clipped to keep ``min_gap`` below the ceiling, left out below the min), m.
        canopy_fraction: probability that a trunk below the ceiling carries a canopy blob.
        min_gap: the smallest gap between obstacles of different trees (and between a tree's
            branches and canopy, and from every obstacle to the walls, the ceiling and the
            ground, except where trunks stand on the ground or reach the ceiling), m.
        gate_width: the gate's slot width, m (default 0.3: passable by the 0.15 m thick body
            rolled on its side, not by the level 0.5 m wide body); ``None``: no gate.
        gate_x: x of the gate row (default ``0.55 * length``), m.
        gate_gap: the largest gap between the gate's trunks and between them and the walls
            (must be below the body's thickness to close the gate), m.
        gate_trunk_radius: radius of the gate's trunks, m.
        gate_clear: (half length along x, full width across y) of the corridor centred on the
            slot, all heights, in which no other tree stands (every other obstacle keeps
            ``min_gap`` from it), m.
        gate_wall_margin: the slot's edges keep at least this much from the walls, m.
        slot_y: the slot's centre across the width (default uniform over what the wall margin
            allows), m.
        start: the start position (default ``(1, width / 2, height / 2)``).
        goal: the goal position (default ``(length - 1, width / 2, height / 2)``).
        keep_clear: no obstacle comes within this distance of the start or the goal, m.
        max_draws: trunk draws per trunk of the target count before the generator stops with
            fewer trunks (a full forest).

    Returns:
        The world map (cylinders: the gate's trunks first, then the trees'; spheres: canopy
        blobs and branch chains in the order drawn). :func:`generate_forest3d` returns the same
        world with its start, goal, gate slot and counts.

    Raises:
        ConfigError: an invalid option (:func:`check_forest3d_options`).
    """
    options = {k: v for k, v in locals().items() if k != "rng"}
    return generate_forest3d(rng, **options).map
