from . import load_script


def test_bench_solver_writes_a_table(tmp_path):
    mod = load_script("bench_solver")
    out = tmp_path / "bench.md"
    assert mod.main(["--scenarios", "3", "--output", str(out)]) == 0
    text = out.read_text()
    for name in ("triangle", "diamond", "hexagon", "ellipse", "rectangle"):
        assert f"| {name} |" in text
    assert "speed-up" in text
    assert "## The tail" in text and text.count("| met |") + text.count("| NOT met |") == 5  # one tail row a shape


def test_bench_solver_3d_writes_a_table(tmp_path):
    mod = load_script("bench_solver_3d")
    assert mod.main(["--scenarios", "2", "--planar", "--output-dir", str(tmp_path)]) == 0
    text = (tmp_path / "bench_solver_3d.md").read_text()
    rows = (
        "| box | staged (default) |",
        "| ellipsoid | localized alone, all vertices, iterative refinement, differenced polish (old default) |",
    )
    for row in (*rows, "| ellipsoid | unlocalized |", "planar motion"):
        assert row in text
    csv = (tmp_path / "bench_solver_3d.csv").read_text().splitlines()
    assert len(csv) == 9 and "containment violations" in csv[0]
    assert all(line.endswith(",0") for line in csv[1:])  # no violations
