"""The moment relaxation of the 3D certified tracking problem, in six variables, on Clarabel.

    min_y  L_y(J)   s.t.  y_0 = 1,  M_B[y] >= 0,  speed limit,
                          L_y(C_i (x) z z^T) >= 0   for every face i

over moments ``y`` taken modulo the real radical of the screw constraint
(:mod:`sos_safety.screw_ideal`), so the screw equality holds identically.

Change of variables that keeps it small. On the screw variety ``M(omega_hat)`` is invertible
(singular values ``theta`` along the axis and ``2 sin(theta / 2)`` across it) and its inverse is
a polynomial of degree 2 (:func:`inverse_translation_polynomials`), so the relaxation is posed in
``(omega_hat, p)`` with ``p = M v_hat`` the translation itself and ``v_hat = N(omega_hat) p``. Then
``J = (p - p_r)^T Q_p (p - p_r) + e_R^T Q_R e_R`` has no mixed monomials and the face
certificates are affine in ``p``. The only coupling is the speed limit ``|N p| <= v_limit``,
whose square reduces modulo the ideal to degree 2 in ``omega_hat`` (its normal form is
``|p|^2 (|w|^2 / (4 sin^2(theta/2)) + (1 - |w|^2) / theta^2) + (w . p)^2 (1/theta^2 - 1/(4 sin^2(theta/2)))``).
So the moment matrix is indexed by ``B = [omega]_2 + p + omega (x) p`` (22 rows, against 40
for ``[omega]_2 (x) (1, v)`` in ``(omega_hat, v_hat)`` and 84 for the dense order-3 basis in six
variables; Clarabel's cost grows with the cube of the PSD triangle size) and the localizing
matrices by ``z = (1, omega)``. Every entry is a moment the moment matrix already holds.

Face certificates, by the shape's quadratic module:

* polyhedra (Farkas, exact): ``C_i = b_i - a_i^T (R s_k + p) >= 0`` for every vertex ``s_k``
  (or the vertices the caller keeps per face: ``n_vertices`` slots, ``a_i s_k^T`` a parameter);
* ellipsoids (S-lemma, exact): ``c_0 >= |E R^T a_i|`` with ``c_0 = b_i - a_i^T p``, as the PSD
  arrow matrix ``C_i = [[c_0, e^T], [e, c_0 I]]``, ``e = E R^T a_i``;
* general sets: ``L_y(c_{B_i}) in QM_2k[f]`` by Gram matrices (the paper's averaged form).

The speed limit enters as ``L_y(v_limit^2 - |N p|^2) >= 0`` and the arrow matrix of
``|N p| <= v_limit``. A PSD polynomial matrix times ``z z^T`` stays PSD on the variety, so every
constraint is valid: the optimal value is a lower bound on the certified problem. The bound the
controller uses is :meth:`SpatialMomentProgram.dual_bound`, weak duality for the solver's dual
vector with its residual bounded on ``G``, so it holds whatever the solver's accuracy.
:class:`SpatialMomentProgram` builds the structure once per (robot, config, number of faces,
vertex slots); face normals, offsets and the products ``a_i s_k^T`` enter as parameters, the
reference and weights through the cost vector.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .certificates import QuadraticModule
from .geometry import Polytope, Shape
from .geometry3d import Ellipsoid, Polyhedron, Pose3D
from .kinematics3d import inverse_translation_polynomials, screw_polynomials3
from .moment_relaxation import TrackingCost
from .polynomials import Exponent, Polynomial, monomial_exponents
from .program import CompiledProgram, ConicBuilder, svec_pairs, svec_scale
from .screw_ideal import N_VARS, ScrewIdeal


@dataclass
class SpatialMomentSolution:
    status: str  # Clarabel status
    bound: float  # a lower bound on the certified problem's J (see SpatialMomentProgram.dual_bound)
    omega: np.ndarray  # L_y(omega_hat)
    p: np.ndarray  # L_y(p), the mean translation
    second: np.ndarray  # L_y(omega_hat omega_hat^T), 3x3
    rank: int  # numerical rank of M_B[y*]
    solver_time: float
    iterations: int
    #: ``True`` when ``bound`` is the dual bound that holds whatever the solver's accuracy;
    #: ``False`` (general shapes, with Gram variables): the smaller of Clarabel's two values.
    rigorous: bool = False


def _unit(i: int) -> Exponent:
    e = [0] * N_VARS
    e[i] = 1
    return tuple(e)


def _add(a: Exponent, b: Exponent) -> Exponent:
    return tuple(x + y for x, y in zip(a, b, strict=True))


class SpatialMomentProgram(TrackingCost):
    """Compiled relaxation for one robot, configuration, motion mode and number of faces."""

    def __init__(self, robot: Shape, config, n_faces: int, margin: float, planar: bool, n_vertices: int | None = None):
        """``n_vertices`` (polyhedra): vertex certificates per face, the vertices chosen per solve
        (``solve(..., vertices=)``); ``None``: every vertex of the robot."""
        self.config, self.n_faces = config, n_faces
        self.robot = robot
        if isinstance(robot, Polyhedron):
            n_all = robot.vertices.shape[0]
            self.n_vertices = n_all if n_vertices is None else int(n_vertices)
            if not 1 <= self.n_vertices <= n_all:
                raise ValueError(f"n_vertices must be in [1, {n_all}], got {n_vertices}")
        else:
            self.n_vertices = None
        ideal = self.ideal = ScrewIdeal(planar)
        self._index: dict[Exponent, int] = {}
        omega_basis = [
            e for e in monomial_exponents(N_VARS, 2) if all(e[i] == 0 for i in range(3, 6)) and ideal.is_standard(e)
        ]
        self.z = [e for e in omega_basis if sum(e) <= 1]
        p_units = [_unit(i) for i in ideal.free_v]  # the p variables sit where v_hat did
        self.B = omega_basis + p_units + [_add(e, f) for f in p_units for e in self.z[1:]]
        # config.localize_branches: face certificates times z z^T (tighter) or alone (smaller).
        z_faces = self.z if config.localize_branches else self.z[:1]
        theta, v_limit = config.theta, config.v_limit
        R, _ = screw_polynomials3(theta)
        R = [[ideal.reduce(r) for r in row] for row in R]
        p = [Polynomial.variable(3 + i, N_VARS) for i in range(3)]
        one = Polynomial.constant(1.0, N_VARS)
        zero_poly = Polynomial.constant(0.0, N_VARS)

        bld = ConicBuilder()
        rows: list[tuple[str, list]] = []  # (cone, [ {param: Polynomial} per row ])

        # PSD blocks given as square matrices of {param: Polynomial} (param -1: constant).
        def psd_block(entries):
            side = len(entries)
            rows.append(
                ("psd", [entries[r][c] for r, c in svec_pairs(side)], [svec_scale(r, c) for r, c in svec_pairs(side)])
            )

        def monomial(e: Exponent) -> Polynomial:
            return Polynomial({e: 1.0}, N_VARS)

        def localize(g: dict, basis):
            return [[{k: q * monomial(_add(a, b)) for k, q in g.items()} for b in basis] for a in basis]

        psd_block([[{-1: monomial(_add(a, b))} for b in self.B] for a in self.B])
        # Speed limit |v_hat| = |N p| <= v_limit: the scalar and the arrow matrix.
        N = inverse_translation_polynomials(theta)
        v = [sum((N[i][j] * p[j] for j in range(3)), zero_poly) for i in range(3)]
        v = [ideal.reduce(q) for q in v]
        speed = ideal.reduce(v_limit**2 * one - sum((q * q for q in v), zero_poly))
        rows.append(("nonneg", [{-1: speed}], [1.0]))
        zero: dict = {}
        vl = {-1: v_limit * one}
        psd_block(
            [
                [vl, *[{-1: q} for q in v]],
                *[[{-1: v[l]}] + [vl if l == m else zero for m in range(3)] for l in range(3)],
            ]
        )

        # Parameters: a_i (3 each), then b_i, then (polyhedra) W_ik = a_i s_k^T (9 each) for the
        # vertex s_k in slot k of face i, so that the vertices can change between solves.
        n_slots = self.n_vertices or 0
        n_par = 4 * n_faces + 9 * n_faces * n_slots
        gram_blocks = []
        for i in range(n_faces):
            a_par, b_par = [3 * i + j for j in range(3)], 3 * n_faces + i
            if isinstance(robot, Polyhedron):
                for k in range(n_slots):
                    w0 = 4 * n_faces + 9 * (i * n_slots + k)
                    # g_ik = b_i - margin - a_i^T p - sum_jl (a_ij s_kl) R_jl
                    g = {b_par: one, -1: -margin * one}
                    for j in range(3):
                        g[a_par[j]] = -1.0 * p[j]
                        for l in range(3):
                            g[w0 + 3 * j + l] = -1.0 * R[j][l]
                    psd_block(localize(g, z_faces))
            elif isinstance(robot, Ellipsoid):
                E = robot.semi_axes
                c0 = {b_par: one, -1: -margin * one, **{a_par[j]: -1.0 * p[j] for j in range(3)}}
                # e_l = E_l sum_j R_jl a_ij
                e = [{a_par[j]: E[l] * R[j][l] for j in range(3)} for l in range(3)]
                arrow = [[c0, *e], *[[e[l]] + [c0 if l == m else zero for m in range(3)] for l in range(3)]]
                big = [
                    [
                        {k: q * monomial(_add(za, zb)) for k, q in arrow[al][be].items()}
                        for be in range(4)
                        for zb in z_faces
                    ]
                    for al in range(4)
                    for za in z_faces
                ]
                psd_block(big)
            else:
                gram_blocks.append((a_par, b_par))
        qm = QuadraticModule(robot) if gram_blocks else None

        # ---- emit: moments first (their number is known once every row is listed) --------
        def riesz(q: Polynomial) -> dict[int, float]:
            out: dict[int, float] = {}
            for e, c in ideal.reduce(q).terms.items():
                k = self._index.setdefault(e, len(self._index))
                out[k] = out.get(k, 0.0) + c
            return out

        self._index[(0,) * N_VARS] = 0
        compiled_rows = []
        for cone, entries, scales in rows:
            compiled_rows.append((cone, [[(k, riesz(q)) for k, q in ent.items()] for ent in entries], scales))
        cost_parts = self._cost_polynomials(R, p)
        cost_riesz = {name: [[riesz(q) for q in row] for row in mat] for name, mat in cost_parts.items()}
        qm_rows = []
        if qm is not None:
            ix = [qm.coef_basis.index(tuple(1 if t == j else 0 for t in range(3))) for j in range(3)]
            i1 = qm.coef_basis.index((0, 0, 0))
            for a_par, b_par in gram_blocks:
                # coef of 1: b_i - margin - a^T L(p); coef of x_l: -sum_j a_ij L(R_jl)
                row_one = [(b_par, riesz(one)), (-1, {0: -margin}), *[(a_par[j], riesz(-1.0 * p[j])) for j in range(3)]]
                rows_x = [[(a_par[j], riesz(-1.0 * R[j][l])) for j in range(3)] for l in range(3)]
                qm_rows.append((row_one, rows_x))

        ny = self.n_y = len(self._index)
        bld.variables(ny)
        z0 = bld.rows("zero", 1)
        bld.entries(z0, 0, 1.0)
        bld.b[z0] = 1.0
        if qm is not None:
            n_coef = len(qm.coef_basis)
            gram0 = bld.variables(len(qm_rows) * qm.n_vars)
            C = qm.C.tocoo()
            for blk, (row_one, rows_x) in enumerate(qm_rows):
                r0 = bld.rows("zero", n_coef)
                for par, vec in row_one:
                    self._emit(bld, r0 + i1, vec, par, 1.0)
                for l in range(3):
                    for par, vec in rows_x[l]:
                        self._emit(bld, r0 + ix[l], vec, par, 1.0)
                bld.entries(r0 + C.row, gram0 + blk * qm.n_vars + C.col, -C.data)
            for blk in range(len(qm_rows)):
                qm.add_gram_cones(bld, gram0 + blk * qm.n_vars)
        for cone, entries, scales in compiled_rows:
            r0 = bld.rows(cone, len(entries))
            for k, (ent, scale) in enumerate(zip(entries, scales, strict=True)):
                for par, vec in ent:
                    self._emit(bld, r0 + k, vec, par, -scale)
        # General shapes' Gram blocks carry coefficients that scale with the shape (see
        # CompiledProgram): equilibrated, the closed-form shapes' programs not.
        self.program: CompiledProgram = bld.compile(n_par, equilibrate=qm is not None)
        self._prepare_dual_bound(qm is None, theta * v_limit)

        def dense(d: dict[int, float]) -> np.ndarray:
            out = np.zeros(ny)
            for k, c in d.items():
                out[k] += c
            return out

        self._P = np.stack([dense(d[0]) for d in cost_riesz["P"]])
        self._PP = np.stack([[dense(d) for d in row] for row in cost_riesz["PP"]])
        self._Rv = np.stack([dense(d[0]) for d in cost_riesz["R"]])
        self._RR = np.stack([[dense(d) for d in row] for row in cost_riesz["RR"]])
        self._e0 = dense({0: 1.0})
        self._omega = [self._index.get(_unit(i), -1) for i in range(3)]
        self._p = [self._index.get(_unit(i), -1) for i in range(3, 6)]
        second = [[riesz(monomial(_add(_unit(i), _unit(j)))) for j in range(3)] for i in range(3)]
        mm = [[riesz(monomial(_add(a, b))) for b in self.B] for a in self.B]
        # L_y(omega omega^T) and M_B[y] as (entries x n_y) matrices: one product per solve.
        self._second = np.stack([dense(d) for row in second for d in row])
        self._mm = np.stack([dense(d) for row in mm for d in row])

    @staticmethod
    def _emit(bld: ConicBuilder, row: int, vec: dict[int, float], par: int, sign: float) -> None:
        if not vec:
            return
        cols = np.fromiter(vec.keys(), dtype=np.int64)
        vals = sign * np.fromiter(vec.values(), dtype=float)
        bld.entries(np.full(cols.size, row), cols, vals, None if par < 0 else par)

    @staticmethod
    def _cost_polynomials(R, p) -> dict[str, list[list[Polynomial]]]:
        vecR = [R[i][j] for j in range(3) for i in range(3)]  # column-major vec R
        return {
            "P": [[q] for q in p],
            "PP": [[pi * pj for pj in p] for pi in p],
            "R": [[r] for r in vecR],
            "RR": [[ri * rj for rj in vecR] for ri in vecR],
        }

    def _prepare_dual_bound(self, moments_only: bool, p_max: float) -> None:
        """Data of :meth:`dual_bound`: the cone layout and ``X_k >= |x_k|`` on ``G``.

        The variables are the moments of the standard monomials ``omega^a p^b``; at a point of
        the variety ``|omega_j| <= 1`` and ``|p_j| <= |p| = |M v_hat| <= theta v_limit`` (the
        singular values of ``M`` are ``theta`` and ``2 sin(theta / 2) <= theta``), so
        ``|omega^a p^b| <= (theta v_limit)^|b|``. Gram variables (general shapes) have no such
        bound, so those programs keep the solver's values."""
        self._rigorous = moments_only and self.program.n_vars == self.n_y
        x_max = np.ones(self.n_y)
        for e, k in self._index.items():
            x_max[k] = p_max ** sum(e[3:6])
        self._x_max = x_max
        self._entry_cols = np.repeat(np.arange(self.program.n_vars), np.diff(self.program.indptr))
        self._dual_cones: list[tuple[int, int]] = []  # (start, dim) of the rows where z must be >= 0
        psd: dict[int, list[int]] = {}
        row = 0
        for cone in self.program.cones:
            name, dim = type(cone).__name__, int(cone.dim)
            if name.startswith("PSD") or name.startswith("PyPSD"):
                psd.setdefault(dim, []).append(row)
                row += dim * (dim + 1) // 2
            elif name.startswith("Nonnegative"):
                self._dual_cones.append((row, dim))
                row += dim
            elif name.startswith("Zero"):
                row += dim  # the dual of {0} is free
            else:  # pragma: no cover - the builder emits only these three
                raise TypeError(f"unexpected cone {name}")
        # PSD blocks of one side, gathered for one batched eigendecomposition: z[rows] -> smat.
        self._psd = []
        for side, starts in psd.items():
            pairs = svec_pairs(side)
            tri = np.array(starts)[:, None] + np.arange(len(pairs))[None, :]
            r_idx = np.array([r for r, _ in pairs])
            c_idx = np.array([c for _, c in pairs])
            scale = np.array([svec_scale(r, c) for r, c in pairs])
            self._psd.append((side, tri, r_idx, c_idx, scale))

    def dual_bound(self, q: np.ndarray, a_data: np.ndarray, z: np.ndarray) -> float:
        """A lower bound on ``J`` over ``G`` from any dual vector ``z``, valid whatever the
        solver's accuracy (``a_data``: the CSC data of ``A`` for this solve's parameters).

        For the program ``min q^T x  s.t.  A x + s = b, s in K`` and a point ``u`` of ``G``, its
        moment vector ``x(u)`` (the monomials at ``u``) is feasible with ``s(u) in K`` (moment
        and localizing matrices of a point are PSD) and ``q^T x(u) = J(u)``. For ``z`` projected
        onto ``K* = K`` (the rows of the zero cone free) and ``r = q + A^T z``,
        ``J(u) = r^T x(u) + z^T s(u) - b^T z >= -b^T z - sum_k |r_k| X_k``. The last term covers
        the solver's dual infeasibility. Rounding (of the projection and of these sums) is
        allowed for by ``8 (nnz + m) eps`` times the magnitudes of the terms, the usual ``n eps``
        bound on a sum of ``n`` terms with a factor of 8 to spare."""
        if not self._rigorous or not np.all(np.isfinite(z)):
            return math.nan
        z = z.copy()
        for start, dim in self._dual_cones:
            np.maximum(z[start : start + dim], 0.0, out=z[start : start + dim])
        for side, tri, r_idx, c_idx, scale in self._psd:
            Z = np.zeros((tri.shape[0], side, side))
            vals = z[tri] / scale
            Z[:, r_idx, c_idx] = vals
            Z[:, c_idx, r_idx] = vals
            lam, V = np.linalg.eigh(Z)
            Zp = (V * np.maximum(lam, 0.0)[:, None, :]) @ V.transpose(0, 2, 1)
            z[tri] = Zp[:, r_idx, c_idx] * scale
        rows, cols, n = self.program.indices, self._entry_cols, self.program.n_vars
        r = q + np.bincount(cols, weights=a_data * z[rows], minlength=n)
        b = self.program.b0
        size = abs(b) @ abs(z) + (abs(q) + np.bincount(cols, weights=abs(a_data * z[rows]), minlength=n)) @ self._x_max
        rounding = 8.0 * np.finfo(float).eps * (len(rows) + len(z)) * size
        return float(-(b @ z) - abs(r) @ self._x_max - rounding)

    def parameters(self, region: Polytope, vertices: np.ndarray | None = None) -> np.ndarray:
        """The program's parameters for ``region`` and (polyhedra) the vertex indices
        ``vertices`` ``(n_faces, n_vertices)`` certified on each face (``None``: all, in order)."""
        if region.n_faces != self.n_faces:
            raise ValueError(f"program compiled for {self.n_faces} faces, region has {region.n_faces}")
        parts = [region.A.reshape(-1), region.b]
        if self.n_vertices is not None:
            S = self.robot.vertices
            if vertices is None:
                if self.n_vertices != S.shape[0]:
                    raise ValueError(f"program certifies {self.n_vertices} vertices per face: give them")
                vertices = np.broadcast_to(np.arange(S.shape[0]), (self.n_faces, S.shape[0]))
            vertices = np.asarray(vertices)
            if vertices.shape != (self.n_faces, self.n_vertices):
                raise ValueError(f"vertices must have shape {(self.n_faces, self.n_vertices)}, got {vertices.shape}")
            parts.append((region.A[:, None, :, None] * S[vertices][:, :, None, :]).reshape(-1))
        return np.concatenate(parts)

    def solve(self, reference: Pose3D, region: Polytope, vertices: np.ndarray | None = None) -> SpatialMomentSolution:
        params = self.parameters(region, vertices)
        q = self.cost_vector(reference)
        res = self.program.solve(q, self.program.b0, params)
        y = res.x[: self.n_y]
        if self._rigorous:
            bound = self.dual_bound(q, self.program.a_data(params), res.z)
        else:  # the smaller of the primal and dual values: a lower bound to the solver's accuracy
            bound = min(res.objective, res.dual_objective) if res.ok else math.nan

        nb = len(self.B)
        M = (self._mm @ y).reshape(nb, nb)
        eig = np.linalg.eigvalsh(0.5 * (M + M.T))
        rank = int(np.sum(eig > self.config.rank_tol * max(eig[-1], 1e-300)))
        return SpatialMomentSolution(
            status=res.status,
            bound=bound,
            omega=np.array([y[k] if k >= 0 else 0.0 for k in self._omega]),
            p=np.array([y[k] if k >= 0 else 0.0 for k in self._p]),
            second=(self._second @ y).reshape(3, 3),
            rank=rank,
            solver_time=res.solver_time,
            iterations=res.iterations,
            rigorous=self._rigorous,
        )
