"""Robots brought by users: names, ``kind:...`` strings, vertices, robot files, hulls, errors."""

from __future__ import annotations

import dataclasses
import itertools
import logging
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.robot_spec import ROBOT_FORMS, RobotSpec, parse_robot, vertices_robot
from envs.robots import ROBOT_NAMES, make_robot
from sos_safety import ConfigError, Ellipse, Polygon

#: An L-shaped robot (a body with an arm to the left), origin inside the body.
L_SHAPE = [(0.4, -0.2), (0.4, 0.1), (0.0, 0.1), (0.0, 0.5), (-0.3, 0.5), (-0.3, -0.2)]


def same_cycle(A: np.ndarray, B: np.ndarray) -> bool:
    """Whether two vertex lists are the same polygon (same cyclic order, any start)."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    return len(A) == len(B) and any(np.allclose(np.roll(A, k, axis=0), B) for k in range(len(A)))


# forms ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ROBOT_NAMES)
@pytest.mark.parametrize("spell", [str.lower, str.upper, str.title, lambda s: f"  {s.upper()} "])
def test_builtin_names_any_case(name, spell):
    spec = parse_robot(spell(name))
    reference = make_robot(name)
    assert spec.name == name and spec.env_kwargs == {} and spec.notes == ()
    assert type(spec.shape) is type(reference)
    if isinstance(reference, Polygon):
        np.testing.assert_array_equal(spec.shape.vertices, reference.vertices)
    else:
        assert spec.shape.semi_axes == reference.semi_axes
    assert type(make_robot(spell(name))) is type(reference)


def test_rectangle_form():
    spec = parse_robot("rectangle:0.9x0.85")
    assert isinstance(spec.shape, Polygon) and spec.name == "rectangle:0.9x0.85"
    assert same_cycle(spec.shape.vertices, [[0.45, 0.425], [-0.45, 0.425], [-0.45, -0.425], [0.45, -0.425]])
    assert same_cycle(parse_robot(" Rectangle : 0.9 X 0.85 ").shape.vertices, spec.shape.vertices)
    assert same_cycle(parse_robot("rectangle:9e-1x8.5e-1").shape.vertices, spec.shape.vertices)


def test_ellipse_form_takes_full_lengths():
    spec = parse_robot("ellipse:0.6x0.3")
    assert isinstance(spec.shape, Ellipse) and spec.shape.semi_axes == (0.3, 0.15)
    assert spec.shape.semi_axes == make_robot("ellipse").semi_axes  # the built-in is ellipse:0.6x0.3
    assert parse_robot("ELLIPSE:1x0.5").shape.semi_axes == (0.5, 0.25)


def test_polygon_form_and_vertices():
    text = "0.5,0.2; -0.3,0.25; -0.3,-0.25; 0.5,-0.2;"
    spec = parse_robot("polygon:" + text)
    assert isinstance(spec.shape, Polygon) and spec.notes == ()
    V = [[0.5, 0.2], [-0.3, 0.25], [-0.3, -0.25], [0.5, -0.2]]
    assert same_cycle(spec.shape.vertices, V)
    assert same_cycle(vertices_robot(text).shape.vertices, V)
    assert same_cycle(vertices_robot(np.array(V)).shape.vertices, V)
    assert same_cycle(vertices_robot(V[::-1]).shape.vertices, V)  # clockwise is fine
    assert parse_robot(Polygon(V)).shape.vertices.shape == (4, 2)


def test_shape_passes_through():
    shape = Ellipse((0.2, 0.1))
    assert parse_robot(shape).shape is shape and make_robot(shape) is shape


def test_spec_is_frozen():
    spec = parse_robot("hexagon")
    assert isinstance(spec, RobotSpec)
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.name = "other"


# hulls ------------------------------------------------------------------------------------------
def brute_force_hull(points: np.ndarray) -> set[tuple[float, float]]:
    """Corners of the convex hull by definition: p is a corner iff some line through p has all
    other points strictly on one side, i.e. p is not in the hull of the others (checked by the
    edge test over all pairs of the other points)."""
    pts = [tuple(p) for p in np.asarray(points, dtype=float)]
    corners = set()
    for p in pts:
        others = [q for q in pts if q != p]
        inside = False
        for a, b, c in itertools.combinations(others, 3):  # p in some triangle of the others
            d = [(v[0] - p[0]) * (w[1] - p[1]) - (v[1] - p[1]) * (w[0] - p[0]) for v, w in ((a, b), (b, c), (c, a))]
            if all(x >= -1e-12 for x in d) or all(x <= 1e-12 for x in d):
                inside = True
                break
        if not inside:
            corners.add(p)
    return corners


def test_l_shape_becomes_its_convex_hull(caplog):
    with caplog.at_level(logging.WARNING, logger="envs.robot_spec"):
        spec = vertices_robot(np.array(L_SHAPE))
    V = spec.shape.vertices
    assert {tuple(v) for v in V} == brute_force_hull(np.array(L_SHAPE))
    assert {tuple(v) for v in V} == {(0.4, -0.2), (0.4, 0.1), (0.0, 0.5), (-0.3, 0.5), (-0.3, -0.2)}
    assert all(tuple(v) in L_SHAPE for v in V)  # every hull vertex is an original vertex
    assert spec.shape.contains(np.array(L_SHAPE), tol=1e-12).all()  # every original vertex is inside
    assert len(spec.notes) == 1 and spec.notes[0].startswith("non-convex polygon (6 vertices")
    assert "convex hull" in caplog.text
    # the support function (hence the certificate) is that of the original points
    d = np.stack([np.cos(np.linspace(0, 2 * math.pi, 64)), np.sin(np.linspace(0, 2 * math.pi, 64))], axis=1)
    np.testing.assert_allclose(spec.shape.support(d), (d @ np.array(L_SHAPE).T).max(axis=1))


def test_duplicate_collinear_and_unordered_vertices(caplog):
    square = [(1, 1), (-1, 1), (-1, -1), (1, -1)]
    with caplog.at_level(logging.INFO, logger="envs.robot_spec"):
        dup = vertices_robot([*square, (1, 1), (0, 1), (-1, 0)])  # a repeat and two edge midpoints
        bowtie = vertices_robot([(1, 1), (-1, -1), (-1, 1), (1, -1)])
    assert same_cycle(dup.shape.vertices, square) and "3 repeated or collinear vertices dropped" in dup.notes[0]
    assert same_cycle(bowtie.shape.vertices, square) and "reordered" in bowtie.notes[0]
    assert "dropped" in caplog.text and "reordered" in caplog.text
    # a corner a hair off its neighbours' line (which Polygon rejects as not strictly convex)
    near = vertices_robot([(1, 1), (0, 1 + 1e-13), (-1, 1), (-1, -1), (1, -1)])
    assert near.shape.vertices.shape == (4, 2)


@settings(max_examples=80, deadline=None)
@given(
    st.floats(0.0, 2 * math.pi),
    st.lists(st.floats(0.05, 1.0), min_size=3, max_size=3),
    st.lists(st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)), max_size=25),
)
def test_accepted_polygon_contains_every_point(theta, radii, cloud):
    # three points around the origin keep it strictly inside; the cloud adds anything else
    ring = [(r * math.cos(theta + k * 2 * math.pi / 3), r * math.sin(theta + k * 2 * math.pi / 3)) for k, r in
            enumerate(radii)]  # fmt: skip
    points = np.array(ring + cloud)
    shape = vertices_robot(points).shape
    assert shape.contains(points, tol=1e-9).all()
    assert shape.contains(np.zeros((1, 2)))[0]
    for v in shape.vertices:  # hull vertices are input points
        assert np.min(np.linalg.norm(points - v, axis=1)) == 0.0


# robot files ------------------------------------------------------------------------------------
TOML = """
name = "office-bot"
[shape]
type = "rectangle"
length = 0.9
width = 0.85
[limits]
v_max = 0.6
omega_max = 1.2
[margins]
region_margin = 0.05
"""

YAML = """
name: arm-bot
shape:
  type: polygon
  vertices: [[0.4, -0.2], [0.4, 0.1], [0.0, 0.1], [0.0, 0.5], [-0.3, 0.5], [-0.3, -0.2]]
limits:
  v_max: 0.4
margins:
  region_margin: 0
  plan_clearance: 0.2
"""


def test_toml_robot_file(tmp_path):
    path = tmp_path / "bot.toml"
    path.write_text(TOML)
    spec = parse_robot(str(path))
    assert spec.name == "office-bot"
    assert spec.env_kwargs == {"v_max": 0.6, "omega_max": 1.2, "region_margin": 0.05}
    assert same_cycle(spec.shape.vertices, parse_robot("rectangle:0.9x0.85").shape.vertices)
    assert parse_robot(path).env_kwargs == spec.env_kwargs  # a Path too
    with pytest.raises(ConfigError, match=r"sets \['omega_max', 'region_margin', 'v_max'\].*parse_robot"):
        make_robot(str(path))  # a shape cannot carry the file's limits


@pytest.mark.parametrize("suffix", [".yaml", ".yml", ".YAML"])
def test_yaml_robot_file(tmp_path, suffix):
    path = tmp_path / f"arm{suffix}"
    path.write_text(YAML)
    spec = parse_robot(str(path))
    assert spec.name == "arm-bot"
    assert spec.env_kwargs == {"v_max": 0.4, "region_margin": 0.0, "plan_clearance": 0.2}
    assert {tuple(v) for v in spec.shape.vertices} == brute_force_hull(np.array(L_SHAPE))
    assert spec.notes and "non-convex" in spec.notes[0]


def test_file_shapes_and_defaults(tmp_path):
    cases = {
        'type = "Ellipse"\nlength = 0.6\nwidth = 0.3': (Ellipse, (0.3, 0.15)),
        'type = "ellipse"': (Ellipse, (0.3, 0.15)),  # no sizes: the built-in
        'type = "hexagon"': (Polygon, make_robot("hexagon").vertices),
        'type = "rectangle"': (Polygon, make_robot("rectangle").vertices),
    }
    for i, (body, (cls, expected)) in enumerate(cases.items()):
        path = tmp_path / f"r{i}.toml"
        path.write_text(f"[shape]\n{body}\n")
        spec = parse_robot(path)
        assert isinstance(spec.shape, cls) and spec.name == f"r{i}" and spec.env_kwargs == {}
        if cls is Ellipse:
            assert spec.shape.semi_axes == expected
        else:
            np.testing.assert_array_equal(spec.shape.vertices, expected)
        assert isinstance(make_robot(path), cls)  # no limits: make_robot takes the file too


# errors -----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ("square", r"unknown robot 'square'; accepted: a built-in name \(rectangle, triangle"),
        ("circle:0.5", "unknown robot 'circle:0.5'"),
        ("", "unknown robot ''"),
        ("rectangle:", "expected LENGTHxWIDTH"),
        ("rectangle:0.9", "expected LENGTHxWIDTH"),
        ("rectangle:0.9x0.85x1", "expected LENGTHxWIDTH"),
        ("rectangle:0x0.85", "the length must be a positive number"),
        ("ellipse:0.6x-0.3", "the width must be a positive number of metres, got -0.3"),
        ("ellipse:0.6x0", "the width must be a positive number"),
        ("polygon:1,1;-1,1", "at least 3 vertices"),
        ("polygon:1,1;-1,1;0", r"vertex 2 '0' is not x,y"),
        ("polygon:1,1;-1,a;0,-1", r"vertex 1 '-1,a' is not x,y"),
        ("polygon:1,1;2,2;3,3;4,4", "span no area"),
        ("polygon:1,1;1,1;1,1", "span no area"),
        ("polygon:1,1;2,1;2,2", r"origin \(0, 0\) must be strictly inside .* outside it"),
        ("polygon:1,0;0,0;0,1;1,1", "strictly inside the polygon .* on its edge"),
        ("polygon:nan,1;-1,1;0,-1", "vertex 0 'nan,1' is not x,y"),
        (3.5, "robot must be a string, a path or a sos_safety Shape"),
        ("missing.toml", "robot file missing.toml does not exist"),
    ],
)
def test_bad_strings(spec, match):
    with pytest.raises(ConfigError, match=match):
        parse_robot(spec)


def test_make_robot_lists_the_forms():
    with pytest.raises(ConfigError) as err:
        make_robot("square")
    assert ROBOT_FORMS in str(err.value) and "\n" not in str(err.value)
    for form in ("rectangle:LxW", "ellipse:LxW", "polygon:x,y;x,y;...", ".toml", ".yaml"):
        assert form in ROBOT_FORMS


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ('nme = "x"\n[shape]\ntype = "hexagon"', r"unknown key nme \(allowed: limits, margins, name, shape\)"),
        ('name = "x"', r"missing the \[shape\] section"),
        ('name = 3\n[shape]\ntype = "hexagon"', "name must be a non-empty string"),
        ("shape = 1", "shape must be a table with a type"),
        ("[shape]\nlength = 1.0", "shape.type must be one of rectangle, ellipse, polygon"),
        ('[shape]\ntype = "blob"', "shape.type must be one of .* got 'blob'"),
        ('[shape]\ntype = "rectangle"\nlength = 0.9', r"shape.width is missing"),
        ('[shape]\ntype = "ellipse"\nwidth = 0.9', r"shape.length is missing"),
        ('[shape]\ntype = "rectangle"\nlength = -0.9\nwidth = 1', r"shape.length must be a finite number > 0 \(m\)"),
        ('[shape]\ntype = "rectangle"\nlength = "0.9"\nwidth = 1', "shape.length must be a finite number"),
        ('[shape]\ntype = "rectangle"\nlength = true\nwidth = 1', "shape.length must be a finite number"),
        ('[shape]\ntype = "rectangle"\nlength = 1\nwidth = 1\nheight = 2', "unknown key shape.height"),
        ('[shape]\ntype = "hexagon"\nlength = 1', "unknown key shape.length"),
        ('[shape]\ntype = "polygon"', "shape.vertices is missing"),
        ('[shape]\ntype = "polygon"\nvertices = [[1, 2], [3]]', r"shape.vertices must be a list of \[x, y\] pairs"),
        ('[shape]\ntype = "polygon"\nvertices = [[1, 1], [2, 1], [2, 2]]', "shape.vertices: the body origin"),
        ('[shape]\ntype = "hexagon"\n[limits]\nv_max = 0', r"limits.v_max must be a finite number > 0 \(m/s\)"),
        ('[shape]\ntype = "hexagon"\n[limits]\nomega = 1', r"unknown key limits.omega \(allowed: omega_max, v_max\)"),
        ('limits = 2\n[shape]\ntype = "hexagon"', "limits must be a table"),
        ('[shape]\ntype = "hexagon"\n[margins]\nregion_margin = -0.1', r"margins.region_margin .* >= 0 \(m\)"),
        ('[shape\ntype = "hexagon"', "not valid TOML"),
    ],
)
def test_bad_toml_files_name_the_key_and_the_file(tmp_path, text, match):
    path = tmp_path / "bot.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match) as err:
        parse_robot(path)
    message = str(err.value)
    assert message.startswith(str(path)) and "\n" not in message


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "must be a table of keys"),
        ("- 1\n- 2", "must be a table of keys"),
        ("shape: {type: rectangle, length: 0.9, width: 0}", "shape.width must be a finite number > 0"),
        ("shape: {type: rectangle, length: 9e-1, width: 1}", "shape.length must be a finite number"),
        ("shape: {type: hexagon}\nlimits: {v_max: .inf}", "limits.v_max must be a finite number"),
        ("shape: [unclosed", "not valid YAML"),
    ],
)
def test_bad_yaml_files(tmp_path, text, match):
    path = tmp_path / "bot.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match) as err:
        parse_robot(str(path))
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_bad_file_suffix(tmp_path):
    from envs.robot_spec import robot_file

    with pytest.raises(ConfigError, match=r"robot files must be \.toml / \.yaml / \.yml"):
        robot_file(tmp_path / "bot.json")


def test_sizes_in_millimetres_get_a_note():
    assert "not millimetres" in parse_robot("rectangle:900x850").notes[0]
    assert "not millimetres" in parse_robot("polygon:900,0;-400,400;-400,-400").notes[0]
    assert parse_robot("rectangle:0.9x0.85").notes == ()
