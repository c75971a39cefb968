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

from sos_safety import ConfigError, InputError, Pose2D, Shape, se2_exp
from sos_safety.geometry import wrap_angle

from .free_region import FreeRegion, FreeRegionExtractor
from .lidar import Lidar
from .local_planner import LocalPlanner
from .options import check_number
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
    """

    clearance: float
    touching: bool
    end_clearance: float
    footprint_clearance: float
    footprint_touching: bool
    footprint_end_touching: bool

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
        render_mode: str | None = None,
    ):
        super().__init__()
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
        self.goal_tolerance = check_number("goal_tolerance", goal_tolerance)
        self.goal_yaw_tolerance = check_number("goal_yaw_tolerance", goal_yaw_tolerance)
        self.terminate_on_collision = bool(terminate_on_collision)
        self.reward_weights = {
            "progress": check_number("progress_weight", progress_weight, allow_zero=True),
            "collision": check_number("collision_penalty", collision_penalty, allow_zero=True),
            "time": check_number("time_penalty", time_penalty, allow_zero=True),
            "goal": check_number("goal_bonus", goal_bonus, allow_zero=True),
        }
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}"
            )
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": int(round(self.control_rate))}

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
        self.lidar_range, lidar_noise = self._lidar.max_range, self._lidar.noise_std
        # Range noise can put a return behind the true surface: the faces keep three standard
        # deviations more. The region's box reaches 2 m beyond the seed (less for short lidars).
        self.effective_margin = self.region_margin + 3.0 * lidar_noise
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

    def _advance(self, action: np.ndarray) -> Pose2D:
        """Apply the (clipped) body twist for one control period; returns the new world pose.
        The kinematic robot holds the twist and moves exactly on SE(2)."""
        pose = self.pose.compose(se2_exp(action, self.control_dt))
        self._scene.set_robot_pose(pose)
        return pose

    def _judge_contact(self, start: Pose2D, twist: np.ndarray) -> ContactCheck:
        """Contact of the true body over the motion of the step just taken, from ``start``
        (the pose before the step) under the constant body ``twist`` held for ``control_dt``.

        The kinematic robot's body is its prism, moved exactly on SE(2). Conservative
        advancement: at a pose with clearance ``c`` no point of the prism can reach an obstacle
        before it has moved ``c``, and no point moves faster than ``|v| + |omega| r`` (``r`` the
        prism's circumradius), so the next pose checked is ``c / (|v| + |omega| r)`` later (at
        least ``CONTACT_TOLERANCE`` worth of motion). Hence a contact deeper than
        :data:`CONTACT_TOLERANCE` at any instant of the step is found, at any control rate; in
        the open it costs the one query at the end pose that an end-pose check costs.
        """
        scene, radius = self._scene, self.robot.radius
        speed = float(np.hypot(twist[0], twist[1]) + abs(twist[2]) * self._prism_radius)
        c = self._clearance
        lowest, touching, t = c, c <= 0.0, 0.0
        if speed > 0.0:
            while True:
                t += max(c, CONTACT_TOLERANCE) / speed
                if t >= self.control_dt:
                    break
                pose = start.compose(se2_exp(twist, t))
                scene.set_robot_pose(pose)
                c = scene.clearance(pose, radius)
                lowest = min(lowest, c)
                touching = touching or c <= 0.0
        scene.set_robot_pose(self.pose)
        end = scene.clearance(self.pose, radius)
        lowest = min(lowest, end)
        touching = touching or end <= 0.0
        self._clearance = end
        return ContactCheck(lowest, touching, end, lowest, touching, end <= 0.0)

    def _judge_contact_at_rest(self) -> ContactCheck:
        """Contact of the true body where it stands now (``reset``)."""
        c = self._scene.clearance(self.pose, self.robot.radius)
        self._clearance = c
        return ContactCheck(c, c <= 0.0, c, c, c <= 0.0, c <= 0.0)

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
            self._on_build()
            self._built_world = world
            self._renderer = None
        world = self._with_options(world, options)
        self.world = world
        self.pose = self._place_robot(world.start)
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
        self._in_contact = contact.end_touching
        self._footprint_in_contact = contact.footprint_end_touching
        self.steps = 0
        self.trajectory = [self.pose.translation]
        self._extractor.reset()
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
        )
        self._progress = self._planner.progress(self.pose.translation)
        obs, info = self._sense(
            contact=contact,
            onsets=(False, False),
            terms=dict.fromkeys(("progress", "collision", "time", "goal"), 0.0),
            t_collision=t_collision,
        )
        return obs, info

    def set_reference(self, reference: Pose2D | None) -> None:
        """Use ``reference`` (world frame) as ``info["reference"]`` from the next observation on.

        The free region is then seeded towards it. ``None`` returns to the env's own reference
        (the local planner's lookahead point, or the goal). The planner keeps running either way,
        and its reference stays available as ``info["planner_reference"]`` (world frame). The
        setting survives ``reset``.
        """
        self._external_reference = None if reference is None else Pose2D.coerce(reference, "reference")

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
        if self.world is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = np.asarray(action, dtype=float).reshape(-1)
        if a.shape != (3,):
            raise InputError(f"action must be a body twist (vx, vy, wz) of shape (3,), got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise InputError(f"action contains NaN or inf: {a}")
        # Documented clipping rule: each component is clipped to the action box independently.
        a = np.clip(a, self.action_space.low, self.action_space.high)
        self.twist = a
        start = self.pose
        self.pose = self._advance(a)
        self.steps += 1
        self.trajectory.append(self.pose.translation)

        # Contact onsets: a contact during this step's motion that did not carry over from the
        # end of the previous step. Judged on the true body; the footprint prism's separately.
        t0 = time.perf_counter()
        contact = self._judge_contact(start, a)
        t_collision = time.perf_counter() - t0
        onset = contact.touching and not self._in_contact
        footprint_onset = contact.footprint_touching and not self._footprint_in_contact
        self._in_contact = contact.end_touching
        self._footprint_in_contact = contact.footprint_end_touching
        self.collisions += int(onset)
        self.footprint_collisions += int(footprint_onset)

        progress = self._planner.progress(self.pose.translation)
        reached = self._goal_reached()
        w = self.reward_weights
        terms = {
            "progress": w["progress"] * (progress - self._progress),
            "collision": -w["collision"] * float(onset),
            "time": -w["time"] * self.control_dt,
            "goal": w["goal"] * float(reached),
        }
        self._progress = progress
        obs, info = self._sense(
            contact=contact, onsets=(onset, footprint_onset), terms=terms, t_collision=t_collision, reached=reached
        )
        terminated = reached or (self.terminate_on_collision and onset) or self._failed()
        if self.render_mode == "human":
            self.render()
        return obs, float(sum(terms.values())), terminated, False, info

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
        onsets: tuple[bool, bool],
        terms: dict,
        t_collision: float,
        reached: bool | None = None,
    ):
        t0 = time.perf_counter()
        scan = self._lidar.scan(self.pose, self.np_random)
        t1 = time.perf_counter()
        if self.uses_planner:
            local = self._planner.update(self.pose, self.pose.transform(scan.points), self._progress)
            reference_world, local_path = local.reference, local.path
        else:
            reference_world, local_path = self.world.goal, self.world.path
        planner_reference = reference_world
        if self._external_reference is not None:
            reference_world = self._external_reference
        t2 = time.perf_counter()
        reference = reference_world.relative_to(self.pose)
        region: FreeRegion = self._extractor.extract(
            scan.points, reference.translation, scan.hit_ranges, world_pose=self.pose
        )
        t3 = time.perf_counter()
        goal = self.world.goal.relative_to(self.pose)
        obs = np.concatenate(
            [
                scan.ranges,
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
            "collision": bool(onsets[0]),
            "collisions": self.collisions,
            "clearance": float(contact.clearance),
            "penetration": float(contact.penetration),
            "footprint_collision": bool(onsets[1]),
            "footprint_collisions": self.footprint_collisions,
            "footprint_clearance": float(contact.footprint_clearance),
            "progress": self._progress,
            "distance_to_goal": float(np.hypot(*(self.world.goal.translation - self.pose.translation))),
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
