"""The shared planar navigation environment: PyBullet scene, kinematic robot, lidar, free region,
local reference, reward, metrics data and rendering.

Subclasses provide the world (:meth:`PlanarNavEnv._make_world`) and whether a local planner
follows a global path (:attr:`PlanarNavEnv.uses_planner`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable, Mapping
from typing import ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sos_safety import ConfigError, InputError, Pose2D, Shape, se2_exp, se2_log
from sos_safety.geometry import wrap_angle

from .analytic_scene import AnalyticMoverBodies, AnalyticScene
from .fault_injection import CommandPipeline, PendingScan, ScanStream, corrupt_scan, scale_segments
from .faults import Faults
from .free_region import FreeRegion, FreeRegionExtractor
from .global_planner import plan_route
from .lidar import Lidar, LidarScan
from .local_planner import LocalPlanner
from .movers import MoverBodies, Movers, polygon_circle_distance
from .obstacle_memory import FusedPoints, ObstacleMemory
from .options import check_action, check_number
from .raycast import AnalyticLidar
from .rendering import TopDownRenderer
from .robots import footprint_polygon, inscribed_radius, make_robot
from .scene import ROBOT_GROUP, BulletScene
from .worlds import World

logger = logging.getLogger(__name__)

#: Contacts are judged on the whole motion of a step to this depth, metres: a penetration of the
#: true body deeper than this at any instant between two control steps is never missed.
CONTACT_TOLERANCE = 1e-3
#: Lowest ``control_rate`` (Hz). The contact check holds at any rate (it subdivides the step);
#: below this the lidar and the local planner's one-lookahead reference lose their meaning.
MIN_CONTROL_RATE = 1.0
#: How the global path is made when a world or a reset gives none: the straight line from start
#: to goal (the paper's forest protocol), or a footprint-aware route (:mod:`envs.global_planner`).
GLOBAL_PATHS = ("straight", "route")
#: Contact and lidar backends: PyBullet (``BulletScene``, ``rayTestBatch``), or closed form
#: (:mod:`envs.analytic_scene`, :mod:`envs.raycast`; no physics client, same bodies and margins).
PHYSICS = ("bullet", "analytic")
#: Defaults of the moving obstacles (people): radius, m; speed bound, m/s.
MOVER_RADIUS = 0.25
MOVER_SPEED = 0.8
#: A mover may cover at most this much (m) between what the robot last saw and the end of the
#: command it chooses: the obstacle memory forgets points whose inflation passes it.
MAX_MOVER_INFLATION = 0.5
#: The robot counts as moving (for at-fault contacts) when some point of it moves faster, m/s.
MOVING_SPEED = 1e-6

#: Env classes that have warned about movers faster than the robot (once each per process).
_WARNED_FAST_MOVERS: set[type] = set()

#: A piece of executed motion: the body twist and how long it is held, s.
Segment = tuple[np.ndarray, float]


def reward_weights(progress_weight: float, collision_penalty: float, time_penalty: float, goal_bonus: float) -> dict:
    """The validated weights of the sos-nav reward (every env's ``## Rewards``)."""
    return {
        "progress": check_number("progress_weight", progress_weight, allow_zero=True),
        "collision": check_number("collision_penalty", collision_penalty, allow_zero=True),
        "time": check_number("time_penalty", time_penalty, allow_zero=True),
        "goal": check_number("goal_bonus", goal_bonus, allow_zero=True),
    }


def reward_terms(weights: dict, advance: float, onset: bool, dt: float, reached: bool) -> dict:
    """``progress_weight * advance - collision_penalty * onset - time_penalty * dt + goal_bonus * reached``,
    term by term (``info["reward_terms"]``)."""
    return {
        "progress": weights["progress"] * advance,
        "collision": -weights["collision"] * float(onset),
        "time": -weights["time"] * dt,
        "goal": weights["goal"] * float(reached),
    }


@dataclasses.dataclass(frozen=True)
class ContactCheck:
    """How one control step's motion met the world (the true world, not the robot's belief).

    Attributes:
        clearance: smallest distance, over the whole step, from the robot's true body to the
            nearest obstacle (m; <= 0 means contact, ``-clearance`` the penetration depth).
        touching: the true body touched an obstacle at some instant of the step.
        end_clearance: the true body's clearance at the end of the step (m).
        footprint_clearance: the footprint prism's smallest clearance over the step (the geometry
            the controllers certify); equal to ``clearance`` where the footprint is the body
            (kinematic robots).
        footprint_touching: the footprint prism touched an obstacle during the step.
        footprint_end_touching: the footprint prism is in contact at the end of the step.
        mover_clearance: the footprint's smallest distance to any mover over the step (m).
        mover_touching: the robot touched a moving obstacle during the step.
        at_fault_touching: a contact the robot is responsible for: any contact with a static
            obstacle, or with a mover at an instant when the robot was moving.
        at_fault_end_touching: such a contact holds at the end of the step.
        at_fault_mover_touching, at_fault_mover_end_touching: the same for movers only.
    """

    clearance: float
    touching: bool
    end_clearance: float
    footprint_clearance: float
    footprint_touching: bool
    footprint_end_touching: bool
    mover_clearance: float = math.inf
    mover_touching: bool = False
    at_fault_touching: bool = False
    at_fault_end_touching: bool = False
    at_fault_mover_touching: bool = False
    at_fault_mover_end_touching: bool = False

    @property
    def end_touching(self) -> bool:
        """The true body is in contact at the end of the step."""
        return self.end_clearance <= 0.0

    @property
    def penetration(self) -> float:
        """Deepest penetration of the true body during the step, m (0 without contact)."""
        return max(0.0, -self.clearance)


class StageTimings(Mapping):
    """Seconds spent per stage of the step (``lidar``, ``planning``, ``free_region``, ``collision``).

    A read-only mapping. These are wall-clock measurements of the machine, not part of the
    episode, so two ``StageTimings`` compare equal when they time the same stages: determinism
    checks (Gymnasium's ``check_env``, replay tests) then compare episodes, not machine load.
    """

    __slots__ = ("_values",)

    def __init__(self, **values: float):
        self._values = values

    def __getitem__(self, key: str) -> float:
        return self._values[key]

    def __iter__(self):
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, StageTimings) and self._values.keys() == other._values.keys()

    __hash__ = None

    def __repr__(self) -> str:
        return "StageTimings(" + ", ".join(f"{k}={1e3 * v:.3f} ms" for k, v in self._values.items()) + ")"


class PlanarNavEnv(gym.Env):
    """Base class of the planar sos-nav worlds (see :class:`envs.ForestEnv` for the full docs)."""

    metadata: ClassVar[dict] = {"render_modes": ["human", "rgb_array"], "render_fps": 50}
    uses_planner: ClassVar[bool] = True
    #: Check at every reset that the start pose is collision-free (worlds the user draws).
    validate_start: ClassVar[bool] = False
    #: A legged robot: the legged faults (push, payload, friction) apply.
    legged: ClassVar[bool] = False
    #: The local reference stays in line of sight (:class:`envs.local_planner.LocalPlanner`): on
    #: for drawn maps with doors; off in the generated worlds, which keep the paper's protocol.
    visible_reference: ClassVar[bool] = False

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
        physics: str = "bullet",
        render_mode: str | None = None,
    ):
        super().__init__()
        if physics not in PHYSICS:
            raise ConfigError(f"physics must be one of {', '.join(PHYSICS)}, got {physics!r}")
        if physics == "analytic" and render_mode == "human":
            raise ConfigError("physics='analytic' has no window: use render_mode='rgb_array' or physics='bullet'")
        self.physics = physics
        self.robot: Shape = make_robot(robot)
        self.control_rate = check_number("control_rate", control_rate)
        if self.control_rate < MIN_CONTROL_RATE:
            raise ConfigError(f"control_rate must be >= {MIN_CONTROL_RATE:g} Hz, got {control_rate!r}")
        self.control_dt = 1.0 / self.control_rate
        self.v_max = check_number("v_max", v_max)
        self.omega_max = check_number("omega_max", omega_max)
        if self.omega_max * self.control_dt >= math.pi:
            raise ConfigError(
                f"omega_max / control_rate must be below pi (a step turns less than half a turn), got "
                f"{omega_max!r} rad/s at {control_rate!r} Hz"
            )
        self.region_margin = check_number("region_margin", region_margin, allow_zero=True)
        self.lookahead = check_number("lookahead", lookahead)
        self.plan_clearance = check_number("plan_clearance", plan_clearance, allow_zero=True)
        if global_path not in GLOBAL_PATHS:
            raise ConfigError(f"global_path must be one of {', '.join(GLOBAL_PATHS)}, got {global_path!r}")
        self.global_path = global_path
        self._routes: dict = {}  # (world, start, goal) -> routed path, for fixed maps
        self.goal_tolerance = check_number("goal_tolerance", goal_tolerance)
        self.goal_yaw_tolerance = check_number("goal_yaw_tolerance", goal_yaw_tolerance)
        self.terminate_on_collision = bool(terminate_on_collision)
        self.reward_weights = reward_weights(progress_weight, collision_penalty, time_penalty, goal_bonus)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}"
            )
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": int(round(self.control_rate))}
        self.faults = Faults.coerce(faults)
        self.faults.check_for(control_rate=self.control_rate, legged=self.legged)
        if not isinstance(movers, int) or isinstance(movers, bool) or movers < 0:
            raise ConfigError(f"movers must be an integer >= 0, got {movers!r}")
        self.n_movers = movers
        self.mover_speed = check_number("mover_speed", mover_speed)
        self.mover_radius = check_number("mover_radius", mover_radius)
        self.obstacle_memory = bool(obstacle_memory)
        self.memory_age = check_number("memory_age", memory_age)
        # What the robot's stack assumes (the declared bounds): moving obstacles are as fast as
        # the env says; a static world otherwise. Checked before a physics client exists.
        self.assumed_mover_speed = self.mover_speed if self.n_movers else 0.0
        self._check_mover_speed()

        if physics == "analytic":
            self._lidar = AnalyticLidar(
                n_beams=lidar_beams, fov=lidar_fov, max_range=lidar_range, noise_std=lidar_noise
            )
            self._scene = AnalyticScene(self._lidar)
        else:
            self._scene = BulletScene(gui=render_mode == "human")
            try:
                self._lidar = Lidar(
                    self._scene.client,
                    n_beams=lidar_beams,
                    fov=lidar_fov,
                    max_range=lidar_range,
                    noise_std=lidar_noise,
                    ignore_group=ROBOT_GROUP,
                )
            except ConfigError:
                self._scene.close()  # do not leak the physics client of a rejected configuration
                raise
        self.lidar_range = self._lidar.max_range
        f = self.faults
        # Range noise can put a return behind the true surface: the faces keep three standard
        # deviations more (of the lidar's noise and the declared fault noise together), and a
        # positive range bias (returns too far) as much again. The region's box reaches 2 m beyond
        # the seed (less for short lidars).
        noise_band = 3.0 * math.hypot(self._lidar.noise_std, f.range_noise) + max(f.range_bias, 0.0)
        self.effective_margin = self.region_margin + noise_band
        lidar_noise = noise_band / 3.0
        self._extractor = FreeRegionExtractor(
            self.robot,
            margin=self.effective_margin,
            noise_floor=3.0 * lidar_noise,
            beam_spacing=self._lidar.beam_spacing,
            max_range=self.lidar_range,
            seed_length=min(1.5, 0.5 * self.lidar_range),
            box_margin=max(min(2.0, 0.6 * self.lidar_range, self.lidar_range - self.robot.radius - 0.2), 0.1),
        )
        self._footprint = footprint_polygon(self.robot)
        self._inscribed = inscribed_radius(self.robot)
        # The collision prism's circumradius: no point of it moves faster than |v| + |w| r.
        self._prism_radius = float(np.linalg.norm(self._footprint, axis=1).max())

        self._memory = ObstacleMemory(
            beam_angles=self._lidar.angles,
            beam_spacing=self._lidar.beam_spacing,
            max_range=self.lidar_range,
            full_circle=math.isclose(self._lidar.fov, 2.0 * math.pi),
            max_age=self.memory_age,
            mover_speed=self.assumed_mover_speed,
            max_inflation=MAX_MOVER_INFLATION,
            odometry_error=f.odometry_noise,
            range_tolerance=0.01 + 3.0 * math.hypot(self._lidar.noise_std, f.range_noise) + abs(f.range_bias),
            trust_empty_scans=f.scan_blackout == 0.0 or not self.obstacle_memory,
            trust_no_returns=f.beam_dropout == 0.0 and f.scan_blackout == 0.0,
        )
        self._scans = ScanStream(f.scan_period(self.control_dt), f.scan_latency)
        self._commands = CommandPipeline(f.command_latency)
        self._movers: Movers | None = None
        self._mover_bodies: MoverBodies | None = None

        n = lidar_beams
        big = 1e3
        low = np.concatenate(
            [np.zeros(n), [-big, -big, -1, -1, -big, -big, -1, -1], [-self.v_max, -self.v_max, -self.omega_max]]
        )
        high = np.concatenate(
            [np.full(n, self.lidar_range), [big, big, 1, 1, big, big, 1, 1], [self.v_max, self.v_max, self.omega_max]]
        )
        self.observation_space = spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        self.action_space = spaces.Box(
            np.array([-self.v_max, -self.v_max, -self.omega_max], dtype=np.float32),
            np.array([self.v_max, self.v_max, self.omega_max], dtype=np.float32),
            dtype=np.float32,
        )
        self.world: World | None = None
        self._external_reference: Pose2D | None = None
        self._planner: LocalPlanner | None = None
        self._renderer: TopDownRenderer | None = None
        self._built_world: World | None = None

    # ------------------------------------------------------------------------------------------
    # Subclass hooks
    # ------------------------------------------------------------------------------------------
    def _make_world(self, rng: np.random.Generator) -> World:
        raise NotImplementedError

    def _set_world_seed(self, world_seed: int | None) -> None:
        """Validate and keep ``world_seed``: with one, every reset gets the same world."""
        if world_seed is not None and (not isinstance(world_seed, int) or isinstance(world_seed, bool)):
            raise ConfigError(f"world_seed must be an integer or None, got {world_seed!r}")
        self.world_seed = world_seed
        self._fixed_world: World | None = None

    def _seeded_world(self, rng: np.random.Generator, draw: Callable[[np.random.Generator], World]) -> World:
        """``draw(rng)``, or with ``world_seed`` the one world drawn from that seed (kept)."""
        if self.world_seed is None:
            return draw(rng)
        if self._fixed_world is None:
            self._fixed_world = draw(np.random.default_rng(self.world_seed))
        return self._fixed_world

    def _on_build(self) -> None:
        """Called after the scene is built for a new world (subclasses add bodies here)."""

    def _place_robot(self, start: Pose2D) -> Pose2D:
        """Put the robot at ``start`` for a new episode; returns its pose."""
        self._scene.set_robot_pose(start)
        return start

    def _advance(self, segments: list[Segment]) -> Pose2D:
        """Execute one control period of motion, the body twists ``segments`` (``(twist,
        seconds)`` pieces: the command in flight, then the new one; see :mod:`envs.faults`);
        returns the new world pose. The kinematic robot moves exactly on SE(2)."""
        pose = self.pose
        for twist, duration in segments:
            pose = pose.compose(se2_exp(twist, duration))
        self._scene.set_robot_pose(pose)
        return pose

    def _judge_contact(self, start: Pose2D, segments: list[Segment]) -> ContactCheck:
        """Contact of the true body over the motion of the step just taken, from ``start``
        (the pose before the step) along the executed ``segments`` (constant body twists held
        for their durations; one for the whole period without command latency).

        The kinematic robot's body is its prism, moved exactly on SE(2). Conservative
        advancement: at a pose with clearance ``c`` no point of the prism can reach an obstacle
        before the gap has closed by ``c``, and no point moves faster than ``|v| + |omega| r``
        (``r`` the prism's circumradius) while no mover moves faster than its speed bound, so
        the next pose checked is ``c / (|v| + |omega| r + v_mover)`` later (at least
        ``CONTACT_TOLERANCE`` worth of motion). Hence a contact deeper than
        :data:`CONTACT_TOLERANCE` at any instant of the step is found, at any control rate; in
        the open it costs the one query at the end pose that an end-pose check costs. A contact
        with a mover is the robot's fault when the robot moves at that instant.
        """
        scene, radius = self._scene, self.robot.radius
        mover_speed = self._movers.max_speed if self._movers is not None else 0.0
        c = self._clearance
        lowest, touching, t0 = c, c <= 0.0, self.time - self.control_dt
        mover_touch = at_fault = mover_fault = False
        lowest_mover = math.inf
        pose, elapsed = start, 0.0
        for twist, duration in segments:
            own = float(np.hypot(twist[0], twist[1]) + abs(twist[2]) * self._prism_radius)
            speed, moving = own + mover_speed, own > MOVING_SPEED
            t = 0.0
            while speed > 0.0:
                t += max(c, CONTACT_TOLERANCE) / speed
                if t >= duration:
                    break
                at = pose.compose(se2_exp(twist, t))
                scene.set_robot_pose(at)
                c_static = scene.clearance(at, radius)
                c_mover = self._mover_clearance(at, t0 + elapsed + t)
                c = min(c_static, c_mover)
                lowest, lowest_mover = min(lowest, c), min(lowest_mover, c_mover)
                touching = touching or c <= 0.0
                mover_touch = mover_touch or c_mover <= 0.0
                mover_fault = mover_fault or (moving and c_mover <= 0.0)
                at_fault = at_fault or c_static <= 0.0
            pose = pose.compose(se2_exp(twist, duration))
            elapsed += duration
        scene.set_robot_pose(self.pose)
        end_static = scene.clearance(self.pose, radius)
        end_mover = self._mover_clearance(self.pose, self.time)
        end = min(end_static, end_mover)
        moving_now = bool(segments) and float(np.abs(segments[-1][0]).max()) > MOVING_SPEED
        end_mover_fault = moving_now and end_mover <= 0.0
        end_fault = end_static <= 0.0 or end_mover_fault
        mover_fault = mover_fault or end_mover_fault
        lowest, lowest_mover = min(lowest, end), min(lowest_mover, end_mover)
        touching = touching or end <= 0.0
        self._clearance = end
        return ContactCheck(
            lowest,
            touching,
            end,
            lowest,
            touching,
            end <= 0.0,
            mover_clearance=lowest_mover,
            mover_touching=mover_touch or end_mover <= 0.0,
            at_fault_touching=at_fault or end_fault or mover_fault,
            at_fault_end_touching=end_fault,
            at_fault_mover_touching=mover_fault,
            at_fault_mover_end_touching=end_mover_fault,
        )

    def _mover_clearance(self, pose: Pose2D, t: float) -> float:
        """Distance from the footprint at ``pose`` to the nearest mover at time ``t`` (inf without)."""
        if self._movers is None:
            return math.inf
        state = self._movers.state(max(t, 0.0))
        return float(polygon_circle_distance(pose.transform(self._footprint), state[:, :2], state[:, 2]).min())

    def _judge_contact_at_rest(self) -> ContactCheck:
        """Contact of the true body where it stands now (``reset``)."""
        c_static = self._scene.clearance(self.pose, self.robot.radius)
        c_mover = self._mover_clearance(self.pose, self.time)
        c = min(c_static, c_mover)
        self._clearance = c
        return ContactCheck(
            c, c <= 0.0, c, c, c <= 0.0, c <= 0.0, c_mover, c_mover <= 0.0, c_static <= 0.0, c_static <= 0.0
        )

    @property
    def command_time(self) -> float:
        """Seconds from the moment a command is given to the end of the motion it must keep safe:
        the command latency plus the certified horizon (``command_horizon`` where the robot has
        one, else one control period)."""
        return self.faults.command_latency + max(float(getattr(self, "command_horizon", 0.0)), self.control_dt)

    def _check_mover_speed(self) -> None:
        """Reject a mover speed the stack cannot certify against; warn where it is legitimate but
        the guarantee is only passive."""
        if not self.n_movers:
            return
        f = self.faults
        # Between the newest scan's moment and the end of the command chosen on it.
        exposure = f.scan_latency + f.scan_period(self.control_dt) + self.command_time
        reach = self.mover_speed * exposure
        if reach > MAX_MOVER_INFLATION:
            raise ConfigError(
                f"mover_speed = {self.mover_speed:g} m/s: a mover covers {reach:.2f} m between a scan and the end "
                f"of the command chosen on it ({exposure:.3f} s of scan latency, scan period, command latency and "
                f"horizon), more than the {MAX_MOVER_INFLATION} m the obstacle memory allows; the robot could never "
                "certify a motion. Lower mover_speed or the latencies, or raise the scan rate."
            )
        if self.mover_speed > self.v_max and type(self) not in _WARNED_FAST_MOVERS:
            _WARNED_FAST_MOVERS.add(type(self))  # once per env class: not at every env of a sweep
            logger.warning(
                "mover_speed %.2f m/s is above the robot's v_max %.2f m/s: movers can catch the robot. What is "
                "guaranteed is passive safety (no contact while the robot moves), not that none walks into it.",
                self.mover_speed,
                self.v_max,
            )

    def _failed(self) -> bool:
        """An episode-ending failure of the robot itself (a fall); never for kinematic robots."""
        return False

    def _robot_info(self) -> dict:
        """Extra ``info`` entries about the robot's own state."""
        return {}

    # ------------------------------------------------------------------------------------------
    # Gymnasium API
    # ------------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode in a new world (or the fixed one).

        ``options`` may override the world's ``"start"`` and ``"goal"`` poses and its global
        ``"path"`` (``(K, 2)``, world frame; the straight line from start to goal by default when
        either pose is given); a start that puts the robot inside an obstacle raises
        :class:`~sos_safety.InputError`.
        """
        super().reset(seed=seed)
        world = self._make_world(self.np_random)
        if world is not self._built_world:
            self._scene.build(world.map, self.robot)
            self._scene_generation = getattr(self, "_scene_generation", 0) + 1  # bodies were cleared
            self._on_build()
            self._built_world = world
            self._renderer = None
        world = self._with_options(world, options)
        if self.global_path == "route" and not (options and "path" in options):
            world = dataclasses.replace(world, path=self._routed_path(world))
        self.world = world
        self.time = 0.0
        self._start_movers(world)
        self.pose = self._place_robot(world.start)
        self.odom_pose = self.pose  # odometry starts at the true start pose
        t0 = time.perf_counter()
        contact = self._judge_contact_at_rest()
        t_collision = time.perf_counter() - t0
        if (self.validate_start or (options and "start" in options)) and contact.footprint_clearance <= 0.0:
            raise InputError(
                f"start pose ({world.start.x:.3f}, {world.start.y:.3f}, {world.start.yaw:.3f}) puts the robot "
                f"inside an obstacle (clearance {contact.footprint_clearance:.3f} m)"
            )
        self.twist = np.zeros(3)
        self.collisions = 0
        self.footprint_collisions = 0
        self.at_fault_collisions = 0
        self.mover_collisions = 0
        self._in_contact = contact.end_touching
        self._footprint_in_contact = contact.footprint_end_touching
        self._at_fault_in_contact = contact.at_fault_end_touching
        self.steps = 0
        self.trajectory = [self.pose.translation]
        self._extractor.reset()
        self._memory.reset()
        self._scans.reset()
        self._commands.reset()
        self._scan: LidarScan | None = None  # the last scan delivered
        self._planner = LocalPlanner(
            world.path,
            world.goal,
            inflation=self._inscribed + self.effective_margin,
            robot_radius=self.robot.radius,
            sensor_range=self.lidar_range,
            control_dt=self.control_dt,
            lookahead=self.lookahead,
            block_radius=self._inscribed,
            prefer_clearance=self.plan_clearance,
            visible_reference=self.visible_reference,
        )
        self._progress = self._planner.progress(self.pose.translation)
        obs, info = self._sense(
            contact=contact,
            onsets=(False, False, False, False),
            terms=dict.fromkeys(("progress", "collision", "time", "goal"), 0.0),
            t_collision=t_collision,
        )
        return obs, info

    def _start_movers(self, world: World) -> None:
        """Draw the movers' paths for this episode and create their bodies (after a build)."""
        if not self.n_movers:
            return
        keep_out = [(world.start.x, world.start.y, self._prism_radius + 1.0)]
        self._movers = Movers(
            world.map,
            self.n_movers,
            self.mover_speed,
            radius=self.mover_radius,
            keep_out=keep_out,
            rng=self.np_random,
        )
        if self._mover_bodies is None or self._mover_bodies_built != self._scene_generation:
            if self.physics == "analytic":
                self._mover_bodies = AnalyticMoverBodies(self._lidar, self.n_movers, self.mover_radius)
            else:
                self._mover_bodies = MoverBodies(
                    self._scene.client, self.n_movers, self.mover_radius, gui=self._scene.gui
                )
            self._mover_bodies_built = self._scene_generation
        self._mover_bodies.set_positions(self._movers.positions(0.0))

    def set_reference(self, reference: Pose2D | None) -> None:
        """Use ``reference`` (world frame) as ``info["reference"]`` from the next observation on.

        The free region is then seeded towards it. ``None`` returns to the env's own reference
        (the local planner's lookahead point, or the goal). The planner keeps running either way,
        and its reference stays available as ``info["planner_reference"]`` (world frame). The
        setting survives ``reset``.
        """
        self._external_reference = None if reference is None else Pose2D.coerce(reference, "reference")

    def _routed_path(self, world: World) -> np.ndarray:
        """The footprint-aware global path (:mod:`envs.global_planner`), kept per world and pose pair."""
        key = (id(world.map), *world.start.translation, *world.goal.translation)
        if key not in self._routes:
            if len(self._routes) > 8:  # generated worlds: one per episode, keep few
                self._routes.clear()
            route = plan_route(world.map, self.robot, world.start.translation, world.goal.translation)
            self._routes[key] = (world.map, route.path)  # the map is kept so that its id stays unique
        return self._routes[key][1]

    def _with_options(self, world: World, options: dict | None) -> World:
        if not options:
            return world
        unknown = set(options) - {"start", "goal", "path"}
        if unknown:
            raise InputError(f"unknown reset options {sorted(unknown)}; known: goal, path, start")
        start = Pose2D.coerce(options.get("start", world.start), "options['start']")
        goal = Pose2D.coerce(options.get("goal", world.goal), "options['goal']")
        if "path" in options:
            path = np.asarray(options["path"], dtype=float)
            if path.ndim != 2 or path.shape[1] != 2 or len(path) < 2 or not np.all(np.isfinite(path)):
                raise InputError(f"options['path'] must be a finite (K >= 2, 2) array, got shape {path.shape}")
        elif "start" in options or "goal" in options:
            path = np.array([start.translation, goal.translation])
        else:
            path = world.path
        return dataclasses.replace(world, start=start, goal=goal, path=path)

    def step(self, action):
        return self._step_observe(self._step_act(action))

    def _step_act(self, action) -> dict:
        """The first half of :meth:`step`: validate ``action``, move, judge contact, reward terms.
        Returns what :meth:`_step_observe` needs (the vector env casts the lidar between them)."""
        return self._step_contact(self._step_move(action))

    def _step_move(self, action) -> tuple[Pose2D, list[Segment]]:
        """Validate ``action`` and execute it; returns the pose before and the executed motion."""
        if self.world is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = check_action(action, 3, "(vx, vy, wz)")
        # Documented clipping rule: each component is clipped to the action box independently.
        a = np.clip(a, self.action_space.low, self.action_space.high)
        self.twist = a
        start = self.pose
        # What the robot really does this period: the command in flight first (command
        # latency), each piece off by the twist error.
        segments = self._commands.segments(self.time, a, self.control_dt)
        segments = scale_segments(segments, self.faults.twist_error, self.np_random)
        self.pose = self._advance(segments)
        self.time += self.control_dt
        self.steps += 1
        self.trajectory.append(self.pose.translation)
        self._update_odometry(start)
        return start, segments

    def _step_contact(self, moved: tuple[Pose2D, list[Segment]]) -> dict:
        """Judge contact along the motion just executed, count onsets, reward terms."""
        start, segments = moved
        # Contact onsets: a contact during this step's motion that did not carry over from the
        # end of the previous step. Judged on the true body; the footprint prism's separately.
        t0 = time.perf_counter()
        contact = self._judge_contact(start, segments)
        t_collision = time.perf_counter() - t0
        onset = contact.touching and not self._in_contact
        footprint_onset = contact.footprint_touching and not self._footprint_in_contact
        at_fault_onset = contact.at_fault_touching and not self._at_fault_in_contact
        mover_onset = onset and contact.mover_touching
        self._in_contact = contact.end_touching
        self._footprint_in_contact = contact.footprint_end_touching
        self._at_fault_in_contact = contact.at_fault_end_touching
        self.collisions += int(onset)
        self.footprint_collisions += int(footprint_onset)
        self.at_fault_collisions += int(at_fault_onset)
        self.mover_collisions += int(mover_onset)

        progress = self._planner.progress(self.pose.translation)
        reached = self._goal_reached()
        terms = reward_terms(self.reward_weights, progress - self._progress, onset, self.control_dt, reached)
        self._progress = progress
        return {
            "contact": contact,
            "onsets": (onset, footprint_onset, at_fault_onset, mover_onset),
            "terms": terms,
            "t_collision": t_collision,
            "reached": reached,
        }

    def _step_observe(self, acted: dict, fused: FusedPoints | None = None):
        """The second half of :meth:`step`: sense, plan, extract the free region, end the episode?
        (``fused``: this step's scans fused and the memory queried already, by the vector env.)"""
        reached, onset, terms = acted["reached"], acted["onsets"][0], acted["terms"]
        obs, info = self._sense(**acted, fused=fused)
        terminated = reached or (self.terminate_on_collision and onset) or self._failed()
        if self.render_mode == "human":
            self.render()
        return obs, float(sum(terms.values())), terminated, False, info

    def _scan_due(self) -> bool:
        """A lidar scan is taken at the next :meth:`_receive_scans` (put the movers where the
        lidar will see them: the vector env casts the scans of all its envs at once)."""
        if not self._scans.due(self.time):
            return False
        if self._mover_bodies is not None:
            self._mover_bodies.set_positions(self._movers.positions(self.time))
        return True

    def _receive_scans(self) -> None:
        """Take the scan due now and fuse every scan that has arrived by now into the obstacle memory."""
        self._fuse_scans(self._take_scans())

    def _take_scans(self) -> list[PendingScan]:
        """Take the scan due now (from the true pose, the movers where they are now), corrupt it
        as the faults say, and return every scan that has arrived by now, oldest first (the
        vector env fuses those of all its worlds in one batch, :func:`envs.obstacle_memory.add_scans`)."""
        if self._scans.due(self.time):
            if self._mover_bodies is not None:
                self._mover_bodies.set_positions(self._movers.positions(self.time))
            scan = self._lidar.scan(self.pose, self.np_random)
            scan = corrupt_scan(scan, self.faults, self.np_random, self.lidar_range, self._prism_radius)
            self._scans.push(self.time, self.odom_pose, self._memory.drift, scan)
        return self._scans.deliver(self.time)

    def _fuse_scans(self, pending: list[PendingScan]) -> None:
        """Fuse the arrived scans into the obstacle memory, in order."""
        for scan in pending:
            self._before_fusing()
            self._memory.add_scan(scan.scan, scan.odom_pose, scan.taken, scan.drift)
            self._fused(scan)

    def _query_args(self) -> tuple[Pose2D, float, float]:
        """What the obstacle memory is queried with: the believed pose, now, and the end of the
        command being chosen."""
        return self.odom_pose, self.time, self.time + self.command_time

    def _before_fusing(self) -> None:
        if not self.obstacle_memory:
            self._memory.forget_points()  # single-scan perception: the newest scan alone

    def _fused(self, scan: PendingScan) -> None:
        self._scan, self._scan_taken = scan.scan, scan.taken

    def _update_odometry(self, start: Pose2D) -> None:
        """Integrate this step's measured motion into the believed pose (``odometry_noise``)."""
        true_step = se2_log(self.pose.relative_to(start))
        e = self.faults.odometry_noise
        measured = true_step * (1.0 + self.np_random.uniform(-e, e, 3)) if e > 0.0 else true_step
        self.odom_pose = self.odom_pose.compose(se2_exp(measured, 1.0))
        self._memory.add_motion(measured)

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        if self.render_mode == "human":
            return None  # the PyBullet GUI window shows the scene; the robot pose is set every step
        return self._render_rgb()

    def close(self):
        if getattr(self, "_scene", None) is not None:
            self._scene.close()
            self._scene = None
        super().close()

    # ------------------------------------------------------------------------------------------
    # Internals
    # ------------------------------------------------------------------------------------------
    def _goal_reached(self) -> bool:
        goal = self.world.goal
        d = math.hypot(goal.x - self.pose.x, goal.y - self.pose.y)
        return d <= self.goal_tolerance and abs(wrap_angle(goal.yaw - self.pose.yaw)) <= self.goal_yaw_tolerance

    def _sense(
        self,
        *,
        contact: ContactCheck,
        onsets: tuple[bool, bool, bool, bool],
        terms: dict,
        t_collision: float,
        reached: bool | None = None,
        fused: FusedPoints | None = None,
    ):
        t0 = time.perf_counter()
        if fused is None:
            self._receive_scans()
            fused = self._memory.query(*self._query_args())
        t1 = time.perf_counter()
        if self.uses_planner:
            local = self._planner.update(self.odom_pose, self.odom_pose.transform(fused.points), self._progress)
            reference_world, local_path = local.reference, local.path
        else:
            reference_world, local_path = self.world.goal, self.world.path
        planner_reference = reference_world
        if self._external_reference is not None:
            reference_world = self._external_reference
        t2 = time.perf_counter()
        # The robot knows its pose from odometry only: references are relative to that
        # (relative_to(odom) is odom.inverse().compose(.); the inverse is taken once).
        to_body = self.odom_pose.inverse()
        reference = to_body.compose(reference_world)
        region: FreeRegion = self._extractor.extract(
            fused.points,
            reference.translation,
            fused.ranges,
            world_pose=self.odom_pose,
            inflation=fused.inflation,
            unseen=fused.unseen,
            reuse_last_valid=self.assumed_mover_speed == 0.0,
        )
        t3 = time.perf_counter()
        goal = to_body.compose(self.world.goal)
        ranges = self._scan.ranges if self._scan is not None else np.full(self._lidar.n_beams, self.lidar_range)
        obs = np.concatenate(
            [
                ranges,
                [reference.x, reference.y, math.cos(reference.yaw), math.sin(reference.yaw)],
                [goal.x, goal.y, math.cos(goal.yaw), math.sin(goal.yaw)],
                self.twist,
            ]
        ).astype(np.float32)
        obs = np.clip(obs, self.observation_space.low, self.observation_space.high)
        self._last = {"region": region, "reference_world": reference_world, "local_path": local_path}
        info = {
            "pose": self.pose,
            "reference": reference,
            "reference_world": reference_world,
            "planner_reference": planner_reference,
            "goal": self.world.goal,
            "free_region": region.region,
            "free_region_status": region.status,
            "local_path": np.array(local_path),  # a copy: infos must not share mutable data
            "odometry_pose": self.odom_pose,
            "collision": bool(onsets[0]),
            "collisions": self.collisions,
            "at_fault_collision": bool(onsets[2]),
            "at_fault_collisions": self.at_fault_collisions,
            "mover_collision": bool(onsets[3]),
            "mover_collisions": self.mover_collisions,
            "movers": self._movers.state(self.time) if self._movers is not None else np.zeros((0, 5)),
            "commands_in_flight": self._commands.in_flight(self.time),
            "scan_age": self.time - self._scan_taken if self._scan is not None else math.inf,
            "memory_points": len(fused.points),
            "clearance": float(contact.clearance),
            "penetration": float(contact.penetration),
            "footprint_collision": bool(onsets[1]),
            "footprint_collisions": self.footprint_collisions,
            "footprint_clearance": float(contact.footprint_clearance),
            "progress": self._progress,
            "distance_to_goal": float(np.hypot(self.world.goal.x - self.pose.x, self.world.goal.y - self.pose.y)),
            "reward_terms": terms,
            "timings": StageTimings(lidar=t1 - t0, planning=t2 - t1, free_region=t3 - t2, collision=t_collision),
            "is_success": self._goal_reached() if reached is None else reached,
            "replanned": bool(self.uses_planner and local.replanned),
            "stalled": bool(self.uses_planner and local.stalled),
            **self._robot_info(),
        }
        return obs, info

    def _render_rgb(self) -> np.ndarray:
        if self.world is None:
            raise gym.error.ResetNeeded("call reset() before render()")
        if self._renderer is None:
            self._renderer = TopDownRenderer(self.world.map, pixels_per_metre=40.0)
        last = self._last
        region_world = self.pose.transform(last["region"].region.vertices)
        ref = last["reference_world"]
        goal = self.world.goal
        return self._renderer.render(
            robot_polygon=self.pose.transform(self._footprint),
            free_region=region_world,
            path=last["local_path"],
            trajectory=np.asarray(self.trajectory),
            reference=(ref.x, ref.y, ref.yaw),
            goal=(goal.x, goal.y, goal.yaw),
        )
