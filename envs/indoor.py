"""``SOSNav/IndoorA1-v0``: the URDF Unitree A1 walks through a cluttered 3 m x 12 m room."""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping

import numpy as np
import pybullet as p
import pybullet_data

from sos_safety import ConfigError, Polygon, Pose2D, Shape, se2_exp, se2_log
from sos_safety.geometry import wrap_angle

from .a1 import A1Robot, A1State, TwistTrackingController
from .a1.body import BodyGeometry, link_names, reach_bound
from .a1.disturbances import PushSchedule, apply_payload, set_ground_friction
from .base import MOVER_RADIUS, MOVER_SPEED, ContactCheck, PlanarNavEnv, Segment
from .faults import Faults
from .options import check_number
from .scene import ROBOT_GROUP
from .worlds import World, indoor_world

logger = logging.getLogger(__name__)

#: Simulated seconds the stand-up may take before reset gives up.
STAND_UP_TIMEOUT = 3.0
#: Simulated seconds of standing still after the stand-up, before the first step.
SETTLE_TIME = 0.3
#: The default footprint ``robot="a1"``, as ``(front, rear, half_width)``, m, on the trunk's planar
#: frame: the rectangle ``[-rear, front] x [-half_width, half_width]``. It covers every point of
#: every A1 link, measured at every physics step of walks at constant commands over the whole
#: action box, of commands switched at random and of the SOS tracker's room crossings, with at
#: least 1.5 cm to spare (``scripts/a1_footprint_coverage.py``, docs/results/a1_footprint_coverage.md).
#: The rear knees set the rear side, the toes of steps at full lateral speed the width.
A1_FOOTPRINT_EXTENTS = (0.35, 0.41, 0.31)


def a1_footprint() -> Polygon:
    """The footprint polygon of :data:`A1_FOOTPRINT_EXTENTS` (counter-clockwise)."""
    front, rear, half_width = A1_FOOTPRINT_EXTENTS
    return Polygon([[front, half_width], [-rear, half_width], [-rear, -half_width], [front, -half_width]])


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

    The robot geometry that the safety controller, the free region, the room's route check and the
    footprint check use is the ``robot`` footprint, placed at the trunk's planar pose (the trunk
    link origin and heading). The default, ``"a1"`` (:func:`a1_footprint`), is the rectangle from
    0.41 m behind to 0.35 m ahead of the trunk origin, 0.62 m wide: it covers every link of the
    walking A1 with at least 1.5 cm to spare (``scripts/a1_footprint_coverage.py``). The paper's
    0.63 m x 0.3 m ``"rectangle"`` covers the trunk but not the rear knees (7.5 cm behind it) nor
    the toes (up to 14 cm beside it). The lidar sits on the trunk and ignores the robot's own links.

    ## Contacts
    Contacts are judged on the true body: every link of the URDF A1 (trunk, imu, hips, shoulders,
    thighs, calves, toes) against every obstacle of the room (walls and boxes; never the floor,
    never the footprint prism).

    * **Every physics step** of the control period: the contact manifold Bullet built in that step
      (``p.getContactPoints``, computed on the configuration the step started from). A point at
      distance <= 0 is a contact; the distances it holds (Bullet keeps only pairs closer than
      about 1 mm) also lower the period's clearance.
    * **At the end of the period**: the smallest link-obstacle distance by ``p.getClosestPoints``,
      exact (up to Bullet's ~1 mm collision margins). Only obstacles the body's reach bound does
      not rule out are queried, nearest first, each bounded by the best distance so far.

    All ``substeps + 1`` configurations of a period are therefore checked, which leaves only a
    contact that begins and ends between two physics steps: a link's geometry moves at most
    6.7 mm in one physics step (measured at every step of the coverage walks, abrupt command
    switches included; 6.3 mm at constant commands), so such a contact is shallower than half
    that, 3.4 mm. Links also collide physically with the obstacles, so they cannot pass through
    one (the thinnest, the calf, is 16 mm thick).

    ``info["collision"]`` / ``info["collisions"]`` count contact onsets of the links,
    ``info["clearance"]`` is the period's smallest link-obstacle distance (the distances at both
    ends of the period and every contact distance in between; negative: ``info["penetration"]``)
    and ``info["body_contact_links"]`` names the links in contact during the step (sorted; ``()``
    without contact). The footprint prism is checked as the kinematic robots are, by conservative
    advancement along the SE(2) motion that joins the period's walked start and end poses, and
    reported as ``info["footprint_collision"]``, ``info["footprint_collisions"]`` and
    ``info["footprint_clearance"]``: the geometry the controllers certify. Cost per control step
    (2-core Xeon): about 30 us to read the ten contact manifolds and 60 us for the closest-point
    query, some 1.5 % of a step.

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

    ## Faults
    The legged faults of :class:`envs.Faults` act on the physics (:mod:`envs.a1.disturbances`)
    and are not announced to the gait controller:

    * ``payload``: kg added to the trunk when the room is built, spread like the trunk's own mass
      (same centre of mass, moments of inertia scaled). The controller's load estimate
      (:class:`envs.a1.TwistTrackingController`, "Unknown load") finds it within about a second
      from the trunk's sag;
    * ``friction``: the foot-floor friction coefficient: the floor's lateral friction is set so
      that its product with the toes' (how Bullet combines the two) is ``friction``. The stance
      force QP keeps every foot force inside a friction pyramid of 0.4;
    * ``push``: N s, horizontal impulses on the trunk's centre of mass in a uniformly random
      direction, at exponential intervals of mean ``push_interval`` s, all drawn from
      ``np_random`` (:class:`envs.a1.disturbances.PushSchedule`), each one physics step's force.
      Pushes start once the robot walks: never during the stand-up and settle of ``reset``.

    Measured (``scripts/a1_push_displacement.py``, docs/results/a1_push_displacement.md): a
    3 N s push changes the robot's velocity by 0.24 m/s (0.17 m/s with a 5 kg payload), and the
    trot, which cannot brake sideways on a diagonal support, catches it only with its next
    steps: within ``command_horizon`` the trunk's planar pose ends up to 8.1 cm (5.6 cm with
    5 kg) away from where the unpushed walk takes it. The steps that catch a push also reach
    further: under pushes every 0.5 s and commands switched at random, a toe reached 2.1 cm
    ahead of the ``"a1"`` footprint (which covers the unpushed walks with 1.5 cm to spare).

    ## Info
    Everything :class:`envs.ForestEnv` reports (contacts as in "Contacts" above), plus
    ``body_contact_links``, ``fell`` (this step), ``falls`` (0 or 1),
    ``trunk_height`` (m), ``roll``, ``pitch`` (rad), ``measured_twist`` (the simulator's trunk
    velocity in the heading frame and yaw rate, averaged over the control period) and
    ``sim_time`` (s since the episode began walking) and ``motion_error`` (m: distance between the
    pose the commanded twist would reach and the pose walked, plus the footprint radius times the
    heading difference; the deviation that the free region's margin has to absorb) and ``pushes``
    (the ``push`` faults delivered so far this episode; see "Faults").

    ## Arguments
    Those of :class:`envs.ForestEnv` except the forest's, plus:

    | argument | default | meaning |
    |---|---|---|
    | ``robot`` | ``"a1"`` | the footprint: ``"a1"`` (:func:`a1_footprint`), a name of ``envs.robots`` or a shape |
    | ``length``, ``width`` | 12, 3 | room size, m |
    | ``n_obstacles`` | (6, 10) | range of the number of boxes |
    | ``box_size`` | (0.2, 0.7) | range of box side lengths, m |
    | ``physics_rate`` | 500 | physics steps per second (a multiple of ``control_rate``, >= 500) |
    | ``fall_height``, ``fall_tilt`` | 0.18, 0.5 | fall thresholds, m and rad |
    | ``command_horizon`` | 0.25 | s each command must stay safe when held (read by ``SafetyFilter``, |
    |  |  | ``SOSTrackerAgent``: the walking robot's braking time, see below) |
    | ``command_margin`` | 0.025 | m commands keep from every region face (the trot's sway, see below) |
    | ``world_seed`` | None | fix the room (else drawn from the reset seed) |
    | ``faults`` | None | :class:`envs.Faults` or a dict; besides the sensor and actuation faults, |
    |  |  | the legged ``push``, ``push_interval``, ``payload``, ``friction`` (see "Faults") |
    """

    legged = True

    def __init__(
        self,
        *,
        robot: str | Shape = "a1",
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
        faults: Faults | Mapping | None = None,
        movers: int = 0,
        mover_speed: float = MOVER_SPEED,
        mover_radius: float = MOVER_RADIUS,
        obstacle_memory: bool = True,
        memory_age: float = 2.0,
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
            robot=a1_footprint() if isinstance(robot, str) and robot == "a1" else robot,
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
        self._check_mover_speed()  # again, now with the walking robot's horizon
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
        # The true body's contact bookkeeping (class docs, "Contacts"): polled after every
        # physics step of a control period, judged at the period's end.
        self._watch_contacts = False
        self._step_min_distance = math.inf
        self._step_contact_links: set[int] = set()
        self._body_clearance = math.inf
        self._contact_links: tuple[str, ...] = ()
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
        self.floor_id = p.loadURDF(f"{pybullet_data.getDataPath()}/plane.urdf", physicsClientId=c)
        self.a1 = A1Robot(c)
        self._link_names = link_names(c, self.a1.body)
        self._obstacles = frozenset(int(k) for k in self._scene.obstacle_ids)  # not the floor, not the prism
        # No point of the A1 is ever farther than this from the trunk origin (any joint angles).
        self._body_reach = reach_bound(BodyGeometry.of(c, self.a1.body))
        # Lidar rays skip the robot group; the A1 still collides with the floor and obstacles.
        for link in range(-1, p.getNumJoints(self.a1.body, physicsClientId=c)):
            p.setCollisionFilterGroupMask(self.a1.body, link, ROBOT_GROUP, -1, physicsClientId=c)
            # The footprint prism is collision geometry for the checks only: never a contact.
            p.setCollisionFilterPair(self.a1.body, self._scene.robot_id, link, -1, 0, physicsClientId=c)
        self.gait = TwistTrackingController(self.a1, dt=self.physics_dt)
        # The legged faults (class docs, "Faults"): the controller keeps the URDF mass model.
        faults = self.faults
        apply_payload(c, self.a1.body, faults.payload)
        if faults.friction is not None:
            set_ground_friction(c, self.floor_id, self.a1.body, faults.friction, self.a1.toe_link_ids)
        self._push_schedule = PushSchedule(faults.push, faults.push_interval)
        self._pushing, self._push_time = False, 0.0

    def _place_robot(self, start: Pose2D) -> Pose2D:
        self.a1.reset(position=(start.x, start.y), yaw=start.yaw)
        self.gait.reset()
        self.gait.set_command(0.0, 0.0, 0.0)
        self.falls, self._fell, self.sim_time = 0, False, 0.0
        self._measured = np.zeros(3)
        self._motion_error = 0.0
        self._pushing, self._push_time = False, 0.0  # no push before the robot stands and settles
        self._push_schedule.reset(self.np_random)  # draws nothing without pushes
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
        self._pushing = True  # every later physics step is a walking one (_advance)
        return pose

    def _advance(self, segments: list[Segment]) -> Pose2D:
        self._step_min_distance, self._step_contact_links = math.inf, set()
        if self.falls:  # down since reset: nothing to walk with
            return self.pose
        planned = self.pose
        for twist, duration in segments:
            planned = planned.compose(se2_exp(twist, duration))
        # The gait's command changes at the physics step where each piece begins.
        switches = np.round(np.cumsum([0.0] + [d for _, d in segments[:-1]]) / self.physics_dt).astype(int)
        commands = {int(k): twist for k, (twist, _) in zip(switches, segments, strict=True)}
        measured = np.zeros(3)
        self._watch_contacts = True
        for k in range(self.substeps):
            if k in commands:
                self.gait.set_command(*commands[k])
            self._physics_step()
            st = self.a1.read_state()
            measured += (st.velocity_yaw[0], st.velocity_yaw[1], st.omega_world[2])
        self._watch_contacts = False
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

    def _judge_contact(self, start: Pose2D, segments: list[Segment]) -> ContactCheck:
        """The A1's links against the obstacles over the control period just walked, and the
        footprint prism along the walked planar motion (class docs, "Contacts")."""
        # The footprint moves with the trunk, not with the command: advance it on the SE(2) motion
        # that joins the walked start and end poses in one control period. (Movers are judged on
        # the footprint, which covers every link; a mover contact is at fault when the trunk moves.)
        walked = se2_log(self.pose.relative_to(start)) / self.control_dt
        footprint = super()._judge_contact(start, [(walked, self.control_dt)])
        end, end_links = self._body_end_clearance()
        lowest = min(self._body_clearance, self._step_min_distance, end)
        self._body_clearance = end
        self._contact_links = self._names(self._step_contact_links | end_links)
        end_mover = self._mover_clearance(self.pose, self.time)
        return ContactCheck(
            min(lowest, footprint.mover_clearance),
            lowest <= 0.0 or footprint.mover_touching,
            min(end, end_mover),
            footprint.footprint_clearance,
            footprint.footprint_touching,
            footprint.footprint_end_touching,
            mover_clearance=footprint.mover_clearance,
            mover_touching=footprint.mover_touching,
            at_fault_touching=lowest <= 0.0 or footprint.at_fault_mover_touching,
            at_fault_end_touching=end <= 0.0 or footprint.at_fault_mover_end_touching,
        )

    def _judge_contact_at_rest(self) -> ContactCheck:
        """The standing A1's links and the footprint prism where they are after the stand-up."""
        footprint = super()._judge_contact_at_rest()
        end, links = self._body_end_clearance()
        self._body_clearance = end
        self._contact_links = self._names(links)
        return ContactCheck(
            end,
            end <= 0.0,
            end,
            footprint.footprint_clearance,
            footprint.footprint_touching,
            footprint.footprint_end_touching,
            at_fault_touching=end <= 0.0,
            at_fault_end_touching=end <= 0.0,
        )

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
            "body_contact_links": self._contact_links,
            "pushes": self._push_schedule.count,
        }

    # ------------------------------------------------------------------------------------------
    def _physics_step(self) -> None:
        self.gait.step()
        c = self._scene.client
        if self._pushing:
            force = self._push_schedule.due(self._push_time, self.physics_dt)
            self._push_time += self.physics_dt
            if force is not None:  # one step's force carrying the impulse; Bullet clears it after the step
                com = p.getBasePositionAndOrientation(self.a1.body, physicsClientId=c)[0]
                p.applyExternalForce(self.a1.body, -1, force.tolist(), com, flags=p.WORLD_FRAME, physicsClientId=c)
        p.stepSimulation(physicsClientId=c)
        if self._watch_contacts:
            # The contact manifold Bullet built in this step (on the configuration the step
            # started from): the A1-obstacle points closer than about 1 mm. Reading it is nearly
            # free; a distance <= 0 is a contact. The floor is not an obstacle.
            for pt in p.getContactPoints(bodyA=self.a1.body, physicsClientId=c):
                if pt[2] in self._obstacles:
                    d = pt[8]
                    self._step_min_distance = min(self._step_min_distance, d)
                    if d <= 0.0:
                        self._step_contact_links.add(pt[3])

    def _body_end_clearance(self) -> tuple[float, set[int]]:
        """Smallest distance from any A1 link to any obstacle now, and the links in contact
        (:meth:`envs.scene.BulletScene.body_clearance` from the trunk origin, which lies inside
        the trunk, with the body's guaranteed reach bound)."""
        return self._scene.body_clearance(self.a1.body, self.pose.translation, self._body_reach)

    def _names(self, links: set[int]) -> tuple[str, ...]:
        return tuple(sorted(self._link_names[k] for k in links))

    @staticmethod
    def _trunk_pose(st: A1State) -> Pose2D:
        return Pose2D(*st.planar_pose)

    def _has_fallen(self, st: A1State) -> bool:
        return bool(
            st.position[2] < self.fall_height or abs(st.rpy[0]) > self.fall_tilt or abs(st.rpy[1]) > self.fall_tilt
        )
