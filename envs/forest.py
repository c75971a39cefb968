"""``SOSNav/Forest-v0``: the paper's 8 m x 36 m forest, regenerated from the seed."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from sos_safety import Shape

from .base import MOVER_RADIUS, MOVER_SPEED, PlanarNavEnv
from .faults import Faults
from .worlds import World, check_forest_options, forest_world


class ForestEnv(PlanarNavEnv):
    """A planar robot crosses a forest whose trees grow denser towards the goal.

    ## Description
    An ``width`` x ``length`` area (8 m x 36 m by default) with walls on its boundary and trees
    (cylinders of radius ``tree_radius``) whose density rises linearly from ``density[0]`` to
    ``density[1]`` trees per square metre along the path; no two obstacles are closer than
    ``min_gap`` (the narrowest passage, 0.4 m). Every forest is checked to have a
    collision-free route for the configured robot (a configuration-space search, see
    :func:`envs.route.find_route`) and is redrawn otherwise. A new forest is drawn from the seed
    at every ``reset`` unless ``world_seed`` fixes one. The robot starts at ``(1, width/2)`` facing
    +x, the goal is ``(length - 1, width/2)``; the global path is the straight line between them.
    Each step, a local planner puts a lookahead reference on the global path, or on a Jump Point
    Search path around what the lidar sees when the global path is blocked (see
    :mod:`envs.local_planner`), and the free region is extracted from the scan around the robot
    towards that reference (:mod:`envs.free_region`).

    The robot is a kinematic planar body: the action, a body twist, is held for one control
    period and integrated exactly on SE(2). Its PyBullet geometry is a prism over its footprint.
    Contact is judged on the whole motion of each step, not only where it ends: PyBullet
    closest-point distances along the constant-twist motion by conservative advancement
    (:meth:`envs.base.PlanarNavEnv._judge_contact`), so that any penetration deeper than
    :data:`envs.base.CONTACT_TOLERANCE` (1 mm) at any instant is found, at any control rate;
    collisions are counted once per contact onset.

    ## Action Space
    ``Box(3)``, the body twist ``(v_x, v_y, omega_z)`` in m/s, m/s, rad/s, bounded by
    ``[-v_max, v_max]^2 x [-omega_max, omega_max]``. Actions outside the box are clipped
    component-wise to it; NaN or inf raise :class:`sos_safety.InputError`.

    ## Observation Space
    ``Box(n_beams + 11)``, float32:

    | index | observation | unit |
    |---|---|---|
    | ``0 .. n-1`` | lidar range of beam ``k`` at body angle ``-pi + 2 pi k / n`` (``lidar_range``: no return) | m |
    | ``n, n+1`` | local reference position in the body frame | m |
    | ``n+2, n+3`` | cos, sin of the local reference heading in the body frame | - |
    | ``n+4, n+5`` | goal position in the body frame | m |
    | ``n+6, n+7`` | cos, sin of the goal heading in the body frame | - |
    | ``n+8 .. n+10`` | the twist applied in the last step | m/s, rad/s |

    ## Rewards
    ``progress_weight * (advance along the global path, m) - collision_penalty * (contact onset)
    - time_penalty * dt + goal_bonus * (goal reached)``; each term is in ``info["reward_terms"]``.

    ## Episode End
    ``terminated`` when the robot is within ``goal_tolerance`` metres and ``goal_yaw_tolerance``
    radians of the goal, or at a contact onset if ``terminate_on_collision``. Truncation by the
    registered ``max_episode_steps`` (300 s at 50 Hz).

    ## Info
    ``pose`` (world ``Pose2D``), ``reference`` (local reference in the body frame, ``Pose2D``),
    ``reference_world``, ``goal``, ``free_region`` (``sos_safety.Polytope`` in the body frame,
    pulled in by the margin), ``free_region_status`` (``"ok"``, ``"last_valid"`` or ``"invalid"``),
    ``local_path`` (world polyline), ``collision`` (contact onset during this step's motion),
    ``collisions`` (count so far), ``clearance`` (m, the smallest distance to any obstacle over the
    step's motion, negative in contact), ``penetration`` (m, the deepest penetration during the
    step, 0 without contact), ``footprint_collision``, ``footprint_collisions`` and
    ``footprint_clearance`` (the same for the footprint prism the controllers certify: here the
    body itself; the A1 has legs outside it), ``progress``,
    ``distance_to_goal``, ``reward_terms``, ``timings`` (seconds: lidar, planning, free_region,
    collision), ``is_success``, ``replanned``, ``stalled``, ``planner_reference`` (the local
    planner's reference, world frame), ``odometry_pose`` (the pose the robot believes, from its
    odometry; ``reference``, ``goal`` and ``free_region`` are relative to it), ``at_fault_collision``,
    ``at_fault_collisions`` (contacts with static obstacles, and with movers while the robot moves),
    ``mover_collision``, ``mover_collisions``, ``movers`` (``(N, 5)``: x, y, radius, vx, vy),
    ``commands_in_flight`` (the ``(twist, seconds)`` pieces still to execute before a command
    given now takes effect), ``scan_age`` (s since the newest scan used was taken) and
    ``memory_points``. ``reset()`` returns the same keys.

    ## Faults and moving obstacles
    See :mod:`envs.faults`. The lidar is cast from the true pose with the movers where they are;
    the scan the robot gets is corrupted, late and sparse as declared and fused into the obstacle
    memory (:mod:`envs.obstacle_memory`), which builds the free region with the room each point
    needs until the end of the command being chosen (``command_latency`` plus one control
    period). The twist executes late and off as declared; contacts are judged along the motion
    actually executed.

    ## External references and reset options
    ``env.unwrapped.set_reference(pose_world)`` makes ``pose_world`` the reference (and the free
    region's seed) from the next observation on; ``None`` returns to the planner's. ``reset``
    takes ``options={"start": pose, "goal": pose, "path": (K, 2) array}`` to override the world's
    start, goal and global path (the trajectory runner, :mod:`sos_nav.tracking`, uses both).

    ## Arguments
    | argument | default | meaning |
    |---|---|---|
    | ``robot`` | ``"rectangle"`` | a name from ``envs.robots.ROBOT_NAMES`` or any ``sos_safety.Shape`` |
    | ``control_rate`` | 50 | control steps per second (``control_dt = 1 / control_rate``), >= 1 Hz |
    | ``v_max``, ``omega_max`` | 0.5, 1.0 | action bounds, m/s and rad/s |
    | ``lidar_beams``, ``lidar_fov`` | 360, 2 pi | number of beams, field of view (rad) |
    | ``lidar_range``, ``lidar_noise`` | 5, 0 | range (m), std of Gaussian range noise (m) |
    | ``region_margin`` | 0.03 | m each region face keeps from each lidar point, plus half the beam spacing there |
    |  |  | and three standard deviations of ``lidar_noise`` (``env.unwrapped.effective_margin``) |
    | ``lookahead`` | 1.0 | distance of the local reference along the local path, m |
    | ``plan_clearance`` | 0.1 | m more than the robot needs that replanning first keeps from obstacles (then 0) |
    | ``goal_tolerance``, ``goal_yaw_tolerance`` | 0.2, 0.35 | success tolerances, m and rad |
    | ``terminate_on_collision`` | False | end the episode at the first contact |
    | ``progress_weight``, ``collision_penalty``, ``time_penalty``, ``goal_bonus`` | 1, 10, 0.1, 10 | reward weights |
    | ``length``, ``width`` | 36, 8 | forest size, m |
    | ``density`` | (0.1, 0.6) | trees per m^2 at the start and the goal end |
    | ``tree_radius`` | (0.1, 0.25) | range of trunk radii, m |
    | ``min_gap`` | 0.4 | narrowest passage between obstacles, m |
    | ``faults`` | None | a dict or :class:`envs.Faults`: sensor, timing, actuation faults |
    | ``movers``, ``mover_speed``, ``mover_radius`` | 0, 0.8, 0.25 | people walking random paths (:mod:`envs.movers`) |
    | ``obstacle_memory``, ``memory_age`` | True, 2.0 | fuse recent scans (:mod:`envs.obstacle_memory`), for up to s |
    | ``global_path`` | ``"straight"`` | the global path: the start-goal line (the paper's), or ``"route"``, a |
    |  |  | footprint-aware route on the true map (:mod:`envs.global_planner`) |
    | ``world_seed`` | None | fix the forest (else drawn from the reset seed) |
    | ``physics`` | ``"bullet"`` | contacts and lidar by PyBullet, or ``"analytic"``: closed form, no physics client |
    |  |  | (:mod:`envs.analytic_scene`, :mod:`envs.raycast`: same bodies, exact ranges; Bullet's are within 1 cm) |
    | ``render_mode`` | None | ``"rgb_array"`` (top-down image) or ``"human"`` (PyBullet GUI) |
    """

    def __init__(
        self,
        *,
        robot: str | Shape = "rectangle",
        control_rate: float = 50.0,
        v_max: float = 0.5,
        omega_max: float = 1.0,
        lidar_beams: int = 360,
        lidar_fov: float = 2.0 * math.pi,
        lidar_range: float = 5.0,
        lidar_noise: float = 0.0,
        region_margin: float = 0.03,
        lookahead: float = 1.0,
        plan_clearance: float = 0.1,
        goal_tolerance: float = 0.2,
        goal_yaw_tolerance: float = 0.35,
        terminate_on_collision: bool = False,
        progress_weight: float = 1.0,
        collision_penalty: float = 10.0,
        time_penalty: float = 0.1,
        goal_bonus: float = 10.0,
        faults: Faults | Mapping | None = None,
        movers: int = 0,
        mover_speed: float = MOVER_SPEED,
        mover_radius: float = MOVER_RADIUS,
        obstacle_memory: bool = True,
        memory_age: float = 2.0,
        global_path: str = "straight",
        length: float = 36.0,
        width: float = 8.0,
        density: tuple[float, float] = (0.1, 0.6),
        tree_radius: tuple[float, float] = (0.1, 0.25),
        min_gap: float = 0.4,
        world_seed: int | None = None,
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
            lookahead=lookahead,
            plan_clearance=plan_clearance,
            goal_tolerance=goal_tolerance,
            goal_yaw_tolerance=goal_yaw_tolerance,
            terminate_on_collision=terminate_on_collision,
            progress_weight=progress_weight,
            collision_penalty=collision_penalty,
            time_penalty=time_penalty,
            goal_bonus=goal_bonus,
            faults=faults,
            movers=movers,
            mover_speed=mover_speed,
            mover_radius=mover_radius,
            obstacle_memory=obstacle_memory,
            memory_age=memory_age,
            global_path=global_path,
            physics=physics,
            render_mode=render_mode,
        )
        self._set_world_seed(world_seed)
        self._forest_options = {
            "length": length,
            "width": width,
            "density": tuple(density),
            "tree_radius": tuple(tree_radius),
            "min_gap": min_gap,
            "route_clearance": self.effective_margin + 0.02,
        }
        check_forest_options(**self._forest_options)  # a bad option fails at construction

    def _make_world(self, rng: np.random.Generator) -> World:
        return self._seeded_world(rng, lambda g: forest_world(g, self.robot, **self._forest_options))
