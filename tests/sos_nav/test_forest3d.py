"""``sos-nav forest3d``: the report's numbers come from the runs (checked against the CSV and
recomputed from the recorded episodes), and bad arguments get one line and exit status 2."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from sos_nav.cli import main
from sos_nav.forest3d import _job, roll_deg, route_distance


def test_route_distance_and_roll_against_closed_forms():
    route = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [2.0, 2.0, 0.0]])
    pts = np.array([[1.0, 0.5, 0.0], [3.0, 1.0, 0.0], [-1.0, 0.0, 1.0], [2.0, 3.0, 0.0]])
    assert np.allclose(route_distance(pts, route), [0.5, 1.0, np.sqrt(2.0), 1.0])
    for a in (0.0, 30.0, 90.0):
        c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
        assert roll_deg(np.array([[1, 0, 0], [0, c, -s], [0, s, c]])) == pytest.approx(a)


def test_a_tracking_run_reports_what_happened():
    run = _job(("track", "box", 0, {"length": 12.0, "world_options": {"gate_x": 6.0}}, None))
    assert run.success and run.collisions == 0 and run.uncertified == 0
    assert run.gate_roll_deg > 60.0 and run.gate_gap < 0.5  # rolled through a slot narrower than the body
    assert run.steps == len(run.poses) and run.sim_time == pytest.approx(run.steps * 0.1)
    positions = np.array([p for p, _ in run.poses])
    assert np.linalg.norm(positions[-1] - run.world.goal.translation) <= 0.3
    driven = np.linalg.norm(np.diff(np.vstack([run.world.start.translation, positions]), axis=0), axis=1).sum()
    assert run.eta == pytest.approx(driven / 10.0)


def test_cli_writes_the_report(tmp_path):
    rc = main(
        [
            "forest3d",
            "--runs",
            "1",
            "--robots",
            "ellipsoid",
            "--random-steps",
            "30",
            "--planar-steps",
            "10",
            "--workers",
            "1",
            "--env-arg",
            "length=12",
            "--out",
            str(tmp_path),
            "--no-progress",
        ]
    )
    assert rc == 0
    text = (tmp_path / "forest3d.md").read_text()
    assert "## Random policy behind the SafetyFilter" in text and "planar Forest-v0" in text
    rows = list(csv.DictReader(open(tmp_path / "forest3d.csv")))
    assert [r["kind"] for r in rows] == ["track", "track (faults)", "random (uniform)", "random (forward)"]
    for track, faults in zip(rows[:2], ("-", "yes"), strict=True):
        success = "1/1" if track["success"] == "True" else "0/1"
        assert f"| ellipsoid | {faults} | 1 | {success} | {track['contacts']} |" in text
    assert (tmp_path / "forest3d.png").stat().st_size > 10_000


@pytest.mark.parametrize(
    "args, message",
    [
        (["--robots", "rectangle"], "unknown or no bodies"),
        (["--runs", "0"], "--runs must be >= 1"),
        (["--env-arg", "robot=box"], "--robots"),
        (["--env-arg", "bogus=1"], "unknown env option"),
        (["--random-steps", "-1"], ">= 0"),
    ],
)
def test_bad_arguments(args, message, capsys):
    assert main(["forest3d", *args, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
