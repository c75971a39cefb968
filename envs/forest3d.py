"""``SOSNav/Forest3D-v0``: a free-flying rigid body through a 3D forest, with a 3D lidar.

The SE(3) counterpart of :class:`envs.forest.ForestEnv`. The world (:func:`envs.forest3d_world.forest3d_world`)
is an ``8 m x 36 m x 4 m`` volume of vertical trunks, branches and canopy blobs (cylinders and
spheres) between a ground and a ceiling, denser towards the goal, with a gate whose one open slot
is narrower than the body's width and wider than its thickness: the body must roll to pass.

Each step: the action, a body twist ``V = (omega, v)`` in R^6, is held for one control period and
integrated exactly on SE(3) (a kinematic flier); contact of the true body is judged on the whole
motion (conservative advancement on PyBullet closest points: a penetration deeper than
:data:`CONTACT_TOLERANCE` at any instant is found); a 3D lidar scans the true world; the local
reference comes from a global route planned on the map in position and roll
(:mod:`envs.planner3d`; the map is used for the route only, never for safety), and the free
polyhedron is extracted from this scan alone around the body towards the reference
(:mod:`envs.free_region3d`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sos_safety import Box, ConfigError, Ellipsoid, InputError, Pose3D, Shape, se3_exp

from .base import CONTACT_TOLERANCE, StageTimings, reward_terms, reward_weights
from .faults import Faults
from .forest3d_world import GateSlot, generate_forest3d
from .free_region3d import FreeRegionExtractor3D
from .global_planner import NoRouteError
from .lidar3d import Lidar3D
from .options import check_action, check_number
from .planner3d import LocalReference3D, Route3D, plan_route3d
from .point_memory3d import PointMemory3D
from .scene3d import BulletScene3D
from .world_map3d import WorldMap3D

#: The built-in bodies: a flat box (a quadrotor with its arms) and the ellipsoid of the same extents.
ROBOTS_3D = {"box": lambda: Box((0.5, 0.5, 0.15)), "ellipsoid": lambda: Ellipsoid((0.25, 0.25, 0.075))}
#: Faults the 3D env models: range noise and bias (the free region keeps three deviations and
#: the bias more from every return), ghost returns (they only shrink the region), lost beams and
#: lost scans (the region is built from the returns of the last ``memory_age`` seconds,
#: :mod:`envs.point_memory3d`; a lost first scan stops the body). With lost beams the allowance
#: for a surface bulging between beams assumes the remembered scans, taken from other poses,
#: fill the gaps of this one: likely, not certain, as with the planar envs' memory. The
#: actuation, latency and odometry model is planar only.
FAULTS_3D = ("beam_dropout", "scan_blackout", "spurious_returns", "range_noise", "range_bias")
#: Draws of a world before giving up (each is checked for a route for the configured body).
MAX_WORLD_DRAWS = 20


def make_robot_3d(robot: str | Shape) -> Shape:
    """``"box"``, ``"ellipsoid"`` or any 3D :class:`sos_safety.Shape`; ConfigError otherwise."""
    if isinstance(robot, Shape):
        if robot.dim != 3:
            raise ConfigError(f"Forest3D needs a 3D robot shape (Box, Ellipsoid, Polyhedron, ...), got {robot!r}")
        return robot
    if isinstance(robot, str) and robot.lower() in ROBOTS_3D:
        return ROBOTS_3D[robot.lower()]()
    raise ConfigError(f"robot must be one of {sorted(ROBOTS_3D)} or a 3D sos_safety shape, got {robot!r}")


@dataclass(frozen=True, eq=False)
class World3D:
    """A drawn world: the obstacles, the start and goal poses and the planned route."""

    map: WorldMap3D
    start: Pose3D
    goal: Pose3D
    route: Route3D
    seed: int | None = None
    gate: GateSlot | None = None


class Forest3DEnv(gym.Env):
    """A free-flying rigid body crosses a 3D forest towards the goal.

    ## Description
    A ``width`` x ``length`` x ``height`` volume (8 m x 36 m x 4 m by default) with ground,
    ceiling and walls, vertical trunks (cylinders) whose density rises along x, branches (chains
    of spheres) and canopy blobs (spheres), and a gate (see :func:`envs.forest3d_world.forest3d_world`;
    ``world_options`` passes its keywords). A new forest is drawn from the seed at every ``reset``
    unless ``world_seed`` fixes one; each is checked to have a route for the body (planned on
    the map in position and roll, :func:`envs.planner3d.plan_route3d`) and redrawn otherwise.
    The body starts at ``(1, width/2, height/2)`` level, facing +x; the goal is
    ``(length - 1, width/2, height/2)``.

    The robot is a kinematic rigid body: the action, a body twist, is held for one control
    period and integrated exactly on SE(3). Its PyBullet geometry is the box itself, or a convex
    hull that contains the ellipsoid (contacts of the true body are never missed).

    ## Action Space
    ``Box(6)``: the body twist ``(omega_x, omega_y, omega_z, v_x, v_y, v_z)`` in rad/s and m/s,
    bounded by ``[-omega_max, omega_max]^3 x [-v_max, v_max]^3``; clipped component-wise; NaN or
    inf raise :class:`sos_safety.InputError`.

    ## Observation Space
    ``Box(n_beams + 18)``, float32: the lidar ranges (elevation rows, low to high, each from
    azimuth ``-pi``; ``lidar_range`` where nothing returns), the local reference position (3) and
    the first two columns of its rotation (6) in the body frame, the goal position in the body
    frame (3) and the last twist (6).

    ## Rewards
    ``progress_weight * (advance along the route, m) - collision_penalty * (contact onset)
    - time_penalty * dt + goal_bonus * (goal reached)``.

    ## Episode end
    Terminated when the body's origin is within ``goal_tolerance`` of the goal (or at a contact
    with ``terminate_on_collision``); truncated by ``max_episode_steps`` (registration: 1500 steps,
    150 s at 10 Hz).

    ## Info
    ``pose`` (:class:`~sos_safety.Pose3D`, world), ``reference`` (body frame), ``reference_world``,
    ``reference_mode`` (0 level, 1 rolled), ``free_region`` (a 3D :class:`~sos_safety.Polytope`,
    body frame), ``free_region_status``, ``collision`` (a contact onset this step),
    ``collisions``, ``clearance`` (smallest over the step's motion, m), ``penetration``,
    ``progress``, ``distance_to_goal``, ``route`` (the planned points), ``timings``
    (``lidar``, ``planning``, ``free_region``, ``collision``), ``is_success``, ``reward_terms``.

    ## Arguments
    ``robot`` (``"box"``, ``"ellipsoid"`` or a 3D shape), ``control_rate`` (Hz), ``v_max``,
    ``omega_max``, ``width``, ``length``, ``height``, ``world_seed``, ``world_options``,
    ``lidar_elevation_beams``, ``lidar_azimuth_beams``, ``lidar_elevation`` (degrees),
    ``lidar_range``, ``lidar_noise``, ``lidar_backend`` (``"analytic"``: the exact closed-form cast,
    or ``"bullet"``: PyBullet's ``rayTestBatch``), ``region_margin`` (m the free region keeps from every
    return, on top of the beam-spacing allowance), ``lookahead`` (m), ``plan_clearance`` (m the
    route keeps), ``goal_tolerance``, ``faults`` (sensor faults only: :data:`FAULTS_3D`),
    ``obstacle_memory`` (build the region from the returns of the last ``memory_age`` seconds
    too; ``None``: when ``beam_dropout`` or ``scan_blackout`` is declared),
    ``terminate_on_collision`` and the reward weights.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        *,
        robot: str | Shape = "box",
        control_rate: float = 10.0,
        v_max: float = 1.0,
        omega_max: float = 1.0,
        width: float = 8.0,
        length: float = 36.0,
        height: float = 4.0,
        world_seed: int | None = None,
        world_options: Mapping | None = None,
        lidar_elevation_beams: int = 16,
        lidar_azimuth_beams: int = 360,
        lidar_elevation: tuple[float, float] = (-90.0, 90.0),
        lidar_range: float = 8.0,
        lidar_noise: float = 0.005,
        lidar_backend: str = "analytic",
        region_margin: float = 0.03,
        lookahead: float = 0.8,
        plan_clearance: float = 0.03,
        goal_tolerance: float = 0.3,
        faults: Faults | Mapping | None = None,
        obstacle_memory: bool | None = None,
        memory_age: float = 0.5,
        terminate_on_collision: bool = False,
        progress_weight: float = 1.0,
        collision_penalty: float = 10.0,
        time_penalty: float = 0.1,
        goal_bonus: float = 10.0,
        render_mode: str | None = None,
    ):
        super().__init__()
        self.robot: Shape = make_robot_3d(robot)
        self.control_rate = check_number("control_rate", control_rate)
        self.control_dt = 1.0 / self.control_rate
        self.v_max = check_number("v_max", v_max)
        self.omega_max = check_number("omega_max", omega_max)
        if self.omega_max * self.control_dt >= math.pi:
            raise ConfigError("omega_max / control_rate must be below pi (a step turns less than half a turn)")
        self.size = (check_number("width", width), check_number("length", length), check_number("height", height))
        if world_seed is not None and (not isinstance(world_seed, int) or isinstance(world_seed, bool)):
            raise ConfigError(f"world_seed must be an integer or None, got {world_seed!r}")
        self.world_seed = world_seed
        # The gate's slot: 0.4 m, narrower than the default body's 0.5 m width, wide enough for
        # its 0.15 m thickness with the margins the region and the route keep on either side.
        self.world_options = {"gate_width": 0.4, **dict(world_options or {})}
        self.region_margin = check_number("region_margin", region_margin, allow_zero=True)
        self.lookahead = check_number("lookahead", lookahead)
        self.plan_clearance = check_number("plan_clearance", plan_clearance, allow_zero=True)
        self.goal_tolerance = check_number("goal_tolerance", goal_tolerance)
        self.terminate_on_collision = bool(terminate_on_collision)
        self.reward_weights = reward_weights(progress_weight, collision_penalty, time_penalty, goal_bonus)
        self.faults = Faults.coerce(faults)
        unsupported = [f for f in self.faults.active if f not in FAULTS_3D]
        if unsupported:
            raise ConfigError(
                f"Forest3D models the sensor faults {', '.join(FAULTS_3D)}; got {', '.join(unsupported)} "
                "(latency, actuation and odometry faults are modelled for planar robots only)"
            )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            modes = self.metadata["render_modes"]
            raise ConfigError(f"render_mode must be one of {modes} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": int(round(self.control_rate))}
        self.lidar = Lidar3D(
            n_elevation=lidar_elevation_beams,
            n_azimuth=lidar_azimuth_beams,
            elevation=lidar_elevation,
            max_range=lidar_range,
            noise=lidar_noise,
            backend=lidar_backend,
        )
        self.lidar_range = self.lidar.max_range
        # Range noise can put a return behind the true surface: faces keep three standard
        # deviations (of the lidar's noise and the fault's together) and a positive bias more.
        f = self.faults
        noise_band = 3.0 * math.hypot(lidar_noise, f.range_noise) + max(f.range_bias, 0.0)
        self.effective_margin = self.region_margin + noise_band
        self._extractor = FreeRegionExtractor3D(
            self.robot,
            margin=self.effective_margin,
            lidar_range=self.lidar_range,
            seed_length=min(1.5, 0.5 * self.lidar_range),
            box_margin=max(min(2.0, 0.6 * self.lidar_range - self.robot.radius), 0.1),
        )
        # A beam without a return may have missed a trunk: with lost beams or scans declared, the
        # region is built from the recent returns too (a static world, an exact pose).
        lossy = f.beam_dropout > 0.0 or f.scan_blackout > 0.0
        self.obstacle_memory = lossy if obstacle_memory is None else bool(obstacle_memory)
        self._memory = (
            PointMemory3D(max_age=check_number("memory_age", memory_age), keep_radius=self.lidar_range + 1.0)
            if self.obstacle_memory
            else None
        )
        self._scene = BulletScene3D()
        n = self.lidar.n_beams
        big = 1e3
        low = np.concatenate([np.zeros(n), np.full(3, -big), -np.ones(6), np.full(3, -big), -self._twist_high()])
        high = np.concatenate([np.full(n, self.lidar_range), np.full(3, big), np.ones(6), np.full(3, big)])
        high = np.concatenate([high, self._twist_high()])
        self.observation_space = spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        th = self._twist_high().astype(np.float32)
        self.action_space = spaces.Box(-th, th, dtype=np.float32)
        self.world: World3D | None = None
        self._built: WorldMap3D | None = None
        self._routes: dict[int, World3D] = {}

    def _twist_high(self) -> np.ndarray:
        return np.array([self.omega_max] * 3 + [self.v_max] * 3)

    # ------------------------------------------------------------------------------------------
    def _draw_world(self, rng: np.random.Generator, seed: int | None) -> World3D:
        width, length, height = self.size
        start = Pose3D((1.0, width / 2, height / 2))
        goal = Pose3D((length - 1.0, width / 2, height / 2))
        options = {"width": width, "length": length, "height": height, **self.world_options}
        last: Exception | None = None
        for _ in range(MAX_WORLD_DRAWS):
            forest = generate_forest3d(rng, start=start.translation, goal=goal.translation, **options)
            world_map = forest.map
            try:
                route = plan_route3d(
                    world_map, self.robot, start.translation, goal.translation, clearance=self._route_clearance
                )
            except NoRouteError as exc:  # redraw: this forest has no way through for this body
                last = exc
                continue
            return World3D(world_map, start, goal, route, seed, forest.gate)
        raise ConfigError(f"no forest with a route for {self.robot!r} in {MAX_WORLD_DRAWS} draws: {last}")

    @property
    def _route_clearance(self) -> float:
        return self.plan_clearance + self.effective_margin

    def _make_world(self) -> World3D:
        if self.world_seed is None:
            return self._draw_world(self.np_random, None)
        if self.world_seed not in self._routes:
            self._routes = {self.world_seed: self._draw_world(np.random.default_rng(self.world_seed), self.world_seed)}
        return self._routes[self.world_seed]

    # ------------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode in a new forest (or the fixed one of ``world_seed``)."""
        super().reset(seed=seed)
        if options:
            raise InputError(f"Forest3D takes no reset options, got {sorted(options)}")
        world = self._make_world()
        if world.map is not self._built:
            self._scene.build(world.map, self.robot)
            self._built = world.map
        self.world = world
        self.time, self.steps = 0.0, 0
        self.pose = world.start
        self.twist = np.zeros(6)
        self.collisions = 0
        self.trajectory = [self.pose.translation.copy()]
        self._extractor.reset()
        if self._memory is not None:
            self._memory.reset()
        self._reference = LocalReference3D(world.route, lookahead=self.lookahead)
        t0 = time.perf_counter()
        self._clearance = self._scene.clearance(self.pose)  # moves the body there
        t_collision = time.perf_counter() - t0
        self._in_contact = self._clearance <= 0.0
        ref = self._planned_reference()
        self._progress = ref[1]
        terms = dict.fromkeys(("progress", "collision", "time", "goal"), 0.0)
        return self._observe(self._clearance, False, terms, t_collision, ref)

    def step(self, action):
        if self.world is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = check_action(action, 6, "(omega, v)")
        a = np.clip(a, self.action_space.low, self.action_space.high)
        self.twist = a
        start = self.pose
        self.pose = start.compose(se3_exp(a, self.control_dt))
        self.time += self.control_dt
        self.steps += 1
        self.trajectory.append(self.pose.translation.copy())
        t0 = time.perf_counter()
        lowest = self._judge_contact(start, a)
        t_collision = time.perf_counter() - t0
        touching = lowest <= 0.0
        onset = touching and not self._in_contact
        self._in_contact = self._clearance <= 0.0
        self.collisions += int(onset)
        ref = self._planned_reference()
        progress = ref[1]
        reached = self._goal_reached()
        terms = reward_terms(self.reward_weights, progress - self._progress, onset, self.control_dt, reached)
        self._progress = progress
        obs, info = self._observe(lowest, onset, terms, t_collision, ref)
        terminated = reached or (self.terminate_on_collision and onset)
        return obs, float(sum(terms.values())), terminated, False, info

    def _judge_contact(self, start: Pose3D, twist: np.ndarray) -> float:
        """Smallest clearance of the true body over the step's motion from ``start``.

        Conservative advancement: at a pose with clearance ``c`` no point of the body can reach
        an obstacle before the gap has closed by ``c``, and no point moves faster than
        ``|v| + |omega| r`` (``r`` the radius of the collision body about its origin), so the next
        pose checked is ``max(c, CONTACT_TOLERANCE) / speed`` later: any penetration deeper than
        :data:`CONTACT_TOLERANCE` at any instant of the step is found."""
        scene = self._scene
        speed = float(np.linalg.norm(twist[3:]) + np.linalg.norm(twist[:3]) * scene.robot_reach)
        c = self._clearance
        lowest, t = c, 0.0
        while speed > 0.0:
            t += max(c, CONTACT_TOLERANCE) / speed
            if t >= self.control_dt:
                break
            c = scene.clearance(start.compose(se3_exp(twist, t)))  # moves the body there
            lowest = min(lowest, c)
        self._clearance = scene.clearance(self.pose)
        return min(lowest, self._clearance)

    def _goal_reached(self) -> bool:
        return bool(np.linalg.norm(self.world.goal.translation - self.pose.translation) <= self.goal_tolerance)

    def _planned_reference(self) -> tuple[Pose3D, float, int, float]:
        """The route's reference for the pose now (world frame), the progress, the mode, and the
        seconds it took (once per step: the reward and the observation share it)."""
        t0 = time.perf_counter()
        ref_world, progress, mode = self._reference.reference(self.pose.translation, self.pose.rotation)
        return ref_world, progress, mode, time.perf_counter() - t0

    def _observe(self, clearance: float, onset: bool, terms: dict, t_collision: float, ref: tuple):
        ref_world, progress, mode, t_planning = ref
        t0 = time.perf_counter()
        scan = self.lidar.scan(self._scene, self.pose, self.np_random, self.faults)
        t1 = time.perf_counter()
        reference = ref_world.relative_to(self.pose)
        t2 = time.perf_counter()
        points, spacing = scan.points_body, scan.point_spacing
        if self._memory is not None:  # this scan as it is, and the remembered returns
            old, old_spacing = self._memory.query(self.pose)
            self._memory.add(self.pose.transform(points), spacing, self.time, self.pose.translation)
            points, spacing = np.vstack([points, old]), np.concatenate([spacing, old_spacing])
        if len(points) == 0 and self.faults.scan_blackout > 0.0:
            region = self._extractor.unknown()  # a lost scan and nothing remembered: stop
        else:
            region = self._extractor.extract(points, reference.translation, self.pose, spacing)
        t3 = time.perf_counter()
        goal = self.world.goal.relative_to(self.pose)
        obs = np.concatenate(
            [
                scan.ranges,
                reference.translation,
                reference.rotation[:, :2].reshape(-1, order="F"),
                goal.translation,
                self.twist,
            ]
        ).astype(np.float32)
        obs = np.clip(obs, self.observation_space.low, self.observation_space.high)
        info = {
            "pose": self.pose,
            "reference": reference,
            "reference_world": ref_world,
            "reference_mode": int(mode),
            "goal": self.world.goal,
            "free_region": region.region,
            "free_region_status": region.status,
            "lidar_points": len(scan.points_body),
            "collision": bool(onset),
            "collisions": self.collisions,
            "clearance": float(clearance),
            "penetration": float(max(0.0, -clearance)),
            "progress": float(progress),
            "distance_to_goal": float(np.linalg.norm(self.world.goal.translation - self.pose.translation)),
            "route": np.array(self.world.route.points),  # a copy: infos must not share mutable data
            "reward_terms": terms,
            "timings": StageTimings(
                lidar=t1 - t0, planning=t_planning + (t2 - t1), free_region=t3 - t2, collision=t_collision
            ),
            "is_success": self._goal_reached(),
        }
        return obs, info

    # ------------------------------------------------------------------------------------------
    def render(self):
        if self.render_mode != "rgb_array" or self.world is None:
            return None
        from .rendering3d import render_projections

        return render_projections(self.world.map, self.robot, self.pose, trajectory=np.array(self.trajectory))

    def close(self):
        self._scene.close()
        super().close()
