"""The moment relaxation of the certified tracking problem (paper eq. mom_relx), on Clarabel.

    min_{y, sigma}  L_y(J)
    s.t.  L_y(c_{B_i}) = coef(sigma_{i,0} + sum_j sigma_{i,j} f_j)     for every face i
          y_0 = 1,  M_l[y] >= 0,  L^{(l)}_{v_limit^2 - |v|^2}[y] >= 0,
          L_y(w^2 (w^2 - 1) u^beta) = 0  (|beta| <= 2l - 4; dropped with the radical reduction)
          Gram matrices of the sigma PSD

:class:`MomentProgram` builds this structure once per (robot, config, number of faces): the
face normals enter the constraint matrix linearly and are written per solve, the offsets go in
the right-hand side and the reference and weights in the cost vector. :func:`extract` applies
the flat-truncation test and reads the minimizer off a rank-one moment matrix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .certificates import QuadraticModule
from .certify import sampling_resolution, sweep_margin
from .geometry import Polytope, Pose2D, Shape
from .kinematics import screw_polynomials
from .moments import MomentBasis
from .polynomials import Polynomial
from .program import CompiledProgram, ConicBuilder, svec_pairs, svec_scale


def lowest_order(reduce_radical: bool) -> int:
    """``l_0 = ceil(max(deg c_B, deg g, deg J) / 2)``.

    ``deg c_B = 3`` (the ``K^2 v`` term), ``deg g = 4`` for the screw equality and ``deg J = 6``;
    modulo ``w^3 = w`` the screw equality vanishes and ``J`` has degree 4 (``w^4 -> w^2``).
    """
    return 2 if reduce_radical else 3


@dataclass
class MomentSolution:
    status: str  # Clarabel status
    bound: float  # the relaxation's optimal value J_{k,l} (a lower bound on J_k)
    u: np.ndarray  # (w, v_x, v_y) = first-order moments
    rank: int  # numerical rank of M_l[y*]
    rank_lower: int  # numerical rank of M_{l-1}[y*]
    solver_time: float
    iterations: int
    atoms: list = field(default_factory=list)  # (w_b, conditional mean v_hat, mass) per branch

    @property
    def flat_rank_one(self) -> bool:
        return self.rank == 1 and self.rank_lower == 1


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
        qm = QuadraticModule(robot)
        theta, v_limit = config.theta, config.v_limit
        n_sub = config.sweep_substeps if config.certify_sweep else 1
        base_margin = config.margin + sampling_resolution(robot)
        extra = sweep_margin(robot, v_limit, theta, n_sub) if config.certify_sweep else 0.0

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
            R, p = screw_polynomials(theta * (s + 1) / n_sub)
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
        self.program: CompiledProgram = bld.compile(3 * n_faces)
        self._ell_riesz = np.stack([mb.riesz(ell) for ell in self.ells])
        self._ell_v = np.stack([[mb.riesz(ell * Polynomial.variable(k, 3)) for k in (1, 2)] for ell in self.ells])
        self.localized = localize
        self.n_y = mb.size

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
        eig = np.linalg.eigvalsh(0.5 * (M + M.T))
        eig_low = np.linalg.eigvalsh(M[: self._n_lower, : self._n_lower])
        tol = self.config.rank_tol
        rank = int(np.sum(eig > tol * max(eig[-1], 1e-300)))
        rank_low = int(np.sum(eig_low > tol * max(eig_low[-1], 1e-300)))
        atoms = []
        if self.localized:
            for w_b, mass, Lv in zip((0, 1, -1), self._ell_riesz @ y, self._ell_v @ y, strict=True):
                if mass > 1e-6:
                    atoms.append((w_b, Lv / mass, float(mass)))
        return MomentSolution(
            status=res.status,
            bound=res.objective if res.ok else math.nan,
            u=y[self._lin].copy(),
            rank=rank,
            rank_lower=rank_low,
            solver_time=res.solver_time,
            iterations=res.iterations,
            atoms=atoms,
        )
