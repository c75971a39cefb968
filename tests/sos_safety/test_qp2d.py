import cvxpy as cp
import numpy as np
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
@given(st.integers(0, 2**32 - 1), st.sampled_from(["pd", "rank1", "zero", "iso"]), st.integers(0, 9))
def test_matches_a_conic_solver(seed, kind, m):
    rng = np.random.default_rng(seed)
    L = rng.normal(size=(2, 2))
    H = {"pd": L @ L.T, "rank1": np.outer(L[0], L[0]), "zero": np.zeros((2, 2)), "iso": np.eye(2) * rng.random()}[kind]
    g, G = rng.normal(size=2), rng.normal(size=(m, 2))
    h, r = rng.normal(size=m) * 0.5 + 0.3, rng.random() + 0.1
    v, f = solve_qp2(H, g, G, h, r, feas_tol=1e-9)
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
    v, f = solve_qp2_batch(H, g, G, h, 0.7)
    for k in range(3):
        vk, fk = solve_qp2(H[k], g[k], G[k], h[k], 0.7)
        assert np.allclose(v[k], vk) and np.isclose(f[k], fk)
