"""Dynamic Window Approach with footprint collision checking, as the ROS navigation stack's DWB runs it.

Re-implemented from Fox, Burgard and Thrun, "The Dynamic Window Approach to Collision
Avoidance" (IEEE RAM 1997) and the nav2 DWB controller's documentation (``dwb_core``,
``dwb_critics``); nothing is copied from either code base.

Every update (``rate_hz``, the command held in between):

1. **Dynamic window.** The body twists reachable within one update period ``T_u = 1 / rate_hz``
   from the current twist ``u_0`` under the acceleration limits, ``u_0 +- a T_u`` (DWB's
   ``sim_period``), intersected with the limits: ``|v_x|, |v_y| <= v_max`` and the disk
   ``|v| <= v_max`` (the speed our controller obeys), ``|omega| <= omega_max``. It is sampled on
   a ``vx_samples x vy_samples x vtheta_samples`` lattice (DWB's defaults, 20 x 5 x 20), plus
   the zero twist, which always lies in the window when braking is allowed (Fox's admissible
   velocities need a way to stop).
2. **Trajectories.** Each sample is held for ``sim_time`` seconds (1.0; DWB's default is 1.7,
   which crossed the held-out forests of the tuning sweep slower) and its poses taken
   every ``time_step`` (0.05 s: at the speed limits that is 2.5 cm and 0.05 rad, DWB's linear and
   angular granularity are 5 cm and 0.025 rad), in closed form (the SE(2) exponential).
3. **Critics** (DWB's, lower is better, each ``scale x raw``). DWB measures distances in
   costmap cells; here they are metres divided by nav2's default 0.05 m cell, so the scales
   are DWB's own defaults:

   * ``ObstacleFootprint``: the footprint (the true shape's outline) at every pose against the
     local costmap (:class:`agents.costmap.LocalCostmap`); a trajectory with any pose closer
     than ``padding`` to a return is **rejected**; otherwise its raw score is the largest
     inflation cost along it (nav2's ``252 exp(-3.0 d)`` at clearance ``d``, 0 beyond 0.33 m:
     nav2's 0.55 m inflation radius less its default 0.22 m robot radius), scale 0.02;
   * ``PathDist`` (32): distance from the end pose to the local path;
   * ``GoalDist`` (24): distance from the end pose to the local goal (the env's reference,
     the same pose :class:`agents.SOSTrackerAgent` tracks);
   * ``PathAlign`` (32) and ``GoalAlign`` (24): the same two distances for the point
     ``forward_point_distance`` (0.325 m) ahead of the end pose along its heading, which turns
     the robot along the path; both are off within ``align_off_distance`` (1 m) of the goal.
     DWB turns them off within ``forward_point_distance`` of the goal; with that the forward
     point runs past the path's end on every moving sample and the robot stalls 0.34 m short
     of the goal (measured on forest seed 1: no sample of the 20-step window is slow enough);
   * ``RotateToGoal`` (32): within ``xy_goal_tolerance`` of the goal, the end pose's heading
     error to the goal (rad);
   * ``Oscillation``: once a twist component has changed sign, trajectories changing it back
     are **rejected** until the robot has moved 0.05 m or turned 0.2 rad, or 1 s has passed
     (``oscillation_reset_time``; nav2 leaves it off and relies on its recovery behaviours to
     unstick a robot the critic has frozen, which this loop does not have).

4. The best-scoring valid sample is the command. Scores are evaluated exactly but lazily:
   samples go through the footprint check in order of their score without the obstacle term,
   which cannot lower a score, and the search stops when the next sample's partial score is no
   better than the best full score found. With no valid trajectory the robot stops (zero twist,
   status ``"no_valid_trajectory"``), as DWB hands over to the recovery behaviours.

What it does not guarantee: the footprint is checked at sampled poses against a quantized map
of one scan, with ``padding`` as the only margin; nothing bounds the motion between poses or
certifies the command against the free region (``certified=False``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sos_safety import Pose2D, Shape
from sos_safety.geometry import wrap_angle

from .costmap import inflation_cost, integrate_twists
from .sampling import LocalView, SamplingAgent, check_params, path_distance

#: nav2's default local costmap resolution: DWB's distance critics count cells of this size.
DWB_CELL = 0.05
#: Twist components smaller than this count as zero for the oscillation critic.
SIGN_DEADBAND = 1e-3


def _sign(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    return np.where(np.abs(x) > SIGN_DEADBAND, np.sign(x), 0.0)


@dataclass(frozen=True)
class DWAParams:
    """DWB's parameters (defaults from nav2's DWB documentation unless said otherwise)."""

    rate_hz: float = 10.0  # nav2's controller server runs at 20 Hz; 10 Hz as our other baselines (tuning sweep)
    sim_time: float = 1.0  # DWB: 1.7 s; 1.0 s crossed the held-out forests faster (tuning sweep)
    time_step: float = 0.05
    vx_samples: int = 20
    vy_samples: int = 5
    vtheta_samples: int = 20
    acc_lim_xy: float = 2.5  # m/s^2 (acc_lim_x; DWB's acc_lim_y default 0 is for a non-holonomic base)
    acc_lim_theta: float = 3.2  # rad/s^2
    path_dist_scale: float = 32.0
    goal_dist_scale: float = 24.0
    path_align_scale: float = 32.0
    goal_align_scale: float = 24.0
    obstacle_scale: float = 0.02
    rotate_to_goal_scale: float = 32.0
    forward_point_distance: float = 0.325
    xy_goal_tolerance: float = 0.25
    align_off_distance: float = 1.0  # DWB: forward_point_distance (see the module docstring)
    oscillation_reset_dist: float = 0.05
    oscillation_reset_angle: float = 0.2
    oscillation_reset_time: float = 1.0  # s (nav2: -1, off; then only recovery behaviours unstick a flip)
    padding: float = 0.03  # footprint_padding (nav2: 0.01); > half the outline spacing, see agents.costmap
    inflation_radius: float = 0.33  # nav2: 0.55 m from the centre of a 0.22 m-radius robot; here from the outline
    cost_scaling_factor: float = 3.0

    def __post_init__(self):
        check_params(self, "DWA", ("rate_hz", "sim_time", "time_step", "vx_samples", "vy_samples", "vtheta_samples"))


@dataclass
class DWADiagnostics:
    """What :meth:`DWAAgent.predict` reports (the rollout reads ``solve_time``, ``status``, ``certified``)."""

    solve_time: float | None
    status: str
    map_time: float | None = None
    score: float = math.inf
    samples: int = 0
    checked: int = 0  # samples whose footprint was checked (the lazy search stops early)
    rejected: int = 0
    certified: bool = False
    scores: dict = field(default_factory=dict)  # the chosen sample's critic scores


class DWAAgent(SamplingAgent):
    """Footprint-aware DWA on the env's lidar and reference (see the module docstring).

    Args:
        robot: the body shape (its outline is collision-checked).
        angles, lidar_range: the beam angles (rad) and the no-return range of the observation.
        low, high: action box ``(v_x, v_y, omega)``.
        params: :class:`DWAParams`.
        control_dt: the env's step (the command is held ``1 / (rate_hz control_dt)`` steps).

    ``DWAAgent.for_env(env, **overrides)`` builds one for a sos-nav env, ``overrides`` naming
    :class:`DWAParams` fields.
    """

    Params = DWAParams

    def __init__(
        self,
        robot: Shape,
        angles: np.ndarray,
        lidar_range: float,
        low: np.ndarray,
        high: np.ndarray,
        params: DWAParams | None = None,
        control_dt: float | None = None,
    ):
        p = DWAParams() if params is None else params
        super().__init__(robot, angles, lidar_range, low, high, p, control_dt, horizon=p.sim_time)
        self._times = np.arange(1, int(round(p.sim_time / p.time_step)) + 1) * p.time_step
        self.reset()

    def reset(self) -> None:
        """Forget the held command and the oscillation state (call at the start of an episode)."""
        self.hold.reset()
        self._last = np.zeros(3)
        self._flipped = np.zeros(3)  # per axis: the sign that may not come back (0: none)
        self._flip_pose: np.ndarray | None = None
        self._flip_age = 0.0

    # ------------------------------------------------------------------------------------------
    def window(self, twist: np.ndarray) -> np.ndarray:
        """The sampled dynamic window around the current ``twist``: ``(M, 3)`` twists, zero included."""
        p = self.params
        u0 = np.asarray(twist, dtype=float)
        period = 1.0 / p.rate_hz
        acc = np.array([p.acc_lim_xy, p.acc_lim_xy, p.acc_lim_theta]) * period
        lo, hi = np.maximum(self.low, u0 - acc), np.minimum(self.high, u0 + acc)
        hi = np.maximum(hi, lo)  # a current twist beyond the limits: the window is the nearest edge
        axes = [np.linspace(lo[k], hi[k], n) for k, n in enumerate((p.vx_samples, p.vy_samples, p.vtheta_samples))]
        V = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        V = np.vstack([V, np.zeros((1, 3))])
        return V[np.hypot(V[:, 0], V[:, 1]) <= self.v_max * (1.0 + 1e-12)]

    def _allowed(self, V: np.ndarray) -> np.ndarray:
        """The oscillation critic: samples that do not flip a component back."""
        bad = np.zeros(len(V), dtype=bool)
        for k in range(3):
            if self._flipped[k]:
                bad |= _sign(V[:, k]) == self._flipped[k]
        return ~bad

    def _update_oscillation(self, command: np.ndarray, odom: np.ndarray) -> None:
        p = self.params
        if self._flip_pose is not None:
            moved = math.hypot(*(odom[:2] - self._flip_pose[:2]))
            turned = abs(wrap_angle(odom[2] - self._flip_pose[2]))
            self._flip_age += self.hold.period
            if (
                moved >= p.oscillation_reset_dist
                or turned >= p.oscillation_reset_angle
                or self._flip_age >= p.oscillation_reset_time
            ):
                self._flipped[:], self._flip_pose = 0.0, None
        s_new, s_old = _sign(command), _sign(self._last)
        flip = (s_new * s_old) < 0
        if np.any(flip):
            self._flipped[flip] = s_old[flip]
            self._flip_pose, self._flip_age = odom.copy(), 0.0
        self._last = command.copy()

    def partial_scores(self, view: LocalView, end: np.ndarray) -> dict[str, np.ndarray]:
        """Every critic but the obstacle one for trajectories ending at ``end (M, 3)``."""
        p = self.params
        per_m = 1.0 / DWB_CELL
        forward = end[:, :2] + p.forward_point_distance * np.stack([np.cos(end[:, 2]), np.sin(end[:, 2])], axis=1)
        ref = view.reference.translation
        d_goal = math.hypot(view.goal.x, view.goal.y)
        scores = {
            "path_dist": p.path_dist_scale * per_m * path_distance(end[:, :2], view.path),
            "goal_dist": p.goal_dist_scale * per_m * np.linalg.norm(end[:, :2] - ref, axis=1),
        }
        if d_goal <= p.xy_goal_tolerance:
            scores["rotate_to_goal"] = p.rotate_to_goal_scale * np.abs(wrap_angle(view.goal.yaw - end[:, 2]))
        if d_goal > p.align_off_distance:
            scores["path_align"] = p.path_align_scale * per_m * path_distance(forward, view.path)
            scores["goal_align"] = p.goal_align_scale * per_m * np.linalg.norm(forward - ref, axis=1)
        return scores

    def choose(self, view: LocalView) -> tuple[np.ndarray, DWADiagnostics]:
        """One DWA update: the best valid sample of the window (zero twist if none)."""
        p = self.params
        V = self.window(view.twist)
        allowed = self._allowed(V)
        V = V[allowed]
        if not len(V):
            return np.zeros(3), DWADiagnostics(None, "no_valid_trajectory", rejected=int((~allowed).sum()))
        T = len(self._times)
        poses = integrate_twists(np.repeat(V[:, None, :], T, axis=1), p.time_step)
        critic = self.partial_scores(view, poses[:, -1])
        partial = sum(critic.values())
        order = np.argsort(partial, kind="stable")
        best, best_score, checked, rejected = -1, math.inf, 0, int((~allowed).sum())
        best_obstacle = 0.0
        chunk = 64
        for start in range(0, len(order), chunk):
            idx = order[start : start + chunk]
            idx = idx[partial[idx] < best_score]
            if not len(idx):
                break
            clearance = self.costmap.clearance(poses[idx]).min(axis=1)
            checked += len(idx)
            cost = inflation_cost(clearance, p.padding, p.inflation_radius, p.cost_scaling_factor)
            ok = clearance >= p.padding
            rejected += int((~ok).sum())
            total = np.where(ok, partial[idx] + p.obstacle_scale * cost, math.inf)
            k = int(np.argmin(total))
            if total[k] < best_score:
                best, best_score, best_obstacle = int(idx[k]), float(total[k]), float(p.obstacle_scale * cost[k])
        if best < 0:
            return np.zeros(3), DWADiagnostics(
                None, "no_valid_trajectory", samples=len(V), checked=checked, rejected=rejected
            )
        scores = {name: float(v[best]) for name, v in critic.items()} | {"obstacle_footprint": best_obstacle}
        diag = DWADiagnostics(
            None, "ok", score=best_score, samples=len(V), checked=checked, rejected=rejected, scores=scores
        )
        return V[best].copy(), diag

    def plan(self, view: LocalView, info: dict) -> tuple[np.ndarray, DWADiagnostics]:
        action, diag = self.choose(view)
        odom = info.get("odometry_pose", info.get("pose"))
        odom = Pose2D.coerce(odom, "info['odometry_pose']") if odom is not None else Pose2D(0.0, 0.0, 0.0)
        self._update_oscillation(action, np.array([odom.x, odom.y, odom.yaw]))
        return action, diag
