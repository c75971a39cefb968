"""The navigation and environment-benchmark scripts run end to end and write their reports."""

from __future__ import annotations

import csv

import pytest

from . import load_script

navigate = load_script("navigate")
bench_envs = load_script("bench_envs")


def test_navigate_writes_markdown_csv_and_figure(tmp_path):
    rows = navigate.main(["--env", "lturn", "--robots", "rectangle,ellipse", "--out", str(tmp_path), "--name", "t"])
    assert [r["robot"] for r in rows] == ["rectangle", "ellipse"]
    assert all(r["success"] == 1 and r["collisions"] == 0 for r in rows)
    with open(tmp_path / "t.csv") as f:
        assert len(list(csv.DictReader(f))) == 2
    assert "success 2/2" in (tmp_path / "t.md").read_text()
    assert (tmp_path / "t.png").stat().st_size > 10_000


def test_navigate_rejects_unknown_robots(tmp_path, capsys):
    with pytest.raises(SystemExit):
        navigate.main(["--robots", "square", "--out", str(tmp_path)])
    assert "unknown robot" in capsys.readouterr().err


def test_bench_envs_reports_both_tables(tmp_path):
    report = bench_envs.main(
        [
            "--scans",
            "20",
            "--steps",
            "50",
            "--num-envs",
            "2",
            "--vector-steps",
            "5",
            "--blocks",
            "1",
            "--out",
            str(tmp_path),
        ]
    )
    assert "Free-region extraction" in report and "steps/s" in report
    assert "vector N=2, analytic" in report and "x single PyBullet" in report
    assert (tmp_path / "bench_envs.md").read_text() == report
