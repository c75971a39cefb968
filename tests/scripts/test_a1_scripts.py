from . import load_script


def test_a1_tracking_writes_report_csv_and_plot(tmp_path):
    mod = load_script("a1_tracking")
    assert mod.main(["--duration", "4", "--stand-duration", "1", "--output-dir", str(tmp_path)]) == 0
    text = (tmp_path / "report.md").read_text()
    assert "RMS body linear velocity error" in text and "stand-still" in text
    assert (tmp_path / "timeseries.csv").read_text().count("\n") > 100
    assert (tmp_path / "tracking.png").stat().st_size > 1000


def test_bench_a1_prints_the_real_time_factor(capsys):
    mod = load_script("bench_a1")
    assert mod.main(["--seconds", "0.5", "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    assert "real-time factor" in out and "trotting" in out
