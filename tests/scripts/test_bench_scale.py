"""The speed-at-scale benchmark runs end to end on a tiny budget and writes every section."""

from __future__ import annotations

import re

from . import load_script

bench_scale = load_script("bench_scale")


def test_bench_scale_reports_every_section(tmp_path):
    report = bench_scale.main(
        ["--num-envs", "2", "--vector-steps", "3", "--blocks", "1", "--scenarios", "2", "--batch", "2"]
        + ["--out", str(tmp_path)]
    )
    for heading in ("vector env, N = 2", "behind the safety filter", "Table I", "solve_batch", "SE(3) solve"):
        assert heading in report
    assert "N=2, analytic, 2 processes" in report  # the vector env over two processes (default --workers 2)
    # every filtered command of the three envs (single, vector, vector over two processes) was
    # certified by the independent check
    filtered = report.split("behind the safety filter")[1].split("##")[0]
    assert re.findall(r"\| (\d+) \|\n", filtered) == ["0", "0", "0"]
    assert (tmp_path / "bench_scale.md").read_text() == report
