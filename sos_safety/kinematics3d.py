"""Screw kinematics in SE(3) (paper Sec. II-A, in full).

The decision variable is the body screw axis ``u = (omega_hat, v_hat) in R^6`` with

    G = {u : (omega_hat^T omega_hat)(omega_hat^T omega_hat - 1) = 0,  v_limit^2 - |v_hat|^2 >= 0},

so ``omega_hat`` is a unit rotation axis or zero. The displacement along the screw is fixed,
``theta = omega_max * dt``, and with ``K = [omega_hat]`` (the cross-product matrix) the pose after
the step is polynomial in ``u`` (Rodrigues, using ``|omega_hat|^2 in {0, 1}``):

    R(u) = I + sin(theta) K + (1 - cos(theta)) K^2                          (degree 2)
    p(u) = (theta I + (1 - cos(theta)) K + (theta - sin(theta)) K^2) v_hat  (degree 3)

The commanded body twist is ``V = omega_max * (omega_hat, v_hat)``, in the paper's order
``(omega, v)``.
"""

from __future__ import annotations

import math

import numpy as np

from .geometry3d import Pose3D
from .polynomials import Polynomial


def hat(w: np.ndarray) -> np.ndarray:
    """The cross-product matrix ``[w]`` with ``[w] x = w x x``."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def screw_rotation3(omega_hat: np.ndarray, theta: float) -> np.ndarray:
    """``R(omega_hat) = I + sin(theta) K + (1 - cos(theta)) K^2`` (3x3)."""
    K = hat(np.asarray(omega_hat, dtype=float))
    return np.eye(3) + math.sin(theta) * K + (1.0 - math.cos(theta)) * (K @ K)


def screw_translation_matrix3(omega_hat: np.ndarray, theta: float) -> np.ndarray:
    """``M(omega_hat)`` with ``p = M v_hat``: ``theta I + (1 - cos) K + (theta - sin) K^2``."""
    K = hat(np.asarray(omega_hat, dtype=float))
    return theta * np.eye(3) + (1.0 - math.cos(theta)) * K + (theta - math.sin(theta)) * (K @ K)


def screw_pose3(omega_hat: np.ndarray, v_hat: np.ndarray, theta: float) -> Pose3D:
    """The pose ``(R(u), p(u))`` after the step, in the body frame at time t."""
    R = screw_rotation3(omega_hat, theta)
    p = screw_translation_matrix3(omega_hat, theta) @ np.asarray(v_hat, dtype=float)
    return Pose3D(p, R)


def screw_to_twist3(omega_hat: np.ndarray, v_hat: np.ndarray, omega_max: float) -> np.ndarray:
    """Body twist ``omega_max * (omega_hat, v_hat)``: ``(omega_x, omega_y, omega_z, v_x, v_y, v_z)``."""
    return omega_max * np.concatenate([np.asarray(omega_hat, dtype=float), np.asarray(v_hat, dtype=float)])


def se3_exp(twist: np.ndarray, dt: float) -> Pose3D:
    """Pose reached by holding the body twist ``(omega, v)`` for ``dt`` (exact on SE(3))."""
    tw = np.asarray(twist, dtype=float)
    w, v = tw[:3] * dt, tw[3:] * dt
    phi = float(np.linalg.norm(w))
    K = hat(w)
    if phi < 1e-8:
        # Series of the Rodrigues coefficients.
        a, b, c = 1.0 - phi * phi / 6.0, 0.5 - phi * phi / 24.0, 1.0 / 6.0 - phi * phi / 120.0
    else:
        a = math.sin(phi) / phi
        b = (1.0 - math.cos(phi)) / phi**2
        c = (phi - math.sin(phi)) / phi**3
    R = np.eye(3) + a * K + b * (K @ K)
    V = np.eye(3) + b * K + c * (K @ K)
    return Pose3D(V @ v, R)


def inverse_translation_polynomials(theta: float, n_vars: int = 6) -> list[list[Polynomial]]:
    """``N(omega_hat)`` with ``N M = I`` on the screw variety, as polynomials of degree 2.

    ``M = theta P + sin(theta) (I - P) + (1 - cos(theta)) K`` on the sphere (``P = w w^T``), a
    scaled rotation across the axis; ``N = P / theta + (sin(theta) (I - P) - (1 - cos) K) /
    (2 - 2 cos)`` there, and ``N = I / theta`` at ``omega_hat = 0``. Written with ``|w|^2`` so that
    one polynomial covers both: ``N = (P + (1 - |w|^2) I) / theta + (sin (|w|^2 I - P) - (1 - cos) K) / (2 - 2 cos)``.
    """
    s, c = math.sin(theta), math.cos(theta)
    w = [Polynomial.variable(i, n_vars) for i in range(3)]
    zero = Polynomial.constant(0.0, n_vars)
    ww = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    K = [[zero, -1.0 * w[2], w[1]], [w[2], zero, -1.0 * w[0]], [-1.0 * w[1], w[0], zero]]
    d = 2.0 - 2.0 * c
    N = []
    for i in range(3):
        row = []
        for j in range(3):
            P = w[i] * w[j]
            eye = 1.0 if i == j else 0.0
            row.append((P + eye * (1.0 - ww)) * (1.0 / theta) + (s * (eye * ww - P) - (1.0 - c) * K[i][j]) * (1.0 / d))
        N.append(row)
    return N


def screw_polynomials3(theta: float, n_vars: int = 6) -> tuple[list[list[Polynomial]], list[Polynomial]]:
    """``R(u)`` (3x3) and ``p(u)`` (3) as polynomials in ``u = (omega_hat, v_hat)``."""
    s, c = math.sin(theta), math.cos(theta)
    w = [Polynomial.variable(i, n_vars) for i in range(3)]
    v = [Polynomial.variable(3 + i, n_vars) for i in range(3)]
    zero = Polynomial.constant(0.0, n_vars)
    K = [[zero, -1.0 * w[2], w[1]], [w[2], zero, -1.0 * w[0]], [-1.0 * w[1], w[0], zero]]
    K2 = [[sum((K[i][k] * K[k][j] for k in range(3)), zero) for j in range(3)] for i in range(3)]
    eye = [[Polynomial.constant(1.0 if i == j else 0.0, n_vars) for j in range(3)] for i in range(3)]
    R = [[eye[i][j] + s * K[i][j] + (1.0 - c) * K2[i][j] for j in range(3)] for i in range(3)]
    Kv = [sum((K[i][k] * v[k] for k in range(3)), zero) for i in range(3)]
    K2v = [sum((K2[i][k] * v[k] for k in range(3)), zero) for i in range(3)]
    p = [theta * v[i] + (1.0 - c) * Kv[i] + (theta - s) * K2v[i] for i in range(3)]
    return R, p
