import cvxpy as cp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sos_safety.qp2d import solve_qp2, solve_qp2_batch


def reference(H, g, G, h, r):
    x = cp.Variable(2)
    cons = [cp.norm(x) <= r] + ([G @ x <= h] if len(h) else [])
    prob = cp.Problem(cp.Minimize(cp.quad_form(x, cp.psd_wrap(H)) + 2 * g @ x), cons)
    prob.solve(solver=cp.CLARABEL)
    return prob


@settings(max_examples=150, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.sampled_from(["pd", "rank1", "zero", "iso"]),
    st.integers(0, 9),
    st.sampled_from(["numba", "numpy"]),
)
def test_matches_a_conic_solver(seed, kind, m, backend):
    rng = np.random.default_rng(seed)
    L = rng.normal(size=(2, 2))
    H = {"pd": L @ L.T, "rank1": np.outer(L[0], L[0]), "zero": np.zeros((2, 2)), "iso": np.eye(2) * rng.random()}[kind]
    g, G = rng.normal(size=2), rng.normal(size=(m, 2))
    h, r = rng.normal(size=m) * 0.5 + 0.3, rng.random() + 0.1
    v, f = solve_qp2(H, g, G, h, r, feas_tol=1e-9, backend=backend)
    prob = reference(H, g, G, h, r)
    if prob.status == "infeasible":
        assert v is None
        return
    assert v is not None
    assert np.linalg.norm(v) <= r * (1 + 1e-9)
    if m:
        assert np.all(G @ v <= h + 1e-9)
    assert np.isclose(f, v @ H @ v + 2 * g @ v, rtol=1e-12, atol=1e-12)
    assert abs(f - prob.value) <= 1e-6 * (1 + abs(prob.value))


def test_batch_equals_singles():
    rng = np.random.default_rng(3)
    H = np.stack([np.eye(2), np.diag([2.0, 0.0]), np.diag([1.0, 3.0])])
    g = rng.normal(size=(3, 2))
    G = rng.normal(size=(3, 6, 2))
    h = np.abs(rng.normal(size=(3, 6)))
    for backend in ("numba", "numpy"):
        v, f = solve_qp2_batch(H, g, G, h, 0.7, backend=backend)
        for k in range(3):
            vk, fk = solve_qp2(H[k], g[k], G[k], h[k], 0.7, backend=backend)
            assert np.allclose(v[k], vk) and np.isclose(f[k], fk)


# ----------------------------------------------------------------------------------------------
# The compiled kernel (backend="numba", the default) against the numpy reference path
# ----------------------------------------------------------------------------------------------
#: Both paths compute the winning candidate by the same closed-form expressions (a dozen float64
#: operations on quantities of order r and |H| r^2 + |g| r), so they differ by rounding only:
#: a few ulps of those scales. The circle candidates are Newton-polished until the step is below
#: POLISH_STOP (1e-14 rad) in both, i.e. to r * 1e-14. 1e-12 relative leaves a factor ~100.
AGREE = 1e-12


def _hessians(rng, kind: str, B: int) -> np.ndarray:
    L = rng.normal(size=(B, 2, 2))
    if kind == "pd":
        return L @ L.transpose(0, 2, 1)
    if kind == "rank1":
        return np.einsum("bi,bj->bij", L[:, 0], L[:, 0])
    if kind == "zero":
        return np.zeros((B, 2, 2))
    if kind == "iso":  # f's Hessian isotropic: with g = 0 constant on the circle
        return np.eye(2) * rng.random((B, 1, 1))
    if kind == "tiny_aniso":  # |c4| ~ 1e-14 |c3|: the quartic degenerates to a cubic
        return np.eye(2) + 1e-14 * (L @ L.transpose(0, 2, 1))
    raise AssertionError(kind)


def _degenerate_rows(rng, kind: str, B: int, m: int, r: float, H: np.ndarray, g: np.ndarray):
    """Rows ``G, h`` of a degenerate kind (see test_kernel_equals_numpy_on_degenerate_problems)."""
    G = rng.normal(size=(B, m, 2))
    h = rng.normal(size=(B, m)) * 0.5 * r + 0.3 * r
    if kind == "parallel" and m >= 2:  # rows that are multiples (same or opposite) of row 0
        G[:, 1:] = G[:, :1] * rng.choice([-2.0, -1.0, 0.5, 1.0, 3.0], size=(B, m - 1, 1))
        h[:, 1:] = rng.normal(size=(B, m - 1)) * 0.3 * r
    elif kind == "through_optimum":  # every row passes through the unconstrained minimizer
        x0 = -(np.linalg.pinv(H) @ g[:, :, None])[:, :, 0]
        h = (G @ x0[:, :, None])[:, :, 0]
    elif kind == "through_circle_point" and m >= 2:  # rows 0 and 1 meet on the circle
        phi = rng.uniform(0, 2 * np.pi, B)
        p = r * np.stack([np.cos(phi), np.sin(phi)], axis=1)
        h[:, :2] = (G[:, :2] @ p[:, :, None])[:, :, 0]
    elif kind == "infeasible" and m >= 1:  # a row that every point of the disk violates
        h[:, 0] = -r * (1.0 + rng.random(B)) * np.linalg.norm(G[:, 0], axis=1)
    elif kind == "slab" and m >= 2:  # two opposite rows: a slab, empty for some draws
        G[:, 1] = -G[:, 0]
        h[:, 1] = -h[:, 0] + rng.normal(size=B) * 0.05 * r
    elif kind == "far":  # rows no point of the disk can violate: only the disk constrains
        h = np.abs(h) + 2.0 * r * np.linalg.norm(G, axis=2)
    return G, h


def _check_agreement(H, g, G, h, r, feas_tol, strict_v: np.ndarray) -> None:
    v_ref, f_ref = solve_qp2_batch(H, g, G, h, r, feas_tol, backend="numpy")
    v, f = solve_qp2_batch(H, g, G, h, r, feas_tol, backend="numba")
    np.testing.assert_array_equal(np.isfinite(f), np.isfinite(f_ref))  # the same problems infeasible
    fin = np.isfinite(f)
    assert np.all(np.isnan(v[~fin])) and np.all(np.isinf(f[~fin]))
    scale = np.abs(H).sum(axis=(1, 2)) * r * r + np.abs(g).sum(axis=1) * r + 1.0
    assert np.all(np.abs(f[fin] - f_ref[fin]) <= AGREE * scale[fin])
    # the kernel's point is feasible and has the value it reports
    vf = v[fin]
    assert np.all(np.hypot(vf[:, 0], vf[:, 1]) <= r * (1 + 1e-9))
    if G.shape[1]:
        # the kernel checks its own rounding of G v (two products and a sum, a few ulps of
        # |G| r), which may differ from this product's by as much
        ulps = 1e-14 * (np.linalg.norm(G[fin], axis=2) * r + np.abs(h[fin]))
        assert np.all((G[fin] @ vf[:, :, None])[:, :, 0] <= h[fin] + feas_tol + ulps)
    value = np.einsum("bi,bij,bj->b", vf, H[fin], vf) + 2 * (g[fin] * vf).sum(axis=1)
    assert np.all(np.abs(value - f[fin]) <= AGREE * scale[fin])
    # Where the minimizer is unique up to ties that need an exact coincidence of continuous
    # draws, both pick the same candidate; elsewhere (H singular, f constant on a segment or on
    # the circle) the first of several tied points may differ, and only the value must agree.
    sel = fin & strict_v
    np.testing.assert_allclose(v[sel], v_ref[sel], rtol=0, atol=AGREE * max(r, 1.0))


@settings(max_examples=200, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.sampled_from(["pd", "rank1", "zero", "iso", "tiny_aniso"]),
    st.integers(0, 12),
    st.sampled_from([1e-12, 4e-10]),
)
def test_kernel_equals_numpy_on_random_problems(seed, kind, m, feas_tol):
    """Random problems of every kind of H. ``feas_tol`` > 0 as in every caller: with 0, the
    optimal candidate, on a face, is accepted or rejected by a rounding error of ``G v - h``
    (either path, independently), which is why the callers tighten ``h`` and pass a tolerance."""
    rng = np.random.default_rng(seed)
    B = 6
    H = _hessians(rng, kind, B)
    g = rng.normal(size=(B, 2)) * rng.choice([1e-3, 1.0, 10.0], size=(B, 1))
    G = rng.normal(size=(B, m, 2))
    r = rng.random() + 0.1
    h = rng.normal(size=(B, m)) * 0.5 + 0.3
    x0 = -(np.linalg.pinv(H) @ g[:, :, None])[:, :, 0]
    _check_agreement(H, g, G, h, r, feas_tol, np.full(B, kind in ("pd", "tiny_aniso")))
    # the caller's unconstrained minimizers (the controller passes them) give the same result
    v1, f1 = solve_qp2_batch(H, g, G, h, r, feas_tol, x0=x0)
    v2, f2 = solve_qp2_batch(H, g, G, h, r, feas_tol, x0=x0, backend="numpy")
    np.testing.assert_array_equal(np.isfinite(f1), np.isfinite(f2))


@settings(max_examples=200, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.sampled_from(["pd", "rank1", "zero", "iso"]),
    st.sampled_from(["parallel", "through_optimum", "through_circle_point", "infeasible", "slab", "far"]),
    st.integers(0, 40),
    st.booleans(),
)
def test_kernel_equals_numpy_on_degenerate_problems(seed, h_kind, row_kind, m, on_disk):
    """Parallel and opposite faces, faces through the unconstrained optimum or meeting on the
    circle, empty feasible sets, redundant faces only, singular H, many faces; ``on_disk``:
    large linear terms, which put the optimum on the circle."""
    rng = np.random.default_rng(seed)
    B = 6
    r = rng.random() + 0.1
    H = _hessians(rng, h_kind, B)
    g = rng.normal(size=(B, 2)) * (20.0 if on_disk else 1.0)
    if h_kind == "iso" and not on_disk:
        g[::2] = 0.0  # f constant on the circle: only the fixed circle points and ties
    G, h = _degenerate_rows(rng, row_kind, B, m, r, H, g)
    _check_agreement(H, g, G, h, r, 4e-10, np.full(B, h_kind == "pd"))


@settings(max_examples=300, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.sampled_from(["pd", "rank1", "zero", "iso", "tiny_aniso"]),
    st.sampled_from([0.0, 1e-3, 1.0, 20.0]),
    st.booleans(),
)
def test_circle_bound_is_below_f_on_the_circle(seed, kind, g_scale, skew):
    """The kernel skips the circle's candidates where this bound exceeds the best value found:
    it must lie below ``f`` at every point of the circle (dense sampling, brute force), for
    every kind of H, symmetric or not (``f`` reads the symmetric part)."""
    from sos_safety.qp2d import _circle_lower_bound

    rng = np.random.default_rng(seed)
    H = _hessians(rng, kind, 1)[0]
    if skew:
        H = H + np.array([[0.0, 1.0], [-1.0, 0.0]]) * rng.normal() * 0.1
    g = rng.normal(size=2) * g_scale
    r = rng.random() + 0.05
    phi = np.linspace(0.0, 2.0 * np.pi, 20001)
    V = r * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    f = np.einsum("ki,ij,kj->k", V, H, V) + 2.0 * V @ g
    assert _circle_lower_bound(H[0, 0], H[0, 1], H[1, 0], H[1, 1], g[0], g[1], r) <= f.min()


def test_kernel_on_empty_and_zero_rows():
    """No rows at all, and zero rows (``0 v <= h``: all or nothing)."""
    rng = np.random.default_rng(5)
    H = _hessians(rng, "pd", 4)
    g = rng.normal(size=(4, 2))
    _check_agreement(H, g, np.zeros((4, 0, 2)), np.zeros((4, 0)), 0.7, 4e-10, np.full(4, True))
    G = rng.normal(size=(4, 3, 2))
    G[:, 1] = 0.0
    h = np.abs(rng.normal(size=(4, 3)))
    h[1::2, 1] = -1.0  # 0 <= -1: infeasible
    _check_agreement(H, g, G, h, 0.7, 4e-10, np.full(4, True))
    assert np.isinf(solve_qp2_batch(H, g, G, h, 0.7)[1][1::2]).all()


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_constant_on_the_circle(backend):
    """H = c I and g = 0 (the controller's w = 0 branch with an isotropic Q_p and the reference
    at the origin): the quartic vanishes; the numpy path once raised here (a subnormal floor
    of its leading coefficient made the companion matrix NaN)."""
    G = np.array([[1.0, 0.5], [-0.3, 1.0]])
    h = np.array([0.2, -0.1])
    for c in (0.0, 2.0):
        v, f = solve_qp2(c * np.eye(2), np.zeros(2), G, h, 0.6, 4e-10, backend=backend)
        prob = reference(c * np.eye(2), np.zeros(2), G, h, 0.6)
        assert v is not None and abs(f - prob.value) <= 1e-6 * (1 + abs(prob.value))
        assert np.all(G @ v <= h + 4e-10) and np.linalg.norm(v) <= 0.6 * (1 + 1e-9)


def test_unknown_backend_raises():
    with pytest.raises(ValueError, match="backend"):
        solve_qp2_batch(np.eye(2)[None], np.zeros((1, 2)), np.zeros((1, 0, 2)), np.zeros((1, 0)), 1.0, backend="c")


def test_kernels_compile_without_a_writable_cache(monkeypatch):
    """Where numba has no writable cache location (read-only install, no home), it raises at
    decoration with cache=True; the kernels must then be compiled without a cache."""
    import numba

    from sos_safety import qp2d

    real = numba.njit

    def no_cache_dir(*args, cache=False, **kwargs):
        if cache:
            raise RuntimeError("cannot cache function 'twice': no locator available for file 'x.py'")
        return real(*args, cache=cache, **kwargs)

    monkeypatch.setattr(qp2d.numba, "njit", no_cache_dir)

    def twice(x):
        return 2.0 * x

    assert qp2d._njit("f8(f8)")(twice)(3.0) == 6.0
