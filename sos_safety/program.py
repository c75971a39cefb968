"""Compile a conic program once, write numbers per solve, solve with Clarabel.

Clarabel solves ``min 1/2 x^T P x + q^T x  s.t.  A x + s = b, s in K``. A :class:`ConicBuilder`
collects the rows of ``A`` as triplets, each either a constant or ``coef * params[k]`` for a
parameter ``k`` (face normals, say), and :meth:`ConicBuilder.compile` fixes the sparsity pattern.
Per solve, :class:`CompiledProgram` computes the CSC data as ``base + S @ params`` (one sparse
mat-vec), updates a persistent Clarabel solver in place and solves. Presolve and chordal
decomposition are off because Clarabel refuses in-place updates with either enabled.

PSD blocks use Clarabel's ``PSDTriangleConeT`` layout: the upper triangle stacked column by
column, off-diagonal entries scaled by ``sqrt(2)``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import clarabel
import numpy as np
import scipy.sparse as sp

logger = logging.getLogger(__name__)

SQRT2 = math.sqrt(2.0)
#: Clarabel statuses whose iterate we use; "AlmostSolved" is accepted because every command is
#: re-checked by the independent geometric certificate anyway.
ACCEPTED_STATUSES = ("Solved", "AlmostSolved")


def svec_pairs(n: int) -> list[tuple[int, int]]:
    """``(r, c)`` with ``r <= c`` in Clarabel's PSD-triangle order."""
    return [(r, c) for c in range(n) for r in range(c + 1)]


def svec_scale(r: int, c: int) -> float:
    return 1.0 if r == c else SQRT2


def smat(vec: np.ndarray, n: int) -> np.ndarray:
    """Inverse of the PSD-triangle vectorization."""
    M = np.zeros((n, n))
    for k, (r, c) in enumerate(svec_pairs(n)):
        M[r, c] = M[c, r] = vec[k] / svec_scale(r, c)
    return M


class ConicBuilder:
    """Accumulates variables, rows, cones and (parametric) entries of a conic program."""

    def __init__(self) -> None:
        self.n_vars = 0
        self.n_rows = 0
        self.cones: list[object] = []
        self._rows: list[np.ndarray] = []
        self._cols: list[np.ndarray] = []
        self._vals: list[np.ndarray] = []
        self._params: list[np.ndarray] = []
        self.b = np.zeros(0)

    def variables(self, n: int) -> int:
        """Reserve ``n`` variables; returns the offset of the first."""
        start = self.n_vars
        self.n_vars += n
        return start

    def rows(self, cone: str, n: int) -> int:
        """Append a block of ``n`` rows in one cone (``"zero"``, ``"nonneg"``, ``"psd"`` with
        ``n = side * (side + 1) / 2``); returns the first row."""
        if n <= 0:
            raise ValueError("a cone block needs at least one row")
        if cone == "zero":
            self.cones.append(clarabel.ZeroConeT(n))
        elif cone == "nonneg":
            self.cones.append(clarabel.NonnegativeConeT(n))
        elif cone == "psd":
            side = int(round((math.sqrt(8 * n + 1) - 1) / 2))
            if side * (side + 1) // 2 != n:
                raise ValueError(f"{n} rows is not a triangle number")
            self.cones.append(clarabel.PSDTriangleConeT(side))
        else:
            raise ValueError(f"unknown cone {cone!r}")
        start = self.n_rows
        self.n_rows += n
        self.b = np.concatenate([self.b, np.zeros(n)])
        return start

    def entries(self, rows, cols, vals, params=None) -> None:
        """Add ``A[rows, cols] += vals`` (times ``p[params]`` where ``params >= 0``)."""
        rows = np.atleast_1d(np.asarray(rows, dtype=np.int64))
        cols = np.broadcast_to(np.asarray(cols, dtype=np.int64), rows.shape)
        vals = np.broadcast_to(np.asarray(vals, dtype=float), rows.shape)
        par = (
            np.full(rows.shape, -1, np.int64)
            if params is None
            else np.broadcast_to(np.asarray(params, dtype=np.int64), rows.shape)
        )
        self._rows.append(rows.copy())
        self._cols.append(cols.copy())
        self._vals.append(vals.copy())
        self._params.append(par.copy())

    def psd_identity(self, var_start: int, side: int) -> None:
        """Rows ``s = x[var_start : var_start + side(side+1)/2] in PSD`` (a Gram matrix)."""
        n = side * (side + 1) // 2
        if side == 1:
            row = self.rows("nonneg", 1)
        else:
            row = self.rows("psd", n)
        self.entries(np.arange(row, row + n), np.arange(var_start, var_start + n), -1.0)

    def compile(self, n_params: int, equilibrate: bool = False) -> CompiledProgram:
        """The program with its parameter map; ``equilibrate``: see :class:`CompiledProgram`."""
        rows = np.concatenate(self._rows) if self._rows else np.zeros(0, np.int64)
        cols = np.concatenate(self._cols) if self._cols else np.zeros(0, np.int64)
        vals = np.concatenate(self._vals) if self._vals else np.zeros(0)
        pars = np.concatenate(self._params) if self._params else np.zeros(0, np.int64)
        # Coalesce duplicates into CSC order: position of each triplet in the data array.
        key = cols * self.n_rows + rows
        uniq, pos = np.unique(key, return_inverse=True)
        u_cols, u_rows = np.divmod(uniq, self.n_rows)
        indptr = np.zeros(self.n_vars + 1, np.int64)
        np.add.at(indptr, u_cols + 1, 1)
        indptr = np.cumsum(indptr)
        const = pars < 0
        base = np.bincount(pos[const], weights=vals[const], minlength=uniq.size)
        S = sp.csr_matrix((vals[~const], (pos[~const], pars[~const])), shape=(uniq.size, max(n_params, 1)))
        return CompiledProgram(
            n_vars=self.n_vars,
            n_rows=self.n_rows,
            indices=u_rows.astype(np.int64),
            indptr=indptr,
            base=base,
            S=S,
            b=self.b.copy(),
            cones=list(self.cones),
            equilibrate=equilibrate,
        )


@dataclass
class ConicResult:
    x: np.ndarray
    z: np.ndarray
    status: str
    objective: float
    dual_objective: float
    iterations: int
    solver_time: float

    @property
    def ok(self) -> bool:
        return self.status in ACCEPTED_STATUSES


class CompiledProgram:
    """A conic program with fixed sparsity; only numbers change between solves.

    Every solve depends on its own data alone, never on what was solved before (else closed
    loops would not repeat across processes and runs). Clarabel computes its equilibration (a
    Ruiz scaling) once, on the data a solver is built with, and scales every later update by it.
    So with ``equilibrate=False`` one solver is built and then updated in place (fast: the
    relaxations of closed-form shapes, solved every control step, whose data is well scaled);
    with ``equilibrate=True`` a solver is built on each solve's own data (for badly scaled data:
    a general polynomial shape's Gram blocks carry its coefficients, about 1e7 for a superellipse
    3 cm across, whose programs stall unequilibrated).
    """

    def __init__(self, *, n_vars, n_rows, indices, indptr, base, S, b, cones, equilibrate: bool = False):
        self.n_vars, self.n_rows = n_vars, n_rows
        self.indices, self.indptr = indices, indptr
        self.base, self.S, self.b0 = base, S, b
        self.cones = cones
        self.equilibrate = equilibrate
        self.P = sp.csc_matrix((n_vars, n_vars))
        self._solver: clarabel.DefaultSolver | None = None
        #: Clarabel settings applied on top of :meth:`settings` (set before the first solve;
        #: ``equilibrate_enable`` is :attr:`equilibrate`'s).
        self.settings_overrides: dict = {}

    def a_data(self, params: np.ndarray | None) -> np.ndarray:
        if params is None or self.S.nnz == 0:
            return self.base.copy()
        return self.base + self.S @ params

    def matrix(self, params: np.ndarray | None = None) -> sp.csc_matrix:
        return sp.csc_matrix((self.a_data(params), self.indices, self.indptr), shape=(self.n_rows, self.n_vars))

    @staticmethod
    def settings(**overrides) -> clarabel.DefaultSettings:
        st = clarabel.DefaultSettings()
        st.verbose = False
        st.presolve_enable = False
        st.chordal_decomposition_enable = False
        st.input_sparse_dropzeros = False
        for k, v in overrides.items():
            setattr(st, k, v)
        return st

    def solve(self, q: np.ndarray, b: np.ndarray, params: np.ndarray | None = None) -> ConicResult:
        data = self.a_data(params)
        if self._solver is None or self.equilibrate:
            A = sp.csc_matrix((data, self.indices, self.indptr), shape=(self.n_rows, self.n_vars))
            settings = self.settings(**{**self.settings_overrides, "equilibrate_enable": self.equilibrate})
            self._solver = clarabel.DefaultSolver(self.P, q, A, b, self.cones, settings)
        else:
            self._solver.update(q=q, b=b, A=data)
        sol = self._solver.solve()
        return ConicResult(
            x=np.asarray(sol.x),
            z=np.asarray(sol.z),
            status=str(sol.status),
            objective=float(sol.obj_val),
            dual_objective=float(sol.obj_val_dual),
            iterations=int(sol.iterations),
            solver_time=float(sol.solve_time),
        )
