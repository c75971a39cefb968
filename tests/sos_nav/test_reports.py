"""The sweep statistics and tables against numbers computed by hand."""

from __future__ import annotations

import numpy as np
import pytest

from sos_nav import paper
from sos_nav.evaluation import Job, RunResult
from sos_nav.reports import forest_tables, lturn_table, run_rows, summarize


def fake_run(method: str, seed: int, err: float, coll: int, reached: bool, eta: float, t: float, opt=(1.0, 3.0, 2.0)):
    metrics = {
        "tracking_error": err,
        "collisions": coll,
        "success": reached and coll == 0,
        "reached_goal": reached,
        "eta": eta,
        "path_length": 40.0,
        "traversing_time": t,
        "average_speed": 40.0 / t,
        "falls": 0,
        "map_processing_ms": {"min": 0.1, "max": 0.9, "avg": 0.5},
        "optimization_ms": dict(zip(("min", "max", "avg"), opt, strict=True)),
        "min_clearance": 0.05 * (seed + 1),
        "steps": int(t * 50),
    }
    z = np.zeros((0, 3))
    return RunResult(
        Job("forest", method, "rectangle", seed), metrics, {"ok": 3}, 0 if method == "sos" else 7,
        np.zeros((3, 3)), 1.0, z, z, (0, 36, 0, 8), np.eye(2), np.zeros(3), np.zeros((2, 2)),
    )  # fmt: skip


RUNS = [
    fake_run("rmp_aggressive", 0, 0.2, 0, True, 1.2, 80.0),
    fake_run("rmp_aggressive", 1, 0.3, 2, True, 1.4, 100.0),
    fake_run("rmp_aggressive", 2, 0.4, 1, False, 0.5, 300.0),
    fake_run("rmp_aggressive", 3, 0.1, 0, True, 1.0, 90.0),
]


def test_summary_statistics():
    s = summarize(RUNS)
    assert s["runs"] == 4
    assert s["tracking_error"] == pytest.approx((0.1, 0.4, 0.25))
    assert s["collisions"] == pytest.approx((0, 2, 0.75))
    assert s["success_rate"] == pytest.approx(0.75)  # reached the goal, collisions or not
    assert s["collision_free_success_rate"] == pytest.approx(0.5)
    assert s["eta"] == pytest.approx(np.mean([1.2, 1.4, 0.5, 1.0]))
    assert s["traversing_time_s"] == pytest.approx(90.0)  # only the runs that reached the goal
    assert s["uncertified"] == 28
    assert s["min_clearance"] == pytest.approx(0.05)


def test_forest_tables_put_ours_beside_the_paper():
    text = forest_tables(RUNS + [fake_run("sos", k, 0.05, 0, True, 1.1, 88.0) for k in range(4)])
    header = [line for line in text.splitlines() if line.startswith("| metric")][0]
    assert header.split(" | ")[1:] == ["RMP (agg.)", "paper", "Ours (SOS)", "paper |"]
    row = [line for line in text.splitlines() if line.startswith("| collisions per run")][0]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == "0 / 2 / 0.75" and cells[2] == "0 / 3 / 1.27" and cells[3] == "0 / 0 / 0.00"
    succ = [line for line in text.splitlines() if line.startswith("| success rate")][0]
    assert "75 %" in succ and "100 %" in succ
    assert f"{paper.FOREST['sos']['optimization_ms']:.2f}" in text and "0.250" in text


def test_lturn_table_uses_per_step_extremes():
    runs = [fake_run("sos", 0, 0.1, 0, True, 1.2, 9.0, opt=(0.4, 7.5, 1.1))]
    runs[0].job = Job("lturn", "sos", "triangle", 0)
    line = lturn_table(runs).splitlines()[2]
    assert "0.40 / 7.50 / 1.10" in line and "8.71 / 42.66 / 15.36" in line and "1/1" in line


def test_run_rows_one_per_run():
    rows = run_rows(RUNS)
    assert [r["seed"] for r in rows] == [0, 1, 2, 3]
    assert rows[2]["reached_goal"] == 0 and rows[1]["success"] == 0 and rows[0]["success"] == 1
