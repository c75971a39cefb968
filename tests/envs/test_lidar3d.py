"""The 3D lidar (envs/lidar3d.py) against independent closed forms, geometry and statistics.

Truths: the closed-form ray casts of tests/envs/ray_truth3d.py (cylinder side and caps,
spheres, the box faces); exact signed distances of the returned points; the beam grid by its
definition; fault effects by their statistics (binomial and Poisson bounds at 5 sigma).

The analytic backend is exact: each range lies between the first entries into the world grown
and shrunk by ``1e-9`` m (rounding), which for a non-grazing beam is the exact entry to ~1e-9.
The Bullet backend lies in Bullet's 1 mm band (see tests/envs/test_scene3d.py).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from envs.faults import Faults
from envs.forest3d_world import forest3d_world
from envs.lidar3d import Lidar3D, ray_cylinder_entry, ray_sphere_entry
from envs.scene3d import RAY_TOLERANCE, BulletScene3D
from envs.world_map3d import WorldMap3D
from sos_safety import Box, ConfigError, Ellipsoid, InputError, Pose3D

from .ray_truth3d import cylinder_entry, first_hit, grazing_rays, signed_distance, sphere_entry

ROUND = 1e-9  # the analytic cast's rounding band, m


def _random_world(seed: int) -> WorldMap3D:
    rng = np.random.default_rng(seed)
    n, m = 40, 60
    z0 = rng.uniform(0.0, 1.5, n) * (rng.random(n) < 0.6)  # most stand on the ground, some float
    cyl = np.column_stack([rng.uniform(0, 8, n), rng.uniform(0, 6, n), rng.uniform(0.05, 0.3, n), z0,
                           z0 + rng.uniform(0.3, 3.0, n)])  # fmt: skip
    sph = np.column_stack(
        [rng.uniform(0, 8, m), rng.uniform(0, 6, m), rng.uniform(0.1, 2.9, m), rng.uniform(0.04, 0.5, m)]
    )
    return WorldMap3D([[0, 0, 0], [8, 6, 3]], cyl, sph)


def _free_poses(rng: np.random.Generator, world: WorldMap3D, n: int, room: float = 0.3) -> list[Pose3D]:
    out = []
    while len(out) < n:
        c = rng.uniform(world.bounds[0], world.bounds[1])
        if signed_distance(c[None], world)[0] > room:
            out.append(Pose3D(c, Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()))
    return out


@pytest.fixture(scope="module")
def world():
    return _random_world(0)


# ----------------------------------------------------------------------------------------------
# beams
# ----------------------------------------------------------------------------------------------
def test_beam_grid_order_and_spacing():
    li = Lidar3D(n_elevation=5, n_azimuth=12, elevation=(-20, 40))
    d = li.directions
    assert d.shape == (60, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-15)
    el = np.degrees(np.arcsin(d[:, 2])).reshape(5, 12)
    az = np.arctan2(d[:, 1], d[:, 0]).reshape(5, 12)
    np.testing.assert_allclose(el, np.repeat(np.linspace(-20, 40, 5)[:, None], 12, axis=1), atol=1e-12)
    want_az = -np.pi + np.arange(12) * 2 * np.pi / 12
    np.testing.assert_allclose(np.cos(az - want_az[None, :]), 1.0, atol=1e-12)  # -pi and pi are one angle
    # beam_spacing: the largest angle to a neighbour in the ring or in the next ring, brute force
    grid = d.reshape(5, 12, 3)
    ring = np.arccos(np.clip((grid * np.roll(grid, -1, axis=1)).sum(-1), -1, 1))
    rings = np.arccos(np.clip((grid[1:] * grid[:-1]).sum(-1), -1, 1))
    assert li.beam_spacing == pytest.approx(max(ring.max(), rings.max()), abs=1e-12)
    one = Lidar3D(n_elevation=1, n_azimuth=8, elevation=(10, 30))
    np.testing.assert_allclose(np.degrees(np.arcsin(one.directions[:, 2])), 20.0, atol=1e-12)
    full = Lidar3D(n_elevation=7, n_azimuth=6, elevation=(-90, 90))
    np.testing.assert_allclose(full.directions[:6], [[0, 0, -1]] * 6, atol=1e-15)
    assert full.beam_spacing == pytest.approx(math.radians(60), abs=1e-12)  # both ring and azimuth gaps


@pytest.mark.parametrize(
    "kwargs",
    [
        {"n_elevation": 0},
        {"n_elevation": 2.5},
        {"n_elevation": True},
        {"n_azimuth": 2},
        {"elevation": (-100, 10)},
        {"elevation": (10, -10)},
        {"elevation": (5, 5)},
        {"elevation": "wide"},
        {"elevation": (0, float("nan"))},
        {"max_range": 0.0},
        {"max_range": float("inf")},
        {"noise": -0.01},
        {"mount": (0.0, 0.0)},
        {"mount": "top"},
        {"backend": "gpu"},
        {"threads": -1},
    ],
)
def test_bad_arguments_raise_config_error(kwargs):
    with pytest.raises(ConfigError):
        Lidar3D(**kwargs)


# ----------------------------------------------------------------------------------------------
# the analytic cast against the closed forms
# ----------------------------------------------------------------------------------------------
def test_primitives_on_grazing_and_random_rays(world):
    """Each grazing ray against the obstacle it grazes (offsets down to 1e-12 m), random rays
    against random obstacles; every ray its own origin (obstacles shifted to a common one)."""
    rng = np.random.default_rng(1)
    Og, Dg, which = grazing_rays(rng, world, 3000, offsets=(1e-12, 1e-2))
    Or = rng.uniform(world.bounds[0], world.bounds[1], (2000, 3))
    Dr = rng.normal(size=(2000, 3))
    O, D = np.concatenate([Og, Or]), np.concatenate([Dg, Dr / np.linalg.norm(Dr, axis=1, keepdims=True)])
    n_cyl = len(world.cylinders)
    k = np.concatenate([which, rng.integers(n_cyl + len(world.spheres), size=2000)])
    cyl, sph = k < n_cyl, k >= n_cyl
    assert cyl.sum() > 1000 and sph.sum() > 1000
    shift = np.zeros((len(O), 5))
    shift[:, :2], shift[:, 3], shift[:, 4] = O[:, :2], O[:, 2], O[:, 2]
    got_c = ray_cylinder_entry(np.zeros(3), D[cyl], world.cylinders[k[cyl]] - shift[cyl])
    s = world.spheres[k[sph] - n_cyl]
    got_s = ray_sphere_entry(np.zeros(3), D[sph], np.column_stack([s[:, :3] - O[sph], s[:, 3]]))
    lo_c, hi_c, lo_s, hi_s = [], [], [], []
    for o, d, c in zip(O[cyl], D[cyl], world.cylinders[k[cyl]], strict=True):
        lo_c.append(cylinder_entry(o[None], d[None], c + [0, 0, ROUND, -ROUND, ROUND])[0])
        hi_c.append(cylinder_entry(o[None], d[None], c + [0, 0, -ROUND, ROUND, -ROUND])[0])
    for o, d, q in zip(O[sph], D[sph], s, strict=True):
        lo_s.append(sphere_entry(o[None], d[None], q[:3], q[3] + ROUND)[0])
        hi_s.append(sphere_entry(o[None], d[None], q[:3], q[3] - ROUND)[0])
    for got, lo, hi in ((got_c, np.array(lo_c), np.array(hi_c)), (got_s, np.array(lo_s), np.array(hi_s))):
        assert np.all((got >= lo - 1e-12) & (got <= hi + 1e-12))  # inf == inf for misses
        hits = np.isfinite(hi) & (hi - np.where(np.isfinite(lo), lo, -np.inf) < 1e-6)  # well inside: exact
        assert hits.sum() > 300 and np.isfinite(got[hits]).all()
    g = np.arange(len(O)) < len(Og)
    assert np.isfinite(got_c[g[cyl]]).sum() > 300 and np.isinf(got_c[g[cyl]]).sum() > 300  # grazing hits and misses


def test_analytic_scan_matches_the_closed_form(world):
    rng = np.random.default_rng(2)
    li = Lidar3D(n_elevation=16, n_azimuth=180, elevation=(-60, 60), max_range=6.0, noise=0.0, mount=(0.1, -0.05, 0.04))
    n_hits = n_exact = n_grazing = 0
    for pose in _free_poses(rng, world, 6):
        ranges, hit = li.cast(world, pose)
        o = pose.transform(li.mount[None])[0]
        D = li.directions @ pose.rotation.T
        O = np.tile(o, (len(D), 1))
        t_exact, _ = first_hit(O, D, world)
        t_lo, _ = first_hit(O, D, world, grow=ROUND)
        t_hi, _ = first_hit(O, D, world, grow=-ROUND)
        # returns: within range in the world shrunk by 1e-9 -> returns; beyond it grown -> none
        assert np.all(hit[t_hi <= li.max_range]) and not np.any(hit[t_lo > li.max_range])
        assert np.all(ranges[~hit] == li.max_range)
        assert np.all((ranges[hit] >= t_lo[hit] - 1e-12) & (ranges[hit] <= t_hi[hit] + 1e-12))
        exact = hit & (t_hi - t_lo < 1e-6)
        assert np.all(np.abs(ranges[exact] - t_exact[exact]) <= 1e-6)
        n_hits += int(hit.sum())
        n_exact += int((np.abs(ranges - t_exact) <= 1e-9)[hit].sum())
        n_grazing += int((hit & (t_hi - t_lo >= 1e-6)).sum())
        # the returned points lie on the surfaces, and the segment from the mount to each is free
        scan = li.scan(world, pose)
        P = pose.transform(scan.points_body)
        assert np.abs(signed_distance(P, world)).max() <= 1e-9
        mid = pose.transform(li.mount + 0.5 * scan.directions[scan.hit] * scan.ranges[scan.hit, None])
        assert signed_distance(mid, world).min() > 0
    assert n_hits > 10000 and n_exact > 0.99 * n_hits


def test_culling_keeps_beams_from_inside_bounding_spheres():
    # the origin between close trunks and spheres, inside some bounding spheres; beams up to the poles
    world = WorldMap3D(
        [[0, 0, 0], [3, 3, 3]],
        cylinders=np.array([[1.3, 1.5, 0.2, 0.0, 3.0], [1.75, 1.5, 0.2, 1.0, 1.45], [1.5, 1.8, 0.05, 1.6, 1.7]]),
        spheres=np.array([[1.5, 1.2, 1.5, 0.1], [1.5, 1.5, 1.62, 0.05]]),
    )
    li = Lidar3D(n_elevation=91, n_azimuth=360, elevation=(-90, 90), max_range=5.0, noise=0.0)
    rng = np.random.default_rng(3)
    for _ in range(4):
        R = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
        pose = Pose3D([1.55, 1.5, 1.5], R)
        ranges, hit = li.cast(world, pose)
        D = li.directions @ R.T
        O = np.tile(pose.position, (len(D), 1))
        t_lo, _ = first_hit(O, D, world, grow=ROUND)
        t_hi, _ = first_hit(O, D, world, grow=-ROUND)
        assert hit.all()
        assert np.all((ranges >= t_lo - 1e-12) & (ranges <= t_hi + 1e-12))


def test_bullet_backend_within_its_band_and_never_the_robot(world):
    scene = BulletScene3D()
    try:
        rng = np.random.default_rng(4)
        for robot in (Box((0.5, 0.5, 0.15)), Ellipsoid((0.25, 0.25, 0.075))):
            scene.build(world, robot)
            bullet = Lidar3D(n_azimuth=180, noise=0.0, max_range=6.0, backend="bullet")
            exact = Lidar3D(n_azimuth=180, noise=0.0, max_range=6.0)
            for pose in _free_poses(rng, world, 3, room=0.4):
                scene.set_robot_pose(pose)  # the lidar sits inside the body
                rb, hb = bullet.cast(scene, pose)
                ra, ha = exact.cast(scene, pose)  # the analytic backend reads the scene's map
                D = bullet.directions @ pose.rotation.T
                O = np.tile(pose.position, (len(D), 1))
                t_grown, _ = first_hit(O, D, world, grow=RAY_TOLERANCE + 1e-6)
                t_shrunk, _ = first_hit(O, D, world, grow=-RAY_TOLERANCE)
                assert np.all(hb[t_shrunk <= 6.0]) and not np.any(hb[t_grown > 6.0])
                assert np.all(rb[hb] >= t_grown[hb] - 1e-9)  # never stopped by the robot's body
                P = pose.transform(bullet.directions[hb] * rb[hb, None])
                sd = signed_distance(P, world)
                assert sd.min() >= -1e-5 and sd.max() <= RAY_TOLERANCE + 1e-6
                both = ha & hb
                assert np.mean(np.abs(ra[both] - rb[both]) <= RAY_TOLERANCE) > 0.95
        with pytest.raises(InputError):
            Lidar3D(backend="bullet").cast(world, Pose3D([1, 1, 1]))
    finally:
        scene.close()


# ----------------------------------------------------------------------------------------------
# noise, faults, determinism
# ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def room():
    """A small empty room: every beam of an 8 m lidar returns (the far corner is 5.4 m away)."""
    return WorldMap3D([[0, 0, 0], [4, 3, 2]])


POSE = Pose3D([2.0, 1.5, 1.0], Rotation.from_euler("xyz", [0.3, -0.2, 0.7]).as_matrix())


def test_noise_statistics_and_clipping(room):
    clean = Lidar3D(noise=0.0).scan(room, POSE)
    assert clean.hit.all()
    noisy = Lidar3D(noise=0.05).scan(room, POSE, np.random.default_rng(0))
    np.testing.assert_array_equal(noisy.hit, clean.hit)
    resid = noisy.ranges - clean.ranges
    n = resid.size
    assert abs(resid.std() - 0.05) < 5 * 0.05 / math.sqrt(2 * n)
    assert abs(resid.mean()) < 5 * 0.05 / math.sqrt(n)
    tiny = Lidar3D(noise=2.0, max_range=8.0).scan(room, POSE, np.random.default_rng(1))
    assert tiny.ranges.min() >= 0.0 and tiny.ranges.max() <= 8.0
    assert np.any(tiny.ranges == 0.0)  # clipped at 0
    np.testing.assert_allclose(tiny.point_spacing, tiny.ranges[tiny.hit] * tiny.beam_spacing)
    np.testing.assert_allclose(tiny.points_body, tiny.directions[tiny.hit] * tiny.ranges[tiny.hit, None])


def test_same_generator_same_scan(world):
    li = Lidar3D(noise=0.02)
    faults = Faults(beam_dropout=0.2, spurious_returns=5.0, range_noise=0.01)
    pose = _free_poses(np.random.default_rng(5), world, 1)[0]
    a = li.scan(world, pose, np.random.default_rng(9), faults)
    b = li.scan(world, pose, np.random.default_rng(9), faults)
    c = li.scan(world, pose, np.random.default_rng(10), faults)
    np.testing.assert_array_equal(a.ranges, b.ranges)
    np.testing.assert_array_equal(a.hit, b.hit)
    np.testing.assert_array_equal(a.points_body, b.points_body)
    assert not np.array_equal(a.ranges, c.ranges)


def test_beam_dropout_fraction(room):
    li = Lidar3D(noise=0.0)
    scan = li.scan(room, POSE, np.random.default_rng(0), Faults(beam_dropout=0.3))
    n = scan.hit.size
    lost = 1.0 - scan.hit.mean()
    assert abs(lost - 0.3) < 5 * math.sqrt(0.3 * 0.7 / n)
    assert np.all(scan.ranges[~scan.hit] == li.max_range)
    assert len(scan.points_body) == scan.hit.sum() == len(scan.point_spacing)


def test_scan_blackout_gives_no_returns(room):
    li = Lidar3D(noise=0.0)
    rng = np.random.default_rng(1)
    scans = [li.scan(room, POSE, rng, {"scan_blackout": 0.5}) for _ in range(100)]
    empty = [s for s in scans if not s.hit.any()]
    assert all(s.hit.all() for s in scans if s.hit.any())  # all or nothing
    assert all(np.all(s.ranges == li.max_range) and len(s.points_body) == 0 for s in empty)
    assert 50 - 5 * 5 <= len(empty) <= 50 + 5 * 5  # binomial(100, 0.5): sd 5


def test_range_bias_shifts_ranges(room):
    li = Lidar3D(noise=0.0, max_range=2.5)  # some beams of the room return near the range
    clean = li.scan(room, POSE)
    biased = li.scan(room, POSE, np.random.default_rng(0), Faults(range_bias=0.05))
    inside = clean.hit & (clean.ranges + 0.05 < 2.5)
    np.testing.assert_allclose(biased.ranges[inside], clean.ranges[inside] + 0.05, atol=1e-12)
    pushed = clean.hit & (clean.ranges + 0.05 >= 2.5)
    assert pushed.any() and not biased.hit[pushed].any()  # pushed past the range: no return
    noisy = li.scan(room, POSE, np.random.default_rng(0), Faults(range_noise=0.03))
    resid = (noisy.ranges - clean.ranges)[inside & noisy.hit]
    assert abs(resid.std() - 0.03) < 5 * 0.03 / math.sqrt(2 * resid.size)


def test_spurious_returns_are_poisson_ghosts():
    empty = WorldMap3D([[-50, -50, -50], [50, 50, 50]])
    li = Lidar3D(noise=0.0, max_range=5.0)
    rng = np.random.default_rng(2)
    counts, ranges = [], []
    for _ in range(200):
        s = li.scan(empty, Pose3D(), rng, Faults(spurious_returns=20.0), min_range=0.4)
        counts.append(int(s.hit.sum()))
        ranges.append(s.ranges[s.hit])
    ranges = np.concatenate(ranges)
    # Poisson(20) ghosts per scan (a few land on one beam twice): mean of 200 draws, sd 0.32
    assert abs(np.mean(counts) - 20.0) < 5 * math.sqrt(20.0 / 200) + 0.2
    assert ranges.min() >= 0.4 and ranges.max() <= 5.0
    assert abs(ranges.mean() - 2.7) < 0.1  # uniform on [0.4, 5]: mean 2.7, sd 1.33 / sqrt(~4000)


def test_ghost_floor_defaults_to_the_robot_and_faults_need_a_generator(world):
    scene = BulletScene3D()
    try:
        scene.build(world, Box((0.5, 0.5, 0.15)))
        li = Lidar3D(noise=0.0, mount=(0.1, 0.0, 0.0))
        pose = _free_poses(np.random.default_rng(6), world, 1, room=0.5)[0]
        clean = li.scan(scene, pose)
        rng = np.random.default_rng(3)
        floor = scene.robot.radius + 0.1
        for _ in range(30):
            s = li.scan(scene, pose, rng, Faults(spurious_returns=30.0))
            ghosts = s.ranges < clean.ranges - 1e-12
            assert np.all(s.ranges[ghosts] >= floor - 1e-12)
        with pytest.raises(InputError):
            li.scan(scene, pose, None, Faults(beam_dropout=0.1))
    finally:
        scene.close()


def test_default_forest_scan_sees_the_forest():
    world = forest3d_world(np.random.default_rng(0))
    li = Lidar3D()
    scan = li.scan(world, Pose3D([20.0, 4.0, 2.0]), np.random.default_rng(0))
    assert scan.ranges.shape == (5760,) and 0.5 < scan.hit.mean() <= 1.0
    assert set(scan.timing) == {"cast_s", "total_s"} and scan.timing["total_s"] >= scan.timing["cast_s"] > 0
