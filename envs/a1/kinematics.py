"""Analytic leg kinematics of the Unitree A1 (URDF ``a1/a1.urdf`` of ``pybullet_data``).

Every leg is a hip abduction joint about the trunk x axis followed by a thigh and a knee joint about
the (rotated) y axis. In the trunk frame of the URDF (origin at the trunk link origin, *not* the
trunk centre of mass) a leg's hip joint sits at ``HIP_OFFSETS[leg]``. With ``l1`` the abduction offset
(signed: negative for right legs), ``l2`` the thigh and ``l3`` the calf length, the toe centre
relative to the hip joint is

.. math::

    p(q) = R_x(q_1) \\begin{bmatrix} -l_2 \\sin q_2 - l_3 \\sin(q_2 + q_3) \\\\ s\\,l_1 \\\\
            -l_2 \\cos q_2 - l_3 \\cos(q_2 + q_3) \\end{bmatrix},

i.e. with ``x = -l2 s2 - l3 s23``, ``y0 = s l1``, ``z0 = -l2 c2 - l3 c23``:
``p = (x, c1 y0 - s1 z0, s1 y0 + c1 z0)``. The 3x3 Jacobian ``dp/dq`` follows by differentiation;
the inverse kinematics solves the abduction angle in the y-z plane and then a planar 2-link problem
with the knee bent backwards (``q3 < 0``), the A1's only feasible branch, and the toe below
the thigh joint (the working range; targets above it come out on that branch, mirrored).

Legs are ordered as in the URDF: FR, FL, RR, RL. All functions are vectorised over the 4 legs.
"""

from __future__ import annotations

import numpy as np

LEG_NAMES: tuple[str, ...] = ("FR", "FL", "RR", "RL")
#: Hip abduction joint positions in the trunk (URDF link) frame, metres, order FR, FL, RR, RL.
HIP_OFFSETS = np.array([[0.183, -0.047, 0.0], [0.183, 0.047, 0.0], [-0.183, -0.047, 0.0], [-0.183, 0.047, 0.0]])
#: +1 for left legs, -1 for right legs: the sign of the abduction offset along y.
SIDE_SIGN = np.array([-1.0, 1.0, -1.0, 1.0])
L_HIP = 0.08505  #: abduction offset (hip joint to thigh joint along y), m
L_THIGH = 0.2  #: thigh joint to knee joint, m
L_CALF = 0.2  #: knee joint to toe centre, m
TOE_RADIUS = 0.02  #: collision sphere of the toe, m


def _as_legs(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape == (12,):
        q = q.reshape(4, 3)
    if q.shape != (4, 3):
        raise ValueError(f"joint angles must have shape (12,) or (4, 3), got {q.shape}")
    return q


def foot_positions_hip(q: np.ndarray) -> np.ndarray:
    """Toe centres relative to each hip joint, trunk axes, shape (4, 3)."""
    q = _as_legs(q)
    q1, q2, q3 = q[:, 0], q[:, 1], q[:, 2]
    s1, c1 = np.sin(q1), np.cos(q1)
    x = -L_THIGH * np.sin(q2) - L_CALF * np.sin(q2 + q3)
    y0 = SIDE_SIGN * L_HIP
    z0 = -L_THIGH * np.cos(q2) - L_CALF * np.cos(q2 + q3)
    return np.stack([x, c1 * y0 - s1 * z0, s1 * y0 + c1 * z0], axis=1)


def foot_positions_trunk(q: np.ndarray) -> np.ndarray:
    """Toe centres in the trunk (URDF link) frame, shape (4, 3)."""
    return HIP_OFFSETS + foot_positions_hip(q)


def foot_jacobians(q: np.ndarray) -> np.ndarray:
    """Jacobians ``d p_leg / d q_leg`` of the toe centres in trunk axes, shape (4, 3, 3).

    Column ``j`` of ``J[leg]`` is the toe velocity (trunk axes, trunk fixed) per unit rate of the
    leg's joint ``j`` (abduction, thigh, knee)."""
    q = _as_legs(q)
    q1, q2, q3 = q[:, 0], q[:, 1], q[:, 2]
    s1, c1 = np.sin(q1), np.cos(q1)
    s2, c2 = np.sin(q2), np.cos(q2)
    s23, c23 = np.sin(q2 + q3), np.cos(q2 + q3)
    y0 = SIDE_SIGN * L_HIP
    z0 = -L_THIGH * c2 - L_CALF * c23
    dx2 = -L_THIGH * c2 - L_CALF * c23
    dx3 = -L_CALF * c23
    dz2 = L_THIGH * s2 + L_CALF * s23  # d z0 / d q2
    dz3 = L_CALF * s23
    J = np.zeros((4, 3, 3))
    J[:, 0, 1] = dx2
    J[:, 0, 2] = dx3
    J[:, 1, 0] = -s1 * y0 - c1 * z0
    J[:, 1, 1] = -s1 * dz2
    J[:, 1, 2] = -s1 * dz3
    J[:, 2, 0] = c1 * y0 - s1 * z0
    J[:, 2, 1] = c1 * dz2
    J[:, 2, 2] = c1 * dz3
    return J


def inverse_kinematics(p_hip: np.ndarray) -> np.ndarray:
    """Joint angles, shape (4, 3), that put each toe centre at ``p_hip`` (relative to its hip joint,
    trunk axes, shape (4, 3)). Unreachable targets are pulled onto the workspace boundary (the leg
    is stretched towards the target, or folded to the shortest reach) instead of raising."""
    p = np.asarray(p_hip, dtype=float)
    if p.shape != (4, 3):
        raise ValueError(f"foot targets must have shape (4, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("foot targets must be finite")
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    y0 = SIDE_SIGN * L_HIP
    # Abduction: (y, z) = R(q1) (y0, -L) with L the leg length projected on the y-z plane.
    L = np.sqrt(np.maximum(y * y + z * z - L_HIP * L_HIP, 1e-6))
    q1 = np.arctan2(z, y) - np.arctan2(-L, y0)
    q1 = (q1 + np.pi) % (2 * np.pi) - np.pi
    # Planar thigh/knee: x = -a s2 - b c2, L = a c2 - b s2 with a = l2 + l3 c3, b = l3 s3.
    d2 = np.minimum(np.maximum(x * x + L * L, (L_THIGH - L_CALF) ** 2 + 1e-4), (L_THIGH + L_CALF - 1e-3) ** 2)
    c3 = np.minimum(np.maximum((d2 - L_THIGH**2 - L_CALF**2) / (2 * L_THIGH * L_CALF), -1.0), 1.0)
    q3 = -np.arccos(c3)
    a = L_THIGH + L_CALF * np.cos(q3)
    b = L_CALF * np.sin(q3)
    q2 = np.arctan2(-x, L) - np.arctan2(b, a)
    return np.stack([q1, q2, q3], axis=1)


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (n, 3) arrays (either may also be a single (3,) vector);
    a lean replacement of ``np.cross`` for the small arrays of the control loop."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(np.shape(a), np.shape(b)))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out
