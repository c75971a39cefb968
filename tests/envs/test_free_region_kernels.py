"""The compiled free-region kernels (``envs.free_region_kernels``) against the numpy reference.

``test_free_region_fast.py`` holds the extractor to the frozen earlier code on random scans; these
add the cases the kernels treat specially: numpy's product roundings themselves, scans of 0 to 3
points (numpy computes one-point products by other BLAS calls), mirror-symmetric scans whose sort
keys tie (the order of ties is numpy's), points on a grid (duplicates, collinear points), real
scans captured from the forest env, and the numpy path the extractor keeps.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import envs  # noqa: F401
from envs import free_region_kernels as kernels
from envs.free_region import FreeRegionExtractor
from envs.robots import make_robot
from sos_safety import Pose2D, SemialgebraicSet

from . import free_region_reference as reference

ROBOT_NAMES = ("rectangle", "triangle", "diamond", "hexagon", "ellipse", "superellipse")
KW = dict(margin=0.03, noise_floor=0.01, beam_spacing=2 * math.pi / 360, max_range=5.0, seed_length=1.5, box_margin=2.0)


def _robot(name):
    return SemialgebraicSet.superellipse(0.32, 0.16, 4) if name == "superellipse" else make_robot(name)


def _pair(name, **kw):
    robot = _robot(name)
    options = {**KW, **kw}
    return FreeRegionExtractor(robot, **options), reference.FreeRegionExtractor(robot, **options)


def _assert_same_build(fast, truth, args, where=""):
    got, want = fast.build(*args), truth.build(*args)
    np.testing.assert_array_equal(got[0].A, want[0].A, err_msg=where)
    np.testing.assert_array_equal(got[0].b, want[0].b, err_msg=where)
    assert got[1:] == want[1:], where


def _assert_same_extract(fast, truth, args, where=""):
    got, want = fast.extract(*args), truth.extract(*args)
    np.testing.assert_array_equal(got.region.A, want.region.A, err_msg=where)
    np.testing.assert_array_equal(got.region.b, want.region.b, err_msg=where)
    assert (got.status, got.seed_length, got.n_points, got.footprint_margin) == (
        want.status, want.seed_length, want.n_points, want.footprint_margin,
    ), where  # fmt: skip
    return got.status


def _fast_path():
    if kernels.MODES is None:  # the extractor then runs its numpy code: still equal, nothing compiled to test
        pytest.skip("numpy's product roundings are not known on this machine: the numpy code is in use")


def test_kernels_are_used_where_roundings_are_known():
    _fast_path()
    assert kernels.calibrate() is not None
    np.testing.assert_array_equal(kernels.calibrate(), kernels.MODES)
    for name in ROBOT_NAMES:
        assert _pair(name)[0]._fast, name


@pytest.mark.parametrize("n", [1, 2, 3, 4, 7, 33, 360, 1500])
def test_kernel_products_round_as_numpy(n):
    """The rounding chosen per call form reproduces numpy's products on fresh data of every size."""
    _fast_path()
    rng = np.random.default_rng(n)
    X = rng.uniform(-5, 5, (n, 2))
    Y = rng.normal(size=(24, 2))
    Y /= np.hypot(Y[:, 0], Y[:, 1])[:, None]
    modes = kernels.MODES

    def ours(A, B, form):  # rowwise A[j] . B[j]
        out = np.empty((1, len(A)))
        kernels.dot_pairs(np.ascontiguousarray(A), np.ascontiguousarray(B), modes[form : form + 1], out)
        return out[0]

    form = kernels.GEMV if n >= 2 else kernels.DOT
    np.testing.assert_array_equal(X @ Y[0], ours(X, np.repeat(Y[:1], n, 0), form))
    form = kernels.GEMM if n >= 2 else kernels.VM
    np.testing.assert_array_equal((X @ Y.T).ravel(), ours(np.repeat(X, 24, 0), np.tile(Y, (n, 1)), form))
    Z = np.repeat(Y, n // 24 + 1, 0)[:n]
    np.testing.assert_array_equal(np.einsum("ij,ij->i", Z, X), ours(Z, X, kernels.EINSUM))
    W = rng.uniform(-5, 5, (200, 2))  # one point at a time: (1, 2) @ (2,) and (1, 2) @ (2, k)
    np.testing.assert_array_equal(
        [(W[j : j + 1] @ Z[j % n])[0] for j in range(200)], ours(W, Z[np.arange(200) % n], kernels.DOT)
    )
    vm = np.concatenate([(W[j : j + 1] @ Y.T)[0] for j in range(20)])
    np.testing.assert_array_equal(vm, ours(np.repeat(W[:20], 24, 0), np.tile(Y, (20, 1)), kernels.VM))


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_scans_of_few_points_equal_the_reference(name):
    """0 to 3 points: numpy's one-point products are other BLAS calls (dot, vector-matrix)."""
    fast, truth = _pair(name)
    rng = np.random.default_rng(ROBOT_NAMES.index(name) + 100)
    pose = Pose2D(0.0, 0.0, 0.0)
    for k in range(120):
        n = k % 4
        # ahead in the sweep's corridor, around the robot, near or inside the footprint
        scale = (0.6, 1.5, 4.0)[k % 3]
        points = rng.uniform(-scale, scale, (n, 2)) + (rng.random() < 0.5) * np.array([1.0, 0.0])
        target = rng.uniform(-3, 3, 2) * (k % 10 != 0)
        ranges = np.hypot(points[:, 0], points[:, 1]) if k % 2 else None
        inflation = rng.uniform(0, 0.1, n) if k % 5 == 1 else None
        unseen = 0.05 if k % 7 == 3 else 0.0
        _assert_same_build(fast, truth, (points, target, ranges, inflation, unseen), f"build {k}")
        pose = pose.compose(Pose2D(*rng.uniform(-0.05, 0.05, 3)))
        _assert_same_extract(fast, truth, (points, target, ranges, pose, inflation, unseen, True), f"extract {k}")


def _mirrored(rng, n):
    """Points mirrored about the x axis (keys tie in pairs when the target is on the axis)."""
    half = rng.uniform(-4.5, 4.5, (n, 2))
    half[:, 1] = np.abs(half[:, 1]) + 0.05
    return np.vstack([half, half * np.array([1.0, -1.0])])


@pytest.mark.parametrize("name", ("rectangle", "diamond", "hexagon", "ellipse"))
def test_symmetric_scans_order_ties_as_numpy(name, monkeypatch):
    """A symmetric robot, target and scan give disks of equal key; where their order decides the
    faces, numpy's argsort must decide it, and the result equals the reference's."""
    fast, truth = _pair(name)
    calls = []
    greedy = kernels.greedy_faces
    monkeypatch.setattr(kernels, "greedy_faces", lambda *a: calls.append(1) or greedy(*a))
    rng = np.random.default_rng(7)
    for k in range(60):
        points = _mirrored(rng, int(rng.integers(1, 80)))
        if k % 3 == 0:  # exact duplicates too
            points = np.vstack([points, points[: len(points) // 3]])
        target = np.array([rng.uniform(0.5, 3.0) * (1 if k % 4 else -1), 0.0])
        _assert_same_build(fast, truth, (points, target, None, None, 0.0), f"build {k}")
        _assert_same_extract(fast, truth, (points, target, None, None, None, 0.0, False), f"extract {k}")
    if fast._fast:
        assert calls, "no scan needed numpy's order of tied keys"


@pytest.mark.parametrize("name", ("rectangle", "ellipse", "superellipse"))
def test_numpy_path_equals_the_reference(name, monkeypatch):
    """The numpy code the extractor keeps (strided points, or roundings unknown) is the reference's."""
    fast, truth = _pair(name)
    rng = np.random.default_rng(3)
    pose = Pose2D(0.0, 0.0, 0.0)
    for k in range(40):
        n = int(rng.integers(0, 200))
        strided = np.column_stack([rng.uniform(-4.5, 4.5, (n, 2)), np.zeros(n)])[:, :2]  # not C-contiguous
        target = rng.uniform(-3, 3, 2)
        if k == 20:
            monkeypatch.setattr(fast, "_fast", False)
        _assert_same_build(fast, truth, (strided, target, None, None, 0.0), f"build {k}")
        pose = pose.compose(Pose2D(*rng.uniform(-0.05, 0.05, 3)))
        _assert_same_extract(fast, truth, (strided, target, None, pose, None, 0.0, True), f"extract {k}")


def _forest_calls(robot: str, n_steps: int, seed: int) -> tuple[list[tuple], dict]:
    """The arguments of the env's extract calls while the SOS tracker drives ``SOSNav/Forest-v0``."""
    from agents import SOSTrackerAgent

    calls = []
    original = FreeRegionExtractor.extract

    def spy(self, points, target, ranges=None, world_pose=None, inflation=None, unseen=0.0, reuse_last_valid=True):
        def copy(a):
            return None if a is None else np.array(a, dtype=float, copy=True)

        args = (copy(points), copy(target), copy(ranges), world_pose, copy(inflation), float(unseen), reuse_last_valid)
        calls.append(args)
        return original(self, *args)

    FreeRegionExtractor.extract = spy
    try:
        env = gym.make("SOSNav/Forest-v0", robot=robot)
        obs, info = env.reset(seed=seed)
        agent = SOSTrackerAgent.for_env(env)
        for _ in range(n_steps):
            obs, _, term, trunc, info = env.step(agent.predict(obs, info)[0])
            if term or trunc:
                obs, info = env.reset()
        ex = env.unwrapped._extractor
        options = {k: getattr(ex, k) for k in ("margin", "beam_spacing", "max_range", "seed_length", "noise_floor")}
        options.update(seed_backoff=ex.seed_backoff, box_margin=ex.box_margin, robot=env.unwrapped.robot)
        env.close()
    finally:
        FreeRegionExtractor.extract = original
    return calls, options


@pytest.mark.parametrize("robot", ("rectangle", "ellipse"))
def test_forest_scans_equal_the_reference(robot):
    """Real scans (obstacle memory points, ranges and inflations) of a forest episode."""
    calls, options = _forest_calls(robot, 60, seed=4)
    shape = options.pop("robot")
    fast, truth = FreeRegionExtractor(shape, **options), reference.FreeRegionExtractor(shape, **options)
    assert len(calls) > 50 and min(len(c[0]) for c in calls) > 50
    for k, c in enumerate(calls):
        points, target, ranges, pose, inflation, unseen, reuse = c
        _assert_same_build(fast, truth, (points, target, ranges, inflation, unseen), f"build {k}")
        _assert_same_extract(fast, truth, c, f"extract {k}")


_EXTRACTORS: dict = {}
_grid = st.integers(-40, 40).map(lambda i: i * 0.1)  # coarse coordinates: duplicates, ties, collinear points


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    name=st.sampled_from(ROBOT_NAMES),
    points=st.lists(st.tuples(_grid, _grid), min_size=0, max_size=40),
    target=st.tuples(_grid, _grid),
    inflate=st.booleans(),
    unseen=st.sampled_from([0.0, 0.05]),
)
def test_grid_scans_equal_the_reference(name, points, target, inflate, unseen):
    if name not in _EXTRACTORS:  # built once (a general shape's support table takes a while)
        _EXTRACTORS[name] = _pair(name)
    fast, truth = _EXTRACTORS[name]
    P = np.array(points, dtype=float).reshape(-1, 2)
    inflation = (0.02 * (np.arange(len(P)) % 3)) if inflate else None
    _assert_same_build(fast, truth, (P, np.array(target), None, inflation, unseen))
    fast.reset(), truth.reset()
    _assert_same_extract(fast, truth, (P, np.array(target), None, Pose2D(0, 0, 0), inflation, unseen, True))
