"""The compiled polyline queries against the numpy code they replaced, and against geometry.

Truths: ``_project_numpy`` / ``_near_numpy`` below are ``Polyline.project`` and ``Polyline.near``
as they were in numpy (verbatim but for taking the polyline as an argument); the compiled ones
must return the same floats and booleans. Independently, the projection must be the nearest of
densely sampled path points (to the sampling step), and ``near`` must agree with the exact
distance of every point to the path beyond ``s_from``, away from the radius.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs.polyline import Polyline


def _project_numpy(line: Polyline, point: np.ndarray) -> tuple[float, float]:
    rx, ry = point[0] - line._a[:, 0], point[1] - line._a[:, 1]
    t = np.minimum(np.maximum((rx * line._ab[:, 0] + ry * line._ab[:, 1]) / line._L2, 0.0), 1.0)
    d2 = (rx - t * line._ab[:, 0]) ** 2 + (ry - t * line._ab[:, 1]) ** 2
    k = int(np.argmin(d2))
    return float(line._cum[k] + t[k] * line._seg[k]), math.sqrt(d2[k])


def _near_numpy(line: Polyline, points: np.ndarray, radius: float, s_from: float = 0.0) -> bool:
    if len(points) == 0:
        return False
    k = line.segment_at(s_from)
    a, ab, L2 = line._a[k:], line._ab[k:], line._L2[k:]
    t_min = np.zeros(len(a))
    t_min[0] = min(max((s_from - line._cum[k]) / line._seg[k], 0.0), 1.0)
    lo = np.minimum(a.min(axis=0), line.points[-1]) - radius
    hi = np.maximum(a.max(axis=0), line.points[-1]) + radius
    points = points[
        (points[:, 0] >= lo[0]) & (points[:, 0] <= hi[0]) & (points[:, 1] >= lo[1]) & (points[:, 1] <= hi[1])
    ]
    if len(points) == 0:
        return False
    rx = points[:, :1] - a[:, 0]
    ry = points[:, 1:] - a[:, 1]
    t = np.minimum(np.maximum((rx * ab[:, 0] + ry * ab[:, 1]) / L2, t_min), 1.0)
    return bool(np.any((rx - t * ab[:, 0]) ** 2 + (ry - t * ab[:, 1]) ** 2 < radius * radius))


def _random_line(rng: np.random.Generator) -> Polyline:
    P = rng.normal(size=(int(rng.integers(2, 9)), 2)) * 3
    if rng.random() < 0.2:  # a repeated point (a zero-length segment)
        P[1] = P[0]
    return Polyline(P)


@pytest.mark.parametrize("seed", range(3))
def test_compiled_queries_equal_the_numpy_code(seed):
    rng = np.random.default_rng(seed)
    for _ in range(400):
        line = _random_line(rng)
        for _ in range(4):
            q = rng.normal(size=2) * 4
            assert line.project(q) == _project_numpy(line, q)
            on = line.point_at(rng.uniform(0, line.length))[0]  # on the path: distance 0 or rounding
            assert line.project(on) == _project_numpy(line, on)
            pts = rng.normal(size=(int(rng.integers(0, 60)), 2)) * 3
            r, s = float(rng.uniform(0, 1.5)), float(rng.uniform(-1, line.length + 1))
            assert line.near(pts, r, s) == _near_numpy(line, pts, r, s)


def test_queries_agree_with_sampled_geometry():
    rng = np.random.default_rng(7)
    for _ in range(100):
        line = _random_line(rng)
        s_grid = np.linspace(0.0, line.length, 4001)
        samples = np.array([line.point_at(s)[0] for s in s_grid])
        step = line.length / 4000
        q = rng.normal(size=2) * 4
        s, dist = line.project(q)
        d_all = np.hypot(*(samples - q).T)
        assert dist <= d_all.min() + 1e-12 and dist >= d_all.min() - step
        assert abs(math.dist(line.point_at(s)[0], q) - dist) < 1e-9
        s_from = float(rng.uniform(0, line.length))
        beyond = samples[s_grid >= s_from]
        pts = rng.normal(size=(20, 2)) * 3
        d_pts = np.hypot(*(pts[:, None, :] - beyond[None]).transpose(2, 0, 1)).min(axis=1)
        r = float(rng.uniform(0.2, 1.5))
        if np.all(np.abs(d_pts - r) > step):  # decided away from the radius
            assert line.near(pts, r, s_from) == bool(np.any(d_pts < r))
