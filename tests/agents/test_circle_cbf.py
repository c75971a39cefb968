"""Checks of the circle-cover CBF filter: covers, constraint signs and QP feasibility."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.circle_cbf import CircleCBFAgent, circle_cover
from sos_safety import InputError, Pose2D, se2_exp

N_BEAMS = 360
RECT = np.array([[0.315, 0.15], [-0.315, 0.15], [-0.315, -0.15], [0.315, -0.15]])
LOW, HIGH = np.array([-0.5, -0.5, -1.0]), np.array([0.5, 0.5, 1.0])
ANGLES = -math.pi + 2 * math.pi * np.arange(N_BEAMS) / N_BEAMS


def make(circles: int, **kw) -> CircleCBFAgent:
    return CircleCBFAgent(RECT, N_BEAMS, 5.0, LOW, HIGH, circles=circles, **kw)


def obs_with_point(distance: float | None, angle: float = 0.0) -> np.ndarray:
    r = np.full(N_BEAMS, 5.0)
    if distance is not None:
        r[int(np.argmin(np.abs(ANGLES - angle)))] = distance
    return np.concatenate([r, np.zeros(11)])


def test_circumscribed_circle_covers_vertices():
    c, r = circle_cover(RECT, 1)
    assert c.shape == (1, 2)
    assert np.all(np.linalg.norm(RECT - c[0], axis=1) <= r[0] + 1e-12)
    assert r[0] == pytest.approx(math.hypot(0.315, 0.15))


def test_three_circles_cover_rectangle():
    c, r = circle_cover(RECT, 3)
    X, Y = np.meshgrid(np.linspace(-0.315, 0.315, 201), np.linspace(-0.15, 0.15, 101))
    P = np.stack([X.ravel(), Y.ravel()], axis=1)
    inside = np.linalg.norm(P[:, None, :] - c[None, :, :], axis=2) <= r[None, :] + 1e-12
    assert inside.any(axis=1).all()
    assert np.all(r < circle_cover(RECT, 1)[1][0])  # the chain is tighter than one circle
    assert np.allclose(c[:, 1], 0.0)  # along the long (x) axis


def test_cover_rejects_bad_count():
    with pytest.raises(ValueError):
        circle_cover(RECT, 2)


@pytest.mark.parametrize("circles", [1, 3])
def test_obstacle_ahead_slows_down(circles):
    agent = make(circles)
    action, diag = agent.predict(obs_with_point(0.6), {"reference": Pose2D(1.0, 0.0, 0.0)})
    assert diag.nominal[0] == pytest.approx(0.5)
    assert action[0] < diag.nominal[0] - 0.05
    assert diag.status == "ok" and diag.certified is False


@pytest.mark.parametrize("circles", [1, 3])
def test_free_space_returns_nominal(circles):
    agent = make(circles)
    ref = Pose2D(0.8, 0.3, 0.4)
    action, diag = agent.predict(obs_with_point(None), {"reference": ref})
    np.testing.assert_allclose(action, agent.proportional(ref), atol=1e-6)
    # a point far behind (outside the CBF's reach) changes nothing either
    action2, _ = agent.predict(obs_with_point(2.5, math.pi), {"reference": ref})
    np.testing.assert_allclose(action2, diag.nominal, atol=1e-5)


@pytest.mark.parametrize("circles", [1, 3])
def test_solution_satisfies_constraints(circles):
    rng = np.random.default_rng(3)
    agent = make(circles)
    for _ in range(10):
        r = np.full(N_BEAMS, 5.0)
        idx = rng.choice(N_BEAMS, 40, replace=False)
        r[idx] = rng.uniform(0.5, 2.0, 40)
        ref = Pose2D(*rng.uniform([-1, -1, -1], [1, 1, 1]))
        u, diag = agent.predict(np.concatenate([r, np.zeros(11)]), {"reference": ref})
        if diag.status != "ok":
            assert np.all(u == 0)
            continue
        assert len(diag.b) > 0
        assert np.all(diag.A @ u <= diag.b + 1e-6)
        assert np.all(u >= LOW - 1e-9) and np.all(u <= HIGH + 1e-9)


def test_constraint_is_the_barrier_derivative():
    """2 (p - c)^T J u = -dh/dt, checked by moving the body with the twist for a small time."""
    agent = make(3)
    p = np.array([0.9, 0.4])
    A, b = agent.constraints(p[None, :])
    u = np.array([0.3, -0.1, 0.7])
    eps = 1e-6
    T = se2_exp(u, eps)  # new body pose in the old body frame
    for row, c, rad in zip(A, agent.centres, agent.radii, strict=True):
        h0 = np.sum((p - c) ** 2) - (rad + agent.margin) ** 2
        c_new = T.transform(c[None, :])[0]
        h1 = np.sum((p - c_new) ** 2) - (rad + agent.margin) ** 2
        assert row @ u == pytest.approx(-(h1 - h0) / eps, rel=1e-4, abs=1e-6)
    np.testing.assert_allclose(b, agent.gamma * (np.sum((p - agent.centres) ** 2, 1) - (agent.radii + 0.05) ** 2))


def test_infeasible_stops():
    # surrounded at a distance inside the margin: no twist can increase every h
    agent = make(1, margin=0.3)
    r = np.full(N_BEAMS, 0.4)
    u, diag = agent.predict(np.concatenate([r, np.zeros(11)]), {"reference": Pose2D(1, 0, 0)})
    assert diag.status == "infeasible"
    assert np.all(u == 0)


def test_bad_input():
    agent = make(1)
    obs = obs_with_point(None)
    obs[-1] = np.inf
    with pytest.raises(InputError):
        agent.predict(obs, {"reference": Pose2D(1, 0, 0)})
    with pytest.raises(ValueError):
        make(1, gamma=-1.0)
    with pytest.raises(ValueError):
        CircleCBFAgent.for_env(None, nominal="magic")
