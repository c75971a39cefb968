"""Trajectory tracking: exact following where the reference is reachable, bends reported where it
is not, a user's PNG map equal to the built-in world it was drawn from, and clear errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from envs import OccupancyMap
from envs.polyline import Polyline
from envs.worlds import lturn_world
from sos_nav.tracking import CATCH_UP, TIME, TrackingOptions, track, write_report
from sos_nav.trajectory import ReferenceTrajectory
from sos_safety import InputError

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
WIDE = {"corridor_width": 1.0}  # walls on the 0.05 m grid, room to turn in the corner


def corner_reference(speed: float = 0.3) -> ReferenceTrajectory:
    """Along the wide L-turn's centreline: drive, turn in place in the corner, drive up."""
    legs = [((0.6, 0.5, 0.0), (3.5, 0.5, 0.0)), ((3.5, 0.5, 0.0), (3.5, 0.5, math.pi / 2)),
            ((3.5, 0.5, math.pi / 2), (3.5, 2.4, math.pi / 2))]  # fmt: skip
    t, poses = [0.0], [legs[0][0]]
    for a, b in legs:
        duration = max(math.hypot(b[0] - a[0], b[1] - a[1]) / speed, abs(b[2] - a[2]) / 0.5)
        for s in np.linspace(0, 1, int(duration / 0.2) + 1)[1:]:
            t.append(t[-1] + duration / (int(duration / 0.2)))
            poses.append(tuple(np.asarray(a) + s * (np.asarray(b) - np.asarray(a))))
    return ReferenceTrajectory(t, poses)


@pytest.fixture(scope="module")
def corner_run():
    return track(corner_reference(), "lturn", 0, env_kwargs=WIDE, progress=False)


def test_a_reachable_reference_is_tracked_closely(corner_run):
    r = corner_run
    m = r.metrics
    assert m["collisions"] == 0 and m["reached_end"] and m["uncertified_commands"] == 0
    assert m["rms_position_error"] <= 0.02 and m["max_path_deviation"] <= 0.05
    assert set(r.mode) == {TIME} and r.interventions == []
    # the per-step series agree with each other: error = distance between driven and reference
    np.testing.assert_allclose(r.position_error, np.hypot(*(r.poses[:, :2] - r.reference[:, :2]).T))
    assert np.all(r.speed <= 0.5 + 1e-9)


def test_a_reference_through_the_wall_is_bent_without_collisions():
    world = lturn_world(**WIDE)
    # straight from the start to the goal: through the inner corner wall
    ref = ReferenceTrajectory.from_path([world.start.translation, world.goal.translation], 0.3, yaw=[0.0, 0.0])
    r = track(ref, "lturn", 0, env_kwargs=WIDE, progress=False)
    assert r.metrics["collisions"] == 0 and r.metrics["uncertified_commands"] == 0
    assert r.reference_blocked.any() and (r.mode == CATCH_UP).any()
    bent = [iv for iv in r.interventions if iv.reference_blocked]
    assert bent and max(iv.max_deviation for iv in bent) > 0.3
    # the reported bend is the driven path's distance from the reference there
    k = int(np.argmax(r.path_deviation))
    assert max(iv.max_deviation for iv in r.interventions) == pytest.approx(r.path_deviation[k])
    # catch-up never runs ahead of the clock by more than max_lead (plus a step's travel)
    line = Polyline(ref.path_points(0.05))
    lead = [line.project(p[:2])[0] - line.project(q[:2])[0] for p, q in zip(r.poses, r.reference, strict=True)]
    assert max(lead) <= TrackingOptions().max_lead + 0.5 * 0.02 + 1e-6


def test_a_png_map_gives_the_built_in_worlds_result(tmp_path, corner_run):
    world = lturn_world(**WIDE)
    grid = OccupancyMap.from_world_map(world.map, 0.05)
    png = grid.save_png(tmp_path / "lturn.png")
    user_map = OccupancyMap.from_png(png, 0.05, origin=grid.origin)
    np.testing.assert_array_equal(user_map.occupied, grid.occupied)
    built_in = corner_run
    on_map = track(corner_reference(), "map", occupancy_map=user_map, progress=False)
    np.testing.assert_allclose(on_map.poses, built_in.poses, atol=1e-9)
    for key in ("rms_position_error", "rms_heading_error", "collisions", "reached_end", "min_clearance"):
        assert on_map.metrics[key] == pytest.approx(built_in.metrics[key], abs=1e-9), key


def test_report_files(tmp_path, corner_run):
    r = corner_run
    rep = write_report(r, tmp_path, "t", "sos-nav track ...")
    assert "RMS / max position error" in rep.text and "![tracking](t.png)" in rep.text
    lines = (tmp_path / "t.csv").read_text().splitlines()
    assert lines[0].startswith("t,x,y,yaw,ref_x") and len(lines) == len(r.t) + 1
    assert (tmp_path / "t.png").stat().st_size > 20_000


def test_errors_name_the_problem():
    ref = corner_reference()
    outside = ReferenceTrajectory(ref.t, ref.poses + np.array([0.0, 5.0, 0.0]))
    with pytest.raises(InputError, match="outside the world"):
        track(outside, "lturn", 0, env_kwargs=WIDE, progress=False)
    in_wall = ReferenceTrajectory(ref.t, ref.poses - np.array([0.0, 0.45, 0.0]))
    with pytest.raises(InputError, match="inside an obstacle"):
        track(in_wall, "lturn", 0, env_kwargs=WIDE, progress=False)
    with pytest.raises(InputError, match="unknown world"):
        track(ref, "moon", progress=False)
    with pytest.raises(InputError, match="resume_lag"):
        TrackingOptions(max_lag=0.1, resume_lag=0.2)
    grid = OccupancyMap.from_world_map(lturn_world(**WIDE).map, 0.05)
    small = OccupancyMap(grid.occupied, 0.01, grid.origin)  # wrong resolution: the map is 5x too small
    with pytest.raises(InputError, match="resolution"):
        track(ref, "map", occupancy_map=small, progress=False)


@pytest.mark.slow
def test_forest_examples_acceptance():
    """Issue 8: the planned forest reference at 0.4 m/s within 0.05 m RMS; the straight one bent, 0 collisions."""
    planned = track(ReferenceTrajectory.load(EXAMPLES / "forest_seed3_planned.csv"), "forest", 3, progress=False)
    assert planned.trajectory.max_speed <= 0.5
    assert planned.metrics["rms_position_error"] <= 0.05 and planned.metrics["collisions"] == 0
    straight = track(ReferenceTrajectory.load(EXAMPLES / "forest_seed3_straight.csv"), "forest", 3, progress=False)
    assert straight.metrics["collisions"] == 0 and straight.metrics["reached_end"]
    assert any(iv.reference_blocked for iv in straight.interventions)


def test_first_20_s_of_the_planned_forest_example():
    full = ReferenceTrajectory.load(EXAMPLES / "forest_seed3_planned.csv")
    keep = full.t <= 20.0
    r = track(ReferenceTrajectory(full.t[keep], full.poses[keep]), "forest", 3, progress=False)
    assert r.metrics["collisions"] == 0 and r.metrics["reached_end"]
    assert r.metrics["rms_position_error"] <= 0.05


def test_a_collision_free_reference_is_not_refused_by_the_conservative_route_check():
    """The hexagon in the default 0.68 m L-turn: the padded configuration space finds no room at
    the start, but the reference's own footprint is clear everywhere, so it is run (and reached)."""
    from envs.global_planner import RouteMap
    from envs.robots import make_robot

    world = lturn_world()
    with pytest.raises(InputError, match="fits nowhere"):
        RouteMap(world.map, make_robot("hexagon")).route(world.start.translation, world.goal.translation)
    corner = [(0.6, 0.34, 0.0), (3.34, 0.34, 0.0), (3.34, 0.34, math.pi / 2), (3.34, 2.4, math.pi / 2)]
    ref = ReferenceTrajectory([0.0, 6.0, 9.0, 14.0], corner, interpolation="linear")
    r = track(ref, "lturn", 0, robot="hexagon", progress=False)
    assert r.metrics["collisions"] == 0 and r.metrics["reached_end"]
