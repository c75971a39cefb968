"""``SOSNav/Map-v0``: navigate a user's occupancy map (PNG or NumPy grid) like any sos-nav world."""

from __future__ import annotations

import math

import numpy as np

from sos_safety import InputError, Pose2D, Shape

from .base import PlanarNavEnv
from .global_planner import RouteMap, check_goal
from .occupancy_map import OccupancyMap
from .worlds import World


class MapEnv(PlanarNavEnv):
    """A planar robot crosses a static map the user gives, from ``start`` to ``goal``.

    ## Description
    The obstacles are the occupied cells of ``occupancy_map`` (an :class:`envs.OccupancyMap`,
    the path of a ``.png`` / ``.pgm`` / ``.npy`` file read with ``resolution`` and ``origin``, or
    a ROS ``map_server`` ``.yaml``; see :mod:`envs.occupancy_map` for the conventions), built as
    boxes in PyBullet. The global path is a footprint-aware route on the map
    (:mod:`envs.global_planner`: through doors at the robot's real size), unless ``path`` gives
    one or ``global_path="straight"`` asks for the start-goal line; the local planner replans
    around what the lidar sees with Jump Point Search, as in the forest. Everything else
    (observation, action, reward, info, episode end) is :class:`envs.ForestEnv`'s.

    ## Arguments
    ``occupancy_map``, ``resolution`` (m per cell, needed for an image or array file),
    ``origin`` (m, lower-left corner, default (0, 0); a ``.yaml`` gives both), ``start`` and
    ``goal`` (world ``(x, y, yaw)``), ``path`` (optional ``(K, 2)`` global path),
    ``global_path`` (``"route"``, or ``"straight"``), ``threshold`` and ``negate`` (image reading),
    and every argument of :class:`envs.ForestEnv` except the forest parameters.

    Raises :class:`~sos_safety.InputError` for a bad map, a resolution that is not a positive
    number, a start or goal outside the map, a goal inside an obstacle,
    :class:`envs.global_planner.NoRouteError` (an InputError) when the robot cannot get from
    start to goal (naming the narrowest passage and the robot's width), and (at ``reset``) a
    start inside an obstacle.
    """

    validate_start = True
    visible_reference = True

    def __init__(
        self,
        *,
        occupancy_map: OccupancyMap | str,
        start,
        goal,
        resolution: float | None = None,
        origin=None,
        path=None,
        threshold: float = 0.5,
        negate: bool = False,
        robot: str | Shape = "rectangle",
        global_path: str = "route",
        **kwargs,
    ):
        if isinstance(occupancy_map, OccupancyMap):
            grid = occupancy_map
        else:
            suffix = str(occupancy_map).lower().rsplit(".", 1)[-1]
            options = {"threshold": threshold, "negate": negate} if suffix in ("png", "pgm") else {}
            grid = OccupancyMap.load(occupancy_map, resolution, origin, **options)
        start, goal = Pose2D.coerce(start, "start"), Pose2D.coerce(goal, "goal")
        for name, pose in (("start", start), ("goal", goal)):
            if not grid.contains(pose.translation)[0]:
                raise InputError(
                    f"{name} ({pose.x:.3f}, {pose.y:.3f}) is outside the map, which spans x {grid.bounds[:2]} and "
                    f"y {grid.bounds[2:]} m: check the resolution ({grid.resolution} m per cell) and the origin"
                )
        super().__init__(robot=robot, global_path=global_path, **kwargs)
        world_map = grid.to_world_map()
        if path is None:
            # Planned here, before PyBullet builds the map: a goal in furniture or a door too
            # narrow for this robot is refused at once, with the reason (NoRouteError).
            if global_path == "route":
                path = RouteMap(world_map, self.robot).route(start.translation, goal.translation).path
            else:
                check_goal(world_map, goal)
                path = np.array([start.translation, goal.translation])
        path = np.asarray(path, dtype=float)
        if path.ndim != 2 or path.shape[1] != 2 or len(path) < 2 or not np.all(np.isfinite(path)):
            raise InputError(f"path must be a finite (K >= 2, 2) array, got shape {path.shape}")
        self.occupancy_map = grid
        distance = float(math.hypot(*(goal.translation - start.translation)))
        self._world = World(world_map, start, goal, path, {"cells": grid.shape, "distance": distance})
        self._routes[(id(world_map), *start.translation, *goal.translation)] = (world_map, path)

    def _make_world(self, rng: np.random.Generator) -> World:
        return self._world
