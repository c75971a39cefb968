"""User occupancy maps: image conventions, boxes that cover exactly the occupied cells, MapEnv."""

from __future__ import annotations

import logging

import gymnasium as gym
import matplotlib.image as mpimg
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from PIL import Image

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
    with pytest.raises(InputError, match=r"\.png, \.pgm, \.yaml, \.yml or \.npy"):
        OccupancyMap.load(tmp_path / "map.bmp", 0.1)
    with pytest.raises(InputError, match="does not exist"):
        OccupancyMap.load(tmp_path / "map.pgm", 0.1)
    np.save(tmp_path / "m.npy", np.eye(3))
    for name in ("m.npy", "junk.png"):
        with pytest.raises(InputError, match="needs its resolution"):
            OccupancyMap.load(tmp_path / name)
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


# ROS map_server maps ------------------------------------------------------------------------------
def write_ros_map(folder, image_name, pixels, **keys):
    """Write ``pixels`` (uint8, grey ``(H, W)`` or RGB(A) ``(H, W, 3|4)``) as ``image_name`` and a
    map.yaml beside it; ``keys`` override the ROS defaults (None drops a key)."""
    Image.fromarray(np.asarray(pixels, dtype=np.uint8)).save(folder / image_name)
    fields = {
        "image": image_name,
        "resolution": 0.05,
        "origin": "[-1.5, 2.25, 0.0]",
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
        **keys,
    }
    text = "".join(f"{k}: {v}\n" for k, v in fields.items() if v is not None)
    path = folder / "map.yaml"
    path.write_text(text)
    return path


def ros_trinary(v: np.ndarray, negate: int, occ_th: float, free_th: float) -> tuple[np.ndarray, np.ndarray]:
    """(occupied, free) by the rule ROS documents, pixel by pixel in plain Python."""
    occupied = np.zeros(v.shape, dtype=bool)
    free = np.zeros(v.shape, dtype=bool)
    for idx, value in np.ndenumerate(v):
        p = value / 255.0 if negate else (255.0 - value) / 255.0
        occupied[idx] = p > occ_th
        free[idx] = p < free_th
    return occupied, free


@pytest.mark.parametrize("suffix", [".pgm", ".png"])
def test_ros_yaml_matches_explicit_png(tmp_path, suffix):
    rng = np.random.default_rng(3)
    occ = rng.random((24, 31)) < 0.3
    occ[0, 0] = False
    pixels = np.where(occ, 0, 254).astype(np.uint8)  # map_saver writes 0 occupied, 254 free
    path = write_ros_map(tmp_path, "map" + suffix, pixels)
    if suffix == ".pgm":
        assert (tmp_path / "map.pgm").read_bytes().startswith(b"P5")
    Image.fromarray(pixels).save(tmp_path / "plain.png")
    explicit = OccupancyMap.from_png(tmp_path / "plain.png", 0.05, (-1.5, 2.25))
    for grid in (OccupancyMap.from_ros_yaml(path), OccupancyMap.load(path), OccupancyMap.load(str(path))):
        np.testing.assert_array_equal(grid.occupied, occ)
        np.testing.assert_array_equal(grid.occupied, explicit.occupied)
        assert grid.resolution == 0.05 and grid.origin == (-1.5, 2.25)
        assert grid.bounds == explicit.bounds
    # resolution and origin may be given if they agree with the file
    np.testing.assert_array_equal(OccupancyMap.load(path, 0.05, (-1.5, 2.25)).occupied, occ)
    # a .pgm read as a plain image (no yaml) is the same as the png
    if suffix == ".pgm":
        np.testing.assert_array_equal(OccupancyMap.load(tmp_path / "map.pgm", 0.05).occupied, occ)


@pytest.mark.parametrize("negate", [0, 1])
@pytest.mark.parametrize(("occ_th", "free_th"), [(0.65, 0.196), (0.5, 0.5), (0.9, 0.1), (0.2, 0.2)])
def test_ros_yaml_thresholds_and_negate_as_ros_documents(tmp_path, negate, occ_th, free_th):
    v = np.arange(256, dtype=np.uint8).reshape(16, 16)  # every grey value once
    path = write_ros_map(tmp_path, "map.pgm", v, negate=negate, occupied_thresh=occ_th, free_thresh=free_th)
    occupied, free = ros_trinary(v.astype(float), negate, occ_th, free_th)
    unknown = ~(occupied | free)
    np.testing.assert_array_equal(OccupancyMap.from_ros_yaml(path).occupied, occupied | unknown)
    np.testing.assert_array_equal(OccupancyMap.from_ros_yaml(path, unknown_occupied=False).occupied, occupied)
    np.testing.assert_array_equal(OccupancyMap.load(path, unknown_occupied=False).occupied, occupied)
    # mode scale gives the same binary map (its graded cells are neither free nor occupied)
    scale = write_ros_map(
        tmp_path, "map.pgm", v, negate=negate, occupied_thresh=occ_th, free_thresh=free_th, mode="scale"
    )
    np.testing.assert_array_equal(OccupancyMap.from_ros_yaml(scale).occupied, occupied | unknown)


def test_ros_yaml_closed_form_cells(tmp_path):
    # ROS defaults 0.65 / 0.196: p = (255 - v) / 255, occupied iff v < 89.25, free iff v > 205.02
    v = np.array([[0, 89, 90, 150], [205, 206, 254, 255]], dtype=np.uint8)
    path = write_ros_map(tmp_path, "map.pgm", v)
    known = OccupancyMap.from_ros_yaml(path, unknown_occupied=False).occupied
    np.testing.assert_array_equal(known, [[True, True, False, False], [False, False, False, False]])
    conservative = OccupancyMap.from_ros_yaml(path).occupied  # 90, 150, 205 unknown: occupied
    np.testing.assert_array_equal(conservative, [[True, True, True, True], [True, False, False, False]])
    negated = write_ros_map(tmp_path, "map.pgm", v, negate=1)  # p = v / 255: occupied iff v > 165.75
    np.testing.assert_array_equal(
        OccupancyMap.from_ros_yaml(negated, unknown_occupied=False).occupied,
        [[False, False, False, False], [True, True, True, True]],
    )


def test_ros_yaml_colour_alpha_and_raw(tmp_path):
    rgba = np.zeros((2, 3, 4), dtype=np.uint8)
    rgba[..., 3] = 255
    rgba[0, 0, :3] = (255, 255, 240)  # mean 250: free
    rgba[0, 1, :3] = (30, 60, 0)  # mean 30: occupied
    rgba[0, 2, :3] = (255, 255, 255)
    rgba[0, 2, 3] = 0  # transparent white: alpha ignored, free
    rgba[1, :, :3] = (150, 150, 150)  # unknown
    path = write_ros_map(tmp_path, "map.png", rgba)
    np.testing.assert_array_equal(OccupancyMap.from_ros_yaml(path).occupied, [[False, True, False], [True] * 3])
    # raw: the value is an OccupancyGrid percentage (255 is ROS's -1, unknown)
    v = np.array([[0, 19, 20, 64], [65, 66, 100, 255]], dtype=np.uint8)
    raw = write_ros_map(tmp_path, "raw.pgm", v, mode="raw")
    np.testing.assert_array_equal(
        OccupancyMap.from_ros_yaml(raw, unknown_occupied=False).occupied,
        [[False, False, False, False], [False, True, True, False]],
    )
    np.testing.assert_array_equal(
        OccupancyMap.from_ros_yaml(raw).occupied, [[False, False, True, True], [True, True, True, True]]
    )


def test_ros_yaml_image_path_relative_to_the_yaml_folder(tmp_path, monkeypatch):
    sub = tmp_path / "maps"
    sub.mkdir()
    pixels = np.full((4, 5), 254, dtype=np.uint8)
    pixels[1, 2] = 0
    path = write_ros_map(sub, "floor.pgm", pixels)
    monkeypatch.chdir(tmp_path)  # the image is next to the yaml, not in the working directory
    grid = OccupancyMap.load("maps/map.yaml")
    assert grid.occupied.sum() == 1 and grid.occupied[1, 2]
    absolute = write_ros_map(sub, "floor.pgm", pixels, image=str(sub / "floor.pgm"))
    np.testing.assert_array_equal(OccupancyMap.from_ros_yaml(absolute).occupied, grid.occupied)
    assert path == absolute


@pytest.mark.parametrize(
    ("keys", "match"),
    [
        ({"image": None}, r"map\.yaml: missing key 'image'"),
        ({"resolution": None}, "missing key 'resolution'"),
        ({"origin": None}, "missing key 'origin'"),
        ({"negate": None}, "missing key 'negate'"),
        ({"occupied_thresh": None}, "missing key 'occupied_thresh'"),
        ({"free_thresh": None}, "missing key 'free_thresh'"),
        ({"image": "other.pgm"}, r"image file .*other\.pgm does not exist"),
        ({"resolution": 0}, "resolution must be a positive"),
        ({"resolution": "fine"}, "resolution must be a finite number"),
        ({"origin": "[1.0, 2.0]"}, r"origin must be \[x, y, yaw\]"),
        ({"origin": "[1.0, 2.0, 0.5]"}, "yaw 0.5 is not supported"),
        ({"negate": 2}, "negate must be 0 or 1"),
        ({"occupied_thresh": 1.5}, r"occupied_thresh must be in \[0, 1\]"),
        ({"free_thresh": -0.1}, r"free_thresh must be in \[0, 1\]"),
        ({"free_thresh": 0.7}, "free_thresh .* must not exceed occupied_thresh"),
        ({"mode": "fancy"}, "mode must be one of trinary, scale, raw"),
    ],
)
def test_ros_yaml_errors_name_the_key_and_the_file(tmp_path, keys, match):
    path = write_ros_map(tmp_path, "map.pgm", np.full((3, 3), 254, dtype=np.uint8), **keys)
    with pytest.raises(InputError, match=match) as err:
        OccupancyMap.from_ros_yaml(path)
    assert str(path) in str(err.value)


def test_ros_yaml_load_conflicts_and_bad_files(tmp_path, caplog):
    path = write_ros_map(tmp_path, "map.pgm", np.full((3, 3), 254, dtype=np.uint8), negate=0)
    with pytest.raises(InputError, match="resolution 0.1 conflicts with the file's 0.05"):
        OccupancyMap.load(path, 0.1)
    with pytest.raises(InputError, match=r"origin \(0.0, 0.0\) conflicts with the file's \(-1.5, 2.25\)"):
        OccupancyMap.load(path, origin=(0.0, 0.0))
    with pytest.raises(InputError, match="negate=True conflicts"):
        OccupancyMap.load(path, negate=True)
    with pytest.raises(InputError, match=r"options \['threshold'\] are not accepted"):
        OccupancyMap.load(path, threshold=0.4)
    assert OccupancyMap.load(path, negate=False).occupied.sum() == 0
    with pytest.raises(InputError, match="does not exist"):
        OccupancyMap.from_ros_yaml(tmp_path / "missing.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(InputError, match="must be a mapping"):
        OccupancyMap.load(tmp_path / "list.yaml")
    (tmp_path / "bad.yaml").write_text("image: [unclosed\n")
    with pytest.raises(InputError, match="cannot read .*bad.yaml as a ROS map YAML"):
        OccupancyMap.load(tmp_path / "bad.yaml")
    (tmp_path / "junk.pgm").write_text("not an image")
    junk = write_ros_map(tmp_path, "map.pgm", np.zeros((2, 2)), image="junk.pgm")
    with pytest.raises(InputError, match="cannot read .*junk.pgm as an image"):
        OccupancyMap.from_ros_yaml(junk)
    # extra keys are ignored (as map_server does) with a warning; numbers written as 5e-2 are read
    extra = write_ros_map(tmp_path, "map.pgm", np.full((3, 3), 254, dtype=np.uint8), resolution="5e-2", foo=1)
    with caplog.at_level(logging.WARNING, logger="envs.occupancy_map"):
        assert OccupancyMap.from_ros_yaml(extra).resolution == 0.05
    assert "ignoring keys ['foo']" in caplog.text
