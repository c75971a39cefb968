"""A user's static occupancy map (an image, a ROS ``map_server`` YAML, or a NumPy grid) as a
sos-nav world.

Conventions (those of ROS ``map_server`` images):

* the grid is read like an image: row 0 is the **top** of the map (largest ``y``), column 0 its
  left edge (smallest ``x``); ``origin`` is the world position of the **lower-left corner** of the
  lower-left cell, and each cell is ``resolution`` metres square;
* in an image (PNG, PGM, or any format Pillow reads) a pixel is occupied when its grey level
  (the mean of R, G, B, in [0, 1]) is below ``threshold`` (0.5): dark is occupied, as in a drawn
  floor plan; ``negate=True`` flips that; an alpha channel is ignored;
* a ROS ``map.yaml`` (:meth:`OccupancyMap.from_ros_yaml`) carries its image, resolution, origin,
  ``negate`` and thresholds, read with ROS's trinary rule; cells that are neither free nor
  occupied (*unknown*) count as occupied unless ``unknown_occupied=False``: a safety controller
  must not plan through space nobody has seen;
* in a NumPy grid (or ``.npy`` file) a cell is occupied when it is nonzero / ``True``
  (occupancy semantics, not brightness).

:meth:`OccupancyMap.to_world_map` turns the occupied cells into axis-aligned boxes (runs of
cells along ``x`` merged, then identical runs in neighbouring rows merged), so a map drawn from
a box world on a grid its walls align with gives back exactly that world's obstacles.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sos_safety import InputError

from .world_map import WorldMap

logger = logging.getLogger(__name__)

#: Suffixes :meth:`OccupancyMap.load` reads as images, as ROS map YAML files, and as NumPy grids.
IMAGE_SUFFIXES = (".png", ".pgm")
YAML_SUFFIXES = (".yaml", ".yml")
NPY_SUFFIXES = (".npy",)
#: The keys of a ROS ``map_server`` YAML file (``mode`` optional, trinary by default).
ROS_MAP_KEYS = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh")
ROS_MAP_MODES = ("trinary", "scale", "raw")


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
    def from_image(
        cls, path: str | Path, resolution: float, origin=(0.0, 0.0), threshold: float = 0.5, negate: bool = False
    ) -> OccupancyMap:
        """Read a floor-plan image, PNG, PGM or any format Pillow reads (dark pixels occupied,
        see the module docstring)."""
        if not 0.0 < threshold < 1.0:
            raise InputError(f"threshold must be in (0, 1), got {threshold!r}")
        grey = _read_grey(Path(path))
        occupied = grey / 255.0 < threshold
        return cls(~occupied if negate else occupied, resolution, origin)

    @classmethod
    def from_png(
        cls, path: str | Path, resolution: float, origin=(0.0, 0.0), threshold: float = 0.5, negate: bool = False
    ) -> OccupancyMap:
        """Read a PNG floor plan (:meth:`from_image`, which reads PGM and other formats too)."""
        return cls.from_image(path, resolution, origin, threshold, negate)

    @classmethod
    def from_ros_yaml(cls, path: str | Path, unknown_occupied: bool = True) -> OccupancyMap:
        """Read a ROS ``map_server`` map: a YAML file such as ::

            image: map.pgm          # relative to the YAML file's folder, or absolute
            resolution: 0.05        # m per cell
            origin: [-10.0, -5.0, 0.0]  # x, y (m) of the lower-left corner; yaw must be 0
            negate: 0
            occupied_thresh: 0.65
            free_thresh: 0.196
            mode: trinary           # optional: trinary (default), scale or raw

        As ROS does, a pixel of grey value ``v`` (0..255, the mean of R, G, B for a colour image)
        has occupancy probability ``p = (255 - v) / 255`` (``negate: 0``; ``p = v / 255`` with
        ``negate: 1``); it is occupied if ``p > occupied_thresh``, free if ``p < free_thresh``,
        and unknown otherwise. Modes:

        * ``trinary``: that rule;
        * ``scale``: the same occupied and free cells; ROS gives the cells in between graded
          probabilities (or unknown where transparent), which here are unknown;
        * ``raw``: ``v`` (after ``negate``) is the cell's value of a ROS ``OccupancyGrid``, a
          percentage; occupied if ``v > 100 * occupied_thresh`` and ``v <= 100``, free if
          ``v < 100 * free_thresh``, otherwise unknown (this includes 255, ROS's -1).

        An alpha channel is ignored. Unknown cells are occupied when ``unknown_occupied`` (the
        default: conservative, since a certified controller must not count unseen space as free),
        free otherwise.

        Raises :class:`~sos_safety.InputError` naming the key and the file for a missing or bad
        key, a nonzero yaw (not supported: the map's cells must be aligned with the world axes),
        or an image that is missing or unreadable.
        """
        path = Path(path)
        data = _read_yaml(path)
        missing = [k for k in ROS_MAP_KEYS if k not in data]
        if missing:
            raise InputError(f"{path}: missing key {missing[0]!r} (a ROS map YAML needs {', '.join(ROS_MAP_KEYS)})")
        unknown = sorted(str(k) for k in data if k not in (*ROS_MAP_KEYS, "mode"))
        if unknown:
            logger.warning("%s: ignoring keys %s, which map_server does not read either", path, unknown)
        image = data["image"]
        if not isinstance(image, str) or not image.strip():
            raise InputError(f"{path}: image must be the image file's name, got {image!r}")
        image_path = Path(image.strip()).expanduser()
        if not image_path.is_absolute():
            image_path = path.parent / image_path
        if not image_path.is_file():
            raise InputError(f"{path}: image file {image_path} does not exist")
        resolution = _yaml_number(data, "resolution", path)
        if resolution <= 0:
            raise InputError(f"{path}: resolution must be a positive number of metres per cell, got {resolution!r}")
        raw_origin = data["origin"]
        values = [_as_number(v) for v in raw_origin] if isinstance(raw_origin, list) else []
        if len(values) != 3 or not all(v is not None and math.isfinite(v) for v in values):
            raise InputError(f"{path}: origin must be [x, y, yaw] (finite numbers: m, m, rad), got {raw_origin!r}")
        x0, y0, yaw = values
        if yaw != 0.0:
            raise InputError(
                f"{path}: origin yaw {yaw!r} is not supported: the map's cells must be aligned with the world axes "
                "(rotate the image and set yaw to 0)"
            )
        negate = data["negate"]
        if isinstance(negate, bool):
            negate = int(negate)
        if negate not in (0, 1) or not isinstance(negate, int):
            raise InputError(f"{path}: negate must be 0 or 1, got {data['negate']!r}")
        occ_th = _yaml_number(data, "occupied_thresh", path)
        free_th = _yaml_number(data, "free_thresh", path)
        for key, value in (("occupied_thresh", occ_th), ("free_thresh", free_th)):
            if not 0.0 <= value <= 1.0:
                raise InputError(f"{path}: {key} must be in [0, 1], got {value!r}")
        if free_th > occ_th:
            raise InputError(f"{path}: free_thresh ({free_th!r}) must not exceed occupied_thresh ({occ_th!r})")
        mode = data.get("mode", "trinary")
        if not isinstance(mode, str) or mode.strip().lower() not in ROS_MAP_MODES:
            raise InputError(f"{path}: mode must be one of {', '.join(ROS_MAP_MODES)}, got {mode!r}")
        mode = mode.strip().lower()

        grey = _read_grey(image_path)
        if negate:
            grey = 255.0 - grey
        if mode == "raw":
            occupied = (grey > 100.0 * occ_th) & (grey <= 100.0)
            free = grey < 100.0 * free_th
        else:
            p = (255.0 - grey) / 255.0  # the ROS occupancy probability (after negate)
            occupied, free = p > occ_th, p < free_th  # scale's graded cells in between stay unknown
        unknown_cells = ~(occupied | free)
        n_unknown = int(unknown_cells.sum())
        if n_unknown:
            logger.info(
                "%s: %d unknown cells (%.1f %%) counted as %s",
                path,
                n_unknown,
                100.0 * n_unknown / unknown_cells.size,
                "occupied" if unknown_occupied else "free",
            )
        grid = occupied | unknown_cells if unknown_occupied else occupied
        return cls(grid, resolution, (x0, y0))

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
    def load(cls, path: str | Path, resolution: float | None = None, origin=None, **options) -> OccupancyMap:
        """Read a map file by its suffix: :meth:`from_image` for ``.png`` / ``.pgm``,
        :meth:`from_ros_yaml` for ``.yaml`` / ``.yml``, :meth:`from_array` for ``.npy``.

        An image or a NumPy grid needs ``resolution`` (``origin`` defaults to ``(0, 0)``);
        ``options`` are :meth:`from_image`'s ``threshold`` and ``negate``. A YAML file carries its
        own resolution and origin: ``resolution`` and ``origin`` may be omitted, or must agree
        with the file's; ``options`` may be ``unknown_occupied`` (and ``negate`` if it agrees with
        the file's).
        """
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix in YAML_SUFFIXES:
            return cls._load_ros_yaml(path, resolution, origin, options)
        if suffix not in IMAGE_SUFFIXES + NPY_SUFFIXES:
            raise InputError(f"map files must be .png, .pgm, .yaml, .yml or .npy, got {path}")
        if resolution is None:
            raise InputError(f"map {path} needs its resolution (metres per cell, --resolution)")
        origin = (0.0, 0.0) if origin is None else origin
        if suffix in IMAGE_SUFFIXES:
            return cls.from_image(path, resolution, origin, **options)
        if options:
            raise InputError(f"a NumPy map takes no image options, got {sorted(options)}")
        return cls.from_array(path, resolution, origin)

    @classmethod
    def _load_ros_yaml(cls, path: Path, resolution, origin, options: dict) -> OccupancyMap:
        """:meth:`from_ros_yaml`, checking that arguments given beside the file agree with it."""
        options = dict(options)
        negate = options.pop("negate", None)
        unknown_occupied = options.pop("unknown_occupied", True)
        if options:
            raise InputError(
                f"{path}: a ROS map YAML sets its own thresholds; options {sorted(options)} are not accepted"
            )
        file_negate = _read_yaml(path).get("negate")
        if negate is not None and file_negate in (0, 1) and bool(negate) != bool(file_negate):
            raise InputError(f"{path}: negate={negate!r} conflicts with the file's negate: {file_negate!r}")
        grid = cls.from_ros_yaml(path, unknown_occupied=unknown_occupied)
        given_res = None if resolution is None else _as_number(resolution)
        if resolution is not None and (given_res is None or not math.isclose(given_res, grid.resolution, rel_tol=1e-9)):
            raise InputError(
                f"{path}: resolution {resolution!r} conflicts with the file's {grid.resolution!r} (omit --resolution)"
            )
        if origin is not None:
            try:
                given = np.asarray(origin, dtype=float).reshape(-1)
            except (TypeError, ValueError):
                given = np.empty(0)
            if given.shape != (2,) or not np.allclose(given, grid.origin, rtol=0.0, atol=1e-9):
                raise InputError(f"{path}: origin {origin!r} conflicts with the file's {grid.origin!r} (omit --origin)")
        return grid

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


def _read_grey(path: Path) -> np.ndarray:
    """The grey level (0..255, float; the mean of R, G, B for colour, alpha ignored) of each pixel
    of an image file. 16-bit grey images are scaled to 0..255."""
    from PIL import Image, UnidentifiedImageError

    if not path.is_file():
        raise InputError(f"map file {path} does not exist")
    try:
        with Image.open(path) as img:
            img.load()
            if img.mode in ("I;16", "I;16B", "I;16L", "I"):  # 16-bit grey (PNG, PGM with maxval 65535)
                return np.asarray(img, dtype=float) * (255.0 / 65535.0)
            if img.mode in ("1", "L", "LA", "La", "F"):
                return np.asarray(img.convert("L"), dtype=float)
            return np.asarray(img.convert("RGB"), dtype=float).mean(axis=2)
    except (OSError, ValueError, SyntaxError, UnidentifiedImageError) as err:
        raise InputError(f"cannot read {path} as an image: {err}") from err


def _read_yaml(path: Path) -> Mapping:
    import yaml

    if not path.is_file():
        raise InputError(f"map file {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        raise InputError(f"cannot read {path} as a ROS map YAML: {' '.join(str(err).split())}") from err
    if not isinstance(data, Mapping):
        raise InputError(f"{path}: a ROS map YAML must be a mapping of keys ({', '.join(ROS_MAP_KEYS)})")
    return data


def _as_number(value) -> float | None:
    """``value`` as a float, or ``None``; a string such as ``"5e-2"`` counts (YAML 1.1, which
    PyYAML reads, takes it for a string, while ROS's yaml-cpp reads a number)."""
    if isinstance(value, bool):
        return None
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return None
    return None


def _yaml_number(data: Mapping, key: str, path: Path) -> float:
    value = _as_number(data[key])
    if value is None or not math.isfinite(value):
        raise InputError(f"{path}: {key} must be a finite number, got {data[key]!r}")
    return value
