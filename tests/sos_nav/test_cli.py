"""The sos-nav command: help, errors, and small reproductions that write their reports."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sos_nav.cli import main


@pytest.mark.parametrize("command", ["lturn", "forest", "a1", "track", "train"])
def test_help_for_each_command(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    assert f"sos-nav {command}" in capsys.readouterr().out


def test_console_script_is_installed():
    script = Path(sys.executable).parent / "sos-nav"  # pip puts console scripts beside the interpreter
    assert script.exists(), "sos-nav is not installed: pip install -e ."
    out = subprocess.run([str(script), "--help"], capture_output=True, text=True, check=True)
    assert "lturn" in out.stdout and "forest" in out.stdout


@pytest.mark.parametrize(
    "argv, message",
    [
        (["forest", "--methods", "sos,teleport"], "unknown method"),
        (["forest", "--runs", "0"], "--runs must be >= 1"),
        (["lturn", "--robots", "square"], "unknown robot"),
        (["a1", "--workers", "0"], "--workers must be >= 1"),
        (["forest", "--env-arg", "length"], "key=value"),
    ],
)
def test_bad_arguments_name_the_problem(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_lturn_table_one_every_geometry_collision_free(tmp_path, capsys):
    """Acceptance: every L-turn geometry completes with 0 collisions; times beside the paper's."""
    assert main(["lturn", "--out", str(tmp_path), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert f"report: {tmp_path / 'lturn.md'}" in out
    with open(tmp_path / "lturn.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["robot"] for r in rows] == ["triangle", "diamond", "hexagon", "ellipse", "rectangle"]
    assert all(r["reached_goal"] == "1" and r["collisions"] == "0" and r["uncertified_commands"] == "0" for r in rows)
    md = (tmp_path / "lturn.md").read_text()
    assert "8.71 / 42.66 / 15.36" in md and "![trajectories](lturn.png)" in md
    assert (tmp_path / "lturn.png").stat().st_size > 10_000


def test_short_forest_sweep_writes_tables_ii_and_iii(tmp_path, capsys):
    argv = ["forest", "--runs", "2", "--methods", "sos,rmp_aggressive,cbf", "--max-steps", "100"]
    argv += ["--env-arg", "length=12", "--out", str(tmp_path), "--name", "f", "--no-progress"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "Table II" in out and "Table III" in out and "report:" in out
    md = (tmp_path / "f.md").read_text()
    assert "| metric | Ours (SOS) | paper | RMP (agg.) | paper | Circle CBF | paper |" in md
    with open(tmp_path / "f.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["method"], r["seed"]) for r in rows] == [(m, s) for m in ("sos", "rmp_aggressive", "cbf") for s in "01"]
    assert (tmp_path / "f.png").stat().st_size > 10_000


def test_ray_backend_without_ray_is_a_clear_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)
    assert main(["forest", "--runs", "1", "--backend", "ray", "--max-steps", "5", "--out", str(tmp_path)]) == 2
    assert "pip install 'sos-nav[cluster]'" in capsys.readouterr().err


def test_track_on_a_built_in_world_and_on_a_png_map(tmp_path, capsys):
    from envs import OccupancyMap
    from envs.worlds import lturn_world

    from .test_tracking import WIDE, corner_reference

    csv_path = corner_reference().to_csv(tmp_path / "ref.csv")
    argv = ["track", "--trajectory", str(csv_path), "--world", "lturn", "--env-arg", "corridor_width=1.0"]
    assert main([*argv, "--out", str(tmp_path), "--name", "a", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "summary: RMS position error" in out and "0 collisions" in out and f"report: {tmp_path / 'a.md'}" in out
    grid = OccupancyMap.from_world_map(lturn_world(**WIDE).map, 0.05)
    png = grid.save_png(tmp_path / "lturn.png")
    origin = f"{grid.origin[0]},{grid.origin[1]}"
    argv = ["track", "--trajectory", str(csv_path), "--map", str(png), "--resolution", "0.05", f"--origin={origin}"]
    assert main([*argv, "--out", str(tmp_path), "--name", "b", "--no-progress"]) == 0
    a = (tmp_path / "a.csv").read_text().splitlines()
    b = (tmp_path / "b.csv").read_text().splitlines()
    assert a == b  # the same run, step for step


@pytest.mark.parametrize(
    "content, extra, message",
    [
        ("t,x,y,yaw\n0,0.6,0.5,0\n0,1.0,0.5,0\n", [], "line 3: time"),
        ("t,x,y\n0,0.6,0.5\n1,1.0,0.5\n", [], "missing column"),
        ("t,x,y,yaw\n0,0.6,0.5,0\n1,nan,0.5,0\n", [], "line 3: NaN in x"),
        ("t,x,y,yaw\n0,0.6,0.5,0\n1,1.0,0.5,0\n", ["--map", "m.png"], "needs its resolution"),
        ("t,x,y,yaw\n0,0.6,0.5,0\n1,1.0,0.5,0\n", ["--map", "m.png", "--resolution", "0"], "resolution"),
    ],
)
def test_track_bad_input_names_the_line_or_option(tmp_path, monkeypatch, capsys, content, extra, message):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "ref.csv").write_text(content)
    from envs import OccupancyMap

    OccupancyMap(np.zeros((10, 10)), 0.1).save_png(tmp_path / "m.png")
    assert main(["track", "--trajectory", "ref.csv", *(extra or ["--world", "lturn"])]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
