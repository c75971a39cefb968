"""PointMemory3D: every return it was given is still represented (within the voxel's diagonal of
a kept one) until it ages out or leaves reach, and queries are the world points in the body frame."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.point_memory3d import PointMemory3D
from sos_safety import Pose3D, se3_exp


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.005, 0.1))
def test_every_return_is_covered_by_a_kept_one(seed, voxel):
    rng = np.random.default_rng(seed)
    mem = PointMemory3D(voxel=voxel, max_age=10.0, keep_radius=100.0)
    given_points = []
    for t in range(5):
        pts = rng.normal(size=(300, 3)) * rng.uniform(0.05, 2.0)
        mem.add(pts, np.full(len(pts), 0.01), float(t), np.zeros(3))
        given_points.append(pts)
    allp = np.vstack(given_points)
    d = np.linalg.norm(allp[:, None, :] - mem.points[None], axis=2).min(axis=1)
    assert d.max() <= mem.diagonal + 1e-12
    # kept points are given points, one per voxel
    assert np.isin(mem.points.view([("", float)] * 3), allp.view([("", float)] * 3)).all()
    keys = np.floor(mem.points / voxel).astype(np.int64)
    assert len(np.unique(keys, axis=0)) == len(mem)


def test_age_reach_and_query_frame():
    mem = PointMemory3D(voxel=0.02, max_age=1.0, keep_radius=5.0)
    mem.add(np.array([[1.0, 0.0, 0.0], [7.0, 0.0, 0.0]]), np.array([0.01, 0.01]), 0.0, np.zeros(3))
    assert len(mem) == 1  # the far one is out of reach
    mem.add(np.array([[0.0, 2.0, 0.0]]), np.array([0.02]), 0.5, np.zeros(3))
    assert len(mem) == 2
    mem.add(np.zeros((0, 3)), np.zeros(0), 1.4, np.zeros(3))
    assert len(mem) == 1 and np.allclose(mem.points, [[0.0, 2.0, 0.0]])  # the first aged out
    pose = se3_exp([0.3, -0.2, 0.5, 1.0, 0.5, -0.2], 1.0)
    body, spacing = mem.query(pose)
    assert np.allclose(pose.transform(body), mem.points)
    assert np.allclose(spacing, 0.02 + 2 * mem.diagonal)
    assert isinstance(pose, Pose3D)
