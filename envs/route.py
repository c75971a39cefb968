"""A conservative check that a non-circular robot can travel from a start to a goal position.

Used when a random world (a forest of trees, an indoor map) is generated, to reject worlds in
which the goal cannot be reached. The robot may rotate, so the search is over a discretized
configuration space ``(x, y, heading)``:

1. **Obstacle raster.** Cells of size ``h = resolution`` over ``world.bounds`` (index ``i`` along
   x, as :meth:`envs.world_map.WorldMap.occupancy`), padded by a border of cells. A cell is
   marked when its *closed square* meets an obstacle or the outside of the open area ``bounds``
   (exact square-circle and square-box tests). Every obstacle point therefore lies in the square
   of a marked cell, within ``h / sqrt(2)`` of that cell's centre.
2. **Configuration-space slices.** For each heading ``theta_k = 2 pi k / n`` the kernel is the set
   of cell offsets ``d`` with ``d h`` in ``R(theta_k) A (+) B(rho)``, the rotated footprint ``A``
   inflated by ``rho``. Configuration ``(c, k)`` is blocked when some marked cell ``m`` has
   ``m - c`` in the kernel (a correlation of the raster with the kernel, i.e. the dilation of
   the obstacles by the *reflected* footprint, computed exactly by FFT).
3. **Connectivity.** Free configurations are joined with 6-connectivity (x, y and heading
   neighbours, heading wrapping around) by :func:`scipy.ndimage.label` plus a merge of the labels
   that meet across the wrap. A route exists when a free heading at the start cell and a free
   heading at the goal cell share a component.

Why a found route is a real, continuous, collision-free motion (``rho`` is the padding):

* A discrete route is executed as: translate at the start heading from the start position to
  its cell centre (at most ``h / sqrt(2)``); then per step either translate by ``h`` along x or y
  at a grid heading, or rotate in place by ``2 pi / n`` at a cell centre; finally translate from
  the goal cell centre to the goal position.
* Every pose ``(p, theta)`` on that motion is close to a *free* configuration ``(c, k)``: either
  ``|p - centre(c)| <= h / sqrt(2)`` with ``theta = theta_k`` (translations: at most ``h / 2``
  from one of the two cell centres; start and goal legs: at most half a cell diagonal), or
  ``p = centre(c)`` with ``|theta - theta_k| <= pi / n`` (rotations: the nearer of the two
  headings). A footprint point ``a`` (``|a| <= r = robot.radius``) then moves by at most
  ``e_m = max(h / sqrt(2), r pi / n)`` against the placement at ``(c, k)``: a chord is shorter
  than its arc ``|a| |theta - theta_k|``.
* ``(c, k)`` free means every marked centre is farther than ``rho`` from the placed footprint;
  every obstacle point ``o`` is within ``h / sqrt(2)`` of a marked centre. So
  ``dist(o, footprint(p, theta)) > rho - h / sqrt(2) - e_m``, and with
  ``rho = clearance + h / sqrt(2) + max(h / sqrt(2), r pi / n)`` the robot keeps more than
  ``clearance`` from every obstacle and stays inside ``bounds`` along the whole motion.

Translations and rotations are separate moves, so their errors are not added: this padding is
smaller than ``h / sqrt(2) + h / 2 + r pi / n`` and equally rigorous. The check is one-sided by
design: "no route" may be a false negative in tight passages (the robot loses up to about
``2 h / sqrt(2) + r pi / n`` of clearance on each side); refine ``resolution`` and
``n_headings`` there.

Curved footprints (:class:`~sos_safety.Ellipse`, :class:`~sos_safety.SemialgebraicSet`) are
tested through ``robot.contains`` and the distance to ``robot.boundary(1024)``; the kernel is
inflated by the longest chord of that polyline, which bounds its deviation from a boundary with
bounded curvature (the sagitta of a chord is below its length). Polygons are exact.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.fft
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components

from sos_safety import InputError, Polygon, Shape

from .world_map import WorldMap

logger = logging.getLogger(__name__)

__all__ = ["ConfigurationSpace", "RouteResult", "configuration_space", "find_route"]

#: Largest configuration grid accepted (the int32 labels take 4 bytes a cell).
MAX_CONFIGURATIONS = 100_000_000

#: Boundary samples of a curved footprint.
_BOUNDARY_SAMPLES = 1024

#: Relative tolerance for grid sizes: 8 / 0.05 must give 160 cells, not 161.
_GRID_TOL = 1e-9

#: Kernel elements per distance block (bounds the point-segment temporary to a few MB).
_BLOCK = 1 << 21


@dataclass(frozen=True, eq=False)
class ConfigurationSpace:
    """A discretized configuration space ``(x, y, heading)``.

    Attributes:
        free: ``(nx, ny, n_headings)`` bool; ``free[i, j, k]`` is the robot at the centre of cell
            ``(i, j)`` with heading ``headings[k]``, with the conservative guarantee of the
            module docstring.
        origin: ``(x_min, y_min)`` of the grid; cell ``(i, j)`` has centre
            ``origin + ((i + 0.5) h, (j + 0.5) h)``.
        resolution: cell size ``h``, metres.
        headings: ``(n_headings,)`` headings ``2 pi k / n``, radians.
        padding: ``rho``, the inflation of the footprint kernel (includes ``clearance``), metres.
        clearance: requested clearance, metres.
    """

    free: np.ndarray
    origin: np.ndarray
    resolution: float
    headings: np.ndarray
    padding: float
    clearance: float

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.free.shape  # type: ignore[return-value]

    def cell_of(self, point: Sequence[float] | np.ndarray) -> tuple[int, int]:
        """Index ``(i, j)`` of the cell whose closed square holds ``point`` (clipped to the grid)."""
        p = np.asarray(point, dtype=float).reshape(2)
        ij = np.floor((p - self.origin) / self.resolution).astype(int)
        nx, ny, _ = self.free.shape
        return int(np.clip(ij[0], 0, nx - 1)), int(np.clip(ij[1], 0, ny - 1))

    def centres(self, i: np.ndarray | int, j: np.ndarray | int) -> np.ndarray:
        """World ``(..., 2)`` centres of cells ``(i, j)`` (broadcast)."""
        i, j = np.broadcast_arrays(np.asarray(i), np.asarray(j))
        return self.origin + (np.stack([i, j], axis=-1) + 0.5) * self.resolution


@dataclass(frozen=True, eq=False)
class RouteResult:
    """Outcome of :func:`find_route`.

    Attributes:
        exists: a continuous collision-free motion from start to goal is guaranteed (conservative:
            ``False`` may be a false negative in passages tighter than the padding).
        start_headings: headings (radians, ``[0, 2 pi)``) at which the robot can stand at the
            start position; the robot may pick any of them that leads to the goal.
        goal_headings: the same at the goal position.
        cells_free_fraction: share of free configuration cells (diagnostic).
        padding: footprint inflation ``rho`` used, metres (includes ``clearance``).
        path: ``(N, 3)`` waypoints ``(x, y, heading)`` from start to goal (heading unwrapped, so
            consecutive values differ by at most one step), or ``None`` when not asked for or
            no route exists. Consecutive waypoints differ either in position only or in heading
            only, and moving linearly between them is collision-free.
        time: wall time of the check, seconds.
    """

    exists: bool
    start_headings: np.ndarray
    goal_headings: np.ndarray
    cells_free_fraction: float
    padding: float
    path: np.ndarray | None = None
    time: float = 0.0


# --------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------
def _check_params(world: WorldMap, robot: Shape, resolution: float, n_headings: int, clearance: float) -> None:
    if not isinstance(world, WorldMap):
        raise InputError(f"world must be a WorldMap, got {type(world).__name__}")
    if not isinstance(robot, Shape):
        raise InputError(f"robot must be a sos_safety Shape, got {type(robot).__name__}")
    if isinstance(resolution, bool) or not isinstance(resolution, int | float | np.number):
        raise InputError(f"resolution must be a real number, got {resolution!r}")
    if not (math.isfinite(resolution) and resolution > 0):
        raise InputError(f"resolution must be positive and finite, got {resolution}")
    if isinstance(n_headings, bool) or not isinstance(n_headings, int | np.integer):
        raise InputError(f"n_headings must be an integer, got {n_headings!r}")
    if n_headings < 4:
        raise InputError(f"n_headings must be at least 4, got {n_headings}")
    if isinstance(clearance, bool) or not isinstance(clearance, int | float | np.number):
        raise InputError(f"clearance must be a real number, got {clearance!r}")
    if not (math.isfinite(clearance) and clearance >= 0):
        raise InputError(f"clearance must be non-negative and finite, got {clearance}")


def _check_point(world: WorldMap, point: Sequence[float] | np.ndarray, what: str) -> np.ndarray:
    try:
        p = np.asarray(point, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what} must be two numbers (x, y), got {point!r}") from exc
    if p.shape != (2,):
        raise InputError(f"{what} must be two numbers (x, y), got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InputError(f"{what} must be finite, got {p.tolist()}")
    x0, x1, y0, y1 = world.bounds
    if not (x0 <= p[0] <= x1 and y0 <= p[1] <= y1):
        raise InputError(f"{what} {p.tolist()} lies outside the world bounds {world.bounds}")
    return p


# --------------------------------------------------------------------------------------------
# Raster and kernels
# --------------------------------------------------------------------------------------------
def _grid_size(world: WorldMap, h: float) -> tuple[int, int]:
    x0, x1, y0, y1 = world.bounds
    nx = max(1, math.ceil((x1 - x0) / h - _GRID_TOL))
    ny = max(1, math.ceil((y1 - y0) / h - _GRID_TOL))
    return nx, ny


def _rasterize(world: WorldMap, h: float, nx: int, ny: int, pad: int) -> np.ndarray:
    """``(nx + 2 pad, ny + 2 pad)`` bool: cells whose closed square meets an obstacle or the
    outside of the open area. Padded cell ``(a, b)`` is grid cell ``(a - pad, b - pad)``."""
    x0, x1, y0, y1 = world.bounds
    Nx, Ny = nx + 2 * pad, ny + 2 * pad
    half = 0.5 * h
    cx = x0 + (np.arange(Nx) - pad + 0.5) * h
    cy = y0 + (np.arange(Ny) - pad + 0.5) * h
    # Outside of the area: a square whose interior crosses the bounds. The tolerance matches the
    # grid-size rounding, so a grid that fits the area exactly does not lose its border cells.
    tol = _GRID_TOL * max(1.0, abs(x0), abs(x1), abs(y0), abs(y1))
    out_x = (cx - half < x0 - tol) | (cx + half > x1 + tol)
    out_y = (cy - half < y0 - tol) | (cy + half > y1 + tol)
    grid = out_x[:, None] | out_y[None, :]

    if len(world.circles):
        C = world.circles
        # One fixed-size window per circle, all circles at once; clipped indices only repeat
        # cells, and setting a cell twice is harmless.
        w = int(math.ceil(2.0 * C[:, 2].max() / h)) + 3
        ia = np.floor((C[:, 0] - C[:, 2] - x0) / h).astype(np.int64) + pad - 1
        ja = np.floor((C[:, 1] - C[:, 2] - y0) / h).astype(np.int64) + pad - 1
        steps = np.arange(w)
        ii = np.clip(ia[:, None] + steps, 0, Nx - 1)  # (n, w)
        jj = np.clip(ja[:, None] + steps, 0, Ny - 1)
        # Distance from the circle centre to the square, per axis (0 when inside the slab).
        dx = np.maximum(np.abs(cx[ii] - C[:, 0:1]) - half, 0.0)
        dy = np.maximum(np.abs(cy[jj] - C[:, 1:2]) - half, 0.0)
        hit = dx[:, :, None] ** 2 + dy[:, None, :] ** 2 <= (C[:, 2] ** 2)[:, None, None]
        n_idx, a_idx, b_idx = np.nonzero(hit)
        grid[ii[n_idx, a_idx], jj[n_idx, b_idx]] = True

    if len(world.boxes):
        corners = world.box_corners()
        for (bx, by, ax, ay, yaw), cor in zip(world.boxes, corners, strict=True):
            lo = np.floor((cor.min(axis=0) - (x0, y0)) / h).astype(int) + pad - 1
            hi = np.floor((cor.max(axis=0) - (x0, y0)) / h).astype(int) + pad + 2
            a0, b0 = max(lo[0], 0), max(lo[1], 0)
            a1, b1 = min(hi[0], Nx), min(hi[1], Ny)
            if a0 >= a1 or b0 >= b1:
                continue
            rx = (cx[a0:a1] - bx)[:, None]
            ry = (cy[b0:b1] - by)[None, :]
            c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
            cu, su = math.cos(yaw), math.sin(yaw)
            # Separating-axis test of two rectangles: the grid axes and the box axes.
            hit = (np.abs(rx) <= half + ax * c + ay * s) & (np.abs(ry) <= half + ax * s + ay * c)
            hit &= np.abs(rx * cu + ry * su) <= ax + half * (c + s)
            hit &= np.abs(-rx * su + ry * cu) <= ay + half * (c + s)
            grid[a0:a1, b0:b1] |= hit
    return grid


def _boundary_polyline(robot: Shape) -> tuple[np.ndarray, float]:
    """Closed boundary polyline of the footprint and the allowance for its sampling error."""
    if isinstance(robot, Polygon):
        return robot.vertices, 0.0
    pts = np.asarray(robot.boundary(_BOUNDARY_SAMPLES), dtype=float)
    chords = np.linalg.norm(np.roll(pts, -1, axis=0) - pts, axis=1)
    return pts, float(chords.max())


def _distance_to_polyline(q: np.ndarray, verts: np.ndarray) -> np.ndarray:
    """Euclidean distance from points ``(N, 2)`` to the closed polyline ``verts`` (blocked)."""
    a = verts
    ab = np.roll(verts, -1, axis=0) - a
    ab2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    out = np.empty(len(q))
    step = max(1, _BLOCK // len(a))
    for k in range(0, len(q), step):
        rel = q[k : k + step, None, :] - a[None, :, :]  # (b, S, 2)
        t = np.clip(np.einsum("bsj,sj->bs", rel, ab) / ab2, 0.0, 1.0)
        diff = rel - t[..., None] * ab
        out[k : k + step] = np.sqrt(np.einsum("bsj,bsj->bs", diff, diff).min(axis=1))
    return out


def _kernels(robot: Shape, h: float, headings: np.ndarray, rho: float) -> tuple[np.ndarray, int]:
    """``(n, 2P+1, 2P+1)`` bool: ``K[k, P + u, P + v]`` iff ``(u, v) h`` lies in
    ``R(theta_k) A (+) B(rho)`` (a superset of it for curved shapes), and ``P``."""
    verts, sampling = _boundary_polyline(robot)
    reach = robot.radius + rho + sampling
    P = int(math.ceil(reach / h)) + 1
    u = np.arange(-P, P + 1) * h
    D = np.stack(np.meshgrid(u, u, indexing="ij"), axis=-1).reshape(-1, 2)  # offsets, world frame
    near = np.linalg.norm(D, axis=1) <= reach  # farther offsets cannot reach the inflated shape
    Dn = D[near]
    c, s = np.cos(headings), np.sin(headings)
    # Body-frame coordinates R(theta)^T d of every offset, for every heading: (n, M, 2).
    Q = np.stack([c[:, None] * Dn[:, 0] + s[:, None] * Dn[:, 1], -s[:, None] * Dn[:, 0] + c[:, None] * Dn[:, 1]], -1)
    Q = Q.reshape(-1, 2)
    inside = robot.contains(Q)
    hit = inside.copy()
    if rho + sampling > 0:
        todo = ~inside
        hit[todo] = _distance_to_polyline(Q[todo], verts) <= rho + sampling + 1e-12
    K = np.zeros((len(headings), D.shape[0]), dtype=bool)
    K[:, near] = hit.reshape(len(headings), -1)
    return K.reshape(len(headings), 2 * P + 1, 2 * P + 1), P


def conservative_padding(robot: Shape, resolution: float, n_headings: int, clearance: float = 0.0) -> float:
    """``rho = clearance + h / sqrt(2) + max(h / sqrt(2), r pi / n)`` (see the module docstring).

    Args:
        robot: footprint; ``r = robot.radius``.
        resolution: cell size ``h``, metres.
        n_headings: number of headings ``n``.
        clearance: extra distance to keep from obstacles, metres.

    Returns:
        The footprint inflation in metres.
    """
    half_diag = resolution / math.sqrt(2.0)
    return clearance + half_diag + max(half_diag, robot.radius * math.pi / n_headings)


# --------------------------------------------------------------------------------------------
# Configuration space
# --------------------------------------------------------------------------------------------
def configuration_space(
    world: WorldMap, robot: Shape, *, resolution: float = 0.05, n_headings: int = 16, clearance: float = 0.0
) -> ConfigurationSpace:
    """Free configurations ``(cell, heading)`` of ``robot`` in ``world``, conservatively.

    Args:
        world: obstacles and area; the robot must stay inside ``world.bounds``.
        robot: the footprint; its body origin is the reference point placed on cell centres.
        resolution: cell size, metres.
        n_headings: headings ``2 pi k / n_headings``; at least 4.
        clearance: distance to keep from obstacles (and the area's edge), metres.

    Returns:
        The :class:`ConfigurationSpace`; see the module docstring for the guarantee.

    Raises:
        InputError: (a ``ValueError``) for a bad world, shape or parameter, or a grid with more
            than :data:`MAX_CONFIGURATIONS` cells.
    """
    _check_params(world, robot, resolution, n_headings, clearance)
    h, n = float(resolution), int(n_headings)
    nx, ny = _grid_size(world, h)
    if nx * ny * n > MAX_CONFIGURATIONS:
        raise InputError(
            f"configuration grid {nx} x {ny} x {n} exceeds {MAX_CONFIGURATIONS} cells: coarsen resolution or n_headings"
        )
    t0 = time.perf_counter()
    headings = 2.0 * math.pi * np.arange(n) / n
    rho = conservative_padding(robot, h, n, float(clearance))
    kernels, P = _kernels(robot, h, headings, rho)
    raster = _rasterize(world, h, nx, ny, P)
    t1 = time.perf_counter()

    # Correlation by FFT: blocked(c) = sum_d raster(c + d) K(d) > 0. Counts are small integers, so
    # thresholding at 1/2 is exact despite rounding. Convolving with the flipped kernel gives the
    # correlation; the "valid" part [2P, 2P + n) is exactly the unpadded grid.
    Nx, Ny = raster.shape
    fshape = (scipy.fft.next_fast_len(Nx + 2 * P, real=True), scipy.fft.next_fast_len(Ny + 2 * P, real=True))
    F = scipy.fft.rfft2(raster.astype(np.float64), fshape, workers=-1)
    free = np.empty((nx, ny, n), dtype=bool)
    done: list[tuple[np.ndarray, int]] = []
    for k in range(n):
        # Centrally symmetric footprints give equal kernels at k and k + n/2: reuse the slice.
        same = next((j for K, j in done if np.array_equal(K, kernels[k])), None)
        if same is not None:
            free[:, :, k] = free[:, :, same]
            continue
        G = scipy.fft.rfft2(kernels[k, ::-1, ::-1].astype(np.float64), fshape, workers=-1)
        conv = scipy.fft.irfft2(F * G, fshape, workers=-1)
        free[:, :, k] = conv[2 * P : 2 * P + nx, 2 * P : 2 * P + ny] < 0.5
        done.append((kernels[k], k))
    logger.debug(
        "configuration space %dx%dx%d: kernels+raster %.3fs, slices %.3fs (%d distinct), rho %.4f m",
        nx, ny, n, t1 - t0, time.perf_counter() - t1, len(done), rho,
    )  # fmt: skip
    x0, _, y0, _ = world.bounds
    return ConfigurationSpace(
        free=free,
        origin=np.array([x0, y0]),
        resolution=h,
        headings=headings,
        padding=rho,
        clearance=float(clearance),
    )


def _components(free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """6-connected components of ``free`` with the heading axis (last) wrapping around.

    Returns:
        ``(labels, merged)``: ``labels`` from :func:`scipy.ndimage.label` (0 for blocked cells)
        and ``merged[label]``, the component of each label after joining across the wrap.
    """
    labels, count = ndimage.label(free, structure=ndimage.generate_binary_structure(3, 1))
    last, first = labels[:, :, -1].ravel(), labels[:, :, 0].ravel()
    both = (last > 0) & (first > 0)
    # Union-find over the label pairs that touch across the wrap, done as graph components.
    # Repeated pairs only add up in the sparse matrix, which leaves the components unchanged.
    a, b = last[both], first[both]
    graph = coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(count + 1, count + 1))
    _, merged = connected_components(graph, directed=False)
    return labels, merged


def _route_path(
    cs: ConfigurationSpace,
    in_comp: np.ndarray,
    start_cell: tuple[int, int],
    start_k: int,
    goal_cell: tuple[int, int],
    goal_ks: np.ndarray,
    start: np.ndarray,
    goal: np.ndarray,
) -> np.ndarray:
    """Breadth-first path inside one component (scipy's C implementation, not a Python loop)."""
    shape = in_comp.shape
    idx = np.arange(in_comp.size, dtype=np.int64).reshape(shape)
    src, dst = [], []
    for axis in range(3):
        if axis == 2:
            nxt = np.roll(in_comp, -1, axis=2)  # heading wraps around
            mask = in_comp & nxt
            src.append(idx[mask])
            dst.append(np.roll(idx, -1, axis=2)[mask])
        else:
            lo = [slice(None)] * 3
            hi = [slice(None)] * 3
            lo[axis], hi[axis] = slice(None, -1), slice(1, None)
            mask = in_comp[tuple(lo)] & in_comp[tuple(hi)]
            src.append(idx[tuple(lo)][mask])
            dst.append(idx[tuple(hi)][mask])
    s, d = np.concatenate(src), np.concatenate(dst)
    graph = coo_matrix((np.ones(len(s), dtype=np.int8), (s, d)), shape=(in_comp.size, in_comp.size)).tocsr()
    source = int(np.ravel_multi_index((*start_cell, start_k), shape))
    _, pred = breadth_first_order(graph, source, directed=False, return_predecessors=True)

    best: list[int] | None = None
    for k in goal_ks:
        node = int(np.ravel_multi_index((*goal_cell, int(k)), shape))
        chain = [node]
        while chain[-1] != source:
            chain.append(int(pred[chain[-1]]))
        if best is None or len(chain) < len(best):
            best = chain
    assert best is not None
    ijk = np.array(np.unravel_index(np.array(best[::-1]), shape)).T  # (N, 3), start to goal
    # Keep only the cells where the move changes: linear motion along a run of equal steps
    # passes exactly through the dropped cells.
    step = np.diff(ijk, axis=0)
    turn = np.any(step[1:] != step[:-1], axis=1)
    keep = np.concatenate([[True], turn, [True]]) if len(ijk) > 1 else np.array([True])
    ijk = ijk[keep]
    xy = cs.centres(ijk[:, 0], ijk[:, 1])
    yaw = np.unwrap(cs.headings[ijk[:, 2]], period=2.0 * math.pi)
    path = np.column_stack([xy, yaw])
    return np.vstack([[start[0], start[1], yaw[0]], path, [goal[0], goal[1], yaw[-1]]])


def find_route(
    world: WorldMap,
    robot: Shape,
    start: Sequence[float] | np.ndarray,
    goal: Sequence[float] | np.ndarray,
    *,
    resolution: float = 0.05,
    n_headings: int = 16,
    clearance: float = 0.0,
    compute_path: bool = False,
) -> RouteResult:
    """Conservatively decide whether ``robot`` can move from ``start`` to ``goal`` in ``world``.

    The robot may translate and rotate; it must keep more than ``clearance`` from every obstacle
    and stay inside ``world.bounds``. ``exists=True`` guarantees a continuous collision-free
    motion (argument in the module docstring); ``exists=False`` means none was found at this
    resolution (in passages within about ``2 h / sqrt(2) + r pi / n`` of the robot's size it can
    be a false negative).

    Args:
        world: obstacles and area.
        robot: footprint (any :class:`~sos_safety.Shape`); its body origin is placed on
            ``start`` and ``goal``.
        start: ``(x, y)`` inside ``world.bounds``.
        goal: ``(x, y)`` inside ``world.bounds``.
        resolution: cell size ``h``, metres.
        n_headings: number of headings searched, at least 4.
        clearance: distance to keep from obstacles, metres.
        compute_path: also return waypoints of one route (a breadth-first search on the
            component's graph with :mod:`scipy.sparse.csgraph`; costs a few tenths of a second on
            a world-sized grid, so it is off by default).

    Returns:
        A :class:`RouteResult`.

    Raises:
        InputError: (a ``ValueError``) for a non-positive or non-finite resolution,
            ``n_headings < 4``, negative clearance, a start or goal that is not finite or lies
            outside the bounds, or a grid that is too large.
    """
    t0 = time.perf_counter()
    _check_params(world, robot, resolution, n_headings, clearance)
    s = _check_point(world, start, "start")
    g = _check_point(world, goal, "goal")
    cs = configuration_space(world, robot, resolution=resolution, n_headings=n_headings, clearance=clearance)
    labels, merged = _components(cs.free)
    sc, gc = cs.cell_of(s), cs.cell_of(g)
    s_lab, g_lab = labels[sc[0], sc[1], :], labels[gc[0], gc[1], :]
    s_comp = np.where(s_lab > 0, merged[s_lab], -1)
    g_comp = np.where(g_lab > 0, merged[g_lab], -2)
    common = np.intersect1d(s_comp[s_lab > 0], g_comp[g_lab > 0])
    exists = bool(common.size)

    path = None
    if exists and compute_path:
        comp = common[0]
        in_comp = (labels > 0) & (merged[labels] == comp)
        start_k = int(np.flatnonzero(s_comp == comp)[0])
        goal_ks = np.flatnonzero(g_comp == comp)
        path = _route_path(cs, in_comp, sc, start_k, gc, goal_ks, s, g)

    elapsed = time.perf_counter() - t0
    result = RouteResult(
        exists=exists,
        start_headings=cs.headings[s_lab > 0].copy(),
        goal_headings=cs.headings[g_lab > 0].copy(),
        cells_free_fraction=float(np.count_nonzero(cs.free)) / cs.free.size,
        padding=cs.padding,
        path=path,
        time=elapsed,
    )
    logger.debug(
        "find_route %s -> %s: exists=%s, free %.3f, %.3fs", s.tolist(), g.tolist(), exists,
        result.cells_free_fraction, elapsed,
    )  # fmt: skip
    return result
