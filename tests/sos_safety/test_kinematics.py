import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sos_safety import Pose2D, se2_exp, se2_log
from sos_safety.kinematics import (
    screw_polynomials,
    screw_pose,
    screw_rotation,
    screw_to_twist,
    screw_translation_matrix,
)

from .truth import motion_matrix, rot


@settings(max_examples=100, deadline=None)
@given(st.sampled_from([-1, 0, 1]), st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(0.01, 2.0))
def test_screw_pose_is_the_exponential_of_the_twist(w, vx, vy, theta):
    v = np.array([vx, vy])
    omega_max, dt = 1.3, theta / 1.3
    pose = screw_pose(w, v, theta)
    by_exp = se2_exp(screw_to_twist(w, v, omega_max), dt)
    assert np.allclose(pose.as_array(), by_exp.as_array(), atol=1e-12)
    assert np.allclose(screw_translation_matrix(w, theta), motion_matrix(w, theta), atol=1e-12)
    assert np.allclose(screw_rotation(w, theta), rot(w * theta), atol=1e-12)


def test_se2_exp_small_rotation_series_is_continuous():
    a = se2_exp(np.array([0.4, -0.1, 1e-11]), 0.1).as_array()
    b = se2_exp(np.array([0.4, -0.1, 1e-6]), 0.1).as_array()
    assert np.allclose(a, b, atol=1e-7)
    # a full circle of radius v / omega returns to the start
    c = se2_exp(np.array([0.5, 0.0, 1.0]), 2 * math.pi)
    assert np.allclose([c.x, c.y], 0.0, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3.14, 3.14))
def test_se2_log_inverts_se2_exp(vx, vy, w):
    twist = np.array([vx, vy, w])
    assert np.allclose(se2_log(se2_exp(twist, 1.0)), twist, atol=1e-9)


def test_se2_log_wraps_the_angle_and_is_smooth_at_zero():
    # a pose turned by 2 pi + 0.1 is the pose turned by 0.1
    np.testing.assert_allclose(se2_log(Pose2D(1.0, 0.5, 2 * math.pi + 0.1)), se2_log(Pose2D(1.0, 0.5, 0.1)))
    np.testing.assert_allclose(se2_log(Pose2D(1.0, 0.5, 1e-12)), se2_log(Pose2D(1.0, 0.5, 1e-6)), atol=1e-6)


@pytest.mark.parametrize("w", [-1, 0, 1])
def test_polynomial_form_matches_numeric(w):
    theta = 0.37
    R, p = screw_polynomials(theta)
    for v in np.random.default_rng(0).normal(size=(5, 2)):
        u = np.array([w, *v])
        Rn = np.array([[R[i][j](u) for j in range(2)] for i in range(2)])
        pn = np.array([p[i](u) for i in range(2)])
        assert np.allclose(Rn, rot(w * theta))
        assert np.allclose(pn, motion_matrix(w, theta) @ v)
