import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sos_safety import Ellipse, GeometryError, InputError, Polygon, Polytope, Pose2D, SemialgebraicSet
from sos_safety.geometry import polygon_area
from sos_safety.scenarios import named_shapes


def test_named_constructors_are_centred_and_sized():
    r = Polygon.rectangle(0.63, 0.3)
    assert np.allclose(np.sort(np.abs(r.vertices[:, 0])), [0.315] * 4)
    assert np.isclose(r.radius, math.hypot(0.315, 0.15))
    tri = Polygon.triangle(0.6, 0.45)
    assert np.allclose(tri.vertices.mean(axis=0), 0.0)  # centroid at the origin
    hexa = Polygon.hexagon(0.3)
    assert np.allclose(np.linalg.norm(hexa.vertices, axis=1), 0.3)
    assert Polygon.diamond().vertices.shape == (4, 2)


def test_clockwise_input_is_reordered_and_halfplanes_round_trip():
    V = np.array([[1.0, 0], [0, -1], [-1, 0], [0, 1]])  # clockwise diamond
    P = Polygon(V)
    Q = Polygon.from_halfplanes(P.normals, P.offsets)
    assert np.isclose(abs(polygon_area(P.vertices)), 2.0)
    pts = np.random.default_rng(0).uniform(-1.2, 1.2, (500, 2))
    assert np.array_equal(P.contains(pts), Q.contains(pts))
    assert np.array_equal(P.contains(pts), np.abs(pts).sum(axis=1) <= 1.0)


@pytest.mark.parametrize(
    "vertices, message",
    [
        ([[0, 0], [1, 0]], "at least 3"),
        ([[0, 0], [1, 0], [2, 0]], "zero area"),
        ([[0, 0], [2, 0], [1, 0.2], [2, 2], [0, 2]], "not strictly convex"),
        ([[0, 0], [1, 0], [1, 0], [0, 1]], "repeated"),
        ([[0, 0], [1, np.nan], [0, 1]], "NaN"),
        (np.zeros((3, 3)), "shape"),
    ],
)
def test_bad_polygons_raise_named_errors(vertices, message):
    with pytest.raises(GeometryError, match=message):
        Polygon(np.asarray(vertices, dtype=float))


@pytest.mark.parametrize(
    "A, b, message",
    [
        ([[1, 0], [0, 1]], [1, 1], "unbounded"),
        ([[1, 0], [-1, 0], [0, 1], [0, -1]], [1, -2, 1, 1], "empty"),
        ([[1, 0], [-1, 0], [0, 1], [0, -1]], [1, -1, 1, 1], "degenerate|empty"),
        ([[1, 0], [-1, 0], [0, 1], [0, -1]], [1, 1, np.inf, 1], "NaN or inf"),
        ([[1, 0], [-1, 0], [0, 1]], [1, 1], "entries"),
        ([[0, 0], [-1, 0], [0, 1], [1, -1]], [1, 1, 1, 1], "zero"),
        (np.ones((4, 4)), np.ones(4), "shape"),
        (np.ones((4, 3)), np.ones(4), "unbounded"),
    ],
)
def test_bad_regions_raise_named_errors(A, b, message):
    with pytest.raises(GeometryError, match=message):
        Polytope(np.asarray(A, dtype=float), np.asarray(b, dtype=float))


def test_ellipse_and_superellipse_validation():
    with pytest.raises(GeometryError, match="positive"):
        Ellipse((0.3, -0.1))
    with pytest.raises(GeometryError, match="even"):
        SemialgebraicSet.superellipse(0.3, 0.2, 3)


@settings(max_examples=50, deadline=None)
@given(st.sampled_from(list(named_shapes())), st.floats(-math.pi, math.pi))
def test_support_function_matches_brute_force(name, angle):
    shape = named_shapes()[name]
    d = np.array([math.cos(angle), math.sin(angle)]) * 1.7
    t = np.linspace(0, 2 * np.pi, 20000)
    if isinstance(shape, Polygon):
        # sample the boundary densely along the edges
        V = shape.vertices
        s = np.linspace(0, 1, 200)[:, None, None]
        pts = (V[None] * (1 - s) + np.roll(V, -1, 0)[None] * s).reshape(-1, 2)
    else:
        a, b = shape.semi_axes
        pts = np.stack([a * np.cos(t), b * np.sin(t)], 1)
    assert shape.support(d[None])[0] == pytest.approx((pts @ d).max(), abs=1e-6)


def test_polytope_normalizes_rows_and_transforms():
    P = Polytope(np.array([[2.0, 0], [0, 3], [-1, 0], [0, -1]]), np.array([2.0, 3, 1, 1]))
    assert np.allclose(np.linalg.norm(P.A, axis=1), 1.0)
    assert np.allclose(P.b, 1.0)
    pose = Pose2D(0.3, -0.2, 0.7)
    Q = P.transform(pose)  # the same set seen from `pose`
    pts = np.random.default_rng(1).uniform(-2, 2, (400, 2))
    assert np.array_equal(Q.contains(pts), P.contains(pose.transform(pts)))


def test_pose_algebra_and_validation():
    a, b = Pose2D(1.0, 2.0, 0.5), Pose2D(-0.3, 0.4, -1.2)
    ab = a.compose(b)
    pt = np.array([[0.2, -0.7]])
    assert np.allclose(ab.transform(pt), a.transform(b.transform(pt)))
    ident = a.compose(a.inverse())
    assert np.allclose(ident.as_array(), 0.0, atol=1e-12)
    assert np.allclose(b.relative_to(a).as_array(), a.inverse().compose(b).as_array())
    with pytest.raises(InputError, match="finite"):
        Pose2D(np.nan, 0.0, 0.0)
    with pytest.raises(InputError, match="yaw"):
        Pose2D(0.0, 0.0, np.inf)
    with pytest.raises(InputError, match="reference"):
        Pose2D.coerce([1.0, 2.0], "reference")
