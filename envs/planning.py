"""Local path planning on a 2-D occupancy grid for a point robot.

The robot is treated as a point: obstacles are inflated by its inscribed radius when the grid is
built (:meth:`OccupancyGrid.from_points`). Planning is Jump Point Search (Harabor & Grastien, 2011)
on the 8-connected grid **without corner cutting**, followed by line-of-sight shortcutting.

Conventions:

* ``occupied[i, j]``: ``i`` indexes x, ``j`` indexes y; cell ``(i, j)`` spans
  ``origin + [i, i + 1) * resolution`` by ``origin + [j, j + 1) * resolution`` and its centre is
  ``origin + ((i + 0.5) * resolution, (j + 0.5) * resolution)``.
* A diagonal move ``(i, j) -> (i + di, j + dj)`` needs ``(i + di, j)`` and ``(i, j + dj)`` free, so
  grid paths never squeeze between two diagonally touching obstacles. :meth:`OccupancyGrid.segment_free`
  is conservative in the same way (a segment touching a cell's corner touches that cell), which makes
  every grid path drawn through cell centres pass the line-of-sight test.
* Costs are 1 for a straight move and sqrt(2) for a diagonal one, in cells; multiply by
  ``resolution`` for metres.
"""

from __future__ import annotations

import heapq
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

logger = logging.getLogger(__name__)

_SQRT2 = math.sqrt(2.0)
# Slack (in cells) used by segment_free so that a point on a grid line touches both neighbouring
# cells despite rounding; far above float error for any practical grid size, far below a cell.
_LINE_EPS = 1e-7
# Cap on the (points x stencil) work array of from_points, to bound memory for huge inputs.
_CHUNK_ELEMENTS = 1 << 20

Cell = tuple[int, int]


def _points(name: str, value, allow_single: bool = True) -> np.ndarray:
    """Returns ``value`` as a finite float array of shape ``(N, 2)`` (or ``(2,)`` when allowed)."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 1 and allow_single:
        if arr.shape != (2,):
            raise ValueError(f"{name} must have shape (2,) or (N, 2), got {arr.shape}")
    elif arr.size == 0 and arr.ndim <= 2:
        arr = arr.reshape(0, 2)
    elif arr.ndim != 2 or arr.shape[1] != 2:
        expected = "(2,) or (N, 2)" if allow_single else "(N, 2)"
        raise ValueError(f"{name} must have shape {expected}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def _point(name: str, value) -> np.ndarray:
    """Returns ``value`` as a finite float array of shape ``(2,)``."""
    arr = np.asarray(value, dtype=float)
    if arr.shape != (2,):
        raise ValueError(f"{name} must have shape (2,), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def _scalar(name: str, value, positive: bool = True) -> float:
    """Returns ``value`` as a finite float that is positive (or non-negative)."""
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a number, got {value!r}") from exc
    if not math.isfinite(x) or (x <= 0.0 if positive else x < 0.0):
        raise ValueError(f"{name} must be finite and {'positive' if positive else 'non-negative'}, got {x}")
    return x


def _cells(name: str, value) -> np.ndarray:
    """Returns ``value`` as an int64 array of shape ``(N, 2)`` (or ``(2,)`` for one cell)."""
    arr = np.asarray(value)
    if arr.size == 0 and arr.ndim <= 2:
        return np.zeros((0, 2), dtype=np.int64)
    if arr.shape != (2,) and (arr.ndim != 2 or arr.shape[1] != 2):
        raise ValueError(f"{name} must have shape (2,) or (N, 2), got {arr.shape}")
    if arr.dtype.kind == "f":
        if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
            raise ValueError(f"{name} must hold integer cell indices")
    elif arr.dtype.kind not in "iu":
        raise ValueError(f"{name} must hold integer cell indices, got dtype {arr.dtype}")
    return arr.astype(np.int64)


def _cell(name: str, value) -> Cell:
    """Returns ``value`` as an ``(i, j)`` tuple of Python ints."""
    arr = _cells(name, value)
    if arr.shape != (2,):
        raise ValueError(f"{name} must be a single (i, j) cell, got shape {arr.shape}")
    return int(arr[0]), int(arr[1])


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """A boolean occupancy grid in the world frame.

    Attributes:
        occupied: ``(nx, ny)`` bool array, ``True`` where the (inflated) obstacles are.
        origin: ``(2,)`` world coordinates of the lower-left corner of cell ``(0, 0)``.
        resolution: cell side in metres.
    """

    occupied: np.ndarray
    origin: np.ndarray
    resolution: float

    def __post_init__(self) -> None:
        occ = np.asarray(self.occupied)
        if occ.dtype != bool:
            if occ.dtype.kind not in "iu":
                raise ValueError(f"occupied must be a bool (or integer 0/1) array, got dtype {occ.dtype}")
            occ = occ != 0
        if occ.ndim != 2 or occ.shape[0] == 0 or occ.shape[1] == 0:
            raise ValueError(f"occupied must be a non-empty 2-D array, got shape {occ.shape}")
        object.__setattr__(self, "occupied", np.ascontiguousarray(occ))
        object.__setattr__(self, "origin", _point("origin", self.origin).copy())
        object.__setattr__(self, "resolution", _scalar("resolution", self.resolution))

    @property
    def shape(self) -> tuple[int, int]:
        """``(nx, ny)``, the number of cells along x and y."""
        return self.occupied.shape

    @classmethod
    def from_points(
        cls,
        points,
        center,
        half_size: float,
        resolution: float,
        inflation: float,
    ) -> OccupancyGrid:
        """Builds a square grid around ``center`` from obstacle points (e.g. a lidar scan).

        A cell is occupied when its centre lies within ``inflation`` metres of a point (exactly, up to
        floating point: every candidate cell centre is tested against every point, no distance
        transform approximation), and the cell containing a point is always occupied, so
        ``inflation=0`` still marks the points themselves. Points outside the grid mark nothing of
        their own but still inflate the in-grid cells within ``inflation`` of them, so an obstacle
        just past the border is not forgotten; points farther out are ignored.

        Args:
            points: ``(N, 2)`` obstacle points in world coordinates (``N`` may be 0).
            center: ``(2,)`` world centre of the grid.
            half_size: half the side of the square grid, metres. The side is rounded up to a whole
                number of cells and the grid stays centred on ``center``.
            resolution: cell side, metres.
            inflation: obstacle inflation radius (the robot's inscribed radius), metres, ``>= 0``.

        Returns:
            The occupancy grid.
        """
        pts = _points("points", points, allow_single=False)
        c = _point("center", center)
        half = _scalar("half_size", half_size)
        res = _scalar("resolution", resolution)
        infl = _scalar("inflation", inflation, positive=False)
        # Tiny slack so that e.g. 10.0 / 0.1 = 100.00000000000001 gives 100 cells, not 101.
        n = max(1, math.ceil(2.0 * half / res - 1e-9))
        origin = c - 0.5 * n * res
        occupied = np.zeros((n, n), dtype=bool)
        if len(pts) == 0:
            return cls(occupied, origin, res)

        r = infl / res  # inflation in cells
        u = (pts - origin) / res  # positions in cell units
        # Drop points whose inflation disk cannot reach the grid.
        near = np.all((u >= -r - 0.5) & (u <= n + r + 0.5), axis=1)
        u = u[near]
        base = np.floor(u).astype(np.int64)

        # The point's own cell (a point exactly on the far border belongs to the last cell).
        inside = np.all((u >= 0.0) & (u <= n), axis=1)
        own = np.minimum(base[inside], n - 1)
        occupied[own[:, 0], own[:, 1]] = True

        # Stencil of offsets whose centre can be within r of some point of the base cell: a point in
        # cell c lies within half a cell of its centre along each axis, so offset o has centre at
        # least max(|o| - 0.5, 0) away per axis.
        k = math.ceil(r + 0.5)
        o = np.arange(-k, k + 1)
        oi, oj = np.meshgrid(o, o, indexing="ij")
        gap = np.maximum(np.abs(oi) - 0.5, 0.0) ** 2 + np.maximum(np.abs(oj) - 0.5, 0.0) ** 2
        keep = gap <= r * r
        offsets = np.stack([oi[keep], oj[keep]], axis=1)  # (S, 2)
        if r > 0.0:
            chunk = max(1, _CHUNK_ELEMENTS // len(offsets))
            for s in range(0, len(u), chunk):
                cells = base[s : s + chunk, None, :] + offsets[None, :, :]  # (P, S, 2)
                d = cells + 0.5 - u[s : s + chunk, None, :]
                hit = np.einsum("psk,psk->ps", d, d) <= r * r
                hit &= np.all((cells >= 0) & (cells < n), axis=2)
                occupied[cells[hit, 0], cells[hit, 1]] = True
        return cls(occupied, origin, res)

    def world_to_cell(self, points) -> np.ndarray:
        """Returns the integer cells containing world points, ``(N, 2)`` (or ``(2,)`` for one point)."""
        p = _points("points", points)
        return np.floor((p - self.origin) / self.resolution).astype(np.int64)

    def cell_to_world(self, cells) -> np.ndarray:
        """Returns the world centres of cells, ``(N, 2)`` (or ``(2,)`` for one cell)."""
        c = _cells("cells", cells)
        return self.origin + (c + 0.5) * self.resolution

    def in_bounds(self, cells) -> np.ndarray:
        """Returns whether each cell index lies inside the grid (bool array, or bool for one cell)."""
        c = _cells("cells", cells)
        nx, ny = self.shape
        ok = (c[..., 0] >= 0) & (c[..., 0] < nx) & (c[..., 1] >= 0) & (c[..., 1] < ny)
        return ok

    def is_free(self, cells) -> np.ndarray:
        """Returns whether each cell is in bounds and unoccupied (bool array, or bool for one cell)."""
        c = _cells("cells", cells)
        ok = self.in_bounds(c)
        nx, ny = self.shape
        # Clip so out-of-bounds rows index something valid; the in-bounds mask discards them.
        return ok & ~self.occupied[np.clip(c[..., 0], 0, nx - 1), np.clip(c[..., 1], 0, ny - 1)]

    def _touched_free(self, u: np.ndarray, v: np.ndarray) -> bool:
        """Whether every cell whose closed square meets segment ``u``-``v`` (cell units) is free.

        Exact supercover: the segment is split at every grid-line crossing; each piece lies in one
        cell, and that cell is found by probing the piece's endpoints on both sides of any grid line
        they lie on (which also catches edge and corner contacts), so no interior samples are needed.
        """
        d = v - u
        ts = [np.array([0.0, 1.0])]
        for axis in (0, 1):
            if d[axis] != 0.0:
                lo, hi = (u[axis], v[axis]) if d[axis] > 0.0 else (v[axis], u[axis])
                lines = np.arange(math.ceil(lo), math.floor(hi) + 1, dtype=float)
                ts.append((lines - u[axis]) / d[axis])
        # Order is irrelevant and corner crossings appear twice: both only repeat harmless probes.
        t = np.clip(np.concatenate(ts), 0.0, 1.0)
        p = u + t[:, None] * d
        lo = np.floor(p - _LINE_EPS).astype(np.int64)
        hi = np.floor(p + _LINE_EPS).astype(np.int64)
        nx, ny = self.shape
        if lo[:, 0].min() < 0 or lo[:, 1].min() < 0 or hi[:, 0].max() >= nx or hi[:, 1].max() >= ny:
            return False
        occ = self.occupied
        return not (
            occ[lo[:, 0], lo[:, 1]].any()
            or occ[lo[:, 0], hi[:, 1]].any()
            or occ[hi[:, 0], lo[:, 1]].any()
            or occ[hi[:, 0], hi[:, 1]].any()
        )

    def segment_free(self, a, b) -> bool:
        """Whether the straight segment from world point ``a`` to ``b`` touches no occupied cell.

        Conservative supercover: a cell counts as touched when the segment meets its closed square,
        including grazing an edge or a corner (consistent with the no-corner-cutting grid moves).
        Leaving the grid counts as blocked.
        """
        pa = _point("a", a)
        pb = _point("b", b)
        return self._touched_free((pa - self.origin) / self.resolution, (pb - self.origin) / self.resolution)

    def path_free(self, path) -> bool:
        """Whether every segment of the polyline ``path`` (``(K, 2)`` world points, ``K >= 1``) is free."""
        p = _points("path", path, allow_single=False)
        if len(p) == 0:
            raise ValueError("path must contain at least one point")
        u = (p - self.origin) / self.resolution
        if len(u) == 1:
            return self._touched_free(u[0], u[0])
        return all(self._touched_free(u[k], u[k + 1]) for k in range(len(u) - 1))


def _padded_free(occupied: np.ndarray) -> bytes:
    """Free mask with a one-cell blocked border, flattened, so the search needs no bounds checks."""
    pad = np.zeros((occupied.shape[0] + 2, occupied.shape[1] + 2), dtype=np.uint8)
    pad[1:-1, 1:-1] = ~occupied
    return pad.tobytes()


def jps(grid: OccupancyGrid, start_cell: Sequence[int], goal_cell: Sequence[int]) -> list[Cell] | None:
    """Jump Point Search on the 8-connected grid without corner cutting.

    Pruning rules for this variant (a diagonal move needs both orthogonal neighbours free):

    * a diagonal move has no forced neighbours (the orthogonal cells it required are reachable
      more cheaply from the parent); its natural neighbours are the two straight moves and the
      diagonal, and a diagonal node becomes a jump point when either straight scan finds one;
    * a straight move along ``d`` has a forced neighbour on side ``s`` when the cell beside it is
      free but the cell beside the parent is blocked; then the side cell and the forward diagonal
      towards it are expanded.

    A* with the octile heuristic over jump points gives optimal 8-connected path lengths.

    Args:
        grid: occupancy grid.
        start_cell: ``(i, j)`` start cell.
        goal_cell: ``(i, j)`` goal cell.

    Returns:
        Jump points from start to goal inclusive (join them with :func:`expand_path`), or ``None``
        when the goal is unreachable or the start or goal is occupied or out of bounds.
    """
    si, sj = _cell("start_cell", start_cell)
    gi, gj = _cell("goal_cell", goal_cell)
    if not grid.is_free((si, sj)):
        logger.debug("jps: start cell %s is occupied or out of bounds", (si, sj))
        return None
    if not grid.is_free((gi, gj)):
        logger.debug("jps: goal cell %s is occupied or out of bounds", (gi, gj))
        return None
    if (si, sj) == (gi, gj):
        return [(si, sj)]

    W = grid.shape[1] + 2  # row stride of the padded grid: +-W moves along x, +-1 along y
    free = _padded_free(grid.occupied)
    start = (si + 1) * W + sj + 1
    goal = (gi + 1) * W + gj + 1
    gx, gy = gi + 1, gj + 1

    def jump_straight(idx: int, d: int) -> int:
        """Scans from ``idx`` along ``d``; returns the first jump point or -1 at a wall."""
        p = 1 if d == W or d == -W else W  # offset to the sides of the move
        while True:
            idx += d
            if not free[idx]:
                return -1
            if idx == goal:
                return idx
            back = idx - d
            if (free[idx + p] and not free[back + p]) or (free[idx - p] and not free[back - p]):
                return idx

    def jump_diag(idx: int, dx: int, dy: int) -> int:
        """Scans diagonally by ``dx + dy``; returns the first jump point or -1 when blocked."""
        d = dx + dy
        while True:
            if not (free[idx + d] and free[idx + dx] and free[idx + dy]):
                return -1
            idx += d
            if idx == goal:
                return idx
            if jump_straight(idx, dx) >= 0 or jump_straight(idx, dy) >= 0:
                return idx

    def octile(a: int, b: int) -> float:
        ax, ay = divmod(a, W)
        bx, by = divmod(b, W)
        ex, ey = abs(ax - bx), abs(ay - by)
        return ex + ey + (_SQRT2 - 2.0) * (ex if ex < ey else ey)

    def heuristic(a: int) -> float:
        ax, ay = divmod(a, W)
        ex, ey = abs(ax - gx), abs(ay - gy)
        return ex + ey + (_SQRT2 - 2.0) * (ex if ex < ey else ey)

    all_dirs = [(W, 0), (-W, 0), (0, 1), (0, -1), (W, 1), (W, -1), (-W, 1), (-W, -1)]
    g_cost = {start: 0.0}
    parent = {start: -1}
    closed: set[int] = set()
    # Ties on f are broken towards larger g (deeper nodes), which reaches the goal sooner.
    heap = [(heuristic(start), 0.0, start)]
    while heap:
        _, neg_g, node = heapq.heappop(heap)
        if node in closed:
            continue
        if node == goal:
            path = []
            while node >= 0:
                x, y = divmod(node, W)
                path.append((x - 1, y - 1))
                node = parent[node]
            return path[::-1]
        closed.add(node)
        g_node = -neg_g
        par = parent[node]
        if par < 0:
            dirs = all_dirs
        else:
            nx_, ny_ = divmod(node, W)
            px, py = divmod(par, W)
            dx = W if nx_ > px else (-W if nx_ < px else 0)
            dy = 1 if ny_ > py else (-1 if ny_ < py else 0)
            if dx and dy:
                dirs = [(dx, 0), (0, dy), (dx, dy)]
            elif dx:
                dirs = [(dx, 0)]
                for s in (1, -1):
                    if free[node + s] and not free[node - dx + s]:
                        dirs.append((0, s))
                        dirs.append((dx, s))
            else:
                dirs = [(0, dy)]
                for s in (W, -W):
                    if free[node + s] and not free[node - dy + s]:
                        dirs.append((s, 0))
                        dirs.append((s, dy))
        for dx, dy in dirs:
            jp = jump_diag(node, dx, dy) if dx and dy else jump_straight(node, dx or dy)
            if jp < 0 or jp in closed:
                continue
            g_new = g_node + octile(node, jp)
            if g_new < g_cost.get(jp, math.inf):
                g_cost[jp] = g_new
                parent[jp] = node
                heapq.heappush(heap, (g_new + heuristic(jp), -g_new, jp))
    logger.debug("jps: goal %s unreachable from %s", (gi, gj), (si, sj))
    return None


def expand_path(cells) -> list[Cell]:
    """Fills in the straight and diagonal runs between consecutive jump points.

    Args:
        cells: sequence of ``(i, j)`` cells (or a ``(K, 2)`` integer array) where each consecutive pair
            differs by a straight or 45-degree diagonal offset.

    Returns:
        Every cell along the path, consecutive cells 8-adjacent.
    """
    c = _cells("cells", cells)
    if c.ndim == 1:
        c = c[None, :]
    if len(c) == 0:
        return []
    out: list[Cell] = [(int(c[0, 0]), int(c[0, 1]))]
    for k in range(1, len(c)):
        di, dj = (int(v) for v in c[k] - c[k - 1])
        if di and dj and abs(di) != abs(dj):
            raise ValueError(f"cells[{k - 1}] -> cells[{k}] is neither straight nor diagonal: step ({di}, {dj})")
        n = max(abs(di), abs(dj))
        si = (di > 0) - (di < 0)
        sj = (dj > 0) - (dj < 0)
        i0, j0 = out[-1]
        out.extend((i0 + si * s, j0 + sj * s) for s in range(1, n + 1))
    return out


def path_length(cells) -> float:
    """Euclidean length of a cell path in cells (multiply by the resolution for metres)."""
    c = _cells("cells", cells)
    if c.ndim == 1 or len(c) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(c, axis=0).astype(float), axis=1).sum())


def shortcut(grid: OccupancyGrid, path_world) -> np.ndarray:
    """Greedy line-of-sight shortcutting of a world polyline.

    From each kept waypoint, jumps to the farthest following waypoint reachable by a free straight
    segment, scanning forward until the first blocked one. The first and last points are kept; if a
    segment of the input itself is blocked it is kept as is, so the result is never longer than the
    input (triangle inequality) and is free wherever the input was.

    Args:
        grid: occupancy grid.
        path_world: ``(K, 2)`` world waypoints, ``K >= 1``.

    Returns:
        ``(M, 2)`` waypoints, ``M <= K``, a subsequence of the input.
    """
    p = _points("path_world", path_world, allow_single=False)
    if len(p) == 0:
        raise ValueError("path_world must contain at least one point")
    if len(p) <= 2:
        return p.copy()
    u = (p - grid.origin) / grid.resolution
    keep = [0]
    i, last = 0, len(p) - 1
    while i < last:
        j = i + 1
        while j < last and grid._touched_free(u[i], u[j + 1]):
            j += 1
        keep.append(j)
        i = j
    return p[keep]


def _nearest_free(grid: OccupancyGrid, point: np.ndarray, mask: np.ndarray, radius: float | None) -> Cell | None:
    """Cell of ``mask`` whose centre is nearest ``point`` (optionally within ``radius`` metres)."""
    res = grid.resolution
    if radius is None:
        lo = np.zeros(2, dtype=np.int64)
        hi = np.array(grid.shape, dtype=np.int64)
    else:
        u = (point - grid.origin) / res
        lo = np.maximum(np.floor(u - radius / res).astype(np.int64), 0)
        hi = np.minimum(np.floor(u + radius / res).astype(np.int64) + 1, grid.shape)
        if np.any(hi <= lo):
            return None
    ii, jj = np.nonzero(mask[lo[0] : hi[0], lo[1] : hi[1]])
    if len(ii) == 0:
        return None
    cells = np.stack([ii + lo[0], jj + lo[1]], axis=1)
    d2 = np.sum((grid.origin + (cells + 0.5) * res - point) ** 2, axis=1)
    k = int(np.argmin(d2))
    if radius is not None and d2[k] > radius * radius:
        return None
    return int(cells[k, 0]), int(cells[k, 1])


def plan(grid: OccupancyGrid, start_world, goal_world, start_radius: float = 0.3) -> np.ndarray | None:
    """Plans a collision-free polyline from ``start_world`` to ``goal_world``.

    * Start: if its cell is occupied (the robot drifted into the inflation margin) or off the grid,
      the nearest free cell centre within ``start_radius`` metres is used instead; a larger radius
      would hide a real collision, so beyond it planning fails.
    * Goal: if its cell is occupied or off the grid (a far goal for a local planner), the free cell
      nearest the goal among those reachable from the start is used. Reachability uses the
      4-connected components of the free cells, which equal the components under 8-connected moves
      without corner cutting (each legal diagonal has a free orthogonal detour).
    * JPS between the cells, expanded to every cell centre; the exact start/goal points replace the
      first/last centre when the joining segment is free, then :func:`shortcut`.

    Args:
        grid: occupancy grid.
        start_world: ``(2,)`` start, world coordinates.
        goal_world: ``(2,)`` goal, world coordinates.
        start_radius: how far (metres) to look for a free start cell when the start cell is blocked.

    Returns:
        ``(K, 2)`` world waypoints (``K >= 2``), or ``None`` when no path exists.
    """
    s = _point("start_world", start_world)
    g = _point("goal_world", goal_world)
    radius = _scalar("start_radius", start_radius, positive=False)
    free = ~grid.occupied

    start_cell = _cell("start", grid.world_to_cell(s))
    if not grid.is_free(start_cell):
        found = _nearest_free(grid, s, free, radius)
        if found is None:
            logger.debug("plan: no free cell within %.3g m of start %s", radius, s)
            return None
        logger.debug("plan: start cell %s blocked, using %s", start_cell, found)
        start_cell = found

    labels, _ = ndimage.label(free)
    component = labels[start_cell]
    goal_cell = _cell("goal", grid.world_to_cell(g))
    if not grid.is_free(goal_cell):
        # Never None: the start cell itself belongs to its component.
        found = _nearest_free(grid, g, labels == component, None)
        logger.debug("plan: goal cell %s blocked or off-grid, using %s", goal_cell, found)
        goal_cell = found
    elif labels[goal_cell] != component:
        logger.debug("plan: goal cell %s not reachable from %s", goal_cell, start_cell)
        return None

    jumps = jps(grid, start_cell, goal_cell)
    if jumps is None:  # cannot happen after the component check, kept as a guard
        return None
    pts = grid.cell_to_world(np.array(expand_path(jumps)))
    if len(pts) == 1:
        pts = np.vstack([pts, pts])
    if grid.segment_free(s, pts[1]):
        pts[0] = s
    if grid.segment_free(pts[-2], g):
        pts[-1] = g
    # Drop repeated points (e.g. start and goal in the same cell with the centre kept).
    keep = np.r_[True, np.any(np.diff(pts, axis=0) != 0.0, axis=1)]
    pts = pts[keep]
    if len(pts) == 1:
        pts = np.vstack([pts, pts])
    return shortcut(grid, pts)
