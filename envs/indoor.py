"""``SOSNav/IndoorA1-v0``: the URDF Unitree A1 walks through a cluttered 3 m x 12 m room."""

from __future__ import annotations

import logging
import math

import numpy as np
import pybullet as p
import pybullet_data

from sos_safety import ConfigError, Pose2D, Shape, se2_exp
from sos_safety.geometry import wrap_angle

from .a1 import A1Robot, A1State, TwistTrackingController
from .base import PlanarNavEnv
from .options import check_number
from .scene import ROBOT_GROUP
from .worlds import World, indoor_world

logger = logging.getLogger(__name__)

#: Simulated seconds the stand-up may take before reset gives up.
STAND_UP_TIMEOUT = 3.0
#: Simulated seconds of standing still after the stand-up, before the first step.
SETTLE_TIME = 0.3


class IndoorA1Env(PlanarNavEnv):
    """The paper's real-robot experiment in simulation: an A1 quadruped with a 360-degree lidar
    crosses a room with randomly placed boxes.

    ## Description
    A ``width`` x ``length`` room (3 m x 12 m by default) with walls and ``n_obstacles`` boxes of
    random size and yaw (:func:`envs.worlds.indoor_world`), redrawn until a configuration-space
    search finds a collision-free route for the robot footprint. The A1 (``a1/a1.urdf`` from
    pybullet_data) starts crouched at ``(0.8, width / 2)`` facing +x, stands up through its joint
    torques during ``reset`` and walks on :class:`envs.a1.TwistTrackingController`, a trot gait
    whose command is the action. Physics runs at ``physics_rate`` (500 Hz), ``physics_rate /
    control_rate`` physics steps per action. After ``reset`` nothing but joint torques moves
    the robot: no force, velocity or pose is applied to its base.

    The robot geometry that the safety controller, the free region and the collision check use
    is the ``robot`` footprint (the 0.63 m x 0.3 m rectangle by default, which covers the A1's
    trunk and legs), placed at the trunk's planar pose every step: collisions are PyBullet
    closest-point distances <= 0 between that prism and the obstacles. The lidar sits on the
    trunk and ignores the robot's own links.

    A walking robot does not change its velocity within one control period: it lags the
    command by about 0.1-0.15 s and walks up to 2 cm off the commanded step
    (``info["motion_error"]``). A command certified for one period only would let it run at full
    speed to within a step of an obstacle and then be unable to stop. ``command_horizon``
    (0.25 s) asks the controllers built from this env (:func:`sos_safety.wrappers.config_for_env`)
    to certify each command held for that long, the whole swept motion, so the robot always keeps
    room to brake. The trot also sways the trunk sideways by about +-0.1 m/s around the command
    at the gait frequency; ``command_margin`` (2.5 cm) asks them to keep that much from every face
    of the free region (:class:`agents.SOSTrackerAgent` drops it for a step when nothing moving
    keeps it). Without it the sway carried the footprint into a box corner on one room in ten:
    the region's margin, capped at the robot's own clearance once the robot is closer than it,
    followed the creeping trunk down.

    ## Action Space
    ``Box(3)``, the commanded body twist ``(v_x, v_y, omega_z)`` in the heading frame, bounded by
    ``[-v_max, v_max]^2 x [-omega_max, omega_max]``; clipped component-wise to the box, NaN or inf
    raise :class:`sos_safety.InputError`.

    ## Observation Space, Rewards
    As :class:`envs.ForestEnv` (lidar ranges, local reference, goal, last commanded twist;
    progress, collision, time and goal terms).

    ## Episode End
    ``terminated`` at the goal (``goal_tolerance``, ``goal_yaw_tolerance``), at a contact onset if
    ``terminate_on_collision``, and at a fall: trunk below ``fall_height`` or ``|roll|`` or
    ``|pitch|`` above ``fall_tilt``. Truncation by the registered ``max_episode_steps`` (120 s).

    ## Info
    Everything :class:`envs.ForestEnv` reports, plus ``fell`` (this step), ``falls`` (0 or 1),
    ``trunk_height`` (m), ``roll``, ``pitch`` (rad), ``measured_twist`` (the simulator's trunk
    velocity in the heading frame and yaw rate, averaged over the control period) and
    ``sim_time`` (s since the episode began walking) and ``motion_error`` (m: distance between the
    pose the commanded twist would reach and the pose walked, plus the footprint radius times the
    heading difference; the deviation that the free region's margin has to absorb).

    ## Arguments
    Those of :class:`envs.ForestEnv` except the forest's, plus:

    | argument | default | meaning |
    |---|---|---|
    | ``length``, ``width`` | 12, 3 | room size, m |
    | ``n_obstacles`` | (6, 10) | range of the number of boxes |
    | ``box_size`` | (0.2, 0.7) | range of box side lengths, m |
    | ``physics_rate`` | 500 | physics steps per second (a multiple of ``control_rate``, >= 500) |
    | ``fall_height``, ``fall_tilt`` | 0.18, 0.5 | fall thresholds, m and rad |
    | ``command_horizon`` | 0.25 | s each command must stay safe when held (read by ``SafetyFilter``, |
    |  |  | ``SOSTrackerAgent``: the walking robot's braking time, see below) |
    | ``command_margin`` | 0.025 | m commands keep from every region face (the trot's sway, see below) |
    | ``world_seed`` | None | fix the room (else drawn from the reset seed) |
    """

    def __init__(
        self,
        *,
        robot: str | Shape = "rectangle",
        control_rate: float = 50.0,
        physics_rate: float = 500.0,
        v_max: float = 0.5,
        omega_max: float = 1.0,
        lidar_beams: int = 360,
        lidar_fov: float = 2.0 * math.pi,
        lidar_range: float = 5.0,
        lidar_noise: float = 0.0,
        region_margin: float = 0.03,
        lookahead: float = 1.0,
        plan_clearance: float = 0.1,
        goal_tolerance: float = 0.3,
        goal_yaw_tolerance: float = 0.5,
        terminate_on_collision: bool = False,
        progress_weight: float = 1.0,
        collision_penalty: float = 10.0,
        time_penalty: float = 0.1,
        goal_bonus: float = 10.0,
        length: float = 12.0,
        width: float = 3.0,
        n_obstacles: tuple[int, int] = (6, 10),
        box_size: tuple[float, float] = (0.2, 0.7),
        fall_height: float = 0.18,
        fall_tilt: float = 0.5,
        command_horizon: float = 0.25,
        command_margin: float = 0.025,
        world_seed: int | None = None,
        render_mode: str | None = None,
    ):
        physics_rate = check_number("physics_rate", physics_rate)
        substeps = physics_rate / check_number("control_rate", control_rate)
        if physics_rate < 500 or abs(substeps - round(substeps)) > 1e-9:
            raise ConfigError(
                f"physics_rate must be >= 500 Hz and a whole multiple of control_rate, got {physics_rate} "
                f"and {control_rate}"
            )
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
            render_mode=render_mode,
        )
        self._set_world_seed(world_seed)
        self.physics_dt = 1.0 / physics_rate
        self.substeps = int(round(substeps))
        self.fall_height = check_number("fall_height", fall_height)
        self.fall_tilt = check_number("fall_tilt", fall_tilt)
        self.command_horizon = check_number("command_horizon", command_horizon)
        self.command_margin = check_number("command_margin", command_margin, allow_zero=True)
        if self.command_horizon < self.control_dt:
            raise ConfigError(
                f"command_horizon must be at least control_dt = {self.control_dt} s, got {command_horizon}"
            )
        self._room_options = {
            "length": length,
            "width": width,
            "n_obstacles": tuple(n_obstacles),
            "box_size": tuple(box_size),
            "route_clearance": self.effective_margin + 0.02,
        }
        self.a1: A1Robot | None = None
        self.gait: TwistTrackingController | None = None
        self.falls = 0
        self.sim_time = 0.0
        self._fell = False
        self._measured = np.zeros(3)
        self._motion_error = 0.0
        # A bad room option fails at construction: draw one room with a throwaway generator.
        indoor_world(np.random.default_rng(0), self.robot, **self._room_options)

    def _make_world(self, rng: np.random.Generator) -> World:
        return self._seeded_world(rng, lambda g: indoor_world(g, self.robot, **self._room_options))

    # ------------------------------------------------------------------------------------------
    # PlanarNavEnv hooks
    # ------------------------------------------------------------------------------------------
    def _on_build(self) -> None:
        c = self._scene.client
        p.setGravity(0.0, 0.0, -9.81, physicsClientId=c)
        p.setPhysicsEngineParameter(fixedTimeStep=self.physics_dt, physicsClientId=c)
        p.loadURDF(f"{pybullet_data.getDataPath()}/plane.urdf", physicsClientId=c)
        self.a1 = A1Robot(c)
        # Lidar rays skip the robot group; the A1 still collides with the floor and obstacles.
        for link in range(-1, p.getNumJoints(self.a1.body, physicsClientId=c)):
            p.setCollisionFilterGroupMask(self.a1.body, link, ROBOT_GROUP, -1, physicsClientId=c)
            # The footprint prism is collision geometry for the checks only: never a contact.
            p.setCollisionFilterPair(self.a1.body, self._scene.robot_id, link, -1, 0, physicsClientId=c)
        self.gait = TwistTrackingController(self.a1, dt=self.physics_dt)

    def _place_robot(self, start: Pose2D) -> Pose2D:
        self.a1.reset(position=(start.x, start.y), yaw=start.yaw)
        self.gait.reset()
        self.gait.set_command(0.0, 0.0, 0.0)
        self.falls, self._fell, self.sim_time = 0, False, 0.0
        self._measured = np.zeros(3)
        self._motion_error = 0.0
        t = 0.0
        while self.gait.standing_up and t < STAND_UP_TIMEOUT:
            self._physics_step()
            t += self.physics_dt
        for _ in range(int(round(SETTLE_TIME / self.physics_dt))):
            self._physics_step()
        self._state = self.a1.read_state()
        if self._has_fallen(self._state):  # reported, and the first step ends the episode
            logger.warning("the A1 is down after standing up at reset")
            self._fell, self.falls = True, 1
        pose = self._trunk_pose(self._state)
        self._scene.set_robot_pose(pose)  # the footprint prism: collision geometry, not the A1
        return pose

    def _advance(self, action: np.ndarray) -> Pose2D:
        if self.falls:  # down since reset: nothing to walk with
            return self.pose
        planned = self.pose.compose(se2_exp(action, self.control_dt))
        self.gait.set_command(*action)
        measured = np.zeros(3)
        for _ in range(self.substeps):
            self._physics_step()
            st = self.a1.read_state()
            measured += (st.velocity_yaw[0], st.velocity_yaw[1], st.omega_world[2])
        self._state = st  # the state after the period: fall check, pose and info all read it
        self._measured = measured / self.substeps
        self.sim_time += self.substeps * self.physics_dt
        self._fell = self._has_fallen(st) and self.falls == 0
        self.falls += int(self._fell)
        pose = self._trunk_pose(st)
        self._scene.set_robot_pose(pose)
        # How far the walked step is from the commanded one: what the free region's margin absorbs.
        self._motion_error = math.hypot(pose.x - planned.x, pose.y - planned.y) + self.robot.radius * abs(
            wrap_angle(pose.yaw - planned.yaw)
        )
        return pose

    def _failed(self) -> bool:
        return self._fell

    def _robot_info(self) -> dict:
        st = self._state
        return {
            "fell": bool(self._fell),
            "falls": self.falls,
            "trunk_height": float(st.position[2]),
            "roll": float(st.rpy[0]),
            "pitch": float(st.rpy[1]),
            "measured_twist": self._measured.copy(),
            "sim_time": self.sim_time,
            "motion_error": self._motion_error,
        }

    # ------------------------------------------------------------------------------------------
    def _physics_step(self) -> None:
        self.gait.step()
        p.stepSimulation(physicsClientId=self._scene.client)

    @staticmethod
    def _trunk_pose(st: A1State) -> Pose2D:
        return Pose2D(float(st.origin[0]), float(st.origin[1]), float(st.rpy[2]))

    def _has_fallen(self, st: A1State) -> bool:
        return bool(
            st.position[2] < self.fall_height or abs(st.rpy[0]) > self.fall_tilt or abs(st.rpy[1]) > self.fall_tilt
        )
