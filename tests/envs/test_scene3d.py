"""The 3D PyBullet scene (envs/scene3d.py) against independent geometry.

Clearance truths, per obstacle, for a pose of the body:

* a sphere: exact, the distance from its centre to the body (closed form for the box; for the
  ellipsoid the Lagrange condition solved by bisection here) minus its radius;
* a boundary face (ground, ceiling, walls): exact, by the body's support function;
* a cylinder: dense surface samples of the body; the sampled minimum is an upper bound of the
  distance, and minus the samples' covering radius ``eps`` a lower bound (the nearest point of
  a convex body to a disjoint convex obstacle is on its surface).

PyBullet must lie in ``[lower - mesh_error - 1e-6, upper + RIM]`` where ``mesh_error`` is the
ellipsoid mesh's reach beyond the body (0 for the box, which is a GEOM_BOX) and ``RIM`` the
most a cylinder rim rounded by its 1e-4 m margin reads long (``(sqrt 2 - 1) 1e-4``); and where
the truth overlaps it must report no clearance (``<= RIM``).

Rays: Bullet's ``rayTestBatch`` against the closed forms of tests/envs/ray_truth3d.py on >= 2,000
rays, a third of them grazing: a return lies outside the obstacles within ``RAY_TOLERANCE``
(1 mm) of a surface, never before the entry into the world grown by 1 mm, and every ray that
enters the world shrunk by 1 mm returns; planes are exact.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest
from scipy.spatial import ConvexHull, cKDTree
from scipy.spatial.transform import Rotation

from envs.forest3d_world import forest3d_world
from envs.scene import ROBOT_GROUP
from envs.scene3d import (
    OBSTACLE_MARGIN,
    RAY_TOLERANCE,
    BulletScene3D,
    circumscribed_vertices,
    rotation_to_quaternion,
)
from envs.world_map3d import WorldMap3D
from sos_safety import Box, Ellipse, Ellipsoid, EllipticCylinder, InputError, Pose3D

from .ray_truth3d import first_hit, grazing_rays, signed_distance

BOX = Box((0.5, 0.5, 0.15))
ELLIPSOID = Ellipsoid((0.25, 0.25, 0.075))
RIM = (math.sqrt(2.0) - 1.0) * OBSTACLE_MARGIN + 1e-9
WORLD = WorldMap3D(
    [[0.0, 0.0, 0.0], [4.0, 4.0, 3.0]],
    cylinders=np.array(
        [
            [1.0, 1.0, 0.15, 0.0, 3.0],  # a full-height trunk
            [3.0, 1.2, 0.1, 0.0, 1.4],  # a short one: its top and rim are in reach
            [1.2, 3.0, 0.2, 0.8, 2.0],  # floating: both caps
            [2.6, 2.8, 0.08, 1.0, 2.6],
        ]
    ),
    spheres=np.array([[2.0, 2.0, 1.5, 0.3], [3.1, 3.0, 0.6, 0.12], [1.9, 1.0, 2.3, 0.05], [0.8, 2.2, 1.2, 0.4]]),
)


@pytest.fixture(scope="module")
def scenes():
    out = {}
    for name, shape in (("box", BOX), ("ellipsoid", ELLIPSOID)):
        s = BulletScene3D()
        s.build(WORLD, shape)
        out[name] = s
    yield out
    for s in out.values():
        s.close()


# ----------------------------------------------------------------------------------------------
# small pieces
# ----------------------------------------------------------------------------------------------
def test_quaternion_matches_pybullet_for_every_rotation():
    rng = np.random.default_rng(0)
    mats = list(Rotation.random(200, random_state=1).as_matrix())
    mats += [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0]), np.eye(3)]
    mats += [Rotation.from_rotvec(np.pi * v / np.linalg.norm(v)).as_matrix() for v in rng.normal(size=(20, 3))]
    for R in mats:
        q = rotation_to_quaternion(R)
        assert abs(np.linalg.norm(q) - 1.0) < 1e-12
        back = np.array(p.getMatrixFromQuaternion(q)).reshape(3, 3)
        np.testing.assert_allclose(back, R, atol=1e-12)


def _ellipsoid_point_distance(q: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Distance from points outside the ellipsoid: the nearest point is ``a^2 q / (a^2 + lam)``
    with ``lam > 0`` the root of ``sum (a q / (a^2 + lam))^2 = 1`` (monotone: bisection)."""
    q = np.atleast_2d(q)
    lo, hi = np.zeros(len(q)), np.full(len(q), 100.0)
    for _ in range(120):
        mid = 0.5 * (lo + hi)
        g = ((a * q / (a * a + mid[:, None])) ** 2).sum(axis=1)
        lo, hi = np.where(g > 1, mid, lo), np.where(g > 1, hi, mid)
    near = a * a * q / (a * a + lo[:, None])
    return np.linalg.norm(q - near, axis=1)


def test_ellipsoid_mesh_contains_the_body_and_reports_its_excess():
    V, excess = circumscribed_vertices(ELLIPSOID)
    hull = ConvexHull(V)
    surface = ELLIPSOID.boundary(12000)
    # every surface point is inside the mesh (hull equations n.x + c <= 0)
    assert (surface @ hull.equations[:, :3].T + hull.equations[:, 3]).max() <= 1e-12
    a = np.array(ELLIPSOID.semi_axes)
    dist = _ellipsoid_point_distance(V, a)
    assert abs(dist.max() - excess) < 1e-9
    assert 0 < excess < 2e-3
    # a polyhedron is its own mesh; another shape with a support function is contained too
    Vb, eb = circumscribed_vertices(BOX)
    assert eb == 0.0 and len(Vb) == 8
    cyl = EllipticCylinder((0.3, 0.15), 0.2)
    Vc, ec = circumscribed_vertices(cyl)
    hc = ConvexHull(Vc)
    assert (cyl.boundary(20000) @ hc.equations[:, :3].T + hc.equations[:, 3]).max() <= 1e-12
    assert 0 <= ec < 2e-3


def test_build_needs_a_world_and_a_3d_robot():
    s = BulletScene3D()
    try:
        with pytest.raises(InputError):
            s.clearance(Pose3D())
        with pytest.raises(InputError):
            s.build("forest", BOX)
        with pytest.raises(InputError):
            s.build(WORLD, Ellipse((0.5, 0.3)))  # planar
    finally:
        s.close()
        s.close()  # idempotent


# ----------------------------------------------------------------------------------------------
# clearance against independent truth
# ----------------------------------------------------------------------------------------------
def _box_surface(h: np.ndarray, step: float) -> np.ndarray:
    """A grid on each face with spacing <= step (edges included)."""
    pts = []
    for axis in range(3):
        u, v = [k for k in range(3) if k != axis]
        nu, nv = (math.ceil(2 * h[u] / step) + 1, math.ceil(2 * h[v] / step) + 1)
        U, Vv = np.meshgrid(np.linspace(-h[u], h[u], nu), np.linspace(-h[v], h[v], nv))
        for side in (-1.0, 1.0):
            P = np.zeros((U.size, 3))
            P[:, u], P[:, v], P[:, axis] = U.ravel(), Vv.ravel(), side * h[axis]
            pts.append(P)
    return np.concatenate(pts)


def _cyl_point_dist(P: np.ndarray, c: np.ndarray) -> np.ndarray:
    x, y, r, z0, z1 = c
    d_xy = np.hypot(P[:, 0] - x, P[:, 1] - y) - r
    d_z = np.maximum(z0 - P[:, 2], P[:, 2] - z1)
    return np.where((d_xy > 0) | (d_z > 0), np.hypot(np.maximum(d_xy, 0), np.maximum(d_z, 0)), np.maximum(d_xy, d_z))


@pytest.fixture(scope="module")
def samples():
    h = np.array(BOX.size) / 2
    step = 0.004
    box = _box_surface(h, step)
    ell = ELLIPSOID.boundary(60000)
    dense = ELLIPSOID.boundary(600000)
    nn = cKDTree(ell).query(dense)[0].max()
    dense_gap = cKDTree(dense[:50000]).query(dense[:50000], k=2)[0][:, 1].max()
    # covering radius: the box grid's is half its cell diagonal; the Fibonacci lattice's is
    # measured on a 10x denser lattice (plus that lattice's own spacing)
    return {"box": (box, step / math.sqrt(2)), "ellipsoid": (ell, nn + dense_gap)}


def _truth(shape_name: str, pose: Pose3D, surface: np.ndarray, eps: float) -> tuple[float, float, bool]:
    """``(lower, upper, centre_in_doubt)`` of the body's clearance in WORLD at ``pose``."""
    R, t = pose.rotation, pose.position
    lower, upper = [], []
    doubt = False
    # boundary faces, exactly: min over the body of n.(R b + t) - offset = n.t - offset - h(-R^T n)
    a = np.array(ELLIPSOID.semi_axes)
    hbox = np.array(BOX.size) / 2
    lo, hi = WORLD.bounds
    for axis in range(3):
        for sign, face in ((1.0, lo[axis]), (-1.0, hi[axis])):
            n = np.zeros(3)
            n[axis] = sign
            d = -R.T @ n
            support = np.abs(d) @ hbox if shape_name == "box" else math.sqrt(((a * d) ** 2).sum())
            v = sign * (t[axis] - face) - support
            lower.append(v)
            upper.append(v)
    # spheres, exactly (the centre outside the body; else only an upper bound)
    for x, y, z, r in WORLD.spheres:
        q = R.T @ (np.array([x, y, z]) - t)
        if shape_name == "box":
            g = np.abs(q) - hbox
            d = np.linalg.norm(np.maximum(g, 0)) if np.any(g > 0) else g.max()
        else:
            d = _ellipsoid_point_distance(q, a)[0] if ((q / a) ** 2).sum() > 1 else -1.0
        if d < 0:
            doubt = True
            lower.append(-np.inf)
            upper.append(-r)
        else:
            lower.append(d - r)
            upper.append(d - r)
    # cylinders by surface samples
    P = surface @ R.T + t
    for c in WORLD.cylinders:
        s = _cyl_point_dist(P, c).min()
        upper.append(s)
        lower.append(s - eps if s > 0 else -np.inf)
    return float(min(lower)), float(min(upper)), doubt


def _poses(rng: np.random.Generator, n: int) -> list[Pose3D]:
    """Body centres near obstacle surfaces (and the ground), random attitudes."""
    out = []
    while len(out) < n:
        pick = rng.integers(3)
        if pick == 0:
            x, y, z, r = WORLD.spheres[rng.integers(len(WORLD.spheres))]
            u = rng.normal(size=3)
            c = np.array([x, y, z]) + (r + rng.uniform(0.0, 0.6)) * u / np.linalg.norm(u)
        elif pick == 1:
            x, y, r, z0, z1 = WORLD.cylinders[rng.integers(len(WORLD.cylinders))]
            phi = rng.uniform(-np.pi, np.pi)
            c = np.array([x, y, 0]) + (r + rng.uniform(0.0, 0.6)) * np.array([np.cos(phi), np.sin(phi), 0])
            c[2] = rng.uniform(z0 - 0.3, z1 + 0.3)
        else:
            c = np.array([rng.uniform(0.5, 3.5), rng.uniform(0.5, 3.5), rng.uniform(0.0, 0.5)])
        if np.all(c > WORLD.bounds[0] + 0.02) and np.all(c < WORLD.bounds[1] - 0.02):
            out.append(Pose3D(c, Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()))
    return out


@pytest.mark.parametrize("shape_name", ["box", "ellipsoid"])
def test_clearance_against_brute_force(scenes, samples, shape_name):
    scene = scenes[shape_name]
    surface, eps = samples[shape_name]
    mesh = scene.robot_mesh_error
    assert (mesh == 0.0) if shape_name == "box" else (0.0 < mesh < 2e-3)
    rng = np.random.default_rng(11 if shape_name == "box" else 12)
    n_clear = n_overlap = 0
    for pose in _poses(rng, 150):
        got = scene.clearance(pose)
        lower, upper, doubt = _truth(shape_name, pose, surface, eps)
        assert got <= upper + RIM + 1e-9, (pose, got, upper)  # never clearer than the truth
        if upper <= 0:
            n_overlap += 1
            assert got <= RIM
        if lower > 0 and not doubt:
            n_clear += 1
            assert got >= lower - mesh - 1e-6, (pose, got, lower)
    assert n_clear > 60 and n_overlap > 20, (n_clear, n_overlap)


def test_clearance_of_axis_aligned_box_is_exact(scenes):
    scene = scenes["box"]
    half = np.array(BOX.size) / 2
    rng = np.random.default_rng(5)
    centres = rng.uniform(WORLD.bounds[0] + 0.05, WORLD.bounds[1] - 0.05, (400, 3))
    truth = WORLD.box_clearance(centres, half)
    got = np.array([scene.clearance(Pose3D(c)) for c in centres])
    clear = truth > 0
    assert clear.sum() > 100 and (~clear).sum() > 20
    # exact for boxes, up to the 1e-4 m rounding of cylinder rims (which reads long)
    np.testing.assert_array_less(np.abs(got[clear] - truth[clear]), RIM + 1e-9)
    assert np.all(got[~clear] <= 0.0 + 1e-9)


def test_pruned_search_equals_querying_every_obstacle():
    world = forest3d_world(np.random.default_rng(2))
    scene = BulletScene3D()
    try:
        for shape in (BOX, ELLIPSOID):
            scene.build(world, shape)
            rng = np.random.default_rng(3)
            for _ in range(40):
                c = rng.uniform(world.bounds[0] + 0.1, world.bounds[1] - 0.1)
                pose = Pose3D(c, Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix())
                got, k = scene.closest(pose)
                cid = scene.client
                every = [
                    min(
                        (pt[8] for pt in p.getClosestPoints(scene.robot_id, int(b), 50.0, physicsClientId=cid)),
                        default=np.inf,
                    )
                    for b in scene.obstacle_ids
                ]
                assert got == pytest.approx(min(every), abs=1e-12)
                assert every[k] == pytest.approx(got, abs=1e-12)
                assert isinstance(scene.obstacle_name(k), str)
    finally:
        scene.close()


# ----------------------------------------------------------------------------------------------
# rays
# ----------------------------------------------------------------------------------------------
def _rays(rng: np.random.Generator, n_random: int, n_grazing: int) -> tuple[np.ndarray, np.ndarray]:
    O = []
    while len(O) < n_random:
        o = rng.uniform(WORLD.bounds[0] + 0.05, WORLD.bounds[1] - 0.05)
        if WORLD.point_clearance(o[None])[0] > 0.05:
            O.append(o)
    O = np.array(O)
    # half aimed at obstacles' centres (non-grazing hits), half in random directions
    targets = np.concatenate(
        [WORLD.spheres[:, :3], np.column_stack([WORLD.cylinders[:, :2], WORLD.cylinders[:, 3:].mean(1)])]
    )
    aim = targets[rng.integers(len(targets), size=n_random // 2)] + rng.normal(scale=0.05, size=(n_random // 2, 3))
    D = np.concatenate([aim - O[: n_random // 2], rng.normal(size=(n_random - n_random // 2, 3))])
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    Og, Dg, _ = grazing_rays(rng, WORLD, n_grazing)
    return np.concatenate([O, Og]), np.concatenate([D, Dg])


def test_bullet_rays_within_their_tolerance_of_the_closed_form(scenes):
    scene = scenes["ellipsoid"]
    scene.set_robot_pose(Pose3D([3.5, 3.5, 2.5]))
    rng = np.random.default_rng(21)
    O, D = _rays(rng, 2400, 1200)
    R = 5.0
    frac, hit = scene.cast_rays(O, O + R * D)
    tb = frac * R
    delta = RAY_TOLERANCE
    t_exact, what = first_hit(O, D, WORLD)
    t_grown, what_grown = first_hit(O, D, WORLD, grow=delta + 1e-6)
    t_shrunk, what_shrunk = first_hit(O, D, WORLD, grow=-delta)
    assert np.all(hit[t_shrunk <= R])  # a ray that truly enters an obstacle returns
    assert not np.any(hit[t_grown > R])  # and none comes back from farther than 1 mm of everything
    assert np.all(tb[hit] >= t_grown[hit] - 1e-9)  # it never stops short of the 1 mm shell
    pts = O[hit] + tb[hit, None] * D[hit]
    depth = signed_distance(pts, WORLD)
    assert depth.min() >= -1e-5 and depth.max() <= delta + 1e-6  # outside, within 1 mm of a surface
    # planes are exact where no obstacle is within 1 mm of the ray's path to them
    plane = hit & (what == -1) & (first_hit(O, D, WORLD, grow=delta + 1e-6, bounds=False)[0] > t_exact)
    assert plane.sum() > 300
    np.testing.assert_allclose(tb[plane], t_exact[plane], atol=1e-9)
    # non-grazing obstacle hits (incidence within 60 degrees of the normal, the same obstacle
    # first in the worlds grown and shrunk by 1 mm: no other one grazed, no rim clipped): 1 mm / cos
    obst = hit & (what >= 0) & (t_exact <= R) & (what_grown == what) & (what_shrunk == what)
    assert obst.sum() > 1000
    P = O[obst] + t_exact[obst, None] * D[obst]
    normals = np.zeros_like(P)
    n_cyl = len(WORLD.cylinders)
    for i, (w, q) in enumerate(zip(what[obst], P, strict=True)):
        if w < n_cyl:
            x, y, r, z0, z1 = WORLD.cylinders[w]
            if abs(q[2] - z1) < 1e-9:
                normals[i] = [0, 0, 1]
            elif abs(q[2] - z0) < 1e-9:
                normals[i] = [0, 0, -1]
            else:
                normals[i] = [q[0] - x, q[1] - y, 0]
        else:
            normals[i] = q - WORLD.spheres[w - n_cyl, :3]
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    cos = -(normals * D[obst]).sum(axis=1)
    head_on = cos > 0.5
    err = tb[obst] - t_exact[obst]
    assert head_on.sum() > 800
    assert np.all(np.abs(err[head_on]) <= delta / cos[head_on] + 1e-5)


def test_rays_never_return_the_robot(scenes):
    for scene in scenes.values():
        pose = Pose3D([2.0, 3.4, 2.4], Rotation.from_euler("xyz", [0.4, -0.3, 1.0]).as_matrix())
        scene.set_robot_pose(pose)
        u = np.random.default_rng(0).normal(size=(500, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        assert WORLD.point_clearance(pose.position[None])[0] > 0.3
        # through the body from outside it (starts in free space), and from inside it
        u = u[WORLD.point_clearance(pose.position + u) > 0.01][:400]
        starts = np.concatenate([pose.position + u, np.tile(pose.position, (len(u), 1))])
        ends = np.concatenate([pose.position - u, pose.position + u])
        length = np.linalg.norm(ends - starts, axis=1)
        D = (ends - starts) / length[:, None]
        frac, hit = scene.cast_rays(starts, ends)
        t_grown = first_hit(starts, D, WORLD, grow=RAY_TOLERANCE + 1e-6)[0]
        t_shrunk = first_hit(starts, D, WORLD, grow=-RAY_TOLERANCE)[0]
        assert np.all(hit[t_shrunk <= length]) and not np.any(hit[t_grown > length])
        assert np.all(frac[hit] * length[hit] >= t_grown[hit] - 1e-9)  # the body never stops a ray
        # sanity: the same rays do meet the body when it takes part in collisions (with a ray
        # margin: Bullet's ray cast misses most boxes and meshes of margin 0)
        c = scene.client
        p.setCollisionFilterGroupMask(scene.robot_id, -1, 1, -1, physicsClientId=c)
        p.changeDynamics(scene.robot_id, -1, collisionMargin=OBSTACLE_MARGIN, physicsClientId=c)
        try:
            seen = p.rayTestBatch(starts[: len(u)], ends[: len(u)], physicsClientId=c)
            assert sum(r[0] == scene.robot_id for r in seen) > 0.95 * len(u)
        finally:
            p.setCollisionFilterGroupMask(scene.robot_id, -1, ROBOT_GROUP, 0, physicsClientId=c)
            p.changeDynamics(scene.robot_id, -1, collisionMargin=0.0, physicsClientId=c)


def test_cast_rays_chunks_large_batches_and_checks_shapes(scenes):
    scene = scenes["box"]
    scene.set_robot_pose(Pose3D([3.5, 0.5, 0.5]))
    rng = np.random.default_rng(4)
    n = 2 * int(p.MAX_RAY_INTERSECTION_BATCH_SIZE) + 1000  # three batches
    O = np.tile([2.0, 2.0, 2.6], (n, 1))
    u = rng.normal(size=(n, 3))
    E = O + 6.0 * u / np.linalg.norm(u, axis=1, keepdims=True)  # longer than any way out
    frac, hit = scene.cast_rays(O, E)
    assert frac.shape == (n,) and hit.shape == (n,)
    tail_f, tail_h = scene.cast_rays(O[-1000:], E[-1000:])
    np.testing.assert_array_equal(frac[-1000:], tail_f)
    np.testing.assert_array_equal(hit[-1000:], tail_h)
    assert np.all(frac[~hit] == 1.0) and hit.all()  # every ray leaves the 4 x 4 x 3 box
    with pytest.raises(InputError):
        scene.cast_rays(O[:, :2], E[:, :2])
    with pytest.raises(InputError):
        scene.cast_rays(O[:5], E[:4])
