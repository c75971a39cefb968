"""Robots brought by users: a footprint from a short string or a robot file, with its limits.

Accepted forms (:data:`ROBOT_FORMS`, parsed by :func:`parse_robot`):

* a built-in name of :data:`envs.robots.ROBOT_NAMES`, in any case (``"Rectangle"``, ``" ELLIPSE "``);
* ``rectangle:LxW``: an axis-aligned rectangle centred on the body origin, ``L`` metres along
  the body ``x`` axis (forward) and ``W`` along ``y``, e.g. ``rectangle:0.9x0.85``;
* ``ellipse:LxW``: the axis-aligned ellipse of **full** axis lengths ``L`` (along ``x``) by
  ``W`` (along ``y``), as for the rectangle, so its semi-axes are ``(L/2, W/2)``; the built-in
  ``"ellipse"`` (semi-axes ``(0.3, 0.15)``) is ``ellipse:0.6x0.3``;
* ``polygon:x,y;x,y;...``: body-frame vertices in metres; the body origin (the point whose pose
  the controller tracks) must lie strictly inside;
* the path of a robot file, ``.toml`` or ``.yaml`` / ``.yml``::

      name = "office-bot"      # optional label for reports (default: the file name's stem)
      [shape]                  # required
      type = "rectangle"       # rectangle | ellipse | polygon | a built-in name
      length = 0.9             # m, along the body x axis (rectangle, ellipse: full lengths)
      width = 0.85             # m, along the body y axis
      # vertices = [[x, y], ...]  (polygon, m, body frame)
      [limits]                 # optional
      v_max = 0.6              # m/s
      omega_max = 1.2          # rad/s
      [margins]                # optional
      region_margin = 0.05     # m, kept between the robot and the free region's faces
      plan_clearance = 0.1     # m, kept by the global planner

  ``type = "rectangle"`` or ``"ellipse"`` without ``length`` and ``width`` is the built-in shape
  of that name. The YAML file has the same keys (``shape:``, ``limits:``, ``margins:`` mappings).
  Unknown keys, wrong types, missing fields and non-positive sizes are a
  :class:`~sos_safety.ConfigError` naming the key and the file.

A polygon that is not convex (an L-shaped robot, say), or whose vertices repeat, lie on an edge,
or are not in boundary order, is replaced by its convex hull, with a note. For the controller
this is **exact**, not an approximation: a set lies inside a convex free region if and only if
its convex hull does (the region contains a set exactly when it contains every convex
combination of its points), and both have the same support function, so the containment
certificate of the hull is that of the true outline. In the simulator the body becomes the hull
too, which can only make contacts count earlier (conservatively).
"""

from __future__ import annotations

import logging
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sos_safety import ConfigError, Ellipse, Polygon, Shape
from sos_safety.exceptions import GeometryError

from .robots import ROBOT_NAMES, builtin_robot

logger = logging.getLogger(__name__)

#: The accepted robot forms, one line, for ``--help`` and error messages.
ROBOT_FORMS = (
    f"a built-in name ({', '.join(ROBOT_NAMES)}; any case); rectangle:LxW or ellipse:LxW (full length L "
    "along the body x axis by width W, metres, e.g. rectangle:0.9x0.85); polygon:x,y;x,y;... (body-frame "
    "vertices, metres, the origin strictly inside; a non-convex outline becomes its convex hull); or a robot "
    "file .toml / .yaml / .yml (shape, limits, margins)"
)

#: Suffixes read as robot files.
ROBOT_FILE_SUFFIXES = (".toml", ".yaml", ".yml")
#: Parametric shape kinds (``kind:...`` strings and a file's ``shape.type``).
_KINDS = ("rectangle", "ellipse", "polygon")
#: The optional sections of a robot file: section -> {key (an env argument): unit}.
_FILE_SECTIONS: dict[str, dict[str, str]] = {
    "limits": {"v_max": "m/s", "omega_max": "rad/s"},
    "margins": {"region_margin": "m", "plan_clearance": "m"},
}
#: Margins may be zero; limits must be positive.
_ZERO_ALLOWED = frozenset(_FILE_SECTIONS["margins"])
#: A robot reaching farther than this from its origin (m) is probably given in millimetres: say so.
_LARGE_ROBOT = 10.0
#: Vertices closer than this (relative to the robot's size) to the line of their neighbours are
#: dropped from a hull: the polygon check rejects such a corner as not strictly convex.
_COLLINEAR_TOL = 1e-9


@dataclass(frozen=True)
class RobotSpec:
    """A user's robot.

    Attributes:
        shape: the footprint as a :class:`sos_safety.Shape` (body frame, metres).
        name: a label for reports (the built-in name, the form as given, or the file's ``name``).
        env_kwargs: env constructor arguments from a robot file (``v_max``, ``omega_max``,
            ``region_margin``, ``plan_clearance``); empty for the other forms.
        notes: what was changed on the way (e.g. a non-convex polygon replaced by its hull).
    """

    shape: Shape
    name: str
    env_kwargs: dict[str, float] = field(default_factory=dict)
    notes: tuple[str, ...] = ()


def parse_robot(spec: str | Path | Shape) -> RobotSpec:
    """The robot of ``spec``: a shape itself, or one of the forms of :data:`ROBOT_FORMS`.

    Raises :class:`~sos_safety.ConfigError` with one line saying what is wrong and which forms
    are accepted.
    """
    if isinstance(spec, Shape):
        return RobotSpec(spec, type(spec).__name__.lower())
    if isinstance(spec, Path):
        return robot_file(spec)
    if not isinstance(spec, str):
        raise ConfigError(
            f"robot must be a string, a path or a sos_safety Shape, got {spec!r}; accepted: {ROBOT_FORMS}"
        )
    text = spec.strip()
    lowered = text.lower()
    if lowered in ROBOT_NAMES:
        return RobotSpec(builtin_robot(lowered), lowered)
    kind, sep, rest = text.partition(":")
    if sep and kind.strip().lower() in _KINDS:
        kind = kind.strip().lower()
        name = f"{kind}:{rest.strip()}"
        if kind == "polygon":
            return vertices_robot(rest, name=name, what=f"robot {spec!r}")
        length, width = _parse_size(rest, f"robot {spec!r}")
        return RobotSpec(_sized_shape(kind, length, width), name, notes=_size_notes(kind, length, width))
    if lowered.endswith(ROBOT_FILE_SUFFIXES):
        return robot_file(Path(text))
    raise ConfigError(f"unknown robot {spec!r}; accepted: {ROBOT_FORMS}")


def vertices_robot(
    vertices: str | np.ndarray | Any, *, name: str | None = None, what: str = "robot vertices"
) -> RobotSpec:
    """The polygon robot of ``vertices``: a string ``"x,y;x,y;..."`` (as for ``--robot-vertices``)
    or an array ``(n, 2)``, in metres in the body frame.

    The robot is the convex hull of the points (see the module docstring: exact for the
    controller); anything the hull changed is logged and listed in :attr:`RobotSpec.notes`.
    Fewer than 3 non-collinear points, or an origin not strictly inside the hull, is a
    :class:`~sos_safety.ConfigError`.
    """
    if isinstance(vertices, str):
        points = _parse_vertices(vertices, what)
        label = name or f"polygon:{vertices.strip()}"
    else:
        try:
            points = np.asarray(vertices, dtype=float)
        except (TypeError, ValueError) as err:
            raise ConfigError(f"{what} must be numbers, got {vertices!r}") from err
        if points.ndim != 2 or points.shape[1] != 2:
            raise ConfigError(f"{what} must be a list of (x, y) pairs, got an array of shape {points.shape}")
        label = name or f"polygon ({len(points)} vertices)"
    shape, notes = hull_polygon(points, what)
    return RobotSpec(shape, label, notes=notes)


def hull_polygon(points: np.ndarray, what: str = "robot vertices") -> tuple[Polygon, tuple[str, ...]]:
    """The convex hull of ``points`` ``(n, 2)`` as a :class:`~sos_safety.Polygon`, and notes on
    what it changed (non-convex outline, dropped repeated or collinear vertices, reordering)."""
    from scipy.spatial import ConvexHull, QhullError

    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 2 or not np.all(np.isfinite(P)):
        raise ConfigError(f"{what} must be finite (x, y) pairs")
    if len(P) < 3:
        raise ConfigError(f"{what}: a polygon needs at least 3 vertices, got {len(P)}")
    scale = max(float(np.abs(P).max()), 1e-300)
    try:
        hull = ConvexHull(P)
    except QhullError as err:
        raise ConfigError(f"{what}: the points span no area (fewer than 3 non-collinear vertices)") from err
    idx = _drop_flat_corners(P, list(hull.vertices), scale)  # counter-clockwise in 2-D
    V = P[idx]
    if abs(_area(V)) <= 1e-12 * scale**2:
        raise ConfigError(f"{what}: the points span no area (fewer than 3 non-collinear vertices)")
    # The origin strictly inside: every edge line keeps it at a positive distance.
    edges = np.roll(V, -1, axis=0) - V
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1) / np.linalg.norm(edges, axis=1)[:, None]
    depth = float(np.min(np.einsum("ij,ij->i", normals, V)))  # distance of the origin to the nearest edge
    if depth <= _COLLINEAR_TOL * scale:
        raise ConfigError(
            f"{what}: the body origin (0, 0) must be strictly inside the polygon (it is "
            f"{'on its edge' if depth > -_COLLINEAR_TOL * scale else 'outside it'}): give the vertices relative "
            "to the robot's reference point, e.g. its rotation centre"
        )
    try:
        polygon = Polygon(V)
    except GeometryError as err:
        raise ConfigError(f"{what}: {err}") from err
    notes = _hull_notes(P, V, idx, normals, scale)
    # A changed outline is worth a warning; dropped repeats or a new vertex order only an info.
    for note in notes:
        (logger.warning if note.startswith("non-convex") else logger.info)("%s: %s", what, note)
    if polygon.radius > _LARGE_ROBOT:
        note = f"the polygon reaches {polygon.radius:g} m from its origin: vertices are metres (not millimetres)"
        logger.warning("%s: %s", what, note)
        notes += (note,)
    return polygon, notes


def robot_file(path: str | Path) -> RobotSpec:
    """The robot of a ``.toml`` or ``.yaml`` / ``.yml`` file (schema in the module docstring)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in ROBOT_FILE_SUFFIXES:
        raise ConfigError(f"robot files must be {' / '.join(ROBOT_FILE_SUFFIXES)}, got {path}")
    if not path.is_file():
        raise ConfigError(f"robot file {path} does not exist")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"cannot read robot file {path}: {err}") from err
    if suffix == ".toml":
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"{path}: not valid TOML: {_one_line(err)}") from err
    else:
        import yaml

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as err:
            raise ConfigError(f"{path}: not valid YAML: {_one_line(err)}") from err
    return _robot_from_mapping(data, path)


# ----------------------------------------------------------------------------------------------
def _robot_from_mapping(data: Any, path: Path) -> RobotSpec:
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: a robot file must be a table of keys (shape, limits, margins), got {data!r}")
    _check_keys(data, {"name", "shape", *_FILE_SECTIONS}, "", path)
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not name.strip():
        raise ConfigError(f"{path}: name must be a non-empty string, got {name!r}")
    if "shape" not in data:
        raise ConfigError(
            f"{path}: missing the [shape] section (type = rectangle | ellipse | polygon | a built-in name)"
        )
    shape, notes = _shape_from_mapping(data["shape"], path)
    env_kwargs: dict[str, float] = {}
    for section, keys in _FILE_SECTIONS.items():
        values = data.get(section, {})
        if not isinstance(values, Mapping):
            raise ConfigError(f"{path}: {section} must be a table of {', '.join(keys)}, got {values!r}")
        _check_keys(values, set(keys), f"{section}.", path)
        for key, value in values.items():
            env_kwargs[key] = _number(value, f"{section}.{key}", keys[key], path, allow_zero=key in _ZERO_ALLOWED)
    return RobotSpec(shape, name.strip(), env_kwargs, notes)


def _shape_from_mapping(data: Any, path: Path) -> tuple[Shape, tuple[str, ...]]:
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: shape must be a table with a type, got {data!r}")
    kind = data.get("type")
    if not isinstance(kind, str):
        raise ConfigError(
            f"{path}: shape.type must be one of rectangle, ellipse, polygon, {', '.join(ROBOT_NAMES)}, got {kind!r}"
        )
    kind = kind.strip().lower()
    if kind == "polygon":
        _check_keys(data, {"type", "vertices"}, "shape.", path)
        if "vertices" not in data:
            raise ConfigError(f"{path}: shape.vertices is missing (a list of [x, y] pairs, m)")
        raw = data["vertices"]
        ok = isinstance(raw, list) and all(
            isinstance(v, list) and len(v) == 2 and all(_is_number(c) for c in v) for v in raw
        )
        if not ok:
            raise ConfigError(f"{path}: shape.vertices must be a list of [x, y] pairs of numbers (m), got {raw!r}")
        return hull_polygon(np.array(raw, dtype=float), f"{path}: shape.vertices")
    if kind in ("rectangle", "ellipse"):
        _check_keys(data, {"type", "length", "width"}, "shape.", path)
        given = [k for k in ("length", "width") if k in data]
        if not given:
            return builtin_robot(kind), ()
        if len(given) == 1:
            missing = "width" if given == ["length"] else "length"
            raise ConfigError(f"{path}: shape.{missing} is missing (a {kind} needs both length and width, m)")
        length = _number(data["length"], "shape.length", "m", path)
        width = _number(data["width"], "shape.width", "m", path)
        return _sized_shape(kind, length, width), _size_notes(kind, length, width)
    if kind in ROBOT_NAMES:
        _check_keys(data, {"type"}, "shape.", path)
        return builtin_robot(kind), ()
    raise ConfigError(
        f"{path}: shape.type must be one of rectangle, ellipse, polygon, {', '.join(ROBOT_NAMES)}, got {data['type']!r}"
    )


def _sized_shape(kind: str, length: float, width: float) -> Shape:
    if kind == "rectangle":
        return Polygon.rectangle(length, width)
    return Ellipse((0.5 * length, 0.5 * width))  # full lengths -> semi-axes


def _size_notes(kind: str, length: float, width: float) -> tuple[str, ...]:
    if math.hypot(length, width) <= 2.0 * _LARGE_ROBOT:
        return ()
    note = f"the {kind} is {length:g} m x {width:g} m: sizes are metres (not millimetres)"
    logger.warning(note)
    return (note,)


_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def _parse_size(text: str, what: str) -> tuple[float, float]:
    """``"LxW"`` (spaces allowed, ``x`` or ``X``) as two positive numbers."""
    match = re.fullmatch(rf"\s*({_NUMBER})\s*[xX]\s*({_NUMBER})\s*", text)
    if match is None:
        raise ConfigError(f"{what}: expected LENGTHxWIDTH in metres, e.g. rectangle:0.9x0.85")
    length, width = (float(v) for v in match.groups())
    for key, value in (("length", length), ("width", width)):
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(f"{what}: the {key} must be a positive number of metres, got {value:g}")
    return length, width


def _parse_vertices(text: str, what: str) -> np.ndarray:
    """``"x,y;x,y;..."`` as an array ``(n, 2)`` (a trailing ``;`` and spaces allowed)."""
    pairs = [p for p in (s.strip() for s in text.strip().split(";")) if p]
    points = []
    for i, pair in enumerate(pairs):
        parts = [s.strip() for s in pair.split(",")]
        try:
            xy = [float(s) for s in parts]
        except ValueError:
            xy = []
        if len(xy) != 2 or not all(math.isfinite(v) for v in xy):
            raise ConfigError(f"{what}: vertex {i} {pair!r} is not x,y in metres (expected x,y;x,y;...)")
        points.append(xy)
    if len(points) < 3:
        raise ConfigError(f"{what}: a polygon needs at least 3 vertices x,y;x,y;x,y, got {len(points)}")
    return np.array(points)


def _drop_flat_corners(P: np.ndarray, idx: list[int], scale: float) -> list[int]:
    """Remove hull vertices (counter-clockwise indices into ``P``) that (numerically) repeat their
    predecessor or lie on the line of their neighbours, which :class:`~sos_safety.Polygon`
    rejects. What the polygon loses lies within ``1e-9`` of the robot's size of it: below a
    nanometre for a metre-sized robot."""
    changed = True
    while changed and len(idx) > 3:
        changed = False
        for k in range(len(idx)):
            a, b, c = P[idx[k - 1]], P[idx[k]], P[idx[(k + 1) % len(idx)]]
            e1, e2 = b - a, c - b
            cross = e1[0] * e2[1] - e1[1] * e2[0]
            l1, l2 = np.linalg.norm(e1), np.linalg.norm(e2)
            if l1 <= _COLLINEAR_TOL * scale or cross <= _COLLINEAR_TOL * l1 * l2:
                del idx[k]
                changed = True
                break
    return idx


def _hull_notes(P: np.ndarray, V: np.ndarray, idx: list[int], normals: np.ndarray, scale: float) -> tuple[str, ...]:
    """What the hull changed: points strictly inside it (non-convex), points on its boundary that
    are not corners (repeated or collinear), or corners given out of boundary order."""
    offsets = np.einsum("ij,ij->i", normals, V)
    slack = (offsets[None, :] - P @ normals.T).min(axis=1)  # distance inside, 0 on the boundary
    interior = int(np.sum(slack > 1e-7 * scale))
    if interior:
        return (
            f"non-convex polygon ({len(P)} vertices, {interior} of them strictly inside the hull) replaced by its "
            f"convex hull ({len(V)} vertices): exact for the containment certificate",
        )
    if len(P) > len(V):
        return (f"{len(P) - len(V)} repeated or collinear vertices dropped ({len(V)} corners left)",)
    # Every point is a corner: check the given cyclic order (either direction).
    order = np.asarray(idx)
    start = int(np.argmin(order))
    rolled = np.roll(order, -start).tolist()
    if rolled not in (list(range(len(P))), [0, *range(len(P) - 1, 0, -1)]):
        return ("vertices were not in boundary order: reordered along the convex hull",)
    return ()


def _area(V: np.ndarray) -> float:
    x, y = V[:, 0], V[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _check_keys(data: Mapping, allowed: set[str], prefix: str, path: Path) -> None:
    unknown = sorted(str(k) for k in data if k not in allowed)
    if unknown:
        raise ConfigError(f"{path}: unknown key {prefix}{unknown[0]} (allowed: {', '.join(sorted(allowed))})")


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _number(value: Any, key: str, unit: str, path: Path, *, allow_zero: bool = False) -> float:
    if not _is_number(value) or not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ConfigError(f"{path}: {key} must be a finite number {bound} ({unit}), got {value!r}")
    return float(value)


def _one_line(err: Exception) -> str:
    return " ".join(str(err).split())
