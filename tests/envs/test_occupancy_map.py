"""User occupancy maps: image conventions, boxes that cover exactly the occupied cells, MapEnv."""

from __future__ import annotations

import gymnasium as gym
import matplotlib.image as mpimg
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import envs  # noqa: F401
from envs import OccupancyMap
from sos_safety import InputError


def rasterize(grid: OccupancyMap, boxes: np.ndarray) -> np.ndarray:
    """Cells (image order) whose centre lies in one of the axis-aligned boxes."""
    rows, cols = grid.shape
    x0, _, _, y1 = grid.bounds
    xs = x0 + (np.arange(cols) + 0.5) * grid.resolution
    ys = y1 - (np.arange(rows) + 0.5) * grid.resolution
    X, Y = np.meshgrid(xs, ys)
    out = np.zeros(grid.shape, dtype=bool)
    for x, y, hx, hy, _ in boxes:
        out |= (np.abs(X - x) < hx) & (np.abs(Y - y) < hy)
    return out


@settings(max_examples=60, deadline=None)
@given(arrays(bool, st.tuples(st.integers(2, 12), st.integers(2, 12))), st.floats(0.01, 1.0))
def test_boxes_cover_exactly_the_occupied_cells(occ, res):
    if occ.all():
        occ[0, 0] = False
    grid = OccupancyMap(occ, res, (1.5, -2.0))
    boxes = grid.boxes()
    np.testing.assert_array_equal(rasterize(grid, boxes), occ)
    # boxes do not overlap: their areas add up to the occupied area
    assert np.sum(4 * boxes[:, 2] * boxes[:, 3]) == pytest.approx(occ.sum() * res**2)


def test_image_orientation_row_zero_is_the_top():
    occ = np.zeros((4, 6), dtype=bool)
    occ[0, 0] = True  # top-left cell
    grid = OccupancyMap.from_array(occ, 0.5, origin=(10.0, 20.0))
    assert grid.bounds == (10.0, 13.0, 20.0, 22.0)
    (x, y, hx, hy, yaw), = grid.boxes()  # fmt: skip
    assert (x, y, hx, hy, yaw) == pytest.approx((10.25, 21.75, 0.25, 0.25, 0.0))


def test_png_round_trip_and_conventions(tmp_path):
    rng = np.random.default_rng(1)
    occ = rng.random((20, 30)) < 0.3
    grid = OccupancyMap(occ, 0.05)
    path = grid.save_png(tmp_path / "m.png")
    np.testing.assert_array_equal(OccupancyMap.from_png(path, 0.05).occupied, occ)
    np.testing.assert_array_equal(OccupancyMap.from_png(path, 0.05, negate=True).occupied, ~occ)
    # an RGBA drawing: dark grey occupied, light grey free, alpha ignored
    img = np.ones((5, 5, 4))
    img[..., :3] = 0.8
    img[2, 3, :3] = 0.2
    img[..., 3] = 0.5
    mpimg.imsave(tmp_path / "rgba.png", img)
    read = OccupancyMap.from_png(tmp_path / "rgba.png", 0.1).occupied
    assert read.sum() == 1 and read[2, 3]
    np.save(tmp_path / "m.npy", occ.astype(np.uint8) * 100)
    np.testing.assert_array_equal(OccupancyMap.load(tmp_path / "m.npy", 0.05).occupied, occ)


@pytest.mark.parametrize("resolution", [0.0, -0.05, float("nan"), True, "0.05"])
def test_bad_resolution(resolution):
    with pytest.raises(InputError, match="resolution"):
        OccupancyMap(np.zeros((3, 3)), resolution)


def test_bad_maps(tmp_path):
    with pytest.raises(InputError, match="2-D"):
        OccupancyMap(np.zeros(5), 0.1)
    with pytest.raises(InputError, match="no free cell"):
        OccupancyMap(np.ones((3, 3)), 0.1)
    with pytest.raises(InputError, match="does not exist"):
        OccupancyMap.from_png(tmp_path / "missing.png", 0.1)
    with pytest.raises(InputError, match=r"\.png or \.npy"):
        OccupancyMap.load(tmp_path / "map.pgm", 0.1)
    (tmp_path / "junk.png").write_text("not an image")
    with pytest.raises(InputError, match="cannot read"):
        OccupancyMap.from_png(tmp_path / "junk.png", 0.1)


def test_map_env_navigates_and_validates(tmp_path):
    occ = np.zeros((40, 80), dtype=bool)  # 4 m x 8 m at 0.1 m
    occ[:, 38:42] = True
    occ[15:25, 38:42] = False  # a 1 m door in a wall at x = 3.8 .. 4.2
    grid = OccupancyMap(occ, 0.1)
    path = grid.save_png(tmp_path / "door.png")
    env = gym.make(
        "SOSNav/Map-v0", occupancy_map=str(path), resolution=0.1, start=(1.0, 1.0, 0.0), goal=(7.0, 3.0, 0.0)
    )
    _, info = env.reset(seed=0)
    assert info["free_region"] is not None and info["clearance"] > 0
    assert env.unwrapped.world.map.boxes.shape[0] == 2  # the wall above and below the door
    env.close()
    with pytest.raises(InputError, match="inside an obstacle"):
        gym.make("SOSNav/Map-v0", occupancy_map=grid, start=(4.0, 0.5, 0.0), goal=(7.0, 3.0, 0.0)).reset(seed=0)
    with pytest.raises(InputError, match="outside the map"):
        gym.make("SOSNav/Map-v0", occupancy_map=grid, start=(9.0, 1.0, 0.0), goal=(7.0, 3.0, 0.0))
    with pytest.raises(InputError, match="needs its resolution"):
        gym.make("SOSNav/Map-v0", occupancy_map=str(path), start=(1.0, 1.0, 0.0), goal=(7.0, 3.0, 0.0))
