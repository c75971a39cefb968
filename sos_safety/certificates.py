"""Sums-of-squares containment certificates (paper Sec. III-B and III-C.1).

The robot ``A = {x : f_j(x) >= 0}`` stays in the face ``{b_i - a_i^T z >= 0}`` of the free
region after the step iff the face polynomial written in the frame ``{b'}`` after the step,

    c_{B_i}(u)^T [x]_1 = (b_i - a_i^T p(u)) - (R(u)^T a_i)^T x,

is nonnegative on ``A``. It is certified by membership in the truncated quadratic module

    QM_2k[f] = { sigma_0 + sum_j f_j sigma_j : sigma_j SOS, deg sigma_j <= 2k - deg f_j },

written as linear equations between the coefficients and Gram matrices of the multipliers.
:class:`QuadraticModule` holds that linear map for one shape; the moment relaxation and the
SOS bounds below both use it.

Since ``QM`` is a convex cone that contains the nonnegative constants, ``c_0 - d^T x`` is in
``QM_2k[f]`` iff ``c_0 >= h_QM(d) := min {gamma : gamma - d^T x in QM_2k[f]}``: a certificate
for a face reduces to one scalar bound per direction ``d = R^T a_i``. For polygons ``h_QM`` is
the support function (Farkas), for the ellipse too (S-lemma); for general sets
:class:`SOSUpperBound` computes it with one batched SDP.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np
import scipy.sparse as sp

from .geometry import Shape
from .polynomials import Exponent, Polynomial, monomial_exponents
from .program import CompiledProgram, ConicBuilder, svec_pairs, svec_scale

logger = logging.getLogger(__name__)

#: Added to interior-point SOS bounds so that residuals of order 1e-8 never make a bound unsafe.
SOS_BOUND_PAD = 1e-6


class QuadraticModule:
    """The linear map from Gram matrices to ``coef(sigma_0 + sum_j f_j sigma_j)`` for a shape.

    Attributes:
        coef_basis: x-monomials of the identity (all exponents up to the module's degree).
        blocks: ``(var_offset, side)`` of each Gram matrix inside the multiplier variables
            (``side == 1`` is a nonnegative scalar).
        n_vars: number of multiplier variables (PSD-triangle entries).
        C: sparse ``(len(coef_basis), n_vars)`` with ``coef(...) = C @ g``.
    """

    def __init__(self, shape: Shape):
        n = shape.dim
        factors = (Polynomial.constant(1.0, n),) + tuple(shape.polynomials)
        half = shape.multiplier_half_degrees
        if len(half) != len(factors):
            raise ValueError("multiplier_half_degrees must have one entry per f_j plus sigma_0")
        degree = max(2 * d + f.degree for d, f in zip(half, factors, strict=True))
        self.degree = max(degree, 1)  # face polynomials are affine in x
        self.coef_basis: list[Exponent] = monomial_exponents(n, self.degree)
        index = {e: i for i, e in enumerate(self.coef_basis)}
        rows, cols, vals = [], [], []
        self.blocks: list[tuple[int, int]] = []
        offset = 0
        for d, f in zip(half, factors, strict=True):
            basis = monomial_exponents(n, d)
            side = len(basis)
            self.blocks.append((offset, side))
            for k, (r, c) in enumerate(svec_pairs(side)):
                scale = svec_scale(r, c)
                for alpha, fa in f.terms.items():
                    beta = tuple(a + br + bc for a, br, bc in zip(alpha, basis[r], basis[c], strict=True))
                    rows.append(index[beta])
                    cols.append(offset + k)
                    vals.append(scale * fa)
            offset += side * (side + 1) // 2
        self.n_vars = offset
        self.C = sp.coo_matrix((vals, (rows, cols)), shape=(len(self.coef_basis), offset)).tocsr()
        self.C.sum_duplicates()

    def add_gram_cones(self, builder: ConicBuilder, var_start: int) -> None:
        """Constrain every Gram block of one copy of the multipliers to its cone."""
        for off, side in self.blocks:
            builder.psd_identity(var_start + off, side)


class SOSUpperBound:
    """``min {gamma_k : gamma_k - p_k in QM_2k[f]}`` for ``K`` polynomials at once.

    The program's matrix does not depend on the ``p_k``, only its right-hand side does, so it is
    compiled once per ``K`` and re-solved with new coefficients.
    """

    def __init__(self, shape: Shape, n_polys: int):
        self.qm = QuadraticModule(shape)
        self.n_polys = n_polys
        n_coef = len(self.qm.coef_basis)
        bld = ConicBuilder()
        gamma = bld.variables(n_polys)
        gram = bld.variables(n_polys * self.qm.n_vars)
        C = self.qm.C.tocoo()
        row0 = bld.rows("zero", n_polys * n_coef)
        for k in range(n_polys):
            r = row0 + k * n_coef
            bld.entries(r, gamma + k, 1.0)  # gamma_k on the constant monomial
            bld.entries(r + C.row, gram + k * self.qm.n_vars + C.col, -C.data)
        for k in range(n_polys):
            self.qm.add_gram_cones(bld, gram + k * self.qm.n_vars)
        self._row0 = row0
        # Equilibrated, built anew each solve: the data scale with the shape's size.
        self._program: CompiledProgram = bld.compile(0, equilibrate=True)
        self._q = np.zeros(bld.n_vars)
        self._q[gamma : gamma + n_polys] = 1.0

    def solve(self, coefficients: np.ndarray) -> np.ndarray:
        """Bounds for ``p_k`` given by rows of ``coefficients`` on ``qm.coef_basis``.

        Returns ``gamma_k + SOS_BOUND_PAD``, or ``inf`` where no certificate was found.
        """
        coefficients = np.asarray(coefficients, dtype=float)
        b = self._program.b0.copy()
        n = coefficients.size
        b[self._row0 : self._row0 + n] = coefficients.reshape(-1)
        res = self._program.solve(self._q, b)
        if not res.ok:
            logger.warning("SOS bound program ended with status %s", res.status)
            return np.full(self.n_polys, np.inf)
        return res.x[: self.n_polys] + SOS_BOUND_PAD


def sos_upper_bounds(shape: Shape, polys: Sequence[Polynomial]) -> np.ndarray:
    """SOS upper bounds of each polynomial over ``shape`` (``inf`` where none is certified)."""
    qm_basis = QuadraticModule(shape).coef_basis
    coefs = np.stack([p.coefficients(qm_basis) for p in polys])
    return SOSUpperBound(shape, len(polys)).solve(coefs)


def has_closed_form_support(shape: Shape) -> bool:
    """Whether ``shape.support`` is a closed form (polygons, ellipses, boxes, ellipsoids, ...);
    a general polynomial set has none, and its bounds come from SOS programs."""
    return shape.support(np.zeros((1, shape.dim))) is not None


class SupportEvaluator:
    """The bound ``h(d)`` on ``max_{x in A} d^T x`` used by the certificates.

    Shapes with a closed-form support function (polygon, ellipse) use it: there the lowest-order
    quadratic-module certificate is exact. For a general set, ``h_QM`` is computed once by SOS
    programs on ``n_table`` unit directions ``d_k`` and interpolated *sublinearly*: for ``d``
    between ``d_k`` and ``d_{k+1}``, ``d = alpha d_k + beta d_{k+1}`` with ``alpha, beta >= 0``, and

        alpha (h_k - d_k^T x) + beta (h_{k+1} - d_{k+1}^T x)  in  QM_2k[f],

    so ``alpha h_k + beta h_{k+1}`` is itself a certified bound (a conic combination of two SOS
    certificates). It exceeds ``h_QM(d)`` by ``beta d_{k+1}^T (x_{k+1} - x_k)`` at most, with
    ``x_k`` the maximizers: tiny for curved boundaries, larger near flat ones (2.5e-5 m on a
    0.32 x 0.16 m quartic superellipse with 1440 directions); raise ``n_table`` to tighten.
    """

    def __init__(self, shape: Shape, n_table: int = 1440):
        self.shape = shape
        self._exact = has_closed_form_support(shape)
        if self._exact:
            return
        if shape.dim == 3:
            # No interpolation table on the sphere: each direction gets its own SOS bound (one
            # batched program per call), exact to the solver's tolerance plus SOS_BOUND_PAD.
            self._basis = QuadraticModule(shape).coef_basis
            self._programs: dict[int, SOSUpperBound] = {}
            return
        basis = QuadraticModule(shape).coef_basis
        ix, iy = basis.index((1, 0)), basis.index((0, 1))
        self._step = 2.0 * np.pi / n_table
        angles = np.arange(n_table) * self._step
        table = np.empty(n_table)
        batch = 180
        program = SOSUpperBound(shape, batch)
        for start in range(0, n_table, batch):
            a = angles[start : start + batch]
            coefs = np.zeros((batch, len(basis)))
            coefs[: a.size, ix] = np.cos(a)
            coefs[: a.size, iy] = np.sin(a)
            table[start : start + a.size] = program.solve(coefs)[: a.size]
        if not np.all(np.isfinite(table)):
            raise ValueError("SOS support bound failed for some directions of the shape")
        self._table = np.append(table, table[0])  # wrap-around

    @property
    def exact(self) -> bool:
        """True when ``h`` is the closed-form support function."""
        return self._exact

    def __call__(self, directions: np.ndarray) -> np.ndarray:
        d = np.asarray(directions, dtype=float)
        if self._exact:
            return self.shape.support(d)
        if self.shape.dim == 3:
            return self._sos_bounds(d)
        phi = np.mod(np.arctan2(d[..., 1], d[..., 0]), 2.0 * np.pi)
        k = np.minimum((phi // self._step).astype(np.int64), self._table.size - 2)
        t = phi - k * self._step
        norm = np.hypot(d[..., 0], d[..., 1])
        s = np.sin(self._step)
        alpha = norm * np.sin(self._step - t) / s
        beta = norm * np.sin(t) / s
        return alpha * self._table[k] + beta * self._table[k + 1]

    def _sos_bounds(self, d: np.ndarray) -> np.ndarray:
        flat = d.reshape(-1, 3)
        k = flat.shape[0]
        program = self._programs.get(k)
        if program is None:
            program = self._programs[k] = SOSUpperBound(self.shape, k)
        coefs = np.zeros((k, len(self._basis)))
        for j, e in enumerate(((1, 0, 0), (0, 1, 0), (0, 0, 1))):
            coefs[:, self._basis.index(e)] = flat[:, j]
        return program.solve(coefs).reshape(d.shape[:-1])


def support_evaluator(shape: Shape) -> SupportEvaluator:
    """The shape's :class:`SupportEvaluator`, built once and kept on the shape (the SOS table of a
    general set costs about a second)."""
    cached = shape.__dict__.get("_support_evaluator")
    if cached is None:
        cached = shape.__dict__["_support_evaluator"] = SupportEvaluator(shape)
    return cached
