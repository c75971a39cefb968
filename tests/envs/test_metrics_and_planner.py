"""Metrics against closed forms; the local planner against geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs.base import StageTimings
from envs.local_planner import LocalPlanner
from envs.metrics import EpisodeRecorder, episode_metrics
from envs.polyline import Polyline
from sos_safety import GeometryError, Pose2D


def _info(x, y, yaw=0.0, path=None, collisions=0, success=False, t_map=1e-3, clearance=0.5):
    return {
        "pose": Pose2D(x, y, yaw),
        "goal": Pose2D(10.0, 0.0, 0.0),
        "local_path": np.array([[0.0, 0.0], [10.0, 0.0]]) if path is None else path,
        "timings": StageTimings(lidar=0.0, planning=0.0, free_region=t_map, collision=0.0),
        "collisions": collisions,
        "is_success": success,
        "clearance": clearance,
    }


def test_metrics_of_a_run_parallel_to_the_path():
    rec = EpisodeRecorder(control_dt=0.1)
    offset = 0.2
    xs = np.linspace(0.0, 10.0, 101)
    for k, x in enumerate(xs):
        rec.add(_info(x, offset, success=k == len(xs) - 1, t_map=2e-3), solve_time=1e-3 * (1 + k % 3))
    m = episode_metrics(rec)
    assert m["tracking_error"] == pytest.approx(offset)  # RMS distance to the path
    assert m["eta"] == pytest.approx(10.0 / math.hypot(10.0, offset))  # D_a over start-goal distance
    assert m["traversing_time"] == pytest.approx(100 * 0.1)
    assert m["success"] and m["collisions"] == 0
    assert m["map_processing_ms"]["avg"] == pytest.approx(2.0)
    assert m["optimization_ms"] == pytest.approx(
        {"min": 1.0, "max": 3.0, "avg": np.mean([1 + k % 3 for k in range(101)])}
    )


def test_agent_map_time_replaces_the_free_region_time():
    rec = EpisodeRecorder(control_dt=0.02)
    rec.add(_info(0.0, 0.0, t_map=9e-3))  # the env's free-region time ("env", the default)
    rec.add(_info(0.1, 0.0, t_map=9e-3), solve_time=1e-3, map_time=0.05)  # the agent's own map
    rec.add(_info(0.2, 0.0, t_map=9e-3), solve_time=None, map_time=None)  # a held command: no map
    assert episode_metrics(rec)["map_processing_ms"] == pytest.approx({"min": 9.0, "max": 50.0, "avg": 29.5})
    with pytest.raises(ValueError, match="map_time"):
        rec.add(_info(0.3, 0.0), map_time="lidar")


def test_tracking_error_is_rms_and_collisions_spoil_success():
    rec = EpisodeRecorder(control_dt=0.02)
    ys = [0.0, 0.3, -0.4, 0.0]
    for k, y in enumerate(ys):
        rec.add(_info(float(k), y, collisions=1 if k >= 2 else 0, success=k == 3))
    m = episode_metrics(rec)
    assert m["tracking_error"] == pytest.approx(math.sqrt(np.mean(np.square(ys))))
    assert m["collisions"] == 1 and m["reached_goal"] and not m["success"]
    driven = sum(math.hypot(1.0, b - a) for a, b in zip(ys[:-1], ys[1:], strict=True))
    start_goal = math.hypot(10.0, 0.0)
    assert m["eta"] == pytest.approx(driven / start_goal)


def test_polyline_projection_and_points():
    line = Polyline(np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 3.0]]))
    assert line.length == pytest.approx(5.0)
    s, d = line.project(np.array([3.0, 1.0]))
    assert (s, d) == pytest.approx((3.0, 1.0))
    p, heading = line.point_at(4.0)
    np.testing.assert_allclose(p, [2.0, 2.0])
    assert heading == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(line.point_at(99.0)[0], [2.0, 3.0])
    assert line.near(np.array([[1.0, 0.05]]), 0.1) and not line.near(np.array([[1.0, 0.5]]), 0.1)
    # Only the part beyond s_from counts: a point beside x = 1 is behind s = 1.5.
    assert not line.near(np.array([[1.0, 0.05]]), 0.1, s_from=1.5)
    assert line.near(np.array([[1.55, 0.05]]), 0.1, s_from=1.5)
    assert line.near(np.array([[2.05, 2.5]]), 0.1, s_from=4.0) and not line.near(
        np.array([[2.05, 0.5]]), 0.1, s_from=4.0
    )
    with pytest.raises(GeometryError):
        Polyline(np.zeros((1, 2)))


def test_project_many_matches_project_point_by_point():
    rng = np.random.default_rng(4)
    line = Polyline(np.cumsum(rng.normal(size=(40, 2)), axis=0))
    pts = rng.uniform(-8, 8, size=(1100, 2))  # more than one chunk
    s, d = line.project_many(pts)
    expected = np.array([line.project(p) for p in pts])
    np.testing.assert_allclose(s, expected[:, 0], atol=1e-12)
    np.testing.assert_allclose(d, expected[:, 1], atol=1e-12)


def _planner(**kw):
    path = np.array([[0.0, 0.0], [20.0, 0.0]])
    goal = Pose2D(20.0, 0.0, 0.0)
    return LocalPlanner(path, goal, inflation=0.2, robot_radius=0.35, sensor_range=5.0, control_dt=0.02, **kw)


def test_reference_is_the_lookahead_point_on_a_clear_path():
    planner = _planner(lookahead=1.0)
    plan = planner.update(Pose2D(2.0, 0.3, 0.0), np.zeros((0, 2)))
    ref = plan.reference
    # Straight line from the robot to the local goal on the global path, 1 m along it.
    end = np.array([2.0 + 4.0, 0.0])
    direction = (end - [2.0, 0.3]) / np.hypot(*(end - [2.0, 0.3]))
    np.testing.assert_allclose([ref.x, ref.y], np.array([2.0, 0.3]) + direction, atol=1e-9)
    assert ref.yaw == pytest.approx(math.atan2(direction[1], direction[0]))


def test_blocked_path_is_replanned_around_the_obstacle():
    planner = _planner()
    # A wall across the global path at x = 4 from y = -1 to y = 1.
    wall = np.stack([np.full(60, 4.0), np.linspace(-1.0, 1.0, 60)], axis=1)
    plan = planner.update(Pose2D(1.0, 0.0, 0.0), wall)
    assert plan.replanned and len(plan.path) > 2
    path = Polyline(plan.path)
    dense = np.concatenate([path.point_at(s)[0][None] for s in np.linspace(0, path.length, 400)])
    d = np.min(np.hypot(*(dense[:, None, :] - wall[None]).transpose(2, 0, 1)), axis=1)
    assert d.min() >= 0.2 - 0.1 - 1e-9  # the inflation radius, less one grid cell
    assert np.abs(dense[:, 1]).max() > 1.0  # it goes round the end of the wall
    # The path is kept while it stays clear.
    again = planner.update(Pose2D(1.01, 0.0, 0.0), wall)
    assert not again.replanned


def _wall_with_gaps(gaps):
    """Points of a wall across the path at x = 4, y in [-8, 8] (beyond the planning grid), with
    open ``(y_low, y_high)`` gaps."""
    y = np.linspace(-8.0, 8.0, 1601)
    keep = np.ones_like(y, dtype=bool)
    for lo, hi in gaps:
        keep &= (y <= lo) | (y >= hi)
    return np.stack([np.full(keep.sum(), 4.0), y[keep]], axis=1)


def _crossing_y(plan) -> float:
    path = Polyline(plan.path)
    dense = np.concatenate([path.point_at(s)[0][None] for s in np.linspace(0, path.length, 800)])
    return float(dense[np.argmin(np.abs(dense[:, 0] - 4.0)), 1])


def test_replanning_prefers_the_wider_gap_and_falls_back_to_the_narrow_one():
    # A 0.6 m gap on the path (passes the 0.2 m inflation) and a 1.2 m gap 1.5 m to the side.
    wall = _wall_with_gaps([(-0.3, 0.3), (1.0, 2.2)])
    narrow_first = _planner().update(Pose2D(1.0, 0.0, 0.0), wall)
    assert abs(_crossing_y(narrow_first)) < 0.3  # no preference: straight through the narrow gap
    wide_first = _planner(prefer_clearance=0.15).update(Pose2D(1.0, 0.0, 0.0), wall)
    assert 1.0 + 0.35 - 0.1 <= _crossing_y(wide_first) <= 2.2 - 0.35 + 0.1  # through the wide gap, kept off its sides
    # Only the narrow gap: the preference cannot be met, so the robot's own inflation is used.
    only_narrow = _planner(prefer_clearance=0.15).update(Pose2D(1.0, 0.0, 0.0), _wall_with_gaps([(-0.3, 0.3)]))
    assert abs(_crossing_y(only_narrow)) < 0.3
    with pytest.raises(ValueError, match="prefer_clearance"):
        _planner(prefer_clearance=-0.1)


def test_stall_blocks_the_path_ahead_and_replans():
    planner = _planner(stall_time=1.0, stall_distance=0.1)
    pose = Pose2D(3.0, 0.0, 0.0)
    stalled = [planner.update(pose, np.zeros((0, 2))).stalled for _ in range(60)]
    assert any(stalled) and planner.n_stalls >= 1
    centre = planner.virtual[0][0]
    assert centre[0] > 3.0 and abs(centre[1]) < 1e-9  # on the path, ahead of the robot
    plan = planner.update(pose, np.zeros((0, 2)))
    # The new local path avoids the virtual obstacle by the inflation radius.
    path = Polyline(plan.path)
    dense = np.concatenate([path.point_at(s)[0][None] for s in np.linspace(0, path.length, 400)])
    assert np.hypot(*(dense - centre).T).min() > 0.35


def test_stage_timings_compare_by_stage_names():
    a = StageTimings(lidar=1.0, planning=2.0)
    assert a == StageTimings(lidar=5.0, planning=0.1)
    assert a != StageTimings(lidar=1.0)
    assert dict(a) == {"lidar": 1.0, "planning": 2.0} and a["planning"] == 2.0


def test_repeated_stall_at_a_blocked_spot_backs_out_along_the_driven_path():
    planner = _planner(stall_time=0.5, stall_distance=0.1, backtrack_distance=1.0)
    # Drive 2 m along y = 0.5 facing +x, then stay put.
    for x in np.arange(0.0, 2.0, 0.01):
        planner.update(Pose2D(x, 0.5, 0.1), np.zeros((0, 2)))
    stuck = Pose2D(2.0, 0.5, 0.1)
    for _ in range(200):
        ref = planner.update(stuck, np.zeros((0, 2))).reference
        if planner.backtrack is not None:
            break
    assert planner.n_backtracks == 1
    # Behind the robot, on the driven path, with the heading the robot had there.
    assert ref.x < stuck.x - 0.5 and ref.y == pytest.approx(0.5) and ref.yaw == pytest.approx(0.1)
    # Once back at the end of the backtrack path, normal planning resumes.
    plan = planner.update(Pose2D(1.0, 0.5, 0.1), np.zeros((0, 2)))
    assert planner.backtrack is None and plan.reference.x > 1.0


def test_a_backtrack_that_makes_no_progress_is_abandoned():
    planner = _planner(stall_time=0.5, stall_distance=0.1, backtrack_distance=1.0)
    for x in np.arange(0.0, 2.0, 0.01):
        planner.update(Pose2D(x, 0.5, 0.1), np.zeros((0, 2)))
    stuck = Pose2D(2.0, 0.5, 0.1)
    for _ in range(200):
        planner.update(stuck, np.zeros((0, 2)))
        if planner.backtrack is not None:
            break
    assert planner.backtrack is not None
    for _ in range(planner.stall_steps + 2):  # the robot cannot back out either
        planner.update(stuck, np.zeros((0, 2)))
    assert planner.backtrack is None
