"""``SOSNav/Map-v0``: navigate a user's occupancy map (PNG or NumPy grid) like any sos-nav world."""

from __future__ import annotations

import math

import numpy as np

from sos_safety import InputError, Pose2D, Shape

from .base import PlanarNavEnv
from .occupancy_map import OccupancyMap
from .worlds import World


class MapEnv(PlanarNavEnv):
    """A planar robot crosses a static map the user gives, from ``start`` to ``goal``.

    ## Description
    The obstacles are the occupied cells of ``occupancy_map`` (an :class:`envs.OccupancyMap`,
    or the path of a ``.png`` / ``.npy`` file read with ``resolution`` and ``origin``; see
    :mod:`envs.occupancy_map` for the image conventions), built as boxes in PyBullet. The global
    path is the straight line from ``start`` to ``goal`` (or ``path``) and the local planner
    replans around what the lidar sees with Jump Point Search, as in the forest. Everything
    else (observation, action, reward, info, episode end) is :class:`envs.ForestEnv`'s.

    ## Arguments
    ``occupancy_map``, ``resolution`` (m per cell, needed for a file), ``origin`` (m, lower-left
    corner, default (0, 0)), ``start`` and ``goal`` (world ``(x, y, yaw)``), ``path`` (optional
    ``(K, 2)`` global path), ``threshold`` and ``negate`` (PNG reading), and every argument of
    :class:`envs.ForestEnv` except the forest parameters.

    Raises :class:`~sos_safety.InputError` for a bad map, a resolution that is not a positive
    number, a start or goal outside the map, and (at ``reset``) a start inside an obstacle.
    """

    validate_start = True

    def __init__(
        self,
        *,
        occupancy_map: OccupancyMap | str,
        start,
        goal,
        resolution: float | None = None,
        origin=(0.0, 0.0),
        path=None,
        threshold: float = 0.5,
        negate: bool = False,
        robot: str | Shape = "rectangle",
        **kwargs,
    ):
        if isinstance(occupancy_map, OccupancyMap):
            grid = occupancy_map
        else:
            if resolution is None:
                raise InputError("a map file needs its resolution (metres per cell)")
            options = {"threshold": threshold, "negate": negate} if str(occupancy_map).lower().endswith(".png") else {}
            grid = OccupancyMap.load(occupancy_map, resolution, origin, **options)
        start, goal = Pose2D.coerce(start, "start"), Pose2D.coerce(goal, "goal")
        for name, pose in (("start", start), ("goal", goal)):
            if not grid.contains(pose.translation)[0]:
                raise InputError(
                    f"{name} ({pose.x:.3f}, {pose.y:.3f}) is outside the map, which spans x {grid.bounds[:2]} and "
                    f"y {grid.bounds[2:]} m: check the resolution ({grid.resolution} m per cell) and the origin"
                )
        if path is None:
            path = np.array([start.translation, goal.translation])
        path = np.asarray(path, dtype=float)
        if path.ndim != 2 or path.shape[1] != 2 or len(path) < 2 or not np.all(np.isfinite(path)):
            raise InputError(f"path must be a finite (K >= 2, 2) array, got shape {path.shape}")
        super().__init__(robot=robot, **kwargs)
        self.occupancy_map = grid
        distance = float(math.hypot(*(goal.translation - start.translation)))
        self._world = World(grid.to_world_map(), start, goal, path, {"cells": grid.shape, "distance": distance})

    def _make_world(self, rng: np.random.Generator) -> World:
        return self._world
