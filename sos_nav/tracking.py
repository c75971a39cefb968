"""Scripted trajectory tracking: the certified controller follows a time-parametrized reference.

Every control step ``k`` (time ``t_k = t0 + k dt``) the controller's reference is the
trajectory's pose one step ahead, ``x_ref(t_k + dt)``: where the robot should be after the
command it is about to take (**time mode**). The free region comes from the world's lidar,
seeded towards that reference, so every command is certified against the real footprint
whatever the reference does.

The robot cannot always be where the clock says: the reference may run through an obstacle, or
the certified command may be slower than the reference. The runner then switches to **catch-up
mode**, in which the reference is the point ``lookahead`` metres (the env's, 1 m) beyond the
robot's closest point on the env's global path, re-planned around what the lidar sees (Jump
Point Search, as in the forest; in the L-turn, which has no planner, the reference is then the
trajectory's final pose). On a user's map that global path is the trajectory's own path with
every stretch the robot does not fit along replaced by a footprint-aware route
(:func:`check_feasibility`, :mod:`envs.global_planner`), so catch-up goes through the doors. It
switches when

* the reference footprint over the next ``preview`` seconds (inflated by ``blocked_margin``)
  contains a lidar return (the reference is about to run through an obstacle): at once, or
* the robot is more than ``max_lag`` metres from the time-indexed reference, after ``min_dwell``
  seconds in time mode,

and returns to time mode once the reference ahead is clear and the robot has caught up: at
once when it is within ``resume_lag`` of the time-indexed reference, or, after ``min_dwell``
seconds in catch-up, when it is as far along the path. Time mode in turn leaves on the lag only
after ``min_dwell`` seconds, so a robot that resumes while still off to the side (it went round
an obstacle) gets that long to converge instead of bouncing back at once (resuming and leaving
in the same step made the modes alternate every 20 ms when the final pose was unreachable).
Catch-up never runs ahead of the clock: a robot more than ``max_lead`` metres (along the path)
ahead of the time-indexed reference **waits** at the pose where it started waiting until the
clock is less than ``max_lead / 2`` behind. After the trajectory's
last time the reference is its final pose; the run ends when the robot is within
``goal_tolerance`` (and ``goal_yaw_tolerance``) of it, at a fall of a legged robot, after
``timeout`` more seconds, or when it has made no progress (5 cm closer to the final pose or
along the global path) for ``stall_time`` seconds: it then **holds** the pose it reached for
``hold_time`` seconds (a fixed reference: no command to hold position) and the run ends with
the final pose not reached.

Reported per step (CSV) and summarized (Markdown): position error ``|p(t) - p_ref(t)|`` and
heading error against the time-indexed reference, path deviation (distance from the robot to
the reference path, however late), speed, clearance (to the nearest obstacle, from PyBullet),
the mode. **Interventions** are the intervals in which the robot left the reference path by more
than ``bend_threshold``; each is reported with the stretch of the reference path it bent (by
arc length: the robot may be late), how far (the largest path deviation), and whether the
reference itself ran through an obstacle there (its footprint every 0.05 s, checked against the
world's true obstacles). Time in catch-up mode is reported per run and per intervention.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from agents.rollout import command_certified
from envs.polyline import Polyline
from envs.robots import densify
from sos_safety import InputError, Polygon, Pose2D, Shape
from sos_safety.geometry import wrap_angle

from .evaluation import WORLDS
from .trajectory import ReferenceTrajectory

logger = logging.getLogger(__name__)

TIME, CATCH_UP, WAIT, HOLD = "time", "catch-up", "wait", "hold"

#: Configuration-space cell (m) of the route check, and the largest search (cells x headings)
#: over the whole map before it is cropped to ``ROUTE_MARGIN`` metres around the trajectory.
ROUTE_RESOLUTION = 0.05
MAX_ROUTE_CONFIGURATIONS = 20_000_000
ROUTE_MARGIN = 5.0


@dataclass(frozen=True)
class TrackingOptions:
    """When the runner leaves and resumes time mode, and when it stops (see the module docstring)."""

    max_lag: float = 0.3  # m
    resume_lag: float = 0.1  # m
    max_lead: float = 0.3  # m along the path
    preview: float = 0.6  # s of reference checked against the lidar
    blocked_margin: float = 0.03  # m
    goal_tolerance: float = 0.1  # m
    goal_yaw_tolerance: float = 0.2  # rad
    timeout: float | None = None  # s after the last reference time; default max(60, duration)
    bend_threshold: float = 0.1  # m of path deviation that counts as an intervention
    min_dwell: float = 1.0  # s in a mode before leaving it (except for a blocked reference)
    stall_time: float = 4.0  # s after the last reference time without 5 cm of progress: hold
    hold_time: float = 2.0  # s held before the run ends with the final pose not reached

    def __post_init__(self):
        for name in (
            "max_lag",
            "resume_lag",
            "max_lead",
            "preview",
            "goal_tolerance",
            "goal_yaw_tolerance",
            "bend_threshold",
            "min_dwell",
            "stall_time",
            "hold_time",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InputError(f"{name} must be positive, got {value!r}")
        if self.resume_lag > self.max_lag:
            raise InputError(f"resume_lag ({self.resume_lag}) must not exceed max_lag ({self.max_lag})")
        if not (math.isfinite(self.blocked_margin) and self.blocked_margin >= 0):
            raise InputError(f"blocked_margin must be >= 0, got {self.blocked_margin!r}")
        if self.timeout is not None and not (math.isfinite(self.timeout) and self.timeout > 0):
            raise InputError(f"timeout must be positive, got {self.timeout!r}")


@dataclass
class Intervention:
    """An interval in which the driven path left the reference (see the module docstring)."""

    t_start: float
    t_end: float
    start: np.ndarray  # where on the reference path the bend began (the robot's projection)
    end: np.ndarray  # ... and ended
    max_deviation: float  # m, largest distance from the robot to the reference path
    where: np.ndarray  # robot position at the largest deviation
    reference_blocked: bool  # the reference footprint overlapped an obstacle in the interval
    catch_up_time: float  # s of the interval in catch-up mode


@dataclass
class TrackingResult:
    """A finished tracking run: per-step series, summary metrics and the world it ran in."""

    trajectory: ReferenceTrajectory
    world: str
    seed: int | None
    t: np.ndarray
    poses: np.ndarray  # (T, 3) driven
    reference: np.ndarray  # (T, 3) time-indexed reference x_ref(t)
    commanded: np.ndarray  # (T, 3) the reference the controller was given (world frame)
    mode: np.ndarray  # (T,) TIME / CATCH_UP / WAIT / HOLD
    position_error: np.ndarray
    heading_error: np.ndarray
    path_deviation: np.ndarray
    speed: np.ndarray
    clearance: np.ndarray
    reference_blocked: np.ndarray  # (T,) the reference footprint overlaps a true obstacle
    collisions: int
    reached_end: bool
    interventions: list[Intervention]
    metrics: dict
    statuses: dict
    footprint: np.ndarray
    circles: np.ndarray
    boxes: np.ndarray
    bounds: tuple
    wall_time: float
    extras: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------------------------
class _Footprint:
    """The robot's (convex, containing) footprint: point-in tests and samples for overlap checks."""

    def __init__(self, vertices: np.ndarray):
        self.polygon = Polygon(vertices)
        self.vertices = self.polygon.vertices
        lo, hi = self.vertices.min(axis=0), self.vertices.max(axis=0)
        xs, ys = np.arange(lo[0], hi[0] + 1e-9, 0.04), np.arange(lo[1], hi[1] + 1e-9, 0.04)
        grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
        self.samples = np.vstack([densify(self.vertices, 12), grid[self.polygon.contains(grid)]])

    def contains_any(self, pose: Pose2D, points_world: np.ndarray, margin: float) -> bool:
        """Whether any world point lies in the footprint at ``pose`` grown by ``margin`` (its faces)."""
        if not len(points_world):
            return False
        return bool(np.any(self.polygon.contains(pose.inverse().transform(points_world), tol=margin)))

    def overlaps(self, world_map, poses: np.ndarray) -> np.ndarray:
        """Per pose ``(T, 3)``: does the footprint there overlap a true obstacle (sampled, 4 cm)?"""
        out = np.zeros(len(poses), dtype=bool)
        if world_map.n_obstacles == 0:
            return out
        for k, p in enumerate(poses):
            out[k] = bool(np.min(world_map.distance(Pose2D(*p).transform(self.samples))) <= 0.0)
        return out


# ----------------------------------------------------------------------------------------------
def check_feasibility(
    trajectory: ReferenceTrajectory, world_map, robot, *, resolution: float | None = None, strict: bool = True
) -> np.ndarray | None:
    """Checks before a run, in a second or so; returns the global path for catch-up.

    Errors (:class:`~sos_safety.InputError`): the trajectory leaves the world; with ``strict``,
    its start or final position is inside an obstacle, or there is no route for this robot from
    start to end (:class:`envs.global_planner.NoRouteError`, naming the narrowest passage and the
    robot's width), unless the reference's own footprint (every 0.05 s) is clear of every
    obstacle: the route check is conservative, and such a reference is a route itself.
    Warnings: a map ``resolution`` coarser than half the robot's width, or a trajectory that
    covers only a small corner of the map (a resolution off by a factor).

    The returned path follows the trajectory's path wherever the robot fits along it and routes
    around every stretch where it does not; ``None`` when no route was found and not ``strict``.
    """
    from envs.global_planner import N_HEADINGS, NoRouteError, RouteMap, robot_width
    from envs.robots import footprint_polygon, make_robot
    from envs.world_map import WorldMap

    shape = make_robot(robot)
    bounds = world_map.bounds
    _check_inside(trajectory, bounds)
    width = robot_width(shape)
    if resolution is not None and resolution > 0.5 * width:
        logger.warning(
            "the map's resolution %.3g m per cell is coarser than half the robot's width (%.2f m): doors and "
            "furniture may be lost; check --resolution", resolution, width,
        )  # fmt: skip
    P = trajectory.path_points(0.1)
    extent = np.ptp(P, axis=0)
    span = np.array([bounds[1] - bounds[0], bounds[3] - bounds[2]])
    if resolution is not None and np.all(extent < 0.1 * span):
        logger.warning(
            "the trajectory spans %.1f m x %.1f m of a %.1f m x %.1f m map: is the resolution (%.3g m per cell) right?",
            *extent, *span, resolution,
        )  # fmt: skip
    route_world = world_map
    if np.prod(span / ROUTE_RESOLUTION) * N_HEADINGS > MAX_ROUTE_CONFIGURATIONS:
        # A map much larger than the trajectory: search near it only (a route that must leave
        # the trajectory's neighbourhood by more than ROUTE_MARGIN is not found).
        lo = np.maximum(P.min(axis=0) - ROUTE_MARGIN, [bounds[0], bounds[2]])
        hi = np.minimum(P.max(axis=0) + ROUTE_MARGIN, [bounds[1], bounds[3]])
        route_world = WorldMap((lo[0], hi[0], lo[1], hi[1]), world_map.circles, world_map.boxes)
        logger.info("route search within %.0f m of the trajectory (the map is %.0f m x %.0f m)", ROUTE_MARGIN, *span)
    try:
        route_map = RouteMap(route_world, shape, resolution=ROUTE_RESOLUTION)
        route_map.route(P[0], P[-1])
        return route_map.repair(P)
    except NoRouteError as err:
        # The check is conservative (its padding can refuse a tight but real passage); a reference
        # whose own footprint is clear of every obstacle is itself a route, so it is not refused.
        ref_t = np.append(np.arange(trajectory.t0, trajectory.t_end, 0.05), trajectory.t_end)
        witness = not _Footprint(footprint_polygon(shape)).overlaps(world_map, trajectory.sample_many(ref_t)).any()
        if witness:
            logger.info("%s; but the reference itself is collision-free: running it", err)
        elif strict:
            raise
        else:
            logger.warning("%s; running anyway (check=False)", err)
        return None


def make_env(
    trajectory: ReferenceTrajectory,
    world: str = "forest",
    occupancy_map=None,
    robot: str = "rectangle",
    env_kwargs: dict | None = None,
    max_episode_steps: int | None = None,
    path: np.ndarray | None = None,
):
    """The env the run uses: a built-in world by name, or ``SOSNav/Map-v0`` on ``occupancy_map``
    (with ``path``, default the trajectory's own path, as its global path)."""
    import gymnasium as gym

    import envs  # noqa: F401  (registers the ids)

    kwargs = dict(env_kwargs or {})
    if occupancy_map is not None:
        return gym.make(
            "SOSNav/Map-v0",
            occupancy_map=occupancy_map,
            start=trajectory.start,
            goal=trajectory.end,
            path=trajectory.path_points(0.1) if path is None else path,
            robot=robot,
            max_episode_steps=max_episode_steps,
            **kwargs,
        )
    if world not in WORLDS:
        raise InputError(f"unknown world {world!r}; choose one of {sorted(WORLDS)} or give a map")
    return gym.make(WORLDS[world], robot=robot, max_episode_steps=max_episode_steps, **kwargs)


def track(
    trajectory: ReferenceTrajectory,
    world: str = "forest",
    seed: int | None = 0,
    *,
    occupancy_map=None,
    robot: str | Shape = "rectangle",
    env_kwargs: dict | None = None,
    options: TrackingOptions | None = None,
    progress: bool | None = True,
    check: bool = True,
) -> TrackingResult:
    """Track ``trajectory`` in a built-in ``world`` (generated from ``seed``) or on a user's
    ``occupancy_map`` (an :class:`envs.OccupancyMap`; ``world`` is then only a label).

    Before the run :func:`check_feasibility` looks for the robot's route; on a map the env's
    global path (what catch-up follows) is the trajectory's path with its blocked stretches
    routed around. ``progress=None`` shows the bar only on a terminal.

    Raises :class:`~sos_safety.InputError` when the trajectory leaves the world, starts the
    robot inside an obstacle, or the world name is unknown; with ``check`` (the default) also
    when its final position is inside an obstacle or no route exists for this robot
    (:class:`envs.global_planner.NoRouteError`); ``check=False`` runs anyway, with a warning.
    """
    from agents import SOSTrackerAgent

    if not isinstance(trajectory, ReferenceTrajectory):
        raise InputError(f"trajectory must be a ReferenceTrajectory, got {type(trajectory).__name__}")
    if not isinstance(robot, Shape):
        # Names, "rectangle:LxW" strings and robot files; a file's limits and margins become env
        # options (those given in env_kwargs win).
        from envs.robot_spec import parse_robot

        spec = parse_robot(robot)
        robot, env_kwargs = spec.shape, {**spec.env_kwargs, **(env_kwargs or {})}
    opts = options or TrackingOptions()
    timeout = opts.timeout if opts.timeout is not None else max(60.0, trajectory.duration)
    path = None
    if occupancy_map is not None:
        path = check_feasibility(
            trajectory, occupancy_map.to_world_map(), robot, resolution=occupancy_map.resolution, strict=check
        )
    env = make_env(trajectory, world, occupancy_map, robot, env_kwargs, max_episode_steps=None, path=path)
    try:
        u = env.unwrapped
        dt = u.control_dt
        n_steps = int(math.ceil((trajectory.duration + timeout) / dt))
        reset_options = None
        if occupancy_map is None:
            reset_options = {"start": trajectory.start, "goal": trajectory.end, "path": trajectory.path_points(0.1)}
        u.set_reference(trajectory.sample(trajectory.t0 + dt))
        obs, info = env.reset(seed=seed, options=reset_options)
        if occupancy_map is None:
            check_feasibility(trajectory, u.world.map, u.robot, strict=check)
        if trajectory.max_speed > u.v_max * (1 + 1e-9):
            logger.warning(
                "the reference moves at up to %.3f m/s, faster than the robot's v_max %.3f m/s: expect it to lag",
                trajectory.max_speed,
                u.v_max,
            )
        agent = SOSTrackerAgent.for_env(env)
        footprint = _Footprint(u._footprint)
        line = Polyline(trajectory.path_points(0.05))
        angles = u._lidar.angles
        max_range = u.lidar_range

        t = trajectory.t0
        modes = _ModeSwitch(opts, trajectory, line, t, info["pose"])
        mode = TIME
        rec = {"t": [t], "poses": [info["pose"].as_array()], "commanded": [info["reference_world"].as_array()],
               "mode": [mode], "clearance": [info["clearance"]]}  # fmt: skip
        statuses: dict[str, int] = {}
        solve_times: list[float] = []
        uncertified = 0
        reached = False
        t_wall = time.perf_counter()
        bar = tqdm(total=n_steps, desc="tracking", unit="step", disable=None if progress is None else not progress,
                   mininterval=0.5)  # fmt: skip
        for _ in range(n_steps):
            action, sol = agent.predict(obs, info)
            statuses[sol.status] = statuses.get(sol.status, 0) + 1
            solve_times.append(sol.solve_time)
            executed = np.clip(np.asarray(action, dtype=float), u.action_space.low, u.action_space.high)
            uncertified += int(not command_certified(u.robot, info["free_region"], executed, dt))
            pose = info["pose"]
            ranges = np.asarray(obs[: len(angles)], dtype=float)
            hit = ranges < max_range - 1e-6
            points = pose.transform(np.stack([np.cos(angles[hit]), np.sin(angles[hit])], axis=1) * ranges[hit, None])
            mode = modes.update(t, pose, points, footprint, info["progress"])  # arc length on the global path
            t_next = t + dt
            u.set_reference(trajectory.sample(t_next + dt) if mode == TIME else modes.hold_pose)
            obs, _, terminated, truncated, info = env.step(action)
            t = t_next
            bar.update()
            rec["t"].append(t)
            rec["poses"].append(info["pose"].as_array())
            rec["commanded"].append(info["reference_world"].as_array())
            rec["mode"].append(mode)
            rec["clearance"].append(info["clearance"])  # the smallest over the step's whole motion
            end = trajectory.end
            p = info["pose"]
            if t >= trajectory.t_end and (
                math.hypot(p.x - end.x, p.y - end.y) <= opts.goal_tolerance
                and abs(wrap_angle(p.yaw - end.yaw)) <= opts.goal_yaw_tolerance
            ):
                reached = True
                break
            if info.get("fell") or (terminated and u.terminate_on_collision and info["collision"]):
                break
            if mode == HOLD and t - modes.since >= opts.hold_time:
                break
        bar.update(bar.total - bar.n)  # the run ended early (reached, held): the bar shows it complete
        bar.close()
        wall = time.perf_counter() - t_wall
        collisions = int(info["collisions"])
        world_map = u.world.map
        result = _finish(trajectory, world, seed, rec, collisions, reached, statuses, uncertified, footprint,
                         world_map, opts, wall)  # fmt: skip
        result.metrics["optimization_ms_avg"] = 1e3 * float(np.mean(solve_times))
        result.metrics["mode_switches"] = modes.switches
        result.extras["options"] = opts
        return result
    finally:
        env.close()


def _check_inside(trajectory: ReferenceTrajectory, bounds) -> None:
    """The samples, then the interpolated path between them (a screw arc can bulge out)."""
    x0, x1, y0, y1 = bounds
    spans = f"the world, which spans x [{x0:.3f}, {x1:.3f}] and y [{y0:.3f}, {y1:.3f}] m"
    for what, P in (("sample", trajectory.positions), ("path", trajectory.path_points(0.05))):
        outside = np.flatnonzero((P[:, 0] < x0) | (P[:, 0] > x1) | (P[:, 1] < y0) | (P[:, 1] > y1))
        if len(outside):
            k = int(outside[0])
            where = f"trajectory sample {k} at" if what == "sample" else "the trajectory's path between samples reaches"
            raise InputError(
                f"{where} ({P[k, 0]:.3f}, {P[k, 1]:.3f}), outside {spans} (for a map: check its resolution and origin)"
            )


class _ModeSwitch:
    """The runner's mode, with hysteresis and a minimum dwell (see the module docstring).

    Chattering came from two conditions that contradicted each other: catch-up resumed time
    mode as soon as the robot was as far along the path as the clock, while time mode left
    again at once when the robot was still more than ``max_lag`` away (an unreachable final
    pose gives exactly that, every step). Now every switch but two waits out ``min_dwell``: a
    blocked reference leaves time mode at once, and a robot back within ``resume_lag`` resumes
    at once (inside the band that time mode keeps). Waiting and holding keep one fixed pose
    instead of the robot's drifting own.
    """

    def __init__(self, opts: TrackingOptions, trajectory: ReferenceTrajectory, line: Polyline, t0: float, pose):
        self.opts, self.trajectory, self.line = opts, trajectory, line
        self.mode, self.since = TIME, t0
        self.hold_pose: Pose2D | None = None
        self.switches = 0
        # Closest approach to the final pose, furthest progress along the env's global path, and
        # when either last improved by 5 cm: a detour that leads away from the goal is progress.
        self._best, self._best_s, self._best_t = math.inf, -math.inf, t0

    def _set(self, mode: str, t: float, pose: Pose2D) -> str:
        if mode != self.mode:
            self.mode, self.since = mode, t
            self.switches += 1
            self.hold_pose = pose if mode in (WAIT, HOLD) else None
        return mode

    def update(
        self, t: float, pose: Pose2D, points: np.ndarray, footprint: _Footprint, progress: float | None = None
    ) -> str:
        """The mode for the next step from the robot's pose, the lidar points (world frame) now and
        its arc length along the env's global path (``progress``, when the env has a planner)."""
        opts, traj = self.opts, self.trajectory
        if self.mode == HOLD:
            return HOLD
        end = traj.end
        to_end = math.hypot(pose.x - end.x, pose.y - end.y)
        if t >= traj.t_end:
            s_path = -math.inf if progress is None else progress
            if to_end < self._best - 0.05 or s_path > self._best_s + 0.05:
                self._best, self._best_s, self._best_t = min(to_end, self._best), max(s_path, self._best_s), t
            elif t - max(self._best_t, traj.t_end) >= opts.stall_time:
                logger.warning(
                    "no progress towards the final pose (%.2f, %.2f) for %.0f s after the reference ended: holding "
                    "at (%.2f, %.2f), %.2f m from it", end.x, end.y, opts.stall_time, pose.x, pose.y, to_end,
                )  # fmt: skip
                return self._set(HOLD, t, pose)
        ahead = traj.sample_many(np.arange(t, t + opts.preview + 1e-9, 0.1))
        blocked = any(footprint.contains_any(Pose2D(*p), points, opts.blocked_margin) for p in ahead)
        ref = traj.sample(t)
        lag = math.hypot(pose.x - ref.x, pose.y - ref.y)
        dwelt = t - self.since >= opts.min_dwell - 1e-9
        if self.mode == TIME:
            if blocked or (dwelt and lag > opts.max_lag):
                return self._set(CATCH_UP, t, pose)
            return TIME
        # Caught up (within resume_lag, inside the max_lag band time mode keeps) resumes at once;
        # the weaker "as far along the path" and the catch-up / wait switches wait out the dwell.
        if not blocked and lag <= opts.resume_lag:
            return self._set(TIME, t, pose)
        if not dwelt:
            return self.mode
        lead = self.line.project(pose.translation)[0] - self.line.project(ref.translation)[0]  # m along the path
        if not blocked and lead >= 0.0:
            return self._set(TIME, t, pose)
        if self.mode == WAIT:
            return WAIT if lead > 0.5 * opts.max_lead else self._set(CATCH_UP, t, pose)
        return self._set(WAIT, t, pose) if lead > opts.max_lead else CATCH_UP


def _finish(trajectory, world, seed, rec, collisions, reached, statuses, uncertified, footprint, world_map, opts, wall):
    t = np.asarray(rec["t"])
    poses = np.asarray(rec["poses"])
    reference = np.array([trajectory.sample(s).as_array() for s in t])
    position_error = np.hypot(*(poses[:, :2] - reference[:, :2]).T)
    heading_error = np.array([wrap_angle(a - b) for a, b in zip(poses[:, 2], reference[:, 2], strict=True)])
    path = Polyline(trajectory.path_points(0.02))
    s_robot, path_deviation = path.project_many(poses[:, :2])
    speed = np.r_[0.0, np.hypot(*np.diff(poses[:, :2], axis=0).T) / np.diff(t)]
    mode = np.asarray(rec["mode"])
    # Where the reference itself runs through obstacles: its footprint every 0.05 s of its clock.
    ref_t = np.arange(trajectory.t0, trajectory.t_end + 0.05, 0.05)
    ref_poses = trajectory.sample_many(ref_t)
    ref_blocked = footprint.overlaps(world_map, ref_poses)
    s_ref, _ = path.project_many(ref_poses[:, :2])
    blocked = ref_blocked[np.clip(np.round((t - trajectory.t0) / 0.05).astype(int), 0, len(ref_t) - 1)]
    interventions = _bends(t, poses, mode, s_robot, path_deviation, path, s_ref, ref_blocked, opts.bend_threshold)
    during = t <= trajectory.t_end + 1e-9
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    metrics = {
        "rms_position_error": float(np.sqrt(np.mean(position_error[during] ** 2))),
        "max_position_error": float(position_error[during].max()),
        "rms_heading_error": float(np.sqrt(np.mean(heading_error[during] ** 2))),
        "max_heading_error": float(np.abs(heading_error[during]).max()),
        "rms_path_deviation": float(np.sqrt(np.mean(path_deviation**2))),
        "max_path_deviation": float(path_deviation.max()),
        "final_position_error": float(math.hypot(*(poses[-1, :2] - trajectory.end.translation))),
        "collisions": collisions,
        "min_clearance": float(np.min(rec["clearance"])),
        "reference_max_speed": float(trajectory.max_speed),
        "average_speed": float(np.sum(speed[1:] * np.diff(t)) / max(t[-1] - t[0], 1e-9)),
        "max_speed": float(speed.max()),
        "duration": float(t[-1] - t[0]),
        "reference_duration": float(trajectory.duration),
        "reached_end": bool(reached),
        "catch_up_time": float(np.sum(mode[1:] == CATCH_UP) * dt),
        "wait_time": float(np.sum(mode[1:] == WAIT) * dt),
        "reference_blocked_time": float(np.sum(ref_blocked) * 0.05),
        "interventions": len(interventions),
        "uncertified_commands": int(uncertified),
    }
    return TrackingResult(
        trajectory=trajectory, world=world, seed=seed, t=t, poses=poses, reference=reference,
        commanded=np.asarray(rec["commanded"]), mode=mode, position_error=position_error,
        heading_error=heading_error, path_deviation=path_deviation, speed=speed,
        clearance=np.asarray(rec["clearance"]), reference_blocked=blocked, collisions=collisions,
        reached_end=reached, interventions=interventions, metrics=metrics, statuses=statuses,
        footprint=footprint.vertices, circles=np.asarray(world_map.circles), boxes=np.asarray(world_map.boxes),
        bounds=tuple(world_map.bounds), wall_time=wall,
    )  # fmt: skip


def _bends(t, poses, mode, s_robot, deviation, path, s_ref, ref_blocked, threshold, gap: float = 0.5):
    """The intervals in which the robot was more than ``threshold`` off the reference path (merged
    across gaps under ``gap`` seconds), each located by arc length along the path: the robot lags in
    time, so whether the reference ran through an obstacle there is read off the reference samples
    whose path position lies within the interval's span (plus 0.3 m either side)."""
    idx = np.flatnonzero(deviation > threshold)
    if not len(idx):
        return []
    groups, start, prev = [], idx[0], idx[0]
    for k in idx[1:]:
        if t[k] - t[prev] > gap:
            groups.append((start, prev))
            start = k
        prev = k
    groups.append((start, prev))
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    out = []
    for a, b in groups:
        sl = slice(a, b + 1)
        s_lo, s_hi = float(s_robot[sl].min()), float(s_robot[sl].max())
        near = (s_ref >= s_lo - 0.3) & (s_ref <= s_hi + 0.3)
        k = a + int(np.argmax(deviation[sl]))
        out.append(
            Intervention(
                t_start=float(t[a]), t_end=float(t[b]), start=path.point_at(s_lo)[0], end=path.point_at(s_hi)[0],
                max_deviation=float(deviation[k]), where=poses[k, :2].copy(),
                reference_blocked=bool(ref_blocked[near].any()),
                catch_up_time=float(np.sum(mode[sl] == CATCH_UP) * dt),
            )
        )  # fmt: skip
    return out


# ----------------------------------------------------------------------------------------------
def step_rows(result: TrackingResult) -> list[dict]:
    """One CSV row per control step."""
    rows = []
    for k in range(len(result.t)):
        rows.append(
            {
                "t": round(float(result.t[k]), 4),
                "x": round(float(result.poses[k, 0]), 5),
                "y": round(float(result.poses[k, 1]), 5),
                "yaw": round(float(result.poses[k, 2]), 5),
                "ref_x": round(float(result.reference[k, 0]), 5),
                "ref_y": round(float(result.reference[k, 1]), 5),
                "ref_yaw": round(float(result.reference[k, 2]), 5),
                "position_error": round(float(result.position_error[k]), 5),
                "heading_error": round(float(result.heading_error[k]), 5),
                "path_deviation": round(float(result.path_deviation[k]), 5),
                "speed": round(float(result.speed[k]), 4),
                "clearance": round(float(result.clearance[k]), 4),
                "mode": str(result.mode[k]),
                "reference_blocked": int(result.reference_blocked[k]),
            }
        )
    return rows


def write_report(result: TrackingResult, out: str | Path = "results", name: str = "track", command: str = ""):
    """Markdown + CSV + PNG of a run; returns the :class:`sos_nav.experiments.Report` paths."""
    from .experiments import Report, machine
    from .reports import markdown_table, write_csv

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    md, csv_path, png = out / f"{name}.md", out / f"{name}.csv", out / f"{name}.png"
    write_csv(csv_path, step_rows(result))
    plot_tracking(result, png)
    m = result.metrics
    where = f"world {result.world!r}" + (f", seed {result.seed}" if result.seed is not None else "")
    pairs = [
        ("RMS / max position error (m)", f"{m['rms_position_error']:.4f} / {m['max_position_error']:.4f}"),
        ("RMS / max heading error (rad)", f"{m['rms_heading_error']:.4f} / {m['max_heading_error']:.4f}"),
        ("RMS / max path deviation (m)", f"{m['rms_path_deviation']:.4f} / {m['max_path_deviation']:.4f}"),
        ("final position error (m)", f"{m['final_position_error']:.4f}"),
        ("collisions", str(m["collisions"])),
        ("min clearance (m)", f"{m['min_clearance']:.4f}"),
        ("reference max speed (m/s)", f"{m['reference_max_speed']:.3f}"),
        ("driven average / max speed (m/s)", f"{m['average_speed']:.3f} / {m['max_speed']:.3f}"),
        ("duration / reference duration (s)", f"{m['duration']:.2f} / {m['reference_duration']:.2f}"),
        ("reached the final pose", "yes" if m["reached_end"] else "no"),
        ("time in catch-up mode / waiting for the clock (s)", f"{m['catch_up_time']:.2f} / {m['wait_time']:.2f}"),
        ("time the reference ran through obstacles (s)", f"{m['reference_blocked_time']:.2f}"),
        ("mode switches (time / catch-up / wait / hold)", str(m.get("mode_switches", "-"))),
        ("uncertified commands", str(m["uncertified_commands"])),
        ("optimization time avg (ms)", f"{m['optimization_ms_avg']:.3f}"),
    ]
    summary = [{"metric": k, "value": v} for k, v in pairs]
    lines = [
        f"# Trajectory tracking, {where}",
        "",
        f"`{command}`" if command else "",
        "",
        f"{len(result.t) - 1} control steps in {result.wall_time:.1f} s on {machine()}.",
        "Position and heading errors are against the time-indexed reference up to its last time; path "
        "deviation is the distance from the robot to the reference path. Solver statuses: "
        + ", ".join(f"{k} {v}" for k, v in sorted(result.statuses.items()))
        + ".",
        "",
        markdown_table(summary),
        "",
        "## Interventions (where the driven path bent away from the reference)",
        "",
    ]
    if result.interventions:
        lines.append(
            markdown_table(
                [
                    {
                        "#": i + 1,
                        "t (s)": f"{iv.t_start:.2f} - {iv.t_end:.2f}",
                        "path from": f"({iv.start[0]:.2f}, {iv.start[1]:.2f})",
                        "path to": f"({iv.end[0]:.2f}, {iv.end[1]:.2f})",
                        "max bend (m)": f"{iv.max_deviation:.3f}",
                        "at": f"({iv.where[0]:.2f}, {iv.where[1]:.2f})",
                        "reference through an obstacle": "yes" if iv.reference_blocked else "no",
                        "catch-up (s)": f"{iv.catch_up_time:.2f}",
                    }
                    for i, iv in enumerate(result.interventions)
                ]
            )
        )
    else:
        threshold = result.extras.get("options", TrackingOptions()).bend_threshold
        lines.append(f"None: the robot stayed within {threshold} m of the reference path.")
    lines += ["", f"![tracking]({png.name})", ""]
    text = "\n".join(lines)
    md.write_text(text)
    return Report(md, csv_path, png, text, [])


def plot_tracking(result: TrackingResult, path: Path, footprint_every: float = 2.0) -> None:
    """The map with the reference, the driven path and footprints every ``footprint_every``
    seconds (interventions marked), above the errors, speed and clearance over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon

    from envs.world_map import WorldMap

    x0, x1, y0, y1 = result.bounds
    aspect = (y1 - y0) / (x1 - x0)
    map_h = float(np.clip(12 * aspect, 2.5, 9.0))
    fig = plt.figure(figsize=(12, map_h + 6.5))
    gs = fig.add_gridspec(4, 1, height_ratios=[map_h, 2.0, 2.0, 2.0])
    ax = fig.add_subplot(gs[0])
    world = WorldMap(result.bounds, result.circles, result.boxes)
    for x, y, r in world.circles:
        ax.add_patch(Circle((x, y), r, color="0.35"))
    for corners in world.box_corners():
        ax.add_patch(Polygon(corners, color="0.35"))
    ref = result.trajectory.path_points(0.02)
    ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1.0, label="reference")
    ax.plot(result.poses[:, 0], result.poses[:, 1], color="tab:blue", lw=1.3, label="driven")
    step = max(1, int(round(footprint_every / max(float(np.median(np.diff(result.t))), 1e-9))))
    for pose in result.poses[::step]:
        ax.add_patch(Polygon(Pose2D(*pose).transform(result.footprint), fill=False, ec="tab:blue", lw=0.6, alpha=0.7))
    for i, iv in enumerate(result.interventions):
        ax.plot(*iv.where, "o", color="tab:red", ms=5)
        ax.annotate(f"{i + 1}: {iv.max_deviation:.2f} m", iv.where, textcoords="offset points", xytext=(4, 6),
                    fontsize=7, color="tab:red")  # fmt: skip
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(
        f"{result.world}: {result.metrics['collisions']} collisions, {len(result.interventions)} interventions"
    )
    catch = result.mode != TIME
    series = [
        (gs[1], [(result.position_error, "position error (m)"), (result.path_deviation, "path deviation (m)")]),
        (gs[2], [(np.abs(result.heading_error), "|heading error| (rad)"), (result.speed, "speed (m/s)")]),
        (gs[3], [(result.clearance, "clearance (m)")]),
    ]
    axes = []
    for spec, curves in series:
        a = fig.add_subplot(spec, sharex=axes[0] if axes else None)
        for y, label in curves:
            a.plot(result.t, y, lw=1.0, label=label)
        if catch.any():
            a.fill_between(result.t, 0, 1, where=catch, transform=a.get_xaxis_transform(), color="tab:orange",
                           alpha=0.15, label="catch-up / wait")  # fmt: skip
        a.axvline(result.trajectory.t_end, color="0.5", lw=0.8, ls=":")
        a.grid(alpha=0.3)
        a.legend(loc="upper right", fontsize=7)
        axes.append(a)
    axes[-1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
