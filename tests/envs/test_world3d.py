"""The 3D forest generator (envs/forest3d_world.py) against geometry computed here.

Truths: the gate row, its gaps and the slot from the cylinder rows; every spacing rule by brute
force over all pairs of primitives (exact distances between vertical cylinders and spheres,
written out below, independent of the generator's helpers); passability of the slot by
:meth:`WorldMap3D.box_clearance` (exact for axis-aligned boxes).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs.forest3d_world import (
    cylinder_cylinder_distance,
    forest3d_world,
    generate_forest3d,
    point_cylinder_distance,
)
from envs.world_map3d import WorldMap3D
from sos_safety import ConfigError

L, W, H = 36.0, 8.0, 4.0
GATE_X = 0.55 * L
THICKNESS = 0.15  # the default body: 0.5 x 0.5 x 0.15 m
EPS = 1e-9  # rounding slack of the distance formulas below


@pytest.fixture(scope="module")
def forests():
    return [generate_forest3d(np.random.default_rng(seed)) for seed in range(6)]


# ----------------------------------------------------------------------------------------------
# independent exact distances
# ----------------------------------------------------------------------------------------------
def _dist_point_cylinder(q, c):
    """Point to solid vertical cylinder (x, y, r, z0, z1): the nearest point is the point clamped
    to the z range and pulled into the disk."""
    x, y, r, z0, z1 = c
    dx, dy = q[0] - x, q[1] - y
    rho = math.hypot(dx, dy)
    zc = min(max(q[2], z0), z1)
    if rho <= r and z0 <= q[2] <= z1:
        return -min(r - rho, q[2] - z0, z1 - q[2])
    if rho <= r:
        return abs(q[2] - zc)
    px, py = x + dx * r / rho, y + dy * r / rho
    return math.dist(q, (px, py, zc))


def _dist_cyl_cyl(a, b):
    """Vertical cylinders: (disk + disk) x (interval - interval) in the Minkowski difference."""
    gap_xy = math.hypot(a[0] - b[0], a[1] - b[1]) - a[2] - b[2]
    gap_z = max(a[3] - b[4], b[3] - a[4])
    if gap_xy > 0 and gap_z > 0:
        return math.hypot(gap_xy, gap_z)
    if gap_xy > 0 or gap_z > 0:
        return max(gap_xy, gap_z)
    return max(gap_xy, gap_z)  # both overlap: <= 0


def test_distance_helpers_match_independent_forms():
    rng = np.random.default_rng(0)
    cyl = np.column_stack(
        [rng.uniform(-1, 1, 40), rng.uniform(-1, 1, 40), rng.uniform(0.05, 0.5, 40), rng.uniform(-1, 0, 40)]
    )
    cyl = np.column_stack([cyl, cyl[:, 3] + rng.uniform(0.1, 2, 40)])
    pts = rng.uniform(-2, 2, (60, 3))
    got = point_cylinder_distance(pts, cyl)
    want = np.array([[_dist_point_cylinder(q, c) for c in cyl] for q in pts])
    np.testing.assert_allclose(got, want, atol=1e-12)
    for a in cyl[:10]:
        got = cylinder_cylinder_distance(a, cyl)
        want = np.array([_dist_cyl_cyl(a, b) for b in cyl])
        clear = want > 0
        np.testing.assert_allclose(got[clear], want[clear], atol=1e-12)
        assert np.all(got[~clear] <= 1e-12)


# ----------------------------------------------------------------------------------------------
# the generator
# ----------------------------------------------------------------------------------------------
def _gate_rows(world: WorldMap3D, gate_x: float = GATE_X) -> np.ndarray:
    c = world.cylinders
    rows = c[(np.abs(c[:, 0] - gate_x) < 1e-12) & (c[:, 3] == 0.0) & (c[:, 4] == world.bounds[1, 2])]
    return rows[np.argsort(rows[:, 1])]


def _gaps(rows: np.ndarray, width: float) -> np.ndarray:
    """Free gaps across the gate: wall to first trunk, between neighbours, last trunk to wall."""
    edges_lo = rows[:, 1] - rows[:, 2]
    edges_hi = rows[:, 1] + rows[:, 2]
    return np.concatenate([[edges_lo[0]], edges_lo[1:] - edges_hi[:-1], [width - edges_hi[-1]]])


def test_same_seed_same_world_and_seeds_differ():
    a = forest3d_world(np.random.default_rng(7))
    b = forest3d_world(np.random.default_rng(7))
    c = forest3d_world(np.random.default_rng(8))
    np.testing.assert_array_equal(a.cylinders, b.cylinders)
    np.testing.assert_array_equal(a.spheres, b.spheres)
    np.testing.assert_array_equal(a.bounds, [[0, 0, 0], [L, W, H]])
    assert a.cylinders.shape != c.cylinders.shape or not np.array_equal(a.cylinders, c.cylinders)


def test_forest_world_is_the_generated_map():
    f = generate_forest3d(np.random.default_rng(3))
    m = forest3d_world(np.random.default_rng(3))
    np.testing.assert_array_equal(f.map.cylinders, m.cylinders)
    np.testing.assert_array_equal(f.map.spheres, m.spheres)


def test_obstacles_inside_bounds_with_the_boundary_rules(forests):
    gap = 0.3
    for f in forests:
        c, s = f.map.cylinders, f.map.spheres
        assert len(c) > 40 and len(s) > 50  # a forest, with branches
        # cylinders: inside the walls, standing on the ground, top at the ceiling or min_gap below
        assert np.all(c[:, 0] - c[:, 2] >= -EPS) and np.all(c[:, 0] + c[:, 2] <= L + EPS)
        assert np.all(c[:, 1] - c[:, 2] >= -EPS) and np.all(c[:, 1] + c[:, 2] <= W + EPS)
        assert np.all(c[:, 3] == 0.0)
        assert np.all((c[:, 4] == H) | (c[:, 4] <= H - gap + EPS))
        assert np.all(c[:, 4] >= 0.6 * H - EPS)
        trees = c[np.abs(c[:, 0] - GATE_X) > 1e-12]
        assert np.all(np.minimum.reduce([trees[:, 0], L - trees[:, 0], trees[:, 1], W - trees[:, 1]]) - trees[:, 2]
                      >= gap - EPS)  # fmt: skip
        assert np.any(trees[:, 4] == H) and np.any(trees[:, 4] < H)  # some reach the ceiling, not all
        # spheres: min_gap from all six faces
        room = np.minimum(s[:, :3], np.array([L, W, H]) - s[:, :3]).min(axis=1) - s[:, 3]
        assert np.all(room >= gap - EPS)


def test_density_rises_along_x(forests):
    counts = np.zeros(3, dtype=int)
    for f in forests:
        c = f.map.cylinders
        trees = c[np.abs(c[:, 0] - GATE_X) > 1e-12]
        counts += np.histogram(trees[:, 0], bins=3, range=(0.0, L))[0]
    # the ramp 0.08 -> 0.35 trunks/m^2 puts 0.125 : 0.215 : 0.305 of the density in the thirds
    assert counts[0] < counts[1] < counts[2], counts
    assert counts[2] > 1.5 * counts[0], counts


def test_keep_clear_around_start_and_goal(forests):
    for f in forests:
        for pt in (f.start, f.goal):
            assert f.map.point_clearance(pt[None])[0] >= 1.0 - EPS
            # obstacles only (the default start is exactly 1 m from the x = 0 wall)
            far = WorldMap3D([[-100, -100, -100], [100, 100, 100]], f.map.cylinders, f.map.spheres)
            assert far.point_clearance(pt[None])[0] >= 1.0 - EPS
    big = generate_forest3d(np.random.default_rng(0), keep_clear=2.5, start=(3.0, 4.0, 2.0), goal=(33.0, 4.0, 2.0))
    far = WorldMap3D([[-100, -100, -100], [100, 100, 100]], big.map.cylinders, big.map.spheres)
    assert far.point_clearance(np.array([[3.0, 4.0, 2.0], [33.0, 4.0, 2.0]])).min() >= 2.5 - EPS


def _sphere_chains(s: np.ndarray) -> np.ndarray:
    """Connected components of the spheres' overlap graph (a branch chain or a canopy blob)."""
    d = np.linalg.norm(s[:, None, :3] - s[None, :, :3], axis=2) - s[:, None, 3] - s[None, :, 3]
    label = np.arange(len(s))
    adj = d <= EPS
    changed = True
    while changed:  # propagate the smallest label through overlaps
        new = np.where(adj, label[None, :], len(s)).min(axis=1)
        changed = bool(np.any(new != label))
        label = new
    return label


def test_min_gap_between_everything_but_deliberate_contacts(forests):
    gap = 0.3
    for f in forests[:3]:
        c, s = f.map.cylinders, f.map.spheres
        gate = np.abs(c[:, 0] - GATE_X) < 1e-12
        # cylinder pairs: >= min_gap unless both are gate trunks
        for i in range(len(c)):
            for j in range(i + 1, len(c)):
                if gate[i] and gate[j]:
                    continue
                assert _dist_cyl_cyl(c[i], c[j]) >= gap - EPS, (c[i], c[j])
        chain = _sphere_chains(s)
        # each chain overlaps at most one cylinder (its own trunk), which is a tree, not the gate
        sc = np.array([[_dist_point_cylinder(q[:3], cy) - q[3] for cy in c] for q in s])
        for k in np.unique(chain):
            members = chain == k
            touched = np.where((sc[members] <= EPS).any(axis=0))[0]
            assert len(touched) == 1 and not gate[touched[0]], touched
            others = np.ones(len(c), bool)
            others[touched] = False
            assert np.all(sc[members][:, others] >= gap - EPS)
        # spheres of different chains (two branches, a branch and a canopy, two trees)
        dss = np.linalg.norm(s[:, None, :3] - s[None, :, :3], axis=2) - s[:, None, 3] - s[None, :, 3]
        different = chain[:, None] != chain[None, :]
        assert np.all(dss[different] >= gap - EPS)


def test_branches_and_canopies_follow_their_ranges(forests):
    for f in forests[:3]:
        s, c = f.map.spheres, f.map.cylinders
        chain = _sphere_chains(s)
        canopies = branches = 0
        for k in np.unique(chain):
            m = s[chain == k]
            if len(m) == 1:  # a canopy blob, centred on its trunk's top
                canopies += 1
                assert 0.35 - EPS <= m[0, 3] <= 0.7 + EPS
                tops = c[(np.hypot(c[:, 0] - m[0, 0], c[:, 1] - m[0, 1]) < 1e-12) & (np.abs(c[:, 4] - m[0, 2]) < 1e-12)]
                assert len(tops) == 1
                continue
            branches += 1
            assert np.all(np.abs(m[:, 3] - m[0, 3]) == 0) and 0.05 <= m[0, 3] <= 0.09
            axis = m[-1, :3] - m[0, :3]
            assert 0.3 - EPS <= np.linalg.norm(axis) <= 1.2 + EPS
            pitch = math.asin(abs(axis[2]) / np.linalg.norm(axis))
            assert pitch <= math.radians(20) + 1e-9
            steps = np.linalg.norm(np.diff(m[:, :3], axis=0), axis=1)
            assert np.all(steps <= m[0, 3] + EPS)  # neighbours overlap by at least a radius
        assert branches > 10 and canopies >= 0


def test_gate_has_one_slot_and_only_the_rolled_body_passes(forests):
    for f in forests:
        rows = _gate_rows(f.map)
        assert len(rows) >= 10
        gaps = _gaps(rows, W)
        wide = gaps >= 0.3 - 1e-12
        assert wide.sum() == 1, gaps
        assert np.all(gaps[~wide] < THICKNESS), gaps
        assert gaps[wide][0] < 0.5  # narrower than the level body's width
        k = int(np.argmax(wide))
        slot_y = 0.5 * (rows[k - 1, 1] + rows[k - 1, 2] + rows[k, 1] - rows[k, 2])
        assert abs(slot_y - f.gate.y) < 1e-9
        zs = np.linspace(0.33, H - 0.33, 25)  # the rolled body is 0.5 m tall
        rolled = np.array([0.25, 0.075, 0.25])
        level = np.array([0.25, 0.25, 0.075])
        in_slot = np.column_stack([np.full(25, GATE_X), np.full(25, slot_y), zs])
        assert np.all(f.map.box_clearance(in_slot, rolled) > 0.07)  # 0.075 each side of the slot
        # closed everywhere else: shown with the gate row alone (more obstacles only lower a clearance)
        gate_only = WorldMap3D(f.map.bounds, rows)
        ys, zz = np.meshgrid(np.linspace(0.0, W, 1601), np.linspace(0.08, H - 0.08, 30))
        line = np.column_stack([np.full(ys.size, GATE_X), ys.ravel(), zz.ravel()])
        assert np.all(gate_only.box_clearance(line, level) <= 0.0)
        off_slot = np.abs(line[:, 1] - slot_y) > 0.075 + 1e-9
        assert np.all(gate_only.box_clearance(line[off_slot], rolled) <= 0.0)


def test_gate_corridor_is_free_of_other_trees(forests):
    for f in forests:
        x0, x1, y0, y1 = f.gate.corridor
        assert x1 - x0 >= 2.0 and y1 - y0 >= 0.5
        c, s = f.map.cylinders, f.map.spheres
        trees = c[np.abs(c[:, 0] - GATE_X) > 1e-12]
        gx = np.maximum(np.maximum(x0 - trees[:, 0], trees[:, 0] - x1), 0)
        gy = np.maximum(np.maximum(y0 - trees[:, 1], trees[:, 1] - y1), 0)
        assert np.all(np.hypot(gx, gy) - trees[:, 2] >= 0.3 - EPS)
        gx = np.maximum(np.maximum(x0 - s[:, 0], s[:, 0] - x1), 0)
        gy = np.maximum(np.maximum(y0 - s[:, 1], s[:, 1] - y1), 0)
        assert np.all(np.hypot(gx, gy) - s[:, 3] >= 0.3 - EPS)
        # a rolled body has room to roll anywhere in the corridor's middle at mid height
        centres = np.column_stack([np.linspace(x0 + 0.3, GATE_X - 0.4, 10), np.full(10, f.gate.y), np.full(10, H / 2)])
        assert np.all(f.map.box_clearance(centres, np.array([0.25, 0.27, 0.27])) > 0)


def test_gate_options():
    f = generate_forest3d(np.random.default_rng(1), gate_x=10.0, gate_width=0.35, slot_y=2.0, gate_gap=0.05)
    rows = _gate_rows(f.map, 10.0)
    gaps = _gaps(rows, W)
    assert np.sum(gaps >= 0.35 - 1e-12) == 1 and np.all(gaps[gaps < 0.35 - 1e-12] <= 0.05 + 1e-12)
    assert f.gate.y == 2.0
    none = generate_forest3d(np.random.default_rng(1), gate_width=None)
    assert none.gate is None and none.facts["gate_trunks"] == 0
    assert len(_gate_rows(none.map)) == 0


@pytest.mark.parametrize(
    "options",
    [
        {"width": -1.0},
        {"length": 3.0},
        {"height": float("nan")},
        {"density": (0.3, 0.1, 0.2)},
        {"density": (-0.1, 0.2)},
        {"trunk_radius": (0.2, 0.1)},
        {"trunk_radius": (0.0, 0.1)},
        {"trunk_top": (0.5, 1.2)},
        {"branches_per_trunk": (0, 2.5)},
        {"branches_per_trunk": (3, 1)},
        {"branch_sphere_radius": "big"},
        {"canopy_fraction": 1.5},
        {"min_gap": 0.0},
        {"min_gap": True},
        {"gate_width": 0.0},
        {"gate_width": 0.3, "gate_gap": 0.3},
        {"gate_x": 1.5},
        {"gate_x": 40.0},
        {"slot_y": 0.2},
        {"gate_wall_margin": 3.9},
        {"start": (0.0, 4.0, 2.0)},
        {"goal": (1.0, 2.0)},
        {"keep_clear": -1.0},
        {"max_draws": 0},
        {"width": 2.0, "trunk_radius": (0.5, 0.8)},
    ],
)
def test_bad_options_raise_config_error(options):
    with pytest.raises(ConfigError):
        forest3d_world(np.random.default_rng(0), **options)


def test_unknown_option_is_a_type_error():
    with pytest.raises(TypeError):
        forest3d_world(np.random.default_rng(0), tree_count=3)
