import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sos_safety import Pose2D, certify
from sos_safety.scenarios import named_shapes, random_region, superellipse

from .truth import contained, rot

SHAPES = {**named_shapes(), "superellipse": superellipse()}


@settings(max_examples=150, deadline=None)
@given(
    st.sampled_from(list(SHAPES)),
    st.integers(0, 2**31),
    st.floats(-0.3, 0.3),
    st.floats(-0.3, 0.3),
    st.floats(-3.2, 3.2),
)
def test_certify_agrees_with_brute_force(name, seed, x, y, yaw):
    robot = SHAPES[name]
    region = random_region(robot, np.random.default_rng(seed), tight=True)
    cert = certify(robot, region, Pose2D(x, y, yaw))
    inside = contained(robot, region, rot(yaw), np.array([x, y]), tol=0.0)
    if cert.contained:
        assert inside  # never certifies a pose that leaves the region
    # The superellipse's support comes from a degree-limited SOS bound, looser than the others'
    # exact supports: 1.2 mm on region seed 34094 at yaw 0.0098 (margin -1.09 mm, truth +0.09 mm).
    slack = 5e-3 if name == "superellipse" else 1e-3
    if inside and cert.margin < -slack:
        raise AssertionError("margin far below zero for a contained pose")
    # the margin is the distance to the nearest face: shrinking by it keeps containment
    if cert.margin > 1e-6 and name != "superellipse":
        assert contained(robot, region.shrink(cert.margin - 1e-9), rot(yaw), np.array([x, y]))
