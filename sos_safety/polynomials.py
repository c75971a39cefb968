"""Sparse multivariate polynomials with real coefficients and monomial bases.

A polynomial in ``n`` variables is a mapping from exponent tuples ``alpha`` to coefficients
``p_alpha``, so that ``p(x) = sum_alpha p_alpha x^alpha``. Only what the certificate and moment
builders need is implemented; these objects are used when a program's structure is built, never
in the per-step hot path.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from .exceptions import GeometryError

Exponent = tuple[int, ...]


def monomial_exponents(n_vars: int, degree: int) -> list[Exponent]:
    """All exponents of ``[x]_degree`` in graded lexicographic order (1, x1, x2, ..., x1^2, ...)."""
    out: list[Exponent] = []
    for d in range(degree + 1):
        # Compositions of d into n_vars parts, lexicographically descending on x1.
        for combo in itertools.combinations_with_replacement(range(n_vars), d):
            e = [0] * n_vars
            for i in combo:
                e[i] += 1
            out.append(tuple(e))
    return out


class Polynomial:
    """A real polynomial ``sum_alpha coef[alpha] * x^alpha`` in ``n_vars`` variables."""

    __slots__ = ("n_vars", "terms")

    def __init__(self, terms: Mapping[Sequence[int], float], n_vars: int | None = None):
        items = [(tuple(int(k) for k in e), float(c)) for e, c in terms.items()]
        if n_vars is None:
            if not items:
                raise GeometryError("cannot infer the number of variables of an empty polynomial")
            n_vars = len(items[0][0])
        clean: dict[Exponent, float] = {}
        for e, c in items:
            if len(e) != n_vars or any(k < 0 for k in e):
                raise GeometryError(f"bad exponent {e} for a polynomial in {n_vars} variables")
            if not np.isfinite(c):
                raise GeometryError(f"non-finite coefficient {c} for monomial {e}")
            if c != 0.0:
                clean[e] = clean.get(e, 0.0) + c
        self.n_vars = n_vars
        self.terms = clean

    # construction helpers -------------------------------------------------------------------
    @classmethod
    def constant(cls, c: float, n_vars: int) -> Polynomial:
        return cls({(0,) * n_vars: c}, n_vars)

    @classmethod
    def variable(cls, i: int, n_vars: int) -> Polynomial:
        e = [0] * n_vars
        e[i] = 1
        return cls({tuple(e): 1.0}, n_vars)

    @classmethod
    def linear(cls, c0: float, c: Sequence[float]) -> Polynomial:
        """``c0 + c^T x``."""
        n = len(c)
        terms: dict[Exponent, float] = {(0,) * n: float(c0)}
        for i, ci in enumerate(c):
            e = [0] * n
            e[i] = 1
            terms[tuple(e)] = float(ci)
        return cls(terms, n)

    # algebra --------------------------------------------------------------------------------
    def _coerce(self, other: Polynomial | float) -> Polynomial:
        if isinstance(other, Polynomial):
            if other.n_vars != self.n_vars:
                raise GeometryError("polynomials in different numbers of variables")
            return other
        return Polynomial.constant(float(other), self.n_vars)

    def __add__(self, other: Polynomial | float) -> Polynomial:
        other = self._coerce(other)
        terms = dict(self.terms)
        for e, c in other.terms.items():
            terms[e] = terms.get(e, 0.0) + c
        return Polynomial(terms, self.n_vars)

    __radd__ = __add__

    def __neg__(self) -> Polynomial:
        return Polynomial({e: -c for e, c in self.terms.items()}, self.n_vars)

    def __sub__(self, other: Polynomial | float) -> Polynomial:
        return self + (-self._coerce(other))

    def __rsub__(self, other: float) -> Polynomial:
        return self._coerce(other) - self

    def __mul__(self, other: Polynomial | float) -> Polynomial:
        if not isinstance(other, Polynomial):
            return Polynomial({e: c * float(other) for e, c in self.terms.items()}, self.n_vars)
        other = self._coerce(other)
        terms: dict[Exponent, float] = {}
        for e1, c1 in self.terms.items():
            for e2, c2 in other.terms.items():
                e = tuple(a + b for a, b in zip(e1, e2, strict=True))
                terms[e] = terms.get(e, 0.0) + c1 * c2
        return Polynomial(terms, self.n_vars)

    __rmul__ = __mul__

    # queries --------------------------------------------------------------------------------
    @property
    def degree(self) -> int:
        return max((sum(e) for e in self.terms), default=0)

    def coefficient(self, e: Sequence[int]) -> float:
        return self.terms.get(tuple(e), 0.0)

    def map_exponents(self, reduce: Callable[[Exponent], Exponent]) -> Polynomial:
        """The polynomial with every monomial ``x^e`` replaced by ``x^reduce(e)``.

        Used to work modulo an ideal whose normal form is a monomial map, e.g. ``w^3 = w``.
        """
        terms: dict[Exponent, float] = {}
        for e, c in self.terms.items():
            r = reduce(e)
            terms[r] = terms.get(r, 0.0) + c
        return Polynomial(terms, self.n_vars)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Evaluate at points ``x`` of shape ``(n_vars,)`` or ``(N, n_vars)``."""
        x = np.asarray(x, dtype=float)
        single = x.ndim == 1
        pts = np.atleast_2d(x)
        if pts.shape[1] != self.n_vars:
            raise GeometryError(f"expected points with {self.n_vars} coordinates, got {pts.shape}")
        out = np.zeros(pts.shape[0])
        for e, c in self.terms.items():
            out += c * np.prod(pts ** np.asarray(e), axis=1)
        return out[0] if single else out

    def coefficients(self, basis: Sequence[Exponent]) -> np.ndarray:
        """``coef(p)`` on a monomial basis; raises if ``p`` has a monomial outside it."""
        index = {e: i for i, e in enumerate(basis)}
        out = np.zeros(len(basis))
        for e, c in self.terms.items():
            if e not in index:
                raise GeometryError(f"monomial {e} is not in the basis")
            out[index[e]] = c
        return out

    def __repr__(self) -> str:
        body = " + ".join(f"{c:g}*x^{e}" for e, c in sorted(self.terms.items()))
        return f"Polynomial({body or '0'})"
