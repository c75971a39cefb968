"""The local reference: lookahead on the global path, Jump Point Search around what the lidar sees.

As in the paper, the robot is a point for planning: the occupancy grid built from the current
scan is inflated by the robot's inscribed radius (plus the free region's margin, so that the
planner does not send the robot at gaps the certified controller must refuse). Each step:

1. The local goal is the point of the global path ``horizon`` metres beyond the robot's
   projection on it (inside the sensor range).
2. The current local path is kept while it stays clear of the scan (no lidar point within the
   inflation radius of it), still leads towards the local goal and the robot stays near it.
   Otherwise the global path itself is used if it is clear up to the local goal, else JPS plans
   from the robot to the local goal on the scan's grid (:func:`envs.planning.plan`).
3. The reference pose is the point ``lookahead`` metres along the local path from the robot's
   projection on it, with the heading of the path there; within ``lookahead`` of the goal it is
   the goal pose itself. With ``visible_reference`` (user maps: doors off corridors) that point
   is pulled back along the path, to 0.25 m at the least, until the straight line from the
   robot to it keeps the inflation radius from every point: the reference never sits behind a
   door jamb.

Wider gaps first: with ``prefer_clearance`` (the envs' ``plan_clearance``, 0.1 m) every replan
first grows the obstacles by that much more and falls back to the robot's own inflation only
when nothing is found. A point path through a gap that barely passes the inscribed radius can
lead a long body into a pocket it cannot turn in (measured: forest seed 23 stalled there until
the 300 s limit; with the wider first try it crossed in 80 s).

Progress monitoring: the reactive controller can stall in front of an obstacle whose face
points at the reference (a local minimum) or at a gap the point planner deems passable but the
body does not fit. When the robot advances less than ``stall_distance`` along the global path in
``stall_time`` seconds, a virtual obstacle (a disk of the robot's inscribed radius) is put on the
local path just ahead of it, kept for ``memory_time`` seconds, and the planner replans around
it. If the robot stalls again at a spot already blocked, or JPS finds no way out, it backs out:
the reference follows the robot's own recent trajectory backwards (with the headings it had
there) for ``backtrack_distance`` metres, then the planner replans with the blocked spots in
memory.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from sos_safety import Pose2D

from .planning import OccupancyGrid, plan
from .polyline import Polyline

logger = logging.getLogger(__name__)


@dataclass
class LocalPlan:
    """What :meth:`LocalPlanner.update` returns (world frame)."""

    reference: Pose2D
    path: np.ndarray
    replanned: bool
    stalled: bool


class LocalPlanner:
    """Local references along ``global_path`` ending at ``goal`` (see the module docstring)."""

    def __init__(
        self,
        global_path: np.ndarray,
        goal: Pose2D,
        *,
        inflation: float,
        robot_radius: float,
        sensor_range: float,
        control_dt: float,
        lookahead: float = 1.0,
        horizon: float | None = None,
        resolution: float = 0.1,
        stall_time: float = 4.0,
        stall_distance: float = 0.15,
        memory_time: float = 20.0,
        max_deviation: float = 0.6,
        backtrack_distance: float = 1.5,
        block_radius: float | None = None,
        prefer_clearance: float = 0.0,
        visible_reference: bool = False,
    ):
        self.global_path = Polyline(global_path)
        self.goal = goal
        self.inflation, self.robot_radius = float(inflation), float(robot_radius)
        self.block_radius = float(block_radius) if block_radius is not None else 0.5 * self.robot_radius
        self.sensor_range, self.dt = float(sensor_range), float(control_dt)
        self.lookahead, self.resolution = float(lookahead), float(resolution)
        self.horizon = float(horizon) if horizon is not None else 0.8 * self.sensor_range
        self.stall_steps = max(1, int(round(stall_time / self.dt)))
        self.stall_distance, self.max_deviation = float(stall_distance), float(max_deviation)
        self.memory_steps = int(round(memory_time / self.dt))
        self.backtrack_distance = float(backtrack_distance)
        self.visible_reference = bool(visible_reference)
        if not (math.isfinite(prefer_clearance) and prefer_clearance >= 0):
            raise ValueError(f"prefer_clearance must be >= 0, got {prefer_clearance!r}")
        # Replanning tries the wider inflation first and falls back to the one the robot needs.
        self._inflations = (
            (self.inflation + prefer_clearance, self.inflation) if prefer_clearance > 0 else (self.inflation,)
        )
        self.reset()

    def reset(self) -> None:
        self.path: Polyline | None = None
        self.step_count = 0
        self.progress_history: list[float] = []
        self.virtual: list[tuple[np.ndarray, int]] = []  # (centre, expiry step)
        self._virtual_cache: tuple[tuple, np.ndarray | None] = ((), None)
        self.history: list[np.ndarray] = []  # driven poses (x, y, yaw), for backing out
        self.backtrack: tuple[Polyline, np.ndarray] | None = None  # (path, yaw per vertex)
        self.n_replans = 0
        self.n_stalls = 0
        self.n_backtracks = 0
        self._stuck = False

    def progress(self, position: np.ndarray) -> float:
        """Arc length of the robot's projection on the global path."""
        return self.global_path.project(position)[0]

    # ------------------------------------------------------------------------------------------
    def update(self, pose: Pose2D, points_world: np.ndarray, progress: float | None = None) -> LocalPlan:
        """One planning step from the robot's world ``pose`` and the scan's world points
        (``progress``: the robot's arc length on the global path, if already known)."""
        self.step_count += 1
        pos = pose.translation
        self._record(pose)
        alive = [(c, e) for c, e in self.virtual if e > self.step_count]
        if len(alive) != len(self.virtual):
            self.virtual = alive
        obstacles = np.vstack([points_world, self._virtual_points()]) if self.virtual else points_world
        if self.backtrack is not None:
            reference = self._backtrack_reference(pos)
            if reference is not None:
                return LocalPlan(reference, self.backtrack[0].points, False, False)
            self.path = None  # backed out: plan afresh

        s_robot = self.progress(pos) if progress is None else progress
        stalled = self._check_stall(s_robot, pos)
        s_goal = min(s_robot + self.horizon, self.global_path.length)
        local_goal, _ = self.global_path.point_at(s_goal)
        s_path = None if stalled else self._valid_path_position(pos, local_goal, obstacles)
        replanned = s_path is None
        if replanned:
            path = self._replan(pos, s_goal, local_goal, obstacles)
            if path is None or (stalled and self._stuck):
                reference = self._backtrack_reference(pos) if self._start_backtrack() else None
                if reference is not None:
                    return LocalPlan(reference, self.backtrack[0].points, True, stalled)
                path = self._straight(pos, s_goal, local_goal)
            self.path = path
            s_path = self.path.project(pos)[0]
        return LocalPlan(self._reference(pos, s_path, obstacles), self.path.points, replanned, stalled)

    # ------------------------------------------------------------------------------------------
    def _record(self, pose: Pose2D) -> None:
        last = self.history[-1] if self.history else None
        # np.hypot of the float differences: the same values as of the array difference
        if last is None or np.hypot(float(last[0]) - pose.x, float(last[1]) - pose.y) > 0.02:
            self.history.append(pose.as_array())
            del self.history[: -int(10 * self.backtrack_distance / 0.02)]

    def _check_stall(self, s_robot: float, pos: np.ndarray) -> bool:
        self._stuck = False
        self.progress_history.append(s_robot)
        if len(self.progress_history) <= self.stall_steps:
            return False
        old = self.progress_history[-1 - self.stall_steps]
        self.progress_history = self.progress_history[-self.stall_steps - 1 :]
        if s_robot - old >= self.stall_distance or self.path is None:
            return False
        # Block the local path just ahead of the robot (never the goal itself) and start a new
        # observation window.
        s, _ = self.path.project(pos)
        centre, _ = self.path.point_at(s + self.robot_radius + 0.2)
        self.progress_history = [s_robot]
        if np.hypot(*(centre - self.goal.translation)) < self.robot_radius + self.lookahead:
            return False
        self.n_stalls += 1
        # Stalled again where a block already stands: the way ahead is closed, back out.
        self._stuck = any(np.hypot(*(c - centre)) < self.robot_radius for c, _ in self.virtual)
        if not self._stuck:
            self.virtual.append((centre, self.step_count + self.memory_steps))
        logger.info("stall at s=%.2f m; blocking (%.2f, %.2f)%s", s_robot, *centre, ", backing out" * self._stuck)
        return True

    def _start_backtrack(self) -> bool:
        """Follow the driven trajectory backwards for ``backtrack_distance`` metres."""
        if len(self.history) < 2:
            return False
        H = np.asarray(self.history[::-1])
        steps = np.hypot(*np.diff(H[:, :2], axis=0).T)
        k = int(np.searchsorted(np.cumsum(steps), self.backtrack_distance)) + 2
        H = H[:k]
        if len(H) < 2 or np.sum(steps[: k - 1]) < 0.2:
            return False
        self.backtrack = (Polyline(H[:, :2]), H[:, 2])
        self.n_backtracks += 1
        self.progress_history = []  # now the arc length along the backtrack path
        return True

    def _backtrack_reference(self, pos: np.ndarray) -> Pose2D | None:
        """The reference while backing out, or None once done (or stuck: then plan afresh)."""
        path, yaws = self.backtrack
        s, _ = path.project(pos)
        self.progress_history.append(s)
        window = self.progress_history[-1 - self.stall_steps :]
        stuck = len(window) > self.stall_steps and window[-1] - window[0] < self.stall_distance
        if path.length - s < 0.1 or stuck:
            self.backtrack = None
            self.history = []
            self.progress_history = []
            return None
        target = min(s + self.lookahead, path.length)
        point, _ = path.point_at(target)
        return Pose2D(point[0], point[1], yaws[min(path.segment_at(target) + 1, len(yaws) - 1)])

    def _virtual_points(self) -> np.ndarray:
        """Points filling the virtual obstacles (kept until the set of obstacles changes)."""
        key = tuple(id(c) for c, _ in self.virtual)
        if self._virtual_cache[0] != key:
            ang = np.linspace(0, 2 * math.pi, 16, endpoint=False)
            ring = np.stack([np.cos(ang), np.sin(ang)], axis=1)
            pts = [c + rr * ring for c, _ in self.virtual for rr in np.linspace(0.0, self.block_radius, 3)]
            self._virtual_cache = (key, np.vstack(pts))
        return self._virtual_cache[1]

    def _valid_path_position(self, pos: np.ndarray, local_goal: np.ndarray, obstacles: np.ndarray) -> float | None:
        """The robot's arc length on the current local path if that path is still usable, else None."""
        if self.path is None:
            return None
        s, dev = self.path.project(pos)
        end_x, end_y = self.path.points[-1].tolist()
        if dev > self.max_deviation or np.hypot(end_x - local_goal[0], end_y - local_goal[1]) > 0.5 * self.horizon:
            return None
        ends_at_goal = np.hypot(end_x - self.goal.x, end_y - self.goal.y) < 1e-6
        if not ends_at_goal and self.path.length - s < self.lookahead:
            return None  # running out of path short of the goal: extend it
        # One grid cell of hysteresis: JPS plans on cells inflated by the full radius, so a path
        # it returns can pass slightly closer than that to a point between cell centres.
        if self.path.near(obstacles, self.inflation - self.resolution, s_from=s):
            return None
        return s

    def _straight(self, pos, s_goal, local_goal) -> Polyline:
        end = self.goal.translation if s_goal >= self.global_path.length else local_goal
        return Polyline(np.vstack([pos, end]))

    def _replan(self, pos, s_goal, local_goal, obstacles) -> Polyline | None:
        """The straight line to the local goal if it is clear, else a JPS path, else None; with
        ``prefer_clearance`` both are first tried with the obstacles grown by that much more."""
        self.n_replans += 1
        straight = self._straight(pos, s_goal, local_goal)
        near = None
        for inflation in self._inflations:
            if not straight.near(obstacles, inflation):
                return straight
            if near is None:
                near = obstacles[np.hypot(*(obstacles - pos).T) < self.sensor_range + 1.0]
            grid = OccupancyGrid.from_points(near, pos, self.sensor_range, self.resolution, inflation)
            path = plan(grid, pos, straight.points[-1])
            # A path of only a cell or two: no way out from here at this inflation.
            if path is not None and len(path) >= 2 and Polyline(path).length >= 0.25 * self.lookahead:
                return Polyline(path)
        logger.debug("JPS found no local path")
        return None

    def _reference(self, pos: np.ndarray, s_path: float, obstacles: np.ndarray) -> Pose2D:
        goal = self.goal
        if np.hypot(goal.x - pos[0], goal.y - pos[1]) <= self.lookahead:
            return goal
        target = s_path + self.lookahead
        point, heading = self.path.point_at(target)
        if self.visible_reference:
            # Around a corner (a door off a corridor) the point ahead on the path can lie behind
            # the jamb: the controller, heading straight for it, would stall against the wall.
            # Pull it back along the path until the robot sees it with the planner's clearance.
            while target - s_path > 0.25 and Polyline(np.vstack([pos, point])).near(obstacles, self.inflation):
                target -= 0.1
                point, heading = self.path.point_at(target)
        return Pose2D(point[0], point[1], heading)
