"""What the sampling baselines (:mod:`agents.dwa`, :mod:`agents.mppi`) share: their view of a step
(the scan as points, the reference, the local path and the goal in the body frame), the command
held between updates, and the path-distance critic's geometry."""

from __future__ import annotations

import math
import time
from collections.abc import Iterable
from dataclasses import dataclass, fields, replace
from typing import Any, ClassVar

import numpy as np

from sos_safety import InputError, Pose2D, Shape

from .costmap import LocalCostmap, scan_points
from .fields import check_observation


@dataclass
class LocalView:
    """One update's inputs, all in the body frame of the robot's odometry pose.

    ``points`` the lidar returns ``(N, 2)``; ``reference`` the env's local reference (the same
    pose :class:`agents.SOSTrackerAgent` tracks); ``path`` the local path polyline ``(P, 2)``;
    ``goal`` the episode's goal pose; ``twist`` the last applied twist.
    """

    points: np.ndarray
    reference: Pose2D
    path: np.ndarray
    goal: Pose2D
    twist: np.ndarray


def local_view(obs: np.ndarray, info: dict, angles: np.ndarray, max_range: float) -> LocalView:
    """The :class:`LocalView` of a sos-nav observation and its info dict."""
    o = check_observation(obs, len(angles))
    reference = Pose2D.coerce(info["reference"], "info['reference']")
    goal = Pose2D(float(o[len(angles) + 4]), float(o[len(angles) + 5]), math.atan2(o[-4], o[-5]))
    odom = info.get("odometry_pose", info.get("pose"))
    world_path = np.asarray(info.get("local_path", np.zeros((0, 2))), dtype=float).reshape(-1, 2)
    if odom is not None and len(world_path):
        odom = Pose2D.coerce(odom, "info['odometry_pose']")
        path = (world_path - odom.translation) @ odom.rotation
    else:
        path = np.zeros((0, 2))
    if len(path) < 2:  # no path: the straight line to the reference stands in for it
        path = np.array([[0.0, 0.0], reference.translation])
    return LocalView(scan_points(o[: len(angles)], angles, max_range), reference, path, goal, o[-3:].copy())


def path_distance(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance (m) from each point ``(..., 2)`` to the polyline ``path (P >= 2, 2)``."""
    q = np.asarray(points, dtype=float)
    a, b = path[:-1], path[1:]
    ab = b - a
    L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    rel = q[..., None, :] - a  # (..., P-1, 2)
    t = np.clip(np.einsum("...ij,ij->...i", rel, ab) / L2, 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.min(np.linalg.norm(q[..., None, :] - closest, axis=-1), axis=-1)


class HeldCommand:
    """A command recomputed at ``rate_hz`` and held over the env steps between (the env steps at
    ``1 / control_dt``); ``control_dt=None`` recomputes every step."""

    def __init__(self, rate_hz: float, control_dt: float | None):
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise InputError(f"rate_hz must be positive, got {rate_hz!r}")
        if control_dt is not None and not (math.isfinite(control_dt) and control_dt > 0):
            raise InputError(f"control_dt must be positive, got {control_dt!r}")
        self.rate_hz = float(rate_hz)
        self.steps = 1 if control_dt is None else max(1, int(round(1.0 / (rate_hz * control_dt))))
        self.period = self.steps * control_dt if control_dt is not None else 1.0 / rate_hz
        self.reset()

    def reset(self) -> None:
        self.held, self.calls = None, 0

    def due(self) -> bool:
        """Whether this step recomputes (counts the call)."""
        due = self.held is None or self.calls % self.steps == 0
        self.calls += 1
        return due


def check_params(params: Any, what: str, positive: Iterable[str], integers: Iterable[str] = ()) -> None:
    """Every field of the dataclass ``params`` a finite number ``>= 0``; those named ``positive``
    above 0 and those named ``integers`` whole; raises :class:`~sos_safety.InputError` naming it."""
    for f in fields(params):
        value = getattr(params, f.name)
        if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
            raise InputError(f"{what} parameter {f.name} must be a finite number >= 0, got {value!r}")
    for name in positive:
        if getattr(params, name) <= 0:
            raise InputError(f"{what} parameter {name} must be positive, got {getattr(params, name)!r}")
    for name in integers:
        if int(getattr(params, name)) != getattr(params, name):
            raise InputError(f"{what} parameter {name} must be an integer, got {getattr(params, name)!r}")


class SamplingAgent:
    """What DWA and MPPI share as agents: the env's lidar, limits and step, a local costmap
    sized to the ``horizon`` their trajectories reach, and ``predict`` (the command recomputed
    at ``params.rate_hz`` by :meth:`plan` and held in between, with ``status="held"`` and no
    timings). Subclasses set ``Params`` (a dataclass with ``rate_hz`` and ``inflation_radius``)."""

    Params: ClassVar[type]

    def __init__(
        self,
        robot: Shape,
        angles: np.ndarray,
        lidar_range: float,
        low: np.ndarray,
        high: np.ndarray,
        params: Any,
        control_dt: float | None,
        horizon: float,
    ):
        self.params = params
        self.angles, self.lidar_range = np.asarray(angles, dtype=float), float(lidar_range)
        self.low, self.high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
        self.v_max = float(min(self.high[0], -self.low[0], self.high[1], -self.low[1]))
        reach = horizon * (self.v_max + float(robot.radius) * float(max(self.high[2], -self.low[2])))
        half = min(reach, self.lidar_range) + robot.radius + params.inflation_radius + 0.2
        self.costmap = LocalCostmap(robot, half_size=half, cutoff=params.inflation_radius)
        self.hold = HeldCommand(params.rate_hz, control_dt)

    @classmethod
    def for_env(cls, env, **kwargs):
        """An agent matched to a sos-nav env (its robot, lidar, limits and step); keyword
        arguments that name ``Params`` fields override them, the others go to the constructor."""
        u = env.unwrapped
        names = {f.name for f in fields(cls.Params)}
        params = replace(cls.Params(), **{k: v for k, v in kwargs.items() if k in names})
        extra = {k: v for k, v in kwargs.items() if k not in names}
        lidar = u._lidar
        return cls(
            u.robot, lidar.angles, u.lidar_range, u.action_space.low, u.action_space.high, params,
            control_dt=u.control_dt, **extra,
        )  # fmt: skip

    def plan(self, view: LocalView, info: dict) -> tuple[np.ndarray, Any]:
        """One update on the costmap of ``view``: the command and the diagnostics (a dataclass
        with ``solve_time`` and ``map_time``, filled in by :meth:`predict`)."""
        raise NotImplementedError

    def predict(self, obs: np.ndarray, info: dict) -> tuple[np.ndarray, Any]:
        """The command for one observation; between updates the held one (``status="held"``)."""
        if not self.hold.due():
            action, diag = self.hold.held
            return action.copy(), replace(diag, solve_time=None, map_time=None, status="held")
        t0 = time.perf_counter()
        view = local_view(obs, info, self.angles, self.lidar_range)
        self.costmap.update(view.points)
        t1 = time.perf_counter()
        action, diag = self.plan(view, info)
        diag = replace(diag, solve_time=time.perf_counter() - t1, map_time=t1 - t0)
        self.hold.held = (action, diag)
        return action.copy(), diag
