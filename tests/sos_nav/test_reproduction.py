"""The paper's acceptance numbers, on demand (``pytest -m slow``): 30 forests, 20 A1 rooms."""

from __future__ import annotations

import pytest

from sos_nav.experiments import reproduce_forest, reproduce_indoor
from sos_nav.reports import group_by, summarize

pytestmark = pytest.mark.slow


def test_forest_30_runs_ours_beats_the_papers_numbers_and_rmp_aggressive_reaches_the_goal(tmp_path):
    report = reproduce_forest(30, ("sos", "rmp_aggressive"), workers=2, out=tmp_path, progress=False)
    stats = {m: summarize(rs) for m, rs in group_by(report.results, "method").items()}
    ours = stats["sos"]
    assert ours["collisions"][1] == 0 and ours["collision_free_success_rate"] == 1.0
    assert ours["tracking_error"][2] <= 0.159 and ours["eta"] <= 1.148  # the paper's own numbers
    assert ours["uncertified"] == 0 and ours["false_claims"] == 0 and ours["max_penetration"] == 0.0
    assert stats["rmp_aggressive"]["success_rate"] >= 0.9  # as in the paper (100 %)
    assert (tmp_path / "forest.md").exists() and (tmp_path / "forest.png").exists()


def test_indoor_a1_20_rooms(tmp_path):
    """Seeds 0-19: every room crossed, no fall, no contact of any A1 link with any obstacle."""
    report = reproduce_indoor(20, workers=2, out=tmp_path, progress=False)
    s = summarize(report.results)
    assert s["collisions"][1] == 0 and s["falls"] == 0 and s["collision_free_success_rate"] == 1.0
    assert s["uncertified"] == 0 and s["false_claims"] == 0
    assert s["average_speed"] >= 0.4  # the paper's real A1


def test_forest_30_runs_dwa_and_mppi_reach_the_goal_in_80_percent(tmp_path):
    """Issue 18's acceptance line for the footprint-aware peers (their tuning: scripts/tune_peers.py)."""
    report = reproduce_forest(30, ("dwa", "mppi"), workers=2, out=tmp_path, progress=False)
    stats = {m: summarize(rs) for m, rs in group_by(report.results, "method").items()}
    for method in ("dwa", "mppi"):
        assert stats[method]["success_rate"] >= 0.8, method
        assert stats[method]["false_claims"] == 0  # they never claim a certificate
