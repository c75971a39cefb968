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
