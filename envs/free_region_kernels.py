"""Compiled kernels of :class:`envs.free_region.FreeRegionExtractor` (bit-for-bit its numpy code).

The numpy implementation of :meth:`~envs.free_region.FreeRegionExtractor.build` costs its ~80
numpy calls of about a microsecond each, far more than its arithmetic. These kernels do the same
IEEE operations in the same order, with no temporaries:

* :func:`seed_and_points`: the seed's sweep length (the corridor filter and the per-point
  intervals of :meth:`~envs.free_region.FreeRegionExtractor.sweep_length`), the seed polygon, the
  bounding box, the box and footprint filters, the projection onto the seed, the face normals
  and their offsets ``n.p``;
* :func:`faces`: the cap of the margins whose face would cut the shape, the order of the disks
  and the closest-disk-first face loop (:func:`greedy_faces`);
* :func:`any_point_inside`: ``np.any(region.contains(P, tol))``.

The support function of the shape stays the shape's own numpy evaluator, called between the two
kernels. ``np.argsort`` (introsort, not stable) is not needed where the keys left at each step
of the face loop have one least element: any sorted order then gives the same faces, and the
loop takes the least key left. Where two disks of the least key are both left, the faces depend
on how numpy orders ties, and ``np.argsort`` is called as before (mirror-symmetric scans, e.g. a
wall behind a robot facing along it, do this often).

Where the numpy code has a matrix product, the product of rows of two coordinates ``x.y`` is
computed by numpy's BLAS, and how depends on the call. Measured here (an AVX-512 Xeon, numpy
2.4 with OpenBLAS 0.3.31): ``gemm`` (``(n, 2) @ (2, k)``, ``n, k >= 2``) and a single dot
(``(1, 2) @ (2,)``) return ``fma(x1, y1, x0 y0)``, ``gemv`` (``(n, 2) @ (2,)``, ``n >= 2``, and
``(1, 2) @ (2, k)``) ``fma(x0, y0, x1 y1)``, and ``einsum`` the plain ``x0 y0 + x1 y1``. This
depends on the BLAS kernel that OpenBLAS picks for the CPU, so it is not assumed:
:func:`calibrate` asks numpy, at import, on probes where the three roundings differ, which one
each call form uses, and the kernels take the answer (``modes``). If any call form matches none
of them (or the compiled arithmetic were not plain IEEE), :data:`MODES` is ``None`` and the
extractor keeps its numpy code. The kernels have explicit signatures: they are compiled at
import (or loaded from numba's cache), never during a control step.

NaN propagates as in numpy (``max``, ``min``, ``argmin``, ``maximum``, ``minimum``, ``clip``),
and Python's ``max(a, b)`` / ``min(a, b)`` keep their first argument on ties, as the numpy code
does; only the sign of a zero may differ where numpy's SIMD reductions pick one.
"""

from __future__ import annotations

import logging
import math

import numba
import numpy as np
from llvmlite import ir
from numba.core import cgutils, types
from numba.core.extending import intrinsic

from sos_safety.qp2d import RO1, RO2, W1, W2, _njit

logger = logging.getLogger(__name__)

F8, I8, B1 = numba.float64, numba.int64, numba.boolean
RI1 = numba.types.Array(numba.int64, 1, "C", readonly=True)
WI1 = numba.types.Array(numba.int64, 1, "C", readonly=False)

#: Roundings of ``x0 y0 + x1 y1``: plain (two products, one sum), ``fma(x1, y1, x0 y0)``,
#: ``fma(x0, y0, x1 y1)``.
NAIVE, FMA10, FMA01 = 0, 1, 2
#: The call forms of ``modes`` (indices): ``(1, 2) @ (2,)``, ``(n, 2) @ (2,)`` (``n >= 2``),
#: ``(1, 2) @ (2, k)``, ``(n, 2) @ (2, k)`` (``n, k >= 2``), ``einsum("ij,ij->i")``.
DOT, GEMV, VM, GEMM, EINSUM = 0, 1, 2, 3, 4


@intrinsic
def _fma(typingctx, a, b, c):  # pragma: no cover - compiled
    """``a * b + c`` with one rounding (LLVM's ``llvm.fma.f64``)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(d, [d, d, d]), "llvm.fma.f64")
        return builder.call(fn, args)

    return sig, codegen


def _inline(signature):
    """:func:`sos_safety.qp2d._njit` for the small helpers, inlined into the kernels."""

    def decorate(fn):
        try:
            return numba.njit(signature, cache=True, error_model="numpy", inline="always")(fn)
        except RuntimeError:  # no cache locator (see _njit)
            return numba.njit(signature, cache=False, error_model="numpy", inline="always")(fn)

    return decorate


@_inline(F8(F8, F8, F8, F8, I8))
def _dot2(x0, x1, y0, y1, mode):  # pragma: no cover - compiled
    """``x0 y0 + x1 y1`` rounded as numpy's product of the given call form (``modes[form]``)."""
    if mode == FMA10:
        return _fma(x1, y1, x0 * y0)
    if mode == FMA01:
        return _fma(x0, y0, x1 * y1)
    return x0 * y0 + x1 * y1


@_inline(F8(F8, F8))
def _max(a, b):  # pragma: no cover - compiled
    """One step of ``ndarray.max``: NaN wins."""
    if a != a or b != b:
        return a if a != a else b
    return b if b > a else a


@_inline(F8(F8, F8))
def _min(a, b):  # pragma: no cover - compiled
    """One step of ``ndarray.min``: NaN wins."""
    if a != a or b != b:
        return a if a != a else b
    return b if b < a else a


@_njit(numba.void(RO2, RO2, RI1, W2))
def dot_pairs(X, Y, modes, out):  # pragma: no cover - compiled
    """``out[r, j] = _dot2(X[j], Y[j], modes[r])`` (for :func:`calibrate`)."""
    for j in range(X.shape[0]):
        for r in range(modes.shape[0]):
            out[r, j] = _dot2(X[j, 0], X[j, 1], Y[j, 0], Y[j, 1], modes[r])


@_njit(numba.void(RO1, RO1, F8, W2))
def libm_probe(x, y, two, out):  # pragma: no cover - compiled
    """``math.hypot(x, y)``, ``x ** two`` (libm's pow: ``two`` is not a constant) and the plain
    ``x * x + y * y`` (for :func:`calibrate`)."""
    for j in range(x.shape[0]):
        out[0, j] = math.hypot(x[j], y[j])
        out[1, j] = math.pow(x[j], two)
        out[2, j] = x[j] * x[j] + y[j] * y[j]


@_njit(numba.void(W2, I8))
def edge_terms(T, n):  # pragma: no cover - compiled
    """Rows ``T[i] = (V_i, E_i, 1 / |E_i|^2)`` of the polygon with vertices ``T[:n, :2]``, in place
    (``E_i = V_i+1 - V_i``): the edge terms of ``_project_to_polygon`` (and ``_sweep_polygon``'s
    ``E``)."""
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        ex = T[j, 0] - T[i, 0]
        ey = T[j, 1] - T[i, 1]
        T[i, 2], T[i, 3], T[i, 4] = ex, ey, 1.0 / (ex * ex + ey * ey)


@_inline(numba.types.UniTuple(F8, 3)(F8, F8, RO2, I8))
def _project(p0, p1, T, ns):  # pragma: no cover - compiled
    """``_project_to_polygon`` of one point ``p`` onto the polygon with rows ``T[:ns]`` of
    :func:`edge_terms`: ``(dx, dy, d2)``, ``p`` less its nearest boundary point and the squared
    distance, on the first nearest edge (``np.argmin``)."""
    bdx = bdy = bd2 = 0.0
    for i in range(ns):
        ex, ey, inv = T[i, 2], T[i, 3], T[i, 4]
        rx = p0 - T[i, 0]
        ry = p1 - T[i, 1]
        u = (rx * ex + ry * ey) * inv
        if not (u >= 0.0 or u != u):  # np.maximum(u, 0.0)
            u = 0.0
        if not (u <= 1.0 or u != u):  # np.minimum(u, 1.0)
            u = 1.0
        dx = rx - u * ex
        dy = ry - u * ey
        d2 = dx * dx + dy * dy
        if i == 0 or (bd2 == bd2 and (d2 != d2 or d2 < bd2)):  # the first minimum, or the first NaN
            bdx, bdy, bd2 = dx, dy, d2
    return bdx, bdy, bd2


@_njit(F8(RO2, F8, F8, F8, RO2, RO1, RI1))
def _sweep_length(P, d0, d1, limit, F, par, modes):  # pragma: no cover - compiled
    """:meth:`FreeRegionExtractor.sweep_length` for ``limit > 0`` and at least one point. (The
    loops over points have no branch: the compiler runs them on vectors of points.)"""
    margin, reach, backoff = par[0], par[1], par[3]
    n, K = P.shape[0], F.shape[0]
    e0, e1 = -d1, d0
    mode_p = modes[GEMV] if n >= 2 else modes[DOT]
    w = _dot2(F[0, 0], F[0, 1], e0, e1, modes[GEMV])  # V @ e (K >= 3)
    wmax = wmin = w
    for i in range(1, K):
        w = _dot2(F[i, 0], F[i, 1], e0, e1, modes[GEMV])
        wmax, wmin = _max(wmax, w), _min(wmin, w)
    s_hi, s_lo = wmax + margin, wmin - margin
    a_lo, a_hi = -reach, limit + reach
    xs, ys = np.empty(n), np.empty(n)
    nc = 0
    for j in range(n):  # the corridor (compacted without a branch: a point is written, kept or not)
        along = _dot2(P[j, 0], P[j, 1], d0, d1, mode_p)
        side = _dot2(P[j, 0], P[j, 1], e0, e1, mode_p)
        xs[nc], ys[nc] = P[j, 0], P[j, 1]
        nc += (side <= s_hi) & (side >= s_lo) & (along >= a_lo) & (along <= a_hi)
    if nc == 0:
        return limit
    mode_m = modes[GEMM] if nc >= 2 else modes[VM]
    # _sweep_interval of m = h - g.p and of m + margin: [lo, hi] per point, face after face
    lo_f, hi_f, lo_c, hi_c = np.full(nc, -np.inf), np.full(nc, np.inf), np.full(nc, -np.inf), np.full(nc, np.inf)
    out_f, out_c = np.zeros(nc), np.zeros(nc)
    for i in range(K):
        g0, g1, h = F[i, 5], F[i, 6], F[i, 7]
        k = _dot2(g0, g1, d0, d1, modes[GEMV])  # G @ d (K >= 3)
        if k > 1e-12:
            for j in range(nc):
                m = h - _dot2(xs[j], ys[j], g0, g1, mode_m)
                lo_f[j], lo_c[j] = _max(lo_f[j], -m / k), _max(lo_c[j], -(m + margin) / k)
        elif k < -1e-12:
            for j in range(nc):
                m = h - _dot2(xs[j], ys[j], g0, g1, mode_m)
                hi_f[j], hi_c[j] = _min(hi_f[j], -m / k), _min(hi_c[j], -(m + margin) / k)
        else:  # parallel to d: never crossed
            for j in range(nc):
                m = h - _dot2(xs[j], ys[j], g0, g1, mode_m)
                out_f[j] = 1.0 if m < 0 else out_f[j]
                out_c[j] = 1.0 if m + margin < 0 else out_c[j]
    t_hit = 0.0
    for j in range(nc):
        lf, hf, lc, hc = lo_f[j], hi_f[j], lo_c[j], hi_c[j]
        if out_f[j] != 0.0:
            lf, hf = np.inf, -np.inf
        if out_c[j] != 0.0:
            lc, hc = np.inf, -np.inf
        if lc > 0:
            block = lc
        elif lf > 0:
            block = lf
        else:
            block = np.inf
        if not ((lc <= hc) and (hc >= 0)):
            block = np.inf
        if (lc <= 0) and not ((lf <= hf) and (lf > 0)):
            block = np.inf
        t_hit = block if j == 0 else _min(t_hit, block)
    x = t_hit - backoff
    y = limit if limit < x else x  # min(x, limit)
    if y == y:  # np.clip(y, 0.0, limit)
        y = y if y > 0.0 else 0.0
        y = y if y < limit else limit
    return y


#: Columns of the point rows of :func:`seed_and_points` and :func:`faces`.
PX, PY, PM, PE, PPROJ, PDIST, PH, PREACH = range(8)


@_njit(numba.types.Tuple((F8, I8, I8))(RO2, RO1, RO1, RO1, RO2, RO1, RI1, W2, W2, W2, W2))
def seed_and_points(P, ranges, extra, target, F, par, modes, S, box, rows, normals):  # pragma: no cover
    """The part of ``build`` before the support function.

    ``F``: the outer polygon's rows ``(V, E, 1 / |E|^2, G, h)`` (:func:`edge_terms` and the face
    normals and offsets); ``par = (margin, reach, seed_length, seed_backoff, box_margin,
    max_range, beam_spacing / 2, unseen)``. Writes the seed's :func:`edge_terms` rows into ``S``
    (``2K`` rows), the box faces ``(d, b)`` into ``box`` (4 rows) and, for the ``k`` points left
    (in the box, outside F, off the seed), their rows ``(p, m, extra, n.p, dist)`` (columns
    ``PX...``) and their normals. ``rows``, ``normals``: ``len(P)`` rows or more.
    Returns ``(t, n_inside_box, k)``.
    """
    margin, seed_length = par[0], par[2]
    box_margin, max_range, half_spacing, unseen = par[4], par[5], par[6], par[7]
    n, K = P.shape[0], F.shape[0]
    t0, t1 = target[0], target[1]
    r = math.hypot(t0, t1)
    if r > 1e-9:
        d0, d1 = t0 / r, t1 / r
    else:
        d0, d1 = 1.0, 0.0
    limit = seed_length if seed_length < r else r  # min(r, seed_length)
    if limit <= 0 or n == 0:
        t = 0.0 if 0.0 > limit else limit
    else:
        t = _sweep_length(P, d0, d1, limit, F, par, modes)

    # The seed: F swept by t d (_sweep_polygon), or F.
    ns = 0
    if t > 1e-9:
        before = (F[K - 1, 3] * d0 - F[K - 1, 2] * d1) >= 0
        for i in range(K):
            face = (F[i, 3] * d0 - F[i, 2] * d1) >= 0
            s = t if before else 0.0
            S[ns, 0], S[ns, 1] = F[i, 0] + s * d0, F[i, 1] + s * d1
            ns += 1
            if before != face:
                s = t if face else 0.0
                S[ns, 0], S[ns, 1] = F[i, 0] + s * d0, F[i, 1] + s * d1
                ns += 1
            before = face
        edge_terms(S, ns)
    else:
        for i in range(K):
            for c in range(5):
                S[i, c] = F[i, c]
        ns = K

    # The box: d, -d, e, -e, around S (box_dirs @ S.T, 4 x ns >= 3: gemm), inside the lidar disk.
    box[0, 0], box[0, 1] = d0, d1
    box[1, 0], box[1, 1] = -d0, -d1
    box[2, 0], box[2, 1] = -d1, d0
    box[3, 0], box[3, 1] = d1, -d0
    for q in range(4):
        hs = _dot2(box[q, 0], box[q, 1], S[0, 0], S[0, 1], modes[GEMM])
        for i in range(1, ns):
            hs = _max(hs, _dot2(box[q, 0], box[q, 1], S[i, 0], S[i, 1], modes[GEMM]))
        box[q, 2] = hs
    hx = box[1, 2] if box[1, 2] > box[0, 2] else box[0, 2]  # max(h_S[0], h_S[1])
    hy = box[3, 2] if box[3, 2] > box[2, 2] else box[2, 2]
    reach_S = math.hypot(hx, hy)
    g = (max_range - 1e-3 - reach_S) / math.sqrt(2.0)
    g = 0.0 if 0.0 > g else g  # max(g, 0.0)
    grow = g if g < box_margin else box_margin  # min(box_margin, g)
    for q in range(4):
        box[q, 2] = box[q, 2] + grow - unseen

    # Disks reaching into the box (P @ box_dirs.T: gemm, or gemv for one point). The loops over
    # points below have no branch (flags, selects): the compiler runs some on vectors of points.
    xs, ys, flag, idx = np.empty(n), np.empty(n), np.empty(n), np.empty(n, dtype=np.int64)
    mode_b = modes[GEMM] if n >= 2 else modes[VM]
    b00, b01, b02, b10, b11, b12 = box[0, 0], box[0, 1], box[0, 2], box[1, 0], box[1, 1], box[1, 2]
    b20, b21, b22, b30, b31, b32 = box[2, 0], box[2, 1], box[2, 2], box[3, 0], box[3, 1], box[3, 2]
    nb = 0
    for j in range(n):  # compacted without a branch: a point is written, kept or not
        x, y = P[j, 0], P[j, 1]
        rad = (margin + half_spacing * ranges[j]) + extra[j]
        inside = (_dot2(x, y, b00, b01, mode_b) - rad < b02) & (_dot2(x, y, b10, b11, mode_b) - rad < b12)
        inside &= (_dot2(x, y, b20, b21, mode_b) - rad < b22) & (_dot2(x, y, b30, b31, mode_b) - rad < b32)
        idx[nb], xs[nb], ys[nb] = j, x, y
        nb += inside
    # Outside F (P @ G.T <= h on every face: the robot overlaps the point).
    mode_f = modes[GEMM] if nb >= 2 else modes[VM]
    for j in range(nb):
        flag[j] = 1.0
    for i in range(K):
        g0, g1, hi = F[i, 5], F[i, 6], F[i, 7]
        for j in range(nb):
            flag[j] = flag[j] if _dot2(xs[j], ys[j], g0, g1, mode_f) <= hi else 0.0
    nf = 0
    for q in range(nb):  # in place (nf <= q), without a branch
        idx[nf], xs[nf], ys[nf] = idx[q], xs[q], ys[q]
        nf += flag[q] == 0.0
    # Nearest points of the seed (_project_to_polygon: the first nearest edge, as np.argmin).
    bdx, bdy, bd2 = np.empty(nf), np.empty(nf), np.empty(nf)
    for i in range(ns):
        ex, ey, inv, vx, vy = S[i, 2], S[i, 3], S[i, 4], S[i, 0], S[i, 1]
        for j in range(nf):
            rx = xs[j] - vx
            ry = ys[j] - vy
            u = (rx * ex + ry * ey) * inv
            u = u if (u >= 0.0 or u != u) else 0.0  # np.maximum(u, 0.0)
            u = u if (u <= 1.0 or u != u) else 1.0  # np.minimum(u, 1.0)
            dx = rx - u * ex
            dy = ry - u * ey
            d2 = dx * dx + dy * dy
            best = bd2[j]
            take = (i == 0) or (best == best and (d2 != d2 or d2 < best))  # first minimum, or first NaN
            bdx[j] = dx if take else bdx[j]
            bdy[j] = dy if take else bdy[j]
            bd2[j] = d2 if take else best
    # Points on the seed's boundary have no normal and are dropped.
    k = 0
    for q in range(nf):
        j = idx[q]
        p0, p1 = xs[q], ys[q]
        q0, q1 = p0 - bdx[q], p1 - bdy[q]
        dj = math.sqrt(bd2[q])
        if dj < 1e-9:
            continue
        n0, n1 = (p0 - q0) / dj, (p1 - q1) / dj
        normals[k, 0], normals[k, 1] = n0, n1
        rows[k, PX], rows[k, PY] = p0, p1
        rows[k, PM] = margin + half_spacing * ranges[j]
        rows[k, PE] = extra[j]
        rows[k, PPROJ] = _dot2(n0, n1, p0, p1, modes[EINSUM])
        rows[k, PDIST] = dj
        k += 1
    return t, nb, k


A2, A1 = numba.types.Array(F8, 2, "C"), numba.types.Array(F8, 1, "C")


@_njit(numba.types.Tuple((A2, A1))(WI1, I8, B1, RO1, RO2, RO2, RO2, RI1))
def _face_loop(rem, cnt, ordered, key, rows, normals, box, modes):  # pragma: no cover - compiled
    """The face loop on the disks ``rem[:cnt]``: the closest disk's face, every disk beyond it
    dropped, until none is left. Returns ``(A, b)``: the box faces, then these.

    ``ordered``: ``rem`` is numpy's order (``np.argsort(key)``), taken front first. Otherwise
    ``rem`` is in any order and each step takes the disk of least ``key`` left: the same disk as
    in numpy's order unless two disks of that key are left, where the faces would depend on how
    ``np.argsort`` orders ties; then this returns empty arrays (and the caller asks numpy)."""
    chosen, offsets = np.empty(cnt, dtype=np.int64), np.empty(cnt)
    pos = 0
    if not ordered:  # the least key, and whether it is tied
        for q in range(1, cnt):
            if key[rem[q]] < key[rem[pos]]:
                pos = q
        for q in range(cnt):
            if q != pos and key[rem[q]] == key[rem[pos]]:
                return np.empty((0, 2)), np.empty(0)
    nf = 0
    while cnt > 0:
        i = rem[pos]
        a = rows[i, PPROJ] - rows[i, PM]
        off = rows[i, PH] if rows[i, PH] > a else a  # max(proj - m, h_A): the margin never cuts the shape
        off = off - rows[i, PE]  # the uncapped extra may (then extract() fails it)
        chosen[nf], offsets[nf] = i, off
        nf += 1
        mode = modes[GEMV] if cnt - 1 >= 2 else modes[DOT]  # P[rest] @ n
        lim = off - 1e-12
        w, best, tie = 0, -1, False
        for q in range(cnt):  # the rest, in order: drop the disks beyond the face
            if q == pos:
                continue
            j = rem[q]
            if _dot2(rows[j, PX], rows[j, PY], normals[i, 0], normals[i, 1], mode) - rows[j, PREACH] < lim:
                rem[w] = j
                if not ordered:
                    if best < 0 or key[j] < key[rem[best]]:
                        best, tie = w, False
                    elif key[j] == key[rem[best]]:
                        tie = True
                w += 1
        cnt = w
        if not ordered:
            if tie:
                return np.empty((0, 2)), np.empty(0)
            pos = best
    A, b = np.empty((4 + nf, 2)), np.empty(4 + nf)
    for q in range(4):
        A[q, 0], A[q, 1], b[q] = box[q, 0], box[q, 1], box[q, 2]
    for q in range(nf):
        A[4 + q, 0], A[4 + q, 1], b[4 + q] = normals[chosen[q], 0], normals[chosen[q], 1], offsets[q]
    return A, b


@_njit(numba.types.Tuple((A2, A1))(RI1, RO2, RO2, RO2, RI1, WI1))
def greedy_faces(order, rows, normals, box, modes, rem):  # pragma: no cover - compiled
    """The face loop (:func:`_face_loop`) on the disks in numpy's ``order`` (``np.argsort`` of
    the key that :func:`faces` wrote). ``rem``: ``len(order)`` of work."""
    for q in range(order.shape[0]):
        rem[q] = order[q]
    return _face_loop(rem, order.shape[0], True, np.empty(0), rows, normals, box, modes)


@_njit(numba.types.Tuple((A2, A1))(W2, RO2, RO1, I8, RO2, RO2, RO1, RI1, W1, WI1))
def faces(rows, normals, support, k, F, box, par, modes, key, rem):  # pragma: no cover - compiled
    """The part of ``build`` after the support function: the margin cap, then the face loop on
    the disks closest first, for the ``k`` point rows of :func:`seed_and_points`.

    ``support``: the shape's support function on ``normals[:k]``; ``par = (reach, delta_F,
    noise_floor, pad, 2.0)`` (the exponent a variable: ``x ** 2`` is libm's pow, as numpy's
    scalar power, not the product a compiler makes of a constant exponent). Writes the sort key
    ``dist - reach`` into ``key``. Where the faces depend on how ``np.argsort`` orders tied keys
    (see :func:`_face_loop`), or a key is NaN, this returns empty arrays: then call
    :func:`greedy_faces` with ``np.argsort(key[:k])``.
    """
    reach_F, delta_F, noise_floor, pad, two = par[0], par[1], par[2], par[3], par[4]
    any_cut = False
    for j in range(k):
        rows[j, PH] = support[j] + pad  # h_A: a face never comes closer to the shape
        any_cut |= (rows[j, PPROJ] - rows[j, PM]) < rows[j, PH]
    if any_cut:  # cap the margins of the disks whose face would cut the shape at its clearance
        m_max = rows[0, PM]
        for j in range(1, k):
            m_max = _max(m_max, rows[j, PM])
        thr = math.pow(reach_F + m_max, two)
        c = 0.0
        any_near = False
        for j in range(k):
            if _dot2(rows[j, PX], rows[j, PY], rows[j, PX], rows[j, PY], modes[EINSUM]) <= thr:
                dj = math.sqrt(_project(rows[j, PX], rows[j, PY], F, F.shape[0])[2])
                c = _min(c, dj) if any_near else dj
                any_near = True
        c = c + delta_F if any_near else np.inf
        cap = noise_floor if noise_floor > c else c  # max(c, noise_floor)
        for j in range(k):
            m = rows[j, PM]
            if (rows[j, PPROJ] - m) < rows[j, PH] and not (m <= cap or m != m):  # np.minimum(m, cap)
                rows[j, PM] = cap
    nan = False
    for j in range(k):
        rows[j, PREACH] = rows[j, PM] + rows[j, PE]  # each disk's full radius
        key[j] = rows[j, PDIST] - rows[j, PREACH]
        nan |= key[j] != key[j]
        rem[j] = j
    if nan:
        return np.empty((0, 2)), np.empty(0)
    return _face_loop(rem, k, False, key, rows, normals, box, modes)


@_njit(B1(RO2, RO2, RO1, F8, RI1))
def any_point_inside(P, A, b, tol, modes):  # pragma: no cover - compiled
    """``np.any(Polytope(A, b).contains(P, tol))`` (``P @ A.T <= b + tol`` on every face)."""
    mode = modes[GEMM] if P.shape[0] >= 2 else modes[VM]
    for j in range(P.shape[0]):
        inside = True
        for i in range(A.shape[0]):
            if not (_dot2(P[j, 0], P[j, 1], A[i, 0], A[i, 1], mode) <= b[i] + tol):
                inside = False
                break
        if inside:
            return True
    return False


def _match(got: list[np.ndarray], candidates: list[np.ndarray]) -> int | None:
    """The one rounding (``NAIVE``, ``FMA10``, ``FMA01``) that equals numpy's on every probe."""
    fits = [r for r in range(3) if all(np.array_equal(g, c[r]) for g, c in zip(got, candidates, strict=True))]
    return fits[0] if len(fits) == 1 else None


def calibrate(seed: int = 20240611) -> np.ndarray | None:
    """``modes`` (one rounding per call form, see :data:`DOT` ...) as numpy computes them here,
    or ``None`` where a call form matches none (or several) of the three roundings, or where the
    compiled arithmetic is not numpy's (plain products and sums, libm's ``hypot`` and ``pow``)."""
    rng = np.random.default_rng(seed)
    all_modes = np.array([NAIVE, FMA10, FMA01], dtype=np.int64)

    def rounds(X: np.ndarray, Y: np.ndarray) -> np.ndarray:  # (3, len(X)) for row pairs
        out = np.empty((3, len(X)))
        dot_pairs(np.ascontiguousarray(X), np.ascontiguousarray(Y), all_modes, out)
        return out

    def unit(k: int) -> np.ndarray:
        Y = rng.normal(size=(k, 2))
        return Y / np.hypot(Y[:, 0], Y[:, 1])[:, None]

    got: dict[int, list] = {form: [] for form in (DOT, GEMV, VM, GEMM, EINSUM)}
    cand: dict[int, list] = {form: [] for form in got}
    # (1, 2) @ (2,): one product per call.
    X, Y = rng.uniform(-5, 5, (200, 2)), unit(200)
    got[DOT].append(np.array([(X[j : j + 1] @ Y[j])[0] for j in range(len(X))]))
    cand[DOT].append(rounds(X, Y))
    for n in (2, 3, 5, 8, 17, 64, 361, 2000):  # (n, 2) @ (2,), also on a row of a matrix
        X, Y = rng.uniform(-5, 5, (n, 2)), unit(2)
        got[GEMV] += [X @ Y[0], np.take(X, np.arange(n), axis=0) @ Y[1]]
        cand[GEMV] += [rounds(X, np.repeat(Y[:1], n, 0)), rounds(X, np.repeat(Y[1:], n, 0))]
    for n, k in ((2, 3), (2, 4), (3, 4), (4, 5), (5, 4), (17, 6), (64, 24), (361, 14), (2000, 24), (4, 7)):
        X, Y = rng.uniform(-5, 5, (n, 2)), unit(k)  # (n, 2) @ (2, k)
        got[GEMM].append((X @ Y.T).ravel())
        cand[GEMM].append(rounds(np.repeat(X, k, 0), np.tile(Y, (n, 1))))
        got[VM].append((X[:1] @ Y.T).ravel())  # (1, 2) @ (2, k)
        cand[VM].append(rounds(np.repeat(X[:1], k, 0), Y))
    for n in (1, 2, 3, 64, 361, 2000):
        X, Y = rng.uniform(-5, 5, (n, 2)), unit(n)
        got[EINSUM].append(np.einsum("ij,ij->i", Y, X))
        cand[EINSUM].append(rounds(Y, X))
    modes = np.array([_match(got[form], cand[form]) if got[form] else None for form in sorted(got)], dtype=object)
    # Plain arithmetic: the compiled elementwise x0 y0 + x1 y1 is numpy's, and so are libm's
    # hypot and pow (numpy's scalar x ** 2).
    X, Y = rng.uniform(-5, 5, (500, 2)), unit(500)
    plain = np.array_equal(rounds(X, Y)[NAIVE], X[:, 0] * Y[:, 0] + X[:, 1] * Y[:, 1])
    x, y = rng.uniform(-5, 5, 300), rng.uniform(-5, 5, 300) * rng.choice([1.0, 1e-3, 1e-9], 300)
    lib = np.empty((3, 300))
    libm_probe(x, y, 2.0, lib)
    plain &= np.array_equal(lib[0], np.hypot(x, y)) and np.array_equal(lib[2], x * x + y * y)
    plain &= np.array_equal(lib[1], np.array([np.float64(v) ** 2 for v in x]))
    if not plain or any(m is None for m in modes):
        logger.warning(
            "free region kernels off (the numpy code runs, same results, slower): numpy's roundings %s "
            "(plain IEEE: %s)", modes.tolist(), plain,
        )  # fmt: skip
        return None
    out = modes.astype(np.int64)
    out.setflags(write=False)
    return out


#: Roundings of numpy's products here (``calibrate()``), or ``None``: use the numpy code.
MODES = calibrate()
