"""Twist-tracking trot controller for the PyBullet Unitree A1.

Usage (one call of :meth:`TwistTrackingController.step` per physics step, before
``p.stepSimulation``)::

    robot = A1Robot(client)
    controller = TwistTrackingController(robot, dt=1 / 500)
    controller.set_command(0.3, 0.0, 0.0)  # vx, vy (heading frame, m/s), wz (rad/s)
    for _ in range(n):
        controller.step()
        p.stepSimulation(physicsClientId=client)

The controller only ever applies joint torques (``TORQUE_CONTROL``); it never touches the base.

**Structure.** After :meth:`~TwistTrackingController.reset` the robot stands up from its crouched
reset posture by joint PD along a smooth joint-space interpolation with gravity compensation
(``tau = kp (q*(t) - q) - kd dq - J^T R^T f_g``, ``f_g = (0, 0, m g / 4)``). Then every leg is either

* in **stance**: ``tau_leg = -J_leg^T R^T f_leg`` with ``f`` from the ground-reaction-force QP
  (:mod:`envs.a1.stance`) on the desired body wrench, solved every ``qp_every`` physics steps and
  held in between (the Jacobians are re-evaluated every step); or
* in **swing**: joint PD towards the inverse kinematics of the Raibert swing arc
  (:mod:`envs.a1.swing`).

The schedule (:mod:`envs.a1.gait`) trots while the command is non-zero and stands on four feet
when it is zero.

**Desired body motion.** The command ``(vx, vy, wz)`` refers to the heading (yaw) frame. With
``psi`` the measured yaw, ``v* = Rz(psi) (vx, vy, 0)`` where ``(vx, vy, wz)`` is the command
rate-limited by ``max_accel`` (6 m/s^2, 15 rad/s^2: a safety controller switches its yaw rate between 0 and
+-omega_max from one step to the next, and a slow ramp would let the walked path drift from the
certified one). The desired yaw ``psi*`` integrates ``wz``
(kept within ``max_yaw_lag`` of ``psi`` so it cannot wind up) and the desired attitude is level,
``R* = Rz(psi*)``. The wrench PD (world frame) is

* ``a* = kp_z (z* - z) e_z + kd_v (v* - v) + ki_v int (v* - v) dt`` while trotting (the integral, on
  the heading-frame error and clamped to ``max_integral``, removes the steady velocity deficit of
  the trot), plus ``kp_xy (p*_xy - p_xy)`` while
  standing, ``p*_xy`` the trunk's nominal place over the centre of the four feet (no drift when
  standing, and the next trot's diagonal support lines pass under the body);
* ``alpha* = kp_R log(R* R^T) + kd_R ((0, 0, wz) - omega)``.

**Unknown load.** The wrench is computed with a mass estimate ``m^`` that starts at the URDF mass
``m`` and integrates the height error, ``dm^/dt = k_m (z* - z)`` (``mass_adaptation`` ``k_m`` =
190 kg/(m s), clamped to ``[m, m + max_payload]``): a payload makes the trunk sag, the estimate
grows until the height is held again, and the horizontal and vertical feedback keep their designed
bandwidth (``m^`` scales the whole of ``a*``, ``m^ (a* + g)``). It is an integral term on height, of
gain ``k_m g / m`` (about 150 s^-3), well inside the stability bound ``kp_z kd_z = 2400`` of the
height loop; the estimate converges in about a second. The unloaded robot walks and stands some
5 mm above ``z*``, so the clamp keeps ``m^ = m`` there and its gait is unchanged.

**Command limits.** ``|vx| <= 0.6`` m/s, ``|vy| <= 0.5`` m/s, ``|wz| <= 1.0`` rad/s: beyond them the
command is clipped (logged once per clipped command). Non-finite commands raise ``ValueError``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from .gait import GaitMode, GaitState, TrotScheduler
from .kinematics import (
    HIP_OFFSETS,
    L_HIP,
    SIDE_SIGN,
    TOE_RADIUS,
    cross_rows,
    foot_jacobians,
    foot_positions_trunk,
)
from .robot import A1Robot, A1State
from .stance import StanceForceQP, desired_wrench
from .swing import SwingLegController

logger = logging.getLogger(__name__)

#: Largest command magnitudes (vx, vy, wz); larger commands are clipped.
COMMAND_LIMITS = np.array([0.6, 0.5, 1.0])
#: Commands with every component below these magnitudes mean "stand still".
STAND_THRESHOLD = np.array([0.02, 0.02, 0.05])


@dataclass
class ControllerGains:
    """Gains of the body wrench PD (per axis x, y, z; world frame) and of the stand-up PD.

    ``mass_adaptation`` (kg / (m s)) and ``max_payload`` (kg): the rate at which the mass the
    wrench is computed with grows while the trunk sits below ``body_height``, and how far above
    the URDF mass it may go (module docs, "Unknown load")."""

    body_height: float = 0.26
    kp_pos: np.ndarray = field(default_factory=lambda: np.array([40.0, 40.0, 120.0]))
    kd_vel: np.ndarray = field(default_factory=lambda: np.array([10.0, 10.0, 20.0]))
    kd_vel_trot: np.ndarray = field(default_factory=lambda: np.array([12.0, 12.0, 20.0]))
    kp_rot: np.ndarray = field(default_factory=lambda: np.array([200.0, 200.0, 80.0]))
    kd_rot: np.ndarray = field(default_factory=lambda: np.array([20.0, 20.0, 40.0]))
    ki_vel: np.ndarray = field(default_factory=lambda: np.array([8.0, 8.0]))
    max_integral: float = 0.3
    max_accel: np.ndarray = field(default_factory=lambda: np.array([6.0, 6.0, 15.0]))
    max_yaw_lag: float = 0.2
    mass_adaptation: float = 190.0
    max_payload: float = 10.0
    stand_up_kp: float = 120.0
    stand_up_kd: float = 3.0


class TwistTrackingController:
    """Trot controller tracking a body twist (see module docstring).

    Args:
        robot: the :class:`A1Robot` to drive.
        dt: physics time step the controller is stepped at, s (``<= 1/500``).
        gains: body PD gains, :class:`ControllerGains`.
        gait: the schedule, default ``TrotScheduler(stance_time=0.3, duty=0.6, stand_up_time=1.0)``.
        swing: swing-leg controller, default :class:`SwingLegController` with the gait's stance time.
        stance_qp: force QP, default :class:`StanceForceQP`.
        qp_every: solve the QP every this many physics steps (forces held in between).
    """

    def __init__(
        self,
        robot: A1Robot,
        dt: float = 1.0 / 500.0,
        *,
        gains: ControllerGains | None = None,
        gait: TrotScheduler | None = None,
        swing: SwingLegController | None = None,
        stance_qp: StanceForceQP | None = None,
        qp_every: int = 4,
    ) -> None:
        if not (np.isfinite(dt) and 0 < dt <= 1.0 / 500.0 + 1e-12):
            raise ValueError(f"dt must be in (0, 1/500] s (physics at >= 500 Hz), got {dt}")
        if int(qp_every) < 1:
            raise ValueError(f"qp_every must be >= 1, got {qp_every}")
        self.robot = robot
        self.dt = float(dt)
        self.gains = gains or ControllerGains()
        self.gait = gait or TrotScheduler()
        self.swing = swing or SwingLegController(stance_time=self.gait.stance_time)
        self.qp = stance_qp or StanceForceQP()
        self.qp_every = int(qp_every)
        self._nominal_trunk = HIP_OFFSETS + np.stack([np.zeros(4), SIDE_SIGN * L_HIP, np.zeros(4)], axis=1)
        self._clip_warned = False
        # Trunk COM relative to the centre of the feet in the nominal posture (heading axes).
        self._com_offset_xy = robot.com_offset[:2] - self._nominal_trunk[:, :2].mean(axis=0)
        self.reset()

    # ----------------------------------------------------------------- API
    def reset(self) -> None:
        """Restart the schedule (stand-up first) from the robot's current state; zero command."""
        self.gait.reset()
        self.command = np.zeros(3)
        self.reference = np.zeros(3)
        state = self.robot.read_state()
        self._q_start = state.q.copy()
        self._q_stand = self.robot.standing_joint_angles(self.gains.body_height)
        self._position_des = state.position.copy()
        self._yaw_des = float(state.rpy[2])
        self._forces = np.zeros((4, 3))
        self._vel_integral = np.zeros(2)
        self._mass_estimate = float(self.robot.mass)
        self._step_count = 0
        self._prev_contacts = np.ones(4, dtype=bool)
        self._swing_start = np.zeros((4, 3))
        self.last_state: A1State | None = state
        self.last_gait: GaitState = self.gait.state()
        self.last_torques = np.zeros(12)
        self.time = 0.0

    def set_command(self, vx: float, vy: float, wz: float) -> np.ndarray:
        """Set the commanded twist: ``vx``, ``vy`` in m/s in the heading (yaw) frame, ``wz`` in rad/s.
        Raises ValueError on non-finite values; clips to :data:`COMMAND_LIMITS`. Returns the
        command in force."""
        cmd = np.array([vx, vy, wz], dtype=float)
        if not np.all(np.isfinite(cmd)):
            bad = [n for n, v in zip(("vx", "vy", "wz"), cmd, strict=True) if not np.isfinite(v)]
            raise ValueError(f"command components {bad} are not finite: {cmd}")
        clipped = np.clip(cmd, -COMMAND_LIMITS, COMMAND_LIMITS)
        if np.any(clipped != cmd):
            # Once per controller: a twist error can push every other command past the limits.
            log = logger.debug if self._clip_warned else logger.warning
            log("command %s clipped to %s (limits %s)", cmd, clipped, COMMAND_LIMITS)
            self._clip_warned = True
        self.command = clipped
        return clipped.copy()

    @property
    def mass_estimate(self) -> float:
        """The mass, kg, the body wrench is computed with: the URDF mass plus the load estimated
        so far (module docs, "Unknown load")."""
        return self._mass_estimate

    @property
    def standing_up(self) -> bool:
        """True during the initial stand-up phase."""
        return self.gait.mode is GaitMode.STAND_UP

    # ----------------------------------------------------------------- step
    def step(self) -> np.ndarray:
        """Read the robot, compute and apply the joint torques for the next physics step.
        Returns the applied torques (12,)."""
        st = self.robot.read_state()
        walk = bool(np.any(np.abs(self.command) >= STAND_THRESHOLD))
        previous_mode = self.gait.mode
        gait = self.gait.update(self.dt, walk)
        q = st.q.reshape(4, 3)
        dq = st.dq.reshape(4, 3)
        J = foot_jacobians(q)
        feet_trunk = foot_positions_trunk(q)
        feet_world = st.origin + feet_trunk @ st.R.T

        if gait.mode is GaitMode.STAND_UP:
            tau = self._stand_up_torques(st, J, gait.time_in_mode)
        else:
            if previous_mode is GaitMode.STAND_UP or (gait.mode is GaitMode.STAND and previous_mode is GaitMode.TROT):
                self._position_des = st.position.copy()
                self._yaw_des = float(st.rpy[2])
            tau = self._balance_and_swing_torques(st, gait, q, dq, J, feet_world)
        self._prev_contacts = gait.contacts.copy()
        applied = self.robot.apply_torques(tau.reshape(12))
        self.last_state, self.last_gait, self.last_torques = st, gait, applied
        self._step_count += 1
        self.time += self.dt
        return applied

    def _stand_up_torques(self, st: A1State, J: np.ndarray, t: float) -> np.ndarray:
        g = self.gains
        u = min(1.0, t / max(0.8 * self.gait.stand_up_time, 1e-9))
        s = u * u * (3.0 - 2.0 * u)
        q_des = (1.0 - s) * self._q_start + s * self._q_stand
        tau = g.stand_up_kp * (q_des - st.q) - g.stand_up_kd * st.dq
        f_gravity = np.array([0.0, 0.0, self.robot.mass * 9.81 / 4.0]) * s
        tau += -(J.transpose(0, 2, 1) @ (st.R.T @ f_gravity)).reshape(12)
        return tau

    def _balance_and_swing_torques(
        self, st: A1State, gait: GaitState, q: np.ndarray, dq: np.ndarray, J: np.ndarray, feet_world: np.ndarray
    ) -> np.ndarray:
        g = self.gains
        yaw = float(st.rpy[2])
        cy, sy = np.cos(yaw), np.sin(yaw)
        Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        trotting = gait.mode is GaitMode.TROT
        # Rate-limited reference towards the command (the wrench PD tracks the reference).
        step = g.max_accel * self.dt
        self.reference = self.reference + np.minimum(np.maximum(self.command - self.reference, -step), step)
        if not trotting:
            self.reference[:] = 0.0
        vx, vy, wz = self.reference
        v_des = Rz @ np.array([vx, vy, 0.0])
        omega_des = np.array([0.0, 0.0, wz])
        kp_pos = g.kp_pos.copy()
        kd_vel = g.kd_vel_trot if trotting else g.kd_vel
        if trotting:
            kp_pos[:2] = 0.0
            self._position_des[:2] = st.position[:2]
            self._yaw_des += wz * self.dt
            lag = (self._yaw_des - yaw + np.pi) % (2 * np.pi) - np.pi
            self._yaw_des = yaw + min(max(lag, -g.max_yaw_lag), g.max_yaw_lag)
            self._vel_integral += (np.array([vx, vy]) - st.velocity_yaw[:2]) * self.dt
            self._vel_integral = np.minimum(np.maximum(self._vel_integral, -g.max_integral), g.max_integral)
        else:
            self._vel_integral[:] = 0.0
            # Standing: hold the trunk over the centre of the feet (its place in the nominal
            # posture), so the diagonal support lines of the next trot pass under the body.
            centre = feet_world[:, :2].mean(axis=0)
            self._position_des[:2] = centre + Rz[:2, :2] @ self._com_offset_xy
        self._position_des[2] = g.body_height
        # Unknown load: a trunk that sits below its height is carrying more than the model's mass.
        self._mass_estimate += g.mass_adaptation * (g.body_height - st.position[2]) * self.dt
        self._mass_estimate = min(max(self._mass_estimate, self.robot.mass), self.robot.mass + g.max_payload)
        cd, sd = np.cos(self._yaw_des), np.sin(self._yaw_des)
        R_des = np.array([[cd, -sd, 0.0], [sd, cd, 0.0], [0.0, 0.0, 1.0]])
        # a* = kd (v* - v) + ki int(v* - v): the integral enters as a shift of the velocity target.
        shift = g.ki_vel * self._vel_integral / np.maximum(kd_vel[:2], 1e-9)
        v_target = v_des + Rz @ np.array([shift[0], shift[1], 0.0])

        tau = np.zeros((4, 3))
        if self._step_count % self.qp_every == 0 or np.any(gait.contacts != self._prev_contacts):
            inertia_world = st.R @ self.robot.inertia_body @ st.R.T
            wrench = desired_wrench(
                self._mass_estimate,
                inertia_world,
                st.position,
                st.velocity_world,
                st.R,
                st.omega_world,
                self._position_des,
                v_target,
                R_des,
                omega_des,
                kp_pos,
                kd_vel,
                g.kp_rot,
                g.kd_rot,
            )
            self._forces = self.qp.solve(feet_world - st.position, gait.contacts, wrench)
        f_trunk = self._forces @ st.R  # rows: R^T f
        tau_stance = -np.einsum("lji,lj->li", J, f_trunk)
        tau[gait.contacts] = tau_stance[gait.contacts]

        swing = ~gait.contacts
        if np.any(swing):
            lifted = swing & self._prev_contacts
            self._swing_start[lifted] = feet_world[lifted]
            nominal_world = st.origin + self._nominal_trunk @ st.R.T
            hip_vel = st.velocity_world + cross_rows(st.omega_world, nominal_world - st.position)
            hip_vel_des = v_des + cross_rows(omega_des, nominal_world - st.position)
            time_left = (1.0 - gait.swing_phase) * self.gait.swing_time
            targets = self.swing.touchdown_targets(
                nominal_world, st.position, hip_vel, hip_vel_des, v_des, wz, time_left
            )
            ref_pos, ref_vel = self.swing.reference(
                self._swing_start, targets, TOE_RADIUS, gait.swing_phase, self.gait.swing_time
            )
            tau_swing = self.swing.joint_torques(
                ref_pos, ref_vel, st.origin, st.position, st.R, st.velocity_world, st.omega_world, q, dq, J
            )
            tau[swing] = tau_swing[swing]
        return tau
