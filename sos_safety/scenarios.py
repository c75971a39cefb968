"""Random test and benchmark scenarios: a robot inside a random convex free polygon.

Used by the tests and by ``scripts/bench_solver.py`` so that both see the same distribution:
convex regions of 3-16 faces that contain the robot, a share of them with only a few
millimetres of clearance on some faces, and references within 1.5 m and +-1 rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .certificates import support_evaluator
from .geometry import Ellipse, Polygon, Polytope, Pose2D, SemialgebraicSet, Shape
from .geometry3d import Box, Ellipsoid, EllipticCylinder, Pose3D, prism


def named_shapes() -> dict[str, Shape]:
    """The five benchmark robots: the paper's four L-turn shapes and the forest rectangle."""
    return {
        "triangle": Polygon.triangle(),
        "diamond": Polygon.diamond(),
        "hexagon": Polygon.hexagon(),
        "ellipse": Ellipse((0.3, 0.15)),
        "rectangle": Polygon.rectangle(0.63, 0.3),
    }


def superellipse() -> SemialgebraicSet:
    return SemialgebraicSet.superellipse(0.32, 0.16, 4)


@dataclass(frozen=True)
class Scenario:
    region: Polytope
    reference: Pose2D
    tight: bool  # some faces have only millimetres of clearance


def random_region(robot: Shape, rng: np.random.Generator, n_faces: int | None = None, tight: bool = False) -> Polytope:
    """A bounded convex polygon containing ``robot``: each face tangent to the robot's support
    plus a random clearance (a few mm on some faces when ``tight``)."""
    m = int(rng.integers(3, 17)) if n_faces is None else n_faces
    while True:
        angles = np.sort(rng.uniform(0.0, 2.0 * math.pi, m))
        gaps = np.diff(np.concatenate([angles, angles[:1] + 2.0 * math.pi]))
        if gaps.max() < math.pi - 0.05:
            break
    A = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    support = support_evaluator(robot)
    clearance = rng.exponential(0.4, m) + 0.01
    if tight:
        k = rng.integers(1, m + 1)
        idx = rng.choice(m, size=k, replace=False)
        clearance[idx] = rng.uniform(0.001, 0.005, k)
    return Polytope(A, support(A) + clearance)


def random_scenario(robot: Shape, rng: np.random.Generator, tight_fraction: float = 0.3) -> Scenario:
    tight = bool(rng.random() < tight_fraction)
    region = random_region(robot, rng, tight=tight)
    r = 1.5 * math.sqrt(rng.random())
    phi = rng.uniform(-math.pi, math.pi)
    reference = Pose2D(r * math.cos(phi), r * math.sin(phi), rng.uniform(-1.0, 1.0))
    return Scenario(region, reference, tight)


def scenarios(robot: Shape, n: int, seed: int = 0) -> list[Scenario]:
    rng = np.random.default_rng(seed)
    return [random_scenario(robot, rng) for _ in range(n)]


# --------------------------------------------------------------------------------------------
# 3D
# --------------------------------------------------------------------------------------------
def named_shapes_3d() -> dict[str, Shape]:
    """The 3D benchmark robots: a box and an ellipsoid of roughly the forest robot's size."""
    return {"box": Box((0.6, 0.3, 0.2)), "ellipsoid": Ellipsoid((0.3, 0.2, 0.1))}


def random_rotation(rng: np.random.Generator, max_angle: float) -> np.ndarray:
    """A rotation about a uniform random axis by an angle uniform in ``[0, max_angle]``."""
    k = rng.normal(size=3)
    k /= np.linalg.norm(k)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    phi = rng.uniform(0.0, max_angle)
    return np.eye(3) + math.sin(phi) * K + (1.0 - math.cos(phi)) * (K @ K)


def random_region_3d(
    robot: Shape, rng: np.random.Generator, n_faces: int | None = None, tight: bool = False
) -> Polytope:
    """A bounded convex polyhedron of 6-12 faces containing ``robot``: random unit normals that
    surround the origin, each face at the robot's support plus a random clearance."""
    m = int(rng.integers(6, 13)) if n_faces is None else n_faces
    support = support_evaluator(robot)
    while True:
        A = rng.normal(size=(m, 3))
        A /= np.linalg.norm(A, axis=1)[:, None]
        clearance = rng.exponential(0.3, m) + 0.01
        if tight:
            k = rng.integers(1, m + 1)
            idx = rng.choice(m, size=k, replace=False)
            clearance[idx] = rng.uniform(0.001, 0.005, k)
        try:
            return Polytope(A, support(A) + clearance)
        except ValueError:  # normals that leave a direction open: draw again
            continue


@dataclass(frozen=True)
class Scenario3D:
    region: Polytope
    reference: Pose3D
    tight: bool


def random_scenario_3d(robot: Shape, rng: np.random.Generator, tight_fraction: float = 0.3) -> Scenario3D:
    tight = bool(rng.random() < tight_fraction)
    region = random_region_3d(robot, rng, tight=tight)
    d = rng.normal(size=3)
    position = d / np.linalg.norm(d) * 1.0 * rng.random() ** (1.0 / 3.0)
    return Scenario3D(region, Pose3D(position, random_rotation(rng, 1.0)), tight)


def scenarios_3d(robot: Shape, n: int, seed: int = 0) -> list[Scenario3D]:
    rng = np.random.default_rng(seed)
    return [random_scenario_3d(robot, rng) for _ in range(n)]


def extrude(robot: Shape, height: float = 0.2) -> Shape:
    """The planar shape extruded along z (a prism, or an elliptic cylinder for an ellipse)."""
    if isinstance(robot, Polygon):
        return prism(robot.vertices, height)
    if isinstance(robot, Ellipse):
        return EllipticCylinder(robot.semi_axes, height)
    raise TypeError(f"cannot extrude a {type(robot).__name__}")


def extrude_region(region: Polytope, z_clearance: float, height: float = 0.2) -> Polytope:
    """The planar region as a 3D polyhedron: its faces as vertical planes, plus a floor and a
    ceiling ``z_clearance`` beyond a robot of ``height``."""
    A = np.vstack([np.column_stack([region.A, np.zeros(region.n_faces)]), [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]])
    b = np.concatenate([region.b, [height / 2.0 + z_clearance] * 2])
    return Polytope(A, b)
