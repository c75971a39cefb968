"""Swing legs: Raibert-heuristic foot placement, a smooth swing arc and joint PD through inverse
kinematics.

**Foot placement.** For each swing leg let ``h`` be its nominal foot point (the point under the thigh
joint, fixed to the trunk), ``v_h`` its measured horizontal velocity and ``v_h*`` its commanded
velocity (both include the yaw-rate contribution ``omega x r``). The touchdown target (world,
horizontal) is

.. math::

    p_{td} = \\hat h(t_{td}) + v_h \\frac{T_{stance}}{2} - k (v_h^* - v_h),

where ``hat h(t_td)`` is ``h`` moved along the commanded twist for the swing time left (translation
and rotation about the centre of mass), ``T_stance/2`` centres the stance on the hip (neutral
point) and the gain ``k`` (~0.03 s) places the foot further ahead when the body is faster than
commanded, which decelerates it. The offset from ``hat h`` is clipped to ``max_offset``.

**Swing arc.** From the lift-off point ``p_0`` to the (continuously updated) target, with
``s = 3 u^2 - 2 u^3`` of the swing phase ``u``: ``xy = p_0 + s (p_td - p_0)`` and
``z = (1 - s) z_0 + s z_td + H sin(pi u)``, ``H`` the lift height; the reference velocity is the
time derivative (target motion ignored).

**Tracking.** The reference foot point is mapped into the trunk frame, then to joint angles by the
analytic inverse kinematics, and tracked by joint PD ``tau = kp (q* - q) + kd (dq* - dq)`` with
``dq* = J^{-1} R^T (v_ref - v_hip)`` the joint rates that follow the reference relative to the
moving trunk.
"""

from __future__ import annotations

import numpy as np

from .kinematics import HIP_OFFSETS, cross_rows, inverse_kinematics


class SwingLegController:
    """Raibert foot placement and swing tracking (see module docstring).

    Args:
        stance_time: ``T_stance`` of the gait, s.
        lift_height: apex of the swing arc above the straight line, m.
        k_raibert: velocity-error gain ``k``, s.
        kp, kd: joint PD gains (N m/rad, N m s/rad).
        max_offset: largest horizontal distance of the target from the nominal foot point, m.
        touchdown_depth: the target height is this much below the toe-on-ground height, m, so the
            foot reaches the ground even if the trunk sits a little high.
    """

    def __init__(
        self,
        stance_time: float = 0.3,
        lift_height: float = 0.09,
        k_raibert: float = 0.03,
        kp: float = 100.0,
        kd: float = 2.0,
        max_offset: float = 0.15,
        touchdown_depth: float = 0.005,
    ) -> None:
        for name, value in (("stance_time", stance_time), ("lift_height", lift_height), ("max_offset", max_offset)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        for name, value in (("k_raibert", k_raibert), ("kp", kp), ("kd", kd), ("touchdown_depth", touchdown_depth)):
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        self.stance_time = float(stance_time)
        self.lift_height = float(lift_height)
        self.k_raibert = float(k_raibert)
        self.kp = float(kp)
        self.kd = float(kd)
        self.max_offset = float(max_offset)
        self.touchdown_depth = float(touchdown_depth)

    def touchdown_targets(
        self,
        nominal_world: np.ndarray,
        com: np.ndarray,
        hip_velocity: np.ndarray,
        hip_velocity_des: np.ndarray,
        velocity_des: np.ndarray,
        yaw_rate_des: float,
        time_left: np.ndarray,
    ) -> np.ndarray:
        """Horizontal touchdown targets (4, 2), world frame.

        ``nominal_world`` (4, 3): nominal foot points now; ``com`` (3,); ``hip_velocity`` and
        ``hip_velocity_des`` (4, 3) measured/commanded velocities of those points; ``velocity_des``
        (3,) commanded COM velocity and ``yaw_rate_des``; ``time_left`` (4,) swing time left, s."""
        t = np.asarray(time_left, dtype=float)[:, None]
        rel = nominal_world[:, :2] - com[:2]
        angle = yaw_rate_des * t[:, 0]
        c, s = np.cos(angle), np.sin(angle)
        rotated = np.stack([c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1]], axis=1)
        predicted = com[:2] + velocity_des[:2] * t + rotated
        v = hip_velocity[:, :2]
        offset = v * (self.stance_time / 2.0) - self.k_raibert * (hip_velocity_des[:, :2] - v)
        norm = np.linalg.norm(offset, axis=1, keepdims=True)
        offset = offset * np.minimum(1.0, self.max_offset / np.maximum(norm, 1e-9))
        return predicted + offset

    def reference(
        self, start: np.ndarray, target_xy: np.ndarray, target_z: float, phase: np.ndarray, swing_time: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Reference foot position and velocity (each (4, 3), world) at swing ``phase`` (4,) in [0, 1]
        from lift-off points ``start`` (4, 3) towards ``(target_xy, target_z)``."""
        u = np.minimum(np.maximum(np.asarray(phase, dtype=float), 0.0), 1.0)
        s = u * u * (3.0 - 2.0 * u)
        ds = 6.0 * u * (1.0 - u) / swing_time
        goal = np.concatenate([target_xy, np.full((len(u), 1), target_z - self.touchdown_depth)], axis=1)
        pos = start + s[:, None] * (goal - start)
        vel = ds[:, None] * (goal - start)
        pos[:, 2] += self.lift_height * np.sin(np.pi * u)
        vel[:, 2] += self.lift_height * np.pi / swing_time * np.cos(np.pi * u)
        return pos, vel

    def joint_torques(
        self,
        foot_ref_world: np.ndarray,
        foot_vel_world: np.ndarray,
        origin: np.ndarray,
        com: np.ndarray,
        R: np.ndarray,
        velocity: np.ndarray,
        omega: np.ndarray,
        q: np.ndarray,
        dq: np.ndarray,
        J: np.ndarray,
    ) -> np.ndarray:
        """Joint PD torques (4, 3) tracking the reference for all 4 legs (the caller keeps the
        swing legs' rows). ``origin``: trunk link origin, ``com`` its centre of mass, ``R`` trunk
        rotation, ``velocity`` and ``omega`` trunk (COM) linear/angular velocity, world; ``q``, ``dq``
        (4, 3); ``J`` (4, 3, 3)."""
        p_trunk = (foot_ref_world - origin) @ R  # rows: R^T (p - o)
        q_des = inverse_kinematics(p_trunk - HIP_OFFSETS)
        # Velocity of the reference relative to the trunk, trunk axes (point velocity of the trunk
        # at the reference point subtracted).
        v_point = velocity + cross_rows(omega, foot_ref_world - com)
        v_rel = (foot_vel_world - v_point) @ R
        dq_des = np.linalg.solve(J + 1e-6 * np.eye(3), v_rel[:, :, None])[:, :, 0]
        dq_des = np.minimum(np.maximum(dq_des, -20.0), 20.0)
        return self.kp * (q_des - q) + self.kd * (dq_des - dq)
