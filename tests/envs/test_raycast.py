"""The closed-form lidar (envs/raycast.py) against independent geometry and against PyBullet.

Truths:

* independent closed forms: a disk by the perpendicular foot (``h = |d x (c - o)|``, entry
  ``d.(c - o) - sqrt(r^2 - h^2)``), a box by intersecting the ray with its four edge segments;
* PyBullet's ``rayTestBatch`` on the same world. Bullet's ray-convex cast stops within
  ``BULLET_RAY_TOLERANCE`` (1 cm) of a shape and never enters it (see envs/raycast.py), so its
  range lies between the exact entries into the world dilated and shrunk by 1 cm. (It is not
  exact to 1e-6 even on box faces away from corners: on these 12,000 rays 1-9 % of such face
  hits differ by more, up to metres where Bullet stopped at another shape's 1 cm band.)
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.lidar import Lidar
from envs.movers import MOVER_HEIGHT, MoverBodies
from envs.raycast import BULLET_RAY_TOLERANCE, AnalyticLidar, cast_batch, cast_rays, scan_batch
from envs.robots import make_robot
from envs.scene import ROBOT_GROUP, BulletScene
from envs.world_map import WorldMap
from envs.worlds import forest_world, lturn_world
from sos_safety import Pose2D

Z = 0.2  # the lidar height
R = 5.0
DELTA = BULLET_RAY_TOLERANCE
EPS = 1e-7  # the rounding slack of the independent check (see its test)


def _truth_disk(o, d, c, r):
    """Entry of the ray into the disk by the perpendicular foot; inf without a hit."""
    w = c - o
    along = d @ w
    h = abs(d[0] * w[1] - d[1] * w[0])
    if w @ w <= r * r:
        return 0.0
    if h > r or along <= 0.0:
        return math.inf
    return along - math.sqrt(max(r * r - h * h, 0.0))


def _truth_box(o, d, corners):
    """Entry of the ray into a convex quadrilateral (ccw corners) by its edge segments."""
    e = np.roll(corners, -1, axis=0) - corners
    inside = all(e[k, 0] * (o[1] - corners[k, 1]) - e[k, 1] * (o[0] - corners[k, 0]) >= 0 for k in range(4))
    if inside:
        return 0.0
    best = math.inf
    for k in range(4):
        # o + t d = a + s e: Cramer's rule.
        a, ek = corners[k], e[k]
        den = d[0] * (-ek[1]) - d[1] * (-ek[0])
        rhs = a - o
        if abs(den) <= 1e-12 * math.hypot(*ek):  # parallel: only a collinear edge is met, at its nearer end
            if abs(d[0] * rhs[1] - d[1] * rhs[0]) <= 1e-12:
                ts = [(a - o) @ d, (a + ek - o) @ d]
                ts = [t for t in ts if t >= 0]
                if ts:
                    best = min(best, min(ts))
            continue
        t = (rhs[0] * (-ek[1]) - rhs[1] * (-ek[0])) / den
        s = (d[0] * rhs[1] - d[1] * rhs[0]) / den
        if t >= 0 and -1e-15 <= s <= 1 + 1e-15:
            best = min(best, t)
    return best


def _truth(o, d, world: WorldMap, movers: np.ndarray, mover_r: float, grow: float = 0.0) -> float:
    """First entry into the world dilated by ``grow`` (negative: shrunk; boxes as square boxes)."""
    best = math.inf
    for x, y, r in world.circles:
        if r + grow > 0:
            best = min(best, _truth_disk(o, d, np.array([x, y]), r + grow))
    for c in movers:
        best = min(best, _truth_disk(o, d, c, mover_r + grow))
    if len(world.boxes):
        grown = world.boxes.copy()
        grown[:, 2:4] += grow
        for _k, corners in enumerate(
            WorldMap(world.bounds, boxes=grown[(grown[:, 2:4] > 0).all(axis=1)]).box_corners()
        ):
            best = min(best, _truth_box(o, d, corners))
    return best


def _yawed_world(rng) -> WorldMap:
    circles = np.column_stack([rng.uniform(0, 10, 12), rng.uniform(0, 10, 12), rng.uniform(0.05, 0.4, 12)])
    boxes = np.column_stack(
        [rng.uniform(0, 10, 8), rng.uniform(0, 10, 8), rng.uniform(0.05, 1.0, 8), rng.uniform(0.05, 1.0, 8),
         rng.uniform(-math.pi, math.pi, 8)]
    )  # fmt: skip
    return WorldMap((0, 10, 0, 10), circles, boxes)


def _rays(world: WorldMap, movers: np.ndarray, mover_r: float, rng, n: int):
    """``n`` rays (origin, unit direction) of six kinds: random; tangent to a disk (+-1e-9 ..
    1e-3); through a box corner (+- the same); along a box edge; starting 1e-9 .. 1e-3 m off a
    surface; at random in the open. Origins strictly inside an obstacle are dropped."""
    disks = np.concatenate([world.circles, np.column_stack([movers, np.full(len(movers), mover_r)])])
    corners = world.box_corners().reshape(-1, 2) if len(world.boxes) else np.zeros((0, 2))
    lo, hi = np.array(world.bounds[::2]) - 1.0, np.array(world.bounds[1::2]) + 1.0
    out = []
    while len(out) < n:
        kind = rng.integers(5)
        o = rng.uniform(lo, hi)
        off = rng.choice([-1, 1]) * 10.0 ** rng.uniform(-9, -3) * (rng.random() < 0.8)
        if kind == 1 and len(disks):  # tangent to a disk
            x, y, r = disks[rng.integers(len(disks))]
            w = np.array([x, y]) - o
            dist = np.linalg.norm(w)
            if dist <= r + 1e-3:
                continue
            a = math.atan2(w[1], w[0]) + rng.choice([-1, 1]) * math.asin(min((r + off) / dist, 1.0))
            d = np.array([math.cos(a), math.sin(a)])
        elif kind == 2 and len(corners):  # through a corner
            target = corners[rng.integers(len(corners))] + off * rng.normal(size=2)
            d = target - o
            d /= np.linalg.norm(d)
        elif kind == 3 and len(world.boxes):  # along an edge, from outside the box
            k = rng.integers(len(world.boxes))
            cs = world.box_corners()[k]
            j = rng.integers(4)
            e = cs[(j + 1) % 4] - cs[j]
            e /= np.linalg.norm(e)
            normal = np.array([e[1], -e[0]])  # outward for ccw corners
            o = cs[j] - rng.uniform(0.01, 3.0) * e + off * normal
            d = e
        elif kind == 4:  # starting just off a surface, pointing anywhere
            if rng.random() < 0.5 and len(disks):
                x, y, r = disks[rng.integers(len(disks))]
                a = rng.uniform(-math.pi, math.pi)
                o = np.array([x, y]) + (r + abs(off) + 1e-12) * np.array([math.cos(a), math.sin(a)])
            elif len(world.boxes):
                k = rng.integers(len(world.boxes))
                x, y, hx, hy, yaw = world.boxes[k]
                u = rng.uniform(-1, 1)
                local = (
                    np.array([hx + abs(off) + 1e-12, u * hy])
                    if rng.random() < 0.5
                    else np.array([u * hx, hy + abs(off) + 1e-12])
                )
                local *= rng.choice([-1, 1])
                c, s = math.cos(yaw), math.sin(yaw)
                o = np.array([x + c * local[0] - s * local[1], y + s * local[0] + c * local[1]])
            a = rng.uniform(-math.pi, math.pi)
            d = np.array([math.cos(a), math.sin(a)])
        else:
            a = rng.uniform(-math.pi, math.pi)
            d = np.array([math.cos(a), math.sin(a)])
        sd = world.distance(o[None])[0]
        if len(movers):
            sd = min(sd, (np.linalg.norm(movers - o, axis=1) - mover_r).min())
        if sd <= 0.0:
            continue
        out.append((o, d))
    return out


def _bullet_ranges(world: WorldMap, movers, mover_r, rays):
    scene = BulletScene()
    try:
        scene.build(world, make_robot("rectangle"))
        scene.set_robot_pose(Pose2D(-50.0, -50.0, 0.0))  # out of the way (the lidar ignores it anyway)
        if len(movers):
            MoverBodies(scene.client, len(movers), mover_r).set_positions(movers)
        starts = [[o[0], o[1], Z] for o, _ in rays]
        ends = [[o[0] + R * d[0], o[1] + R * d[1], Z] for o, d in rays]
        out = []
        for k in range(0, len(rays), 1000):
            res = p.rayTestBatch(
                starts[k : k + 1000], ends[k : k + 1000], collisionFilterMask=0xFFFF & ~ROBOT_GROUP,
                physicsClientId=scene.client,
            )  # fmt: skip
            out += [r[2] * R if r[0] >= 0 else math.inf for r in res]
        return np.array(out)
    finally:
        scene.close()


def _analytic(world, movers, mover_r, rays):
    lidar = AnalyticLidar(max_range=R)
    lidar.set_world(world)
    lidar.set_movers(movers, mover_r, MOVER_HEIGHT)
    O = np.array([o for o, _ in rays])
    D = np.array([d for _, d in rays])[:, None, :]
    disks = np.repeat(lidar.disks[None], len(rays), axis=0)
    boxes = np.repeat(lidar.boxes[None], len(rays), axis=0)
    ranges, hit = cast_rays(O, D, R, disks, np.ones(disks.shape[:2], bool), boxes, np.ones(boxes.shape[:2], bool))
    return np.where(hit[:, 0], ranges[:, 0], np.inf)


def _worlds():
    rng = np.random.default_rng(7)
    forest = forest_world(rng, make_robot("rectangle"), length=12.0, width=6.0).map
    lturn = lturn_world().map
    yawed = _yawed_world(rng)
    movers_f = np.array([[3.0, 2.0], [6.5, 4.0], [9.0, 1.5]])
    movers_y = np.array([[2.0, 8.0], [8.0, 2.0]])
    return [
        ("forest", forest, movers_f, 0.25),
        ("lturn", lturn, np.zeros((0, 2)), 0.25),
        ("yawed", yawed, movers_y, 0.3),
    ]


@pytest.fixture(scope="module")
def cast():
    """12,000 rays over three worlds, with the closed-form, independent and PyBullet answers."""
    rng = np.random.default_rng(0)
    rows = []
    for name, world, movers, mr in _worlds():
        rays = _rays(world, movers, mr, rng, 4000)
        ana = _analytic(world, movers, mr, rays)
        truth = np.array([min(_truth(o, d, world, movers, mr), math.inf) for o, d in rays])
        truth = np.where(truth <= R, truth, math.inf)
        grown = np.array([_truth(o, d, world, movers, mr, +DELTA) for o, d in rays])
        shrunk = np.array([_truth(o, d, world, movers, mr, -DELTA) for o, d in rays])
        bullet = _bullet_ranges(world, movers, mr, rays)
        eps = [np.array([_truth(o, d, world, movers, mr, g) for o, d in rays]) for g in (EPS, -EPS)]
        eps = [np.where(e <= R, e, np.inf) for e in eps]
        rows.append((name, world, movers, mr, rays, ana, truth, grown, shrunk, bullet, *eps))
    return rows


def test_closed_form_equals_independent_geometry(cast):
    """Ranges equal the independent closed forms to 1e-9 m on every ray that is not tangent to
    within rounding; on every ray the range lies between the independent entries into the world
    grown and shrunk by EPS = 1e-7 m. (The two formulas round differently: at a tangency,
    ``b^2 - q`` and ``r^2 - h^2`` carry absolute errors ~1e-16 m^2, so the hit sets may differ
    only for a ray whose miss distance is below ~1e-15 m, far inside EPS; a range error of a
    non-tangent ray is a few ulps of ``R = 5 m``, ~1e-15 m.)"""
    for name, _w, _m, _r, _rays, ana, truth, _g, _s, _b, grown_eps, shrunk_eps in cast:
        assert np.all(ana >= grown_eps - 1e-9), name
        assert np.all(ana <= shrunk_eps + 1e-9), name
        with np.errstate(invalid="ignore"):  # inf - inf on rays that miss
            clear = np.isfinite(truth) & (shrunk_eps - grown_eps < 1e-6) | ~np.isfinite(grown_eps)
            err = np.abs(np.where(np.isfinite(truth), ana - truth, 0.0))[clear]
        assert np.all(np.isfinite(ana[clear]) == np.isfinite(truth[clear])), name
        assert err.max(initial=0.0) < 1e-9, (name, err.max())
        assert clear.mean() > 0.5, name  # the (many, by design) tangent rays are not the whole check


def test_pybullet_within_its_own_tolerance(cast):
    """Bullet's range lies between the exact entries into the world grown and shrunk by its
    1 cm ray tolerance; it hits whenever the shrunk world is hit and only where the grown one is."""
    total = 0
    for name, _w, _m, _r, rays, ana, _truth, grown, shrunk, bullet, *_ in cast:
        total += len(rays)
        grown = np.where(grown <= R, grown, np.inf)
        shrunk = np.where(shrunk <= R, shrunk, np.inf)
        hb = np.isfinite(bullet)
        assert np.all(hb[np.isfinite(shrunk)]), name
        assert not np.any(hb[~np.isfinite(grown)]), name
        assert np.all(bullet[hb] >= grown[hb] - 1e-9), name
        upper = np.isfinite(shrunk) & hb
        assert np.all(bullet[upper] <= shrunk[upper] + 1e-9), name
        # ... and so does the closed form, exactly at the world itself.
        assert np.all(ana[np.isfinite(ana)] >= grown[np.isfinite(ana)] - 1e-9)
    assert total >= 10_000


def test_scan_matches_lidar_class_noise_and_shape():
    """AnalyticLidar.scan: same beams and noise draws as envs.lidar.Lidar (same rng state after),
    ranges within Bullet's tolerance bracket, and the scan of a batch equals the single scans."""
    rng = np.random.default_rng(3)
    world = forest_world(rng, make_robot("rectangle"), length=12.0, width=6.0).map
    scene = BulletScene()
    try:
        scene.build(world, make_robot("rectangle"))
        bl = Lidar(scene.client, noise_std=0.01, ignore_group=ROBOT_GROUP)
        al = AnalyticLidar(noise_std=0.01)
        al.set_world(world)
        pose = Pose2D(1.0, 3.0, 0.3)
        scene.set_robot_pose(pose)
        g1, g2 = np.random.default_rng(5), np.random.default_rng(5)
        a, b = al.scan(pose, g1), bl.scan(pose, g2)
        assert g1.bit_generator.state == g2.bit_generator.state
        np.testing.assert_array_equal(a.angles, b.angles)
        assert a.ranges.shape == b.ranges.shape and a.points.shape[1] == 2
        assert np.abs(a.ranges - b.ranges)[a.hit & b.hit].max() <= DELTA + 6 * 0.01  # noise drawn equally
        al2 = AnalyticLidar(noise_std=0.01)
        al2.set_world(lturn_world().map)
        poses = [pose, Pose2D(1.0, 0.3, 0.0)]
        s1 = scan_batch([al, al2], poses, [np.random.default_rng(1), np.random.default_rng(2)])
        s2 = [al.scan(poses[0], np.random.default_rng(1)), al2.scan(poses[1], np.random.default_rng(2))]
        for x, y in zip(s1, s2, strict=True):
            np.testing.assert_array_equal(x.ranges, y.ranges)
            np.testing.assert_array_equal(x.hit, y.hit)
    finally:
        scene.close()


@settings(max_examples=200, deadline=None)
@given(
    x=st.floats(-3, 3), y=st.floats(-3, 3), r=st.floats(0.05, 1.0), a=st.floats(-math.pi, math.pi),
    hx=st.floats(0.05, 1.0), hy=st.floats(0.05, 1.0), yaw=st.floats(-math.pi, math.pi),
)  # fmt: skip
def test_hit_point_is_on_the_surface(x, y, r, a, hx, hy, yaw):
    """Property: a returned hit point lies on the boundary of what it hit (signed distance 0 to
    1e-9 m: rounding of ranges <= 20 m), and the segment before it is free (sampled)."""
    world = WorldMap((-10, 10, -10, 10), [[x, y, r]], [[-x, -y, hx, hy, yaw]])
    o = np.array([4.0 * math.cos(a), 4.0 * math.sin(a)]) * 2.0
    if world.distance(o[None])[0] <= 0:
        return
    for target in (np.array([x, y]), np.array([-x, -y])):
        d = target - o
        d /= np.linalg.norm(d)
        lidar = AnalyticLidar(max_range=30.0)
        lidar.set_world(world)
        rng_d = cast_rays(o[None], d[None, None], 30.0, lidar.disks[None], np.ones((1, 1), bool), lidar.boxes[None],
                          np.ones((1, 1), bool))  # fmt: skip
        t, hit = rng_d[0][0, 0], rng_d[1][0, 0]
        assert hit  # aimed at a centre
        assert abs(world.distance((o + t * d)[None])[0]) < 1e-9
        s = np.linspace(0, t, 200, endpoint=False)
        assert (world.distance(o + s[:, None] * d) > 0).all()


@pytest.mark.parametrize("fov", [2 * math.pi, 1.5 * math.pi, 2 * math.pi - 0.05, 0.7])
def test_beam_culled_cast_equals_the_dense_cast(fov):
    """cast_batch tests each disk only on the beams within its angular extent; the ranges and
    hits equal the dense (every ray x every disk) cast bit for bit, on random worlds and poses,
    disks behind the robot, around it and containing it included."""
    rng = np.random.default_rng(int(fov * 1000))
    for _ in range(20):
        lidars, poses = [], []
        for _ in range(int(rng.integers(1, 5))):
            world = _yawed_world(rng)
            lidar = AnalyticLidar(n_beams=int(rng.integers(3, 400)), fov=fov, max_range=float(rng.uniform(1, 8)))
            lidar.set_world(world)
            movers = rng.uniform(0, 10, (int(rng.integers(0, 4)), 2))
            lidar.set_movers(movers, 0.3, MOVER_HEIGHT)
            lidars.append(lidar)
            poses.append(Pose2D(*rng.uniform([-1, -1, -4 * math.pi], [11, 11, 4 * math.pi])))
        # One batch needs one beam layout: give every lidar the first one's.
        for li in lidars[1:]:
            li.n_beams, li.max_range, li.angles, li.beam_spacing, li._dirs = (
                lidars[0].n_beams, lidars[0].max_range, lidars[0].angles, lidars[0].beam_spacing, lidars[0]._dirs,
            )  # fmt: skip
        got_r, got_h = cast_batch(lidars, poses)
        for i, (li, pose) in enumerate(zip(lidars, poses, strict=True)):
            D = li.ray_directions(pose)[None]
            disks, boxes = li.disks[None], li.boxes[None]
            want_r, want_h = cast_rays(
                pose.translation[None], D, li.max_range, disks, np.ones(disks.shape[:2], bool), boxes,
                np.ones(boxes.shape[:2], bool),
            )  # fmt: skip
            np.testing.assert_array_equal(got_r[i], want_r[0])
            np.testing.assert_array_equal(got_h[i], want_h[0])


# The dense cast as it was before the beam culling and the box speed-ups (envs/raycast.py at
# 30703ee, verbatim but for the names): every ray against every disk and every box.
def _dense_disks(O: np.ndarray, D: np.ndarray, C: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``(W, B)`` nearest entry ``t >= 0`` of the rays ``O[w] + t D[w, b]`` into the disks
    ``C[w, k] = (x, y, r)`` where ``valid[w, k]``; ``inf`` without a hit."""
    mx = O[:, None, 0] - C[:, :, 0]  # (W, N)
    my = O[:, None, 1] - C[:, :, 1]
    r = C[:, :, 2]
    q = mx * mx + my * my - r * r
    b = D[:, :, None, 0] * mx[:, None, :] + D[:, :, None, 1] * my[:, None, :]  # (W, B, N)
    disc = b * b - q[:, None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        root = np.sqrt(disc)
        t = q[:, None, :] / (root - b)  # = -b - root, without cancellation
    inside = q <= 0.0
    t = np.where(inside[:, None, :], 0.0, t)
    ok = valid[:, None, :] & (inside[:, None, :] | ((disc >= 0.0) & (b < 0.0)))
    t = np.where(ok, t, np.inf)
    return t.min(axis=2) if t.shape[2] else np.full(t.shape[:2], np.inf)


def _dense_boxes(O: np.ndarray, D: np.ndarray, Bx: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``(W, B)`` nearest entry ``t >= 0`` into the oriented boxes ``Bx[w, k] = (x, y, hx, hy,
    yaw)`` where ``valid[w, k]`` (slab method in each box's frame); ``inf`` without a hit."""
    c, s = np.cos(Bx[:, :, 4]), np.sin(Bx[:, :, 4])
    rx, ry = O[:, None, 0] - Bx[:, :, 0], O[:, None, 1] - Bx[:, :, 1]
    ox, oy = rx * c + ry * s, -rx * s + ry * c  # origin in the box frame, (W, N)
    dx = D[:, :, None, 0] * c[:, None, :] + D[:, :, None, 1] * s[:, None, :]  # (W, B, N)
    dy = -D[:, :, None, 0] * s[:, None, :] + D[:, :, None, 1] * c[:, None, :]
    near = np.full(dx.shape, -np.inf)
    far = np.full(dx.shape, np.inf)
    for o, d, h in ((ox, dx, Bx[:, :, 2]), (oy, dy, Bx[:, :, 3])):
        o3, h3 = o[:, None, :], h[:, None, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-h3 - o3) / d, (h3 - o3) / d
        lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
        # A ray parallel to the slab: inside it for all t, or never.
        par = d == 0.0
        in_slab = np.abs(o3) <= h3
        lo = np.where(par, np.where(in_slab, -np.inf, np.inf), lo)
        hi = np.where(par, np.where(in_slab, np.inf, -np.inf), hi)
        near, far = np.maximum(near, lo), np.minimum(far, hi)
    ok = valid[:, None, :] & (near <= far) & (far >= 0.0)
    t = np.where(ok, np.maximum(near, 0.0), np.inf)
    return t.min(axis=2) if t.shape[2] else np.full(t.shape[:2], np.inf)


def hit_count(t: np.ndarray, max_range: float) -> int:
    return int(np.sum(t <= max_range))


def test_batched_cast_equals_the_earlier_dense_cast():
    """cast_batch (disks culled by beam, boxes out of reach dropped, the slab test's shortcuts)
    equals the earlier dense cast bit for bit: random worlds with long thin walls around them
    (the forest's boundary), poses inside and near the walls, several lidars per batch."""
    rng = np.random.default_rng(5)
    hits = misses = 0
    for _ in range(30):
        lidars, poses = [], []
        n_beams, max_range = int(rng.integers(3, 400)), float(rng.uniform(1, 8))
        for _ in range(int(rng.integers(1, 5))):
            base = _yawed_world(rng)
            walls = np.array([[5, -0.1, 6, 0.1, 0], [5, 10.1, 6, 0.1, 0], [-0.1, 5, 0.1, 6, 0], [10.1, 5, 0.1, 6, 0]])
            world = WorldMap(base.bounds, base.circles, np.vstack([base.boxes, walls]))
            lidar = AnalyticLidar(n_beams=n_beams, max_range=max_range)
            lidar.set_world(world)
            lidar.set_movers(rng.uniform(0, 10, (int(rng.integers(0, 4)), 2)), 0.3, MOVER_HEIGHT)
            lidars.append(lidar)
            poses.append(Pose2D(*rng.uniform([-0.5, -0.5, -math.pi], [10.5, 10.5, math.pi])))
        got_r, got_h = cast_batch(lidars, poses)
        for i, (li, pose) in enumerate(zip(lidars, poses, strict=True)):
            O, D = pose.translation[None], li.ray_directions(pose)[None]
            disks, boxes = li.disks[None], li.boxes[None]
            t = np.minimum(
                _dense_disks(O, D, disks, np.ones(disks.shape[:2], bool)),
                _dense_boxes(O, D, boxes, np.ones(boxes.shape[:2], bool)),
            )[0]
            hits += hit_count(t, max_range)
            misses += len(t) - hit_count(t, max_range)
            hit = t <= max_range
            np.testing.assert_array_equal(got_h[i], hit)
            np.testing.assert_array_equal(got_r[i], np.where(hit, t, max_range))
    assert hits > 0 and misses > 0
