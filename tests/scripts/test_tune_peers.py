"""The tuning sweep's summary counts what its runs say (scripts/tune_peers.py)."""

from __future__ import annotations

from . import load_script

tune_peers = load_script("tune_peers")


def _row(method, setting, seed, success, collisions, t):
    return {
        "method": method,
        "setting": setting,
        "seed": seed,
        "success": success,
        "collisions": collisions,
        "traversing_time_s": t,
        "eta": 1.0 + 0.01 * (seed - 100),
        "min_clearance_m": 0.02 * (seed - 99),
        "optimization_avg_ms": 10.0,
        "wall_time_s": 1.0,
    }


def test_summary_counts_successes_and_averages_only_the_successful_runs():
    rows = [_row("dwa", "chosen", 100, True, 0, 80.0), _row("dwa", "chosen", 101, False, 2, 300.0)]
    rows += [_row("mppi", "chosen", 100, True, 1, 120.0)]
    table = {(r["method"], r["setting"]): r for r in tune_peers.summarize(rows)}
    dwa = table[("DWA", "chosen")]
    assert dwa["success"] == "1/2" and dwa["collisions"] == 2
    assert dwa["traversing (s)"] == "80.0" and dwa["eta"] == "1.000" and dwa["min clearance (m)"] == "0.020"
    assert table[("MPPI", "chosen")]["collisions"] == 1
    assert len(table) == 2  # settings without runs are left out


def test_every_setting_names_real_parameters():
    from agents import DWAParams, MPPIParams

    for method, _, params, _ in tune_peers.SETTINGS:
        cls = DWAParams if method == "dwa" else MPPIParams
        cls(**params)  # raises TypeError on a misspelt field, InputError on a bad value
