"""The RL training script and the filter benchmark run end to end and write their reports."""

from __future__ import annotations

import csv

import pytest

pytest.importorskip("stable_baselines3")

from . import load_script  # noqa: E402

train_rl = load_script("train_rl")
bench_filter = load_script("bench_filter")


def test_train_rl_reports_both_arms_side_by_side(tmp_path):
    argv = [
        "--timesteps", "128", "--n-envs", "1", "--eval-episodes", "2", "--length", "8", "--max-episode-steps", "40",
        "--hp", "n_steps=64", "--hp", "batch_size=32", "--hp", "n_epochs=1", "--hp", "net_arch=16,16",
        "--out", str(tmp_path), "--name", "t", "--no-progress",
    ]  # fmt: skip
    rows = train_rl.main(argv)
    assert [r["arm"] for r in rows] == ["filtered", "unfiltered"]
    filtered = rows[0]
    assert filtered["train_collisions"] == 0 and filtered["eval_collisions"] == 0 and filtered["eval_uncertified"] == 0
    assert filtered["eval_collisions_sampled"] == 0
    run_dir = tmp_path / "t"
    for name in ("report.md", "summary.csv", "report.csv", "learning_curves.png", "eval_trajectories.png"):
        assert (run_dir / name).stat().st_size > 0, name
    with open(run_dir / "report.csv") as f:
        eval_rows = list(csv.DictReader(f))
    assert len(eval_rows) == 4 and {r["arm"] for r in eval_rows} == {"filtered", "unfiltered"}
    assert (run_dir / "ppo_filtered" / "model.zip").is_file() and (run_dir / "ppo_unfiltered" / "config.json").is_file()
    report = (run_dir / "report.md").read_text()
    assert "| filtered |" in report and "| unfiltered |" in report


def test_train_rl_on_the_batched_vector_env(tmp_path):
    argv = [
        "--filter", "on", "--vec-env", "vector", "--num-envs", "2", "--timesteps", "128", "--eval-episodes", "1",
        "--length", "8", "--max-episode-steps", "30", "--hp", "n_steps=32", "--hp", "batch_size=32",
        "--hp", "n_epochs=1", "--hp", "net_arch=16,16", "--out", str(tmp_path), "--name", "v", "--no-progress",
    ]  # fmt: skip
    (row,) = train_rl.main(argv)
    assert row["arm"] == "filtered" and row["timesteps"] >= 128 and row["train_episodes"] >= 2
    assert row["train_collisions"] == 0 and row["train_uncertified"] == 0 and row["eval_uncertified"] == 0
    assert "2 envs (vector)" in (tmp_path / "v" / "report.md").read_text()
    # The same with the worlds stepped in two processes (--workers 2).
    (row,) = train_rl.main([*argv[:-3], "--name", "w", "--workers", "2", "--no-progress"])
    assert row["timesteps"] >= 128 and row["train_collisions"] == 0 and row["train_uncertified"] == 0
    assert "2 envs (vector, 2 processes)" in (tmp_path / "w" / "report.md").read_text()


@pytest.mark.parametrize("extra", [["--workers", "2"], ["--vec-env", "vector", "--num-envs", "2", "--workers", "3"]])
def test_train_rl_refuses_workers_it_cannot_use(tmp_path, capsys, extra):
    with pytest.raises(SystemExit):
        train_rl.main([*extra, "--out", str(tmp_path)])
    assert "--workers needs --vec-env vector" in capsys.readouterr().err


def test_train_rl_rejects_unknown_hyperparameters(tmp_path, capsys):
    with pytest.raises(SystemExit):
        train_rl.main(["--hp", "n_step=3", "--out", str(tmp_path)])
    assert "unknown ppo hyperparameter" in capsys.readouterr().err


def test_bench_filter_writes_its_table(tmp_path):
    text = bench_filter.main(["--steps", "30", "--seeds", "1", "--out", str(tmp_path)])
    for case in ("bare controller", "tracker", "into nearest face", "random", "project always"):
        assert f"| {case} |" in text
    # The tracker's own commands are certified, so the filter lets every one of them pass.
    tracker_row = next(line for line in text.splitlines() if line.startswith("| tracker |"))
    assert tracker_row.split("|")[2].strip() == "0.0"
    assert (tmp_path / "bench_filter.md").read_text() == text
