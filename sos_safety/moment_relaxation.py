"""The moment relaxation of the certified tracking problem (paper eq. mom_relx), on Clarabel.

    min_{y, sigma}  L_y(J)
    s.t.  L_y(c_{B_i}) = coef(sigma_{i,0} + sum_j sigma_{i,j} f_j)     for every face i
          y_0 = 1,  M_l[y] >= 0,  L^{(l)}_{v_limit^2 - |v|^2}[y] >= 0,
          L_y(w^2 (w^2 - 1) u^beta) = 0  (|beta| <= 2l - 4; dropped with the radical reduction)
          Gram matrices of the sigma PSD

With ``localize`` (``ControllerConfig.localize_branches``) every certificate is imposed on each
screw branch, ``L_y(ell_b c_{B_i}) in QM`` with ``ell_b`` the 0/1 indicator polynomials of
``w in {0, 1, -1}``, and ``ell_b >= 0`` gets localizing matrices.

:class:`MomentProgram` builds this structure once per (robot, config, number of faces): the
face normals enter the constraint matrix linearly and are written per solve, the offsets go in
the right-hand side and the reference and weights in the cost vector.

What :meth:`MomentProgram.solve` reads off the optimal moments ``y*`` (:class:`MomentSolution`):

* ``bound``: the relaxation value ``J_{k,l} <= J_k``, the smaller of Clarabel's primal and dual
  objectives (conservative at solver accuracy);
* the global flat-truncation test: numerical ranks of ``M_l[y*]`` and ``M_{l-1}[y*]``
  (``rank_tol`` relative to the largest eigenvalue) and ``u* = L_y(u)``, the minimizer when both
  ranks are one (paper Theorem 1);
* per branch (localized programs only), :class:`BranchMoments`: the branch's localized moment
  matrix ``M_b = L_y(ell_b [u]_d [u]_d^T) / L_y(ell_b)``, ``d = l - 1`` (``ell_b`` has degree
  2, so this is the largest block ``y`` defines), the moment matrix of the branch's conditional
  measure; its flat-truncation test (ranks of the order-``d`` and order-``d - 1`` blocks) and
  its atom ``(w_b, v_hat_b)`` read from the first moments (row 0) of ``M_b``.

:meth:`MomentProgram.point_constraints` is the relaxation's own constraint set for a point
measure at ``(w, v_hat)``: the linear inequalities that its certificates reduce to (see there).
The controller corrects the interior-point atom only inside that set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .certificates import QuadraticModule, SOSUpperBound, has_closed_form_support
from .certify import sampling_resolution, sweep_margin
from .geometry import Polytope, Pose2D, Shape
from .kinematics import SCREW_W_VALUES, screw_polynomials
from .moments import MomentBasis
from .polynomials import Polynomial
from .program import CompiledProgram, ConicBuilder, svec_pairs, svec_scale


def lowest_order(reduce_radical: bool) -> int:
    """``l_0 = ceil(max(deg c_B, deg g, deg J) / 2)``.

    ``deg c_B = 3`` (the ``K^2 v`` term), ``deg g = 4`` for the screw equality and ``deg J = 6``;
    modulo ``w^3 = w`` the screw equality vanishes and ``J`` has degree 4 (``w^4 -> w^2``).
    """
    return 2 if reduce_radical else 3


#: Branches whose mass ``L_y(ell_b)`` is below this carry no measure: their conditional moments
#: would be ratios of solver noise, so they give no candidate.
BRANCH_MASS_TOL = 1e-6


def numerical_rank(M: np.ndarray, tol: float) -> int:
    """Number of eigenvalues of the symmetric ``M`` above ``tol`` times the largest one."""
    eig = np.linalg.eigvalsh(0.5 * (M + M.T))
    return int(np.sum(eig > tol * max(eig[-1], 1e-300)))


class FlatTruncation:
    """The flat-truncation test on a moment matrix's numerical ranks ``rank`` (order ``d``) and
    ``rank_lower`` (order ``d - 1``), shared by the global and the per-branch matrices."""

    rank: int
    rank_lower: int

    @property
    def flat(self) -> bool:
        """Flat truncation: ``rank M_d = rank M_{d-1}``."""
        return self.rank == self.rank_lower

    @property
    def flat_rank_one(self) -> bool:
        """Flat of rank one: the measure is (numerically) a point mass, read off the first moments."""
        return self.rank == 1 and self.rank_lower == 1


@dataclass
class BranchMoments(FlatTruncation):
    """One screw branch's share of the relaxation's measure (localized programs only).

    ``M`` is ``L_y(ell_b [u]_d [u]_d^T) / L_y(ell_b)`` with ``d = l - 1``: the moment matrix of
    the branch's conditional measure, whose first row holds ``(1, w, v_x, v_y, ...)`` averages.
    """

    w: int  # w_b
    mass: float  # L_y(ell_b)
    M: np.ndarray
    rank: int  # numerical rank of M (order d)
    rank_lower: int  # numerical rank of its order d - 1 block
    w_read: float  # L_y(ell_b w) / L_y(ell_b): equals w_b on the variety, up to solver accuracy
    v_hat: np.ndarray  # L_y(ell_b v) / L_y(ell_b): the conditional mean, the atom's v_hat


@dataclass
class MomentSolution(FlatTruncation):
    status: str  # Clarabel status
    bound: float  # the relaxation's optimal value J_{k,l} (a lower bound on J_k): min(primal, dual)
    u: np.ndarray  # (w, v_x, v_y) = first-order moments
    rank: int  # numerical rank of M_l[y*]
    rank_lower: int  # numerical rank of M_{l-1}[y*]
    solver_time: float
    iterations: int
    branches: list[BranchMoments] = field(default_factory=list)  # mass > BRANCH_MASS_TOL only

    @property
    def atoms(self) -> list[tuple[int, np.ndarray, float]]:
        """``(w_b, v_hat_b, mass_b)`` per branch that carries mass."""
        return [(b.w, b.v_hat, b.mass) for b in self.branches]


class TrackingCost:
    """``L_y(J) = sum Q_p (PP - 2 p_r P) + sum Q_R (RR - 2 r_r Rv) + const`` from the Riesz vectors
    of the products of ``p(u)`` and ``vec R(u)`` entries (``_PP``, ``_P``, ``_RR``, ``_Rv``, ``_e0``),
    shared by the planar and the 3D relaxations."""

    def cost_vector(self, reference) -> np.ndarray:
        """``L_y(J)`` as a linear cost on the program's variables, for this reference."""
        Q_p, Q_R = self.config.Q_p, self.config.Q_R
        p_r = reference.translation
        r_r = reference.rotation.reshape(-1, order="F")
        q_y = (
            np.einsum("ij,ijn->n", Q_p, self._PP)
            - 2.0 * (Q_p @ p_r) @ self._P
            + np.einsum("ij,ijn->n", Q_R, self._RR)
            - 2.0 * (Q_R @ r_r) @ self._Rv
            + (p_r @ Q_p @ p_r + r_r @ Q_R @ r_r) * self._e0
        )
        q = np.zeros(self.program.n_vars)
        q[: self.n_y] = q_y
        return q


class MomentProgram(TrackingCost):
    """Compiled moment relaxation for one robot, configuration and number of faces."""

    def __init__(
        self,
        robot: Shape,
        config,
        n_faces: int,
        order: int | None = None,
        reduce_radical: bool | None = None,
        localize: bool | None = None,
    ):
        reduce_radical = config.reduce_radical if reduce_radical is None else reduce_radical
        localize = config.localize_branches if localize is None else localize
        l0 = lowest_order(reduce_radical)
        order = l0 if order is None else order
        if order < l0:
            raise ValueError(f"moment order {order} is below l_0 = {l0}")
        self.order, self.n_faces, self.config = order, n_faces, config
        mb = self.basis = MomentBasis(order, reduce_radical)
        qm = self.qm = QuadraticModule(robot)
        self.robot = robot
        theta, v_limit = config.theta, config.v_limit
        n_sub = config.sweep_substeps if config.certify_sweep else 1
        base_margin = config.margin + sampling_resolution(robot)
        extra = sweep_margin(robot, v_limit, theta, n_sub) if config.certify_sweep else 0.0
        # Kept for point_constraints: the same numbers and polynomials the certificates use.
        self.base_margin, self.sweep_extra = base_margin, extra
        self.steps = [screw_polynomials(theta * (s + 1) / n_sub) for s in range(n_sub)]
        self._support_programs: dict[int, SOSUpperBound] = {}

        bld = ConicBuilder()
        ny = bld.variables(mb.size)
        n_blocks = n_sub * n_faces
        # Certificates localized on the screw branches: ell_b(w) are the Lagrange polynomials
        # of {-1, 0, 1} (0/1 indicators on the variety). L_y(ell_b c_B) in QM for each b says
        # the certificate holds for each branch's share of the measure, which makes the
        # relaxation exact (see `localize_branches` in ControllerConfig); without it, only the
        # average over branches is certified, as in the paper.
        w = Polynomial.variable(0, 3)
        ww = w * w
        if localize:
            self.ells = [1.0 - ww, 0.5 * (ww + w), 0.5 * (ww - w)]
        else:
            self.ells = [Polynomial.constant(1.0, 3)]
        n_ell = len(self.ells)
        gram0 = bld.variables(n_blocks * n_ell * qm.n_vars)

        # --- zero cone: y_0 = 1, screw equalities, coefficient matching -------------------
        n_coef = len(qm.coef_basis)
        eq_rows = []
        if not reduce_radical:
            h = ww * (ww - 1.0)
            for beta in mb.basis(2 * order - 4):
                eq_rows.append(mb.riesz(h * Polynomial({beta: 1.0}, 3)))
        n_zero = 1 + len(eq_rows) + n_blocks * n_ell * n_coef
        z0 = bld.rows("zero", n_zero)
        bld.entries(z0, ny + mb.position((0, 0, 0)), 1.0)
        bld.b[z0] = 1.0
        for k, row in enumerate(eq_rows):
            nz = np.flatnonzero(row)
            bld.entries(np.full(nz.size, z0 + 1 + k), ny + nz, row[nz])
        coef_row0 = z0 + 1 + len(eq_rows)
        i_one, i_x, i_y = (qm.coef_basis.index(e) for e in ((0, 0), (1, 0), (0, 1)))
        C = qm.C.tocoo()
        for blk in range(n_blocks):
            s, i = divmod(blk, n_faces)
            R, p = self.steps[s]
            a1, a2, bi = 2 * i, 2 * i + 1, 2 * n_faces + i  # parameter indices of a_i, b_i
            for t, ell in enumerate(self.ells):
                r0 = coef_row0 + (blk * n_ell + t) * n_coef
                # L(ell c_0) = (b_i - margin) L(ell) - extra L(ell w^2) - a^T L(ell p)
                row_one = [
                    (mb.riesz(ell), bi),
                    (-base_margin * mb.riesz(ell) - extra * mb.riesz(ell * ww), -1),
                    (-mb.riesz(ell * p[0]), a1),
                    (-mb.riesz(ell * p[1]), a2),
                ]
                # L(ell c_x_j) = -(a_1 L(ell R_1j) + a_2 L(ell R_2j))
                rows_x = [
                    (row, [(-mb.riesz(ell * R[0][j]), a1), (-mb.riesz(ell * R[1][j]), a2)])
                    for j, row in ((0, i_x), (1, i_y))
                ]
                for row, terms in [(i_one, row_one), *rows_x]:
                    for vec, par in terms:
                        nz = np.flatnonzero(vec)
                        bld.entries(np.full(nz.size, r0 + row), ny + nz, vec[nz], par if par >= 0 else None)
                g0 = gram0 + (blk * n_ell + t) * qm.n_vars
                bld.entries(r0 + C.row, g0 + C.col, -C.data)

        # --- PSD cones: Gram blocks, moment matrix, localizing matrix -----------------------
        for blk in range(n_blocks * n_ell):
            qm.add_gram_cones(bld, gram0 + blk * qm.n_vars)
        self._mm_index = mb.moment_matrix_index(order)
        side = self._mm_index.shape[0]
        r_mm = bld.rows("psd", side * (side + 1) // 2)
        for k, (r, c) in enumerate(svec_pairs(side)):
            bld.entries(r_mm + k, ny + self._mm_index[r, c], -svec_scale(r, c))
        vx, vy = Polynomial.variable(1, 3), Polynomial.variable(2, 3)
        g = v_limit**2 - vx * vx - vy * vy
        rows, cols, vals = mb.localizing_svec(g, order - 1)
        side_g = len(mb.basis(order - 1))
        r_loc = bld.rows("psd", side_g * (side_g + 1) // 2)
        bld.entries(r_loc + rows, ny + cols, -vals)

        if localize:
            # ell_b >= 0 on G: localizing matrices on [1, v] and L(ell_b g) >= 0, so that each
            # branch's conditional mean velocity lies in the disk (Jensen).
            for ell in self.ells:
                rows, cols, vals = mb.localizing_svec(ell, 1, basis=[(0, 0, 0), (0, 1, 0), (0, 0, 1)])
                r_l = bld.rows("psd", 6)
                bld.entries(r_l + rows, ny + cols, -vals)
                vec = mb.riesz(ell * g)
                nz = np.flatnonzero(vec)
                r_n = bld.rows("nonneg", 1)
                bld.entries(np.full(nz.size, r_n), ny + nz, -vec[nz])
        # A general polynomial shape's Gram blocks carry its coefficients, whose scale follows the
        # shape's size: such programs are equilibrated (CompiledProgram); closed-form shapes not.
        self.program: CompiledProgram = bld.compile(3 * n_faces, equilibrate=not has_closed_form_support(robot))
        self._ell_riesz = np.stack([mb.riesz(ell) for ell in self.ells])
        self.localized = localize
        self.n_y = mb.size
        if localize:
            # L_y(ell_b [u]_d [u]_d^T) for d = l - 1 (deg ell_b = 2): one (side^2, n_y) map per branch.
            B = mb.basis(order - 1)
            self._loc_side, self._loc_lower = len(B), len(mb.basis(order - 2))
            products = [Polynomial({tuple(i + j for i, j in zip(a, c, strict=True)): 1.0}, 3) for a in B for c in B]
            self._loc_maps = np.stack([np.stack([mb.riesz(ell * m) for m in products]) for ell in self.ells])
            self._loc_first = [B.index(e) for e in ((1, 0, 0), (0, 1, 0), (0, 0, 1))]

        # --- cost pieces: L_y(J) = sum Q_p (PP - 2 p_r P) + sum Q_R (RR - 2 r_r Rv) + const ----
        R, p = screw_polynomials(theta)
        vecR = [R[0][0], R[1][0], R[0][1], R[1][1]]
        self._P = np.stack([mb.riesz(pi) for pi in p])
        self._PP = np.stack([[mb.riesz(pi * pj) for pj in p] for pi in p])
        self._Rv = np.stack([mb.riesz(ri) for ri in vecR])
        self._RR = np.stack([[mb.riesz(ri * rj) for rj in vecR] for ri in vecR])
        self._e0 = mb.riesz(Polynomial.constant(1.0, 3))
        self._lin = [mb.position(e) for e in ((1, 0, 0), (0, 1, 0), (0, 0, 1))]
        self._n_lower = len(mb.basis(order - 1))

    def solve(self, reference: Pose2D, region: Polytope) -> MomentSolution:
        if region.n_faces != self.n_faces:
            raise ValueError(f"program compiled for {self.n_faces} faces, region has {region.n_faces}")
        params = np.concatenate([region.A.reshape(-1), region.b])
        res = self.program.solve(self.cost_vector(reference), self.program.b0, params)
        y = res.x[: self.n_y]
        M = y[self._mm_index]
        tol = self.config.rank_tol
        rank = numerical_rank(M, tol)
        rank_low = numerical_rank(M[: self._n_lower, : self._n_lower], tol)
        branches = self._branch_moments(y) if self.localized else []
        return MomentSolution(
            status=res.status,
            bound=min(res.objective, res.dual_objective) if res.ok else math.nan,
            u=y[self._lin].copy(),
            rank=rank,
            rank_lower=rank_low,
            solver_time=res.solver_time,
            iterations=res.iterations,
            branches=branches,
        )

    def _branch_moments(self, y: np.ndarray) -> list[BranchMoments]:
        """Localized moment matrices, their flat-truncation test and atoms, per branch with mass."""
        out = []
        tol, side, low = self.config.rank_tol, self._loc_side, self._loc_lower
        for w_b, mass, L in zip(SCREW_W_VALUES, self._ell_riesz @ y, self._loc_maps @ y, strict=True):
            if not mass > BRANCH_MASS_TOL:
                continue
            M_b = L.reshape(side, side) / mass
            M_b = 0.5 * (M_b + M_b.T)
            first = M_b[0, self._loc_first]
            out.append(
                BranchMoments(
                    w=w_b,
                    mass=float(mass),
                    M=M_b,
                    rank=numerical_rank(M_b, tol),
                    rank_lower=numerical_rank(M_b[:low, :low], tol),
                    w_read=float(first[0]),
                    v_hat=first[1:].copy(),
                )
            )
        return out

    # ------------------------------------------------------------------------------------------
    def qm_support(self, directions: np.ndarray) -> np.ndarray:
        """``h_QM(d) = min {gamma : gamma - d^T x in QM_2k[f]}`` on the relaxation's own module,
        for rows ``d``: a face certificate ``c_0 - d^T x`` is in ``QM_2k[f]`` iff ``c_0 >= h_QM(d)``
        (:mod:`sos_safety.certificates`). Polygons (Farkas) and ellipses (S-lemma) have
        ``h_QM`` equal to the closed-form support function at the module's degree; for general
        sets it is the SOS program on ``self.qm`` (plus ``SOS_BOUND_PAD``, so that the bound is
        never below ``h_QM`` at solver accuracy; ``inf`` where no certificate is found). That pad
        (1e-6 m) can cost more than ``optimality_tolerance`` in ``J`` on an active face, so on
        general sets some exact commands are reported ``"fallback"``."""
        D = np.asarray(directions, dtype=float)
        h = self.robot.support(D)
        if h is not None:
            return np.asarray(h, dtype=float)
        k = D.shape[0]
        program = self._support_programs.get(k)
        if program is None:
            program = self._support_programs[k] = SOSUpperBound(self.robot, k)
        coefs = np.zeros((k, len(self.qm.coef_basis)))
        for j, e in enumerate(((1, 0), (0, 1))):
            coefs[:, self.qm.coef_basis.index(e)] = D[:, j]
        return program.solve(coefs)

    @cached_property
    def _point_steps(self) -> list[tuple[int, np.ndarray, np.ndarray, float]]:
        """``(w, R_s(w), M_s(w), offset)`` per ``w`` and sub-step, evaluated from the program's
        polynomials (``p_s`` is linear in ``v_hat`` for fixed ``w``: its columns are
        ``p_s(w, e_1)`` and ``p_s(w, e_2)``)."""
        rows = []
        for w in SCREW_W_VALUES:
            at = [np.array([w, 0.0, 0.0]), np.array([w, 1.0, 0.0]), np.array([w, 0.0, 1.0])]
            for R, p in self.steps:
                R_w = np.array([[R[r][c](at[0]) for c in range(2)] for r in range(2)])
                M_w = np.column_stack([[p[k](at[j]) for k in range(2)] for j in (1, 2)])
                rows.append((w, R_w, M_w, self.base_margin + self.sweep_extra * w * w))
        return rows

    def point_constraints(self, region: Polytope) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """The relaxation's certificates for the point measure at ``(w, v_hat)``, per ``w``.

        For ``y = [u]_{2l}`` with ``u = (w, v_hat)`` on the variety, ``L_y(ell_b c_{B_i})`` is
        ``ell_b(w) c_{B_i}(u)`` (``ell_b(w)`` is 0 or 1), so every block of the program reduces to
        ``c_{B_i}(u)^T [x]_1 in QM_2k[f]``, at each sub-step ``s``: the constant coefficient
        ``b_i - margin - extra w^2 - a_i^T p_s(u)`` must be at least ``h_QM(R_s(w)^T a_i)``.
        With ``w`` fixed ``p_s = M_s(w) v_hat``, so this is ``G v_hat <= h`` with rows
        ``a_i^T M_s(w)`` and ``h = b_i - margin - extra w^2 - h_QM(R_s(w)^T a_i)``, built from the
        program's own polynomials ``R_s``, ``p_s``, margins and quadratic module. (The disk
        ``|v_hat| <= v_limit`` is the remaining constraint of ``G``.)
        """
        if region.n_faces != self.n_faces:
            raise ValueError(f"program compiled for {self.n_faces} faces, region has {region.n_faces}")
        A, b = region.A, region.b
        rows = self._point_steps
        h_qm = self.qm_support(np.concatenate([A @ R for (_, R, _, _) in rows])).reshape(len(rows), -1)
        out: dict[int, tuple[list, list]] = {w: ([], []) for w in SCREW_W_VALUES}
        for (w, _, M_w, offset), h_i in zip(rows, h_qm, strict=True):
            out[w][0].append(A @ M_w)
            out[w][1].append(b - offset - h_i)
        return {w: (np.concatenate(G), np.concatenate(h)) for w, (G, h) in out.items()}
