"""The independent command check of :mod:`agents.rollout` against a brute-force sweep."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.rollout import CHECK_RESOLUTION, command_certified, command_margin
from sos_safety import Polygon, Polytope, se2_exp

RECT = Polygon.rectangle(length=0.63, width=0.3)


def brute_force_margin(robot: Polygon, region: Polytope, twist, dt: float, n: int = 2000) -> tuple[float, float]:
    """Smallest face slack of the robot's vertices at n + 1 poses along the motion (the start included).

    Also returns how far the sampled minimum can sit above the continuous one: a vertex at radius
    r moves with speed at most |v| + |w| r and acceleration at most |w| (|v| + |w| r), so a face
    slack between two samples h apart dips at most that acceleration times h^2 / 8 below them.
    """
    worst = np.inf
    for t in np.linspace(0.0, dt, n + 1):
        pts = se2_exp(twist, t).transform(robot.vertices)
        worst = min(worst, float((region.b - pts @ region.A.T).min()))
    radius = float(np.linalg.norm(robot.vertices, axis=1).max())
    wz = abs(twist[2])
    acceleration = wz * (float(np.hypot(twist[0], twist[1])) + wz * radius)
    return worst, acceleration * (dt / n) ** 2 / 8.0


@settings(max_examples=300, deadline=None)
@given(
    half=st.tuples(st.floats(0.35, 0.8), st.floats(0.35, 0.8), st.floats(0.16, 0.6), st.floats(0.16, 0.6)),
    twist=st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-1.0, 1.0)),
    dt=st.floats(0.02, 1.0),
)
def test_command_check_is_sound_and_tight_against_a_dense_sweep(half, twist, dt):
    front, back, left, right = half
    region = Polytope(
        np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]), np.array([front, back, left, right])
    )
    ok = command_certified(RECT, region, np.array(twist), dt)
    sampled, sampling_error = brute_force_margin(RECT, region, twist, dt)
    margin = command_margin(RECT, region, np.array(twist), dt)
    # sound (never above the continuous minimum, which is within sampling_error below the sampled
    # one) and tight to its stated resolution
    assert sampled - sampling_error - CHECK_RESOLUTION - 1e-9 <= margin <= sampled + 1e-9
    assert ok == (margin >= 0.0 or not any(twist))


def test_zero_twist_and_a_motion_through_a_face():
    region = Polytope(np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]), np.array([0.4, 0.4, 0.2, 0.2]))
    assert command_certified(RECT, region, np.zeros(3), 0.1)
    assert command_certified(RECT, region, np.array([0.5, 0.0, 0.0]), 0.1)  # 5 cm of the 8.5 cm room
    assert not command_certified(RECT, region, np.array([0.5, 0.0, 0.0]), 0.2)  # 10 cm: through the front
    # a pure rotation swings the corners (at 0.35 m from the centre) through the 0.2 m side faces
    assert not command_certified(RECT, region, np.array([0.0, 0.0, 1.0]), 0.5)
    # the forward step that leaves the region leaves it by exactly 0.1 - 0.085 m
    assert command_margin(RECT, region, np.array([0.5, 0.0, 0.0]), 0.2) == pytest.approx(-0.015)
