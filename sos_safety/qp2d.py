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


@lru_cache(maxsize=64)
def _pairs(m: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(m, 1)


def _pinv_solve(H: np.ndarray, g: np.ndarray) -> np.ndarray:
    """``-pinv(H) g`` for a batch of 2x2 PSD ``H`` (closed form)."""
    a, b, d = H[:, 0, 0], H[:, 0, 1], H[:, 1, 1]
    det = a * d - b * b
    tr = a + d
    full = det > 1e-12 * tr * tr
    inv = np.empty_like(H)
    safe_det = np.where(full, det, 1.0)
    inv[:, 0, 0], inv[:, 1, 1] = d / safe_det, a / safe_det
    inv[:, 0, 1] = inv[:, 1, 0] = -b / safe_det
    # rank one: H = lambda e e^T with lambda = trace, pinv = H / lambda^2
    safe_tr = np.where(tr > 1e-300, tr, 1.0)
    rank1 = (H / (safe_tr * safe_tr)[:, None, None]) * (tr > 1e-300)[:, None, None]
    inv = np.where(full[:, None, None], inv, rank1)
    return -np.einsum("bij,bj->bi", inv, g)


def _circle_stationary(H: np.ndarray, g: np.ndarray, r: float) -> np.ndarray:
    """Angles ``(B, 4)`` (NaN where absent) of stationary points of ``f`` on the circle.

    ``f'(phi) / (2r) = r(-A1 sin 2phi + B1 cos 2phi) - g1 sin phi + g2 cos phi`` with
    ``A1 = (H11 - H22)/2``, ``B1 = H12``; times ``2 z^2`` with ``z = exp(i phi)`` this is the
    quartic ``r(B1 + i A1) z^4 + (g2 + i g1) z^3 + (g2 - i g1) z + r(B1 - i A1)``.
    """
    A1 = 0.5 * (H[:, 0, 0] - H[:, 1, 1])
    B1 = H[:, 0, 1]
    g1, g2 = g[:, 0], g[:, 1]
    c4 = r * (B1 + 1j * A1)
    c3 = g2 + 1j * g1
    c1 = g2 - 1j * g1
    c0 = r * (B1 - 1j * A1)
    scale = np.maximum.reduce([np.abs(c4), np.abs(c3), np.abs(c0)]) + 1e-300
    # A vanishing leading coefficient sends roots to infinity, where the |z| = 1 filter drops
    # them; keep the companion matrix finite by flooring it.
    tiny = np.abs(c4) < 1e-13 * scale
    c4 = np.where(tiny, 1e-13 * scale, c4)
    comp = np.zeros((H.shape[0], 4, 4), dtype=complex)
    comp[:, 0, 0] = -c3 / c4
    comp[:, 0, 2] = -c1 / c4
    comp[:, 0, 3] = -c0 / c4
    comp[:, 1, 0] = comp[:, 2, 1] = comp[:, 3, 2] = 1.0
    z = np.linalg.eigvals(comp)
    phi = np.where(np.abs(np.abs(z) - 1.0) < 1e-4, np.angle(z), np.nan)
    A1, B1, g1, g2 = (x[:, None] for x in (A1, B1, g1, g2))
    for _ in range(3):  # Newton polish on f'(phi)
        s, c, s2, c2 = np.sin(phi), np.cos(phi), np.sin(2 * phi), np.cos(2 * phi)
        d1 = r * (-A1 * s2 + B1 * c2) - g1 * s + g2 * c
        d2 = r * (-2 * A1 * c2 - 2 * B1 * s2) - g1 * c - g2 * s
        ok = np.abs(d2) > 1e-12
        phi = phi - np.clip(np.where(ok, d1 / np.where(ok, d2, 1.0), 0.0), -0.1, 0.1)
    return phi


def candidates(H: np.ndarray, g: np.ndarray, G: np.ndarray, h: np.ndarray, r: float) -> np.ndarray:
    """Candidate points ``(B, K, 2)`` for a batch; NaN rows are placeholders."""
    B, m = G.shape[0], G.shape[1]
    parts = [_pinv_solve(H, g)[:, None, :]]
    if m:
        n2 = np.einsum("bij,bij->bi", G, G)
        v0 = G * (h / n2)[..., None]
        d = np.stack([-G[..., 1], G[..., 0]], axis=-1) / np.sqrt(n2)[..., None]
        Hd = np.einsum("bjk,bik->bij", H, d)
        dHd = np.einsum("bij,bij->bi", d, Hd)
        t = -(np.einsum("bij,bij->bi", Hd, v0) + np.einsum("bij,bj->bi", d, g))
        ok = dHd > _DET_TOL
        t = np.where(ok, t / np.where(ok, dHd, 1.0), np.nan)
        parts.append(v0 + t[..., None] * d)
        s = np.sqrt(r * r - h * h / n2)  # NaN where the line misses the circle
        parts.append(v0 + s[..., None] * d)
        parts.append(v0 - s[..., None] * d)
        if m > 1:
            i, j = _pairs(m)
            Gi, Gj, hi, hj = G[:, i], G[:, j], h[:, i], h[:, j]
            det = Gi[..., 0] * Gj[..., 1] - Gi[..., 1] * Gj[..., 0]
            ok = np.abs(det) > _DET_TOL * np.sqrt(n2[:, i] * n2[:, j])
            det = np.where(ok, det, np.nan)
            x = (hi * Gj[..., 1] - hj * Gi[..., 1]) / det
            y = (Gi[..., 0] * hj - Gj[..., 0] * hi) / det
            parts.append(np.stack([x, y], axis=-1))
    phi = np.concatenate([_circle_stationary(H, g, r), np.broadcast_to(_FIXED_PHI, (B, 4))], axis=1)
    parts.append(r * np.stack([np.cos(phi), np.sin(phi)], axis=-1))
    return np.concatenate(parts, axis=1)


def solve_qp2_batch(
    H: np.ndarray, g: np.ndarray, G: np.ndarray, h: np.ndarray, r: float, feas_tol: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Solve a batch: ``H (B,2,2)``, ``g (B,2)``, ``G (B,m,2)``, ``h (B,m)``.

    Returns the minimizers ``(B, 2)`` (NaN rows where infeasible) and values ``(B,)`` (``inf``
    where infeasible). ``feas_tol`` is the largest violation of ``G v <= h`` accepted; callers
    tighten ``h`` by more than that, so accepted points strictly satisfy the original bounds.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        C = candidates(H, g, G, h, r)
        norms = np.hypot(C[..., 0], C[..., 1])
        over = norms > r
        # points a rounding error outside the disk are pulled onto it
        C = np.where(over[..., None], C * (r / np.where(over, norms, 1.0))[..., None], C)
        feasible = norms <= r * (1.0 + 1e-9)
        if G.shape[1]:
            feasible &= np.all(np.einsum("bkj,bij->bki", C, G) <= h[:, None, :] + feas_tol, axis=2)
        f = np.einsum("bki,bij,bkj->bk", C, H, C) + 2.0 * np.einsum("bki,bi->bk", C, g)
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
