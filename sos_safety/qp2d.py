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
screw branches share one call).

Two implementations of the same enumeration and selection rule: a compiled numba kernel
(:func:`_qp2_kernel`, the default), one problem after the other with no temporaries, and the
vectorized numpy passes (``backend="numpy"``), kept as the reference the kernel is tested
against. At this size the numpy path's cost is its ~150 calls of ~1 us each; the kernel's is the
arithmetic. The kernel is compiled when this module is imported (numba's on-disk cache makes
later imports fast), never inside a solve.
"""

from __future__ import annotations

import logging
from functools import lru_cache
from pathlib import Path

import numba
import numpy as np

logger = logging.getLogger(__name__)

_DET_TOL = 1e-14
_FIXED_PHI = np.array([0.0, 0.5 * np.pi, np.pi, 1.5 * np.pi])
_FIXED_POINTS = np.stack([np.cos(_FIXED_PHI), np.sin(_FIXED_PHI)], axis=1)
#: Newton polish of the circle's stationary angles stops once no step exceeds this (rad).
POLISH_STOP = 1e-14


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
    # them; keep the companion matrix finite by flooring it. The floor itself is kept normal:
    # where f is constant on the circle (c4 = c3 = 0), 0 / 1e-313 is NaN in complex division.
    lead = np.where(a4 < 1e-13 * scale, np.maximum(1e-13 * scale, 1e-200), c4)
    comp = np.zeros((H.shape[0], 4, 4), dtype=complex)
    comp[:, 0, 0] = -c3 / lead
    comp[:, 0, 2] = -c3.conj() / lead  # c1 = conj(c3)
    comp[:, 0, 3] = -c4.conj() / lead  # c0 = conj(c4)
    comp[:, 1, 0] = comp[:, 2, 1] = comp[:, 3, 2] = 1.0
    z = np.linalg.eigvals(comp)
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
    backend: str = "numba",
) -> tuple[np.ndarray, np.ndarray]:
    """Solve a batch: ``H (B,2,2)``, ``g (B,2)``, ``G (B,m,2)``, ``h (B,m)``.

    Returns the minimizers ``(B, 2)`` (NaN rows where infeasible) and values ``(B,)`` (``inf``
    where infeasible). ``feas_tol`` is the largest violation of ``G v <= h`` accepted; callers
    tighten ``h`` by more than that, so accepted points strictly satisfy the original bounds.
    ``x0``: optional unconstrained minimizers ``-pinv(H) g`` (see :func:`candidates`).

    ``backend``: ``"numba"`` (default) runs the compiled kernel :func:`_qp2_kernel`, compiled
    when this module is imported (or loaded from numba's on-disk cache), never in a solve;
    ``"numpy"`` the vectorized passes, kept as the reference implementation. Both enumerate the
    same candidates with the same selection rule (see the kernel section below for the
    differences in how they are computed).
    """
    if backend == "numba":
        return _solve_compiled(H, g, G, h, r, feas_tol, x0)
    if backend != "numpy":
        raise ValueError(f'backend must be "numba" or "numpy", got {backend!r}')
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
    H: np.ndarray,
    g: np.ndarray,
    G: np.ndarray,
    h: np.ndarray,
    r: float,
    feas_tol: float = 0.0,
    backend: str = "numba",
) -> tuple[np.ndarray | None, float]:
    """Single problem; ``(None, inf)`` when infeasible (``backend``: see :func:`solve_qp2_batch`)."""
    v, f = solve_qp2_batch(
        np.asarray(H)[None],
        np.asarray(g)[None],
        np.asarray(G).reshape(1, -1, 2),
        np.asarray(h).reshape(1, -1),
        r,
        feas_tol,
        backend=backend,
    )
    return (None, np.inf) if not np.isfinite(f[0]) else (v[0], float(f[0]))


# ----------------------------------------------------------------------------------------------
# Compiled kernel (numba): the same candidates and selection rule, one problem at a time.
#
# The numpy passes above stay as the reference implementation (``backend="numpy"``); the tests
# compare the two on random and degenerate problems. Differences: the kernel skips the redundant
# rows of every problem (:func:`_redundant_rows`: removing them changes neither the feasible
# candidates nor their order), evaluates each candidate as it is generated instead of stacking
# them, and finds the roots of the circle quartic by Aberth's iteration instead of companion
# eigenvalues (``np.linalg.eigvals`` costs ~11 us per call inside numba, more than the whole rest
# of a problem). The roots are then filtered (``||z| - 1| < 1e-4``) and Newton-polished on the
# angle exactly as in :func:`_circle_stationary`, so both paths converge to the same stationary
# angles; the only order-dependent difference is which of two tied circle candidates is reported.


def _array(ndim: int, readonly: bool) -> numba.types.Array:
    return numba.types.Array(numba.float64, ndim, "C", readonly=readonly)


#: Kernel argument types: C-contiguous float64, inputs read-only (writable arrays convert to
#: them, so one compiled signature takes both, e.g. a Polytope's frozen ``A``), outputs writable.
RO1, RO2, RO3 = (_array(d, True) for d in (1, 2, 3))
W1, W2, W3 = (_array(d, False) for d in (1, 2, 3))


def drop_stale_caches(module_file: str, *depends_on: str) -> int:
    """Delete numba's cached machine code of the kernels of ``module_file`` (beside it, in
    ``__pycache__``) that is older than any of the files ``depends_on`` (names in the same
    directory) whose kernels it compiles in. numba keys each cache on the kernel's own file
    only, so without this an edit to a called kernel in another file would leave the caller's
    cached code, the old arithmetic, in use. Returns how many files were deleted; a cache
    elsewhere (numba's user directory, for a read-only install) is left alone."""
    here = Path(module_file).resolve()
    deleted = 0
    try:
        newest = max(here.with_name(name).stat().st_mtime for name in depends_on)
        for cached in (here.parent / "__pycache__").glob(f"{here.stem}.*.nb[ic]"):
            if cached.stat().st_mtime < newest:
                cached.unlink()
                deleted += 1
    except OSError:  # unreadable or concurrently removed: numba recompiles what it cannot load
        pass
    if deleted:
        logger.info("dropped %d stale numba cache files of %s", deleted, here.name)
    return deleted


def _njit(signature=None):
    """``numba.njit(signature, cache=True, error_model="numpy")`` (IEEE results, no Python
    exceptions, for divisions by zero). With a signature the function is compiled when this
    module is imported, or loaded from numba's cache (``__pycache__`` beside this file, else
    the user's cache directory): the control loop never waits for the compiler. Where neither
    is writable (a read-only install without a home), numba refuses ``cache=True`` at
    decoration; the kernels are then compiled without a cache, at every import (a few
    seconds), and the solver is unchanged."""

    def decorate(fn):
        try:
            return numba.njit(signature, cache=True, error_model="numpy")(fn)
        except RuntimeError as exc:  # "cannot cache function ...: no locator available"
            logger.info("numba cache unavailable for %s (%s); compiling without it", fn.__name__, exc)
            return numba.njit(signature, cache=False, error_model="numpy")(fn)

    return decorate


#: Aberth iterations stop once no root moves by more than this (relative), or after _ABERTH_MAX.
_ABERTH_TOL = 1e-14
_ABERTH_MAX = 60


#: Starting directions of the Aberth iteration: spread, and off the real axis (no start on a
#: symmetry line of a real-coefficient or self-inversive polynomial).
_ABERTH_START = np.exp(1j * (0.5 * np.pi * np.arange(4) + 0.4))
_ABERTH_START3 = np.exp(1j * (2.0 * np.pi / 3.0 * np.arange(3) + 0.4))


@_njit()
def _recip(d: complex) -> complex:
    """``1 / d`` by one real division (numba's complex division scales against overflow, which
    the moduli here, between 1e-13 and 1e13, do not need)."""
    n2 = d.real * d.real + d.imag * d.imag
    return complex(d.real / n2, -d.imag / n2)


@_njit()
def _poly_roots(coef: np.ndarray, n: int, radius: np.ndarray, out: np.ndarray) -> None:
    """All ``n`` (3 or 4) complex roots of ``sum_k coef[k] z^(n-k)`` (``coef[0] != 0``) into
    ``out[:n]``, by Aberth-Ehrlich iteration started on circles of the given radii (the
    Newton-polygon estimates of the root moduli: started on the unit circle, a root of modulus
    40 takes ~30 iterations to get there, from these 4 to 5). Multiple roots converge
    linearly, the others cubically; at most _ABERTH_MAX sweeps."""
    start = _ABERTH_START if n == 4 else _ABERTH_START3
    for k in range(n):
        out[k] = radius[k] * start[k]
    tol2 = _ABERTH_TOL * _ABERTH_TOL
    for _ in range(_ABERTH_MAX):
        converged = True
        for k in range(n):
            z = out[k]
            p = coef[0]
            dp = 0.0 + 0.0j
            for c in range(1, n + 1):
                dp = dp * z + p
                p = p * z + coef[c]
            s = 0.0 + 0.0j
            for j in range(n):
                if j != k:
                    d = z - out[j]
                    if d != 0.0:
                        s += _recip(d)
            den = dp - p * s
            if den == 0.0:
                continue
            w = p * _recip(den)
            out[k] = z - w
            w2 = w.real * w.real + w.imag * w.imag
            z2 = z.real * z.real + z.imag * z.imag
            if w2 > tol2 * max(1.0, z2):
                converged = False
        if converged:
            break


@_njit()
def _circle_stationary_one(
    H00: float,
    H01: float,
    H11: float,
    g0: float,
    g1: float,
    r: float,
    unit: np.ndarray,
    coef: np.ndarray,
    roots: np.ndarray,
    radius: np.ndarray,
) -> None:
    """:func:`_circle_stationary` for one problem: the (up to 4) stationary angles, as the unit
    vectors ``exp(i phi)``, into the complex ``unit`` (NaN where absent); same quartic, same
    filter, same Newton polish on the angle and the same stopping rule. The angle is carried by
    its unit vector (a step ``s`` multiplies it by ``exp(-i s)``), which spares the numpy path's
    arctan2 and its complex exponential per step and per root, about half the cost of this
    step; the two agree to rounding. ``H = [[H00, H01], [H01, H11]]``, ``g = (g0, g1)``;
    ``coef``, ``roots`` (complex, 5 and 4) and ``radius`` (4) are scratch."""
    c4 = r * (H01 + 0.5j * (H00 - H11))
    c3 = g1 + 1j * g0
    a4 = abs(c4)
    scale = max(a4, abs(c3)) + 1e-300
    a3 = abs(c3)
    radius[:] = 1.0
    for k in range(4):
        unit[k] = complex(np.nan, np.nan)
    # Newton polygon of the moduli (|c4|, |c3|, 0, |c3|, |c4|): when |c3| > |c4| one root has
    # modulus about |c4| / |c3|, one |c3| / |c4| (the polynomial is self-inversive), two about 1.
    if a4 >= 1e-13 * scale:
        coef[0], coef[1], coef[2], coef[3], coef[4] = c4, c3, 0.0, np.conj(c3), np.conj(c4)
        n = 4
        if a3 > a4:
            radius[0], radius[3] = a4 / a3, a3 / a4
    elif a3 > 0.0:
        # The numpy path floors the leading coefficient, sending one root beyond 1e13, where the
        # |z| = 1 filter drops it; here the cubic that remains is solved directly.
        coef[0], coef[1], coef[2], coef[3] = c3, 0.0, np.conj(c3), np.conj(c4)
        n = 3
        radius[0] = a4 / a3
    else:
        n = 0  # f constant on the circle: only the four fixed points
    if n:
        _poly_roots(coef, n, radius, roots)
        for k in range(n):
            z = roots[k]
            az = abs(z)
            if abs(az - 1.0) < 1e-4:
                unit[k] = z / az
    for _ in range(3):
        big = 0.0
        for k in range(4):
            e = unit[k]
            if e.real != e.real:
                continue
            q = c4 * (e * e)
            p = c3 * e
            d2 = -(2.0 * q + p).imag
            step = (q + p).real / d2 if abs(d2) > 1e-12 else 0.0
            step = min(max(step, -0.1), 0.1)
            if step != 0.0:
                unit[k] = e * complex(np.cos(step), -np.sin(step))
            if abs(step) > big:
                big = abs(step)
        if big <= POLISH_STOP:
            break


@_njit()
def _consider(
    cx: float,
    cy: float,
    r: float,
    r2_inside: float,
    disk_lim: float,
    H00: float,
    H01: float,
    H10: float,
    H11: float,
    g0: float,
    g1: float,
    gx: np.ndarray,
    gy: np.ndarray,
    hk: np.ndarray,
    n: int,
    feas_tol: float,
    best: float,
    bx: float,
    by: float,
) -> tuple[float, float, float]:
    """One candidate of :func:`_qp2_one`: pulled onto the disk (dropped beyond ``disk_lim``),
    evaluated, and taken as the new ``(best, bx, by)`` where its value is below ``best`` and it
    is feasible. A point with ``|c|^2 <= r2_inside = r^2 (1 - 1e-12)`` lies inside the disk by
    far more than ``np.hypot``'s rounding, so its norm is not computed: the same result."""
    if not (cx * cx + cy * cy <= r2_inside):  # near the circle, beyond it, or NaN: the exact test
        norm = np.hypot(cx, cy)
        if not (norm <= disk_lim):
            return best, bx, by
        if norm > r:  # a rounding error outside the disk: pulled onto it
            s = r / norm
            cx, cy = cx * s, cy * s
    f = (cx * H00 + cy * H10 + 2.0 * g0) * cx + (cx * H01 + cy * H11 + 2.0 * g1) * cy
    if not (f < best):  # cannot win: its feasibility does not matter
        return best, bx, by
    for i in range(n):
        if not (gx[i] * cx + gy[i] * cy <= hk[i] + feas_tol):
            return best, bx, by
    return f, cx, cy


@_njit()
def _circle_lower_bound(H00: float, H01: float, H10: float, H11: float, g0: float, g1: float, r: float) -> float:
    """A lower bound of ``f`` on the circle ``|v| = r``, less a safety of ``1e-9`` of ``f``'s
    scale there (far above the rounding of any candidate's value): ``lambda_min r^2 - 2 |g| r``,
    and where ``H`` is well conditioned (``lambda_min >= 1e-6 lambda_max``) and the minimizer
    ``x0`` of ``f`` lies inside the disk, ``f(x0) + lambda_min (r - |x0|)^2`` (``f(v) = f(x0) +
    (v - x0)^T H (v - x0)``). ``x0`` and the eigenvalues are those of the symmetric part of
    ``H``, the quadratic form ``f`` evaluates, computed here in closed form."""
    s = 0.5 * (H01 + H10)
    half = 0.5 * (H00 + H11)
    rad = np.hypot(0.5 * (H00 - H11), s)
    lam_min, lam_max = half - rad, half + rad
    g_norm = np.hypot(g0, g1)
    bound = lam_min * r * r - 2.0 * g_norm * r
    if lam_min > 0.0 and lam_min >= 1e-6 * lam_max:
        det = H00 * H11 - s * s
        x0x = -(H11 * g0 - s * g1) / det
        x0y = -(H00 * g1 - s * g0) / det
        d = r - np.hypot(x0x, x0y)
        if d > 0.0:
            f0 = (x0x * H00 + x0y * H10 + 2.0 * g0) * x0x + (x0x * H01 + x0y * H11 + 2.0 * g1) * x0y
            bound = max(bound, f0 + lam_min * d * d)
    scale = (abs(H00) + abs(H11) + abs(H01) + abs(H10)) * r * r + 2.0 * g_norm * r
    return bound - 1e-9 * scale


@_njit()
def _qp2_one(
    H00: float,
    H01: float,
    H10: float,
    H11: float,
    g0: float,
    g1: float,
    G: np.ndarray,
    h: np.ndarray,
    m: int,
    r: float,
    feas_tol: float,
    x0x: float,
    x0y: float,
    has_x0: bool,
    gx: np.ndarray,
    gy: np.ndarray,
    hk: np.ndarray,
    nk: np.ndarray,
    unit: np.ndarray,
    coef: np.ndarray,
    roots: np.ndarray,
    radius: np.ndarray,
) -> tuple[float, float, float]:
    """One problem of :func:`solve_qp2_batch` (``H``, ``g``, the first ``m`` rows of ``G (., 2)``
    and ``h``): candidates in the order of :func:`candidates`, each pulled onto the disk, checked
    and evaluated as it is made (:func:`_consider`); the first of least value wins
    (``np.argmin``'s tie-breaking). The circle's candidates come last and are skipped where
    none can beat the best so far (:func:`_circle_lower_bound`): the same result.
    Returns ``(value, v_x, v_y)``, ``(inf, nan, nan)`` where infeasible. ``gx``, ``gy``, ``hk``,
    ``nk`` (at least ``m``), ``unit``, ``coef``, ``roots`` (complex, 4, 5, 4) and ``radius`` (4)
    are scratch. Called by :func:`_qp2_solve` and by the branch solve of
    :mod:`sos_safety.branches`."""
    disk_lim = r * (1.0 + 1e-9)
    r2_inside = r * r * (1.0 - 1e-12)
    # the rows some point of the disk can violate (the others: see _redundant_rows)
    n = 0
    for i in range(m):
        a, c = G[i, 0], G[i, 1]
        n2 = a * a + c * c
        if not (h[i] > r * (1.0 + 1e-6) * np.sqrt(n2)):
            gx[n], gy[n], hk[n], nk[n] = a, c, h[i], n2
            n += 1
    best = np.inf
    bx = np.nan
    by = np.nan
    # 1. the unconstrained minimizer
    if not has_x0:  # -pinv(H) g as pinv2
        det = H00 * H11 - H01 * H01
        tr = H00 + H11
        if det > 1e-12 * tr * tr:
            p00, p01, p11 = H11 / det, -H01 / det, H00 / det
        elif tr > 1e-300:
            t2 = tr * tr
            p00, p01, p11 = H00 / t2, H01 / t2, H11 / t2
        else:
            p00, p01, p11 = 0.0, 0.0, 0.0
        x0x, x0y = -(p00 * g0 + p01 * g1), -(p01 * g0 + p11 * g1)
    best, bx, by = _consider(
        x0x, x0y, r, r2_inside, disk_lim, H00, H01, H10, H11, g0, g1, gx, gy, hk, n, feas_tol, best, bx, by
    )
    # 2. the minimizer on each line, then its two intersections with the circle
    for grp in range(3):
        for i in range(n):
            a, c = gx[i], gy[i]
            n2 = nk[i]
            k = hk[i] / n2
            v0x, v0y = a * k, c * k
            inv = 1.0 / np.sqrt(n2)
            dx, dy = -c * inv, a * inv
            if grp == 0:
                Hdx, Hdy = H00 * dx + H01 * dy, H01 * dx + H11 * dy
                dHd = dx * Hdx + dy * Hdy
                t = -(Hdx * v0x + Hdy * v0y + dx * g0 + dy * g1) / dHd if dHd > _DET_TOL else np.nan
            else:
                t = np.sqrt(r * r - hk[i] * k)
                if grp == 2:
                    t = -t
            cx, cy = v0x + t * dx, v0y + t * dy
            best, bx, by = _consider(
                cx, cy, r, r2_inside, disk_lim, H00, H01, H10, H11, g0, g1, gx, gy, hk, n, feas_tol, best, bx, by
            )
    # 3. the line-line intersections, in np.triu_indices order: (0,1), (0,2), ..., (1,2), ...
    for i in range(n):
        for jj in range(i + 1, n):
            det = gx[i] * gy[jj] - gy[i] * gx[jj]
            if abs(det) <= _DET_TOL * np.sqrt(nk[i] * nk[jj]):
                continue
            cx = (hk[i] * gy[jj] - hk[jj] * gy[i]) / det
            cy = (gx[i] * hk[jj] - gx[jj] * hk[i]) / det
            best, bx, by = _consider(
                cx, cy, r, r2_inside, disk_lim, H00, H01, H10, H11, g0, g1, gx, gy, hk, n, feas_tol, best, bx, by
            )
    # 4. the circle's stationary points and its four fixed points
    if best < _circle_lower_bound(H00, H01, H10, H11, g0, g1, r):
        return best, bx, by
    _circle_stationary_one(H00, H01, H11, g0, g1, r, unit, coef, roots, radius)
    for q in range(8):
        if q < 4:
            if unit[q].real != unit[q].real:
                continue
            cx, cy = r * unit[q].real, r * unit[q].imag
        else:
            cx, cy = r * _FIXED_POINTS[q - 4, 0], r * _FIXED_POINTS[q - 4, 1]
        best, bx, by = _consider(
            cx, cy, r, r2_inside, disk_lim, H00, H01, H10, H11, g0, g1, gx, gy, hk, n, feas_tol, best, bx, by
        )
    return best, bx, by


@_njit()
def _qp2_solve(
    H: np.ndarray,
    g: np.ndarray,
    G: np.ndarray,
    h: np.ndarray,
    r: float,
    feas_tol: float,
    x0: np.ndarray,
    has_x0: bool,
    v_out: np.ndarray,
    f_out: np.ndarray,
) -> None:
    """:func:`solve_qp2_batch` for ``B`` problems, one after the other (:func:`_qp2_one`).
    Typed by its callers (the kernel below, and the branch solve of :mod:`sos_safety.branches`)."""
    B, m = G.shape[0], G.shape[1]
    gx = np.empty(m)
    gy = np.empty(m)
    hk = np.empty(m)
    nk = np.empty(m)  # |G_i|^2
    unit = np.empty(4, dtype=np.complex128)
    coef = np.empty(5, dtype=np.complex128)
    roots = np.empty(4, dtype=np.complex128)
    radius = np.empty(4)
    for b in range(B):
        x0x, x0y = (x0[b, 0], x0[b, 1]) if has_x0 else (0.0, 0.0)
        f, bx, by = _qp2_one(
            H[b, 0, 0],
            H[b, 0, 1],
            H[b, 1, 0],
            H[b, 1, 1],
            g[b, 0],
            g[b, 1],
            G[b],
            h[b],
            m,
            r,
            feas_tol,
            x0x,
            x0y,
            has_x0,
            gx,
            gy,
            hk,
            nk,
            unit,
            coef,
            roots,
            radius,
        )
        f_out[b] = f
        v_out[b, 0] = bx
        v_out[b, 1] = by


@_njit(numba.void(RO3, RO2, RO3, RO2, numba.float64, numba.float64, RO2, numba.boolean, W2, W1))
def _qp2_kernel(
    H: np.ndarray,
    g: np.ndarray,
    G: np.ndarray,
    h: np.ndarray,
    r: float,
    feas_tol: float,
    x0: np.ndarray,
    has_x0: bool,
    v_out: np.ndarray,
    f_out: np.ndarray,
) -> None:
    """:func:`_qp2_solve` compiled at import for C-contiguous float64 arrays (see _njit)."""
    _qp2_solve(H, g, G, h, r, feas_tol, x0, has_x0, v_out, f_out)


def _f64(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


def _solve_compiled(H, g, G, h, r, feas_tol, x0) -> tuple[np.ndarray, np.ndarray]:
    """:func:`solve_qp2_batch` by the compiled kernel (C-contiguous float64 copies where needed:
    the kernel is compiled for that layout only, so no call can trigger a new compilation)."""
    B = G.shape[0]
    v = np.empty((B, 2))
    f = np.empty(B)
    has_x0 = x0 is not None
    _qp2_kernel(_f64(H), _f64(g), _f64(G), _f64(h), float(r), float(feas_tol), _f64(x0) if has_x0 else v, has_x0, v, f)
    return v, f
