import heapq
import math

import numpy as np
import pytest

from envs.planning import OccupancyGrid, expand_path, jps, path_length, plan, shortcut

SQRT2 = math.sqrt(2.0)


def dijkstra_cost(occ: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> float:
    """Brute-force 8-connected shortest path cost, diagonals only with both orthogonal cells free."""
    nx, ny = occ.shape
    dist = {start: 0.0}
    heap = [(0.0, start)]
    while heap:
        d, (i, j) = heapq.heappop(heap)
        if (i, j) == goal:
            return d
        if d > dist[(i, j)]:
            continue
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                a, b = i + di, j + dj
                if (di == dj == 0) or not (0 <= a < nx and 0 <= b < ny) or occ[a, b]:
                    continue
                if di and dj and (occ[a, j] or occ[i, b]):
                    continue
                nd = d + (SQRT2 if di and dj else 1.0)
                if nd < dist.get((a, b), math.inf):
                    dist[(a, b)] = nd
                    heapq.heappush(heap, (nd, (a, b)))
    return math.inf


def assert_valid_cell_path(occ: np.ndarray, cells: list[tuple[int, int]], start, goal) -> None:
    assert cells[0] == tuple(start) and cells[-1] == tuple(goal)
    c = np.array(cells)
    assert np.all((c >= 0) & (c < occ.shape))
    assert not occ[c[:, 0], c[:, 1]].any()
    step = np.diff(c, axis=0)
    assert np.all(np.abs(step) <= 1) and np.all(np.abs(step).sum(axis=1) >= 1)
    for (i, j), (di, dj) in zip(c[:-1], step, strict=True):
        if di and dj:
            assert not occ[i + di, j] and not occ[i, j + dj], "diagonal move cuts a corner"


def densely_free(grid: OccupancyGrid, path: np.ndarray, step_frac: float = 0.02) -> bool:
    """Independent check: samples every segment at ``step_frac`` cells and looks the samples up."""
    nx, ny = grid.shape
    for a, b in zip(path[:-1], path[1:], strict=True):
        n = max(2, int(np.linalg.norm(b - a) / (grid.resolution * step_frac)) + 2)
        p = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
        c = np.floor((p - grid.origin) / grid.resolution).astype(int)
        if np.any(c < 0) or np.any(c[:, 0] >= nx) or np.any(c[:, 1] >= ny):
            return False
        if grid.occupied[c[:, 0], c[:, 1]].any():
            return False
    return True


def segment_hits_closed_cells(grid: OccupancyGrid, a: np.ndarray, b: np.ndarray) -> bool:
    """Reference: Liang-Barsky clipping of the segment against every occupied cell's closed square."""
    ii, jj = np.nonzero(grid.occupied)
    lo = grid.origin + np.stack([ii, jj], 1) * grid.resolution
    hi = lo + grid.resolution
    d = b - a
    t0 = np.zeros(len(ii))
    t1 = np.ones(len(ii))
    ok = np.ones(len(ii), dtype=bool)
    for k in range(2):
        if d[k] == 0.0:
            ok &= (a[k] >= lo[:, k]) & (a[k] <= hi[:, k])
        else:
            ta = (lo[:, k] - a[k]) / d[k]
            tb = (hi[:, k] - a[k]) / d[k]
            t0 = np.maximum(t0, np.minimum(ta, tb))
            t1 = np.minimum(t1, np.maximum(ta, tb))
    return bool(np.any(ok & (t0 <= t1)))


def polyline_length(p: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def test_jps_cost_matches_brute_force_dijkstra():
    rng = np.random.default_rng(2024)
    unreachable = 0
    for _ in range(200):
        occ = rng.random((30, 30)) < rng.uniform(0.1, 0.35)
        free = np.argwhere(~occ)
        start, goal = (tuple(int(v) for v in free[k]) for k in rng.choice(len(free), 2))
        grid = OccupancyGrid(occ, np.array([-1.0, 2.0]), 0.1)
        jumps = jps(grid, start, goal)
        ref = dijkstra_cost(occ, start, goal)
        if ref == math.inf:
            unreachable += 1
            assert jumps is None
            continue
        assert jumps is not None
        assert path_length(jumps) == pytest.approx(ref, abs=1e-9)
        cells = expand_path(jumps)
        assert_valid_cell_path(occ, cells, start, goal)
        assert path_length(cells) == pytest.approx(ref, abs=1e-9)
    assert unreachable > 0  # the unreachable branch was exercised


def test_jps_corner_cutting_and_trivial_cases():
    # Two obstacles touching at a corner: the diagonal between them is forbidden, the detour costs 2.
    occ = np.zeros((2, 2), dtype=bool)
    occ[1, 0] = occ[0, 1] = True
    grid = OccupancyGrid(occ, np.zeros(2), 1.0)
    assert jps(grid, (0, 0), (1, 1)) is None
    occ = np.zeros((3, 3), dtype=bool)
    occ[1, 0] = True
    grid = OccupancyGrid(occ, np.zeros(2), 1.0)
    cells = expand_path(jps(grid, (0, 0), (2, 1)))
    assert_valid_cell_path(occ, cells, (0, 0), (2, 1))
    assert path_length(cells) == pytest.approx(3.0)  # 1 + sqrt(2) if the corner of (1, 0) could be cut
    assert jps(grid, (0, 0), (0, 0)) == [(0, 0)]
    assert jps(grid, (1, 0), (2, 2)) is None  # start occupied
    assert jps(grid, (0, 0), (3, 0)) is None  # goal out of bounds


@pytest.mark.parametrize(("resolution", "inflation"), [(0.1, 0.15), (0.1, 0.0), (0.05, 0.37), (0.2, 0.1), (0.13, 0.5)])
def test_from_points_matches_brute_force(resolution, inflation):
    rng = np.random.default_rng(int(resolution * 1000 + inflation * 100))
    center = np.array([1.3, -0.7])
    half = 2.0
    pts = center + rng.uniform(-half - 0.6, half + 0.6, size=(150, 2))  # some outside the grid
    grid = OccupancyGrid.from_points(pts, center, half, resolution, inflation)
    nx, ny = grid.shape
    assert nx == ny == math.ceil(2 * half / resolution - 1e-9)
    assert np.allclose(grid.origin + 0.5 * nx * resolution, center)

    ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    centres = grid.origin + (np.stack([ii, jj], -1) + 0.5) * resolution
    dist = np.min(np.linalg.norm(centres[:, :, None, :] - pts[None, None], axis=-1), axis=-1)
    containing = np.zeros((nx, ny), dtype=bool)
    c = np.floor((pts - grid.origin) / resolution).astype(int)
    inside = np.all((c >= 0) & (c < nx), axis=1)
    containing[c[inside, 0], c[inside, 1]] = True

    tol = 1e-9  # the construction is exact; no half-cell slack needed
    assert np.all(grid.occupied[(dist <= inflation - tol) | containing])
    assert not np.any(grid.occupied[(dist > inflation + tol) & ~containing])


def test_from_points_edge_cases():
    grid = OccupancyGrid.from_points(np.zeros((0, 2)), (0.0, 0.0), 1.0, 0.1, 0.2)
    assert grid.shape == (20, 20) and not grid.occupied.any()
    far = OccupancyGrid.from_points([[50.0, 50.0], [-9.0, 0.0]], (0.0, 0.0), 1.0, 0.1, 0.2)
    assert not far.occupied.any()
    one = OccupancyGrid.from_points([[0.01, 0.01]], (0.0, 0.0), 1.0, 0.1, 0.0)
    assert np.argwhere(one.occupied).tolist() == [[10, 10]]


def test_grid_conversions():
    occ = np.zeros((4, 3), dtype=bool)
    occ[2, 1] = True
    grid = OccupancyGrid(occ, np.array([1.0, -1.0]), 0.5)
    cells = np.array([[0, 0], [2, 1], [3, 2], [4, 0], [-1, 1]])
    centres = grid.cell_to_world(cells)
    assert np.allclose(centres[0], [1.25, -0.75])
    assert np.array_equal(grid.world_to_cell(centres), cells)
    assert grid.in_bounds(cells).tolist() == [True, True, True, False, False]
    assert grid.is_free(cells).tolist() == [True, False, True, False, False]
    assert bool(grid.is_free((0, 0))) and not bool(grid.is_free((2, 1)))


def test_segment_free_matches_exact_closed_cell_intersection():
    rng = np.random.default_rng(3)
    occ = rng.random((25, 20)) < 0.08
    grid = OccupancyGrid(occ, np.array([0.5, -2.0]), 0.2)
    size = np.array(grid.shape) * grid.resolution
    blocked = 0
    for _ in range(400):
        a, b = grid.origin + rng.uniform(0, 1, (2, 2)) * size
        expected = not segment_hits_closed_cells(grid, a, b)
        assert grid.segment_free(a, b) == expected
        blocked += not expected
        if expected:
            assert densely_free(grid, np.array([a, b]))
    assert 0 < blocked < 400
    # Leaving the grid is blocked.
    assert not grid.segment_free(grid.origin + 0.1, grid.origin - 0.1)


def test_segment_free_corner_and_axis_contacts():
    occ = np.zeros((3, 3), dtype=bool)
    occ[1, 0] = occ[0, 1] = True
    grid = OccupancyGrid(occ, np.zeros(2), 1.0)
    assert not grid.segment_free((0.5, 0.5), (1.5, 1.5))  # squeezes through the shared corner
    assert grid.segment_free((2.5, 0.5), (2.5, 2.5))
    assert not grid.segment_free((2.0, 0.5), (2.0, 2.5))  # grazes the edge of cell (1, 0)
    assert grid.path_free(np.array([[2.5, 0.5], [2.5, 2.5], [1.5, 2.5]]))
    assert not grid.path_free(np.array([[2.5, 0.5], [2.5, 2.5], [0.5, 0.5]]))
    assert grid.path_free(np.array([[1.5, 1.5]])) and not grid.path_free(np.array([[0.5, 1.5]]))


def test_shortcut_stays_free_and_never_longer():
    rng = np.random.default_rng(11)
    checked = 0
    for _ in range(40):
        occ = rng.random((40, 40)) < 0.2
        free = np.argwhere(~occ)
        start, goal = (tuple(int(v) for v in free[k]) for k in rng.choice(len(free), 2))
        grid = OccupancyGrid(occ, np.array([-2.0, 0.0]), 0.1)
        jumps = jps(grid, start, goal)
        if jumps is None:
            continue
        raw = grid.cell_to_world(np.array(expand_path(jumps)))
        assert grid.path_free(raw)  # grid paths are consistent with the line-of-sight test
        short = shortcut(grid, raw)
        assert np.array_equal(short[0], raw[0]) and np.array_equal(short[-1], raw[-1])
        assert len(short) <= len(raw)
        assert polyline_length(short) <= polyline_length(raw) + 1e-9
        assert grid.path_free(short) and densely_free(grid, short)
        checked += 1
    assert checked > 20


def test_plan_empty_grid_is_straight_segment():
    grid = OccupancyGrid(np.zeros((50, 50), dtype=bool), np.array([-2.5, -2.5]), 0.1)
    start, goal = np.array([-1.93, 0.41]), np.array([2.07, -1.66])
    path = plan(grid, start, goal)
    assert path is not None and path.shape == (2, 2)
    assert np.array_equal(path[0], start) and np.array_equal(path[-1], goal)
    same = plan(grid, (0.01, 0.02), (0.03, 0.04))  # start and goal in one cell
    assert np.array_equal(same, [[0.01, 0.02], [0.03, 0.04]])


def test_plan_goes_through_gap_in_wall():
    occ = np.zeros((40, 40), dtype=bool)
    occ[20, :] = True
    occ[20, 30:33] = False  # gap: y in [3.0, 3.3)
    grid = OccupancyGrid(occ, np.zeros(2), 0.1)
    start, goal = np.array([0.5, 0.5]), np.array([3.5, 0.5])
    path = plan(grid, start, goal)
    assert path is not None
    assert np.array_equal(path[0], start) and np.array_equal(path[-1], goal)
    assert densely_free(grid, path)
    # Where the polyline crosses the wall's column, it is inside the gap.
    x_wall = 2.05
    crossings = [
        a[1] + (x_wall - a[0]) / (b[0] - a[0]) * (b[1] - a[1])
        for a, b in zip(path[:-1], path[1:], strict=True)
        if (a[0] - x_wall) * (b[0] - x_wall) < 0
    ]
    assert len(crossings) == 1 and 3.0 <= crossings[0] <= 3.3
    assert polyline_length(path) < 8.0  # shortcut: close to the any-angle optimum (~6.1)

    occ[20, 30:33] = True  # closing the gap makes the goal unreachable
    assert plan(OccupancyGrid(occ, np.zeros(2), 0.1), start, goal) is None


def test_plan_blocked_start_and_goal_fallbacks():
    occ = np.zeros((30, 30), dtype=bool)
    occ[10:13, 10:13] = True
    occ[25:, 25:] = True
    grid = OccupancyGrid(occ, np.zeros(2), 0.1)
    # Start just inside a small obstacle: moved to the nearest free cell within start_radius.
    path = plan(grid, (1.01, 1.15), (0.25, 2.55))
    assert path is not None and np.array_equal(path[-1], [0.25, 2.55])
    assert grid.is_free(grid.world_to_cell(path[0])) and np.linalg.norm(path[0] - [1.01, 1.15]) <= 0.3
    assert densely_free(grid, path)
    assert plan(grid, (1.15, 1.15), (0.25, 2.55), start_radius=0.05) is None
    # Goal inside an obstacle and a goal off the grid both end at the nearest free cell.
    path = plan(grid, (0.25, 0.25), (2.9, 2.9))
    assert path is not None and grid.is_free(grid.world_to_cell(path[-1]))
    assert np.linalg.norm(path[-1] - [2.9, 2.9]) < 0.5
    path = plan(grid, (0.25, 0.25), (10.0, 0.25))
    assert path is not None and np.allclose(path[-1], [2.95, 0.25])
    # A free goal sealed off from the start is unreachable.
    occ2 = occ.copy()
    occ2[4:9, 4] = occ2[4:9, 8] = occ2[4, 4:9] = occ2[8, 4:9] = True
    assert plan(OccupancyGrid(occ2, np.zeros(2), 0.1), (0.25, 0.25), (0.65, 0.65)) is None


def test_expand_path_and_length():
    assert expand_path([(0, 0), (3, 0), (5, 2)]) == [(0, 0), (1, 0), (2, 0), (3, 0), (4, 1), (5, 2)]
    assert path_length([(0, 0), (3, 0), (5, 2)]) == pytest.approx(3 + 2 * SQRT2)
    assert path_length([(4, 4)]) == 0.0 and expand_path([]) == []
    with pytest.raises(ValueError, match="neither straight nor diagonal"):
        expand_path([(0, 0), (2, 1)])


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: OccupancyGrid(np.zeros((3, 3), bool), np.zeros(2), 0.0), "resolution"),
        (lambda: OccupancyGrid(np.zeros((3, 3), bool), np.zeros(2), float("nan")), "resolution"),
        (lambda: OccupancyGrid(np.zeros(3, bool), np.zeros(2), 0.1), "occupied"),
        (lambda: OccupancyGrid(np.zeros((3, 3)), np.zeros(2), 0.1), "occupied"),
        (lambda: OccupancyGrid(np.zeros((3, 3), bool), np.zeros(3), 0.1), "origin"),
        (lambda: OccupancyGrid.from_points([[0.0, np.nan]], (0, 0), 1.0, 0.1, 0.1), "points"),
        (lambda: OccupancyGrid.from_points(np.zeros((4, 3)), (0, 0), 1.0, 0.1, 0.1), "points"),
        (lambda: OccupancyGrid.from_points(np.zeros((4, 2)), (0, 0, 0), 1.0, 0.1, 0.1), "center"),
        (lambda: OccupancyGrid.from_points(np.zeros((4, 2)), (0, 0), -1.0, 0.1, 0.1), "half_size"),
        (lambda: OccupancyGrid.from_points(np.zeros((4, 2)), (0, 0), 1.0, -0.1, 0.1), "resolution"),
        (lambda: OccupancyGrid.from_points(np.zeros((4, 2)), (0, 0), 1.0, 0.1, -0.1), "inflation"),
    ],
)
def test_bad_input_raises(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_bad_query_input_raises():
    grid = OccupancyGrid(np.zeros((5, 5), bool), np.zeros(2), 0.1)
    with pytest.raises(ValueError, match="a"):
        grid.segment_free((0.0, np.nan), (0.1, 0.1))
    with pytest.raises(ValueError, match="b"):
        grid.segment_free((0.0, 0.0), (0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="points"):
        grid.world_to_cell(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="cells"):
        grid.cell_to_world([[0.5, 1.0]])
    with pytest.raises(ValueError, match="start_cell"):
        jps(grid, (0.5, 1), (2, 2))
    with pytest.raises(ValueError, match="goal_cell"):
        jps(grid, (0, 0), (1, 2, 3))
    with pytest.raises(ValueError, match="path"):
        grid.path_free(np.zeros((0, 2)))
    with pytest.raises(ValueError, match="start_world"):
        plan(grid, (np.nan, 0.0), (0.2, 0.2))
    with pytest.raises(ValueError, match="goal_world"):
        plan(grid, (0.0, 0.0), [[0.2, 0.2]])
    with pytest.raises(ValueError, match="path_world"):
        shortcut(grid, np.zeros((3, 3)))
