import importlib.util
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "bench_solver.py"


def test_bench_solver_writes_a_table(tmp_path):
    spec = importlib.util.spec_from_file_location("bench_solver", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "bench.md"
    assert mod.main(["--scenarios", "3", "--output", str(out)]) == 0
    text = out.read_text()
    for name in ("triangle", "diamond", "hexagon", "ellipse", "rectangle"):
        assert f"| {name} |" in text
    assert "speed-up" in text
