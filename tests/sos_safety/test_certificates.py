import math

import numpy as np
import pytest

from sos_safety import Ellipse, Polygon, Polynomial, SemialgebraicSet
from sos_safety.certificates import SOS_BOUND_PAD, QuadraticModule, SupportEvaluator, sos_upper_bounds


@pytest.mark.parametrize("robot", [Polygon.hexagon(0.3), Polygon.rectangle(), Ellipse((0.3, 0.12))])
def test_quadratic_module_bound_is_the_support_function(robot):
    """Farkas (polygon) and the S-lemma (ellipse): the lowest-order certificate is exact."""
    angles = np.linspace(0, 2 * np.pi, 9, endpoint=False)
    D = np.stack([np.cos(angles), np.sin(angles)], 1)
    bounds = sos_upper_bounds(robot, [Polynomial.linear(0.0, d) for d in D])
    assert np.allclose(bounds - SOS_BOUND_PAD, robot.support(D), atol=1e-6)


@pytest.mark.parametrize("scale", [0.1, 1.0])
def test_superellipse_support_matches_hoelder_closed_form(scale):
    """Also for a shape a few centimetres across, whose certificates' data are badly scaled (its
    SOS programs fail without Clarabel's equilibration)."""
    a, b = 0.32 * scale, 0.16 * scale
    shape = SemialgebraicSet.superellipse(a, b, 4)
    evaluator = SupportEvaluator(shape)
    assert not evaluator.exact
    rng = np.random.default_rng(0)
    D = rng.normal(size=(500, 2))
    # max of d^T x over x1^4/a^4 + x2^4/b^4 <= 1 is the dual (4/3)-norm of (a d1, b d2)
    exact = (np.abs(a * D[:, 0]) ** (4 / 3) + np.abs(b * D[:, 1]) ** (4 / 3)) ** 0.75
    h = evaluator(D)
    assert np.all(h >= exact)  # a certificate never under-estimates
    # Tight to 1e-4 at the nominal size; the small shape's programs end less tight (about 3e-4).
    assert np.all(h - exact <= (1e-4 if scale == 1.0 else 1e-3) * np.linalg.norm(D, axis=1))
    # the radius bound is an upper bound of max |x| and close to it
    true_r = np.linalg.norm(shape.boundary(4096), axis=1).max()
    assert true_r <= shape.radius <= true_r + 1e-3


def test_gram_map_reproduces_polynomial_identity():
    """coef(sigma_0 + f sigma_1) = C g for random PSD Gram matrices, checked by evaluation."""
    shape = Ellipse((0.4, 0.2))
    qm = QuadraticModule(shape)
    rng = np.random.default_rng(2)
    L = rng.normal(size=(3, 3))
    G0 = L @ L.T
    lam = 0.7
    g = np.zeros(qm.n_vars)
    off, side = qm.blocks[0]
    k = 0
    for c in range(side):
        for r in range(c + 1):
            g[off + k] = G0[r, c] * (1 if r == c else math.sqrt(2))
            k += 1
    g[qm.blocks[1][0]] = lam
    coef = qm.C @ g
    x = rng.normal(size=(20, 2))
    basis = np.stack([np.ones(20), x[:, 0], x[:, 1]], 1)  # [1, x1, x2]
    sigma0 = np.einsum("ni,ij,nj->n", basis, G0, basis)
    expected = sigma0 + lam * shape.polynomials[0](x)
    got = sum(coef[i] * np.prod(x ** np.array(e), axis=1) for i, e in enumerate(qm.coef_basis))
    assert np.allclose(got, expected)


def test_unbounded_polynomial_set_is_rejected():
    from sos_safety import GeometryError

    strip = Polynomial({(0, 0): 1.0, (0, 2): -1.0})  # |x2| <= 1: unbounded in x1
    with pytest.raises(GeometryError, match="bounded"):
        SemialgebraicSet([strip])
