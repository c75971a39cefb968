"""Robot shapes by name, and their PyBullet collision geometry.

The names are those of the paper's experiments; any :class:`sos_safety.Shape` is accepted too,
and so are the user forms of :mod:`envs.robot_spec` (``rectangle:0.9x0.85``, ``polygon:...``).
In PyBullet the robot is a thin vertical prism over its footprint: the polygon itself, or for
an ellipse or a general semialgebraic set, the polygon of its supporting lines on
``n_directions`` directions. That polygon *contains* the true shape, so PyBullet reports contact
no later than the true body would touch (at most ``radius * (1 / cos(pi / n) - 1)`` early,
1.3 mm for the 0.3 m ellipse with 24 directions); Bullet's 1 mm convex margin on the mesh adds
to that. Collisions are therefore counted conservatively.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from sos_safety import ConfigError, Ellipse, Polygon, Shape
from sos_safety.certificates import support_evaluator
from sos_safety.geometry import halfplane_vertices

#: The shapes available by name (the paper's L-turn robots and the forest rectangle).
ROBOT_NAMES = ("rectangle", "triangle", "diamond", "hexagon", "ellipse")

_BUILTIN = {
    "rectangle": lambda: Polygon.rectangle(0.63, 0.3),
    "triangle": Polygon.triangle,
    "diamond": Polygon.diamond,
    "hexagon": Polygon.hexagon,
    "ellipse": lambda: Ellipse((0.3, 0.15)),  # semi-axes: 0.6 m x 0.3 m overall
}


def builtin_robot(name: str) -> Shape:
    """A fresh shape for ``name``, one of :data:`ROBOT_NAMES` (exact, lower case)."""
    return _BUILTIN[name]()


def make_robot(robot: str | Path | Shape) -> Shape:
    """The sos_safety shape for ``robot``: a shape itself (returned as is), or any form of
    :data:`envs.robot_spec.ROBOT_FORMS` (a built-in name in any case, ``rectangle:LxW``,
    ``ellipse:LxW``, ``polygon:x,y;...``), parsed by :func:`envs.robot_spec.parse_robot`.

    A robot file is accepted only when it sets no limits or margins: those are env arguments
    that a shape cannot carry, so ``parse_robot(path)`` and its ``env_kwargs`` are the way to
    use them (dropping them here silently would run the robot with other limits than its file's).
    Raises :class:`~sos_safety.ConfigError` otherwise.
    """
    if isinstance(robot, Shape):
        return robot
    from .robot_spec import parse_robot  # local import: robot_spec builds on this module

    spec = parse_robot(robot)
    if spec.env_kwargs:
        raise ConfigError(
            f"robot file {robot} sets {sorted(spec.env_kwargs)}, which a shape cannot carry: use "
            "envs.robot_spec.parse_robot(path) and pass robot=spec.shape with **spec.env_kwargs"
        )
    return spec.shape


def footprint_polygon(robot: Shape, n_directions: int = 24) -> np.ndarray:
    """Vertices ``(K, 2)``, counter-clockwise, of a convex polygon that contains ``robot``."""
    if isinstance(robot, Polygon):
        return robot.vertices.copy()
    phi = np.arange(n_directions) * (2.0 * math.pi / n_directions)
    G = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    return halfplane_vertices(G, np.asarray(support_evaluator(robot)(G), dtype=float), "footprint polygon")


def inscribed_radius(robot: Shape) -> float:
    """Radius of the largest disk about the body origin inside the shape (for point planning)."""
    if isinstance(robot, Polygon):
        return float(max(robot.offsets.min(), 0.0))
    if isinstance(robot, Ellipse):
        return float(min(robot.semi_axes))
    pts = robot.boundary(720)
    return float(np.hypot(pts[:, 0], pts[:, 1]).min())


def prism_vertices(robot: Shape, z_min: float, z_max: float) -> list[list[float]]:
    """The prism over :func:`footprint_polygon` between heights ``z_min`` and ``z_max`` (body frame)."""
    V = footprint_polygon(robot)
    return [[float(x), float(y), z] for z in (z_min, z_max) for x, y in V]


def densify(vertices: np.ndarray, per_edge: int = 20) -> np.ndarray:
    """Points ``per_edge`` to an edge along the closed polygon ``vertices`` (for distance checks
    that must see the edges, not only the corners)."""
    V = np.asarray(vertices, dtype=float)
    E = np.roll(V, -1, axis=0) - V
    t = np.linspace(0.0, 1.0, max(int(per_edge), 2), endpoint=False)
    return (V[:, None, :] + t[None, :, None] * E[:, None, :]).reshape(-1, 2)
