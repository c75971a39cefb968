"""Global routes for a free-flying rigid body in a 3D world, and the local reference that tracks them.

:class:`RouteMap3D` searches a grid over position and a small set of fixed orientations, the
*modes* (by default level, ``R = I``, and rolled, ``R = Rx(+90 deg)``: a holonomic flier keeps
yaw 0 and rolls about its forward x axis to pass a slot narrower than its width but wider than
its thickness). :class:`LocalReference3D` turns a :class:`Route3D` into the pose a local SE(3)
controller should track.

Configuration space. In mode ``k`` the body ``R_k A`` is bounded by the axis-aligned box
``[lo_k, hi_k]`` read off the support function (``hi_k,i = h_A(R_k^T e_i)``, ``lo_k,i =
-h_A(-R_k^T e_i)``): for the defaults and a :class:`~sos_safety.Box` or
:class:`~sos_safety.Ellipsoid` this box is the body's exact bounding box. Cell centres ``p``
lie on a grid over ``world.bounds`` (``resolution`` ``(h_x, h_y, h_z)``); a cell is free in a
mode when that box placed at ``p`` keeps ``clearance`` from every obstacle and the boundary
(:meth:`envs.world_map3d.WorldMap3D.box_clearance`, exact). Only cells near an obstacle are
evaluated: one whose box is farther than ``clearance`` from an obstacle's bounding box in some
axis cannot be within ``clearance`` of it.

Moves and why every one is collision free:

* An axis move (``p -> p + h_a e_a``) sweeps exactly the box spanning both placements (centre at
  the midpoint, half extents grown by ``h_a / 2`` along ``a``); the *edge* is free when that box
  keeps ``clearance``.
* A diagonal move (26-connectivity) sweeps a subset of the box spanning both placements. With
  main axis ``a`` and every other moving axis ``b`` satisfying ``half_b >= h_b / 2``, that
  spanning box is the union of the ``a``-edges over the cells of the move's 2x2(x2) block (the
  boxes overlap along ``b``), so the move is free when those 2 or 4 edges are. A diagonal with
  two or more axes for which ``half_b < h_b / 2`` is not used.
* A mode switch rotates in place along the geodesic ``R_a exp(t log(R_a^T R_b))``. The sweep is
  covered by ``sweep_pieces`` boxes, each bounding the body over a sub-interval of ``t`` (support
  function at a fine sampling, padded by ``radius * angle * dt / 2``, the farthest a body point
  moves between samples); the switch is allowed at a cell where all of them keep ``clearance``.

The search is A* (compiled with numba, on the implicit graph): a move costs its length times
the mode's factor (``mode_costs``, rolled dearer, so the body rolls only where it must), a switch
``switch_cost``. The heuristic is ``min(mode_costs)`` times the obstacle-free grid distance (the
gauge of the convex hull of the unit-cost moves, a norm no move beats), consistent, so the grid
path is optimal for these costs. Start and goal are snapped to the nearest free cell reachable by
a straight leg that keeps ``clearance`` (or half of the point's own clearance, when that is less:
a replan from inside the margin).

Post-processing: within each run of one mode the grid path is shortened by line of sight (a
segment is accepted when the boxes spanning its sub-segments of at most ``check_step`` keep
``clearance``: each bounds its sub-segment's sweep, so an accepted segment is free, not only
sampled); the switch points stay where the search put them.

Routes are handed to :class:`LocalReference3D`; :attr:`Route3D.switch_begin` records, for each
switch, from how far before it the turn is clear (in the open before a gate: early; inside a
slot: only at its end), which the reference uses to start rolling ahead of a slot but never
inside one.

When there is no route, :class:`NoRoute3DError` (a :class:`envs.global_planner.NoRouteError`)
says why: the start or goal is in collision, no free cell is near it, or the region reachable
from the start stops short of the goal, with where it comes closest and the slot widths the body
needs in each mode.
"""

from __future__ import annotations

import heapq
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numba
import numpy as np
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from sos_safety import InputError, Pose3D, Shape

from .global_planner import NoRouteError
from .world_map3d import WorldMap3D

logger = logging.getLogger(__name__)

__all__ = [
    "LEVEL",
    "ROLLED",
    "LocalReference3D",
    "NoRoute3DError",
    "Route3D",
    "RouteMap3D",
    "body_box",
    "default_modes",
    "path_clearance",
    "plan_route3d",
    "roll_rotation",
    "rotation_angle",
]

#: Mode indices of :func:`default_modes`.
LEVEL, ROLLED = 0, 1

#: Largest number of search nodes (modes x cells) accepted: A* keeps ~17 bytes a node, the fields ~5.
MAX_NODES = 20_000_000

#: Relative tolerance for grid sizes: 8 / 0.1 must give 80 cells, not 81.
_GRID_TOL = 1e-9

#: Fine samples of the rotation per sweep piece.
_SWEEP_SAMPLES = 16

#: xy size (m) of the columns that index obstacles for segment checks.
_COLUMN = 1.0


class NoRoute3DError(NoRouteError):
    """No route for this body between two poses of a 3D world (the message says why).

    Attributes:
        reason: ``"start"``, ``"goal"`` (that point is in collision or has no free cell near it)
            or ``"blocked"`` (the free space reachable from the start does not reach the goal).
        closest: for ``"blocked"``, the reachable cell centre nearest to the goal, ``(3,)``.
        closest_mode: its mode.
    """

    def __init__(
        self, message: str, reason: str, closest: np.ndarray | None = None, closest_mode: int | None = None
    ) -> None:
        super().__init__(message)
        self.reason = reason
        self.closest = closest
        self.closest_mode = closest_mode


# --------------------------------------------------------------------------------------------
# Orientations and the body's boxes
# --------------------------------------------------------------------------------------------
def roll_rotation(angle: float) -> np.ndarray:
    """The rotation ``Rx(angle)`` about the x axis, ``(3, 3)``."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def default_modes() -> tuple[np.ndarray, np.ndarray]:
    """Level (``I``) and rolled (``Rx(+90 deg)``, exact: no 6e-17 from the cosine): the
    orientations :class:`RouteMap3D` uses by default."""
    return np.eye(3), np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """The angle (radians, ``[0, pi]``) of the rotation taking ``Ra`` to ``Rb``."""
    c = (float(np.trace(np.asarray(Ra).T @ np.asarray(Rb))) - 1.0) / 2.0
    return math.acos(min(1.0, max(-1.0, c)))


def _support_rows(shape: Shape, D: np.ndarray) -> np.ndarray:
    """``h_A`` at the rows of ``D``; a shape without a closed-form support function is bounded by
    its circumscribed ball (``radius``), which is conservative."""
    h = shape.support(D)
    if h is None:
        return np.full(len(D), float(shape.radius))
    return np.asarray(h, dtype=float).reshape(len(D))


def body_box(shape: Shape, rotation: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The axis-aligned bounding box of ``rotation @ shape`` (world axes, body origin at 0).

    Args:
        shape: a 3D robot shape.
        rotation: ``(3, 3)`` orientation (default identity).

    Returns:
        ``(offset, half_extents)``: the box is ``offset +- half_extents`` about the body origin.
    """
    R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
    hi = _support_rows(shape, R)  # h_{R A}(e_i) = h_A(R^T e_i); R^T e_i is row i of R
    lo = -_support_rows(shape, -R)
    return (hi + lo) / 2.0, (hi - lo) / 2.0


def _sweep_boxes(shape: Shape, Ra: np.ndarray, Rb: np.ndarray, pieces: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Boxes ``(offset, half)`` covering the body while it turns from ``Ra`` to ``Rb`` along the
    geodesic (see the module docstring)."""
    rel = Rotation.from_matrix(Ra.T @ Rb).as_rotvec()
    angle = float(np.linalg.norm(rel))
    ra = Rotation.from_matrix(Ra)
    n = _SWEEP_SAMPLES
    pad = float(shape.radius) * angle / (pieces * (n - 1)) / 2.0
    out = []
    for i in range(pieces):
        t = np.linspace(i / pieces, (i + 1) / pieces, n)
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        for tk in t:
            R = (ra * Rotation.from_rotvec(tk * rel)).as_matrix()
            off, half = body_box(shape, R)
            lo, hi = np.minimum(lo, off - half), np.maximum(hi, off + half)
        lo, hi = lo - pad, hi + pad
        out.append(((hi + lo) / 2.0, (hi - lo) / 2.0))
    return out


# --------------------------------------------------------------------------------------------
# Routes
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Route3D:
    """A polyline route with one mode (orientation index) per point.

    Consecutive points of different modes must coincide: the body switches mode in place there.

    Attributes:
        points: ``(k, 3)`` positions from start to goal.
        modes: ``(k,)`` int, the mode of each point (index into ``mode_rotations``).
        mode_rotations: ``(n_modes, 3, 3)`` the orientation of each mode.
        switch_begin: per switch, the arc length from which the body may already turn into the
            new mode (the turn is clear from there to the switch point). :class:`RouteMap3D`
            measures it; the default (no world known) is the previous switch, or the start.
        grid_cost: the search's cost of the grid path (``None`` for a route not from a search).
        time: planning wall time, seconds.
    """

    points: np.ndarray
    modes: np.ndarray
    mode_rotations: np.ndarray = field(default_factory=lambda: np.stack(default_modes()))
    switch_begin: tuple[float, ...] | None = None
    grid_cost: float | None = None
    time: float = 0.0

    def __post_init__(self) -> None:
        P = _finite("route points", self.points, (-1, 3))
        if len(P) < 1:
            raise InputError("a route needs at least one point")
        M = np.asarray(self.modes)
        if M.shape != (len(P),) or not np.issubdtype(M.dtype, np.integer):
            raise InputError(f"route modes must be {len(P)} integers, got {M.dtype} of shape {M.shape}")
        Rs = _finite("mode_rotations", self.mode_rotations, (-1, 3, 3))
        if np.any(M < 0) or np.any(M >= len(Rs)):
            raise InputError(f"route modes must lie in [0, {len(Rs)}), got {sorted(set(M.tolist()))}")
        for R in Rs:
            Pose3D(rotation=R)  # validates a rotation matrix
        change = np.nonzero(M[1:] != M[:-1])[0] + 1
        moved = np.linalg.norm(P[change] - P[change - 1], axis=1) if len(change) else np.zeros(0)
        if np.any(moved > 1e-9):
            i = int(change[np.argmax(moved)])
            raise InputError(f"route mode changes between points {i - 1} and {i}, which differ: switches are in place")
        object.__setattr__(self, "points", P)
        object.__setattr__(self, "modes", M.astype(np.int64))
        object.__setattr__(self, "mode_rotations", Rs)
        s_sw = tuple(float(s) for s in self.cumulative[change])
        if self.switch_begin is None:
            begin = (0.0, *s_sw[:-1])[: len(s_sw)]
        else:
            begin = tuple(float(b) for b in self.switch_begin)
        if len(begin) != len(s_sw) or any(not (0.0 <= b <= s + 1e-9) for b, s in zip(begin, s_sw, strict=True)):
            raise InputError(f"switch_begin must give one arc length <= each switch's {s_sw}, got {begin}")
        object.__setattr__(self, "switch_begin", begin)
        for arr in (self.points, self.modes, self.mode_rotations):
            arr.setflags(write=False)

    @cached_property
    def cumulative(self) -> np.ndarray:
        """``(k,)`` arc length at each point."""
        return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.points, axis=0), axis=1))])

    @property
    def length(self) -> float:
        """Total length, metres."""
        return float(self.cumulative[-1])

    @cached_property
    def switches(self) -> list[tuple[int, np.ndarray]]:
        """``(index, point)`` of each mode switch: ``modes[index]`` is the new mode."""
        idx = np.nonzero(self.modes[1:] != self.modes[:-1])[0] + 1
        return [(int(i), self.points[i].copy()) for i in idx]

    @property
    def switch_arclengths(self) -> np.ndarray:
        """Arc length of each switch, ``(n_switches,)``."""
        return np.array([self.cumulative[i] for i, _ in self.switches])

    def _index(self, s: np.ndarray) -> np.ndarray:
        # Last point with cumulative <= s: at a switch (two equal points) the later, new mode.
        return np.clip(np.searchsorted(self.cumulative, s, side="right") - 1, 0, len(self.points) - 1)

    def position(self, s: float | np.ndarray) -> np.ndarray:
        """Point(s) at arc length ``s`` (clamped to ``[0, length]``), ``(3,)`` or ``(n, 3)``."""
        sa = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        i = self._index(sa)
        j = np.minimum(i + 1, len(self.points) - 1)
        seg = self.cumulative[j] - self.cumulative[i]
        u = np.where(seg > 0, (sa - self.cumulative[i]) / np.where(seg > 0, seg, 1.0), 0.0)
        return self.points[i] + u[..., None] * (self.points[j] - self.points[i])

    def mode_at(self, s: float | np.ndarray) -> int | np.ndarray:
        """Mode at arc length ``s`` (at a switch's arc length, the new mode)."""
        m = self.modes[self._index(np.clip(np.asarray(s, dtype=float), 0.0, self.length))]
        return int(m) if np.ndim(m) == 0 else m

    def at(self, s: float) -> tuple[np.ndarray, int]:
        """``(position, mode)`` at arc length ``s``."""
        return self.position(float(s)), int(self.mode_at(float(s)))

    def rotation(self, mode: int) -> np.ndarray:
        """The orientation of ``mode``, ``(3, 3)``."""
        return self.mode_rotations[int(mode)]

    def sample(self, step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Samples at most ``step`` apart along every segment, with each segment's ends.

        Returns:
            ``(s, points, modes)``: arc lengths ``(n,)``, positions ``(n, 3)`` and the mode of the
            segment each sample is on ``(n,)`` (both modes appear at a switch point).
        """
        if not (math.isfinite(step) and step > 0):
            raise InputError(f"step must be positive, got {step}")
        S, M = [np.zeros(1)], [self.modes[:1]]
        c = self.cumulative
        for i in range(len(self.points) - 1):
            n = max(1, math.ceil((c[i + 1] - c[i]) / step))
            S.append(np.linspace(c[i], c[i + 1], n + 1)[1:])
            M.append(np.full(n, self.modes[i + 1] if c[i + 1] == c[i] else self.modes[i]))
        s = np.concatenate(S)
        return s, self.position(s), np.concatenate(M).astype(np.int64)

    def project(self, point: np.ndarray, s_min: float = 0.0, s_max: float | None = None) -> float:
        """Arc length of the route point nearest to ``point`` among those with arc length in
        ``[s_min, s_max]`` (the earliest on ties)."""
        p = np.asarray(point, dtype=float).reshape(3)
        c = self.cumulative
        hi = self.length if s_max is None else min(float(s_max), self.length)
        lo = min(max(float(s_min), 0.0), hi)
        if len(self.points) == 1:
            return 0.0
        A, B = self.points[:-1], self.points[1:]
        L = c[1:] - c[:-1]
        keep = (c[1:] >= lo) & (c[:-1] <= hi)
        A, B, L, c0 = A[keep], B[keep], L[keep], c[:-1][keep]
        with np.errstate(invalid="ignore", divide="ignore"):
            u = np.where(L > 0, np.einsum("ij,ij->i", p - A, B - A) / np.where(L > 0, L * L, 1.0), 0.0)
        s = np.clip(c0 + u * L, np.maximum(c0, lo), np.minimum(c0 + L, hi))
        q = self.position(s)
        return float(s[int(np.argmin(np.linalg.norm(q - p, axis=1)))])


def path_clearance(
    world: WorldMap3D,
    route: Route3D,
    half_extents_per_mode: np.ndarray | Sequence[Sequence[float]],
    step: float = 0.02,
    offsets: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact clearance of the body's box at samples along a route.

    Args:
        world: the obstacles.
        route: the route.
        half_extents_per_mode: ``(n_modes, 3)`` the box of each mode.
        step: largest spacing of the samples, metres.
        offsets: ``(n_modes, 3)`` box centres relative to the body origin (default 0).

    Returns:
        ``(s, clearance)``: arc lengths and :meth:`WorldMap3D.box_clearance` of each sample's box
        (in the mode of the segment it lies on).
    """
    H = _finite("half_extents_per_mode", half_extents_per_mode, (-1, 3))
    O = np.zeros_like(H) if offsets is None else _finite("offsets", offsets, H.shape)
    s, P, M = route.sample(step)
    if np.any(M >= len(H)):
        raise InputError(f"the route uses mode {int(M.max())} but {len(H)} boxes were given")
    d = np.empty(len(s))
    for m in np.unique(M):
        sel = M == m
        d[sel] = world.box_clearance(P[sel] + O[m], H[m])
    return s, d


# --------------------------------------------------------------------------------------------
# The compiled search
# --------------------------------------------------------------------------------------------
def _njit(fn):
    try:
        return numba.njit(cache=True)(fn)
    except RuntimeError as exc:  # pragma: no cover - read-only install without a cache locator
        logger.info("numba cache unavailable for %s (%s); compiling without it", fn.__name__, exc)
        return numba.njit(cache=False)(fn)


@_njit
def _move_free(edge, m, c0, c1, c2, d0, d1, d2, a):  # pragma: no cover - compiled
    """All ``a``-edges of the block a move spans are free (see the module docstring)."""
    l0 = c0 if d0 >= 0 else c0 - 1
    l1 = c1 if d1 >= 0 else c1 - 1
    l2 = c2 if d2 >= 0 else c2 - 1
    e0 = 1 if (d0 != 0 and a != 0) else 0
    e1 = 1 if (d1 != 0 and a != 1) else 0
    e2 = 1 if (d2 != 0 and a != 2) else 0
    for x in range(l0, l0 + e0 + 1):
        for y in range(l1, l1 + e1 + 1):
            for z in range(l2, l2 + e2 + 1):
                if not edge[a, m, x, y, z]:
                    return False
    return True


@_njit
def _moves_free(edge, m, d0, d1, d2, a):  # pragma: no cover - compiled
    """``(nx, ny, nz)``: the move ``d`` from each cell is inside the grid and free in mode ``m``."""
    nx, ny, nz = edge.shape[2], edge.shape[3], edge.shape[4]
    out = np.zeros((nx, ny, nz), dtype=np.bool_)
    for i in range(max(0, -d0), min(nx, nx - d0)):
        for j in range(max(0, -d1), min(ny, ny - d1)):
            for k in range(max(0, -d2), min(nz, nz - d2)):
                out[i, j, k] = _move_free(edge, m, i, j, k, d0, d1, d2, a)
    return out


@_njit
def _grid_norm(W, x, y, z):  # pragma: no cover - compiled
    """The free-space grid distance to an offset (metres): the largest facet value."""
    best = 0.0
    for f in range(W.shape[0]):
        v = W[f, 0] * x + W[f, 1] * y + W[f, 2] * z
        if v > best:
            best = v
    return best


@_njit
def _astar(
    edge, switch, pair, moves, move_axis, move_len, mode_cost, switch_cost, h, start, goal, W
):  # pragma: no cover
    """A* over (mode, i, j, k), heuristic :func:`_grid_norm` (``W`` scaled by the cheapest
    mode's cost), ties to the larger cost so far. Returns ``(goal node or -1, parent, g, closed)``."""
    M, nx, ny, nz = edge.shape[1], edge.shape[2], edge.shape[3], edge.shape[4]
    N = M * nx * ny * nz
    g = np.full(N, np.inf)
    parent = np.full(N, -1, np.int64)
    closed = np.zeros(N, np.uint8)
    gi, gj, gk = goal[1], goal[2], goal[3]
    s = ((start[0] * nx + start[1]) * ny + start[2]) * nz + start[3]
    g[s] = 0.0
    dx0, dy0, dz0 = abs(start[1] - gi) * h[0], abs(start[2] - gj) * h[1], abs(start[3] - gk) * h[2]
    heap = [(_grid_norm(W, dx0, dy0, dz0), 0.0, s)]
    found = -1
    n_moves = moves.shape[0]
    while len(heap) > 0:
        _, _, u = heapq.heappop(heap)
        if closed[u]:
            continue
        closed[u] = 1
        k = u % nz
        r = u // nz
        j = r % ny
        r = r // ny
        i = r % nx
        m = r // nx
        if i == gi and j == gj and k == gk and m == goal[0]:
            found = u
            break
        gu = g[u]
        for d in range(n_moves):
            a = move_axis[m, d]
            if a < 0:
                continue
            di, dj, dk = moves[d, 0], moves[d, 1], moves[d, 2]
            i2, j2, k2 = i + di, j + dj, k + dk
            if i2 < 0 or i2 >= nx or j2 < 0 or j2 >= ny or k2 < 0 or k2 >= nz:
                continue
            v = ((m * nx + i2) * ny + j2) * nz + k2
            if closed[v]:
                continue
            nd = gu + move_len[d] * mode_cost[m]
            if nd >= g[v]:
                continue
            if not _move_free(edge, m, i, j, k, di, dj, dk, a):
                continue
            g[v] = nd
            parent[v] = u
            ex, ey, ez = abs(i2 - gi) * h[0], abs(j2 - gj) * h[1], abs(k2 - gk) * h[2]
            heapq.heappush(heap, (nd + _grid_norm(W, ex, ey, ez), -nd, v))
        for m2 in range(M):
            p = pair[m, m2]
            if p < 0 or not switch[p, i, j, k]:
                continue
            v = ((m2 * nx + i) * ny + j) * nz + k
            if closed[v]:
                continue
            nd = gu + switch_cost
            if nd >= g[v]:
                continue
            g[v] = nd
            parent[v] = u
            ex, ey, ez = abs(i - gi) * h[0], abs(j - gj) * h[1], abs(k - gk) * h[2]
            heapq.heappush(heap, (nd + _grid_norm(W, ex, ey, ez), -nd, v))
    return found, parent, g, closed


# --------------------------------------------------------------------------------------------
# The planner
# --------------------------------------------------------------------------------------------
def _finite(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be numbers of shape {shape}, got {value!r}") from exc
    ok = arr.ndim == len(shape) and all(s in (-1, n) for s, n in zip(shape, arr.shape, strict=False))
    if not ok:
        raise InputError(f"{name} must have shape {tuple('n' if s < 0 else s for s in shape)}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be finite")
    return arr


def _positive(name: str, value: object, allow_zero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.number):
        raise InputError(f"{name} must be a real number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise InputError(f"{name} must be {'non-negative' if allow_zero else 'positive'} and finite, got {value!r}")
    return v


class RouteMap3D:
    """The configuration space of a rigid body in a 3D world, built once and asked for many routes.

    Args:
        world: the obstacles and the volume.
        shape: the body (a 3D :class:`~sos_safety.Shape`, e.g. ``Box`` or ``Ellipsoid``).
        resolution: cell size, one number or ``(h_x, h_y, h_z)``, metres. The default's 5 cm
            across (y) means a slot wider than the body's rolled width plus ``2 clearance + h_y``
            is always found; at ``h_y = 0.1`` a 0.3 m slot for a 0.15 m thick body is found or
            missed depending on where it lies against the grid.
        clearance: distance every box keeps from obstacles and the boundary, metres.
        modes: orientations ``(n, 3, 3)`` (default :func:`default_modes`).
        mode_costs: cost per metre of each mode (default 1 for the first, 1.5 for the others).
        switch_cost: cost of a mode switch, metres equivalent.
        connectivity: 6 (axis moves) or 26 (with diagonals).
        sweep_pieces: boxes covering the body during a switch.
        snap: how far (m) a start or goal may be moved to a free cell.
        check_step: longest sub-segment of a line-of-sight check, metres (default half the
            smallest cell size).
        anticipation: how far before a switch (m) :attr:`Route3D.switch_begin` looks for the
            place from which the turn is clear.
        mode_names: names of the modes in messages.

    Raises:
        InputError: a bad argument, or a grid larger than :data:`MAX_NODES`.
    """

    def __init__(
        self,
        world: WorldMap3D,
        shape: Shape,
        *,
        resolution: float | Sequence[float] = (0.1, 0.05, 0.2),
        clearance: float = 0.05,
        modes: Sequence[np.ndarray] | np.ndarray | None = None,
        mode_costs: Sequence[float] | None = None,
        switch_cost: float = 0.5,
        connectivity: int = 26,
        sweep_pieces: int = 6,
        snap: float = 0.5,
        check_step: float | None = None,
        anticipation: float = 2.0,
        mode_names: Sequence[str] | None = None,
    ) -> None:
        t0 = time.perf_counter()
        if not isinstance(world, WorldMap3D):
            raise InputError(f"world must be a WorldMap3D, got {type(world).__name__}")
        if not isinstance(shape, Shape) or getattr(shape, "dim", 2) != 3:
            raise InputError(f"shape must be a 3D sos_safety shape (Box, Ellipsoid, ...), got {shape!r}")
        try:
            res = np.broadcast_to(np.asarray(resolution, dtype=float), (3,))
        except (TypeError, ValueError):
            res = None
        if res is None or not np.all(np.isfinite(res)) or np.any(res <= 0):
            raise InputError(f"resolution must be a positive number or three of them, got {resolution!r}")
        self.resolution = res.copy()
        self.clearance = _positive("clearance", clearance, allow_zero=True)
        Rs = np.stack(default_modes()) if modes is None else _finite("modes", modes, (-1, 3, 3))
        if len(Rs) < 1:
            raise InputError("modes must hold at least one rotation")
        for R in Rs:
            Pose3D(rotation=R)
        self.modes = Rs
        n_modes = len(Rs)
        costs = [1.0] + [1.5] * (n_modes - 1) if mode_costs is None else list(mode_costs)
        if len(costs) != n_modes:
            raise InputError(f"mode_costs must give one cost per mode ({n_modes}), got {len(costs)}")
        self.mode_costs = np.array([_positive("mode_costs[i]", c) for c in costs])
        self.switch_cost = _positive("switch_cost", switch_cost, allow_zero=True)
        if connectivity not in (6, 26) or isinstance(connectivity, bool):
            raise InputError(f"connectivity must be 6 or 26, got {connectivity!r}")
        self.connectivity = int(connectivity)
        if isinstance(sweep_pieces, bool) or not isinstance(sweep_pieces, int | np.integer) or sweep_pieces < 1:
            raise InputError(f"sweep_pieces must be a positive integer, got {sweep_pieces!r}")
        self.snap = _positive("snap", snap, allow_zero=True)
        self.check_step = float(res.min()) / 2.0 if check_step is None else _positive("check_step", check_step)
        self.anticipation = _positive("anticipation", anticipation, allow_zero=True)
        if mode_names is None:
            mode_names = ("level", "rolled") if modes is None else tuple(f"mode {k}" for k in range(n_modes))
        if len(mode_names) != n_modes:
            raise InputError(f"mode_names must name each of the {n_modes} modes")
        self.mode_names = tuple(str(n) for n in mode_names)
        self.world, self.shape = world, shape

        self.origin = world.bounds[0].copy()
        self.shape_cells = tuple(max(1, math.ceil(s / h - _GRID_TOL)) for s, h in zip(world.size, res, strict=True))
        nodes = n_modes * math.prod(self.shape_cells)
        if nodes > MAX_NODES:
            raise InputError(f"the grid has {nodes} nodes (> {MAX_NODES}): use a coarser resolution")
        self._axes = [self.origin[a] + (np.arange(n) + 0.5) * res[a] for a, n in enumerate(self.shape_cells)]

        boxes = [body_box(shape, R) for R in Rs]
        self.offsets = np.array([b[0] for b in boxes])
        self.half_extents = np.array([b[1] for b in boxes])
        self.pairs = [(a, b) for a in range(n_modes) for b in range(a + 1, n_modes)]
        self._sweeps = [_sweep_boxes(shape, Rs[a], Rs[b], int(sweep_pieces)) for a, b in self.pairs]
        all_half = np.vstack([self.half_extents] + [h for sw in self._sweeps for _, h in sw])
        all_off = np.vstack([self.offsets] + [o for sw in self._sweeps for o, _ in sw])
        self._reach = float(np.max(np.abs(all_off) + all_half))  # a box's farthest extent from the body origin

        self._obstacles = self._obstacle_boxes()
        self._columns: dict[tuple[int, int], WorldMap3D] = {}
        c = self.clearance
        self.free = np.stack([self._field(o, h, c) for o, h in zip(self.offsets, self.half_extents, strict=True)])
        self.edges = np.zeros((3, *self.free.shape), dtype=bool)
        for a in range(3):
            grow = np.zeros(3)
            grow[a] = res[a] / 2.0
            for m in range(n_modes):
                both = np.zeros_like(self.free[m])  # both ends free (the edge's box holds both boxes)
                lo, hi = [slice(None)] * 3, [slice(None)] * 3
                lo[a], hi[a] = slice(0, -1), slice(1, None)
                both[tuple(lo)] = self.free[m][tuple(lo)] & self.free[m][tuple(hi)]
                self.edges[a, m] = self._field(self.offsets[m] + grow, self.half_extents[m] + grow, c, both)
        n_pairs = max(1, len(self.pairs))
        self.switch_free = np.zeros((n_pairs, *self.shape_cells), dtype=bool)
        self._pair = np.full((n_modes, n_modes), -1, dtype=np.int64)
        for p, ((a, b), sweep) in enumerate(zip(self.pairs, self._sweeps, strict=True)):
            ok = self.free[a] & self.free[b]
            for off, half in sweep:
                ok = self._field(off, half, c, ok)
            self.switch_free[p] = ok
            self._pair[a, b] = self._pair[b, a] = p
        self._moves, self._move_axis, self._move_len = self._move_table()
        self._heuristic = self._grid_norm_facets() * float(self.mode_costs.min())
        self.build_time = time.perf_counter() - t0
        logger.debug(
            "RouteMap3D %s cells x %d modes, free %s, built in %.3f s",
            self.shape_cells,
            n_modes,
            [round(float(f.mean()), 3) for f in self.free],
            self.build_time,
        )

    # -- configuration space -----------------------------------------------------------------
    def _obstacle_boxes(self) -> list[tuple[np.ndarray, np.ndarray, WorldMap3D]]:
        """Each obstacle's bounding box with a world holding only it (and remote bounds)."""
        far = self.world.bounds + np.array([[-1e3], [1e3]])
        out = []
        for cyl in self.world.cylinders:
            lo = np.array([cyl[0] - cyl[2], cyl[1] - cyl[2], cyl[3]])
            hi = np.array([cyl[0] + cyl[2], cyl[1] + cyl[2], cyl[4]])
            out.append((lo, hi, WorldMap3D(far, cylinders=cyl[None, :])))
        for sph in self.world.spheres:
            out.append((sph[:3] - sph[3], sph[:3] + sph[3], WorldMap3D(far, spheres=sph[None, :])))
        return out

    def _field(self, offset: np.ndarray, half: np.ndarray, c: float, mask: np.ndarray | None = None) -> np.ndarray:
        """``(nx, ny, nz)``: the box ``centre + offset +- half`` keeps ``c`` from everything
        (evaluated only where ``mask`` is true; false elsewhere)."""
        b0, b1 = self.world.bounds
        ok = []
        for a in range(3):
            x = self._axes[a] + offset[a]
            ok.append(((x - half[a]) - b0[a] >= c) & (b1[a] - (x + half[a]) >= c))  # as box_clearance rounds
        free = ok[0][:, None, None] & ok[1][None, :, None] & ok[2][None, None, :]
        if mask is not None:
            free &= mask
        h = self.resolution
        for lo, hi, single in self._obstacles:
            # Cells whose box comes within c of the obstacle's bounding box on every axis (one spare cell).
            i0 = np.ceil((lo - c - offset - half - self.origin) / h - 0.5).astype(int) - 1
            i1 = np.floor((hi + c - offset + half - self.origin) / h - 0.5).astype(int) + 1
            i0 = np.maximum(i0, 0)
            i1 = np.minimum(i1, np.array(self.shape_cells) - 1)
            if np.any(i1 < i0):
                continue
            sl = tuple(slice(i0[a], i1[a] + 1) for a in range(3))
            sub = free[sl]
            if not sub.any():
                continue
            ii = np.nonzero(sub)
            pts = np.stack([self._axes[a][sl[a]][ii[a]] for a in range(3)], axis=1) + offset
            sub[ii] = single.box_clearance(pts, half) >= c
        return free

    def _move_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Moves, the main axis each uses per mode (-1: not used) and their lengths."""
        moves = np.array(
            [d for d in np.ndindex(3, 3, 3) if d != (1, 1, 1)],
            dtype=np.int64,
        )
        moves -= 1
        if self.connectivity == 6:
            moves = moves[np.abs(moves).sum(axis=1) == 1]
        axis = np.full((len(self.modes), len(moves)), -1, dtype=np.int64)
        for m, half in enumerate(self.half_extents):
            thin = half < self.resolution / 2.0 - 1e-12  # edges along these axes do not overlap
            for d, mv in enumerate(moves):
                S = np.nonzero(mv)[0]
                bad = [a for a in S if thin[a]]
                if len(bad) <= 1:
                    axis[m, d] = bad[0] if bad else S[0]
        length = np.linalg.norm(moves * self.resolution, axis=1)
        return moves, axis, length

    def _grid_norm_facets(self) -> np.ndarray:
        """``W`` ``(F, 3)`` with ``max_f W_f . |x|`` a norm no larger than the cost of any move
        sequence from 0 to ``x`` in free space (the gauge of the hull of the moves scaled to unit
        cost: a move ``d`` costs ``|d|``, at least its gauge, so the heuristic is consistent).
        Only the facets that face the positive octant are kept (the hull is symmetric)."""
        D = self._moves * self.resolution
        U = D / np.linalg.norm(D, axis=1, keepdims=True)
        hull = ConvexHull(U)
        W = hull.equations[:, :3] / -hull.equations[:, 3:]
        W = W[np.all(W >= -1e-12, axis=1)]
        return np.unique(np.round(np.maximum(W, 0.0), 12), axis=0) * (1.0 - 1e-9)

    def move_free(self, mode: int, direction: Sequence[int]) -> np.ndarray:
        """Where the search may move by ``direction`` (``(di, dj, dk)`` in ``{-1, 0, 1}``) in ``mode``.

        Returns:
            ``(nx, ny, nz)`` bool, true at the cells the move starts from (all false for a
            diagonal the search does not use in this mode).

        Raises:
            InputError: a bad mode or direction.
        """
        d = np.asarray(direction)
        if d.shape != (3,) or not np.all(np.isin(d, (-1, 0, 1))) or not d.any():
            raise InputError(f"direction must be three of -1, 0, 1, not all 0, got {direction!r}")
        if isinstance(mode, bool) or not isinstance(mode, int | np.integer) or not 0 <= mode < len(self.modes):
            raise InputError(f"mode must be an integer in [0, {len(self.modes)}), got {mode!r}")
        hit = np.nonzero(np.all(self._moves == d, axis=1))[0]
        a = int(self._move_axis[mode, hit[0]]) if len(hit) else -1
        if a < 0:
            return np.zeros(self.shape_cells, dtype=bool)
        return _moves_free(self.edges, int(mode), int(d[0]), int(d[1]), int(d[2]), a)

    # -- grid helpers -------------------------------------------------------------------------
    def cell_of(self, point: np.ndarray | Sequence[float]) -> tuple[int, int, int]:
        """Index of the cell holding ``point`` (clipped to the grid)."""
        p = np.asarray(point, dtype=float).reshape(3)
        ijk = np.floor((p - self.origin) / self.resolution).astype(int)
        return tuple(int(np.clip(ijk[a], 0, self.shape_cells[a] - 1)) for a in range(3))  # type: ignore[return-value]

    def centre(self, ijk: np.ndarray | Sequence[int]) -> np.ndarray:
        """World centre(s) of cell(s) ``ijk`` ``(..., 3)``."""
        return self.origin + (np.asarray(ijk, dtype=float) + 0.5) * self.resolution

    def _column_world(self, key: tuple[int, int]) -> WorldMap3D:
        """The world restricted to obstacles that a box centred in xy column ``key`` (a box
        reaching at most ``_reach + check_step`` from its centre) can come within
        ``clearance + check_step`` of."""
        w = self._columns.get(key)
        if w is None:
            lo = self.origin[:2] + np.array(key) * _COLUMN
            grow = self._reach + 2.0 * self.check_step + self.clearance + 1e-6
            lo, hi = lo - grow, lo + _COLUMN + grow
            cyl, sph = self.world.cylinders, self.world.spheres
            ck = (cyl[:, 0] + cyl[:, 2] >= lo[0]) & (cyl[:, 0] - cyl[:, 2] <= hi[0])
            ck &= (cyl[:, 1] + cyl[:, 2] >= lo[1]) & (cyl[:, 1] - cyl[:, 2] <= hi[1])
            sk = (sph[:, 0] + sph[:, 3] >= lo[0]) & (sph[:, 0] - sph[:, 3] <= hi[0])
            sk &= (sph[:, 1] + sph[:, 3] >= lo[1]) & (sph[:, 1] - sph[:, 3] <= hi[1])
            w = WorldMap3D(self.world.bounds, cylinders=cyl[ck], spheres=sph[sk])
            self._columns[key] = w
        return w

    def _clearance(self, centres: np.ndarray, half: np.ndarray, cap: float) -> np.ndarray:
        """``min(box_clearance, cap)`` of boxes ``centres +- half`` (``half`` within ``_reach +
        check_step``, ``cap <= clearance + check_step``), through the column worlds."""
        keys = np.floor((centres[:, :2] - self.origin[:2]) / _COLUMN).astype(int)
        out = np.empty(len(centres))
        uniq, inv = np.unique(keys, axis=0, return_inverse=True)
        for u, key in enumerate(uniq):
            sel = inv.reshape(-1) == u
            out[sel] = self._column_world((int(key[0]), int(key[1]))).box_clearance(centres[sel], half)
        return np.minimum(out, cap)

    def segment_clearance(self, a: np.ndarray, b: np.ndarray, mode: int, stop: float | None = None) -> float:
        """A lower bound on the clearance of the body translating from ``a`` to ``b`` in ``mode``:
        the least clearance of the boxes spanning its sub-segments of at most ``check_step``
        (capped at ``clearance + check_step``; the check stops early once it is below ``stop``,
        default ``clearance``)."""
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        L = float(np.linalg.norm(b - a))
        n = max(1, math.ceil(L / self.check_step))
        t = (np.arange(n) + 0.5) / n
        centres = a + t[:, None] * (b - a) + self.offsets[mode]
        half = self.half_extents[mode] + np.abs(b - a) / (2.0 * n)
        cap = self.clearance + self.check_step
        worst = cap
        for k in range(0, n, 512):  # stop at the first blocked chunk
            worst = min(worst, float(self._clearance(centres[k : k + 512], half, cap).min()))
            if worst < (self.clearance if stop is None else stop):
                break
        return worst

    # -- routes -------------------------------------------------------------------------------
    def _check_pose(self, point: object, mode: object, name: str) -> tuple[np.ndarray, int]:
        p = _finite(name, point, (3,))
        b = self.world.bounds
        if np.any(p < b[0]) or np.any(p > b[1]):
            raise InputError(f"the {name} {p.tolist()} lies outside the world bounds {b.tolist()}")
        if isinstance(mode, bool) or not isinstance(mode, int | np.integer) or not 0 <= mode < len(self.modes):
            raise InputError(f"the {name} mode must be an integer in [0, {len(self.modes)}), got {mode!r}")
        return p, int(mode)

    def _snap(self, p: np.ndarray, mode: int, name: str) -> tuple[tuple[int, int, int], float]:
        """The nearest free cell joined to ``p`` by a straight leg that keeps ``clearance`` (or
        half of what ``p`` has, when that is less), and that leg's margin."""
        here = float(self.world.box_clearance(p[None, :] + self.offsets[mode], self.half_extents[mode])[0])
        where = f"the {name} ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) {self.mode_names[mode]}"
        if here <= 0.0:
            raise NoRoute3DError(f"{where}: the body overlaps an obstacle or the boundary there", reason=name)
        margin = min(self.clearance, 0.5 * here)
        r = np.ceil(self.snap / self.resolution).astype(int) + 1
        c = np.array(self.cell_of(p))
        lo, hi = np.maximum(c - r, 0), np.minimum(c + r, np.array(self.shape_cells) - 1)
        sl = tuple(slice(lo[a], hi[a] + 1) for a in range(3))
        idx = np.argwhere(self.free[mode][sl]) + lo
        if len(idx):
            d = np.linalg.norm(self.centre(idx) - p, axis=1)
            order = np.lexsort((np.arange(len(d)), d))
            for k in order[d[order] <= self.snap + 1e-12][:64]:
                cell = tuple(int(v) for v in idx[k])
                if self.segment_clearance(p, self.centre(cell), mode, margin) >= margin:
                    return cell, margin  # type: ignore[return-value]
        raise NoRoute3DError(
            f"{where}: no cell within {self.snap:.2f} m where the body keeps {self.clearance:.2f} m of clearance "
            f"is reachable in a straight line (it has {here:.3f} m there)",
            reason=name,
        )

    def route(
        self,
        start: Sequence[float] | np.ndarray,
        goal: Sequence[float] | np.ndarray,
        start_mode: int = 0,
        goal_mode: int = 0,
    ) -> Route3D:
        """A route from ``start`` to ``goal`` (``(x, y, z)`` body positions).

        Args:
            start: start position.
            goal: goal position.
            start_mode: mode at the start.
            goal_mode: mode at the goal.

        Returns:
            The shortened route, its modes and switch points.

        Raises:
            InputError: a point outside the bounds or a bad mode.
            NoRoute3DError: no route (see the class).
        """
        t0 = time.perf_counter()
        s, sm = self._check_pose(start, start_mode, "start")
        g, gm = self._check_pose(goal, goal_mode, "goal")
        s_cell, _ = self._snap(s, sm, "start")
        g_cell, _ = self._snap(g, gm, "goal")
        found, parent, cost, closed = _astar(
            self.edges,
            self.switch_free,
            self._pair,
            self._moves,
            self._move_axis,
            self._move_len,
            self.mode_costs,
            float(self.switch_cost),
            self.resolution,
            np.array([sm, *s_cell], dtype=np.int64),
            np.array([gm, *g_cell], dtype=np.int64),
            self._heuristic,
        )
        if found < 0:
            raise self._blocked(s, sm, g, closed)
        nodes = [int(found)]
        while parent[nodes[-1]] >= 0:
            nodes.append(int(parent[nodes[-1]]))
        m_idx, i, j, k = np.unravel_index(np.array(nodes[::-1]), (len(self.modes), *self.shape_cells))
        centres, modes = self.centre(np.stack([i, j, k], axis=1)), m_idx.astype(np.int64)
        points, out_modes = self._shorten(s, g, centres, modes)
        route = Route3D(points, out_modes, self.modes, grid_cost=float(cost[found]))
        route = Route3D(
            route.points,
            route.modes,
            self.modes,
            switch_begin=self._switch_begin(route),
            grid_cost=route.grid_cost,
            time=time.perf_counter() - t0,
        )
        logger.debug(
            "route3d %s -> %s: %d points, %.2f m, %d switches, %d nodes closed, %.3f s",
            s.tolist(),
            g.tolist(),
            len(route.points),
            route.length,
            len(route.switches),
            int(closed.sum()),
            route.time,
        )
        return route

    def _shorten(
        self, s: np.ndarray, g: np.ndarray, centres: np.ndarray, modes: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Line-of-sight shortening within each run of one mode, start and goal legs included."""
        cut = np.nonzero(modes[1:] != modes[:-1])[0] + 1
        runs = np.split(np.arange(len(modes)), cut)
        pts_out, modes_out = [], []
        for r, run in enumerate(runs):
            P = centres[run]
            if r == 0:
                P = np.vstack([s, P])
            if r == len(runs) - 1:
                P = np.vstack([P, g])
            keep = np.concatenate([[True], np.linalg.norm(np.diff(P, axis=0), axis=1) > 1e-12])
            P = P[keep]
            P = self._line_of_sight(P, int(modes[run[0]]))
            pts_out.append(P)
            modes_out.append(np.full(len(P), modes[run[0]], dtype=np.int64))
        return np.vstack(pts_out), np.concatenate(modes_out)

    def _line_of_sight(self, P: np.ndarray, mode: int) -> np.ndarray:
        """Greedy shortcuts: from each kept point, the farthest later point it sees (a
        galloping then binary search; each accepted segment is checked, the next point is
        always allowed as it is a checked grid move or leg)."""
        if len(P) <= 2:
            return P

        def sees(i: int, j: int) -> bool:
            return self.segment_clearance(P[i], P[j], mode) >= self.clearance

        out, i, n = [P[0]], 0, len(P)
        while i < n - 1:
            good, step = i + 1, 1
            bad = n
            while True:
                probe = min(i + 2 * step, n - 1)
                if probe <= good:
                    break
                if sees(i, probe):
                    good = probe
                    if probe == n - 1:
                        break
                    step *= 2
                else:
                    bad = probe
                    break
            while bad - good > 1:
                mid = (good + bad) // 2
                if sees(i, mid):
                    good = mid
                else:
                    bad = mid
            out.append(P[good])
            i = good
        return np.array(out)

    def _switch_begin(self, route: Route3D) -> tuple[float, ...]:
        """Per switch, the earliest arc length (at most ``anticipation`` before it, not before
        the previous switch) from which turning into the new mode is clear all the way to the
        switch point (sweep boxes at samples ``check_step`` apart keep ``clearance +
        check_step / 2``)."""
        out = []
        prev = 0.0
        c = route.cumulative
        for (idx, _), s_sw in zip(route.switches, route.switch_arclengths, strict=True):
            a, b = int(route.modes[idx - 1]), int(route.modes[idx])
            lo = max(prev, float(s_sw) - self.anticipation)
            n = max(1, math.ceil((s_sw - lo) / self.check_step))
            s = np.linspace(float(s_sw), lo, n + 1)
            P = route.position(s)
            ok = np.ones(len(s), dtype=bool)
            need = self.clearance + self.check_step / 2.0
            for off, half in self._sweeps[self._pair[a, b]]:
                ok &= self._clearance(P + off, half, need) >= need
            first_bad = int(np.argmin(ok)) if not ok.all() else len(s)
            out.append(float(s[first_bad - 1]) if first_bad > 0 else float(s_sw))
            prev = float(c[idx])
        return tuple(out)

    def _blocked(self, s: np.ndarray, sm: int, g: np.ndarray, closed: np.ndarray) -> NoRoute3DError:
        reach = np.nonzero(closed)[0]
        m, i, j, k = np.unravel_index(reach, (len(self.modes), *self.shape_cells))
        P = self.centre(np.stack([i, j, k], axis=1))
        d = np.linalg.norm(P - g, axis=1)
        best = int(np.argmin(d))
        q, qm = P[best], int(m[best])
        needs = ", ".join(
            f"{2 * min(h[0], h[1]) + 2 * self.clearance:.2f} m {name}"
            for h, name in zip(self.half_extents, self.mode_names, strict=True)
        )
        counts = ", ".join(f"{int(np.sum(m == k_))} {n}" for k_, n in enumerate(self.mode_names))
        msg = (
            f"no route for the body from ({s[0]:.2f}, {s[1]:.2f}, {s[2]:.2f}) {self.mode_names[sm]} to "
            f"({g[0]:.2f}, {g[1]:.2f}, {g[2]:.2f}) with {self.clearance:.2f} m clearance: the free space reachable "
            f"from the start ({counts} cells) comes no closer to the goal than {d[best]:.2f} m, at "
            f"({q[0]:.2f}, {q[1]:.2f}, {q[2]:.2f}) {self.mode_names[qm]}; a vertical slot must be wider than "
            f"{needs} (plus up to one cell, {self.resolution[0]:.2f} x {self.resolution[1]:.2f} m, for the grid)"
        )
        return NoRoute3DError(msg, reason="blocked", closest=q, closest_mode=qm)


def plan_route3d(
    world: WorldMap3D,
    shape: Shape,
    start: Sequence[float] | np.ndarray,
    goal: Sequence[float] | np.ndarray,
    start_mode: int = 0,
    goal_mode: int = 0,
    **options: object,
) -> Route3D:
    """A route for ``shape`` from ``start`` to ``goal`` through ``world`` (``options`` are
    :class:`RouteMap3D`'s).

    Raises:
        InputError: bad arguments.
        NoRoute3DError: no route.
    """
    return RouteMap3D(world, shape, **options).route(start, goal, start_mode, goal_mode)  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------------
# The local reference
# --------------------------------------------------------------------------------------------
class LocalReference3D:
    """The pose a local controller tracks along a :class:`Route3D`.

    Progress is the arc length of the route point nearest the body, searched only in
    ``[progress, progress + search_ahead]`` and never decreasing (a route passing near itself
    does not make it jump). The reference is ``lookahead`` ahead of the progress, clamped at
    the goal, with the orientation of the current mode.

    Mode switches: from ``max(s_switch - lookahead, route.switch_begin)`` on (the switch is
    within the lookahead and turning is clear from there), the reference takes the new mode's
    orientation, so the body turns before it reaches the narrow part. When the body's rotation
    is passed, the reference position (and the progress) does not go past the switch point
    until that rotation is within ``rotation_tolerance`` of the new orientation; without it, the
    switch counts as done once the progress reaches it. The body counts as having reached the
    start of a switch within ``switch_reach`` of it: a controller that keeps margins from the
    obstacles may stop short of a point the route puts at the planner's clearance, and a
    reference held there in the old orientation would hold it forever.

    Args:
        route: the route.
        lookahead: metres ahead of the progress.
        rotation_tolerance: radians.
        search_ahead: metres the progress may advance in one call (default ``max(2 lookahead, 1)``).
        switch_reach: metres (see above).
    """

    def __init__(
        self,
        route: Route3D,
        lookahead: float = 0.6,
        rotation_tolerance: float = math.radians(10.0),
        search_ahead: float | None = None,
        switch_reach: float = 0.2,
    ) -> None:
        if not isinstance(route, Route3D):
            raise InputError(f"route must be a Route3D, got {type(route).__name__}")
        self.route = route
        self.lookahead = _positive("lookahead", lookahead, allow_zero=True)
        self.rotation_tolerance = _positive("rotation_tolerance", rotation_tolerance)
        ahead = max(2.0 * self.lookahead, 1.0) if search_ahead is None else search_ahead
        self.search_ahead = _positive("search_ahead", ahead)
        self._s_sw = route.switch_arclengths
        idx = [i for i, _ in route.switches]
        self._from = [int(route.modes[i - 1]) for i in idx]
        self._to = [int(route.modes[i]) for i in idx]
        self.switch_reach = _positive("switch_reach", switch_reach, allow_zero=True)
        self._begin = [
            max(s - self.lookahead, b) - self.switch_reach for s, b in zip(self._s_sw, route.switch_begin, strict=True)
        ]
        self.reset()

    def reset(self) -> None:
        """Back to the start of the route."""
        self._progress = 0.0
        self._done = 0

    @property
    def progress(self) -> float:
        """Arc length reached, metres."""
        return self._progress

    @property
    def switches_done(self) -> int:
        """Mode switches completed."""
        return self._done

    def reference(
        self, position: Sequence[float] | np.ndarray, rotation: np.ndarray | None = None
    ) -> tuple[Pose3D, float, int]:
        """The reference for a body at ``position`` (and ``rotation``, optional).

        Args:
            position: ``(3,)`` world position of the body.
            rotation: ``(3, 3)`` its orientation; enables the hold at switch points.

        Returns:
            ``(pose, progress, mode)``: the reference pose (world frame), the progress along the
            route (m) and the reference's mode.

        Raises:
            InputError: a malformed position or rotation.
        """
        p = _finite("position", position, (3,))
        R = None if rotation is None else Pose3D(rotation=rotation).rotation
        route, n_sw = self.route, len(self._s_sw)
        cap = route.length
        if R is not None and self._done < n_sw:
            cap = float(self._s_sw[self._done])
        s = route.project(p, self._progress, min(self._progress + self.search_ahead, cap))
        self._progress = s = max(self._progress, s)
        while self._done < n_sw:
            q = self._done
            if R is None:
                passed = s >= self._s_sw[q] - 1e-12
            else:
                passed = s >= self._begin[q] and (
                    rotation_angle(R, route.rotation(self._to[q])) <= self.rotation_tolerance
                )
            if not passed:
                break
            self._done += 1
        q = self._done
        s_ref = min(s + self.lookahead, route.length)
        if q < n_sw:
            if R is not None:
                s_ref = min(s_ref, float(self._s_sw[q]))
            mode = self._to[q] if s >= self._begin[q] else self._from[q]
        else:
            mode = int(route.modes[-1])
        return Pose3D(route.position(s_ref), route.rotation(mode)), s, mode
