"""3D free regions (envs.free_region3d): checked against closed forms, brute force and geometry."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from envs.free_region3d import (
    _CONTAIN_PAD,
    FreeRegionExtractor3D,
    ellipsoid_normals,
    extract_free_region_3d,
    sweep_block,
    swept_box_nearest,
)
from sos_safety import (
    Box,
    ConfigError,
    Ellipsoid,
    EllipticCylinder,
    GeometryError,
    InputError,
    Polygon,
    Polytope,
    Pose3D,
    SafeTwistController,
    certify,
)

BOX = Box((0.5, 0.5, 0.15))
ELLIPSOID = Ellipsoid((0.25, 0.25, 0.075))
ROBOTS = {"box": BOX, "ellipsoid": ELLIPSOID}
#: The outer box F of each robot, written out: the box itself, the ellipsoid's bounding box.
OUTER = {"box": np.array([0.25, 0.25, 0.075]), "ellipsoid": np.array([0.25, 0.25, 0.075])}
#: Rounding allowance for sums of a few products of numbers up to ~10 m (1e-16 relative).
TOL = 1e-10


def _rotation(rng: np.random.Generator) -> np.ndarray:
    Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = Q * np.sign(np.diag(R))
    if np.linalg.det(Q) < 0:
        Q[:, 0] = -Q[:, 0]
    return Q


def _roll(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _box_dist(P: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.linalg.norm(P - np.clip(P, lo, hi), axis=1)


def _seed_corners(lo, hi, d, t) -> np.ndarray:
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    return np.vstack([corners, corners + t * d])


def _slack(region: Polytope, P: np.ndarray) -> np.ndarray:
    """Per point, the largest ``a_k . p - b_k``: a ball of radius r around p lies beyond a face iff r <= it."""
    return (P @ region.A.T - region.b).max(axis=1)


def _grid(xs, ys, z, axis=2) -> np.ndarray:
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    cols = [X.ravel(), Y.ravel()]
    cols.insert(axis, np.full(X.size, z))
    return np.stack(cols, axis=1)


# ----------------------------------------------------------------------------------------------
# (a) the exact distance to a swept box, and the sweep's stop
# ----------------------------------------------------------------------------------------------
_unit = st.tuples(*(st.floats(-1, 1),) * 3).filter(lambda v: np.linalg.norm(v) > 0.1)


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    direction=st.one_of(_unit, st.sampled_from([(1, 0, 0), (0, 0, -1), (1, 1, 0), (0, 1, 1)])),
    t=st.one_of(st.just(0.0), st.floats(0.0, 3.0)),
)
def test_swept_box_nearest_is_the_projection(seed, direction, t):
    rng = np.random.default_rng(seed)
    centre, half = rng.uniform(-0.5, 0.5, 3), rng.uniform(0.01, 0.6, 3)
    lo, hi = centre - half, centre + half
    d = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    P = np.vstack([rng.uniform(-4, 4, (12, 3)), rng.uniform(lo - 0.2, hi + 0.2 + t * np.abs(d), (12, 3))])
    dist, E, s = swept_box_nearest(P, lo, hi, d, t)
    Q = P - E
    np.testing.assert_allclose(np.linalg.norm(E, axis=1), dist, rtol=0, atol=1e-12)
    # q is in S: some sweep in [0, t] puts q - s d in the box (slab intervals, independently).
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        a, b = (Q - hi - 1e-12) / d, (Q - lo + 1e-12) / d
    fixed = d == 0
    inside_fixed = np.all(~fixed | ((Q >= lo - 1e-12) & (Q <= hi + 1e-12)), axis=1)
    s_lo = np.where(fixed, -np.inf, np.minimum(a, b)).max(axis=1)
    s_hi = np.where(fixed, np.inf, np.maximum(a, b)).min(axis=1)
    assert np.all(inside_fixed & (np.maximum(s_lo, -1e-12) <= np.minimum(s_hi, t + 1e-12)))
    assert np.all((s >= 0) & (s <= t))
    # q is the nearest point: (p - q) . (v - q) <= 0 for every vertex v of S (the projection's
    # variational inequality on the convex hull of the vertices).
    V = _seed_corners(lo, hi, d, t)
    assert np.einsum("ik,ivk->iv", E, V[None] - Q[:, None]).max() <= TOL
    # Brute force: the distance over a grid of sweeps, which is 1-Lipschitz in s (|d| = 1).
    S = np.linspace(0.0, t, 4001)
    X = P[:, None, :] - S[None, :, None] * d
    grid = np.linalg.norm(X - np.clip(X, lo, hi), axis=2).min(axis=1)
    h = t / 4000
    assert np.all(dist <= grid + 1e-12)
    assert np.all(dist >= grid - h / 2 - 1e-12)


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    direction=st.one_of(_unit, st.sampled_from([(1, 0, 0), (0, 1, 0), (1, 0, 1)])),
    limit=st.floats(0.05, 3.0),
)
def test_sweep_block_is_the_first_approach(seed, direction, limit):
    rng = np.random.default_rng(seed)
    lo, hi = -np.array([0.25, 0.25, 0.075]), np.array([0.25, 0.25, 0.075])
    # (A component below 1e-3 is made exactly 0: smaller motions approach a point by amounts
    # that the distances below cannot resolve.)
    d = np.where(np.abs(direction) < 1e-3, 0.0, np.asarray(direction, dtype=float))
    d = d / np.linalg.norm(d)
    P = np.vstack([rng.uniform(-3, 3, (15, 3)), rng.uniform(lo - 0.15, hi + 0.15, (5, 3))])
    P = P[_box_dist(P, lo, hi) > 1e-6]
    radius = rng.uniform(0.0, 0.2, len(P))
    r = np.minimum(radius, _box_dist(P, lo, hi))
    t_hit = sweep_block(P, radius, lo, hi, d, limit)
    reach = limit if math.isinf(t_hit) else t_hit
    assert 0.0 <= reach <= limit
    # Up to the stop, no point comes closer than its radius (exact distance, tested above).
    D, _, _ = swept_box_nearest(P, lo, hi, d, reach)
    assert np.all(D >= r - 1e-9)
    if not math.isinf(t_hit):
        # Just past it, some point does: it is the first approach, not a conservative one.
        D, _, _ = swept_box_nearest(P, lo, hi, d, min(t_hit + 1e-6, limit + 1e-6))
        assert np.any(D < r)


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), eps=st.sampled_from([1e-9, 1e-4, 0.05]))
def test_ellipsoid_normals_are_the_projection(seed, eps):
    rng = np.random.default_rng(seed)
    a = rng.uniform(0.02, 1.0, 3)
    u = rng.normal(size=(30, 3))
    surface = u / np.linalg.norm(u / a, axis=1)[:, None]  # sum x^2 / a^2 = 1
    P = np.vstack([rng.uniform(-3, 3, (30, 3)), surface * (1 + eps), surface * (1 - eps)])
    n, rho = ellipsoid_normals(P, a)
    outside = np.sum((P / a) ** 2, axis=1) > 1
    assert np.all(rho[~outside] <= 0)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    # For p outside: q = p - rho n is on the surface, and n is the outward normal there, so q
    # is the nearest point (convexity) and rho the distance.
    Q = P[outside] - rho[outside, None] * n[outside]
    assert np.all(rho[outside] > 0)
    np.testing.assert_allclose(np.sum((Q / a) ** 2, axis=1), 1.0, atol=1e-9)
    grad = Q / a**2
    grad /= np.linalg.norm(grad, axis=1)[:, None]
    np.testing.assert_allclose(np.einsum("ij,ij->i", grad, n[outside]), 1.0, atol=1e-12)


def test_seed_does_not_sweep_towards_a_point_beside_the_ellipsoid():
    p = np.array([[0.2, 0.2, 0.06]])  # in the outer box, outside the ellipsoid
    towards = extract_free_region_3d(p, ELLIPSOID, np.array([1.0, 1.0, 0.0]))
    away = extract_free_region_3d(p, ELLIPSOID, np.array([-1.0, 0.0, 0.0]))
    assert towards.status == away.status == "ok"
    assert towards.seed_length == 0.0 and away.seed_length == 1.0


def test_sweep_stops_before_a_wall_ahead():
    wall = _grid(np.linspace(-1, 1, 81), np.linspace(-1, 1, 81), 1.0, axis=0)  # x = 1
    result = extract_free_region_3d(wall, BOX, np.array([3.0, 0.0, 0.0]), margin=0.05, seed_backoff=0.05)
    assert result.status == "ok"
    # The front face x = 0.25 + t meets the wall's allowance at 1 - 0.05, then backs off.
    assert result.seed_length == pytest.approx(1.0 - 0.05 - 0.25 - 0.05, abs=1e-12)
    assert result.region.vertices[:, 0].max() == pytest.approx(1.0 - 0.05, abs=1e-9)


def test_empty_scan_gives_the_box_around_the_seed():
    target = np.array([1.0, -2.0, 0.5])
    result = extract_free_region_3d(np.zeros((0, 3)), BOX, target, box_margin=0.7, seed_length=1.2)
    d = target / np.linalg.norm(target)
    assert result.status == "ok" and result.seed_length == pytest.approx(1.2)
    S = _seed_corners(-OUTER["box"], OUTER["box"], d, 1.2)
    V = result.region.vertices
    np.testing.assert_allclose(V.min(axis=0), S.min(axis=0) - 0.7, atol=1e-12)
    np.testing.assert_allclose(V.max(axis=0), S.max(axis=0) + 0.7, atol=1e-12)
    assert result.region.n_faces == 6


def test_bounding_box_stays_inside_the_lidar_range():
    result = extract_free_region_3d(np.zeros((0, 3)), BOX, np.array([3.0, 3.0, 0.0]), lidar_range=2.5, box_margin=2.0)
    assert result.status == "ok"
    assert np.linalg.norm(result.region.vertices, axis=1).max() <= 2.5 - 1e-3 + 1e-9


# ----------------------------------------------------------------------------------------------
# (b) random clouds
# ----------------------------------------------------------------------------------------------
KINDS = ("uniform", "clustered", "spheres", "cylinders", "planes", "shell")


def _cloud(rng: np.random.Generator, kinds, half: np.ndarray) -> np.ndarray:
    """Obstacle points around the body (the world axes; the caller rotates them into the body)."""
    parts = []
    if "uniform" in kinds:
        parts.append(rng.uniform(-3, 3, (300, 3)))
    if "clustered" in kinds:
        for c in rng.uniform(-2.5, 2.5, (5, 3)):
            parts.append(c + rng.normal(scale=rng.uniform(0.05, 0.3), size=(60, 3)))
    if "spheres" in kinds:
        k = np.arange(150) + 0.5
        z = 1 - 2 * k / 150
        phi = math.pi * (3 - math.sqrt(5)) * k
        unit = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], 1)
        for _ in range(4):
            u = rng.normal(size=3)
            r = rng.uniform(0.1, 0.5)
            parts.append(u / np.linalg.norm(u) * rng.uniform(0.4 + r, 2.5) + r * unit)
    if "cylinders" in kinds:
        ang, zs = np.meshgrid(np.linspace(0, 2 * math.pi, 40, endpoint=False), np.linspace(-1.5, 1.5, 16))
        for _ in range(4):
            a, r = rng.uniform(0, 2 * math.pi), rng.uniform(0.05, 0.3)
            c = rng.uniform(0.35 + r, 2.5) * np.array([math.cos(a), math.sin(a)])
            parts.append(np.stack([c[0] + r * np.cos(ang.ravel()), c[1] + r * np.sin(ang.ravel()), zs.ravel()], 1))
    if "planes" in kinds:
        xs = np.arange(-3, 3.01, 0.1)
        parts.append(_grid(xs, xs, -rng.uniform(0.1, 1.0)))
        parts.append(_grid(xs, xs, rng.uniform(0.1, 1.0)))
    if "shell" in kinds:  # very close to the body, inside its margin
        parts.append(rng.uniform(-half - 0.1, half + 0.1, (200, 3)))
    return np.vstack(parts)


def _spacing(rng: np.random.Generator, P: np.ndarray, mode: str) -> np.ndarray | float:
    if mode == "zero":
        return 0.0
    if mode == "constant":
        return float(rng.uniform(0.0, 0.1))
    return np.linalg.norm(P, axis=1) * rng.uniform(0.005, 0.035)  # range times the beam angle


def _ellipsoid_distance(P: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Distance from points to the ellipsoid, one scalar root at a time (brentq on the Lagrange
    condition sum a_i^2 p_i^2 / (a_i^2 + lam)^2 = 1 for the nearest point a_i^2 p_i / (a_i^2 + lam));
    0 inside."""
    out = np.zeros(len(P))
    a2 = a * a
    for k, p in enumerate(P):
        if np.sum(p * p / a2) <= 1.0:
            continue
        lam = brentq(
            lambda x, p=p: np.sum(a2 * p * p / (a2 + x) ** 2) - 1.0, 0.0, a.max() * np.linalg.norm(p) + 1e-9, xtol=1e-15
        )
        out[k] = np.linalg.norm(p - a2 * p / (a2 + lam))
    return out


def _body_distance(robot, P: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Exact distance from the body; the ellipsoid's only where its outer box's (a lower bound)
    is below 1 m, which covers every allowance here."""
    dist = _box_dist(P, lo, hi)
    if isinstance(robot, Ellipsoid):
        close = dist < 1.0
        dist[close] = _ellipsoid_distance(P[close], np.asarray(robot.semi_axes))
    return dist


def _check_ok_region(result, robot, P, m, lo, hi, target, *, seed_length=1.5, box_margin=1.0, lidar_range=8.0):
    """Every guarantee of an "ok" region, from independent geometry."""
    region = result.region
    assert result.status == "ok"
    # Bounded with nonempty interior (the checked constructor), inside the range and the box.
    V = Polytope(region.A, region.b).vertices
    assert np.linalg.norm(V, axis=1).max() <= lidar_range
    # No point strictly inside.
    assert not np.any(np.all(P @ region.A.T < region.b, axis=1))
    # The body is certified inside; the reported margin is certify's.
    cert = certify(robot, region)
    assert cert.contained and result.footprint_margin == pytest.approx(cert.margin, abs=1e-12)
    # The seed: at most min(|target|, seed_length) along d, inside the region's box.
    dist = np.linalg.norm(target)
    d = target / dist if dist > 1e-9 else np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(result.seed_direction, d, atol=1e-15)
    t = result.seed_length
    assert 0.0 <= t <= min(dist, seed_length) + 1e-15
    S = _seed_corners(lo, hi, d, t)
    assert np.all(V.min(axis=0) >= S.min(axis=0) - box_margin - TOL)
    assert np.all(V.max(axis=0) <= S.max(axis=0) + box_margin + TOL)
    if len(P) == 0:
        assert np.all(S @ region.A.T <= region.b + TOL)
        return
    dF = _box_dist(P, lo, hi)
    D, _, _ = swept_box_nearest(P, lo, hi, d, t)
    # The sweep keeps every point at least min(m, its distance from F) away.
    assert np.all(D >= np.minimum(m, dF) - 1e-12)
    # The seed is inside, except where an ellipsoid's faces near it come from the ellipsoid.
    if isinstance(robot, Box) or np.all(D >= m + _CONTAIN_PAD):
        assert np.all(S @ region.A.T <= region.b + TOL)
    body = _body_distance(robot, P, lo, hi)
    c = body.min()
    # (The clearance of the nearest point that is within its allowance of the seed.)
    if c < m.min():
        assert result.clearance == pytest.approx(c, abs=1e-11)
    else:
        assert result.clearance >= c - 1e-11
    slack = _slack(region, P)
    # Every point's ball of radius min(m, c) (less the pad) lies beyond a face ...
    assert np.all(slack >= np.minimum(m, c - _CONTAIN_PAD) - TOL)
    # ... and the full allowance m wherever that ball stays off the seed, or off the body.
    full = (D >= m + _CONTAIN_PAD) | (c >= m.max() + _CONTAIN_PAD)
    assert np.all(slack[full] >= m[full] - TOL)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    name=st.sampled_from(sorted(ROBOTS)),
    kinds=st.lists(st.sampled_from(KINDS), min_size=1, max_size=3, unique=True),
    gap=st.sampled_from([1e-4, 0.01, 0.05, 0.3]),
    mode=st.sampled_from(["zero", "constant", "range"]),
)
def test_random_clouds_give_valid_regions(seed, name, kinds, gap, mode):
    rng = np.random.default_rng(seed)
    robot, half = ROBOTS[name], OUTER[name]
    lo, hi = -half, half
    P = _cloud(rng, kinds, half) @ _rotation(rng).T
    P = P[_box_dist(P, lo, hi) >= gap]  # F is clear: the extraction must succeed
    spacing = _spacing(rng, P, mode)
    m = 0.05 + 0.5 * np.broadcast_to(spacing, (len(P),))
    target = rng.normal(size=3) * rng.choice([0.0, 0.5, 3.0])
    result = extract_free_region_3d(P, robot, target, point_spacing=spacing)
    assert result.n_points <= len(P)
    _check_ok_region(result, robot, P, m, lo, hi, target)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), gap=st.sampled_from([1e-3, 0.02]))
def test_points_between_the_ellipsoid_and_its_outer_box_are_separated(seed, gap):
    """Points in the outer box's corners, outside the ellipsoid: their faces come from the
    ellipsoid itself, so the region is still extracted, with every guarantee."""
    rng = np.random.default_rng(seed)
    a = np.asarray(ELLIPSOID.semi_axes)
    P = np.vstack([rng.uniform(-a - 0.1, a + 0.1, (300, 3)), _cloud(rng, ("uniform",), a)])
    P = P[np.sum((P / a) ** 2, axis=1) >= (1 + gap) ** 2]  # outside the ellipsoid (scaled)
    assert np.any(np.all(np.abs(P) < a, axis=1))  # some inside the outer box
    target = rng.normal(size=3)
    result = extract_free_region_3d(P, ELLIPSOID, target, point_spacing=0.02)
    _check_ok_region(result, ELLIPSOID, P, np.full(len(P), 0.05 + 0.01), -a, a, target)


def test_trunk_in_the_outer_box_corner_of_a_level_ellipsoid():
    """A trunk 0.03 m from the ellipsoid's equator at 45 deg, inside the outer box's corner."""
    u = np.array([1.0, 1.0, 0.0]) / math.sqrt(2)
    centre, r = (0.25 + 0.03 + 0.1) * u, 0.1
    ang, zs = np.meshgrid(np.pi + np.pi / 4 + np.linspace(-1, 1, 41), np.linspace(-1, 1, 41))  # faces the body
    P = np.stack([centre[0] + r * np.cos(ang.ravel()), centre[1] + r * np.sin(ang.ravel()), zs.ravel()], 1)
    assert np.any(np.all(np.abs(P) < OUTER["ellipsoid"], axis=1))
    result = extract_free_region_3d(P, ELLIPSOID, np.array([2.0, 0.0, 0.0]), point_spacing=0.02)
    _check_ok_region(result, ELLIPSOID, P, np.full(len(P), 0.06), -OUTER["ellipsoid"], OUTER["ellipsoid"], [2.0, 0, 0])
    assert result.clearance == pytest.approx(0.03, abs=1e-9)  # the sample at z = 0 facing the body


def _lidar(rng: np.random.Generator, R: np.ndarray, ground: float, ceiling: float) -> tuple[np.ndarray, np.ndarray]:
    """A 16 x 360 lidar (elevations -30..30 deg) at the body origin among vertical trunks and
    spheres between a ground and a ceiling (world axes); points in the body frame (``R``: body
    to world) and their spacing (range times the larger beam angle)."""
    el = np.radians(np.linspace(-30, 30, 16))
    az = np.radians(np.arange(360))
    E, Az = np.meshgrid(el, az, indexing="ij")
    W = np.stack([np.cos(E) * np.cos(Az), np.cos(E) * np.sin(Az), np.sin(E)], -1).reshape(-1, 3)
    t = np.full(len(W), np.inf)

    def nearer(tt):
        return np.where((tt > 0) & (tt < t), tt, t)

    with np.errstate(divide="ignore", invalid="ignore"):
        for z0 in (ground, ceiling):
            t = nearer(np.where(W[:, 2] != 0, z0 / W[:, 2], np.inf))
        for _ in range(60):
            c, r = rng.uniform(-8, 8, 2), rng.uniform(0.1, 0.4)
            if np.hypot(*c) - r < 0.8:
                continue
            a = W[:, 0] ** 2 + W[:, 1] ** 2
            b = -(c[0] * W[:, 0] + c[1] * W[:, 1])
            disc = b * b - a * (c @ c - r * r)
            t = nearer(np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / a, np.inf))
        for _ in range(10):
            c, r = np.array([*rng.uniform(-6, 6, 2), rng.uniform(ground, ceiling)]), rng.uniform(0.2, 0.6)
            if np.linalg.norm(c) - r < 0.8:
                continue
            b = -(W @ c)
            disc = b * b - (c @ c - r * r)
            t = nearer(np.where(disc >= 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf))
    hit = t < 8.0
    return (W[hit] * t[hit, None]) @ R, t[hit] * math.radians(4.0)


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_realistic_forest_scan(name):
    """~5,000 lidar points on trunks, spheres, ground and ceiling; the body tilted."""
    rng = np.random.default_rng(7)
    robot, half = ROBOTS[name], OUTER[name]
    for _ in range(3):
        R = _rotation(rng) if rng.uniform() < 0.3 else _roll(rng.uniform(-0.3, 0.3))
        P, spacing = _lidar(rng, R, ground=-rng.uniform(0.4, 1.2), ceiling=rng.uniform(0.6, 2.0))
        assert len(P) > 4000
        target = np.array([3.0, rng.uniform(-1, 1), rng.uniform(-0.3, 0.3)])
        result = extract_free_region_3d(P, robot, target, point_spacing=spacing)
        _check_ok_region(
            result,
            robot,
            P,
            0.05 + 0.5 * spacing,
            -half,
            half,
            target,
        )


def test_ground_plane_gives_one_face_at_the_margin():
    xs = np.arange(-3.0, 3.001, 0.1)
    ground = _grid(xs, xs, -0.4)
    result = extract_free_region_3d(ground, BOX, np.array([2.0, 0.5, 0.0]), point_spacing=0.1, margin=0.05)
    assert result.status == "ok"
    # Every ground point has the same allowance 0.05 + 0.1 / 2: the point below the body gives
    # the face z >= -0.4 + 0.1 and every other ball lies beyond it.
    assert result.region.n_faces == 7
    assert result.region.vertices[:, 2].min() == pytest.approx(-0.4 + 0.1, abs=1e-12)


def test_allowance_near_the_body_is_capped_at_the_clearance():
    """p1 is 0.02 m beside the body, p2 0.02 m beyond its front-side edge (0.028 m away), both
    inside the 0.05 m margin: both allowances are capped at the clearance 0.02, so p1's face
    y <= 0.25 (+ pad) leaves p2's ball beyond it; the robot may still move forward or away."""
    P = np.array([[0.0, 0.27, 0.0], [0.27, 0.27, 0.0]])
    result = extract_free_region_3d(P, BOX, np.array([3.0, 0.0, 0.0]), margin=0.05)
    assert result.status == "ok"
    assert result.seed_length == 0.0  # the sweep would approach p2, already inside its margin
    assert result.clearance == pytest.approx(0.02, abs=1e-12)
    assert result.region.n_faces == 7
    V = result.region.vertices
    assert V[:, 1].max() == pytest.approx(0.25 + _CONTAIN_PAD, abs=1e-12)
    assert V[:, 0].max() == pytest.approx(0.25 + 1.0, abs=1e-12)


# ----------------------------------------------------------------------------------------------
# (c) a narrow slot
# ----------------------------------------------------------------------------------------------
def _slot(width: float = 0.3, spacing: float = 0.05) -> np.ndarray:
    """Points on the walls y = +-width / 2 (world), x in [-1.5, 3], z in [-1.3, 1.3]."""
    xs, zs = np.arange(-1.5, 3.0001, spacing), np.arange(-1.3, 1.3001, spacing)
    return np.vstack([_grid(xs, zs, y, axis=1) for y in (-width / 2, width / 2)])


@pytest.mark.parametrize("name", sorted(ROBOTS))
@pytest.mark.parametrize("roll", [math.pi / 2, math.radians(80)])
def test_rolled_body_fits_the_slot(name, roll):
    robot, half = ROBOTS[name], OUTER[name]
    R = _roll(roll)  # body to world
    walls = _slot()
    P = walls @ R  # body frame
    target = R.T @ np.array([2.0, 0.0, 0.0])  # along the slot
    kw = dict(margin=0.03, box_margin=0.5)
    result = extract_free_region_3d(P, robot, target, point_spacing=0.05, **kw)
    m = np.full(len(P), 0.03 + 0.025)
    _check_ok_region(result, robot, P, m, -half, half, target, box_margin=0.5)
    # The region lies inside the slot (convex: its vertices do).
    y_world = result.region.vertices @ R.T[:, 1]
    assert np.abs(y_world).max() < 0.15
    # The body's clearance to the walls (the box's half-width across the slot, or the ellipse's),
    # measured on wall samples every 0.05 m: the nearest is within 0.05 / sqrt(2) along the wall.
    cos, sin = abs(math.cos(roll)), abs(math.sin(roll))
    reach = 0.25 * cos + 0.075 * sin if name == "box" else math.hypot(0.25 * cos, 0.075 * sin)
    clearance = 0.15 - reach
    if clearance < 0.055:  # closer than the allowance: capped at it, and the region still fits
        assert clearance - 1e-12 <= result.clearance <= math.hypot(clearance, 0.05 / math.sqrt(2))
    else:  # every wall point keeps its full allowance
        assert result.clearance >= clearance - 1e-12
        assert np.abs(y_world).max() <= 0.15 - math.sqrt(0.055**2 - 0.05**2 / 2) + 1e-9


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_level_body_does_not_fit_the_slot(name):
    robot = ROBOTS[name]
    P = _slot()
    result = extract_free_region_3d(P, robot, np.array([2.0, 0.0, 0.0]), point_spacing=0.05, margin=0.03)
    assert result.status == "invalid"
    assert not certify(robot, result.region).contained
    assert not np.any(np.all(P @ result.region.A.T < result.region.b, axis=1))
    # A last region that holds the body holds wall points too: it is not used.
    big = Polytope(np.vstack([np.eye(3), -np.eye(3)]), np.ones(6))
    again = extract_free_region_3d(P, robot, np.array([2.0, 0.0, 0.0]), point_spacing=0.05, last_valid=big)
    assert again.status == "invalid"


# ----------------------------------------------------------------------------------------------
# (d) fallback and the invalid status
# ----------------------------------------------------------------------------------------------
#: Faces near it come from its outer box: points in the box's corners cannot be separated.
CYLINDER = EllipticCylinder((0.25, 0.25), 0.15)


def _corner_point() -> np.ndarray:
    """Inside the elliptic cylinder's outer box (that of BOX), outside the cylinder."""
    p = np.array([0.2, 0.2, 0.06])
    assert np.all(np.abs(p) < OUTER["box"]) and np.sum((p[:2] / 0.25) ** 2) > 1
    return p


def test_last_valid_region_is_used_when_it_is_still_valid():
    p = _corner_point()
    # This scan's region cannot exclude p (it lies in F): with no fallback, invalid.
    alone = extract_free_region_3d(p[None], CYLINDER, np.array([1.0, 0.0, 0.0]))
    assert alone.status == "invalid" and not certify(CYLINDER, alone.region).contained
    # A region cut by a plane between the ellipsoid and p.
    n = np.ones(3) / math.sqrt(3)
    h = float(CYLINDER.support(n))
    assert n @ p > h + 0.01
    last = Polytope(np.vstack([np.eye(3), -np.eye(3), n]), np.append(np.ones(6), h + 0.005))
    result = extract_free_region_3d(p[None], CYLINDER, np.array([1.0, 0.0, 0.0]), last_valid=last)
    assert result.status == "last_valid" and result.region is last
    assert result.footprint_margin == pytest.approx(0.005, abs=1e-12)
    # A last region that contains p, or that does not contain the body: invalid.
    for bad in (Polytope(last.A[:6], last.b[:6]), Polytope(last.A[:6], np.full(6, 0.1))):
        assert extract_free_region_3d(p[None], CYLINDER, np.ones(3), last_valid=bad).status == "invalid"


def test_extractor_moves_the_last_region_into_the_current_frame():
    rng = np.random.default_rng(3)
    extractor = FreeRegionExtractor3D(CYLINDER)
    first_pose = Pose3D(rng.uniform(-5, 5, 3), _rotation(rng))
    step = Pose3D((0.06, 0.06, 0.02), _roll(0.02))
    second_pose = first_pose.compose(step)
    # A point in the second body frame's outer box corner (outside the ellipsoid), and a floor.
    x_world = second_pose.transform(_corner_point()[None])
    floor = second_pose.transform(_grid(np.linspace(-2, 2, 21), np.linspace(-2, 2, 21), -0.5))
    world = np.vstack([x_world, floor])
    first = extractor.extract(first_pose.inverse().transform(world), np.array([1.0, 0.0, 0.0]), first_pose, 0.02)
    assert first.status == "ok"
    P2 = second_pose.inverse().transform(world)
    second = extractor.extract(P2, np.array([1.0, 0.0, 0.0]), second_pose, 0.02)
    assert second.status == "last_valid"
    assert certify(CYLINDER, second.region).contained
    # The same set in the world: membership agrees on random world points.
    Y = rng.uniform(-2, 2, (4000, 3)) + first_pose.position
    inside_first = [first.region.contains(first_pose.inverse().transform(Y), tol=tol) for tol in (-1e-9, 1e-9)]
    inside_second = [second.region.contains(second_pose.inverse().transform(Y), tol=tol) for tol in (-1e-9, 1e-9)]
    assert np.all(inside_first[0] <= inside_second[1]) and np.all(inside_second[0] <= inside_first[1])
    assert inside_first[0].sum() > 100
    # Without a pose, or after reset(), there is nothing to fall back to.
    assert extractor.extract(P2, np.array([1.0, 0.0, 0.0]), None, 0.02).status == "invalid"
    extractor.reset()
    third = extractor.extract(P2, np.array([1.0, 0.0, 0.0]), second_pose, 0.02)
    assert third.status == "invalid"


def test_box_overlapping_a_point_is_invalid_and_stops_the_controller():
    P = np.array([[0.1, 0.0, 0.0], [2.0, 0.0, 0.0]])  # one inside the body
    last = Polytope(np.vstack([np.eye(3), -np.eye(3)]), np.ones(6))  # holds the body, so the point
    result = extract_free_region_3d(P, BOX, np.array([1.0, 0.0, 0.0]), last_valid=last)
    assert result.status == "invalid"
    # The stop: the outer box shrunk by one half, a valid polytope that does not hold the body.
    stop = Polytope(result.region.A, result.region.b)
    np.testing.assert_allclose(np.abs(stop.vertices), np.broadcast_to(OUTER["box"] / 2, (8, 3)), atol=1e-12)
    cert = certify(BOX, result.region)
    assert not cert.contained and result.footprint_margin == pytest.approx(cert.margin)
    sol = SafeTwistController(BOX).solve(Pose3D((1.0, 0.0, 0.0)), result.region)
    assert sol.status == "unsafe_start" and not np.any(sol.twist)


# ----------------------------------------------------------------------------------------------
# (e) determinism, (f) timing, input checks
# ----------------------------------------------------------------------------------------------
def test_deterministic_and_timed():
    rng = np.random.default_rng(11)
    P, spacing = _lidar(rng, _roll(0.1), ground=-0.8, ceiling=1.5)
    target = np.array([3.0, 0.5, 0.1])
    extractor = FreeRegionExtractor3D(BOX)
    t0 = time.perf_counter()
    a = extractor.extract(P, target, None, spacing)
    elapsed = time.perf_counter() - t0
    b = extract_free_region_3d(P.copy(), BOX, target.copy(), point_spacing=spacing.copy())
    assert a.status == b.status == "ok"
    assert np.array_equal(a.region.A, b.region.A) and np.array_equal(a.region.b, b.region.b)
    assert a.seed_length == b.seed_length and a.n_points == b.n_points
    assert 0.0 < a.time <= elapsed


def test_bad_inputs_raise():
    target = np.ones(3)
    with pytest.raises(GeometryError, match="3D"):
        extract_free_region_3d(np.zeros((1, 3)), Polygon.rectangle(), target)
    with pytest.raises(InputError, match="shape"):
        extract_free_region_3d(np.zeros((4, 2)), BOX, target)
    with pytest.raises(InputError, match="NaN"):
        extract_free_region_3d(np.array([[1.0, np.nan, 0.0]]), BOX, target)
    with pytest.raises(InputError, match="target"):
        extract_free_region_3d(np.ones((1, 3)), BOX, np.ones(2))
    with pytest.raises(InputError, match="point_spacing"):
        extract_free_region_3d(np.ones((2, 3)), BOX, target, point_spacing=np.ones(3))
    with pytest.raises(InputError, match="point_spacing"):
        extract_free_region_3d(np.ones((2, 3)), BOX, target, point_spacing=-0.1)
    with pytest.raises(InputError, match="last_valid"):
        extract_free_region_3d(
            np.ones((2, 3)), BOX, target, last_valid=Polytope(np.vstack([np.eye(2), -np.eye(2)]), np.ones(4))
        )
    with pytest.raises(ConfigError, match="margin"):
        FreeRegionExtractor3D(BOX, margin=-0.1)
    with pytest.raises(ConfigError, match="lidar_range"):
        FreeRegionExtractor3D(BOX, lidar_range=1.5)
    with pytest.raises(InputError, match="pose_world"):
        FreeRegionExtractor3D(BOX).extract(np.ones((1, 3)), target, pose_world=np.eye(3))
