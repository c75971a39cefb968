"""Model Predictive Path Integral control with a footprint collision critic, as nav2's MPPI runs it.

Re-implemented from Williams, Drews, Goldfain, Rehg and Theodorou, "Information Theoretic MPC for
Model-Based Reinforcement Learning" (ICRA 2017) and nav2's MPPI controller documentation
(``nav2_mppi_controller``, its configuration guide); nothing is copied from either code base.

Every update (``rate_hz``, the command held in between) it keeps a control sequence
``U = (u_0, ..., u_{T-1})`` of body twists over ``T = time_steps`` steps of ``model_dt``
(56 x 0.05 s = 2.8 s, nav2's defaults):

1. **Shift** ``U`` by the time elapsed since the last update (drop its head, repeat its tail).
2. **Sample** ``batch_size`` (1000) noisy sequences ``V = U + eps``, ``eps ~ N(0, diag(sigma^2))``
   per step with ``sigma = (vx_std, vy_std, wz_std) = (0.2, 0.2, 0.4)``, seeded (the same episode
   for the same seed).
3. **Motion model.** Each sequence is applied from the current twist under the acceleration
   limits ``(ax_max, ay_max, az_max) = (3, 3, 3.5)`` and clipped to the limits (``|v_x|, |v_y| <=
   v_max``, ``|omega| <= omega_max``, and the disk ``|v| <= v_max``, reached along the step from
   the twist before so the acceleration limits still hold); the poses follow in closed form
   (:func:`agents.costmap.integrate_twists`). ``eps`` is replaced by what the limits let through.
4. **Critics** (nav2's, each ``weight x mean over the trajectory`` unless said):

   * ``CostCritic`` with ``consider_footprint``: the footprint (the true shape's outline) at
     every ``trajectory_point_step`` (2)-th pose against the local costmap
     (:class:`agents.costmap.LocalCostmap`); any pose closer than ``padding`` to a return adds
     ``collision_cost`` (10^6), otherwise the inflation cost (nav2's ``252 exp(-3.0 d)`` at
     clearance ``d``, 0 beyond 0.33 m, as for :mod:`agents.dwa`) over 254 is averaged, weight
     3.81; within ``near_goal_distance`` (0.5 m) of the goal only collisions count;
   * ``GoalCritic`` (5): within 1.4 m of the goal, the distance of the poses to it;
   * ``GoalAngleCritic`` (3): within 0.5 m of the goal, the heading error to its yaw;
   * ``PathAlignCritic`` (14): farther than 0.5 m from the goal, the distance of every 4th pose
     to the local path;
   * ``PathFollowCritic`` (5): farther than 1.4 m from the goal, the end pose's distance to the
     env's reference (the same local reference :class:`agents.SOSTrackerAgent` tracks;
     nav2 uses a path point a few cells beyond the trajectories' reach);
   * ``PathAngleCritic`` (2): farther than 0.5 m from the goal, the heading error to the
     reference's yaw (nav2's ``use_path_orientations``: this robot must turn to fit gaps);
   * ``TwirlingCritic`` (nav2: 10 for holonomic robots; here 0, which crossed the held-out
     forests of the tuning sweep faster and closer to the path): ``|omega|``, off within the
     goal checker's ``xy_goal_tolerance`` (0.25 m) as in nav2;
   * the control cost ``gamma sum_t u_t^T Sigma^{-1} eps_t`` (``gamma = 0.015``).

5. **Update** ``U <- sum_i w_i V_i`` with ``w = softmax(-(S - min S) / temperature)``
   (``temperature = 0.3``), and command ``u_0``.

nav2's Savitzky-Golay smoothing of ``U`` and its ``ConstraintCritic`` (the samples are clipped
to the limits here, so it would read zero) are left out; ``PreferForwardCritic`` is for
differential drives. If every sampled trajectory collides the robot stops (zero twist, status
``"all_in_collision"``) and ``U`` is reset, as nav2 does after a failed optimization.

What it does not guarantee: collisions are a cost, not a constraint; the sequence it commands
is a weighted mean of samples and need not be collision-free itself; the footprint is checked
at sampled poses against a quantized map of one scan; nothing certifies the command against
the free region (``certified=False``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sos_safety import Shape
from sos_safety.geometry import wrap_angle

from .costmap import LETHAL_COST, inflation_cost, integrate_twists
from .sampling import LocalView, SamplingAgent, check_params, path_distance


@dataclass(frozen=True)
class MPPIParams:
    """nav2 MPPI's parameters (defaults from its configuration guide unless said otherwise)."""

    rate_hz: float = 10.0  # nav2's controller server runs at 20-30 Hz; 10 Hz as our other baselines (tuning sweep)
    batch_size: int = 1000
    time_steps: int = 56
    model_dt: float = 0.05
    temperature: float = 0.3
    gamma: float = 0.015
    vx_std: float = 0.2
    vy_std: float = 0.2
    wz_std: float = 0.4
    ax_max: float = 3.0
    ay_max: float = 3.0
    az_max: float = 3.5
    cost_weight: float = 3.81
    collision_cost: float = 1.0e6
    near_goal_distance: float = 0.5
    trajectory_point_step: int = 2
    goal_weight: float = 5.0
    goal_threshold: float = 1.4
    goal_angle_weight: float = 3.0
    goal_angle_threshold: float = 0.5
    path_align_weight: float = 14.0
    path_align_threshold: float = 0.5
    path_align_point_step: int = 4
    path_follow_weight: float = 5.0
    path_follow_threshold: float = 1.4
    path_angle_weight: float = 2.0
    path_angle_threshold: float = 0.5
    twirling_weight: float = 0.0  # nav2: 10; off crossed the held-out forests faster (tuning sweep)
    xy_goal_tolerance: float = 0.25  # the goal checker's: TwirlingCritic is off within it
    padding: float = 0.03  # footprint_padding (nav2: 0.01); > half the outline spacing, see agents.costmap
    inflation_radius: float = 0.33  # nav2: 0.55 m from the centre of a 0.22 m-radius robot; here from the outline
    cost_scaling_factor: float = 3.0

    def __post_init__(self):
        integers = ("batch_size", "time_steps", "trajectory_point_step", "path_align_point_step")
        positive = (*integers, "rate_hz", "model_dt", "temperature", "vx_std", "vy_std", "wz_std")
        check_params(self, "MPPI", positive, integers)


@dataclass
class MPPIDiagnostics:
    """What :meth:`MPPIAgent.predict` reports (the rollout reads ``solve_time``, ``status``, ``certified``)."""

    solve_time: float | None
    status: str
    map_time: float | None = None
    min_cost: float = math.inf
    colliding: int = 0  # sampled trajectories with a colliding pose
    effective_samples: float = 0.0  # 1 / sum w^2
    certified: bool = False


class MPPIAgent(SamplingAgent):
    """Footprint-aware MPPI on the env's lidar and reference (see the module docstring).

    Args:
        robot: the body shape (its outline is collision-checked).
        angles, lidar_range: the beam angles (rad) and the no-return range of the observation.
        low, high: action box ``(v_x, v_y, omega)``.
        params: :class:`MPPIParams`.
        control_dt: the env's step (the command is held ``1 / (rate_hz control_dt)`` steps).
        seed: seeds the sampling noise at every :meth:`reset` (same seed, same episode).

    ``MPPIAgent.for_env(env, seed=0, **overrides)`` builds one for a sos-nav env, ``overrides``
    naming :class:`MPPIParams` fields.
    """

    Params = MPPIParams

    def __init__(
        self,
        robot: Shape,
        angles: np.ndarray,
        lidar_range: float,
        low: np.ndarray,
        high: np.ndarray,
        params: MPPIParams | None = None,
        control_dt: float | None = None,
        seed: int = 0,
    ):
        p = MPPIParams() if params is None else params
        super().__init__(robot, angles, lidar_range, low, high, p, control_dt, horizon=p.time_steps * p.model_dt)
        self.sigma = np.array([p.vx_std, p.vy_std, p.wz_std])
        self.seed = int(seed)
        self.reset()

    def reset(self) -> None:
        """Zero the control sequence, forget the held command and reseed the noise."""
        self.hold.reset()
        self.U = np.zeros((int(self.params.time_steps), 3))
        self.rng = np.random.default_rng(self.seed)

    # ------------------------------------------------------------------------------------------
    def apply_limits(self, V: np.ndarray, twist: np.ndarray) -> np.ndarray:
        """The sequences ``V (S, T, 3)`` as the motion model executes them from ``twist``: each step
        within the acceleration limits of the one before, then within the box and the speed disk."""
        p = self.params
        acc = np.array([p.ax_max, p.ay_max, p.az_max]) * p.model_dt
        out = np.empty_like(V)
        prev = np.broadcast_to(np.asarray(twist, dtype=float), V[:, 0].shape)
        for k in range(V.shape[1]):
            u = np.clip(np.clip(V[:, k], prev - acc, prev + acc), self.low, self.high)
            out[:, k] = prev = self._into_disk(prev, u)
        return out

    def _into_disk(self, prev: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``u`` with its translation brought into ``|v| <= v_max`` along the segment from ``prev``
        (so that it stays within the acceleration box around ``prev``); from a ``prev`` outside
        the disk, ``u`` is scaled towards the origin instead."""
        d = u[:, :2] - prev[:, :2]
        a = np.einsum("ij,ij->i", d, d)
        b = np.einsum("ij,ij->i", prev[:, :2], d)
        c = np.einsum("ij,ij->i", prev[:, :2], prev[:, :2]) - self.v_max**2
        outside = np.hypot(u[:, 0], u[:, 1]) > self.v_max
        t = np.ones(len(u))
        along = outside & (c <= 1e-9) & (a > 0.0)  # prev on the rim (rounding) counts as inside
        t[along] = (-b[along] + np.sqrt(np.maximum(b[along] ** 2 - a[along] * c[along], 0.0))) / a[along]
        out = u.copy()
        out[:, :2] = prev[:, :2] + np.clip(t, 0.0, 1.0)[:, None] * d
        scaled = outside & ~along
        speed = np.hypot(u[scaled, 0], u[scaled, 1])
        out[scaled, :2] = u[scaled, :2] * (self.v_max / speed)[:, None]
        return out

    def costs(self, view: LocalView, V: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every critic's cost of the trajectories (sum, ``(S,)``) and which collide."""
        p = self.params
        d_goal = math.hypot(view.goal.x, view.goal.y)
        sub = poses[:, p.trajectory_point_step - 1 :: p.trajectory_point_step]
        clearance = self.costmap.clearance(sub)
        colliding = np.any(clearance < p.padding, axis=1)
        cost = p.collision_cost * colliding
        if d_goal > p.near_goal_distance:
            inflated = inflation_cost(clearance, p.padding, p.inflation_radius, p.cost_scaling_factor)
            # nav2 divides the weight by the lethal cost to bring the costmap's 0-254 in line
            inflated = np.where(clearance < p.padding, 0.0, inflated) / LETHAL_COST
            cost = cost + p.cost_weight * inflated.mean(axis=1)
        xy, yaw = poses[..., :2], poses[..., 2]
        if d_goal < p.goal_threshold:
            cost = cost + p.goal_weight * np.linalg.norm(xy - view.goal.translation, axis=-1).mean(axis=1)
        else:
            cost = cost + p.path_follow_weight * np.linalg.norm(xy[:, -1] - view.reference.translation, axis=-1)
        if d_goal < p.goal_angle_threshold:
            cost = cost + p.goal_angle_weight * np.abs(wrap_angle(yaw - view.goal.yaw)).mean(axis=1)
        if d_goal > p.path_align_threshold:
            on = xy[:, p.path_align_point_step - 1 :: p.path_align_point_step]
            cost = cost + p.path_align_weight * path_distance(on, view.path).mean(axis=1)
        if d_goal > p.path_angle_threshold:
            cost = cost + p.path_angle_weight * np.abs(wrap_angle(yaw - view.reference.yaw)).mean(axis=1)
        if d_goal > p.xy_goal_tolerance:
            cost = cost + p.twirling_weight * np.abs(V[..., 2]).mean(axis=1)
        return cost, colliding

    def optimize(self, view: LocalView) -> tuple[np.ndarray, MPPIDiagnostics]:
        """One MPPI iteration from the current twist: the command ``u_0`` and the diagnostics."""
        p = self.params
        shift = max(1, int(round(self.hold.period / p.model_dt)))
        self.U = np.vstack([self.U[shift:], np.repeat(self.U[-1:], min(shift, len(self.U)), axis=0)])[: len(self.U)]
        eps = self.rng.standard_normal((int(p.batch_size), len(self.U), 3)) * self.sigma
        V = self.apply_limits(self.U + eps, view.twist)
        eps = V - self.U
        poses = integrate_twists(V, p.model_dt)
        cost, colliding = self.costs(view, V, poses)
        cost = cost + p.gamma * np.einsum("tk,stk->s", self.U / self.sigma**2, eps)
        if np.all(colliding):
            self.U[:] = 0.0
            return np.zeros(3), MPPIDiagnostics(
                None, "all_in_collision", min_cost=float(cost.min()), colliding=int(colliding.sum())
            )
        w = np.exp(-(cost - cost.min()) / p.temperature)
        w /= w.sum()
        self.U = np.einsum("s,stk->tk", w, V)
        diag = MPPIDiagnostics(
            None,
            "ok",
            min_cost=float(cost.min()),
            colliding=int(colliding.sum()),
            effective_samples=float(1.0 / np.sum(w * w)),
        )
        return self.U[0].copy(), diag

    def plan(self, view: LocalView, info: dict) -> tuple[np.ndarray, MPPIDiagnostics]:
        return self.optimize(view)
