"""The sos-nav command: help, errors, and small reproductions that write their reports."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import pytest

from sos_nav.cli import main


@pytest.mark.parametrize("command", ["lturn", "forest", "a1", "train"])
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
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_lturn_table_one_every_geometry_collision_free(tmp_path, capsys):
    """Acceptance: every L-turn geometry completes with 0 collisions; times beside the paper's."""
    assert main(["lturn", "--out", str(tmp_path), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert f"report: {tmp_path / 'lturn.md'}" in out
    with open(tmp_path / "lturn.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["robot"] for r in rows] == ["triangle", "diamond", "hexagon", "ellipse"]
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
    with pytest.raises(SystemExit):
        main(["forest", "--runs", "1", "--backend", "ray", "--max-steps", "5", "--out", str(tmp_path)])
    assert "pip install 'sos-nav[cluster]'" in capsys.readouterr().err
