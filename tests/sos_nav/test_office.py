"""A user's office floor plan (examples/office): sparse corner waypoints tracked on straight legs
through the doors, refusals before the run, no chattering, the ROS map.yaml, and the command
line answering bad input with one line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from envs import OccupancyMap
from envs.global_planner import NoRouteError
from sos_nav.tracking import HOLD, track
from sos_nav.trajectory import ReferenceTrajectory

ROOT = Path(__file__).resolve().parents[2]
OFFICE = ROOT / "examples" / "office"
SOUTH_WALL, NORTH_WALL = (5.25, 5.4), (6.6, 6.75)  # the corridor's walls (scripts/make_office_map.py)
SOUTH_DOOR, NORTH_DOOR = (3.0, 3.8), (14.0, 14.8)


@pytest.fixture(scope="module")
def office() -> OccupancyMap:
    return OccupancyMap.load(OFFICE / "office.yaml")


def through(poses: np.ndarray, band, door) -> bool:
    inside = (poses[:, 1] >= band[0]) & (poses[:, 1] <= band[1])
    x = poses[inside, 0]
    return bool(len(x)) and bool(np.all((x > door[0]) & (x < door[1])))


def test_the_ros_yaml_is_the_png_with_explicit_arguments(office):
    png = OccupancyMap.load(OFFICE / "office.png", 0.05, (0.0, 0.0))
    np.testing.assert_array_equal(office.occupied, png.occupied)
    assert office.bounds == png.bounds == (0.0, 20.0, 0.0, 12.0)


def test_six_corner_waypoints_on_straight_legs_through_both_doors(office):
    ref = ReferenceTrajectory.load(OFFICE / "office_route.csv", interpolation="linear")
    # Independent truth: the reference itself is the polyline of the corners.
    corners = np.loadtxt(OFFICE / "office_route.csv", delimiter=",", comments="#", skiprows=2)[:, 1:3]
    assert ref.length == pytest.approx(np.sum(np.linalg.norm(np.diff(corners, axis=0), axis=1)))
    r = track(ref, "office", occupancy_map=office, progress=False)
    m = r.metrics
    assert m["rms_position_error"] <= 0.15 and m["collisions"] == 0 and m["reached_end"]
    assert m["uncertified_commands"] == 0
    assert through(r.poses, SOUTH_WALL, SOUTH_DOOR) and through(r.poses, NORTH_WALL, NORTH_DOOR)


def test_the_wide_robot_and_the_goal_in_a_desk_are_refused_with_the_reason(office):
    route = ReferenceTrajectory.load(OFFICE / "office_route.csv", interpolation="linear")
    with pytest.raises(NoRouteError) as err:
        track(route, "office", occupancy_map=office, robot=str(OFFICE / "wide_robot.toml"), progress=False)
    assert "0.85 m wide at its narrowest" in str(err.value) and "narrowest passage" in str(err.value)
    x, y = err.value.passage.where
    assert SOUTH_DOOR[0] <= x <= SOUTH_DOOR[1] and SOUTH_WALL[0] - 0.1 <= y <= SOUTH_WALL[1] + 0.1
    desk = ReferenceTrajectory.load(OFFICE / "office_goal_in_desk.csv", interpolation="linear")
    with pytest.raises(NoRouteError, match=r"goal \(16.20, 10.15\) is inside an obstacle"):
        track(desk, "office", occupancy_map=office, progress=False)


def test_goal_in_a_desk_run_anyway_does_not_chatter(office):
    desk = ReferenceTrajectory.load(OFFICE / "office_goal_in_desk.csv", interpolation="linear")
    r = track(desk, "office", occupancy_map=office, progress=False, check=False)
    assert r.metrics["collisions"] == 0 and not r.metrics["reached_end"]
    assert r.metrics["mode_switches"] <= 3
    hold = r.mode == HOLD
    assert hold.any()
    held = r.poses[hold, :2]
    assert np.max(np.linalg.norm(held - held[0], axis=1)) <= 0.005
    assert np.all(r.speed[hold][1:] <= 1e-6)  # held still, not driven to hold position
    # it ended soon after stalling, not at the 60 s timeout
    assert r.metrics["duration"] <= desk.duration + 15.0


def test_a_reference_through_the_wall_beside_a_door_is_caught_up_through_the_door(office):
    ref = ReferenceTrajectory([0.0, 12.0, 20.0], [(2.0, 3.0, 0.9), (5.0, 6.0, 0.0), (8.5, 6.0, 0.0)],
                              interpolation="linear")  # fmt: skip
    r = track(ref, "office", occupancy_map=office, progress=False)
    assert r.metrics["collisions"] == 0 and r.metrics["reached_end"]
    assert through(r.poses, SOUTH_WALL, SOUTH_DOOR)
    assert r.metrics["mode_switches"] <= 4
    switches = r.t[1:][r.mode[1:] != r.mode[:-1]]
    for iv in r.interventions:
        assert np.sum((switches >= iv.t_start - 1.0) & (switches <= iv.t_end + 1.0)) <= 4


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sos_nav.cli", *args], capture_output=True, text=True, cwd=ROOT)


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--robot", str(OFFICE / "wide_robot.toml")], "narrowest passage on the way is 0.75-0.82 m wide"),
        (["--robot", "Triangel"], "unknown robot 'Triangel'"),
        (["--robot", "polygon:0.3,0;0,0.2"], "at least 3 vertices"),
        (["--env-arg", "lidar_beam=10"], "unknown env option(s) lidar_beam for SOSNav/Map-v0; valid options:"),
        (["--resolution", "0.1"], "resolution"),
    ],
)
def test_cli_bad_input_is_one_line_without_a_traceback(extra, message):
    out = run_cli("track", "--trajectory", str(OFFICE / "office_route.csv"), "--interpolate", "linear",
                  "--map", str(OFFICE / "office.yaml"), "--no-progress", *extra)  # fmt: skip
    assert out.returncode == 2
    assert message in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert "Traceback" not in out.stderr and "pybullet build time" not in out.stdout + out.stderr


def test_cli_plain_negative_origin_and_robot_forms():
    from sos_nav.cli import _plain_negative_values

    assert _plain_negative_values(["track", "--origin", "-1,0", "--seed", "-3"]) == [
        "track", "--origin=-1,0", "--seed", "-3"
    ]  # fmt: skip
    out = run_cli("track", "--trajectory", str(OFFICE / "office_route.csv"), "--map", str(OFFICE / "office.png"),
                  "--resolution", "0.05", "--origin", "-30,-1.5", "--robot", "RECTANGLE", "--no-progress")  # fmt: skip
    # The negative origin was read: the map now spans x [-30, -10], and the route lies outside it.
    assert out.returncode == 2 and "Traceback" not in out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert "outside the world" in last and "x [-30.000, -10.000]" in last and "y [-1.500, 10.500]" in last
    # the sparse-waypoint warning came first, as one logged line
    assert sum("screw interpolation" in line for line in out.stderr.splitlines()) == 1


def test_a_path_that_bulges_off_the_map_between_samples_is_refused(office):
    """Both samples are on the map; the screw arc between them (the yaw turning by 3 rad over a
    16 m chord: radius 8.0 m, sagitta 7.5 m) leaves it to the south."""
    ref = ReferenceTrajectory([0.0, 60.0], [(2.0, 1.0, 0.0), (18.0, 1.0, 3.0)])
    lowest = ref.path_points(0.05)[:, 1].min()
    assert lowest < -6.0
    with pytest.raises(ValueError, match="path between samples reaches .* outside the world"):
        track(ref, "office", occupancy_map=office, progress=False)
