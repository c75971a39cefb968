from . import load_script


def test_bench_solver_writes_a_table(tmp_path):
    mod = load_script("bench_solver")
    out = tmp_path / "bench.md"
    assert mod.main(["--scenarios", "3", "--output", str(out)]) == 0
    text = out.read_text()
    for name in ("triangle", "diamond", "hexagon", "ellipse", "rectangle"):
        assert f"| {name} |" in text
    assert "speed-up" in text
