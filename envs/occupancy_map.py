"""A user's static occupancy map (a PNG or a NumPy grid with a resolution) as a sos-nav world.

Conventions (those of ROS ``map_server`` images):

* the grid is read like an image: row 0 is the **top** of the map (largest ``y``), column 0 its
  left edge (smallest ``x``); ``origin`` is the world position of the **lower-left corner** of the
  lower-left cell, and each cell is ``resolution`` metres square;
* in a PNG a pixel is occupied when its grey level (the mean of R, G, B, in [0, 1]) is below
  ``threshold`` (0.5): dark is occupied, as in a drawn floor plan; ``negate=True`` flips that; an
  alpha channel is ignored;
* in a NumPy grid (or ``.npy`` file) a cell is occupied when it is nonzero / ``True``
  (occupancy semantics, not brightness).

:meth:`OccupancyMap.to_world_map` turns the occupied cells into axis-aligned boxes (runs of
cells along ``x`` merged, then identical runs in neighbouring rows merged), so a map drawn from
a box world on a grid its walls align with gives back exactly that world's obstacles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sos_safety import InputError

from .world_map import WorldMap


@dataclass(frozen=True, eq=False)
class OccupancyMap:
    """Occupied cells in image order (``occupied[row, col]``, row 0 at the top), with the cell size
    ``resolution`` (m) and the world position ``origin`` of the lower-left corner."""

    occupied: np.ndarray
    resolution: float
    origin: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        occ = np.asarray(self.occupied)
        if occ.ndim != 2 or min(occ.shape) < 2:
            raise InputError(f"an occupancy map must be a 2-D grid of at least 2 x 2 cells, got shape {occ.shape}")
        res = self.resolution
        if isinstance(res, bool) or not isinstance(res, (int, float)) or not math.isfinite(res) or res <= 0:
            raise InputError(f"map resolution must be a positive number of metres per cell, got {res!r}")
        origin = tuple(float(v) for v in np.asarray(self.origin, dtype=float).reshape(-1))
        if len(origin) != 2 or not all(math.isfinite(v) for v in origin):
            raise InputError(f"map origin must be (x, y) in metres, got {self.origin!r}")
        occ = occ.astype(bool)
        if occ.all():
            raise InputError("the occupancy map has no free cell: check the threshold or negate")
        occ.setflags(write=False)
        object.__setattr__(self, "occupied", occ)
        object.__setattr__(self, "resolution", float(res))
        object.__setattr__(self, "origin", origin)

    # ------------------------------------------------------------------------------------------
    @classmethod
    def from_png(
        cls, path: str | Path, resolution: float, origin=(0.0, 0.0), threshold: float = 0.5, negate: bool = False
    ) -> OccupancyMap:
        """Read a PNG floor plan (dark pixels occupied, see the module docstring)."""
        import matplotlib.image as mpimg

        path = Path(path)
        if not path.is_file():
            raise InputError(f"map file {path} does not exist")
        if not 0.0 < threshold < 1.0:
            raise InputError(f"threshold must be in (0, 1), got {threshold!r}")
        try:
            img = np.asarray(mpimg.imread(path), dtype=float)
        except (OSError, ValueError, SyntaxError) as err:
            raise InputError(f"cannot read {path} as a PNG image: {err}") from err
        if img.dtype.kind in "iu" or img.max() > 1.0:
            img = img / 255.0
        grey = img if img.ndim == 2 else img[..., :3].mean(axis=2)
        occupied = grey < threshold
        return cls(~occupied if negate else occupied, resolution, origin)

    @classmethod
    def from_array(cls, grid, resolution: float, origin=(0.0, 0.0)) -> OccupancyMap:
        """A NumPy grid or the path of a ``.npy`` file (nonzero cells occupied)."""
        if isinstance(grid, (str, Path)):
            path = Path(grid)
            if not path.is_file():
                raise InputError(f"map file {path} does not exist")
            grid = np.load(path, allow_pickle=False)
        arr = np.asarray(grid)
        if arr.dtype.kind not in "biuf":
            raise InputError(f"a NumPy map must hold booleans or numbers, got dtype {arr.dtype}")
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            raise InputError("the NumPy map contains NaN or inf")
        return cls(arr != 0, resolution, origin)

    @classmethod
    def load(cls, path: str | Path, resolution: float, origin=(0.0, 0.0), **png_options) -> OccupancyMap:
        """:meth:`from_png` for ``.png``, :meth:`from_array` for ``.npy``."""
        suffix = Path(path).suffix.lower()
        if suffix == ".png":
            return cls.from_png(path, resolution, origin, **png_options)
        if suffix == ".npy":
            return cls.from_array(path, resolution, origin)
        raise InputError(f"map files must be .png or .npy, got {path}")

    @classmethod
    def from_world_map(cls, world: WorldMap, resolution: float) -> OccupancyMap:
        """Rasterize a world (a cell is occupied when its centre is inside an obstacle)."""
        grid, origin = world.occupancy(resolution)  # grid[i along x, j along y]
        return cls(np.flipud(grid.T), resolution, (float(origin[0]), float(origin[1])))

    # ------------------------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return self.occupied.shape

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(x_min, x_max, y_min, y_max)`` of the map, metres."""
        rows, cols = self.occupied.shape
        x0, y0 = self.origin
        return (x0, x0 + cols * self.resolution, y0, y0 + rows * self.resolution)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Whether world points ``(K, 2)`` lie inside the map's bounds."""
        P = np.atleast_2d(np.asarray(points, dtype=float))
        x0, x1, y0, y1 = self.bounds
        return (P[:, 0] >= x0) & (P[:, 0] <= x1) & (P[:, 1] >= y0) & (P[:, 1] <= y1)

    def boxes(self) -> np.ndarray:
        """The occupied cells as axis-aligned boxes ``(m, 5)`` rows ``(x, y, half_x, half_y, 0)``."""
        occ = np.flipud(self.occupied)  # row r now spans y in origin_y + [r, r + 1) * resolution
        res, (x0, y0) = self.resolution, self.origin
        boxes: list[list[float]] = []
        open_runs: dict[tuple[int, int], int] = {}  # (col_start, col_end) -> first row
        for r in range(occ.shape[0] + 1):
            runs = set(_runs(occ[r])) if r < occ.shape[0] else set()
            for run in list(open_runs):
                if run not in runs:  # the run ends below row r: emit its box
                    r0 = open_runs.pop(run)
                    c0, c1 = run
                    boxes.append(
                        [x0 + 0.5 * (c0 + c1) * res, y0 + 0.5 * (r0 + r) * res, 0.5 * (c1 - c0) * res,
                         0.5 * (r - r0) * res, 0.0]
                    )  # fmt: skip
            for run in runs:
                open_runs.setdefault(run, r)
        return np.array(boxes).reshape(-1, 5)

    def to_world_map(self) -> WorldMap:
        """The map as a :class:`WorldMap` of boxes over the map's bounds."""
        return WorldMap(self.bounds, boxes=self.boxes())

    def save_png(self, path: str | Path) -> Path:
        """Write the map as a black-on-white PNG (:meth:`from_png` reads it back exactly)."""
        import matplotlib.image as mpimg

        path = Path(path)
        mpimg.imsave(path, np.where(self.occupied, 0.0, 1.0), cmap="gray", vmin=0.0, vmax=1.0)
        return path


def _runs(row: np.ndarray) -> list[tuple[int, int]]:
    """``[start, end)`` column ranges of the True runs of a boolean row."""
    padded = np.concatenate([[False], row, [False]])
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))
