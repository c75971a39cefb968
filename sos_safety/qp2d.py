"""Exact minimization of a convex quadratic over a disk intersected with half-planes, in 2-D.

    minimize   f(v) = v^T H v + 2 g^T v      (H symmetric PSD, 2x2)
    subject to G v <= h,  |v| <= r

A convex program in two variables attains its minimum at a point where at most two
constraints are active, or at an extreme point of the feasible set when the minimizer is not
unique. So the optimum is among these candidates, which are enumerated in closed form:

1. the unconstrained minimizer (pseudo-inverse),
2. the minimizer of ``f`` on each line ``G_i v = h_i``,
3. the stationary points of ``f`` on the circle ``|v| = r`` (roots of a quartic in
   ``z = exp(i phi)``) and four fixed circle points (for ``f`` constant on the circle),
4. every line-line intersection and every line-circle intersection.

The feasible candidate of least ``f`` is the global minimum: no iteration, no optimality
tolerance, only a feasibility tolerance. Problems are solved in batches (the controller's three
screw branches share one call), which keeps the number of numpy calls, the real cost at this
size, small.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

_DET_TOL = 1e-14
_FIXED_PHI = np.array([0.0, 0.5 * np.pi, np.pi, 1.5 * np.pi])
_FIXED_POINTS = np.stack([np.cos(_FIXED_PHI), np.sin(_FIXED_PHI)], axis=1)
#: Newton polish of the circle's stationary angles stops once no step exceeds this (rad).
POLISH_STOP = 1e-14


def _eigvals(a: np.ndarray) -> np.ndarray:
    """Eigenvalues of a stack of finite complex matrices: numpy's LAPACK gufunc itself where
    available (``np.linalg.eigvals`` adds about 10 us of checks per call, a fifth of the circle
    step), else ``np.linalg.eigvals``. The companion matrices here are finite by construction."""
    if _EIGVALS_UFUNC is None:
        return np.linalg.eigvals(a)
    with np.errstate(invalid="ignore"):
        z = _EIGVALS_UFUNC(a, signature="D->D")
    if np.isnan(z.real).any():  # LAPACK did not converge: fail as np.linalg.eigvals does
        raise np.linalg.LinAlgError("Eigenvalues did not converge")
    return z


try:  # numpy >= 1.26 and 2.x ship it under this name; nothing depends on it otherwise
    from numpy.linalg import _umath_linalg

    _EIGVALS_UFUNC = _umath_linalg.eigvals
except (ImportError, AttributeError):  # pragma: no cover - other numpy builds
    _EIGVALS_UFUNC = None


@lru_cache(maxsize=64)
def _pairs(m: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(m, 1)


def pinv2(H: np.ndarray) -> np.ndarray:
    """Pseudo-inverses of a batch of 2x2 PSD ``H`` (closed form)."""
    a, b, d = H[..., 0, 0], H[..., 0, 1], H[..., 1, 1]
    det = a * d - b * b
    tr = a + d
    full = det > 1e-12 * tr * tr
    inv = np.empty_like(H)
    safe_det = np.where(full, det, 1.0)
    inv[..., 0, 0], inv[..., 1, 1] = d / safe_det, a / safe_det
    inv[..., 0, 1] = inv[..., 1, 0] = -b / safe_det
    # rank one: H = lambda e e^T with lambda = trace, pinv = H / lambda^2
    safe_tr = np.where(tr > 1e-300, tr, 1.0)
    rank1 = (H / (safe_tr * safe_tr)[..., None, None]) * (tr > 1e-300)[..., None, None]
    return np.where(full[..., None, None], inv, rank1)


def _pinv_solve(H: np.ndarray, g: np.ndarray) -> np.ndarray:
    """``-pinv(H) g`` for a batch of 2x2 PSD ``H`` (closed form)."""
    return -(pinv2(H) @ g[:, :, None])[:, :, 0]


def _circle_stationary(H: np.ndarray, g: np.ndarray, r: float) -> np.ndarray:
    """Angles ``(B, 4)`` (NaN where absent) of stationary points of ``f`` on the circle.

    ``f'(phi) / (2r) = r(-A1 sin 2phi + B1 cos 2phi) - g1 sin phi + g2 cos phi`` with
    ``A1 = (H11 - H22)/2``, ``B1 = H12``; times ``2 z^2`` with ``z = exp(i phi)`` this is the
    quartic ``r(B1 + i A1) z^4 + (g2 + i g1) z^3 + (g2 - i g1) z + r(B1 - i A1)``.
    """
    c4 = r * (H[:, 0, 1] + 0.5j * (H[:, 0, 0] - H[:, 1, 1]))  # r (B1 + i A1)
    c3 = g[:, 1] + 1j * g[:, 0]  # g2 + i g1
    a4 = np.abs(c4)
    scale = np.maximum(a4, np.abs(c3)) + 1e-300  # |c0| = |c4|
    # A vanishing leading coefficient sends roots to infinity, where the |z| = 1 filter drops
    # them; keep the companion matrix finite by flooring it.
    lead = np.where(a4 < 1e-13 * scale, 1e-13 * scale, c4)
    comp = np.zeros((H.shape[0], 4, 4), dtype=complex)
    comp[:, 0, 0] = -c3 / lead
    comp[:, 0, 2] = -c3.conj() / lead  # c1 = conj(c3)
    comp[:, 0, 3] = -c4.conj() / lead  # c0 = conj(c4)
    comp[:, 1, 0] = comp[:, 2, 1] = comp[:, 3, 2] = 1.0
    z = _eigvals(comp)
    phi = np.arctan2(z.imag, z.real)
    phi[np.abs(np.abs(z) - 1.0) >= 1e-4] = np.nan
    # Newton polish on f'(phi) / (2r) = Re(c4 e^{2i phi} + c3 e^{i phi}), whose derivative is
    # -Im(2 c4 e^{2i phi} + c3 e^{i phi}); one complex exponential gives every sine and cosine.
    c4, c3 = c4[:, None], c3[:, None]
    for _ in range(3):
        e = np.exp(1j * phi)
        q, p = c4 * (e * e), c3 * e
        d2 = -(2.0 * q + p).imag
        step = np.zeros(phi.shape)
        np.divide((q + p).real, d2, out=step, where=np.abs(d2) > 1e-12)
        step = np.minimum(np.maximum(step, -0.1), 0.1)
        phi = phi - step
        # Eigenvalues of simple roots are accurate to rounding: once every step is below
        # POLISH_STOP, further steps (quadratically smaller) would not move a candidate by more.
        if np.abs(step).max(initial=0.0) <= POLISH_STOP:
            break
    return phi


def candidates(
    H: np.ndarray, g: np.ndarray, G: np.ndarray, h: np.ndarray, r: float, x0: np.ndarray | None = None
) -> np.ndarray:
    """Candidate points ``(B, K, 2)`` for a batch; NaN rows are placeholders.

    Order: the unconstrained minimizer, the minimizers on the ``m`` lines, the ``2m`` line-circle
    intersections, the ``m (m - 1) / 2`` line-line intersections, the circle points.
    ``x0`` (optional, ``(B, 2)``): the unconstrained minimizers ``-pinv(H) g`` when the caller
    has them (the controller caches ``pinv(H)``, constant per screw branch).
    """
    B, m = G.shape[0], G.shape[1]
    n_pairs = m * (m - 1) // 2
    C = np.empty((B, 1 + 3 * m + n_pairs + 8, 2))
    C[:, 0] = _pinv_solve(H, g) if x0 is None else x0
    if m:
        Gx, Gy = G[..., 0], G[..., 1]
        n2 = Gx * Gx + Gy * Gy
        k = h / n2
        v0x, v0y = Gx * k, Gy * k  # foot of the perpendicular from the origin on G_i v = h_i
        inv = 1.0 / np.sqrt(n2)
        dx, dy = -Gy * inv, Gx * inv  # unit direction of the line
        Hxx, Hxy, Hyy = H[:, 0, 0, None], H[:, 0, 1, None], H[:, 1, 1, None]
        Hdx, Hdy = Hxx * dx + Hxy * dy, Hxy * dx + Hyy * dy
        dHd = dx * Hdx + dy * Hdy
        t = np.full(dHd.shape, np.nan)
        np.divide(-(Hdx * v0x + Hdy * v0y + dx * g[:, :1] + dy * g[:, 1:]), dHd, out=t, where=dHd > _DET_TOL)
        s = np.sqrt(r * r - h * k)  # NaN where the line misses the circle
        L = C[:, 1 : 1 + 3 * m].reshape(B, 3, m, 2)
        L[..., 0] = v0x[:, None]
        L[..., 1] = v0y[:, None]
        L[:, 0, :, 0] += t * dx
        L[:, 0, :, 1] += t * dy
        L[:, 1, :, 0] += s * dx
        L[:, 1, :, 1] += s * dy
        L[:, 2, :, 0] -= s * dx
        L[:, 2, :, 1] -= s * dy
        if m > 1:
            i, j = _pairs(m)
            Gix, Giy, Gjx, Gjy = Gx.take(i, axis=1), Gy.take(i, axis=1), Gx.take(j, axis=1), Gy.take(j, axis=1)
            hi, hj = h.take(i, axis=1), h.take(j, axis=1)
            det = Gix * Gjy - Giy * Gjx
            det[np.abs(det) <= _DET_TOL * np.sqrt(n2.take(i, axis=1) * n2.take(j, axis=1))] = np.nan
            P = C[:, 1 + 3 * m : 1 + 3 * m + n_pairs]
            np.divide(hi * Gjy - hj * Giy, det, out=P[..., 0])
            np.divide(Gix * hj - Gjx * hi, det, out=P[..., 1])
    phi = _circle_stationary(H, g, r)
    C[:, -8:-4, 0] = r * np.cos(phi)
    C[:, -8:-4, 1] = r * np.sin(phi)
    C[:, -4:] = r * _FIXED_POINTS
    return C


def _redundant_rows(G: np.ndarray, h: np.ndarray, r: float) -> np.ndarray:
    """``(B, m)``: rows that no point of the disk can violate, ``h_i > r |G_i|`` (with a 1e-6
    relative safety). Every candidate on such a line lies outside the disk (none is feasible)
    and every point of the disk satisfies it, so removing it changes neither the feasible
    candidates nor their order. Far faces are the rule (the disk is the reach of one control
    step): on the benchmark scenarios 2.6 of 9.2 rows per problem are kept on average."""
    return h > r * (1.0 + 1e-6) * np.sqrt(G[..., 0] * G[..., 0] + G[..., 1] * G[..., 1])


def _cutting_rows(G: np.ndarray, h: np.ndarray, redundant: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rows that are not redundant, in order; each problem is filled up to the batch's largest
    count with its own redundant rows (harmless, see :func:`_redundant_rows`)."""
    m = G.shape[1]
    keep = m - int(redundant.sum(axis=1).min(initial=m))
    if keep == m:
        return G, h
    order = np.argsort(redundant, axis=1, kind="stable")[:, :keep]  # kept rows first, in order
    return np.take_along_axis(G, order[..., None], axis=1), np.take_along_axis(h, order, axis=1)


#: Batches of at least this many problems drop their redundant rows (:func:`_redundant_rows`) and
#: are split in two by their count of kept rows when the largest count is more than twice the
#: 75th percentile (the line intersections grow with its square; one more pass costs a few
#: hundred numpy calls). Smaller batches (a single solve is 3 problems) are bound by the number
#: of numpy calls, which both would raise.
_SPLIT_MIN_BATCH = 48


def solve_qp2_batch(
    H: np.ndarray,
    g: np.ndarray,
    G: np.ndarray,
    h: np.ndarray,
    r: float,
    feas_tol: float = 0.0,
    x0: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Solve a batch: ``H (B,2,2)``, ``g (B,2)``, ``G (B,m,2)``, ``h (B,m)``.

    Returns the minimizers ``(B, 2)`` (NaN rows where infeasible) and values ``(B,)`` (``inf``
    where infeasible). ``feas_tol`` is the largest violation of ``G v <= h`` accepted; callers
    tighten ``h`` by more than that, so accepted points strictly satisfy the original bounds.
    ``x0``: optional unconstrained minimizers ``-pinv(H) g`` (see :func:`candidates`).
    """
    if G.shape[0] < _SPLIT_MIN_BATCH or not G.shape[1]:
        # small batches are bound by the number of numpy calls, not by their sizes: one pass
        return _solve_pass(H, g, G, h, r, feas_tol, x0, None)
    with np.errstate(invalid="ignore", divide="ignore"):
        redundant = _redundant_rows(G, h, r)
    kept = G.shape[1] - redundant.sum(axis=1)
    small = kept <= max(1, int(np.percentile(kept, 75)))
    if 2 * kept[small].max(initial=0) < kept.max() and small.sum() < G.shape[0]:
        # Two passes, each padded to its own largest count; every problem's result is the one it
        # gets alone (rows are only ever padded with its own redundant ones).
        v = np.empty((G.shape[0], 2))
        value = np.empty(G.shape[0])
        for part in (small, ~small):
            v[part], value[part] = _solve_pass(
                H[part], g[part], G[part], h[part], r, feas_tol, None if x0 is None else x0[part], redundant[part]
            )
        return v, value
    return _solve_pass(H, g, G, h, r, feas_tol, x0, redundant)


def _solve_pass(H, g, G, h, r, feas_tol, x0, redundant) -> tuple[np.ndarray, np.ndarray]:
    """:func:`solve_qp2_batch` in one vectorized pass, given the redundant rows (or None)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        if redundant is not None:
            G, h = _cutting_rows(G, h, redundant)
        C = candidates(H, g, G, h, r, x0)
        norms = np.hypot(C[..., 0], C[..., 1])
        # points a rounding error outside the disk are pulled onto it (the others are kept:
        # the factor is exactly 1 for them)
        C *= np.minimum(1.0, r / norms)[..., None]
        feasible = norms <= r * (1.0 + 1e-9)
        if G.shape[1]:
            # (B, m, K): reducing over the faces, a leading axis, runs along contiguous candidates
            feasible &= (G @ C.transpose(0, 2, 1) <= (h + feas_tol)[:, :, None]).all(axis=1)
        F = C @ H  # H symmetric: rows (H c)^T
        F += 2.0 * g[:, None, :]
        F *= C
        f = F[..., 0] + F[..., 1]  # c^T H c + 2 g^T c
    f = np.where(feasible, f, np.inf)
    k = np.argmin(f, axis=1)
    rows = np.arange(C.shape[0])
    value = f[rows, k]
    v = np.where(np.isfinite(value)[:, None], C[rows, k], np.nan)
    return v, value


def solve_qp2(
    H: np.ndarray, g: np.ndarray, G: np.ndarray, h: np.ndarray, r: float, feas_tol: float = 0.0
) -> tuple[np.ndarray | None, float]:
    """Single problem; ``(None, inf)`` when infeasible."""
    v, f = solve_qp2_batch(
        H[None], np.asarray(g)[None], np.asarray(G).reshape(1, -1, 2), np.asarray(h).reshape(1, -1), r, feas_tol
    )
    return (None, np.inf) if not np.isfinite(f[0]) else (v[0], float(f[0]))
