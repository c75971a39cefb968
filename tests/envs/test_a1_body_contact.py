"""IndoorA1-v0 judges contacts on the A1's own links; the footprint coverage measurement."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pybullet as p
import pytest

import envs  # noqa: F401
from envs.a1 import A1Simulation
from envs.a1.body import BodyGeometry, planar_points, reach_bound
from envs.a1.coverage import measure_walk
from envs.a1.kinematics import TOE_RADIUS, foot_positions_trunk
from sos_safety import Polygon

TINY = Polygon.rectangle(length=0.1, width=0.05)


def _brute_force_clearance(u) -> tuple[float, set[str]]:
    """Smallest distance between any A1 link and any obstacle, every pair queried (no pruning)."""
    c, body = u._scene.client, u.a1.body
    best, links = math.inf, set()
    for k in u._scene.obstacle_ids:
        for pt in p.getClosestPoints(body, int(k), 20.0, physicsClientId=c):
            best = min(best, pt[8])
            if pt[8] <= 0.0:
                links.add(u._link_names[pt[3]])
    return best, links


def test_walking_into_a_wall_counts_the_link_contact_not_the_tiny_footprint():
    """A 10 cm x 5 cm footprint never reaches the wall the A1's head and legs run into."""
    env = gym.make("SOSNav/IndoorA1-v0", robot=TINY)
    try:
        u = env.unwrapped
        # Facing the x = 0 wall, 0.8 m away; the room keeps every box > 1 m from the start.
        _, info = env.reset(seed=0, options={"start": (0.8, 1.5, math.pi)})
        assert info["collisions"] == 0 and info["body_contact_links"] == () and info["clearance"] > 0.4
        first = None
        for i in range(200):
            _, _, terminated, _, info = env.step(np.array([0.3, 0.0, 0.0]))
            assert not terminated and info["falls"] == 0
            # The pruned end-of-period clearance is the brute-force one.
            truth, truth_links = _brute_force_clearance(u)
            assert u._body_clearance == pytest.approx(truth, abs=1e-9)
            if first is None:
                # Until the first reported contact the links really are clear at the period's end
                # (a contact there is reported), and the period's clearance is at most the end's.
                assert info["clearance"] <= truth + 1e-12
                assert info["collisions"] == 1 or truth > 0.0
                assert truth_links <= set(info["body_contact_links"])
            if info["collision"]:
                first = i
                assert info["collisions"] == 1 and info["clearance"] <= 0.0
                assert info["body_contact_links"], "a contact must name the links that touch"
                assert set(info["body_contact_links"]) <= set(u._link_names.values())
            if first is not None and i >= first + 25:
                break
        assert first is not None, "the A1 never reached the wall"
        # Walking on against the wall is one contact, not one per step; the footprint never touched.
        assert info["collisions"] == 1
        assert info["footprint_collisions"] == 0 and info["footprint_clearance"] > 0.1
        assert info["body_contact_links"]  # still pressed against it
        assert info["pose"].x < 0.45  # the A1 really walked up to the wall
    finally:
        env.close()


def test_floor_contacts_are_never_counted_and_open_space_clearance_is_geometry():
    env = gym.make("SOSNav/IndoorA1-v0")
    try:
        u = env.unwrapped
        _, info = env.reset(seed=2)
        c = u._scene.client
        truth, _ = _brute_force_clearance(u)
        assert info["clearance"] == pytest.approx(truth, abs=1e-9) and truth > 0.3
        # Bounded by geometry: at most the trunk origin's distance to the nearest obstacle (the
        # origin is inside the trunk), at least that minus the body's reach.
        d = float(u.world.map.distance(info["pose"].translation)[0])
        assert d - u._body_reach <= truth <= d
        floor_touches = 0
        for _ in range(25):  # stand, then trot in place and turn: toes land on the floor
            _, _, _, _, info = env.step(np.array([0.0, 0.0, 0.0]))
        for _ in range(50):
            _, _, _, _, info = env.step(np.array([0.0, 0.0, 0.6]))
            floor_touches += sum(
                pt[8] <= 0.0 for pt in p.getContactPoints(bodyA=u.a1.body, bodyB=u.floor_id, physicsClientId=c)
            )
            assert info["collisions"] == 0 and info["body_contact_links"] == () and info["clearance"] > 0.0
        assert floor_touches > 50, "the feet were expected to touch the floor"
        assert info["clearance"] <= _brute_force_clearance(u)[0] + 1e-12
    finally:
        env.close()


def test_reach_bound_covers_the_body():
    with A1Simulation() as sim:
        sim.reset()
        sim.controller.set_command(0.5, 0.3, 1.0)
        geometry = BodyGeometry.of(sim.client, sim.robot.body)
        bound = reach_bound(geometry)
        assert 0.5 < bound < 0.8
        far = 0.0
        for i in range(1200):
            sim.step()
            if i % 20 == 0:
                st = sim.robot.read_state()
                reach = np.linalg.norm(geometry.world_points() - st.origin, axis=1) + geometry.radii
                far = max(far, float(reach.max()))
        assert 0.3 < far <= bound


def _rectangle_sdf(points: np.ndarray, half_length: float, half_width: float) -> np.ndarray:
    """Signed distance to the rectangle from its four edges (outside: nearest edge point; inside:
    minus the nearest edge distance), independent of envs.a1.body."""
    corners = np.array([[half_length, half_width], [-half_length, half_width], [-half_length, -half_width],
                        [half_length, -half_width]])  # fmt: skip
    dist = np.full(len(points), np.inf)
    for a, b in zip(corners, np.roll(corners, -1, axis=0), strict=True):
        t = np.clip((points - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
        dist = np.minimum(dist, np.linalg.norm(points - (a + t[:, None] * (b - a)), axis=1))
    inside = (np.abs(points[:, 0]) <= half_length) & (np.abs(points[:, 1]) <= half_width)
    return np.where(inside, -dist, dist)


def test_footprint_coverage_matches_independent_bounds():
    """On a short walk: the feet against the analytic toe kinematics (exact), the whole body
    against each link's PyBullet AABB (a superset, so an upper bound, and close to it)."""
    length, width = 0.63, 0.3
    feet, bound = [-np.inf], [-np.inf]
    with A1Simulation() as sim:

        def independent() -> None:
            st = sim.robot.read_state()
            x, y, yaw = st.planar_pose
            toes = st.origin + foot_positions_trunk(st.q) @ st.R.T
            toe_xy = planar_points(toes, x, y, yaw)
            feet[0] = max(feet[0], float((_rectangle_sdf(toe_xy, length / 2, width / 2) + TOE_RADIUS).max()))
            for link in range(-1, p.getNumJoints(sim.robot.body, physicsClientId=sim.client)):
                lo, hi = (np.array(v) for v in p.getAABB(sim.robot.body, link, physicsClientId=sim.client))
                box = np.array([[a, b, 0.0] for a in (lo[0], hi[0]) for b in (lo[1], hi[1])])
                sdf = _rectangle_sdf(planar_points(box, x, y, yaw), length / 2, width / 2)
                bound[0] = max(bound[0], float(sdf.max()))

        cov = measure_walk([(0.8, (0.4, 0.25, 0.0)), (0.6, (0.0, 0.0, 0.8))], (length, width), sim=sim,
                           on_step=independent)  # fmt: skip
    assert cov.steps == 700 and cov.falls == 0
    assert cov.excess["feet"] == pytest.approx(feet[0], abs=1e-6)
    assert cov.excess["feet"] > 0.0  # the toes do leave the 0.3 m width: the measurement sees it
    assert cov.excess["all"] <= bound[0] + 1e-9
    assert cov.excess["all"] >= bound[0] - 0.02  # measured: 1.2 cm below the AABB bound
    assert cov.excess["all"] == max(cov.excess[g] for g in ("trunk", "hips", "thighs", "calves", "feet"))
    # Extents and excess agree: the body reaches beyond the rectangle's sides exactly where its
    # excess is positive (the extent minus the half side is a lower bound of the excess).
    assert cov.excess["all"] >= max(cov.extent[0] - length / 2, cov.extent[1] - length / 2,
                                    cov.extent[2] - width / 2, cov.extent[3] - width / 2) - 1e-12  # fmt: skip
    assert 0.0 < cov.step_motion < 0.02


def test_coverage_script_writes_its_report(tmp_path):
    from tests.scripts import load_script

    script = load_script("a1_footprint_coverage")
    assert script.main(["--duration", "0.1", "--switching-duration", "0.4", "--out", str(tmp_path)]) == 0
    text = (tmp_path / "a1_footprint_coverage.md").read_text()
    assert "| command | trunk | hips | thighs | calves | feet | all |" in text and "vx 0.5" in text
    rows = (tmp_path / "a1_footprint_coverage.csv").read_text().splitlines()
    assert len(rows) == 1 + len(script.COMMANDS) + 1  # header, the commands and the switching run
    assert len(script.COMMANDS) >= 9
