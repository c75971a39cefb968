"""Local body-frame fields for the RMP baseline: occupancy grid, SDF and GDF.

Every step a square grid of ``resolution``-metre cells, ``2 * half_size`` metres wide and centred
on the robot, is filled from the lidar scan in the body frame:

* **occupied**: a cell that contains a lidar return;
* **free**: a cell whose centre lies in front of the return of its beam (range below the beam's
  measured range minus half a cell), i.e. the beam passed through it;
* **unknown**: everything else (behind a return, or beyond the lidar range).

From it:

The grid has an odd number of cells per side so that the body origin is a cell centre.

* **SDF** (signed distance field, metres): ``sdf = EDT(not occupied) - EDT(occupied)`` with
  :func:`scipy.ndimage.distance_transform_edt` (cell units, times the resolution); positive in
  free and unknown space (the distance from the cell centre to the nearest occupied cell
  centre), negative inside obstacles. Its gradient ``n = grad sdf / |grad sdf|`` points away from
  obstacles.
* **GDF** (geodesic distance field, metres-equivalent): the cost-weighted shortest-path length from
  every cell to the goal cell on the 8-connected grid (Dijkstra, :func:`scipy.sparse.csgraph.dijkstra`),
  with per-cell cost ``c = 20 (1 - tau) + 1 + 2 [unknown]`` and an edge ``i - j`` of length ``l``
  costing ``l (c_i + c_j) / 2``. The traversability ``tau = clip(sdf / clearance, 0, 1)`` is 0 in
  and at obstacles and 1 at ``clearance`` metres from them, so paths keep off obstacles and a
  one-cell wall costs far more than going around it. The descent direction ``-grad GDF / |grad GDF|``
  points along the shortest path to the goal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from sos_safety import InputError

#: Cost of an untraversable cell above a fully traversable one, ``c = TRAV_COST (1 - tau) + 1 + UNKNOWN_COST u``.
TRAV_COST = 20.0
UNKNOWN_COST = 2.0

FREE, OCCUPIED, UNKNOWN = 0, 1, 2


def signed_distance(occupied: np.ndarray, resolution: float) -> np.ndarray:
    """Signed Euclidean distance (metres) from each cell centre to the nearest occupied cell centre.

    ``sdf = resolution * (EDT(~occupied) - EDT(occupied))``: positive outside obstacles, negative
    inside, where ``EDT(m)`` is the distance of each cell with ``m`` true to the nearest cell with
    ``m`` false. With no occupied cell the field is ``+inf``-free: a large constant (the grid
    diagonal) is returned so that gradients vanish.
    """
    occ = np.asarray(occupied, dtype=bool)
    if occ.ndim != 2:
        raise InputError(f"occupied must be a 2-D grid, got shape {occ.shape}")
    if not occ.any():
        return np.full(occ.shape, resolution * math.hypot(*occ.shape))
    outside = ndimage.distance_transform_edt(~occ)
    inside = ndimage.distance_transform_edt(occ)
    return resolution * (outside - inside)


class _GridGraph:
    """The fixed 8-connected edge list of an ``(nx, ny)`` grid (built once per grid shape)."""

    def __init__(self, shape: tuple[int, int]):
        nx, ny = shape
        idx = np.arange(nx * ny).reshape(nx, ny)
        src, dst, length = [], [], []
        for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
            i0, i1 = max(0, -di), nx - max(0, di)
            j0, j1 = max(0, -dj), ny - max(0, dj)
            a = idx[i0:i1, j0:j1]
            b = idx[i0 + di : i1 + di, j0 + dj : j1 + dj]
            src.append(a.ravel())
            dst.append(b.ravel())
            length.append(np.full(a.size, math.hypot(di, dj)))
        s, d, l_ = np.concatenate(src), np.concatenate(dst), np.concatenate(length)
        self.src = np.concatenate([s, d])
        self.dst = np.concatenate([d, s])
        self.length = np.concatenate([l_, l_])
        self.n = nx * ny
        self.shape = shape


_GRAPHS: dict[tuple[int, int], _GridGraph] = {}


def geodesic_distance(cost: np.ndarray, goal: tuple[int, int], resolution: float) -> np.ndarray:
    """Cost-weighted geodesic distance from every cell to the cell ``goal`` (8-connected Dijkstra).

    An edge between neighbouring cells ``i, j`` (centre distance ``l`` metres) costs
    ``l (cost_i + cost_j) / 2``; with ``cost = 1`` everywhere the result is the octile distance.
    """
    c = np.asarray(cost, dtype=float)
    if c.ndim != 2 or not np.all(np.isfinite(c)) or np.any(c <= 0):
        raise InputError("cost must be a 2-D grid of finite positive values")
    gi, gj = int(goal[0]), int(goal[1])
    if not (0 <= gi < c.shape[0] and 0 <= gj < c.shape[1]):
        raise InputError(f"goal cell {goal} is outside the grid of shape {c.shape}")
    g = _GRAPHS.get(c.shape)
    if g is None:
        g = _GRAPHS[c.shape] = _GridGraph(c.shape)
    flat = c.ravel()
    w = resolution * g.length * 0.5 * (flat[g.src] + flat[g.dst])
    graph = coo_matrix((w, (g.src, g.dst)), shape=(g.n, g.n)).tocsr()
    dist = dijkstra(graph, directed=False, indices=gi * c.shape[1] + gj)
    return dist.reshape(c.shape)


@dataclass
class LocalFields:
    """The fields of one step (arrays indexed ``[i, j]`` with ``x = x0 + i res``, ``y = y0 + j res``)."""

    state: np.ndarray  # FREE / OCCUPIED / UNKNOWN per cell
    sdf: np.ndarray
    gdf: np.ndarray
    resolution: float
    origin: np.ndarray  # body-frame centre of cell [0, 0]
    sdf_grad: tuple[np.ndarray, np.ndarray]
    gdf_grad: tuple[np.ndarray, np.ndarray]

    def _interp(self, field: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Bilinear interpolation of ``field`` at body-frame ``points (K, 2)`` (clamped to the grid)."""
        P = np.atleast_2d(np.asarray(points, dtype=float))
        f = (P - self.origin) / self.resolution
        nx, ny = field.shape
        fi = np.clip(f[:, 0], 0.0, nx - 1.000001)
        fj = np.clip(f[:, 1], 0.0, ny - 1.000001)
        i0, j0 = np.floor(fi).astype(int), np.floor(fj).astype(int)
        ti, tj = fi - i0, fj - j0
        return (
            field[i0, j0] * (1 - ti) * (1 - tj)
            + field[i0 + 1, j0] * ti * (1 - tj)
            + field[i0, j0 + 1] * (1 - ti) * tj
            + field[i0 + 1, j0 + 1] * ti * tj
        )

    def sdf_at(self, points: np.ndarray) -> np.ndarray:
        return self._interp(self.sdf, points)

    def sdf_normal(self, points: np.ndarray) -> np.ndarray:
        """Unit SDF gradient (pointing away from obstacles) at ``points (K, 2)``; zero where flat."""
        g = np.stack([self._interp(self.sdf_grad[0], points), self._interp(self.sdf_grad[1], points)], axis=1)
        return _normalize(g)

    def gdf_descent(self, points: np.ndarray) -> np.ndarray:
        """Unit descent direction ``-grad GDF / |grad GDF|`` (towards the goal) at ``points (K, 2)``."""
        g = np.stack([self._interp(self.gdf_grad[0], points), self._interp(self.gdf_grad[1], points)], axis=1)
        return -_normalize(g)


def _normalize(g: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(g, axis=1, keepdims=True)
    return np.where(norm > 1e-9, g / np.maximum(norm, 1e-12), 0.0)


class LocalGridBuilder:
    """Builds :class:`LocalFields` from a lidar scan, on a fixed body-frame grid.

    Args:
        n_beams: number of lidar beams (beam ``k`` at body angle ``-pi + 2 pi k / n_beams``).
        lidar_range: the range reported for "no return", metres.
        resolution: cell size, metres (0.05).
        half_size: the grid spans about ``[-half_size, half_size]^2`` metres around the robot (3).
        clearance: distance (m) from obstacles at which the traversability reaches 1 (0.5).
    """

    def __init__(
        self,
        n_beams: int,
        lidar_range: float,
        resolution: float = 0.05,
        half_size: float = 3.0,
        clearance: float = 0.5,
    ):
        if n_beams < 3 or not (resolution > 0 and half_size > resolution and clearance > 0 and lidar_range > 0):
            raise ValueError("LocalGridBuilder needs n_beams >= 3 and positive resolution, half_size, clearance, range")
        self.n_beams, self.lidar_range = int(n_beams), float(lidar_range)
        self.resolution, self.clearance = float(resolution), float(clearance)
        half_cells = int(round(half_size / resolution))
        n = 2 * half_cells + 1  # odd: the robot origin is the centre of the middle cell
        self.shape = (n, n)
        self.origin = np.full(2, -half_cells * resolution)
        c = self.origin[0] + resolution * np.arange(n)
        X, Y = np.meshgrid(c, c, indexing="ij")
        self._cell_range = np.hypot(X, Y)
        ang = np.arctan2(Y, X)
        self._cell_beam = np.round((ang + math.pi) * self.n_beams / (2 * math.pi)).astype(int) % self.n_beams
        self._beam_angles = -math.pi + 2 * math.pi * np.arange(self.n_beams) / self.n_beams

    def cell_of(self, point: np.ndarray) -> tuple[int, int]:
        """The (clamped) cell index containing a body-frame point."""
        f = np.round((np.asarray(point, dtype=float) - self.origin) / self.resolution).astype(int)
        return int(np.clip(f[0], 0, self.shape[0] - 1)), int(np.clip(f[1], 0, self.shape[1] - 1))

    def occupancy(self, ranges: np.ndarray) -> np.ndarray:
        """FREE / OCCUPIED / UNKNOWN per cell from the beam ``ranges``."""
        r = np.asarray(ranges, dtype=float)
        if r.shape != (self.n_beams,) or not np.all(np.isfinite(r)):
            raise InputError(f"lidar ranges must be {self.n_beams} finite values")
        hit = r < self.lidar_range - 1e-6
        beam_r = r[self._cell_beam]
        state = np.full(self.shape, UNKNOWN, dtype=np.int8)
        state[self._cell_range < beam_r - 0.5 * self.resolution] = FREE
        pts = np.stack([np.cos(self._beam_angles[hit]), np.sin(self._beam_angles[hit])], axis=1) * r[hit, None]
        f = np.round((pts - self.origin) / self.resolution).astype(int)
        inside = np.all((f >= 0) & (f < np.array(self.shape)), axis=1)
        state[f[inside, 0], f[inside, 1]] = OCCUPIED
        return state

    def fields_from_state(self, state: np.ndarray, goal: np.ndarray) -> LocalFields:
        """SDF and GDF (towards the body-frame ``goal`` point, clamped into the grid) of a cell state grid."""
        res = self.resolution
        sdf = signed_distance(state == OCCUPIED, res)
        tau = np.clip(sdf / self.clearance, 0.0, 1.0)
        cost = TRAV_COST * (1.0 - tau) + 1.0 + UNKNOWN_COST * (state == UNKNOWN)
        gdf = geodesic_distance(cost, self.cell_of(goal), res)
        return LocalFields(
            state=state,
            sdf=sdf,
            gdf=gdf,
            resolution=res,
            origin=self.origin,
            sdf_grad=tuple(np.gradient(sdf, res)),
            gdf_grad=tuple(np.gradient(gdf, res)),
        )

    def build(self, ranges: np.ndarray, goal: np.ndarray) -> LocalFields:
        """Occupancy from ``ranges``, then the SDF and the GDF towards ``goal`` (body frame)."""
        return self.fields_from_state(self.occupancy(ranges), goal)


def point_jacobian(p: np.ndarray) -> np.ndarray:
    """Velocity Jacobian of a body point ``p``.

    ``dp/dt = v_xy + omega x p = [I2 | (-p_y, p_x)^T] (v_x, v_y, omega)``.
    """
    return np.array([[1.0, 0.0, -p[1]], [0.0, 1.0, p[0]]])


def limit_twist(u: np.ndarray, v_max: float, omega_low: float, omega_high: float) -> np.ndarray:
    """``u = (v_x, v_y, omega)`` with the translation scaled (direction kept) into ``|v| <= v_max``
    and ``omega`` clipped: the speed limit the certified controller obeys, for the baselines."""
    u = np.asarray(u, dtype=float)
    speed = math.hypot(u[0], u[1])
    scale = v_max / speed if speed > v_max else 1.0
    return np.array([u[0] * scale, u[1] * scale, min(max(u[2], omega_low), omega_high)])


def check_observation(obs: np.ndarray, n_beams: int) -> np.ndarray:
    """The sos-nav observation (``n_beams`` lidar ranges, then 11 entries) as a float vector;
    raises :class:`~sos_safety.InputError` on a wrong size or NaN/inf."""
    o = np.asarray(obs, dtype=float).reshape(-1)
    if o.shape != (n_beams + 11,):
        raise InputError(f"observation must have {n_beams + 11} entries, got {o.shape}")
    if not np.all(np.isfinite(o)):
        raise InputError("observation contains NaN or inf")
    return o
