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
   the goal pose itself.

Progress monitoring: the reactive controller can stall in front of an obstacle whose face
points at the reference (a local minimum) or at a gap the point planner deems passable but the
body does not fit. When the robot advances less than ``stall_distance`` along the global path in
``stall_time`` seconds, a virtual obstacle of the robot's radius is put on the local path just
ahead of it (kept for ``memory_time`` seconds) and the planner replans around it.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from sos_safety import Pose2D

from .planning import OccupancyGrid, plan

logger = logging.getLogger(__name__)


def polyline_project(path: np.ndarray, point: np.ndarray) -> tuple[float, float, int]:
    """``(arc_length, distance, segment)`` of the point of ``path`` nearest to ``point``."""
    a, b = path[:-1], path[1:]
    ab = b - a
    L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    t = np.clip(np.einsum("ij,ij->i", point - a, ab) / L2, 0.0, 1.0)
    q = a + t[:, None] * ab
    d = np.hypot(*(q - point).T)
    k = int(np.argmin(d))
    seg = np.sqrt(L2)
    s = float(seg[:k].sum() + t[k] * seg[k])
    return s, float(d[k]), k


def polyline_point(path: np.ndarray, s: float) -> tuple[np.ndarray, float]:
    """Point at arc length ``s`` (clamped) and the heading of the segment it lies on."""
    seg = np.hypot(*np.diff(path, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = float(np.clip(s, 0.0, cum[-1]))
    k = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1))
    while seg[k] < 1e-12 and k > 0:
        k -= 1
    t = (s - cum[k]) / max(seg[k], 1e-12)
    d = path[k + 1] - path[k]
    return path[k] + t * d, math.atan2(d[1], d[0])


def polyline_length(path: np.ndarray) -> float:
    return float(np.hypot(*np.diff(path, axis=0).T).sum())


def points_near_polyline(points: np.ndarray, path: np.ndarray, radius: float) -> bool:
    """Some point lies within ``radius`` of the polyline."""
    if len(points) == 0 or len(path) < 2:
        return False
    a, b = path[:-1], path[1:]
    ab = b - a
    L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    rel = points[:, None, :] - a[None, :, :]
    t = np.clip(np.einsum("nkj,kj->nk", rel, ab) / L2, 0.0, 1.0)
    d = rel - t[..., None] * ab[None]
    return bool(np.any(np.einsum("nkj,nkj->nk", d, d) < radius * radius))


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
    ):
        self.global_path = np.asarray(global_path, dtype=float)
        self.goal = goal
        self.inflation, self.robot_radius = float(inflation), float(robot_radius)
        self.sensor_range, self.dt = float(sensor_range), float(control_dt)
        self.lookahead, self.resolution = float(lookahead), float(resolution)
        self.horizon = float(horizon) if horizon is not None else 0.8 * self.sensor_range
        self.stall_steps = max(1, int(round(stall_time / self.dt)))
        self.stall_distance, self.max_deviation = float(stall_distance), float(max_deviation)
        self.memory_steps = int(round(memory_time / self.dt))
        self.total_length = polyline_length(self.global_path)
        self.reset()

    def reset(self) -> None:
        self.path: np.ndarray | None = None
        self.step_count = 0
        self.progress_history: list[float] = []
        self.virtual: list[tuple[np.ndarray, int]] = []  # (centre, expiry step)
        self.n_replans = 0
        self.n_stalls = 0

    def progress(self, position: np.ndarray) -> float:
        """Arc length of the robot's projection on the global path."""
        return polyline_project(self.global_path, position)[0]

    # ------------------------------------------------------------------------------------------
    def update(self, pose: Pose2D, points_world: np.ndarray) -> LocalPlan:
        self.step_count += 1
        pos = pose.translation
        s_robot = self.progress(pos)
        stalled = self._check_stall(s_robot, pos)
        self.virtual = [(c, e) for c, e in self.virtual if e > self.step_count]
        obstacles = points_world
        if self.virtual:
            obstacles = np.vstack([points_world, self._virtual_points()])

        s_goal = min(s_robot + self.horizon, self.total_length)
        local_goal, _ = polyline_point(self.global_path, s_goal)
        replanned = False
        if stalled or not self._path_valid(pos, local_goal, obstacles):
            replanned = True
            self.path = self._replan(pos, s_robot, s_goal, local_goal, obstacles)
        return LocalPlan(self._reference(pos), self.path, replanned, stalled)

    # ------------------------------------------------------------------------------------------
    def _check_stall(self, s_robot: float, pos: np.ndarray) -> bool:
        self.progress_history.append(s_robot)
        if len(self.progress_history) <= self.stall_steps:
            return False
        old = self.progress_history[-1 - self.stall_steps]
        self.progress_history = self.progress_history[-self.stall_steps - 1 :]
        if s_robot - old >= self.stall_distance or self.path is None:
            return False
        # Block the local path just ahead of the robot (never the goal itself) and start a new
        # observation window.
        s, _, _ = polyline_project(self.path, pos)
        centre, _ = polyline_point(self.path, s + self.robot_radius + 0.2)
        if np.hypot(*(centre - self.goal.translation)) < self.robot_radius + self.lookahead:
            self.progress_history = [s_robot]
            return False
        self.virtual.append((centre, self.step_count + self.memory_steps))
        self.progress_history = [s_robot]
        self.n_stalls += 1
        logger.info("stall detected at s=%.2f m; blocking (%.2f, %.2f) and replanning", s_robot, *centre)
        return True

    def _virtual_points(self) -> np.ndarray:
        ang = np.linspace(0, 2 * math.pi, 16, endpoint=False)
        ring = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        pts = [c + rr * ring for c, _ in self.virtual for rr in np.linspace(0.0, self.robot_radius, 4)]
        return np.vstack(pts)

    def _path_valid(self, pos: np.ndarray, local_goal: np.ndarray, obstacles: np.ndarray) -> bool:
        if self.path is None:
            return False
        s, dev, _ = polyline_project(self.path, pos)
        remaining = self.path[-1] - local_goal
        if dev > self.max_deviation or np.hypot(*remaining) > 0.5 * self.horizon:
            return False
        ahead = self._trim(self.path, s)
        # One grid cell of hysteresis: JPS plans on cells inflated by the full radius, so a path
        # it returns can pass slightly closer than that to a point between cell centres.
        return not points_near_polyline(obstacles, ahead, self.inflation - self.resolution)

    @staticmethod
    def _trim(path: np.ndarray, s: float) -> np.ndarray:
        """The part of ``path`` beyond arc length ``s``."""
        seg = np.hypot(*np.diff(path, axis=0).T)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        k = int(np.searchsorted(cum, s, side="right"))
        start, _ = polyline_point(path, s)
        return np.vstack([start, path[k:]]) if k < len(path) else np.vstack([start, path[-1]])

    def _replan(self, pos, s_robot, s_goal, local_goal, obstacles) -> np.ndarray:
        self.n_replans += 1
        straight = np.vstack([pos, local_goal])
        if s_goal >= self.total_length:
            straight = np.vstack([pos, self.goal.translation])
        if not points_near_polyline(obstacles, straight, self.inflation):
            return straight
        near = obstacles[np.hypot(*(obstacles - pos).T) < self.sensor_range + 1.0]
        grid = OccupancyGrid.from_points(near, pos, self.sensor_range, self.resolution, self.inflation)
        path = plan(grid, pos, straight[-1])
        if path is None or polyline_length(path) < 0.25 * self.lookahead:
            # No way found (or only to a cell next to the robot): head for the local goal and
            # let the certified controller keep the robot safe while the scan changes.
            logger.debug("JPS found no useful local path; following the straight line")
            return straight
        return np.asarray(path, dtype=float)

    def _reference(self, pos: np.ndarray) -> Pose2D:
        goal = self.goal
        if np.hypot(*(goal.translation - pos)) <= self.lookahead:
            return goal
        s, _, _ = polyline_project(self.path, pos)
        point, heading = polyline_point(self.path, s + self.lookahead)
        return Pose2D(point[0], point[1], heading)
