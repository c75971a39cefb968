"""Planar screw kinematics (paper Sec. II-A and III-A).

The decision variable is the body screw axis ``u = (w, v_hat)``: ``w`` is the z-component of the
unit rotation axis and ``v_hat = (v_x, v_y)`` its linear part, with

    G = {u : w^2 (w^2 - 1) = 0,  v_limit^2 - |v_hat|^2 >= 0},   v_limit = v_max / omega_max.

The displacement along the screw is fixed, ``theta = omega_max * dt``. With
``K = [[0, -w], [w, 0]]`` the pose after the step is polynomial in ``u``:

    R(u) = I + sin(theta) K + (1 - cos(theta)) K^2
    p(u) = theta v_hat + (1 - cos(theta)) K v_hat + (theta - sin(theta)) K^2 v_hat

and the commanded body twist is ``omega_max * (v_x, v_y, w)``.
"""

from __future__ import annotations

import math

import numpy as np

from .geometry import Pose2D
from .polynomials import Polynomial

#: The three values of ``w`` allowed by ``w^2 (w^2 - 1) = 0``; order fixes tie-breaking.
SCREW_W_VALUES: tuple[int, ...] = (0, 1, -1)


def screw_rotation(w: float, theta: float) -> np.ndarray:
    """``R(w) = I + sin(theta) K + (1 - cos(theta)) K^2`` (2x2)."""
    s, c = math.sin(theta), math.cos(theta)
    return np.array([[1.0 - (1.0 - c) * w * w, -s * w], [s * w, 1.0 - (1.0 - c) * w * w]])


def screw_translation_matrix(w: float, theta: float) -> np.ndarray:
    """``M(w)`` with ``p = M(w) v_hat``: ``theta I + (1 - cos) K + (theta - sin) K^2`` (2x2)."""
    s, c = math.sin(theta), math.cos(theta)
    diag = theta - (theta - s) * w * w
    off = (1.0 - c) * w
    return np.array([[diag, -off], [off, diag]])


def screw_pose(w: float, v_hat: np.ndarray, theta: float) -> Pose2D:
    """The pose ``(R(u), p(u))`` reached after the step, in the body frame at time t."""
    p = screw_translation_matrix(w, theta) @ np.asarray(v_hat, dtype=float)
    return Pose2D(p[0], p[1], w * theta)


def screw_to_twist(w: float, v_hat: np.ndarray, omega_max: float) -> np.ndarray:
    """Body twist ``omega_max * (v_x, v_y, w)`` in m/s, m/s, rad/s."""
    v = np.asarray(v_hat, dtype=float)
    return omega_max * np.array([v[0], v[1], w])


def se2_exp(twist: np.ndarray, dt: float) -> Pose2D:
    """Pose reached by holding the body twist ``(v_x, v_y, omega_z)`` for ``dt`` (exact on SE(2))."""
    vx, vy, wz = (float(t) for t in twist)
    phi = wz * dt
    if abs(phi) < 1e-9:
        # Second-order series of sin(phi)/phi and (1 - cos(phi))/phi.
        a, b = 1.0 - phi * phi / 6.0, phi / 2.0
    else:
        # 2 sin^2(phi / 2) = 1 - cos(phi) without the cancellation at small phi.
        a, b = math.sin(phi) / phi, 2.0 * math.sin(0.5 * phi) ** 2 / phi
    x = (a * vx - b * vy) * dt
    y = (b * vx + a * vy) * dt
    return Pose2D(x, y, phi)


def se2_log(pose: Pose2D) -> np.ndarray:
    """The twist ``xi = (v_x, v_y, omega)`` with ``se2_exp(xi, 1) = pose`` (SE(2) logarithm).

    ``omega = theta`` (wrapped to (-pi, pi]), ``v = V(theta)^-1 t`` with
    ``V = (1/theta) [[sin, -(1 - cos)], [1 - cos, sin]]``; near ``theta = 0`` the second-order
    series of ``V`` is inverted instead, so the map is smooth there.
    """
    th = math.atan2(math.sin(pose.yaw), math.cos(pose.yaw))
    if abs(th) < 1e-9:
        a, b = 1.0 - th * th / 6.0, th / 2.0
    else:
        a, b = math.sin(th) / th, 2.0 * math.sin(0.5 * th) ** 2 / th
    x, y = float(pose.x), float(pose.y)
    det = a * a + b * b
    return np.array([(a * x + b * y) / det, (-b * x + a * y) / det, th])


def screw_polynomials(theta: float) -> tuple[list[list[Polynomial]], list[Polynomial]]:
    """``R(u)`` (2x2) and ``p(u)`` (2) as polynomials in ``u = (w, v_x, v_y)``."""
    s, c = math.sin(theta), math.cos(theta)
    w, vx, vy = (Polynomial.variable(i, 3) for i in range(3))
    one = Polynomial.constant(1.0, 3)
    ww = w * w
    diag = one - (1.0 - c) * ww
    R = [[diag, -s * w], [s * w, diag]]
    # K v = (-w v_y, w v_x); K^2 v = -w^2 v.
    p = [
        theta * vx - (1.0 - c) * (w * vy) - (theta - s) * (ww * vx),
        theta * vy + (1.0 - c) * (w * vx) - (theta - s) * (ww * vy),
    ]
    return R, p
