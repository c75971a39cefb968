"""The exact fast path: one small convex program per screw branch ``w in {-1, 0, 1}``.

The screw constraint ``w^2 (w^2 - 1) = 0`` has exactly three real solutions, so the polynomial
program (paper eq. add_safety_condition_qm) is the minimum of three programs with ``w`` fixed.
With ``w`` fixed, ``R`` is constant and ``p = M(w) v_hat`` is linear, so:

* the cost ``J = (M v - p_r)^T Q_p (M v - p_r) + e_R^T Q_R e_R`` is a convex quadratic in ``v``;
* each face certificate ``c_{B_i}(w, v)^T [x]_1 in QM_2k[f]`` is, by the cone argument in
  :mod:`sos_safety.certificates`, the linear inequality
  ``a_i^T M(w) v <= b_i - h(R(w)^T a_i)`` with ``h`` the quadratic-module support bound;
* ``|v| <= v_limit`` is a disk.

Each branch is solved to its global optimum by :func:`sos_safety.qp2d.solve_qp2`, so the
minimum over branches is the global optimum of the same certified problem that the moment
relaxation approximates, with the same SOS certificates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from .certificates import SupportEvaluator
from .certify import sampling_resolution, sweep_margin
from .geometry import Ellipse, Polygon, Polytope, Pose2D, Shape
from .kinematics import SCREW_W_VALUES, screw_rotation, screw_translation_matrix
from .qp2d import RO1, RO2, RO3, W1, W2, W3, _njit, _qp2_one, _qp2_solve, drop_stale_caches, pinv2, solve_qp2_batch

drop_stale_caches(__file__, "qp2d.py")  # its kernels compile qp2d.py's in (numba caches per file)

#: the branch steps of each row block (read-only int64 table)
I2 = numba.types.Array(numba.int64, 2, "C", readonly=True)

#: Every face bound is tightened by this much so that commands on a face stay strictly inside.
FEASIBILITY_SHRINK = 1e-9


@dataclass
class BranchProblem:
    """Data of the program for one ``w``: ``min v^T H v + 2 g^T v + c`` s.t. ``G v <= h``, disk."""

    w: int
    G: np.ndarray
    h: np.ndarray
    H: np.ndarray
    g: np.ndarray
    c: float


@dataclass
class BranchResult:
    w: int
    v_hat: np.ndarray | None
    cost: float


class ScrewBranches:
    """Builds and solves the three branch programs for one robot and configuration."""

    def __init__(self, robot: Shape, config, support: SupportEvaluator):
        self.robot = robot
        self.config = config
        self.support = support
        theta = config.theta
        self.v_limit = config.v_limit
        # Sub-step angles at which containment is imposed (only the end pose unless the sweep
        # certificate is on; translations never need sub-steps, the region being convex).
        self._steps: dict[int, list[tuple[np.ndarray, np.ndarray, float]]] = {}
        resolution = sampling_resolution(robot)
        base_margin = config.margin + resolution + FEASIBILITY_SHRINK
        for w in SCREW_W_VALUES:
            n = config.sweep_substeps if (config.certify_sweep and w != 0) else 1
            extra = sweep_margin(robot, self.v_limit, theta, n) if (config.certify_sweep and w) else 0.0
            self._steps[w] = [
                (
                    screw_rotation(w, theta * k / n),
                    screw_translation_matrix(w, theta * k / n),
                    base_margin + extra,
                )
                for k in range(1, n + 1)
            ]
        self.R_end = {w: screw_rotation(w, theta) for w in SCREW_W_VALUES}
        self.M_end = {w: screw_translation_matrix(w, theta) for w in SCREW_W_VALUES}
        self._build_tables()

    def _build_tables(self) -> None:
        """Everything of the branch programs that depends only on the robot and the config,
        stacked for the vectorized solve (:meth:`solve_arrays`)."""
        cfg = self.config
        steps = [(k, R, M, margin) for k, w in enumerate(SCREW_W_VALUES) for (R, M, margin) in self._steps[w]]
        self._step_R = np.array([R for (_, R, _, _) in steps])  # (S, 2, 2)
        self._step_M = np.array([M for (_, _, M, _) in steps])
        self._step_margin = np.array([margin for (_, _, _, margin) in steps])
        counts = [len(self._steps[w]) for w in SCREW_W_VALUES]
        self._n_steps = max(counts)
        # Step indices of each branch's rows (a branch with fewer steps repeats its last one:
        # repeated rows change neither the feasible set nor the optimum).
        first = np.cumsum([0] + counts[:-1])
        self._branch_steps = np.array(
            [[f + min(j, c - 1) for j in range(self._n_steps)] for f, c in zip(first, counts, strict=True)]
        )  # (3, n_steps)
        self._uniform = all(c == 1 for c in counts)
        # The support bound h(R_s^T a) for the fixed sub-step rotations R_s, in one product:
        # for a polygon max_j a^T (R_s x_j) (vertices x_j); for the ellipse |diag(a, b) R_s^T a|.
        if isinstance(self.robot, Polygon) and self.support.exact:
            self._support_kind, self._support_table = "vertices", self._step_R @ self.robot.vertices.T  # (S, 2, nv)
        elif isinstance(self.robot, Ellipse) and self.support.exact:
            self._support_kind, self._support_table = "ellipse", self._step_R * np.asarray(self.robot.semi_axes)
        else:
            self._support_kind, self._support_table = "evaluator", None
        # C-contiguous float64 copies for the compiled row builder (its signature's layout)
        if self._support_table is not None:
            self._kernel_table = np.ascontiguousarray(self._support_table, dtype=np.float64)
        self._kernel_M = np.ascontiguousarray(self._step_M, dtype=np.float64)
        self._step_margin = np.ascontiguousarray(self._step_margin, dtype=np.float64)
        self._branch_steps = np.ascontiguousarray(self._branch_steps, dtype=np.int64)
        M = self._M_end_stack = np.array([self.M_end[w] for w in SCREW_W_VALUES])  # (3, 2, 2)
        QM = cfg.Q_p @ M
        self._H = M.transpose(0, 2, 1) @ QM  # (3, 2, 2), constant per branch
        self._H_pinv = pinv2(self._H)
        self._QM = np.ascontiguousarray(QM, dtype=np.float64)
        self._H = np.ascontiguousarray(self._H, dtype=np.float64)
        self._H_pinv = np.ascontiguousarray(self._H_pinv, dtype=np.float64)
        self._vec_R_end = np.array([self.R_end[w].reshape(-1, order="F") for w in SCREW_W_VALUES])  # (3, 4)
        self._Q_p = np.ascontiguousarray(cfg.Q_p, dtype=np.float64)
        self._Q_R = np.ascontiguousarray(cfg.Q_R, dtype=np.float64)
        self._w = np.array(SCREW_W_VALUES)
        self.tables = self._pack_tables() if self._support_kind != "evaluator" else None

    def _pack_tables(self) -> np.ndarray:
        """Every table of the compiled branch solve (:func:`_branches_one`) in one read-only
        float64 array (one argument and a few cache lines per call instead of a dozen arrays):
        a header ``[kind, S, n_steps, nv, v_limit, feas_tol]`` (kind 0: rotated vertices, 1:
        ellipse), the offsets of the blocks (``_T_*`` below), then the blocks, each C-order."""
        blocks = [
            self._kernel_table,  # (S, 2, nv)
            self._kernel_M,  # (S, 2, 2)
            self._step_margin,  # (S,)
            self._branch_steps.astype(np.float64),  # (3, n_steps)
            self._QM,  # (3, 2, 2)
            self._H,
            self._H_pinv,
            self._vec_R_end,  # (3, 4)
            self._Q_p,  # (2, 2)
            self._Q_R,  # (4, 4)
            self._M_end_stack,  # (3, 2, 2)
        ]
        head = [
            0.0 if self._support_kind == "vertices" else 1.0,
            float(len(self._step_margin)),
            float(self._n_steps),
            float(self._kernel_table.shape[2]),
            float(self.v_limit),
            0.4 * FEASIBILITY_SHRINK,
        ]
        offset = len(head) + len(blocks)
        offsets = []
        for block in blocks:
            offsets.append(float(offset))
            offset += block.size
        T = np.concatenate([head, offsets] + [np.asarray(x, dtype=np.float64).reshape(-1) for x in blocks])
        T = np.ascontiguousarray(T, dtype=np.float64)
        T.setflags(write=False)
        return T

    def constraints(self, region: Polytope) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """``(G, h)`` of every branch: ``G v <= h`` certifies every face (and sub-step)."""
        A, b = region.A, region.b
        rows = [(w, R, M, margin) for w in SCREW_W_VALUES for (R, M, margin) in self._steps[w]]
        # All directions R^T a_i at once: one call to the support bound per step.
        D = np.concatenate([A @ R for (_, R, _, _) in rows])
        h_all = self.support(D).reshape(len(rows), A.shape[0])
        out: dict[int, tuple[list, list]] = {w: ([], []) for w in SCREW_W_VALUES}
        for (w, _, M, margin), hA in zip(rows, h_all, strict=True):
            out[w][0].append(A @ M)
            out[w][1].append(b - margin - hA)
        return {w: (np.concatenate(G), np.concatenate(h)) for w, (G, h) in out.items()}

    def problems(self, reference: Pose2D, region: Polytope) -> list[BranchProblem]:
        Q_p, Q_R = self.config.Q_p, self.config.Q_R
        p_r = reference.translation
        vec_R_r = reference.rotation.reshape(-1, order="F")
        cons = self.constraints(region)
        out = []
        for w in SCREW_W_VALUES:
            M = self.M_end[w]
            e_R = self.R_end[w].reshape(-1, order="F") - vec_R_r
            QM = Q_p @ M
            out.append(
                BranchProblem(
                    w=w,
                    G=cons[w][0],
                    h=cons[w][1],
                    H=M.T @ QM,
                    g=-(QM.T @ p_r),
                    c=float(p_r @ Q_p @ p_r + e_R @ Q_R @ e_R),
                )
            )
        return out

    def solve(self, reference: Pose2D, region: Polytope) -> list[BranchResult]:
        """Global optimum of each branch (``v_hat is None`` where a branch is infeasible)."""
        v, cost = self.solve_arrays(
            region.A[None], region.b[None], reference.translation[None], reference.rotation.reshape(1, 4, order="F")
        )
        finite = np.isfinite(cost[0])
        return [
            BranchResult(w, v[0, k] if finite[k] else None, float(cost[0, k])) for k, w in enumerate(SCREW_W_VALUES)
        ]

    def solve_arrays(
        self, A: np.ndarray, b: np.ndarray, p_r: np.ndarray, vec_R_r: np.ndarray, backend: str = "numba"
    ) -> tuple[np.ndarray, np.ndarray]:
        """The three branch programs of ``N`` scenarios in one vectorized solve.

        ``A (N, m, 2)`` and ``b (N, m)``: the regions (unit rows; a region with fewer faces is
        padded by repeating one of its rows), ``p_r (N, 2)`` and ``vec_R_r (N, 4)`` (column-major
        ``vec R_r``): the references. Returns ``v (N, 3, 2)`` (NaN where a branch is infeasible)
        and the costs ``J (N, 3)`` (``inf`` there), branches in the order of ``SCREW_W_VALUES``.

        ``backend="numba"`` (default): the rows by :meth:`branch_rows`, then one compiled call
        (:func:`_branch_qp_kernel`: the linear terms, the unconstrained minimizers, the constant
        costs and the 2-D QPs of :func:`sos_safety.qp2d._qp2_solve`), two calls in all where the
        numpy path makes ~25 (the fixed cost of a single solve). ``"numpy"``: the vectorized
        reference, :func:`~sos_safety.qp2d.solve_qp2_batch` with ``backend="numpy"``.
        """
        if backend not in ("numba", "numpy"):
            raise ValueError(f'backend must be "numba" or "numpy", got {backend!r}')
        N, m = b.shape
        G, h = self.branch_rows(A, b, backend)
        if backend == "numba":
            v = np.empty((N * 3, 2))
            J = np.empty(N * 3)
            _branch_qp_kernel(
                np.ascontiguousarray(G, dtype=np.float64),
                np.ascontiguousarray(h, dtype=np.float64),
                np.ascontiguousarray(p_r, dtype=np.float64),
                np.ascontiguousarray(vec_R_r, dtype=np.float64),
                self._QM,
                self._H,
                self._H_pinv,
                self._vec_R_end,
                self._Q_p,
                self._Q_R,
                float(self.v_limit),
                0.4 * FEASIBILITY_SHRINK,
                v,
                J,
            )
            return v.reshape(N, 3, 2), J.reshape(N, 3)
        g = -(p_r[:, None, None, :] @ self._QM)[:, :, 0, :]  # (N, 3, 2): -(Q_p M)^T p_r
        x0 = -(g[:, :, None, :] @ self._H_pinv)[:, :, 0, :]  # -pinv(H) g (H symmetric)
        e_R = self._vec_R_end - vec_R_r[:, None, :]  # (N, 3, 4)
        Q_p, Q_R = self.config.Q_p, self.config.Q_R
        c = ((p_r @ Q_p) * p_r).sum(axis=1)[:, None] + ((e_R @ Q_R) * e_R).sum(axis=2)
        H = self._H if N == 1 else np.tile(self._H, (N, 1, 1))
        v, f = solve_qp2_batch(
            H,
            g.reshape(N * 3, 2),
            G,
            h,
            self.v_limit,
            0.4 * FEASIBILITY_SHRINK,
            x0=x0.reshape(N * 3, 2),
            backend="numpy",
        )
        return v.reshape(N, 3, 2), f.reshape(N, 3) + c

    def branch_rows(self, A: np.ndarray, b: np.ndarray, backend: str = "numba") -> tuple[np.ndarray, np.ndarray]:
        """The rows ``G (3 N, n_steps m, 2)`` and ``h (3 N, n_steps m)`` of the ``3 N`` branch
        programs of :meth:`solve_arrays` (branch-major, then sub-step, then face).

        ``backend="numba"``: one compiled pass (:func:`_branch_rows_kernel`) for the exact
        support tables (polygon vertices, ellipse), which replaces a dozen numpy calls, one a
        reduction over a short axis; ``"numpy"``: the vectorized reference (also used for the
        other support evaluators)."""
        N, m = b.shape
        if backend == "numba" and self._support_kind != "evaluator":
            G = np.empty((N * 3, self._n_steps * m, 2))
            h = np.empty((N * 3, self._n_steps * m))
            _branch_rows_kernel(
                np.ascontiguousarray(A, dtype=np.float64),
                np.ascontiguousarray(b, dtype=np.float64),
                self._support_kind == "vertices",
                self._kernel_table,
                self._kernel_M,
                self._step_margin,
                self._branch_steps,
                G,
                h,
            )
            return G, h
        if backend not in ("numba", "numpy"):
            raise ValueError(f'backend must be "numba" or "numpy", got {backend!r}')
        Ab = A[:, None]  # (N, 1, m, 2)
        if self._support_kind == "vertices":
            hA = (Ab @ self._support_table).max(axis=3)  # (N, S, m)
        elif self._support_kind == "ellipse":
            X = Ab @ self._support_table
            hA = np.hypot(X[..., 0], X[..., 1])
        else:
            hA = self.support(Ab @ self._step_R)
        G = Ab @ self._step_M  # (N, S, m, 2): a_i^T M_s
        h = b[:, None, :] - self._step_margin[:, None] - hA  # (N, S, m)
        if self._uniform:  # one step per branch: the rows are already in branch order
            return G.reshape(N * 3, m, 2), h.reshape(N * 3, m)
        G = G[:, self._branch_steps].reshape(N * 3, self._n_steps * m, 2)
        h = h[:, self._branch_steps].reshape(N * 3, self._n_steps * m)
        return G, h

    @staticmethod
    def max_scale(G: np.ndarray, h: np.ndarray, v: np.ndarray) -> float | None:
        """Largest ``s in [0, 1]`` with ``G (s v) <= h``, or ``None`` (the paper's fallback
        "scale v_hat by an SOS program": with ``w`` fixed the certificates are linear in ``s``)."""
        a = G @ v
        lo, hi = 0.0, 1.0
        pos, neg, zero = a > 0, a < 0, a == 0
        if np.any(h[zero] < 0):
            return None
        if pos.any():
            hi = min(hi, float((h[pos] / a[pos]).min()))
        if neg.any():
            lo = max(lo, float((h[neg] / a[neg]).max()))
        return hi if hi >= lo else None


@_njit(numba.void(RO3, RO2, numba.boolean, RO3, RO3, RO1, I2, W3, W2))
def _branch_rows_kernel(
    A: np.ndarray,
    b: np.ndarray,
    vertices: bool,
    table: np.ndarray,
    M: np.ndarray,
    margin: np.ndarray,
    branch_steps: np.ndarray,
    G: np.ndarray,
    h: np.ndarray,
) -> None:
    """:meth:`ScrewBranches.branch_rows` for the exact support tables, into ``G`` and ``h``.

    ``A (N, m, 2)``, ``b (N, m)``; ``table``: ``(S, 2, nv)`` rotated vertices (``vertices``)
    or ``(S, 2, 2)`` rotations times the semi-axes (ellipse); ``M (S, 2, 2)``, ``margin (S,)``;
    ``branch_steps (3, n_steps)``: the step of each of a branch's row blocks. The same
    formulas as the numpy path: ``h = b - margin_s - max_j a^T (R_s x_j)`` (or
    ``|diag(semi-axes) R_s^T a|``), ``G = a^T M_s``."""
    N, m = b.shape
    n_steps = branch_steps.shape[1]
    nv = table.shape[2]
    for n in range(N):
        for k in range(3):
            row = n * 3 + k
            for jstep in range(n_steps):
                s = branch_steps[k, jstep]
                for i in range(m):
                    a0, a1 = A[n, i, 0], A[n, i, 1]
                    if vertices:
                        best = -np.inf
                        for j in range(nv):
                            x = a0 * table[s, 0, j] + a1 * table[s, 1, j]
                            if x > best:
                                best = x
                        hA = best
                    else:
                        hA = np.hypot(
                            a0 * table[s, 0, 0] + a1 * table[s, 1, 0], a0 * table[s, 0, 1] + a1 * table[s, 1, 1]
                        )
                    col = jstep * m + i
                    G[row, col, 0] = a0 * M[s, 0, 0] + a1 * M[s, 1, 0]
                    G[row, col, 1] = a0 * M[s, 0, 1] + a1 * M[s, 1, 1]
                    h[row, col] = b[n, i] - margin[s] - hA


@_njit(numba.void(RO3, RO2, RO2, RO2, RO3, RO3, RO3, RO2, RO2, RO2, numba.float64, numba.float64, W2, W1))
def _branch_qp_kernel(
    G: np.ndarray,
    h: np.ndarray,
    p_r: np.ndarray,
    vec_R_r: np.ndarray,
    QM: np.ndarray,
    H: np.ndarray,
    H_pinv: np.ndarray,
    vec_R_end: np.ndarray,
    Q_p: np.ndarray,
    Q_R: np.ndarray,
    r: float,
    feas_tol: float,
    v_out: np.ndarray,
    J_out: np.ndarray,
) -> None:
    """The rest of :meth:`ScrewBranches.solve_arrays` after the rows ``G (3N, ., 2)``,
    ``h (3N, .)``, for references ``p_r (N, 2)``, ``vec_R_r (N, 4)``: per scenario ``n`` and
    branch ``k`` (row ``3 n + k``) the same quantities as the numpy path, ``g = -(Q_p M_k)^T p_r``,
    ``x0 = -pinv(H_k) g``, ``c = p_r^T Q_p p_r + e_R^T Q_R e_R`` with ``e_R = vec R_k - vec R_r``,
    then the 2-D QP (:func:`sos_safety.qp2d._qp2_solve`); ``v_out (3N, 2)``, ``J_out (3N,)`` =
    its value plus ``c`` (``inf`` where infeasible)."""
    N = p_r.shape[0]
    Hs = np.empty((3 * N, 2, 2))
    g = np.empty((3 * N, 2))
    x0 = np.empty((3 * N, 2))
    c = np.empty(3 * N)
    for n in range(N):
        p0, p1 = p_r[n, 0], p_r[n, 1]
        cp = 0.0
        for j in range(2):
            cp += (p0 * Q_p[0, j] + p1 * Q_p[1, j]) * p_r[n, j]
        for k in range(3):
            row = 3 * n + k
            Hs[row] = H[k]
            g0 = -(p0 * QM[k, 0, 0] + p1 * QM[k, 1, 0])
            g1 = -(p0 * QM[k, 0, 1] + p1 * QM[k, 1, 1])
            g[row, 0], g[row, 1] = g0, g1
            x0[row, 0] = -(g0 * H_pinv[k, 0, 0] + g1 * H_pinv[k, 1, 0])
            x0[row, 1] = -(g0 * H_pinv[k, 0, 1] + g1 * H_pinv[k, 1, 1])
            cR = 0.0
            for j in range(4):
                eQ = 0.0
                for i in range(4):
                    eQ += (vec_R_end[k, i] - vec_R_r[n, i]) * Q_R[i, j]
                cR += eQ * (vec_R_end[k, j] - vec_R_r[n, j])
            c[row] = cp + cR
    _qp2_solve(Hs, g, G, h, r, feas_tol, x0, True, v_out, J_out)
    for row in range(3 * N):
        J_out[row] = J_out[row] + c[row]


# ----------------------------------------------------------------------------------------------
# One scenario's three branch programs from the packed tables (ScrewBranches.tables): the rows
# of _branch_rows_kernel and the QPs of _branch_qp_kernel, same formulas, for the compiled fast
# path of the controller (sos_safety.controller), which checks the result independently.
# ----------------------------------------------------------------------------------------------
#: header slots of ScrewBranches.tables: the offsets of its blocks
_T_TABLE, _T_M, _T_MARGIN, _T_STEPS, _T_QM, _T_H, _T_HP, _T_VECR, _T_QP, _T_QR, _T_MEND = range(6, 17)


@_njit()
def _branches_one(
    T: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    nf: int,
    p0: float,
    p1: float,
    vec_R_r: np.ndarray,
    v_out: np.ndarray,
    J_out: np.ndarray,
    G: np.ndarray,
    h: np.ndarray,
    scratch: tuple,
) -> None:
    """The three branch programs of one scenario (faces ``A[:nf]``, ``b[:nf]``, reference
    ``p_r = (p0, p1)``, ``vec_R_r (4,)``) into ``v_out (3, 2)`` and ``J_out (3,)`` (NaN and
    ``inf`` where a branch is infeasible): :meth:`ScrewBranches.solve_arrays`, row for row the
    formulas of :func:`_branch_rows_kernel` and :func:`_branch_qp_kernel`. ``G (rows, 2)``, ``h``
    (``rows >= n_steps nf``) and ``scratch`` (the buffers of :func:`sos_safety.qp2d._qp2_one`)
    are work space."""
    gx, gy, hk, nk, unit, coef, roots, radius = scratch
    vertices = T[0] == 0.0
    n_steps, nv = int(T[2]), int(T[3])
    r, feas_tol = T[4], T[5]
    o_tab, o_M, o_mg, o_st = int(T[_T_TABLE]), int(T[_T_M]), int(T[_T_MARGIN]), int(T[_T_STEPS])
    o_QM, o_H, o_Hp, o_vR = int(T[_T_QM]), int(T[_T_H]), int(T[_T_HP]), int(T[_T_VECR])
    o_Qp, o_QR = int(T[_T_QP]), int(T[_T_QR])
    cp = 0.0
    for j in range(2):
        cp += (p0 * T[o_Qp + j] + p1 * T[o_Qp + 2 + j]) * (p0 if j == 0 else p1)
    rows = n_steps * nf
    for k in range(3):
        for jstep in range(n_steps):
            st = int(T[o_st + k * n_steps + jstep])
            tab = o_tab + st * 2 * nv
            M = o_M + st * 4
            for i in range(nf):
                a0, a1 = A[i, 0], A[i, 1]
                if vertices:
                    best = -np.inf
                    for j in range(nv):
                        x = a0 * T[tab + j] + a1 * T[tab + nv + j]
                        if x > best:
                            best = x
                    hA = best
                else:
                    hA = np.hypot(a0 * T[tab] + a1 * T[tab + 2], a0 * T[tab + 1] + a1 * T[tab + 3])
                col = jstep * nf + i
                G[col, 0] = a0 * T[M] + a1 * T[M + 2]
                G[col, 1] = a0 * T[M + 1] + a1 * T[M + 3]
                h[col] = b[i] - T[o_mg + st] - hA
        q = o_QM + 4 * k
        g0 = -(p0 * T[q] + p1 * T[q + 2])
        g1 = -(p0 * T[q + 1] + p1 * T[q + 3])
        q = o_Hp + 4 * k
        x0x = -(g0 * T[q] + g1 * T[q + 2])
        x0y = -(g0 * T[q + 1] + g1 * T[q + 3])
        cR = 0.0
        for j in range(4):
            eQ = 0.0
            for i in range(4):
                eQ += (T[o_vR + 4 * k + i] - vec_R_r[i]) * T[o_QR + 4 * i + j]
            cR += eQ * (T[o_vR + 4 * k + j] - vec_R_r[j])
        q = o_H + 4 * k
        f, vx, vy = _qp2_one(
            T[q],
            T[q + 1],
            T[q + 2],
            T[q + 3],
            g0,
            g1,
            G,
            h,
            rows,
            r,
            feas_tol,
            x0x,
            x0y,
            True,
            gx,
            gy,
            hk,
            nk,
            unit,
            coef,
            roots,
            radius,
        )
        v_out[k, 0] = vx
        v_out[k, 1] = vy
        J_out[k] = f + (cp + cR)
