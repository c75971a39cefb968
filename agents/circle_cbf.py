"""Circle-cover control-barrier-function safety filter (the baseline most deployments use).

The footprint is covered by circles ``(c_j, r_j)`` (body frame): ``circles=1`` the circumscribed
circle of the footprint's bounding box, ``circles=3`` a chain of three circles along its long axis,
each the circumscribed circle of one third of the bounding box. For each lidar return ``p`` (body
frame, static in the world) and each circle,

    h(p, c_j) = |p - c_j|^2 - (r_j + margin)^2.

The circle centre moves with the body twist ``u = (v_x, v_y, omega)`` at ``J_j u`` with
``J_j = [I2 | (-c_jy, c_jx)^T]``, the point is static, so ``d/dt (p - c_j) = -J_j u`` (the frame's
rotation leaves the distance unchanged) and ``dh/dt = -2 (p - c_j)^T J_j u``. The CBF condition
``dh/dt >= -gamma h`` is the linear constraint

    2 (p - c_j)^T J_j u <= gamma h(p, c_j).

The filter solves the QP

    min_u (u - u_nom)^T W (u - u_nom)   s.t.   the CBF rows above,   low <= u <= high,

with ``W = diag(1, 1, w_omega)`` (``w_omega = 0.5``: turning away is a little cheaper than
slowing down) by Clarabel. When the (box-clipped) nominal satisfies every CBF row it is returned exactly (it is
then the QP's minimizer) without calling the solver. Only the ``max_points`` returns nearest each circle within
``sensing_radius`` metres are used. If the QP is infeasible (or the solver fails) the robot
stops (zero twist) and the status is ``"infeasible"`` (``"solver_error"``).

The nominal twist ``u_nom`` comes by default from a proportional tracker towards
``info["reference"]`` (``nominal="proportional"``): ``u = (k_v x_r, k_v y_r, k_w theta_r)``,
``k_v = 1 /s``, ``k_w = 1.5 /s``, with the translation scaled into ``|v| <= v_max`` (our
controller's speed limit) and ``omega`` clipped. ``nominal="sos"`` uses
:class:`agents.SOSTrackerAgent` instead (its twist is already certified, so the filter then
rarely acts). The filter is not certified against the
true footprint: ``certified=False``.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import clarabel
import numpy as np
from scipy import sparse

from sos_safety import Pose2D

from .fields import check_observation, limit_twist, point_jacobian

logger = logging.getLogger(__name__)


def circle_cover(vertices: np.ndarray, circles: int) -> tuple[np.ndarray, np.ndarray]:
    """Centres ``(n, 2)`` and radii ``(n,)`` of ``circles`` (1 or 3) circles covering the footprint.

    One circle: centred on the bounding box centre, radius the largest vertex distance from it.
    Three: the bounding box ``L x W`` (long side ``L``) is cut into thirds along ``L``; circle ``k``
    is centred on third ``k`` with radius ``sqrt((L/6)^2 + (W/2)^2)``, the half diagonal of a third.
    """
    V = np.asarray(vertices, dtype=float)
    if V.ndim != 2 or V.shape[1] != 2 or len(V) < 3 or not np.all(np.isfinite(V)):
        raise ValueError(f"vertices must be a finite (K>=3, 2) array, got shape {V.shape}")
    lo, hi = V.min(axis=0), V.max(axis=0)
    mid = 0.5 * (lo + hi)
    if circles == 1:
        return mid[None, :], np.array([np.max(np.linalg.norm(V - mid, axis=1))])
    if circles == 3:
        ext = hi - lo
        axis = int(np.argmax(ext))
        L, W = ext[axis], ext[1 - axis]
        centres = np.tile(mid, (3, 1))
        centres[:, axis] += np.array([-L / 3.0, 0.0, L / 3.0])
        return centres, np.full(3, math.hypot(L / 6.0, W / 2.0))
    raise ValueError(f"circles must be 1 or 3, got {circles!r}")


@dataclass
class CBFDiagnostics:
    """What :meth:`CircleCBFAgent.predict` reports (the rollout reads ``solve_time``, ``status``, ``certified``)."""

    solve_time: float
    status: str
    nominal: np.ndarray
    A: np.ndarray  # the CBF rows (without the box), A u <= b
    b: np.ndarray
    map_time: float = 0.0  # lidar ranges to body-frame points
    certified: bool = False


class CircleCBFAgent:
    """Circle-cover CBF filter of a nominal twist (see the module docstring).

    Args:
        robot_vertices: footprint vertices ``(K, 2)``, body frame.
        n_beams, lidar_range: lidar layout of the observation.
        low, high: action box.
        circles: 1 or 3.
        gamma: CBF rate, 1/s (2).
        margin: extra clearance added to every radius, metres (0.05).
        sensing_radius: returns farther than this from the robot are ignored, metres (3).
        max_points: at most this many returns per circle, the nearest (40).
        omega_weight: ``w_omega`` in the QP cost (0.5).
        nominal: ``"proportional"`` or an object with ``predict(obs, info) -> (twist, _)``.
    """

    def __init__(
        self,
        robot_vertices: np.ndarray,
        n_beams: int,
        lidar_range: float,
        low: np.ndarray,
        high: np.ndarray,
        *,
        circles: int = 1,
        gamma: float = 2.0,
        margin: float = 0.05,
        sensing_radius: float = 3.0,
        max_points: int = 40,
        omega_weight: float = 0.5,
        k_v: float = 1.0,
        k_w: float = 1.5,
        nominal="proportional",
    ):
        self.centres, self.radii = circle_cover(robot_vertices, circles)
        for name, value in (("gamma", gamma), ("sensing_radius", sensing_radius), ("omega_weight", omega_weight)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value!r}")
        if not (math.isfinite(margin) and margin >= 0):
            raise ValueError(f"margin must be >= 0, got {margin!r}")
        if not (isinstance(nominal, str) and nominal == "proportional") and not hasattr(nominal, "predict"):
            raise ValueError(f"nominal must be 'proportional' or an agent with predict(), got {nominal!r}")
        self.n_beams, self.lidar_range = int(n_beams), float(lidar_range)
        self.low, self.high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
        self.v_max = float(min(self.high[0], self.high[1]))
        self.gamma, self.margin = float(gamma), float(margin)
        self.sensing_radius, self.max_points = float(sensing_radius), int(max_points)
        self.W = np.diag([1.0, 1.0, float(omega_weight)])
        self.k_v, self.k_w = float(k_v), float(k_w)
        self.nominal = nominal
        self._angles = -math.pi + 2.0 * math.pi * np.arange(self.n_beams) / self.n_beams
        self._settings = clarabel.DefaultSettings()
        self._settings.verbose = False

    @classmethod
    def for_env(cls, env, circles: int = 1, nominal: str = "proportional", **kwargs) -> CircleCBFAgent:
        """A filter matched to a sos-nav env; ``nominal="sos"`` filters :class:`agents.SOSTrackerAgent`."""
        from envs.robots import footprint_polygon

        if nominal not in ("proportional", "sos"):
            raise ValueError(f"nominal must be 'proportional' or 'sos', got {nominal!r}")
        u = env.unwrapped
        if nominal == "sos":
            from .sos_tracker import SOSTrackerAgent

            nominal = SOSTrackerAgent.for_env(env)
        return cls(
            footprint_polygon(u.robot),
            u._lidar.n_beams,
            u.lidar_range,
            u.action_space.low,
            u.action_space.high,
            circles=circles,
            nominal=nominal,
            **kwargs,
        )

    # ------------------------------------------------------------------------------------------
    def proportional(self, reference: Pose2D) -> np.ndarray:
        """``(k_v x, k_v y, k_w yaw)`` of the body-frame reference, limited by :func:`limit_twist`."""
        v = self.k_v * reference.translation
        return limit_twist((v[0], v[1], self.k_w * reference.yaw), self.v_max, self.low[2], self.high[2])

    def constraints(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """CBF rows ``A u <= b`` for body-frame obstacle points ``(N, 2)`` (nearest per circle)."""
        P = np.asarray(points, dtype=float).reshape(-1, 2)
        rows, rhs = [], []
        if len(P):
            P = P[np.linalg.norm(P, axis=1) <= self.sensing_radius]
        for c, r in zip(self.centres, self.radii, strict=True):
            if not len(P):
                break
            D = P - c
            dist = np.linalg.norm(D, axis=1)
            keep = np.argsort(dist)[: self.max_points]
            D, dist = D[keep], dist[keep]
            h = dist**2 - (r + self.margin) ** 2
            J = point_jacobian(c)
            rows.append(2.0 * D @ J)
            rhs.append(self.gamma * h)
        if not rows:
            return np.zeros((0, 3)), np.zeros(0)
        return np.vstack(rows), np.concatenate(rhs)

    def filter(self, u_nom: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, str, np.ndarray, np.ndarray]:
        """Solve the CBF-QP; returns ``(u, status, A, b)`` (``u = 0`` when not solved)."""
        A, b = self.constraints(points)
        u_box = np.clip(u_nom, self.low, self.high)
        if np.all(A @ u_box <= b):  # the nominal (in the box) is feasible: it is the QP's optimum
            return u_box, "ok", A, b
        A_all = np.vstack([A, np.eye(3), -np.eye(3)])
        b_all = np.concatenate([b, self.high, -self.low])
        Pm = sparse.csc_matrix(2.0 * self.W)
        q = -2.0 * self.W @ u_nom
        solver = clarabel.DefaultSolver(
            Pm, q, sparse.csc_matrix(A_all), b_all, [clarabel.NonnegativeConeT(len(b_all))], self._settings
        )
        sol = solver.solve()
        st = sol.status
        if st == clarabel.SolverStatus.Solved or st == clarabel.SolverStatus.AlmostSolved:
            u = np.clip(np.asarray(sol.x, dtype=float), self.low, self.high)
            return u, "ok", A, b
        if st in (clarabel.SolverStatus.PrimalInfeasible, clarabel.SolverStatus.AlmostPrimalInfeasible):
            return np.zeros(3), "infeasible", A, b
        logger.warning("CBF QP: solver status %s; stopping", st)
        return np.zeros(3), "solver_error", A, b

    def predict(self, obs: np.ndarray, info: dict) -> tuple[np.ndarray, CBFDiagnostics]:
        """Filter the nominal twist against the lidar returns of ``obs``."""
        o = check_observation(obs, self.n_beams)
        reference = Pose2D.coerce(info["reference"], "info['reference']")
        if isinstance(self.nominal, str):
            u_nom = self.proportional(reference)
        else:
            u_nom = np.asarray(self.nominal.predict(obs, info)[0], dtype=float)
        t0 = time.perf_counter()
        r = o[: self.n_beams]
        hit = r < self.lidar_range - 1e-6
        points = np.stack([np.cos(self._angles[hit]), np.sin(self._angles[hit])], axis=1) * r[hit, None]
        t1 = time.perf_counter()
        u, status, A, b = self.filter(u_nom, points)
        t2 = time.perf_counter()
        return u, CBFDiagnostics(solve_time=t2 - t1, status=status, nominal=u_nom, A=A, b=b, map_time=t1 - t0)
