"""The 3D global planner and its local reference, checked against independent truth.

* Boxes of the body: closed forms for a box and an ellipsoid, and tightness on random rotations.
* Routes are checked by an independent fine sampling of the exact box clearance (the test's own
  half extents, 5 mm apart), and every in-place turn by sampling the rotating body's surface.
* The search is compared with a brute-force graph built here from ``box_clearance`` of every
  cell and of the box spanning every 26-neighbour move (scipy's Dijkstra): reachability and
  optimal cost agree exactly for one orientation; with two, a more conservative turn rule
  reaching the goal implies the planner does too, at no higher cost.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from envs.global_planner import NoRouteError
from envs.planner3d import (
    LEVEL,
    ROLLED,
    LocalReference3D,
    NoRoute3DError,
    Route3D,
    RouteMap3D,
    body_box,
    default_modes,
    path_clearance,
    plan_route3d,
    roll_rotation,
    rotation_angle,
)
from envs.world_map3d import WorldMap3D
from sos_safety import Box, Ellipsoid, InputError, Polygon, Polyhedron

SIZE = (0.5, 0.5, 0.15)
BODY = Box(SIZE)
#: Level and rolled half extents, straight from the box's size (not from the planner).
HALVES = np.array([[0.25, 0.25, 0.075], [0.25, 0.075, 0.25]])
C = 0.05
SMALL = Box((0.3, 0.3, 0.1))
SMALL_HALVES = np.array([[0.15, 0.15, 0.05], [0.15, 0.05, 0.15]])


# --------------------------------------------------------------------------------------------
# Worlds and independent checks
# --------------------------------------------------------------------------------------------
def gate_world(slot: float, slot_y: float = 2.0, gate_x: float = 4.0, r: float = 0.1, gap: float = 0.2):
    """An 8 x 4 x 3 m box with a row of full-height trunks across y at ``gate_x``: gaps of ``gap``
    (too narrow for the body either way) except one slot of ``slot`` centred at ``slot_y``."""
    L, W, H = 8.0, 4.0, 3.0
    cyl = []
    y = slot_y + slot / 2 + r
    while y - r < W:
        cyl.append((gate_x, y, r, 0.0, H))
        y += 2 * r + gap
    y = slot_y - slot / 2 - r
    while y + r > 0:
        cyl.append((gate_x, y, r, 0.0, H))
        y -= 2 * r + gap
    return WorldMap3D(np.array([[0.0, 0.0, 0.0], [L, W, H]]), cylinders=np.array(cyl))


def forest_world(seed: int, n_trunks: int = 150, n_spheres: int = 100, slot: float = 0.3):
    """36 x 8 x 4 m: random trunks (radius 0.08-0.16) and spheres, and a gate at x = 18."""
    rng = np.random.default_rng(seed)
    L, W, H = 36.0, 8.0, 4.0
    cyl, sph = [], []
    while len(cyl) < n_trunks:
        x, y = rng.uniform(3, 33), rng.uniform(0.3, 7.7)
        if abs(x - 18) > 1.0:
            cyl.append((x, y, rng.uniform(0.08, 0.16), 0.0, H))
    while len(sph) < n_spheres:
        x, y = rng.uniform(3, 33), rng.uniform(0, 8)
        if abs(x - 18) > 1.0:
            sph.append((x, y, rng.uniform(1.0, 4.0), rng.uniform(0.1, 0.4)))
    ys, r = rng.uniform(2, 6), 0.12
    y = ys + slot / 2 + r
    while y - r < W:
        cyl.append((18.0, y, r, 0.0, H))
        y += 2 * r + 0.2
    y = ys - slot / 2 - r
    while y + r > 0:
        cyl.append((18.0, y, r, 0.0, H))
        y -= 2 * r + 0.2
    world = WorldMap3D(np.array([[0.0, 0.0, 0.0], [L, W, H]]), cylinders=np.array(cyl), spheres=np.array(sph))
    return world, ys


def sampled_clearance(world, route, halves, step=0.005):
    """Box clearance every ``step`` along every segment, in the segment's mode (computed here)."""
    out = []
    for i in range(len(route.points) - 1):
        a, b = route.points[i], route.points[i + 1]
        n = max(1, math.ceil(np.linalg.norm(b - a) / step))
        P = a + np.linspace(0, 1, n + 1)[:, None] * (b - a)
        out.append(world.box_clearance(P, halves[route.modes[i]]))
    return np.concatenate(out) if out else world.box_clearance(route.points, halves[route.modes[0]])


def box_surface(size, spacing=0.01):
    """Points on the surface of a box of ``size`` centred at 0, at most ``spacing`` apart."""
    half = np.asarray(size) / 2
    pts = []
    for a in range(3):
        b, c = [k for k in range(3) if k != a]
        u = np.linspace(-half[b], half[b], max(2, math.ceil(2 * half[b] / spacing) + 1))
        v = np.linspace(-half[c], half[c], max(2, math.ceil(2 * half[c] / spacing) + 1))
        U, V = np.meshgrid(u, v, indexing="ij")
        for s in (-1, 1):
            P = np.zeros((U.size, 3))
            P[:, a], P[:, b], P[:, c] = s * half[a], U.ravel(), V.ravel()
            pts.append(P)
    return np.vstack(pts)


def turn_clearance(world, point, size=SIZE, n_angles=91):
    """Least point clearance (capped at 0.2 m) of the box's surface while it rolls from 0 to 90
    deg at ``point``; obstacles whose bounding box is farther than the body's circumradius plus
    0.2 m cannot be nearer and are left out."""
    reach = float(np.linalg.norm(size)) / 2 + 0.2
    cyl, sph = world.cylinders, world.spheres
    lo, hi = np.asarray(point) - reach, np.asarray(point) + reach
    ck = np.all(
        (np.column_stack([cyl[:, 0] + cyl[:, 2], cyl[:, 1] + cyl[:, 2], cyl[:, 4]]) >= lo)
        & (np.column_stack([cyl[:, 0] - cyl[:, 2], cyl[:, 1] - cyl[:, 2], cyl[:, 3]]) <= hi),
        axis=1,
    )
    sk = np.all((sph[:, :3] + sph[:, 3:] >= lo) & (sph[:, :3] - sph[:, 3:] <= hi), axis=1)
    near = WorldMap3D(world.bounds, cylinders=cyl[ck], spheres=sph[sk])
    S = box_surface(size)
    return min(
        [0.2]
        + [
            float(near.point_clearance(S @ roll_rotation(t).T + point).min())
            for t in np.linspace(0, math.pi / 2, n_angles)
        ]
    )


def assert_route_clear(world, route, halves=HALVES, clearance=C, size=SIZE):
    d = sampled_clearance(world, route, halves)
    assert d.min() >= clearance - 1e-9, f"route comes within {d.min():.4f} m of an obstacle"
    for _, p in route.switches:
        # surface samples 1 cm apart, 1 degree apart: within 1 cm of the true surface distance
        assert turn_clearance(world, p, size) >= clearance - 0.01


def crossing(route, x):
    """Route point where it crosses the plane at ``x`` (first crossing) and that segment's mode."""
    P = route.points
    for i in range(len(P) - 1):
        a, b = P[i], P[i + 1]
        if (a[0] - x) * (b[0] - x) <= 0 and a[0] != b[0]:
            t = (x - a[0]) / (b[0] - a[0])
            return a + t * (b - a), int(route.modes[i])
    raise AssertionError(f"the route never crosses x = {x}")


# --------------------------------------------------------------------------------------------
# Boxes of the body
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("shape", [Box(SIZE), Ellipsoid((0.25, 0.25, 0.075))], ids=["box", "ellipsoid"])
def test_body_boxes_level_and_rolled_in_closed_form(shape):
    level, rolled = default_modes()
    for R, half in ((level, HALVES[0]), (rolled, HALVES[1])):
        off, h = body_box(shape, R)
        np.testing.assert_allclose(off, 0.0, atol=1e-12)
        np.testing.assert_allclose(h, half, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-math.pi, math.pi), min_size=3, max_size=3), st.floats(-0.3, 0.3))
def test_body_box_is_the_tight_bounding_box_of_the_rotated_vertices(euler, shift):
    from scipy.spatial.transform import Rotation

    V = Box((0.4, 0.3, 0.1)).vertices + np.array([shift, 0.0, 0.05])  # an off-centre body
    shape = Polyhedron(V)
    R = Rotation.from_euler("xyz", euler).as_matrix()
    off, half = body_box(shape, R)
    W = V @ R.T
    np.testing.assert_allclose(off - half, W.min(axis=0), atol=1e-12)
    np.testing.assert_allclose(off + half, W.max(axis=0), atol=1e-12)


# --------------------------------------------------------------------------------------------
# Configuration space against brute force
# --------------------------------------------------------------------------------------------
def small_world(seed):
    rng = np.random.default_rng(seed)
    cyl = [(rng.uniform(0, 3), rng.uniform(0, 2), rng.uniform(0.05, 0.3), rng.uniform(0, 0.5), rng.uniform(0.6, 1.4))]
    cyl += [(rng.uniform(0, 3), rng.uniform(0, 2), rng.uniform(0.05, 0.3), 0.0, 1.2) for _ in range(3)]
    sph = [(rng.uniform(0, 3), rng.uniform(0, 2), rng.uniform(0, 1.2), rng.uniform(0.1, 0.4)) for _ in range(4)]
    return WorldMap3D(np.array([[0.0, 0.0, 0.0], [3.0, 2.0, 1.2]]), cylinders=np.array(cyl), spheres=np.array(sph))


def grid_centres(world, res):
    n = [max(1, math.ceil(s / h - 1e-9)) for s, h in zip(world.size, res, strict=True)]
    axes = [world.bounds[0, a] + (np.arange(n[a]) + 0.5) * res[a] for a in range(3)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    return np.stack([X, Y, Z], axis=-1), tuple(n)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_free_cells_and_axis_edges_equal_box_clearance_of_every_cell(seed):
    world = small_world(seed)
    res = np.array([0.1, 0.1, 0.2])
    rm = RouteMap3D(world, BODY, resolution=res, clearance=C)
    P, n = grid_centres(world, res)
    for m in (LEVEL, ROLLED):
        truth = world.box_clearance(P.reshape(-1, 3), HALVES[m]).reshape(n) >= C
        np.testing.assert_array_equal(rm.free[m], truth)
        for a in range(3):
            grow = np.zeros(3)
            grow[a] = res[a] / 2
            e = world.box_clearance(P.reshape(-1, 3) + grow, HALVES[m] + grow).reshape(n) >= C
            idx = [slice(None)] * 3
            idx[a] = -1
            e[tuple(idx)] = False
            np.testing.assert_array_equal(rm.edges[a, m], e)
    assert 0.05 < rm.free.mean() < 0.95  # the worlds are neither empty nor solid


def floating_disk_world():
    """Thin disks (z in [0.37, 0.43]) between the level boxes of layers z = 0.3 and 0.5 (which
    cover [0.25, 0.35] and [0.45, 0.55]): only moves between the layers meet them."""
    cyl = np.array([(1.0, 1.0, 0.3, 0.37, 0.43), (2.2, 0.6, 0.15, 0.37, 0.43), (2.0, 1.5, 0.2, 0.77, 0.83)])
    return WorldMap3D(np.array([[0.0, 0.0, 0.0], [3.0, 2.0, 1.2]]), cylinders=cyl)


# Clearances off the 5 cm lattice of the boundary distances (no rounding ties there).
@pytest.mark.parametrize(("seed", "clearance"), [(0, 0.0131), (1, 0.0131), (2, 0.0437), (None, 0.0131)])
def test_every_move_is_free_exactly_when_the_box_spanning_both_ends_is(seed, clearance):
    """All 26 moves from every cell: the planner's edge unions against the box spanning both
    placements (thin along z in the level mode, so z is the main axis of its z diagonals)."""
    world = small_world(seed) if seed is not None else floating_disk_world()
    res = np.array([0.1, 0.1, 0.2])
    rm = RouteMap3D(world, SMALL, resolution=res, clearance=clearance)
    P, n = grid_centres(world, res)
    for m in (LEVEL, ROLLED):
        for d in np.array(list(np.ndindex(3, 3, 3))) - 1:
            if not d.any():
                continue
            truth = np.zeros(n, dtype=bool)
            src = tuple(slice(max(0, -d[a]), n[a] - max(0, d[a])) for a in range(3))
            dst = tuple(slice(max(0, d[a]), n[a] - max(0, -d[a])) for a in range(3))
            mid = ((P[src] + P[dst]) / 2).reshape(-1, 3)
            ok = world.box_clearance(mid, SMALL_HALVES[m] + np.abs(d) * res / 2) >= clearance
            truth[src] = ok.reshape(P[src].shape[:3])
            np.testing.assert_array_equal(rm.move_free(m, d), truth, err_msg=f"mode {m} move {d}")
    if seed is None:  # the disks block climbing through them and nothing else
        up = rm.move_free(LEVEL, (0, 0, 1))
        assert not up[10, 10, 1] and rm.free[LEVEL][10, 10, 1] and rm.free[LEVEL][10, 10, 2]


def test_turns_are_allowed_only_where_the_rotating_body_is_clear():
    """A sphere on the diagonal of the roll (missing both the level and the rolled box) blocks
    the turn there; the sampled sweep clears every cell where the planner allows a turn."""
    p = np.array([2.05, 1.05, 1.05])  # a cell centre at 0.1 m
    # Direction 45 deg in the yz plane; the body's corner passes at hypot(0.25, 0.075) = 0.261.
    u = np.array([0.0, 1.0, 1.0]) / math.sqrt(2)
    sph = np.array([[*(p + u * (0.261 - 0.02 + 0.06)), 0.06]])  # reaches 2 cm inside the swept radius
    world = WorldMap3D(np.array([[0.0, 0.0, 0.0], [4.0, 2.0, 2.0]]), spheres=sph)
    assert world.box_clearance(p[None], HALVES[0])[0] > C and world.box_clearance(p[None], HALVES[1])[0] > C
    assert turn_clearance(world, p) < 0.0  # the turning body hits it
    rm = RouteMap3D(world, BODY, resolution=0.1, clearance=C)
    cell = rm.cell_of(p)
    np.testing.assert_allclose(rm.centre(cell), p, atol=1e-9)
    assert rm.free[0][cell] and rm.free[1][cell] and not rm.switch_free[0][cell]
    # Soundness on every allowed turn near the sphere
    near = np.argwhere(rm.switch_free[0])
    centres = rm.centre(near)
    close = centres[np.linalg.norm(centres - sph[0, :3], axis=1) < 0.6]
    assert len(close) > 10
    for q in close[:: max(1, len(close) // 25)]:
        assert turn_clearance(world, q, n_angles=46) >= C - 0.01


# --------------------------------------------------------------------------------------------
# Routes
# --------------------------------------------------------------------------------------------
def test_open_world_route_is_straight_and_level():
    world = WorldMap3D(np.array([[0.0, 0.0, 0.0], [8.0, 4.0, 3.0]]))
    start, goal = np.array([1.0, 1.0, 1.0]), np.array([7.0, 3.2, 2.3])
    route = plan_route3d(world, BODY, start, goal)
    straight = float(np.linalg.norm(goal - start))
    assert straight <= route.length <= 1.01 * straight
    np.testing.assert_array_equal(route.points[0], start)
    np.testing.assert_array_equal(route.points[-1], goal)
    assert np.all(route.modes == LEVEL) and route.switches == []
    assert_route_clear(world, route)


@pytest.mark.parametrize("slot_y", [2.0, 2.013, 2.025, 2.04])
def test_a_narrow_slot_is_passed_rolled_and_only_there(slot_y):
    """0.3 m slot: wider than the thickness plus margins (0.15 + 0.1), narrower than the width
    (0.5): the body rolls, at any offset of the slot against the 5 cm grid."""
    world = gate_world(0.3, slot_y=slot_y)
    route = plan_route3d(world, BODY, (1.0, 1.0, 1.5), (7.0, 3.0, 1.2))
    p, mode = crossing(route, 4.0)
    assert mode == ROLLED and abs(p[1] - slot_y) < 0.15 - 0.075 - C + 1e-9
    assert len(route.switches) == 2
    s_in, s_out = route.switch_arclengths
    # Rolled only around the gate: the switches are within a body length and a cell of it.
    for _, q in route.switches:
        assert abs(q[0] - 4.0) <= 0.25 + 0.1 + 0.1 + 0.2 + 1e-9
    assert s_out - s_in < 1.5
    far = np.abs(route.points[:, 0] - 4.0) > 0.7
    assert np.all(route.modes[far] == LEVEL)
    assert route.modes[0] == LEVEL and route.modes[-1] == LEVEL
    assert_route_clear(world, route)
    # the library's own sampling agrees
    _, d = path_clearance(world, route, HALVES)
    assert d.min() >= C - 1e-9


def test_an_ellipsoid_body_rolls_through_the_slot_too():
    world = gate_world(0.3, slot_y=2.02)
    route = plan_route3d(world, Ellipsoid((0.25, 0.25, 0.075)), (1.0, 2.0, 1.5), (7.0, 2.0, 1.5))
    assert crossing(route, 4.0)[1] == ROLLED
    assert_route_clear(world, route)


def test_a_slot_narrower_than_the_thickness_plus_margins_has_no_route():
    world = gate_world(0.12)
    with pytest.raises(NoRoute3DError) as info:
        plan_route3d(world, BODY, (1.0, 1.0, 1.5), (7.0, 3.0, 1.5))
    err = info.value
    assert isinstance(err, NoRouteError) and err.reason == "blocked"
    assert err.closest is not None and err.closest[0] < 4.0  # stopped in front of the gate
    assert "0.25 m rolled" in str(err) and "0.60 m level" in str(err)


def test_a_wide_slot_needs_no_roll():
    world = gate_world(0.7, slot_y=2.0)
    route = plan_route3d(world, BODY, (1.0, 1.0, 1.5), (7.0, 3.0, 1.5))
    p, mode = crossing(route, 4.0)
    assert mode == LEVEL and abs(p[1] - 2.0) < 0.35 - 0.25 - C + 1e-9
    assert np.all(route.modes == LEVEL)
    assert_route_clear(world, route)


def sphere_curtain(z_lo: float, z_hi: float, x: float = 3.0, r: float = 0.25, spacing: float = 0.2):
    """Overlapping spheres filling the plane ``x`` over the whole width between ``z_lo`` and
    ``z_hi`` (the union's holes are covered: the cell centre is 0.14 < r from the centres)."""
    ys = np.arange(0.0, 3.0 + 1e-9, spacing)
    zs = np.arange(z_lo + r, z_hi - r + 1e-9, spacing)
    Y, Z = np.meshgrid(ys, zs, indexing="ij")
    return np.column_stack([np.full(Y.size, x), Y.ravel(), Z.ravel(), np.full(Y.size, r)])


@pytest.mark.parametrize("under", [True, False], ids=["under", "over"])
def test_a_curtain_of_spheres_is_passed_under_or_over(under):
    sph = sphere_curtain(1.0, 3.0) if under else sphere_curtain(0.0, 2.0)
    world = WorldMap3D(np.array([[0.0, 0.0, 0.0], [6.0, 3.0, 3.0]]), spheres=sph)
    route = plan_route3d(world, BODY, (1.0, 1.5, 1.5), (5.0, 1.5, 1.5))
    p, mode = crossing(route, 3.0)
    assert mode == LEVEL
    # The body's 0.5 m spans a sphere centre (0.2 m apart), so it passes beyond the curtain's extent.
    if under:
        assert p[2] <= (sph[:, 2] - sph[:, 3]).min() - 0.075 - C + 1e-9
    else:
        assert p[2] >= (sph[:, 2] + sph[:, 3]).max() + 0.075 + C - 1e-9
    assert_route_clear(world, route)
    assert np.all(route.modes == LEVEL)


# --------------------------------------------------------------------------------------------
# Random worlds against brute force
# --------------------------------------------------------------------------------------------
RES = np.array([0.1, 0.1, 0.2])
DIRS = np.array([d for d in np.ndindex(3, 3, 3) if d > (1, 1, 1)]) - 1  # 13 of the 26, one per pair


def brute_graph(world, halves, mode_costs, turn_half=None, switch_cost=0.5):
    """Independent search graph: node free when its box keeps C; a 26-neighbour move when the box
    spanning both placements keeps C; a turn (two modes) where the box ``turn_half`` keeps C."""
    P, n = grid_centres(world, RES)
    N = math.prod(n)
    idx = np.arange(N).reshape(n)
    rows, cols, w = [], [], []
    for m, half in enumerate(halves):
        for d in DIRS:
            lo = [slice(max(0, -d[a]), n[a] - max(0, d[a])) for a in range(3)]
            hi = [slice(max(0, d[a]), n[a] - max(0, -d[a])) for a in range(3)]
            A, B = idx[tuple(lo)].ravel(), idx[tuple(hi)].ravel()
            mid = (P.reshape(-1, 3)[A] + P.reshape(-1, 3)[B]) / 2
            ok = world.box_clearance(mid, half + np.abs(d) * RES / 2) >= C
            rows += [m * N + A[ok], m * N + B[ok]]
            cols += [m * N + B[ok], m * N + A[ok]]
            w += [np.full(2 * ok.sum(), np.linalg.norm(d * RES) * mode_costs[m])]
    if turn_half is not None:
        flat = P.reshape(-1, 3)
        ok = (world.box_clearance(flat, halves[0]) >= C) & (world.box_clearance(flat, halves[1]) >= C)
        ok &= world.box_clearance(flat, turn_half) >= C
        k = np.nonzero(ok)[0]
        rows += [k, N + k]
        cols += [N + k, k]
        w += [np.full(2 * len(k), switch_cost)]
    G = coo_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))), shape=(len(halves) * N,) * 2)
    return G.tocsr(), idx, P


wall_worlds = st.builds(
    lambda gap, gy, extra_c, extra_s: (gap, gy, extra_c, extra_s),
    st.floats(0.05, 0.9),
    st.floats(0.4, 1.6),
    st.lists(st.tuples(st.floats(0.3, 2.7), st.floats(0, 2), st.floats(0.05, 0.25)), max_size=3),
    st.lists(st.tuples(st.floats(0.3, 2.7), st.floats(0, 2), st.floats(0, 1.2), st.floats(0.1, 0.35)), max_size=3),
)


def make_wall_world(params):
    """3 x 2 x 1.2 m: a wall of full-height trunks across y at x = 1.5 with one gap of ``gap``
    at ``gy`` (others 0.05 m), plus random trunks and spheres."""
    gap, gy, extra_c, extra_s = params
    r = 0.1
    cyl = []
    y = gy + gap / 2 + r
    while y - r < 2.0:
        cyl.append((1.5, y, r, 0.0, 1.2))
        y += 2 * r + 0.05
    y = gy - gap / 2 - r
    while y + r > 0:
        cyl.append((1.5, y, r, 0.0, 1.2))
        y -= 2 * r + 0.05
    cyl += [(x, yy, rr, 0.0, 1.2) for x, yy, rr in extra_c]
    sph = np.array(extra_s).reshape(-1, 4)
    return WorldMap3D(np.array([[0.0, 0.0, 0.0], [3.0, 2.0, 1.2]]), cylinders=np.array(cyl), spheres=sph)


START_CELL, GOAL_CELL = (3, 4, 2), (26, 15, 3)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(wall_worlds)
def test_one_orientation_agrees_with_brute_force_dijkstra(params):
    world = make_wall_world(params)
    halves = SMALL_HALVES[:1]
    G, idx, P = brute_graph(world, halves, [1.0])
    s, g = idx[START_CELL], idx[GOAL_CELL]
    s_p, g_p = P[START_CELL], P[GOAL_CELL]
    assume(world.box_clearance(np.array([s_p, g_p]), halves[0]).min() >= C)
    dist = dijkstra(G, indices=s)[g]
    rm = RouteMap3D(world, SMALL, resolution=RES, clearance=C, modes=[np.eye(3)])
    try:
        route = rm.route(s_p, g_p)
    except NoRoute3DError as exc:
        assert exc.reason == "blocked"
        assert not np.isfinite(dist), "brute force finds a route the planner missed"
        return
    assert np.isfinite(dist), "the planner found a route the brute-force graph does not have"
    assert route.grid_cost == pytest.approx(dist, rel=1e-9, abs=1e-9)
    assert route.length <= dist + 1e-9  # shortening never lengthens
    assert_route_clear(world, route, halves, C, (0.3, 0.3, 0.1))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(wall_worlds)
def test_two_orientations_route_whenever_a_conservative_brute_force_does(params):
    world = make_wall_world(params)
    rho = math.hypot(0.15, 0.05)
    turn_half = np.array([0.15, rho + 0.01, rho + 0.01])  # holds the whole roll, with room to spare
    G, idx, P = brute_graph(world, SMALL_HALVES, [1.0, 1.5], turn_half)
    s, g = idx[START_CELL], idx[GOAL_CELL]
    s_p, g_p = P[START_CELL], P[GOAL_CELL]
    assume(world.box_clearance(np.array([s_p, g_p]), SMALL_HALVES[0]).min() >= C)
    dist = dijkstra(G, indices=s)[g]
    try:
        route = plan_route3d(world, SMALL, s_p, g_p, resolution=RES, clearance=C)
    except NoRoute3DError:
        assert not np.isfinite(dist), "a conservative brute force finds a route the planner missed"
        return
    assert route.grid_cost <= dist + 1e-9
    for _, p in route.switches:
        assert turn_clearance(world, p, (0.3, 0.3, 0.1), n_angles=46) >= C - 0.01
    assert sampled_clearance(world, route, SMALL_HALVES).min() >= C - 1e-9


def test_the_default_forest_with_a_gate():
    world, ys = forest_world(0)
    rm = RouteMap3D(world, BODY)
    route = rm.route((1.0, 4.0, 1.5), (35.0, 4.0, 1.5))
    p, mode = crossing(route, 18.0)
    assert mode == ROLLED and abs(p[1] - ys) < 0.15 - 0.075 - C + 1e-9
    assert len(route.switches) >= 2
    assert_route_clear(world, route)


# --------------------------------------------------------------------------------------------
# Route3D helpers
# --------------------------------------------------------------------------------------------
def hand_route(switch_begin=None):
    P = np.array([[0, 0, 1], [3, 0, 1], [3, 0, 1], [5, 0, 1], [5, 0, 1], [8, 0, 1]], dtype=float)
    return Route3D(P, np.array([0, 0, 1, 1, 0, 0]), switch_begin=switch_begin)


def test_route_arc_length_helpers():
    r = hand_route()
    assert r.length == 8.0
    assert [i for i, _ in r.switches] == [2, 4]
    np.testing.assert_allclose(r.switch_arclengths, [3.0, 5.0])
    np.testing.assert_allclose(r.position(4.25), [4.25, 0, 1])
    np.testing.assert_allclose(r.position(np.array([-1.0, 9.0])), [[0, 0, 1], [8, 0, 1]])
    assert [r.mode_at(s) for s in (2.99, 3.0, 4.99, 5.0)] == [0, 1, 1, 0]
    assert r.at(4.0)[1] == 1
    assert r.project((6.0, 2.0, 0.0)) == pytest.approx(6.0)
    assert r.project((6.0, 2.0, 0.0), s_max=4.0) == pytest.approx(4.0)
    s, pts, modes = r.sample(0.5)
    assert np.all(np.diff(s) <= 0.5 + 1e-12) and s[-1] == 8.0
    np.testing.assert_array_equal(modes[(pts[:, 0] > 3.01) & (pts[:, 0] < 4.99)], 1)


def test_a_mode_change_between_distinct_points_is_refused():
    with pytest.raises(InputError, match="in place"):
        Route3D(np.array([[0, 0, 1], [1, 0, 1.0]]), np.array([0, 1]))
    with pytest.raises(InputError, match="modes"):
        Route3D(np.array([[0, 0, 1], [1, 0, 1.0]]), np.array([0, 2]))


# --------------------------------------------------------------------------------------------
# The local reference
# --------------------------------------------------------------------------------------------
def test_reference_progress_is_monotone_and_does_not_jump_to_a_later_pass():
    # A U-turn: out along y = 0, back along y = 0.4.
    P = np.array([[0, 0, 1], [4, 0, 1], [4, 0.4, 1], [0, 0.4, 1]], dtype=float)
    ref = LocalReference3D(Route3D(P, np.zeros(4, dtype=int)), lookahead=0.5)
    pose, s, mode = ref.reference((1.0, 0.25, 1.0))  # nearer the way back, but that is far ahead
    assert s == pytest.approx(1.0) and mode == 0
    np.testing.assert_allclose(pose.position, [1.5, 0, 1])
    np.testing.assert_allclose(pose.rotation, np.eye(3))
    _, s2, _ = ref.reference((0.2, 0.0, 1.0))  # pushed back: progress holds
    assert s2 == pytest.approx(1.0)
    for x in np.linspace(1.0, 4.0, 13):
        ref.reference((x, 0.0, 1.0))
    ref.reference((4.0, 0.2, 1.0))
    _, s3, _ = ref.reference((3.5, 0.3, 1.0))  # on the way back now, nearer x = 3.5 of the way back
    assert s3 == pytest.approx(4.4 + 0.5, abs=1e-9)
    _, s4, _ = ref.reference((1.0, 0.4, 1.0))  # 2.5 m further at once: beyond the search window
    assert s4 == pytest.approx(s3 + ref.search_ahead, abs=1e-9)


def test_reference_mode_looks_ahead_without_a_rotation():
    ref = LocalReference3D(hand_route(), lookahead=0.6, switch_reach=0.0)
    for x in np.arange(0.0, 2.3, 0.1):
        ref.reference((x, 0, 1))
    assert ref.reference((2.3, 0, 1))[2] == LEVEL  # switch 0.7 m ahead
    pose, s, mode = ref.reference((2.5, 0, 1))  # within the lookahead: rolled already
    assert mode == ROLLED and s == pytest.approx(2.5)
    np.testing.assert_allclose(pose.rotation, roll_rotation(math.pi / 2), atol=1e-12)
    np.testing.assert_allclose(pose.position, [3.1, 0, 1])  # no hold without a rotation
    for x in np.arange(2.5, 4.35, 0.1):
        assert ref.reference((x, 0, 1))[2] == ROLLED
    assert ref.reference((4.5, 0, 1))[2] == LEVEL  # the default switch_begin lets it anticipate


def test_reference_holds_at_a_switch_until_the_body_has_rolled():
    ref = LocalReference3D(
        hand_route(switch_begin=(0.0, 5.0)), lookahead=0.6, rotation_tolerance=math.radians(10), switch_reach=0.0
    )
    I = np.eye(3)
    for x in np.arange(0.0, 2.8, 0.2):
        ref.reference((x, 0, 1), I)
    pose, _, mode = ref.reference((2.8, 0, 1), I)
    assert mode == ROLLED
    np.testing.assert_allclose(pose.position, [3.0, 0, 1])  # held at the switch point
    pose, s, _ = ref.reference((3.3, 0, 1), I)  # pushed past it unrolled: progress held too
    assert s == pytest.approx(3.0)
    np.testing.assert_allclose(pose.position, [3.0, 0, 1])
    pose, _, _ = ref.reference((3.0, 0, 1), roll_rotation(math.radians(75)))  # 15 deg short
    np.testing.assert_allclose(pose.position, [3.0, 0, 1])
    pose, _, mode = ref.reference((3.0, 0, 1), roll_rotation(math.radians(82)))  # within 10 deg
    assert mode == ROLLED and ref.switches_done == 1
    np.testing.assert_allclose(pose.position, [3.6, 0, 1])
    # Leaving the slot: switch_begin = 5 forbids unrolling before the switch point
    R90 = roll_rotation(math.pi / 2)
    for x in np.arange(3.0, 4.7, 0.1):
        ref.reference((x, 0, 1), R90)
    pose, _, mode = ref.reference((4.7, 0, 1), R90)
    assert mode == ROLLED
    np.testing.assert_allclose(pose.position, [5.0, 0, 1])
    pose, _, mode = ref.reference((5.0, 0, 1), R90)
    assert mode == LEVEL
    np.testing.assert_allclose(pose.position, [5.0, 0, 1])
    pose, _, mode = ref.reference((5.0, 0, 1), roll_rotation(math.radians(5)))
    assert mode == LEVEL and ref.switches_done == 2
    np.testing.assert_allclose(pose.position, [5.6, 0, 1])


def test_reference_beyond_the_goal_is_the_goal():
    ref = LocalReference3D(hand_route(), lookahead=0.6, switch_reach=0.0)
    for x in np.arange(0.0, 8.01, 0.25):
        pose, s, _ = ref.reference((x, 0.0, 1.0))
    np.testing.assert_allclose(pose.position, [8, 0, 1])
    pose, s, mode = ref.reference((9.0, 0.0, 1.0))
    np.testing.assert_allclose(pose.position, [8, 0, 1])
    assert s == pytest.approx(8.0) and mode == LEVEL


def test_a_body_following_the_reference_rolls_before_the_slot_and_never_collides():
    """Kinematic closed loop on the planned gate route: the body moves towards the reference at
    0.5 m/s and rolls towards its orientation at 90 deg/s; its axis-aligned bound at the current
    roll angle (a sufficient condition for no contact) stays clear of every obstacle."""
    world = gate_world(0.3, slot_y=2.02)
    route = plan_route3d(world, BODY, (1.0, 2.0, 1.5), (7.0, 3.0, 1.5))
    ref = LocalReference3D(route, lookahead=0.6, switch_reach=0.0)
    p, angle, dt = np.array([1.0, 2.0, 1.5]), 0.0, 0.02
    worst, rolled_at = np.inf, None
    for _ in range(3000):
        pose, s, mode = ref.reference(p, roll_rotation(angle))
        step = pose.position - p
        p = p + step * min(1.0, 0.5 * dt / max(np.linalg.norm(step), 1e-12))
        target = math.pi / 2 if mode == ROLLED else 0.0
        angle += float(np.clip(target - angle, -math.pi / 2 * dt, math.pi / 2 * dt))
        half = np.array([0.25, 0.25 * abs(math.cos(angle)) + 0.075 * abs(math.sin(angle)), 0.0])
        half[2] = 0.25 * abs(math.sin(angle)) + 0.075 * abs(math.cos(angle))
        worst = min(worst, float(world.box_clearance(p[None], half)[0]))
        if rolled_at is None and angle > math.radians(80):
            rolled_at = p[0]
        if np.linalg.norm(p - route.points[-1]) < 1e-3:
            break
    assert np.linalg.norm(p - route.points[-1]) < 1e-3
    assert worst > 0.0
    assert rolled_at is not None and rolled_at < 4.0 - 0.1 - 0.25  # rolled before the trunks
    assert abs(angle) < 1e-9  # level again at the goal


def test_planned_switch_begins_look_ahead_before_the_gate_and_not_inside_it():
    world = gate_world(0.3, slot_y=2.02)
    route = plan_route3d(world, BODY, (1.0, 2.0, 1.5), (7.0, 3.0, 1.5))
    (s_in, s_out), (b_in, b_out) = route.switch_arclengths, route.switch_begin
    assert s_in - b_in > 1.0  # open space before the gate: the turn may start early
    assert s_out - b_out < 0.1  # in the slot: only at the switch point
    for b in (b_in, b_out):
        assert turn_clearance(world, route.position(b)) >= C - 0.01


# --------------------------------------------------------------------------------------------
# Determinism and bad inputs
# --------------------------------------------------------------------------------------------
def test_planning_is_deterministic():
    world = gate_world(0.3, slot_y=2.03)
    a = RouteMap3D(world, BODY).route((1.0, 1.0, 1.5), (7.0, 3.0, 1.5))
    rm = RouteMap3D(world, BODY)
    b, c = rm.route((1.0, 1.0, 1.5), (7.0, 3.0, 1.5)), rm.route((1.0, 1.0, 1.5), (7.0, 3.0, 1.5))
    for r in (b, c):
        np.testing.assert_array_equal(a.points, r.points)
        np.testing.assert_array_equal(a.modes, r.modes)
        assert a.switch_begin == r.switch_begin and a.grid_cost == r.grid_cost


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"resolution": -0.1}, "resolution"),
        ({"resolution": (0.1, 0.1)}, "resolution"),
        ({"resolution": "fine"}, "resolution"),
        ({"clearance": -0.01}, "clearance"),
        ({"clearance": float("nan")}, "clearance"),
        ({"modes": [np.diag([1.0, 1.0, -1.0])]}, "rotation"),
        ({"mode_costs": (1.0,)}, "mode_costs"),
        ({"mode_costs": (1.0, 0.0)}, "mode_costs"),
        ({"connectivity": 8}, "connectivity"),
        ({"sweep_pieces": 0}, "sweep_pieces"),
        ({"resolution": 0.001}, "nodes"),
    ],
)
def test_bad_planner_options_are_refused(kwargs, match):
    world = gate_world(0.3)
    with pytest.raises(InputError, match=match):
        RouteMap3D(world, BODY, **kwargs)


def test_bad_worlds_shapes_and_points_are_refused():
    world = gate_world(0.3)
    with pytest.raises(InputError, match="WorldMap3D"):
        RouteMap3D("forest", BODY)
    with pytest.raises(InputError, match="3D"):
        RouteMap3D(world, Polygon.rectangle(0.5, 0.2))
    rm = RouteMap3D(world, BODY)
    with pytest.raises(InputError, match="outside"):
        rm.route((-1.0, 1.0, 1.0), (7.0, 3.0, 1.5))
    with pytest.raises(InputError, match="finite"):
        rm.route((1.0, float("nan"), 1.0), (7.0, 3.0, 1.5))
    with pytest.raises(InputError, match="shape"):
        rm.route((1.0, 1.0), (7.0, 3.0, 1.5))
    with pytest.raises(InputError, match="mode"):
        rm.route((1.0, 1.0, 1.0), (7.0, 3.0, 1.5), start_mode=2)
    # in collision: a trunk of the gate, and the ground for the rolled body
    trunk = world.cylinders[0]
    with pytest.raises(NoRoute3DError, match="overlaps") as info:
        rm.route((1.0, 1.0, 1.0), (trunk[0], trunk[1], 1.0))
    assert info.value.reason == "goal"
    with pytest.raises(NoRoute3DError) as info:
        rm.route((1.0, 1.0, 0.2), (7.0, 3.0, 1.5), start_mode=ROLLED)
    assert info.value.reason == "start"
    ref = LocalReference3D(hand_route())
    with pytest.raises(InputError):
        ref.reference((1.0, 0.0))
    with pytest.raises(InputError):
        ref.reference((1.0, 0.0, 1.0), np.ones((3, 3)))
    with pytest.raises(InputError, match="lookahead"):
        LocalReference3D(hand_route(), lookahead=-1.0)
    with pytest.raises(InputError, match="Route3D"):
        LocalReference3D(np.zeros((3, 3)))


def test_rotation_angle_closed_form():
    assert rotation_angle(np.eye(3), roll_rotation(0.7)) == pytest.approx(0.7)
    assert rotation_angle(roll_rotation(-0.2), roll_rotation(0.5)) == pytest.approx(0.7)


def test_a_switch_counts_as_reached_within_switch_reach():
    """A body held 0.15 m short of where a roll may begin (its controller keeps margins the route
    does not) gets the rolled reference with the default reach, and stays level without it."""
    route = hand_route(switch_begin=(0.0, 5.0))
    s_begin = max(route.switch_arclengths[0] - 0.6, route.switch_begin[0])
    first_to = int(route.modes[route.switches[0][0]])
    modes = {}
    for reach in (0.0, 0.2):
        ref = LocalReference3D(route, lookahead=0.6, switch_reach=reach)
        for s_body in np.linspace(0.0, s_begin - 0.15, 20):  # the body walks up to 0.15 m short
            mode = ref.reference(route.position(s_body), np.eye(3))[2]
        modes[reach] = mode
    assert modes[0.2] == first_to and modes[0.0] != first_to
