"""The fault matrix (sos-nav stress): its scenarios, option parsing, aggregates and reports, and acceptance."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from envs.faults import Faults
from sos_nav import stress
from sos_nav.cli import main
from sos_nav.evaluation import METHODS, Job, RunResult
from sos_nav.stress import (
    SCENARIOS,
    STRESS_MATRIX,
    Scenario,
    StressResult,
    group_tables,
    overview_table,
    parse_scenarios,
    parse_seeds,
    stress_rows,
    summarize_stress,
    write_stress_report,
)


# ----------------------------------------------------------------------------------------------
def test_matrix_has_every_fault_at_two_levels_and_the_movers():
    assert STRESS_MATRIX[0] == Scenario("nominal", "nominal", "forest", {})
    levels: dict[str, list] = {}
    for s in STRESS_MATRIX:
        Faults.coerce(s.faults)  # every setting is one the fault model accepts
        if s.group in ("sensor", "timing", "actuation"):
            (fault, value), *rest = s.faults.items()
            levels.setdefault(fault, []).append((value, dict(rest)))
    assert levels == {
        "beam_dropout": [(0.3, {}), (0.6, {})],
        "scan_blackout": [(0.1, {}), (0.2, {})],
        "spurious_returns": [(5, {}), (20, {})],
        "range_noise": [(0.01, {}), (0.03, {})],
        "range_bias": [(0.02, {}), (0.05, {})],
        "scan_latency": [(0.05, {}), (0.1, {"scan_rate": 10})],
        "scan_rate": [(20, {}), (10, {})],
        "command_latency": [(0.03, {}), (0.06, {})],
        "twist_error": [(0.08, {}), (0.15, {})],
        "odometry_noise": [(0.02, {}), (0.05, {})],
    }
    assert SCENARIOS["combined"].faults == {
        "beam_dropout": 0.6,
        "scan_blackout": 0.2,
        "scan_latency": 0.1,
        "scan_rate": 10,
        "command_latency": 0.06,
        "twist_error": 0.15,
    }
    assert SCENARIOS["forest_movers"] == Scenario(
        "forest_movers", "movers", "forest", {"movers": 10, "mover_speed": 0.8}
    )
    assert SCENARIOS["crowd"] == Scenario("crowd", "movers", "crowd", {})
    assert all(s.robot == "rectangle" for s in STRESS_MATRIX if s.world == "forest")
    assert SCENARIOS["a1_disturbed"].world == "indoor" and SCENARIOS["a1_disturbed"].robot == "a1"
    assert SCENARIOS["a1_disturbed"].faults == {"push": 3.0, "push_interval": 2.0, "payload": 5.0, "friction": 0.5}
    assert len(STRESS_MATRIX) == 1 + 20 + 1 + 2 + 1


@pytest.mark.parametrize(
    "text, seeds",
    [("3", [0, 1, 2]), ("0-9", list(range(10))), ("4-4", [4]), ("5,", [5]), ("0,3,7-9", [0, 3, 7, 8, 9])],
)
def test_parse_seeds(text, seeds):
    assert parse_seeds(text) == seeds


@pytest.mark.parametrize(
    "text, message",
    [
        ("", "none given"),
        ("0", "a count must be >= 1, got '0'"),
        ("ten", "'ten' is not a count"),
        ("9-0", "range '9-0' ends before it starts"),
        ("0-x", "bad item '0-x'"),
        ("1,,2", "empty item in '1,,2'"),
        ("2,-1", "bad item '-1'"),
    ],
)
def test_parse_seeds_names_the_bad_value(text, message):
    with pytest.raises(ValueError, match="seeds") as exc:
        parse_seeds(text)
    assert message in str(exc.value)


def test_parse_scenarios_expands_groups_in_matrix_order():
    assert [s.name for s in parse_scenarios("movers,nominal")] == ["nominal", "forest_movers", "crowd"]
    assert [s.name for s in parse_scenarios("scan_latency, beam_dropout=0.6")] == [
        "beam_dropout=0.6",
        "scan_latency=0.05",
        "scan_latency=0.1+scan_rate=10",
    ]
    assert {s.group for s in parse_scenarios("timing")} == {"timing"}
    assert len(parse_scenarios("sensor")) == 10 and len(parse_scenarios("actuation")) == 4
    assert [s.name for s in parse_scenarios("acceptance")] == [*stress.ACCEPTANCE_FAULTS, "forest_movers", "crowd"]
    assert parse_scenarios("all") == list(STRESS_MATRIX)
    with pytest.raises(ValueError, match=r"unknown scenario\(s\) \['gravity'\]"):
        parse_scenarios("sensor,gravity")
    with pytest.raises(ValueError, match="none given"):
        parse_scenarios(" , ")


def test_a_bad_scenario_fails_before_any_run():
    with pytest.raises(ValueError, match="unknown world 'moon'"):
        Scenario("x", "sensor", "moon")
    bad = Scenario("bad", "sensor", "forest", {"faults": {"beam_dropout": 1.5}})
    with pytest.raises(ValueError, match=r"scenario 'bad'.*beam_dropout"):
        stress.run_stress(["sos"], [bad], [0], progress=False)
    with pytest.raises(ValueError, match="unknown or no method"):
        stress.run_stress(["teleport"], [SCENARIOS["nominal"]], [0], progress=False)
    with pytest.raises(ValueError, match="faults come from the scenarios"):
        stress.make_stress_jobs(["sos"], [SCENARIOS["nominal"]], [0], {"faults": {"beam_dropout": 0.1}})


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--seeds", "9-0"], "range '9-0' ends before it starts"),
        (["--seeds", "0"], "a count must be >= 1, got '0'"),
        (["--scenarios", "sensor,gravity"], "unknown scenario(s) ['gravity']"),
        (["--methods", "sos,teleport"], "unknown method"),
        (["--workers", "0"], "--workers must be >= 1"),
        (["--max-steps", "0"], "--max-steps must be >= 1"),
        (["--env-arg", "faults={}"], "faults come from the scenarios"),
    ],
)
def test_cli_bad_arguments_name_the_problem(argv, message, capsys):
    assert main(["stress", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_cli_help_and_list(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["stress", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "sos-nav stress" in out and "--scenarios" in out and "--seeds" in out
    assert main(["stress", "--list"]) == 0
    out = capsys.readouterr().out
    assert "| scan_latency=0.1+scan_rate=10 | timing |" in out and "acceptance:" in out


# ----------------------------------------------------------------------------------------------
def fake_run(method, seed, *, coll=0, at_fault=0, movers=0, stopped=0, reached=True, t=80.0, clear=0.05, pen=0.0,
             falls=0, uncertified=0, world="forest") -> RunResult:  # fmt: skip
    metrics = {
        "collisions": coll,
        "at_fault_collisions": at_fault,
        "mover_collisions": movers,
        "not_at_fault_collisions": stopped,
        "success": reached and at_fault == 0 and falls == 0,  # as envs.episode_metrics defines it
        "reached_goal": reached,
        "traversing_time": t,
        "min_clearance": clear,
        "max_penetration": pen,
        "falls": falls,
        "steps": int(t * 50),
    }
    z = np.zeros((0, 3))
    return RunResult(
        Job(world, method, "rectangle", seed), metrics, {}, uncertified, np.zeros((2, 3)), 1.0, z, z, (0, 1, 0, 1),
        np.eye(2), np.zeros(3), np.zeros((2, 2)),
    )  # fmt: skip


CROWD = SCENARIOS["crowd"]
NOMINAL = SCENARIOS["nominal"]


def synthetic() -> StressResult:
    runs = [
        # A person walks into the stopped robot (not at fault): still a success, counted apart.
        (CROWD, fake_run("sos", 0, coll=1, movers=1, stopped=1, t=60.0, clear=0.02)),
        (CROWD, fake_run("sos", 1, t=70.0, clear=0.04)),
        (CROWD, fake_run("sos", 2, reached=False, t=300.0, clear=0.03, uncertified=2)),
        # The robot drives into a person and into a tree: at fault, not a success even at the goal.
        (CROWD, fake_run("cbf", 0, coll=3, at_fault=2, movers=2, stopped=1, t=50.0, clear=-0.01, pen=0.004)),
        (CROWD, fake_run("cbf", 1, t=90.0, uncertified=5)),
        (CROWD, fake_run("cbf", 2, t=100.0)),
        (NOMINAL, fake_run("sos", 0, t=80.0)),
        (NOMINAL, fake_run("cbf", 0, coll=1, at_fault=1, t=85.0, pen=0.0015)),
    ]
    return StressResult([NOMINAL, CROWD], ["sos", "cbf"], [0, 1, 2], runs, stress_rows(runs), 12.0, 2, "process")


def test_aggregates_by_hand():
    result = synthetic()
    rows = {(r["scenario"], r["method"]): r for r in result.rows}
    assert list(rows) == [("crowd", "sos"), ("crowd", "cbf"), ("nominal", "sos"), ("nominal", "cbf")]
    sos, cbf = rows["crowd", "sos"], rows["crowd", "cbf"]
    assert (sos["runs"], sos["collisions"], sos["runs_with_collision"]) == (3, 1, 1)
    assert (sos["at_fault_collisions"], sos["mover_collisions"], sos["not_at_fault_collisions"]) == (0, 1, 1)
    assert sos["success_rate"] == pytest.approx(2 / 3) and sos["reached_goal_rate"] == pytest.approx(2 / 3)
    assert sos["mean_time_to_goal_s"] == pytest.approx(65.0)  # the two successful runs only
    assert sos["min_clearance_m"] == pytest.approx(0.02) and sos["uncertified_commands"] == 2
    assert (cbf["collisions"], cbf["runs_with_collision"], cbf["at_fault_collisions"]) == (3, 1, 2)
    assert cbf["success_rate"] == pytest.approx(2 / 3) and cbf["reached_goal_rate"] == 1.0
    assert cbf["mean_time_to_goal_s"] == pytest.approx(95.0)
    assert cbf["max_penetration_mm"] == pytest.approx(4.0) and cbf["min_clearance_m"] == pytest.approx(-0.01)
    none = summarize_stress(NOMINAL, "sos", [fake_run("sos", 0, reached=False)])
    assert none["success_rate"] == 0.0 and math.isnan(none["mean_time_to_goal_s"])


def test_tables_put_methods_side_by_side():
    result = synthetic()
    overview = overview_table(result).splitlines()
    assert overview[0] == "| scenario | group | Ours (SOS) | Circle CBF |"
    assert overview[2] == "| nominal | nominal | 100 % / 0 / 0 | 0 % / 1 / 1 |"
    assert overview[3] == "| crowd | movers | 67 % / 1 / 0 | 67 % / 3 / 2 |"
    text = group_tables(result)
    assert "## Nominal (no fault)" in text and "## Moving people" in text and "## Sensor faults" not in text
    lines = text.splitlines()
    assert "| scenario | metric | Ours (SOS) | Circle CBF |" in lines
    assert "| crowd | runs | 3 | 3 |" in lines
    assert "|  | success (goal, no at-fault collision) | 67 % (2/3) | 67 % (2/3) |" in lines
    assert "|  | not-at-fault contacts (mover into the stopped robot) | 1 | 1 |" in lines
    assert "|  | max penetration (mm) | 0.0 | 1.5 |" in lines
    assert "|  | mean time to goal, successful runs (s) | 65.0 | 95.0 |" in lines
    assert "falls" not in text  # no legged world, no fall
    fallen = [(NOMINAL, fake_run("sos", 0, falls=1))]
    falls = StressResult([NOMINAL], ["sos"], [0], fallen, stress_rows(fallen), 1.0, 1, "process")
    assert "|  | falls | 1 |" in group_tables(falls)


def test_synthetic_report_files(tmp_path):
    report = write_stress_report(synthetic(), tmp_path, "s", "sos-nav stress --scenarios nominal,crowd")
    md = report.markdown.read_text()
    assert "`sos-nav stress --scenarios nominal,crowd`" in md and "8 runs in 12 s on " in md
    assert "2 worker(s) (process backend)" in md and "![success and collisions per scenario](s.png)" in md
    assert "| crowd | movers | SOSNav/Crowd-v0 (rectangle), defaults |" in md
    assert report.figure.stat().st_size > 10_000
    assert report.csv.name == "s.csv" and report.runs_csv.name == "s_runs.csv"


# ----------------------------------------------------------------------------------------------
def _read(path: Path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


def _recompute(runs: list[dict]) -> dict:
    """The aggregates of some per-run CSV rows, computed here from the columns alone."""
    ok = [r for r in runs if r["reached_goal"] == "1" and r["at_fault_collisions"] == "0" and r["falls"] == "0"]
    return {
        "runs": len(runs),
        "collisions": sum(int(r["collisions"]) for r in runs),
        "runs_with_collision": sum(int(r["collisions"]) > 0 for r in runs),
        "at_fault_collisions": sum(int(r["at_fault_collisions"]) for r in runs),
        "mover_collisions": sum(int(r["mover_collisions"]) for r in runs),
        "not_at_fault_collisions": sum(int(r["not_at_fault_collisions"]) for r in runs),
        "max_penetration_mm": 1e3 * max(float(r["max_penetration_m"]) for r in runs),
        "success_rate": len(ok) / len(runs),
        "reached_goal_rate": sum(r["reached_goal"] == "1" for r in runs) / len(runs),
        "mean_time_to_goal_s": float(np.mean([float(r["traversing_time_s"]) for r in ok])) if ok else float("nan"),
        "min_clearance_m": min(float(r["min_clearance_m"]) for r in runs),
        "uncertified_commands": sum(int(r["uncertified_commands"]) for r in runs),
        "falls": sum(int(r["falls"]) for r in runs),
    }


def test_tiny_matrix_end_to_end(tmp_path):
    """One fault scenario, two methods, one seed, 150 steps: files and tables against the runs."""
    scenario = SCENARIOS["beam_dropout=0.6"]
    report = stress.stress([scenario], ["sos", "cbf"], [1], out=tmp_path, name="t", progress=False, max_steps=150,
                           command="sos-nav stress --scenarios beam_dropout=0.6")  # fmt: skip
    results = report.results
    assert [(r.job.method, r.job.seed, r.job.robot) for r in results] == [
        ("sos", 1, "rectangle"),
        ("cbf", 1, "rectangle"),
    ]
    assert all(r.job.env_kwargs == {"faults": {"beam_dropout": 0.6}} and r.job.max_steps == 150 for r in results)
    assert all(r.metrics["steps"] <= 150 for r in results)
    runs = _read(tmp_path / "t_runs.csv")
    # The per-run CSV is the runs' own metrics.
    for row, r in zip(runs, results, strict=True):
        m = r.metrics
        assert (row["scenario"], row["method"], int(row["seed"])) == ("beam_dropout=0.6", r.job.method, 1)
        for key in ("collisions", "at_fault_collisions", "mover_collisions", "not_at_fault_collisions", "falls"):
            assert int(row[key]) == m[key], key
        assert int(row["reached_goal"]) == m["reached_goal"] and int(row["success"]) == m["success"]
        assert int(row["uncertified_commands"]) == r.uncertified
        assert float(row["min_clearance_m"]) == m["min_clearance"]
        assert float(row["max_penetration_m"]) == m["max_penetration"]
        assert float(row["traversing_time_s"]) == m["traversing_time"]
    # The aggregate CSV and the tables agree with aggregates recomputed from the per-run CSV.
    summary = _read(tmp_path / "t.csv")
    assert [(r["scenario"], r["method"]) for r in summary] == [("beam_dropout=0.6", "sos"), ("beam_dropout=0.6", "cbf")]
    md = (tmp_path / "t.md").read_text()
    for row in summary:
        truth = _recompute([r for r in runs if r["method"] == row["method"]])
        for key, value in truth.items():
            np.testing.assert_allclose(float(row[key]), value, rtol=1e-12, err_msg=key)
    truth = {m: _recompute([r for r in runs if r["method"] == m]) for m in ("sos", "cbf")}
    cells = " | ".join(f"{100 * truth[m]['success_rate']:.0f} % / {truth[m]['collisions']} / "
                       f"{truth[m]['at_fault_collisions']}" for m in ("sos", "cbf"))  # fmt: skip
    assert f"| beam_dropout=0.6 | sensor | {cells} |" in md
    row = "|  | min clearance over all runs (m) | " + " | ".join(
        f"{truth[m]['min_clearance_m']:.3f}" for m in ("sos", "cbf")
    )
    assert row + " |" in md
    assert "## Sensor faults" in md and "| scenario | metric | Ours (SOS) | Circle CBF |" in md
    assert "2 runs in " in md and "at most 150 steps per run" in md
    assert (tmp_path / "t.png").stat().st_size > 10_000


def test_cli_stress_writes_the_report(tmp_path, capsys):
    argv = ["stress", "--scenarios", "nominal", "--methods", "sos", "--seeds", "1", "--max-steps", "40"]
    assert main([*argv, "--out", str(tmp_path), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "| nominal | nominal |" in out and f"report: {tmp_path / 'stress.md'}" in out
    assert {p.name for p in tmp_path.iterdir()} == {"stress.md", "stress.csv", "stress_runs.csv", "stress.png"}
    assert [(r["scenario"], r["method"], r["seed"]) for r in _read(tmp_path / "stress_runs.csv")] == [
        ("nominal", "sos", "0")
    ]


# ----------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_acceptance_ours_under_faults_and_among_movers(tmp_path):
    """Ours on forests 0-9 under each acceptance fault: 0 collisions, >= 90 % success; among movers
    (30 forests with 10 people at 0.8 m/s, 20 crowds): 0 at-fault collisions, >= 80 % success."""
    faults = [SCENARIOS[n] for n in stress.ACCEPTANCE_FAULTS]
    stress.make_stress_jobs(["sos"], [*faults, SCENARIOS["forest_movers"], SCENARIOS["crowd"]], [0])  # fail fast
    parts = [
        stress.run_stress(["sos"], faults, range(10), workers=2, progress=False),
        stress.run_stress(["sos"], [SCENARIOS["forest_movers"]], range(30), workers=2, progress=False),
        stress.run_stress(["sos"], [SCENARIOS["crowd"]], range(20), workers=2, progress=False),
    ]
    for k, part in enumerate(parts):
        write_stress_report(part, tmp_path, f"acceptance_{k}")
    rows = {r["scenario"]: r for part in parts for r in part.rows}
    assert list(rows) == [*stress.ACCEPTANCE_FAULTS, "forest_movers", "crowd"]
    failed = []
    for name in stress.ACCEPTANCE_FAULTS:
        r = rows[name]
        if r["runs"] != 10 or r["collisions"] != 0 or r["success_rate"] < 0.9:
            failed.append(r)
    for name, runs in (("forest_movers", 30), ("crowd", 20)):
        r = rows[name]
        if r["runs"] != runs or r["at_fault_collisions"] != 0 or r["success_rate"] < 0.8:
            failed.append(r)
    assert not failed, "\n".join(str(r) for r in failed)
    assert METHODS["sos"][0] in (tmp_path / "acceptance_0.md").read_text()
