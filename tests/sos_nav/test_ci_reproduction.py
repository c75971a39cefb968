"""A CI-sized reproduction of the headline claims, in the default test run.

The full reproductions (30 forests, 20 A1 rooms) are `make reproduce`; this runs the same code
paths on a few worlds and asserts what the README claims for our controller: the goal reached,
zero contacts of the true body on the whole motion, every executed command independently
certified (and none claimed certified without being so). A baseline runs beside it so that the
tables' machinery is exercised on both kinds of method.
"""

from __future__ import annotations

import csv

import pytest

from sos_nav.experiments import LTURN_ROBOTS, reproduce_forest, reproduce_indoor, reproduce_lturn


def assert_headline(results, label: str) -> None:
    for r in results:
        m, where = r.metrics, f"{label} {r.job.method} {r.job.robot} seed {r.job.seed}"
        assert m["reached_goal"], f"{where}: goal not reached"
        assert m["collisions"] == 0 and m["max_penetration"] == 0.0, f"{where}: {m['collisions']} contacts"
        assert r.uncertified == 0 and r.false_claims == 0, f"{where}: {r.uncertified} uncertified commands"
        assert m["min_clearance"] > 0.0


@pytest.fixture(scope="module")
def forest(tmp_path_factory):
    out = tmp_path_factory.mktemp("forest")
    return reproduce_forest(2, ("sos", "cbf"), workers=2, out=out, name="forest", progress=False), out


def test_two_forests_ours_and_a_baseline(forest):
    report, out = forest
    ours = [r for r in report.results if r.job.method == "sos"]
    assert [r.job.seed for r in ours] == [0, 1]
    assert_headline(ours, "forest")
    baseline = [r for r in report.results if r.job.method == "cbf"]
    assert len(baseline) == 2 and all(r.false_claims == 0 for r in baseline)
    # the report carries both methods, the independent-check row and one CSV row per run
    assert "Circle CBF" in report.text and "leaving the free region" in report.text
    with open(out / "forest.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 and {"uncertified_commands", "max_penetration_m"} <= set(rows[0])
    assert (out / "forest.png").stat().st_size > 10_000


def test_the_l_turn_with_every_geometry(tmp_path):
    report = reproduce_lturn(workers=2, out=tmp_path, progress=False)
    assert sorted(r.job.robot for r in report.results) == sorted(LTURN_ROBOTS)
    assert len(LTURN_ROBOTS) == 5
    assert_headline(report.results, "L-turn")


def test_one_a1_room(tmp_path):
    report = reproduce_indoor(1, workers=1, out=tmp_path, progress=False)
    (r,) = report.results
    assert_headline([r], "IndoorA1")
    assert r.metrics["falls"] == 0
