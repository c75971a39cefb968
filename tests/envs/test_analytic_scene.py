"""The closed-form contact backend (envs/analytic_scene.py) against a brute-force truth and PyBullet.

Brute force: for convex sets ``A`` and ``B`` the signed distance (negative: minus the
penetration depth) is ``sd = max over unit n of (min_a n.a - max_b n.b)`` (separating axes;
for overlapping sets the least translation). We evaluate it on ``2^16`` directions from the
vertices alone (a disk ``(c, r)`` has ``max_b n.b = n.c + r``). The function of the angle is
Lipschitz with constant ``L <= max |a - b|`` over the two sets, so the sampled maximum is below
the true one by at most ``L * dtheta / 2``: the tolerance used.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.analytic_scene import (
    BULLET_MARGIN,
    AnalyticScene,
    convex_polygon_distance,
    polygon_box_distance,
    prism_clearances,
)
from envs.raycast import AnalyticLidar
from envs.robots import ROBOT_NAMES, footprint_polygon, make_robot
from envs.scene import BulletScene
from envs.world_map import WorldMap
from sos_safety import Pose2D

N_DIR = 2**16
THETA = np.arange(N_DIR) * (2 * math.pi / N_DIR)
DIRS = np.stack([np.cos(THETA), np.sin(THETA)], axis=1)


def _brute_sd(A: np.ndarray, B: np.ndarray | None = None, disk=None) -> tuple[float, float]:
    """Sampled ``max_n (min_a n.a - max_b n.b)`` and its error bound ``L dtheta / 2``."""
    minA = (DIRS @ A.T).min(axis=1)
    if disk is not None:
        c, r = np.asarray(disk[:2]), disk[2]
        maxB = DIRS @ c + r
        L = np.linalg.norm(A - c, axis=1).max() + r
    else:
        maxB = (DIRS @ B.T).max(axis=1)
        L = np.linalg.norm(A[:, None] - B[None], axis=2).max()
    return float((minA - maxB).max()), L * (2 * math.pi / N_DIR) / 2 + 1e-12


def _random_scene(rng):
    circles = np.column_stack([rng.uniform(-1.5, 1.5, 4), rng.uniform(-1.5, 1.5, 4), rng.uniform(0.05, 0.4, 4)])
    boxes = np.column_stack(
        [rng.uniform(-1.5, 1.5, 4), rng.uniform(-1.5, 1.5, 4), rng.uniform(0.03, 0.8, 4), rng.uniform(0.03, 0.8, 4),
         rng.uniform(-math.pi, math.pi, 4)]
    )  # fmt: skip
    return WorldMap((-5, 5, -5, 5), circles, boxes)


@pytest.mark.parametrize("robot", ROBOT_NAMES)
def test_polygon_distances_equal_brute_force(robot):
    rng = np.random.default_rng(ROBOT_NAMES.index(robot))
    fp = footprint_polygon(make_robot(robot))
    n_sep = n_pen = 0
    for _ in range(40):
        world = _random_scene(rng)
        pose = Pose2D(*rng.uniform([-1, -1, -math.pi], [1, 1, math.pi]))
        P = pose.transform(fp)
        d = polygon_box_distance(P, world.boxes)
        for k, corners in enumerate(world.box_corners()):
            truth, tol = _brute_sd(P, corners)
            assert truth - 1e-12 <= d[k] <= truth + tol, (k, d[k], truth)
            n_sep += truth > 0
            n_pen += truth < 0
    assert n_sep > 10 and n_pen > 10  # both branches checked


@settings(max_examples=300, deadline=None)
@given(
    x=st.floats(-2, 2), y=st.floats(-2, 2), yaw=st.floats(-math.pi, math.pi),
    hx=st.floats(0.01, 1.0), hy=st.floats(0.01, 1.0), byaw=st.floats(-math.pi, math.pi),
    robot=st.sampled_from(ROBOT_NAMES),
)  # fmt: skip
def test_polygon_box_distance_property(x, y, yaw, hx, hy, byaw, robot):
    P = Pose2D(x, y, yaw).transform(footprint_polygon(make_robot(robot)))
    box = np.array([[0.3, -0.2, hx, hy, byaw]])
    d = polygon_box_distance(P, box)[0]
    truth, tol = _brute_sd(P, WorldMap((-5, 5, -5, 5), boxes=box).box_corners()[0])
    assert truth - 1e-12 <= d <= truth + tol
    # Symmetric in its arguments.
    assert convex_polygon_distance(WorldMap((-5, 5, -5, 5), boxes=box).box_corners(), P[None])[0] == pytest.approx(
        d, abs=1e-12
    )


def _scenes(seed: int, n: int):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        robot = make_robot(ROBOT_NAMES[rng.integers(len(ROBOT_NAMES))])
        world = _random_scene(rng)
        poses = [Pose2D(*rng.uniform([-1.5, -1.5, -math.pi], [1.5, 1.5, math.pi])) for _ in range(25)]
        yield robot, world, poses


def test_clearance_equals_brute_force_with_bullet_margins():
    """The scene's clearance is the minimum over obstacles of sd(footprint, trunk) - 1 mm and
    sd(footprint, box core) - 2 mm (Bullet's margins), each within the brute force's bound."""
    for robot, world, poses in _scenes(1, 10):
        scene = AnalyticScene(AnalyticLidar())
        scene.build(world, robot)
        fp = footprint_polygon(robot)
        core = world.boxes.copy()
        core[:, 2:4] -= BULLET_MARGIN
        cores = WorldMap(world.bounds, boxes=core).box_corners()
        for pose in poses:
            P = pose.transform(fp)
            got = scene.obstacle_clearances(pose)
            for k, disk in enumerate(world.circles):
                truth, tol = _brute_sd(P, disk=disk)
                assert truth - BULLET_MARGIN - 1e-12 <= got[k] <= truth - BULLET_MARGIN + tol
            for k, corners in enumerate(cores):
                truth, tol = _brute_sd(P, corners)
                got_k = got[len(world.circles) + k]
                assert truth - 2 * BULLET_MARGIN - 1e-12 <= got_k <= truth - 2 * BULLET_MARGIN + tol
            assert scene.clearance(pose) == got.min()


def _hull_shift(bullet: BulletScene, footprint: np.ndarray) -> float:
    """How far Bullet's stored mesh vertices lie from the footprint's (its convex hull computer
    works in fixed point: up to 6e-5 m for the hexagon and the 24-gon, 0 for the rectangle):
    every point of its body is within this of ours (Hausdorff), so distances differ by at most it."""
    _, verts = p.getMeshData(bullet.robot_id, physicsClientId=bullet.client)
    V = np.asarray(verts)[:, :2]
    return float(np.linalg.norm(V[:, None] - footprint[None], axis=2).min(axis=1).max())


def test_clearance_equals_pybullet():
    """Against PyBullet's closest points on the same bodies: when apart, equal to 1e-9 m plus
    how far Bullet's hull moved the footprint's vertices (GJK converges on polytopes and
    capsules). In penetration only the sign is
    compared: Bullet's depth comes from its penetration solvers (EPA, or a fixed set of sampled
    directions for some pairs), which measured up to 0.5 m off the exact least translation on
    these scenes, while the closed form's is exact (checked against brute force above)."""
    counted = [0, 0]
    for robot, world, poses in _scenes(2, 8):
        bullet = BulletScene()
        scene = AnalyticScene(AnalyticLidar())
        try:
            bullet.build(world, robot)
            scene.build(world, robot)
            shift = _hull_shift(bullet, footprint_polygon(robot))
            for pose in poses:
                bullet.set_robot_pose(pose)
                ours = scene.obstacle_clearances(pose)
                for k, body in enumerate(bullet.obstacle_ids.tolist()):
                    pts = p.getClosestPoints(bullet.robot_id, body, 10.0, physicsClientId=bullet.client)
                    theirs = min(pt[8] for pt in pts)
                    if ours[k] > shift + 1e-6 and theirs > 1e-6:
                        assert abs(ours[k] - theirs) <= shift + 1e-9, (k, ours[k], theirs, shift)
                        counted[0] += 1
                    elif ours[k] < -shift - 1e-6:
                        assert theirs < 0.0, (k, ours[k], theirs)
                        counted[1] += 1
                    elif theirs < -shift - 1e-6:
                        pytest.fail(f"Bullet sees contact {theirs} where the closed form has {ours[k]}")
        finally:
            bullet.close()
    assert counted[0] > 500 and counted[1] > 100


def test_batched_culled_clearance_equals_the_full_minimum():
    """prism_clearances (nearest-candidate culling, one compiled pass over the scenes) returns
    exactly the minimum of every obstacle's clearance (the numpy distances), scene by scene, and a
    prefetched value is used once."""
    rng = np.random.default_rng(9)
    for _ in range(120):
        robot = make_robot(ROBOT_NAMES[rng.integers(len(ROBOT_NAMES))])
        scenes, poses = [], []
        for _ in range(int(rng.integers(1, 6))):
            scene = AnalyticScene(AnalyticLidar())
            scene.build(_random_scene(rng), robot)
            scenes.append(scene)
            poses.append(Pose2D(*rng.uniform([-1.5, -1.5, -math.pi], [1.5, 1.5, math.pi])))
        got = prism_clearances(scenes, poses)
        for scene, pose, g in zip(scenes, poses, got, strict=True):
            assert g == scene.obstacle_clearances(pose).min()
            assert scene.clearance(pose) == g
    scene.prefetch(pose, -7.0)
    assert scene.clearance(Pose2D(pose.x, pose.y, pose.yaw)) != -7.0  # another pose object: computed
    scene.prefetch(pose, -7.0)
    assert scene.clearance(pose) == -7.0 and scene.clearance(pose) != -7.0
