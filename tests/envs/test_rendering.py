"""Tests of the top-down numpy renderer: primitives against brute force, layer colours, orientation,
clipping, follow camera and determinism."""

import numpy as np
import pytest

from envs.rendering import (
    RenderStyle,
    TopDownRenderer,
    draw_polyline,
    draw_segments,
    fill_circle,
    fill_polygon,
    polygon_mask,
)
from envs.world_map import WorldMap

RED = (255, 0, 0)


# ------------------------------------------------------------------ brute-force references


def _centres(H: int, W: int) -> tuple[np.ndarray, np.ndarray]:
    return np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)


def _winding_inside(poly: np.ndarray, H: int, W: int) -> np.ndarray:
    """Winding number by summing signed angles: independent of the scanline parity in the module."""
    X, Y = _centres(H, W)
    total = np.zeros((H, W))
    for (ax, ay), (bx, by) in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        ux, uy, vx, vy = ax - X, ay - Y, bx - X, by - Y
        total += np.arctan2(ux * vy - uy * vx, ux * vx + uy * vy)
    return np.abs(total) > np.pi


def _distance_to_edges(poly: np.ndarray, H: int, W: int) -> np.ndarray:
    X, Y = _centres(H, W)
    d = np.full((H, W), np.inf)
    for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        ab = b - a
        t = np.clip(((X - a[0]) * ab[0] + (Y - a[1]) * ab[1]) / max(ab @ ab, 1e-12), 0.0, 1.0)
        d = np.minimum(d, np.hypot(X - (a[0] + t * ab[0]), Y - (a[1] + t * ab[1])))
    return d


def _convex(rng: np.random.Generator, H: int, W: int) -> np.ndarray:
    # Points on an ellipse, sorted by angle, are in convex position.
    n = int(rng.integers(3, 12))
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    c = rng.uniform([-10, -10], [W + 10, H + 10])
    ax, ay = rng.uniform(3, 40, 2)
    rot = rng.uniform(0, np.pi)
    p = np.stack([ax * np.cos(ang), ay * np.sin(ang)], 1)
    R = np.array([[np.cos(rot), -np.sin(rot)], [np.sin(rot), np.cos(rot)]])
    return p @ R.T + c


def _star(rng: np.random.Generator, H: int, W: int) -> np.ndarray:
    # Star-shaped about its centre (so simple) but non-convex: alternating / random radii.
    n = int(rng.integers(5, 16))
    ang = np.sort(rng.uniform(0, 2 * np.pi, n)) if rng.random() < 0.5 else np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = rng.uniform(3, 35, n)
    r[::2] *= rng.uniform(0.2, 0.6)
    c = rng.uniform([0, 0], [W, H])
    return c + np.stack([r * np.cos(ang), r * np.sin(ang)], 1)


def _mask_of(img: np.ndarray, color=RED) -> np.ndarray:
    return np.all(img == np.array(color, dtype=np.uint8), axis=2)


# ------------------------------------------------------------------ primitives


@pytest.mark.parametrize("make", [_convex, _star])
def test_fill_polygon_matches_brute_force(make, rng):
    H, W = 60, 80
    for _ in range(40):
        poly = make(rng, H, W)
        if rng.random() < 0.5:
            poly = poly[::-1]  # both orientations
        img = np.zeros((H, W, 3), dtype=np.uint8)
        fill_polygon(img, poly, RED)
        got = _mask_of(img)
        want = _winding_inside(poly, H, W)
        far = _distance_to_edges(poly, H, W) > 0.5
        assert np.array_equal(got[far], want[far])
        assert np.all(img[~got] == 0)


def test_polygon_mask_exact_axis_aligned_rectangle():
    # Pixel centres at k + 0.5: a rectangle from x=2 to 5 covers columns 2, 3, 4.
    r0, c0, mask = polygon_mask(np.array([[2.0, 1.0], [5.0, 1.0], [5.0, 3.0], [2.0, 3.0]]), (10, 10))
    assert (r0, c0, mask.shape) == (1, 2, (2, 3))
    assert mask.all()


def test_fill_circle_matches_brute_force(rng):
    H, W = 50, 70
    X, Y = _centres(H, W)
    for _ in range(30):
        c = rng.uniform([-10, -10], [W + 10, H + 10])
        r = rng.uniform(0.5, 30)
        img = np.zeros((H, W, 3), dtype=np.uint8)
        fill_circle(img, c, r, RED)
        assert np.array_equal(_mask_of(img), (X - c[0]) ** 2 + (Y - c[1]) ** 2 <= r * r)


def test_alpha_blend_is_rounded_mix():
    img = np.full((10, 10, 3), 200, dtype=np.uint8)
    fill_polygon(img, np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float), (0, 100, 255), alpha=0.25)
    assert np.array_equal(img[5, 5], np.rint(np.array([200, 200, 200]) * 0.75 + np.array([0, 100, 255]) * 0.25))


def test_polyline_is_continuous_and_has_width():
    img = np.zeros((40, 40, 3), dtype=np.uint8)
    draw_polyline(img, np.array([[2.3, 3.7], [37.9, 30.1]]), RED, width=1)
    m = _mask_of(img)
    # A 1-px line sampled every <= 0.5 px touches every column between its endpoints, with no gap.
    assert np.all(m[:, 2:38].any(axis=0))
    assert not m[:, :2].any() and not m[:, 38:].any()

    img = np.zeros((20, 40, 3), dtype=np.uint8)
    draw_polyline(img, np.array([[5.0, 10.2], [30.0, 10.2]]), RED, width=3)
    m = _mask_of(img)
    assert np.array_equal(np.nonzero(m[:, 15])[0], [9, 10, 11])
    img = np.zeros((20, 40, 3), dtype=np.uint8)
    draw_polyline(img, np.array([[5.0, 10.0], [30.0, 10.0]]), RED, width=2)
    assert np.array_equal(np.nonzero(_mask_of(img)[:, 15])[0], [9, 10])


def test_closed_polyline_outlines_polygon():
    img = np.zeros((20, 20, 3), dtype=np.uint8)
    draw_polyline(img, np.array([[3.5, 3.5], [15.5, 3.5], [15.5, 15.5], [3.5, 15.5]]), RED, closed=True)
    m = _mask_of(img)
    assert m[3, 3:16].all() and m[15, 3:16].all() and m[3:16, 3].all() and m[3:16, 15].all()
    assert not m[5:14, 5:14].any()


@pytest.mark.parametrize(
    "draw",
    [
        lambda im: fill_polygon(im, np.array([[-50, -50], [10, -40], [5, 30]], float), RED),
        lambda im: fill_polygon(im, np.array([[-500, 5], [500, 5], [0, -900]], float), RED, alpha=0.5),
        lambda im: fill_polygon(im, np.array([[-1e9, -1e9], [1e9, -1e9], [0, 1e9]], float), RED),
        lambda im: fill_circle(im, (-5.0, 12.0), 9.0, RED),
        lambda im: fill_circle(im, (1e12, -1e12), 1e3, RED),
        lambda im: draw_polyline(im, np.array([[-100, -100], [100, 100], [1e9, -3e9]], float), RED, width=4),
        lambda im: draw_segments(im, np.array([[-5.0, 3.0]]), np.array([[60.0, 3.0]]), RED, width=3),
    ],
)
def test_partly_off_image_shapes_do_not_raise(draw):
    img = np.zeros((20, 30, 3), dtype=np.uint8)
    draw(img)
    assert img.shape == (20, 30, 3) and img.dtype == np.uint8


def test_fully_off_image_and_degenerate_shapes_draw_nothing():
    img = np.zeros((20, 30, 3), dtype=np.uint8)
    fill_polygon(img, np.array([[40, 40], [50, 40], [45, 50]], float), RED)
    fill_polygon(img, np.array([[-40, 5], [-30, 5], [-35, 15]], float), RED)
    fill_polygon(img, np.array([[1, 1], [np.nan, 2], [5, 5]], float), RED)
    fill_polygon(img, np.array([[1, 1], [5, 5]], float), RED)
    fill_circle(img, (-20.0, -20.0), 5.0, RED)
    fill_circle(img, (10.0, 10.0), np.nan, RED)
    draw_polyline(img, np.array([[-10, -10], [-1, 50], [-5, 100]], float), RED, width=2)
    draw_polyline(img, np.array([[np.nan, 1], [5, 5]], float), RED)
    draw_polyline(img, np.zeros((0, 2)), RED)
    assert not img.any()


# ------------------------------------------------------------------ renderer

WORLD = WorldMap(
    bounds=(0.0, 10.0, 0.0, 5.0),
    circles=np.array([[2.0, 2.5, 0.5]]),
    boxes=np.array([[8.0, 1.0, 0.6, 0.3, 0.4]]),
)
ROBOT = np.array([[5.0, 2.0], [6.0, 2.0], [6.0, 2.6], [5.0, 2.6]])
FREE = np.array([[4.0, 1.0], [7.0, 1.0], [7.5, 3.5], [4.0, 4.0]])


def _pixel(r: TopDownRenderer, img: np.ndarray, xy) -> np.ndarray:
    col, row = np.floor(r.world_to_pixel(np.asarray(xy, float))).astype(int)
    return img[row, col]


def _full_frame(r: TopDownRenderer, **kw) -> np.ndarray:
    return r.render(
        robot_polygon=ROBOT,
        free_region=FREE,
        path=np.array([[1.0, 4.5], [9.0, 4.5]]),
        trajectory=np.array([[1.0, 0.5], [3.0, 0.7], [4.5, 1.5]]),
        reference=(6.5, 3.0, 0.5),
        goal=(9.0, 3.5, np.pi / 2),
        footprints=[ROBOT - 1.0, ROBOT - [1.5, 0.5]],
        **kw,
    )


def test_frame_shape_dtype_and_layer_colours():
    r = TopDownRenderer(WORLD, pixels_per_metre=40.0)
    st = r.style
    img = _full_frame(r)
    assert img.shape == (200, 400, 3) == r.frame_shape and img.dtype == np.uint8
    assert np.array_equal(_pixel(r, img, (2.0, 2.5)), st.obstacle)  # circle centre
    assert np.array_equal(_pixel(r, img, (8.0, 1.0)), st.obstacle)  # box centre
    assert np.array_equal(_pixel(r, img, (1.0, 3.5)), st.floor)  # far from everything
    assert np.array_equal(_pixel(r, img, ROBOT.mean(axis=0)), st.robot)
    blended = np.rint(np.array(st.floor) * (1 - st.free_region_alpha) + np.array(st.free_region) * st.free_region_alpha)
    assert np.array_equal(_pixel(r, img, (4.6, 3.2)), blended)  # free region, off the robot
    assert np.array_equal(_pixel(r, img, (5.0, 4.5)), st.path)
    assert np.array_equal(_pixel(r, img, (9.0, 3.5)), st.goal)
    assert np.array_equal(_pixel(r, img, (6.5, 3.0)), st.reference)
    # The goal's heading tick (yaw = pi/2) goes up, i.e. towards smaller rows.
    c, row = np.floor(r.world_to_pixel(np.array([9.0, 3.5]))).astype(int)
    assert np.array_equal(img[row - 10, c], st.goal) and not np.array_equal(img[row + 10, c], st.goal)
    # The area border is drawn along the image edges.
    assert np.array_equal(img[0, 200], st.border) and np.array_equal(img[199, 5], st.border)
    assert np.array_equal(img[100, 0], st.border) and np.array_equal(img[100, 399], st.border)


def test_layers_off_by_default_give_background():
    r = TopDownRenderer(WORLD)
    img = r.render()
    assert np.array_equal(img, r.background)
    img[:] = 0  # a copy: the background must not change
    assert r.background.any()


def test_orientation_high_y_is_top_high_x_is_right():
    bounds = (0.0, 6.0, 0.0, 6.0)
    for circle, check in (
        ([3.0, 5.2, 0.4], lambda rows, cols, H, W: rows.mean() < H / 4 and abs(cols.mean() - W / 2) < 2),
        ([5.2, 3.0, 0.4], lambda rows, cols, H, W: cols.mean() > 3 * W / 4 and abs(rows.mean() - H / 2) < 2),
    ):
        r = TopDownRenderer(WorldMap(bounds=bounds, circles=np.array([circle])), pixels_per_metre=20.0)
        img = r.render()
        rows, cols = np.nonzero(_mask_of(img, r.style.obstacle))
        assert len(rows) and check(rows, cols, *img.shape[:2])


def test_view_beyond_world_and_max_pixels():
    r = TopDownRenderer(WORLD, pixels_per_metre=100.0, view=(-1.0, 11.0, -1.0, 6.0), max_pixels=600)
    assert r.frame_shape == (350, 600, 3)
    assert r.pixels_per_metre == pytest.approx(50.0)
    img = r.render()
    assert np.array_equal(img[5, 5], r.style.outside)
    assert np.array_equal(_pixel(r, img, (1.0, 3.5)), r.style.floor)


def test_follow_camera_crops_and_clamps():
    r = TopDownRenderer(WORLD, pixels_per_metre=40.0, view_size=(4.0, 2.0))
    assert r.frame_shape == (80, 160, 3)
    # Centred in the interior: the frame is the background window around the centre.
    img = r.render(view_center=(5.0, 2.5))
    assert np.array_equal(img, r.background[60:140, 120:280])
    # Near a corner: the window is shifted to stay inside the world, not shrunk.
    assert np.array_equal(r.render(view_center=(0.1, 4.9)), r.background[:80, :160])
    assert np.array_equal(r.render(view_center=(100.0, -100.0)), r.background[-80:, -160:])
    # Overlays are drawn in the window's coordinates.
    img = r.render(robot_polygon=ROBOT, view_center=(5.5, 2.3))
    rows, cols = np.nonzero(_mask_of(img, r.style.robot))
    assert abs(cols.mean() - 80) < 3 and abs(rows.mean() - 80 / 2) < 3
    # Without view_size the centre is ignored and the whole view is shown.
    full = TopDownRenderer(WORLD, pixels_per_metre=40.0)
    assert np.array_equal(full.render(view_center=(5.0, 2.5)), full.background)


def test_render_is_deterministic():
    a = _full_frame(TopDownRenderer(WORLD, style=RenderStyle()))
    r = TopDownRenderer(WORLD)
    assert np.array_equal(a, _full_frame(r)) and np.array_equal(_full_frame(r), _full_frame(r))


def test_render_rejects_malformed_inputs():
    r = TopDownRenderer(WORLD)
    with pytest.raises(ValueError):
        r.render(robot_polygon=np.zeros((3, 3)))
    with pytest.raises(ValueError):
        r.render(goal=(1.0, 2.0))
    with pytest.raises(ValueError):
        TopDownRenderer(WORLD, view=(1.0, 0.0, 0.0, 1.0))
