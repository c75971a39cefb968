"""3D shapes, poses, screw kinematics, the screw ideal and the 3D containment check against
independent truths: scipy's matrix exponential, dense point clouds, closed forms."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from sos_safety import (
    Box,
    Ellipsoid,
    EllipticCylinder,
    GeometryError,
    InputError,
    Polygon,
    Polyhedron,
    Polynomial,
    Polytope,
    Pose2D,
    Pose3D,
    SemialgebraicSet3D,
    certify,
    prism,
    se3_exp,
)
from sos_safety.certificates import support_evaluator
from sos_safety.kinematics3d import (
    inverse_translation_polynomials,
    screw_polynomials3,
    screw_pose3,
    screw_rotation3,
    screw_translation_matrix3,
)
from sos_safety.screw_ideal import ScrewIdeal

CUBE_A = np.vstack([np.eye(3), -np.eye(3)])


def unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def twist_matrix(twist):
    w, v = twist[:3], twist[3:]
    T = np.zeros((4, 4))
    T[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
    T[:3, 3] = v
    return T


# ----------------------------------------------------------------------------------------------
# Poses
# ----------------------------------------------------------------------------------------------
def test_pose3d_compose_inverse_and_transform(rng):
    for _ in range(20):
        a = Pose3D(rng.normal(size=3), Rotation.random(random_state=rng).as_matrix())
        b = Pose3D(rng.normal(size=3), Rotation.random(random_state=rng).as_matrix())
        np.testing.assert_allclose(a.compose(b).as_matrix(), a.as_matrix() @ b.as_matrix(), atol=1e-12)
        np.testing.assert_allclose(a.compose(a.inverse()).as_matrix(), np.eye(4), atol=1e-12)
        np.testing.assert_allclose(
            b.relative_to(a).as_matrix(), np.linalg.inv(a.as_matrix()) @ b.as_matrix(), atol=1e-12
        )
        q = rng.normal(size=(5, 3))
        np.testing.assert_allclose(a.transform(q), q @ a.rotation.T + a.position)
        assert Pose3D.from_matrix(a.as_matrix()).as_matrix() == pytest.approx(a.as_matrix())


def test_pose3d_from_pose2d():
    p = Pose3D.from_pose2d(Pose2D(1.0, -2.0, 0.7), z=0.3)
    np.testing.assert_allclose(p.position, [1.0, -2.0, 0.3])
    np.testing.assert_allclose(p.rotation, Rotation.from_euler("z", 0.7).as_matrix(), atol=1e-15)


@pytest.mark.parametrize(
    "position, rotation, match",
    [
        ((0, 0), None, "position must have shape"),
        ((0, 0, np.nan), None, "NaN"),
        ((0, 0, 0), 2 * np.eye(3), "rotation matrix"),
        ((0, 0, 0), np.diag([1.0, 1.0, -1.0]), "rotation matrix"),
        ((0, 0, 0), np.eye(2), "rotation must have shape"),
    ],
)
def test_pose3d_rejects_bad_input(position, rotation, match):
    with pytest.raises(InputError, match=match):
        Pose3D(position, rotation)


def test_pose3d_coerce_errors():
    with pytest.raises(InputError, match="planar Pose2D"):
        Pose3D.coerce(Pose2D(0, 0, 0))
    with pytest.raises(InputError, match="4x4"):
        Pose3D.coerce([1, 2, 3])
    bad = np.eye(4)
    bad[3, 0] = 1.0
    with pytest.raises(InputError, match="last row"):
        Pose3D.coerce(bad)


# ----------------------------------------------------------------------------------------------
# Shapes
# ----------------------------------------------------------------------------------------------
def test_box_and_polyhedron_support_match_dense_point_cloud(rng):
    shapes = [Box((0.6, 0.3, 0.2)), Polyhedron(rng.normal(size=(4, 3)) * [0.3, 0.2, 0.1])]
    # A random convex polyhedron: the hull vertices of a random cloud.
    from scipy.spatial import ConvexHull

    cloud = rng.normal(size=(40, 3)) * [0.3, 0.2, 0.15]
    shapes.append(Polyhedron(cloud[ConvexHull(cloud).vertices]))
    for shape in shapes:
        d = rng.normal(size=(200, 3))
        # Random convex combinations of the vertices are points of the shape.
        lam = rng.dirichlet(np.ones(len(shape.vertices)), size=4000)
        pts = lam @ shape.vertices
        assert np.all(shape.contains(pts, tol=1e-9))
        assert np.all(d @ pts.T <= shape.support(d)[:, None] + 1e-12)
        # The support is attained at a vertex, which the polynomials accept.
        assert np.all(shape.contains(shape.vertices, tol=1e-9))
        for f in shape.polynomials:
            assert f.n_vars == 3 and f.degree == 1


def test_polyhedron_from_halfspaces_roundtrip():
    box = Box((0.4, 0.2, 0.1))
    again = Polyhedron.from_halfspaces(box.normals * 3.0, box.offsets * 3.0)
    assert sorted(map(tuple, np.round(again.vertices, 12))) == sorted(map(tuple, np.round(box.vertices, 12)))
    assert again.offsets.size == 6


def test_prism_is_the_extruded_polygon():
    tri = Polygon.triangle()
    pr = prism(tri.vertices, 0.2)
    assert pr.vertices.shape == (6, 3) and pr.offsets.size == 5
    d = np.array([[1.0, 0.3, 0.0], [0.0, 0.0, 1.0], [-0.2, 1.0, 0.5]])
    np.testing.assert_allclose(pr.support(d), tri.support(d[:, :2]) + 0.1 * np.abs(d[:, 2]))


def test_ellipsoid_and_cylinder_support_against_surface_samples(rng):
    d = rng.normal(size=(100, 3))
    for shape in (Ellipsoid((0.3, 0.2, 0.1)), EllipticCylinder((0.3, 0.15), 0.2)):
        pts = shape.boundary(20000)
        assert np.all(shape.contains(pts, tol=1e-9))
        sampled = (d @ pts.T).max(axis=1)
        h = shape.support(d)
        assert np.all(sampled <= h + 1e-12)
        assert np.all(h - sampled <= 5e-3 * np.linalg.norm(d, axis=1))


def test_semialgebraic_set_3d_sos_support_bounds_the_shape():
    a = (0.3, 0.2, 0.1)
    f = Polynomial({(0, 0, 0): 1.0, (4, 0, 0): -(a[0] ** -4), (0, 4, 0): -(a[1] ** -4), (0, 0, 4): -(a[2] ** -4)})
    shape = SemialgebraicSet3D([f])
    pts = shape.boundary(4000)
    assert np.linalg.norm(pts, axis=1).max() <= shape.radius + 1e-9
    d = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], unit([1, 1, 1])])
    h = support_evaluator(shape)(d)
    sampled = (d @ pts.T).max(axis=1)
    assert np.all(sampled <= h + 1e-9)
    # On the axes the superellipsoid's support is the semi-axis.
    np.testing.assert_allclose(h[:3], a, atol=1e-4)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: Polyhedron([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]), "coplanar"),
        (lambda: Polyhedron([[0, 0, 0], [1, 0, 0], [0, 1, 0]]), "at least 4"),
        (lambda: Polyhedron([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0.1, 0.1, 0.1]]), "inside the convex hull"),
        (lambda: Polyhedron(np.ones((5, 2))), r"shape \(n, 3\)"),
        (lambda: Box((0.1, -0.2, 0.3)), "positive"),
        (lambda: Ellipsoid((0.1, 0.2)), "three numbers"),
        (lambda: SemialgebraicSet3D([Polynomial({(0, 0): 1.0})]), "3 variables"),
        (lambda: Polytope(CUBE_A[:4], np.ones(4)), "unbounded"),
        (lambda: Polytope(np.vstack([CUBE_A[:2], CUBE_A[3:5], [[0, 1, 0]], [[0, -1, 0]]]), np.ones(6)), "unbounded"),
        (lambda: Polytope(CUBE_A, -np.ones(6)), "empty or degenerate"),
        (lambda: Polytope(CUBE_A, np.array([1, 1, 0, 1, 1, 0.0])), "empty or degenerate"),
        (lambda: Polytope(np.zeros((6, 3)), np.ones(6)), "zero"),
        (lambda: Polytope(np.ones((6, 4)), np.ones(6)), r"\(m, 3\)"),
    ],
)
def test_degenerate_3d_input_is_rejected(make, match):
    with pytest.raises(GeometryError, match=match):
        make()


def test_polytope_3d_vertices_and_transform():
    region = Polytope(CUBE_A * 2.0, 2.0 * np.array([1, 2, 3, 1, 2, 3.0]))
    assert region.dim == 3 and region.n_faces == 6
    V = region.vertices
    assert V.shape == (8, 3)
    np.testing.assert_allclose(sorted(np.abs(V).max(axis=0)), [1, 2, 3])
    pose = Pose3D((0.5, 0.0, 0.0), Rotation.from_euler("z", 0.3).as_matrix())
    moved = region.transform(pose)
    q = np.random.default_rng(0).uniform(-3, 3, size=(500, 3))
    # A point in the pose's frame is inside iff its image in the region's frame is.
    assert np.array_equal(moved.contains(q), region.contains(pose.transform(q)))
    with pytest.raises(InputError, match="2D pose"):
        region.transform(Pose2D(0, 0, 0))


# ----------------------------------------------------------------------------------------------
# Kinematics
# ----------------------------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(
    w=st.lists(st.floats(-1, 1), min_size=3, max_size=3),
    v=st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
    zero=st.booleans(),
    theta=st.floats(0.01, 3.0),
)
def test_screw_pose_is_the_se3_exponential(w, v, zero, theta):
    w = np.array(w)
    if zero or np.linalg.norm(w) < 1e-3:
        w = np.zeros(3)
    else:
        w = unit(w)
    v = np.array(v)
    pose = screw_pose3(w, v, theta)
    T = expm(twist_matrix(np.concatenate([w, v])) * theta)  # holding (w, v) for time theta
    np.testing.assert_allclose(pose.as_matrix(), T, atol=1e-10)
    np.testing.assert_allclose(se3_exp(np.concatenate([w, v]), theta).as_matrix(), T, atol=1e-10)
    # The polynomial forms agree with the numeric ones.
    R, p = screw_polynomials3(theta)
    u = np.concatenate([w, v])
    np.testing.assert_allclose([[r(u) for r in row] for row in R], screw_rotation3(w, theta), atol=1e-12)
    np.testing.assert_allclose([q(u) for q in p], screw_translation_matrix3(w, theta) @ v, atol=1e-12)
    N = inverse_translation_polynomials(theta)
    Nv = np.array([[n(u) for n in row] for row in N])
    np.testing.assert_allclose(Nv @ screw_translation_matrix3(w, theta), np.eye(3), atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(tw=st.lists(st.floats(-2, 2), min_size=6, max_size=6), dt=st.floats(0.0, 1.0))
def test_se3_exp_general_twist(tw, dt):
    T = expm(twist_matrix(np.array(tw)) * dt)
    np.testing.assert_allclose(se3_exp(np.array(tw), dt).as_matrix(), T, atol=1e-9)


# ----------------------------------------------------------------------------------------------
# The screw ideal
# ----------------------------------------------------------------------------------------------
def _variety_points(rng, n, planar):
    pts = []
    for k in range(n):
        if k % 4 == 0:
            w = np.zeros(3)
        elif planar:
            w = np.array([0.0, 0.0, rng.choice([-1.0, 1.0])])
        else:
            w = unit(rng.normal(size=3))
        v = rng.normal(size=3)
        if planar:
            v[2] = 0.0
        pts.append(np.concatenate([w, v]))
    return np.array(pts)


@pytest.mark.parametrize("planar", [False, True])
def test_normal_forms_agree_on_the_variety(planar, rng):
    ideal = ScrewIdeal(planar)
    pts = _variety_points(rng, 40, planar)
    from sos_safety.polynomials import monomial_exponents

    for e in monomial_exponents(6, 6):
        nf = ideal.normal_form(e)
        value = np.prod(pts ** np.array(e), axis=1)
        reduced = sum((c * np.prod(pts ** np.array(f), axis=1) for f, c in nf.items()), np.zeros(len(pts)))
        np.testing.assert_allclose(reduced, value, atol=1e-9)
        for f in nf:
            assert ideal.is_standard(f)
            assert sum(f) <= sum(e)


def test_standard_monomials_count():
    """Standard monomials of degree d in omega alone: all but those divisible by w1^3, w1^2 w2,
    w1^2 w3 (the Hilbert function of {0} u S^2: 1, 3, 6, 7, 9, 11, ... = 2d + 1 for d >= 3)."""
    from sos_safety.polynomials import monomial_exponents

    ideal = ScrewIdeal(False)
    counts = []
    for d in range(6):
        counts.append(sum(1 for e in monomial_exponents(3, d) if sum(e) == d and ideal.is_standard(e + (0, 0, 0))))
    assert counts == [1, 3, 6, 7, 9, 11]
    planar = ScrewIdeal(True)
    assert planar.normal_form((0, 0, 5, 1, 0, 0)) == {(0, 0, 1, 1, 0, 0): 1.0}
    assert planar.normal_form((1, 0, 0, 0, 0, 0)) == {}
    assert planar.normal_form((0, 0, 0, 0, 0, 1)) == {}


# ----------------------------------------------------------------------------------------------
# 3D containment check
# ----------------------------------------------------------------------------------------------
def _dense_points(shape, rng):
    if isinstance(shape, Box):  # a 21^3 grid filling the box
        axes = [np.linspace(-s / 2, s / 2, 21) for s in shape.size]
        return np.stack(np.meshgrid(*axes), axis=-1).reshape(-1, 3)
    return shape.boundary(20000)


@pytest.mark.parametrize(
    "shape", [Box((0.6, 0.3, 0.2)), Ellipsoid((0.3, 0.2, 0.1)), EllipticCylinder((0.3, 0.15), 0.2)]
)
def test_certify_3d_agrees_with_dense_points(shape, rng):
    agree = 0
    for _ in range(150):
        A = rng.normal(size=(8, 3))
        A /= np.linalg.norm(A, axis=1)[:, None]
        try:
            region = Polytope(A, shape.support(A) + rng.uniform(-0.05, 0.3, 8))
        except GeometryError:
            continue
        pose = Pose3D(rng.normal(size=3) * 0.1, Rotation.from_rotvec(rng.normal(size=3) * 0.3).as_matrix())
        cert = certify(shape, region, pose)
        Z = pose.transform(_dense_points(shape, rng))
        slack = (region.b[:, None] - region.A @ Z.T).min()
        # The exact margin is never above the sampled one, and close to it.
        assert cert.margin <= slack + 1e-12
        assert cert.margin >= slack - 0.01
        agree += cert.contained == (slack >= 0)
    assert agree >= 100


def test_certify_rejects_mixed_dimensions():
    region3 = Polytope(CUBE_A, np.ones(6))
    region2 = Polytope.from_vertices([[1, 1], [-1, 1], [-1, -1], [1, -1]])
    with pytest.raises(InputError, match="robot is 2D but the region is 3D"):
        certify(Polygon.rectangle(), region3)
    with pytest.raises(InputError, match="robot is 3D but the region is 2D"):
        certify(Box(), region2)
    with pytest.raises(InputError, match="pose is a Pose2D"):
        certify(Box(), region3, Pose2D(0, 0, 0))
    assert certify(Box(), region3).contained
    assert not certify(Box(), region3, Pose3D((0.9, 0, 0))).contained
    assert math.isclose(certify(Box((0.6, 0.3, 0.2)), region3).margin, 0.7)


def test_pose3d_equality_and_hash():
    from sos_safety import Pose3D, se3_exp

    ref = se3_exp([0.1, -0.2, 0.3, 1.0, 0.0, -0.5], 0.7)
    a, b = Pose3D(ref.position, ref.rotation), Pose3D(ref.position, ref.rotation)
    assert a == b and hash(a) == hash(b)
    assert a != Pose3D(a.position + [0, 0, 1e-12], a.rotation)
    assert Pose3D([0.0, -0.0, 0.0]) == Pose3D() and hash(Pose3D([0.0, -0.0, 0.0])) == hash(Pose3D())
    assert (a == "pose") is False
    import copy
    import pickle

    assert pickle.loads(pickle.dumps(a)) == a and copy.deepcopy(a) == a
