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
