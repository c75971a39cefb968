"""Stance control: ground reaction forces from a quadratic program on a single-rigid-body model.

The robot is modelled as one rigid body of mass ``m`` and inertia ``I`` (world axes
``I_w = R I_b R^T``) pushed by the ground at the stance feet. With ``r_i`` the foot position relative
to the centre of mass (world frame) and ``f_i`` the force the ground exerts on foot ``i``,

.. math::

    \\underbrace{\\begin{bmatrix} I_3 & I_3 & I_3 & I_3 \\\\ [r_1]_\\times & [r_2]_\\times & [r_3]_\\times
    & [r_4]_\\times \\end{bmatrix}}_{A} f = b =
    \\begin{bmatrix} m (\\ddot p_{des} + g) \\\\ I_w \\dot\\omega_{des} \\end{bmatrix},
    \\qquad g = (0, 0, 9.81).

:class:`StanceForceQP` solves

.. math::

    \\min_f\\ (A f - b)^T S (A f - b) + \\alpha \\lVert f \\rVert^2 \\quad \\text{s.t.}\\quad
    |f_{x,i}| \\le \\mu f_{z,i},\\ |f_{y,i}| \\le \\mu f_{z,i},\\ f_{min} \\le f_{z,i} \\le f_{max}
    \\text{ (stance)},\\qquad f_i = 0 \\text{ (swing)},

with the swing feet's forces eliminated (the decision vector only holds the stance feet). The
linearised friction pyramid is written for a flat, horizontal ground (world z normal). The QP is a
dense 3n x 3n problem (n <= 4 stance feet) solved with Clarabel (interior point); one solver is
built per number of stance feet and later solves only update its data.

:func:`desired_wrench` produces ``b`` from PD laws on position/velocity and orientation/rate.
"""

from __future__ import annotations

import logging

import clarabel
import numpy as np
import scipy.sparse as sp

logger = logging.getLogger(__name__)

GRAVITY = 9.81


def skew(v: np.ndarray) -> np.ndarray:
    """``[v]_x``, the matrix with ``[v]_x w = v x w``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rotation_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector ``theta * axis`` of the rotation matrix ``R`` (the SO(3) log map)."""
    cos_t = min(max((R[0, 0] + R[1, 1] + R[2, 2] - 1.0) / 2.0, -1.0), 1.0)
    theta = np.arccos(cos_t)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-6:
        return 0.5 * w
    if theta > np.pi - 1e-4:  # near pi: axis from the diagonal
        axis = np.sqrt(np.maximum((np.diag(R) + 1.0) / 2.0, 0.0))
        k = int(np.argmax(axis))
        axis = R[:, k] + np.eye(3)[k]
        return theta * axis / np.linalg.norm(axis)
    return theta / (2.0 * np.sin(theta)) * w


def wrench_matrix(r: np.ndarray) -> np.ndarray:
    """The 6 x 3n matrix ``A`` mapping stacked foot forces to (net force, net moment about the COM)
    for foot positions ``r`` (n, 3) relative to the COM."""
    r = np.asarray(r, dtype=float)
    A = np.zeros((6, 3 * len(r)))
    for i, ri in enumerate(r):
        A[0:3, 3 * i : 3 * i + 3] = np.eye(3)
        A[3:6, 3 * i : 3 * i + 3] = skew(ri)
    return A


def desired_wrench(
    mass: float,
    inertia_world: np.ndarray,
    position: np.ndarray,
    velocity: np.ndarray,
    R: np.ndarray,
    omega: np.ndarray,
    position_des: np.ndarray,
    velocity_des: np.ndarray,
    R_des: np.ndarray,
    omega_des: np.ndarray,
    kp_pos: np.ndarray,
    kd_vel: np.ndarray,
    kp_rot: np.ndarray,
    kd_rot: np.ndarray,
) -> np.ndarray:
    """``b = [m (a_des + g), I_w alpha_des]`` with (all world frame, gains per axis)

    ``a_des = kp_pos (p_des - p) + kd_vel (v_des - v)`` and
    ``alpha_des = kp_rot log(R_des R^T) + kd_rot (omega_des - omega)``.

    A zero ``kp_pos`` component means that axis tracks velocity only."""
    a_des = kp_pos * (position_des - position) + kd_vel * (velocity_des - velocity)
    alpha_des = kp_rot * rotation_log(R_des @ R.T) + kd_rot * (omega_des - omega)
    return np.concatenate([mass * (a_des + np.array([0.0, 0.0, GRAVITY])), inertia_world @ alpha_des])


class StanceForceQP:
    """Ground-reaction-force QP (see module docstring).

    Args:
        mu: friction coefficient of the linearised pyramid (use less than the simulated one). The
            default 0.4 holds on ground of friction 0.5 (IndoorA1-v0's friction fault): with
            0.6, under strong pushes, the QP asked feet on such ground for more than they could
            hold, they slid and the trunk rolled over. On the default ground (1.0) it only binds
            at the largest accelerations (docs/results/a1_footprint_coverage.md changed only on
            the combined and switched commands).
        f_min, f_max: bounds on the normal force of a stance foot, N (``0 <= f_min < f_max``).
        weights: the 6 diagonal entries of ``S`` (force x, y, z; moment x, y, z). The default
            weighs the moments heavily: on a trot's diagonal support, a QP that trades roll/pitch
            moment for horizontal force tips the body over the support line (tuned in simulation:
            moment weights 10 gave 0.45 rad of roll when starting a sideways trot, 300 gave 0.04).
        alpha: Tikhonov weight on ``|f|^2`` (regularises the redundant 4-foot case); 0 is allowed.
    """

    def __init__(
        self,
        mu: float = 0.4,
        f_min: float = 5.0,
        f_max: float = 160.0,
        weights=(1.0, 1.0, 1.0, 300.0, 300.0, 50.0),
        alpha: float = 1e-3,
    ) -> None:
        if not (np.isfinite(mu) and mu > 0):
            raise ValueError(f"mu must be finite and > 0, got {mu}")
        if not (np.isfinite(f_min) and np.isfinite(f_max) and 0 <= f_min < f_max):
            raise ValueError(f"need 0 <= f_min < f_max (finite), got {f_min}, {f_max}")
        weights = np.asarray(weights, dtype=float)
        if weights.shape != (6,) or not np.all(np.isfinite(weights)) or np.any(weights <= 0):
            raise ValueError(f"weights must be 6 positive numbers, got {weights}")
        if not (np.isfinite(alpha) and alpha >= 0):
            raise ValueError(f"alpha must be finite and >= 0, got {alpha}")
        self.mu, self.f_min, self.f_max, self.alpha = float(mu), float(f_min), float(f_max), float(alpha)
        self.weights = weights
        self._settings = clarabel.DefaultSettings()
        self._settings.verbose = False
        self._settings.presolve_enable = False
        self._constraints: dict[int, tuple[sp.csc_matrix, np.ndarray]] = {}
        self._solvers: dict[int, clarabel.DefaultSolver] = {}
        self._triu: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.last_status = "not solved"

    def _constraint_block(self, n: int) -> tuple[sp.csc_matrix, np.ndarray]:
        """``G f <= h`` for ``n`` stance feet: 4 pyramid faces and 2 normal-force bounds each."""
        if n not in self._constraints:
            mu = self.mu
            rows = [(1, 0, -mu, 0.0), (-1, 0, -mu, 0.0), (0, 1, -mu, 0.0), (0, -1, -mu, 0.0)]
            rows += [(0, 0, -1, -self.f_min), (0, 0, 1, self.f_max)]
            G = np.zeros((6 * n, 3 * n))
            h = np.zeros(6 * n)
            for i in range(n):
                for k, (a, b, c, rhs) in enumerate(rows):
                    G[6 * i + k, 3 * i : 3 * i + 3] = (a, b, c)
                    h[6 * i + k] = rhs
            self._constraints[n] = (sp.csc_matrix(G), h)
        return self._constraints[n]

    def solve(self, r: np.ndarray, contacts: np.ndarray, wrench: np.ndarray) -> np.ndarray:
        """Foot forces (4, 3), world frame, ground on robot. ``r`` (4, 3): feet relative to the
        COM (world); ``contacts`` (4,) bool; ``wrench`` (6,): the desired ``b``.

        With no stance foot, returns zeros. If the solver fails, falls back to the previous
        feasible answer shape: the weight shared equally among stance feet (logged as a warning)."""
        r = np.asarray(r, dtype=float)
        contacts = np.asarray(contacts, dtype=bool)
        wrench = np.asarray(wrench, dtype=float)
        if r.shape != (4, 3) or contacts.shape != (4,) or wrench.shape != (6,):
            raise ValueError(f"bad shapes r {r.shape}, contacts {contacts.shape}, wrench {wrench.shape}")
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(wrench))):
            raise ValueError("r and wrench must be finite")
        forces = np.zeros((4, 3))
        idx = np.flatnonzero(contacts)
        n = len(idx)
        if n == 0:
            self.last_status = "no contact"
            return forces
        A = wrench_matrix(r[idx])
        AtS = A.T * self.weights
        H = 2.0 * (AtS @ A + self.alpha * np.eye(3 * n))
        g = -2.0 * AtS @ wrench
        solver = self._solvers.get(n)
        if solver is None:
            # One solver per number of stance feet; the sparsity (dense upper triangle of H, the
            # pyramid rows) never changes, so later solves only update the data of H and g.
            G, h = self._constraint_block(n)
            rows, cols = np.triu_indices(3 * n)
            order = np.lexsort((rows, cols))  # CSC: column-major
            self._triu[n] = (rows[order], cols[order])
            H_sparse = sp.csc_matrix((H[rows[order], cols[order]], (rows[order], cols[order])), shape=H.shape)
            solver = clarabel.DefaultSolver(H_sparse, g, G, h, [clarabel.NonnegativeConeT(6 * n)], self._settings)
            self._solvers[n] = solver
        else:
            rows, cols = self._triu[n]
            solver.update(P=H[rows, cols], q=g)
        sol = solver.solve()
        self.last_status = str(sol.status)
        if sol.status in (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved):
            forces[idx] = np.asarray(sol.x).reshape(n, 3)
        else:
            logger.warning("stance QP %s; sharing the vertical force equally", sol.status)
            forces[idx, 2] = np.clip(wrench[2] / n, self.f_min, self.f_max)
        return forces
