"""Independent references for the tests: SE(2) motion from its closed form, containment by
brute force, and the exact planar optimum by cvxpy per screw branch.

Nothing here imports the solver code under test (only the shape and region containers).
"""

from __future__ import annotations

import math

import cvxpy as cp
import numpy as np

from sos_safety import Ellipse, Polygon


def rot(phi: float) -> np.ndarray:
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, -s], [s, c]])


def motion_matrix(w: int, theta: float) -> np.ndarray:
    """p = M v_hat after holding the body twist omega_max (v_hat, w) for dt, theta = omega_max dt
    (the SE(2) exponential written with the rotation centre)."""
    if w == 0:
        return theta * np.eye(2)
    phi = w * theta
    return np.array([[math.sin(phi), -(1 - math.cos(phi))], [1 - math.cos(phi), math.sin(phi)]]) / w


def robot_points(robot, n: int = 720) -> np.ndarray:
    """Vertices of a polygon (exact for containment), dense boundary otherwise."""
    if isinstance(robot, Polygon):
        return robot.vertices
    if isinstance(robot, Ellipse):
        a, b = robot.semi_axes
        t = np.linspace(0, 2 * np.pi, n, endpoint=False)
        return np.stack([a * np.cos(t), b * np.sin(t)], 1)
    return robot.boundary(n)


def contained(robot, region, R, p, tol=1e-9) -> bool:
    Z = robot_points(robot) @ R.T + p
    return bool(np.all(Z @ region.A.T <= region.b + tol))


def exact_optimum(robot, region, reference, config) -> float:
    """Global optimum of the planar problem: min over w in {-1, 0, 1} of a convex program."""
    theta, vlim = config.omega_max * config.dt, config.v_max / config.omega_max
    p_r = np.array([reference.x, reference.y])
    R_r = rot(reference.yaw)
    best = math.inf
    for w in (-1, 0, 1):
        R, M = rot(w * theta), motion_matrix(w, theta)
        v = cp.Variable(2)
        cons = [cp.norm(v) <= vlim]
        if isinstance(robot, Polygon):
            X = robot.vertices @ R.T  # (n, 2) rotated vertices
            cons.append((region.A @ M) @ v + (X @ region.A.T).max(axis=0) <= region.b)
        else:
            a, b = robot.semi_axes
            D = region.A @ R
            h = np.sqrt((a * D[:, 0]) ** 2 + (b * D[:, 1]) ** 2)
            cons.append((region.A @ M) @ v + h <= region.b)
        e_R = (R - R_r).reshape(-1, order="F")
        J = cp.quad_form(M @ v - p_r, cp.psd_wrap(config.Q_p)) + float(e_R @ config.Q_R @ e_R)
        prob = cp.Problem(cp.Minimize(J), cons)
        prob.solve(solver=cp.CLARABEL)
        if prob.status in ("optimal", "optimal_inaccurate"):
            best = min(best, float(prob.value))
    return best


# ----------------------------------------------------------------------------------------------
# 3D
# ----------------------------------------------------------------------------------------------
def se3_step(omega_hat: np.ndarray, theta: float) -> tuple[np.ndarray, np.ndarray]:
    """``(R, M)`` with ``p = M v_hat`` after holding the twist ``(omega_hat, v_hat)`` for the time
    ``theta``, from scipy's matrix exponential (``M`` by the exponential's linearity in ``v``)."""
    from scipy.linalg import expm

    w = np.asarray(omega_hat, dtype=float)
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    M = np.zeros((3, 3))
    for j in range(3):
        T = np.zeros((4, 4))
        T[:3, :3], T[j, 3] = K, 1.0
        M[:, j] = expm(T * theta)[:3, 3]
    return expm(K * theta), M


def fixed_axis_optimum_3d(robot, region, reference, config, omega_hat) -> float:
    """The certified problem with ``omega_hat`` fixed, by cvxpy: vertices for polyhedra, the
    support function for ellipsoids; ``inf`` when infeasible."""
    from sos_safety import Ellipsoid, Polyhedron

    R, M = se3_step(omega_hat, config.theta)
    v = cp.Variable(3)
    cons = [cp.norm(v) <= config.v_limit]
    D = region.A @ R
    if isinstance(robot, Polyhedron):
        h = (D @ robot.vertices.T).max(axis=1)
    elif isinstance(robot, Ellipsoid):
        h = np.sqrt(((D * np.asarray(robot.semi_axes)) ** 2).sum(axis=1))
    else:
        raise TypeError(type(robot))
    cons.append((region.A @ M) @ v + h <= region.b - config.margin)
    e_R = (R - reference.rotation).reshape(-1, order="F")
    J = cp.quad_form(M @ v - reference.position, cp.psd_wrap(config.Q_p)) + float(e_R @ config.Q_R @ e_R)
    prob = cp.Problem(cp.Minimize(J), cons)
    prob.solve(solver=cp.CLARABEL)
    return float(prob.value) if prob.status in ("optimal", "optimal_inaccurate") else math.inf
