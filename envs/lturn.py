"""``SOSNav/LTurn-v0``: the paper's L-turn corridor."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from sos_safety import Shape

from .base import MOVER_RADIUS, MOVER_SPEED, PlanarNavEnv
from .faults import Faults
from .worlds import World, lturn_world


class LTurnEnv(PlanarNavEnv):
    """A planar robot drives round a 90-degree corner of a narrow corridor.

    ## Description
    The robot (any sos_safety shape) starts 0.6 m into a corridor along +x facing +x; the goal
    configuration lies 0.6 m before the end of the second leg, along +y, facing +y. With the
    default ``corridor_width`` of 0.68 m the 0.63 m x 0.3 m rectangle plus the free-region margins
    (0.69 m) cannot travel the second leg sideways, so it has to rotate to get round. As in the
    paper there is no local path: the reference is the goal configuration itself
    (``info["reference"]`` is the goal in the body frame), and the free region is seeded towards
    it. The corridor centreline is kept as ``info["local_path"]`` for the progress reward and the
    tracking metric.

    ## Action Space, Observation Space, Rewards, Episode End
    As :class:`envs.ForestEnv`.

    ## Arguments
    ``corridor_width`` (m, default 0.68), ``first_leg`` and ``second_leg`` (m, default 3.0), and
    every argument of :class:`envs.ForestEnv` except the forest parameters.
    """

    uses_planner = False

    def __init__(
        self,
        *,
        robot: str | Shape = "rectangle",
        corridor_width: float = 0.68,
        first_leg: float = 3.0,
        second_leg: float = 3.0,
        control_rate: float = 50.0,
        v_max: float = 0.5,
        omega_max: float = 1.0,
        lidar_beams: int = 360,
        lidar_fov: float = 2.0 * math.pi,
        lidar_range: float = 5.0,
        lidar_noise: float = 0.0,
        region_margin: float = 0.03,
        goal_tolerance: float = 0.2,
        goal_yaw_tolerance: float = 0.35,
        terminate_on_collision: bool = False,
        faults: Faults | Mapping | None = None,
        movers: int = 0,
        mover_speed: float = MOVER_SPEED,
        mover_radius: float = MOVER_RADIUS,
        obstacle_memory: bool = True,
        memory_age: float = 2.0,
        physics: str = "bullet",
        render_mode: str | None = None,
    ):
        super().__init__(
            robot=robot,
            control_rate=control_rate,
            v_max=v_max,
            omega_max=omega_max,
            lidar_beams=lidar_beams,
            lidar_fov=lidar_fov,
            lidar_range=lidar_range,
            lidar_noise=lidar_noise,
            region_margin=region_margin,
            goal_tolerance=goal_tolerance,
            goal_yaw_tolerance=goal_yaw_tolerance,
            terminate_on_collision=terminate_on_collision,
            faults=faults,
            movers=movers,
            mover_speed=mover_speed,
            mover_radius=mover_radius,
            obstacle_memory=obstacle_memory,
            memory_age=memory_age,
            physics=physics,
            render_mode=render_mode,
        )
        self._world = lturn_world(corridor_width, first_leg, second_leg)  # validates the options

    def _make_world(self, rng: np.random.Generator) -> World:
        return self._world
