"""WorldMap3D's clearances against brute force: dense samples of the box, the closed-form
distances of a point to a sphere and to a finite cylinder (side and caps)."""

from __future__ import annotations

import numpy as np
import pytest

from envs.world_map3d import WorldMap3D
from sos_safety import GeometryError


def point_cylinder_signed(p: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Signed distance of points ``(N, 3)`` to the finite cylinder ``(x, y, r, z0, z1)``."""
    radial = np.hypot(p[:, 0] - c[0], p[:, 1] - c[1]) - c[2]
    axial = np.maximum(c[3] - p[:, 2], p[:, 2] - c[4])
    outside = np.hypot(np.maximum(radial, 0.0), np.maximum(axial, 0.0))
    return np.where((radial <= 0) & (axial <= 0), np.maximum(radial, axial), outside)


def test_point_clearance_is_the_exact_signed_distance():
    rng = np.random.default_rng(0)
    cyl = np.array([[3.0, 2.0, 0.4, 0.5, 2.5]])
    sph = np.array([[6.0, 2.0, 1.5, 0.6]])
    w = WorldMap3D([[0, 0, 0], [10, 4, 3]], cylinders=cyl, spheres=sph)
    P = rng.uniform([0.2, 0.2, 0.2], [9.8, 3.8, 2.8], size=(4000, 3))
    truth = np.minimum.reduce(
        [
            point_cylinder_signed(P, cyl[0]),
            np.linalg.norm(P - sph[0, :3], axis=1) - sph[0, 3],
            np.minimum(P, np.array([10, 4, 3]) - P).min(axis=1),
        ]
    )
    assert np.allclose(w.point_clearance(P), truth, atol=1e-12)


def test_box_clearance_against_dense_box_samples():
    rng = np.random.default_rng(1)
    cylinders = [[3.0, 2.0, 0.3, 0.0, 1.2], [7.0, 1.0, 0.2, 1.0, 3.0]]
    w = WorldMap3D([[0, 0, 0], [10, 4, 3]], cylinders=cylinders, spheres=[[5, 3, 2, 0.4]])
    half = np.array([0.25, 0.25, 0.075])
    g = np.linspace(-1, 1, 21)
    grid = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) * half  # dense box samples
    step = np.linalg.norm(2 * half / 20) / 2  # covering radius of the samples
    for _ in range(200):
        c = rng.uniform([0.5, 0.5, 0.3], [9.5, 3.5, 2.7])
        got = w.box_clearance([c], half)[0]
        sampled = w.point_clearance(c + grid).min()
        if got > 0:
            assert sampled - step - 1e-12 <= got <= sampled + 1e-12
        else:
            assert sampled <= step + 1e-12  # the box overlaps: some sample is within reach


def test_bad_maps_raise():
    with pytest.raises(GeometryError, match="bounds"):
        WorldMap3D([[0, 0, 0], [0, 1, 1]])
    with pytest.raises(GeometryError, match="cylinders"):
        WorldMap3D([[0, 0, 0], [1, 1, 1]], cylinders=[[0.5, 0.5, 0.1, 1.0, 0.5]])
    with pytest.raises(GeometryError, match="shape"):
        WorldMap3D([[0, 0, 0], [1, 1, 1]], spheres=[[0.5, 0.5, 0.1]])
