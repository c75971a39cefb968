"""Riemannian Motion Policies baseline (re-implemented from the description of Mattamala et al.,
"An Efficient Locally Reactive Controller for Safe Navigation in Visual Teach and Repeat
Missions", RA-L 2022).

The robot's acceleration ``a = (a_x, a_y, alpha)`` in se(2) (body frame) is the metric-weighted
least-squares resolution of several policies. Policy ``i`` gives a target acceleration ``a_i`` in
its own task space, a Jacobian ``J_i`` from se(2) to that space and a metric ``M_i`` (PSD):

    a* = (sum_i w_i J_i^T M_i J_i)^+ sum_i w_i J_i^T M_i a_i,

and the command is the twist ``v = a* * 1 s``, with its translation scaled into the disk
``|v_xy| <= v_max`` (the speed limit our controller obeys) and ``omega`` clipped. As in the
authors' system it is recomputed at ``rate_hz = 10`` and held in between (the env steps at
50 Hz). ``w_i`` are the preset's weights (:data:`PRESETS`). Every metric is
``activation * base`` with the activation floored at ``ACTIVATION_FLOOR = 0.01``;
``logistic(d; o, k) = 1 / (1 + exp(-k (d - o)))`` and ``inverse_logistic = 1 - logistic``.

Policies (``v`` the last applied twist, read from the observation; ``d_g`` the distance to the
local goal = ``info["reference"]``):

* ``geodesic_goal``: ``a = 2 g`` (``g`` the unit GDF descent direction at the robot centre),
  ``J = [I2 | 0]``, ``M = logistic(d_g; 0.5, 10) I2``;
* ``geodesic_heading``: ``a = 2 atan2(g_y, g_x)``, ``J = [0 0 1]``, same activation;
* ``goal_position``: ``a = 2 Log(T_goal)_xy`` (the se(2) logarithm of the goal pose in the body
  frame), ``J = [I2 | 0]``, ``M = inverse_logistic(d_g; 0.5, 10) I2``;
* ``goal_orientation``: ``a = 2 Log(T_goal)_theta``, ``J = [0 0 1]``, same activation;
* ``damping``: ``a = -0.01 v``, ``J = I3``, ``M = I3``;
* ``sdf_obstacle`` at each control point ``p`` (radius ``r``): with ``n`` the unit SDF gradient at
  ``p`` (pointing away from obstacles), ``d = max(sdf(p) - r, 0.01)`` and ``v_p = J_p v`` the point
  velocity, ``a = -(0.025 / d) (n . v_p) n``, ``J_p = [I2 | (-p_y, p_x)^T]`` (the rigid-body point
  Jacobian), ``M = inverse_logistic(d; 0.2, 1.0) n n^T``;
* ``sdf_obstacle_damping`` at each control point: ``a = +(0.1 / d) n`` (a push *away* from the
  obstacle, i.e. along ``n``), same Jacobian and metric.

Control points: the centre and the four footprint bounding-box corners ``(+-L/2, +-W/2)``.
Their radii are scaled to the robot, as the authors sized theirs for ANYmal: the centre's is
half the footprint's width plus ``clearance`` and each corner's is ``clearance`` (0.02 m), so the
control points' disks cover the body's sides and corners. The authors' own radii (0.35 m at the
centre, 0.36 m at each corner) inflate the 0.3 m x 0.63 m rectangle to about 1.35 m x 1.0 m:
every 0.4-1 m forest gap reads as blocked, all obstacle distances sit at the 0.01 m floor and the
robot creeps (measured: 0 of 4 forest runs reached the goal in 180 s; with the scaled radii 2 of
2 did, in 75-94 s).

This controller is **not certified**: :meth:`RMPAgent.predict` reports ``certified=False``, so
:func:`agents.rollout.rollout` counts every moving command as uncertified; that is expected for
a baseline.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from sos_safety import Pose2D, se2_log

from .fields import LocalFields, LocalGridBuilder, check_observation, limit_twist, point_jacobian

logger = logging.getLogger(__name__)

ACTIVATION_FLOOR = 0.01

#: Policy weights ``w_i`` per preset.
#:
#: * ``aggressive`` trusts the goal (geodesic) field: the goal policies are weighted 1 and the
#:   obstacle policies 0.5, so the robot commits to the GDF direction and lets the obstacle
#:   terms only bend it; it drives faster through gaps but brushes obstacles more.
#: * ``conservative`` trusts the obstacle (SDF) field: goal policies 0.5, obstacle policies 2, so
#:   near obstacles the repulsive metrics dominate and the robot slows down and keeps away.
#:
#: Damping keeps weight 1 in both. The ratio of 4 between the presets' obstacle-to-goal
#: weightings is our choice (the paper tunes per platform); it makes the two presets clearly
#: distinct without freezing the conservative one in the forest's 0.4 m gaps.
PRESETS: dict[str, dict[str, float]] = {
    "aggressive": {
        "geodesic_goal": 1.0,
        "geodesic_heading": 1.0,
        "goal_position": 1.0,
        "goal_orientation": 1.0,
        "damping": 1.0,
        "sdf_obstacle": 0.5,
        "sdf_obstacle_damping": 0.5,
    },
    "conservative": {
        "geodesic_goal": 0.5,
        "geodesic_heading": 0.5,
        "goal_position": 0.5,
        "goal_orientation": 0.5,
        "damping": 1.0,
        "sdf_obstacle": 2.0,
        "sdf_obstacle_damping": 2.0,
    },
}


def logistic(d: float, offset: float, steepness: float) -> float:
    """``1 / (1 + exp(-k (d - o)))``, rising from 0 to 1 around ``d = offset``."""
    z = -steepness * (d - offset)
    return 1.0 / (1.0 + math.exp(min(z, 700.0)))


def inverse_logistic(d: float, offset: float, steepness: float) -> float:
    """``1 - logistic(d)``: 1 for small ``d``, 0 for large."""
    return 1.0 - logistic(d, offset, steepness)


@dataclass
class PolicyTerm:
    """One policy's contribution: target ``a`` in task space, Jacobian ``J`` (task x 3), metric ``M``."""

    name: str
    a: np.ndarray
    J: np.ndarray
    M: np.ndarray


def resolve(terms: list[PolicyTerm], weights: dict[str, float]) -> np.ndarray:
    """``a* = (sum w J^T M J)^+ sum w J^T M a`` (Moore-Penrose pseudo-inverse)."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for t in terms:
        w = weights.get(t.name, 1.0)
        JtM = t.J.T @ t.M
        A += w * JtM @ t.J
        b += w * JtM @ t.a
    return np.linalg.pinv(A, rcond=1e-10) @ b


@dataclass
class ControlPoint:
    position: np.ndarray
    radius: float


@dataclass
class RMPDiagnostics:
    """What :meth:`RMPAgent.predict` reports (the rollout reads ``solve_time``, ``status``, ``certified``)."""

    solve_time: float | None
    map_time: float | None
    acceleration: np.ndarray
    status: str = "ok"
    certified: bool = False
    terms: list = field(default_factory=list)


class RMPAgent:
    """The RMP baseline as an agent (see the module docstring for the policies and the solve).

    Args:
        robot_vertices: footprint vertices ``(K, 2)`` in the body frame (control points are the
            corners of their bounding box).
        n_beams, lidar_range: the lidar layout of the observation.
        low, high: the action box; ``|v_xy|`` is limited to ``min(high[:2])``.
        weights: policy weights ``w_i`` (a :data:`PRESETS` entry).
        clearance: corner radius and the centre radius beyond the half width, metres (0.02).
        center_radius, corner_radius: explicit control-point radii, metres (override ``clearance``).
        control_dt: the env's control period, s; with ``rate_hz`` the command is recomputed every
            ``round(1 / (rate_hz control_dt))`` calls and held in between (``None``: every call).
        rate_hz: the RMP update rate (10 Hz, as in the authors' system).
        resolution, half_size: local grid cell size and half width, metres (0.05, 3).
    """

    GAINS: dict[str, float] = {
        "geodesic_goal": 2.0,
        "geodesic_heading": 2.0,
        "goal_position": 2.0,
        "goal_orientation": 2.0,
        "damping": 0.01,
        "sdf_obstacle": 0.025,
        "sdf_obstacle_damping": 0.1,
    }

    def __init__(
        self,
        robot_vertices: np.ndarray,
        n_beams: int,
        lidar_range: float,
        low: np.ndarray,
        high: np.ndarray,
        weights: dict[str, float],
        *,
        clearance: float = 0.02,
        center_radius: float | None = None,
        corner_radius: float | None = None,
        control_dt: float | None = None,
        rate_hz: float = 10.0,
        resolution: float = 0.05,
        half_size: float = 3.0,
    ):
        V = np.asarray(robot_vertices, dtype=float)
        if V.ndim != 2 or V.shape[1] != 2 or len(V) < 3 or not np.all(np.isfinite(V)):
            raise ValueError(f"robot_vertices must be a (K>=3, 2) finite array, got shape {V.shape}")
        unknown = set(weights) - set(self.GAINS)
        if unknown:
            raise ValueError(f"unknown policy weights {sorted(unknown)}; known: {sorted(self.GAINS)}")
        for name, value in (
            ("clearance", clearance),
            ("center_radius", center_radius),
            ("corner_radius", corner_radius),
        ):
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite value >= 0, got {value!r}")
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be positive, got {rate_hz!r}")
        if control_dt is not None and not (math.isfinite(control_dt) and control_dt > 0):
            raise ValueError(f"control_dt must be positive, got {control_dt!r}")
        self.n_beams = int(n_beams)
        self.low, self.high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
        self.v_max = float(min(self.high[0], self.high[1]))
        self.weights = dict(weights)
        lo, hi = V.min(axis=0), V.max(axis=0)
        mid = 0.5 * (lo + hi)
        half = 0.5 * (hi - lo)
        if center_radius is None:
            center_radius = float(half.min()) + clearance
        if corner_radius is None:
            corner_radius = clearance
        self.hold_steps = 1 if control_dt is None else max(1, int(round(1.0 / (rate_hz * control_dt))))
        self._held: tuple[np.ndarray, RMPDiagnostics] | None = None
        self._calls = 0
        self.control_points = [ControlPoint(mid, center_radius)] + [
            ControlPoint(mid + np.array([sx * half[0], sy * half[1]]), corner_radius)
            for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1))
        ]
        self.grid = LocalGridBuilder(n_beams, lidar_range, resolution=resolution, half_size=half_size)
        self.map_times: list[float] = []

    @classmethod
    def for_env(cls, env, preset: str = "aggressive", **kwargs) -> RMPAgent:
        """An agent matched to a sos-nav env: its footprint, lidar layout and action box."""
        if preset not in PRESETS:
            raise ValueError(f"unknown RMP preset {preset!r}; choose one of {sorted(PRESETS)}")
        from envs.robots import footprint_polygon

        u = env.unwrapped
        kwargs.setdefault("control_dt", u.control_dt)
        return cls(
            footprint_polygon(u.robot),
            u._lidar.n_beams,
            u.lidar_range,
            u.action_space.low,
            u.action_space.high,
            PRESETS[preset],
            **kwargs,
        )

    def reset(self) -> None:
        """Forget the held command (call at the start of an episode)."""
        self._held, self._calls = None, 0

    # ------------------------------------------------------------------------------------------
    def policies(self, fields: LocalFields, goal: Pose2D, twist: np.ndarray) -> list[PolicyTerm]:
        """All policy terms for the fields, the body-frame local goal and the current twist."""
        Jt = np.hstack([np.eye(2), np.zeros((2, 1))])
        Jr = np.array([[0.0, 0.0, 1.0]])
        G = self.GAINS
        d_goal = float(np.hypot(goal.x, goal.y))
        far = max(logistic(d_goal, 0.5, 10.0), ACTIVATION_FLOOR)
        near = max(inverse_logistic(d_goal, 0.5, 10.0), ACTIVATION_FLOOR)
        g = fields.gdf_descent(np.zeros((1, 2)))[0]
        if not np.any(g):
            g = goal.translation / max(d_goal, 1e-9)  # flat GDF (at the goal cell): straight line
        log = se2_log(goal)
        terms = [
            PolicyTerm("geodesic_goal", G["geodesic_goal"] * g, Jt, far * np.eye(2)),
            PolicyTerm(
                "geodesic_heading", np.array([G["geodesic_heading"] * math.atan2(g[1], g[0])]), Jr, np.array([[far]])
            ),
            PolicyTerm("goal_position", G["goal_position"] * log[:2], Jt, near * np.eye(2)),
            PolicyTerm("goal_orientation", np.array([G["goal_orientation"] * log[2]]), Jr, np.array([[near]])),
            PolicyTerm("damping", -G["damping"] * twist, np.eye(3), np.eye(3)),
        ]
        P = np.array([c.position for c in self.control_points])
        sdf = fields.sdf_at(P)
        normals = fields.sdf_normal(P)
        for cp, s, n in zip(self.control_points, sdf, normals, strict=True):
            J = point_jacobian(cp.position)
            d = max(float(s) - cp.radius, 0.01)
            M = max(inverse_logistic(d, 0.2, 1.0), ACTIVATION_FLOOR) * np.outer(n, n)
            vp = J @ twist
            terms.append(PolicyTerm("sdf_obstacle", -(G["sdf_obstacle"] / d) * float(n @ vp) * n, J, M))
            terms.append(PolicyTerm("sdf_obstacle_damping", (G["sdf_obstacle_damping"] / d) * n, J, M))
        return terms

    def predict(self, obs: np.ndarray, info: dict) -> tuple[np.ndarray, RMPDiagnostics]:
        """The RMP command for one observation (``info["reference"]`` is the local goal).

        Between updates (``hold_steps``) the last command is returned with ``status="held"`` and
        ``solve_time = map_time = None``, so that per-update timings are not diluted.
        """
        o = check_observation(obs, self.n_beams)
        due = self._held is None or self._calls % self.hold_steps == 0
        self._calls += 1
        if not due:
            action, diag = self._held
            return action.copy(), replace(diag, solve_time=None, map_time=None, status="held", terms=[])
        goal = Pose2D.coerce(info["reference"], "info['reference']")
        twist = o[-3:]
        t0 = time.perf_counter()
        fields = self.grid.build(o[: self.n_beams], goal.translation)
        t1 = time.perf_counter()
        terms = self.policies(fields, goal, twist)
        acc = resolve(terms, self.weights)
        t2 = time.perf_counter()  # solve_time: policy evaluation and the metric-weighted resolution
        self.map_times.append(t1 - t0)
        action = limit_twist(acc * 1.0, self.v_max, self.low[2], self.high[2])
        diag = RMPDiagnostics(solve_time=t2 - t1, map_time=t1 - t0, acceleration=acc, terms=terms)
        self._held = (action, diag)
        return action.copy(), diag
