"""Smoke test of ``lapctl bench --quick --json`` as a subprocess: shape and finite figures only
(speed is measured by the benchmark itself, never asserted here)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest


def _finite(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


@pytest.mark.integration
def test_quick_json_has_every_required_key_with_finite_numbers() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "lapctl", "bench", "--quick", "--json"],
        capture_output=True, text=True, timeout=300, check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    res = json.loads(proc.stdout)  # only JSON on stdout
    presets = {"classical", "fully_tracking", "visionsafe", "visionsafe_enhanced"}
    assert set(res["cycle_us"]) == presets
    for preset in presets:
        assert set(res["cycle_us"][preset]) == {"daqp", "piqp", "osqp", "clarabel"}
        for stats in res["cycle_us"][preset].values():
            assert all(_finite(stats[k]) for k in ("p50", "p99", "max"))
            assert 0.0 <= stats["p50"] <= stats["p99"] <= stats["max"]
    # The default method really ran its QP: active cycles with a positive cycle time.
    daqp = res["cycle_us"]["visionsafe_enhanced"]["daqp"]
    assert daqp["p50"] > 0.0
    assert res["closed_loop"]["visionsafe_enhanced"]["daqp"]["active_share"] > 0.5
    loop = res["loop"]
    assert loop["rate_hz"] == 100.0
    assert _finite(loop["period_error_us"]["p50"]) and _finite(loop["period_error_us"]["p99"])
    assert _finite(loop["max_sustained_hz"])
    assert _finite(res["e2e_latency_us"]["p50"]) and _finite(res["e2e_latency_us"]["p99"])
    assert res["e2e_latency_us"]["keypoint_triggered"]["samples"] > 0
    assert _finite(res["rss_mb"]) and res["rss_mb"] > 0.0
    # Solver agreement on the same QPs: PIQP's solution is DAQP's to a small tolerance.
    agree = res["solvers"]["visionsafe_enhanced"]["workspace"]["piqp"]
    assert agree["max_abs_diff_u0_rad_s"] < 1e-3
    # Issue 16's table: every figure present with its target and verdict, from this run.
    table = res["issue16"]
    assert set(table) == {"cycle_p50_us", "cycle_p99_us", "daemon_controller_over_bench_p50",
                          "e2e_keypoint_triggered_p50_us", "e2e_at_loop_rate_p50_us",
                          "max_sustained_hz", "eval_real_time_factor"}
    assert table["cycle_p50_us"]["value"] == daqp["p50"]
    for row in table.values():
        assert _finite(row["value"]) and row["met"] in (True, False)
        assert row["target"].startswith(("<= ", ">= "))
    anc = res["issue16_anchors"]
    assert anc["daqp_native_solve_us"]["p50"] > 0.0
    assert anc["qpsolvers_osqp_default_us"]["p50"] > 0.0
    assert anc["controller_cycle_us"]["p50"] == daqp["p50"]
    fa = res["e2e_latency_us"]["frame_aligned"]
    assert fa["samples"] > 0 and fa["frame_started_share"] > 0.0
    lean = res["lean_vs_reference"]
    for v in ("lean", "lean_numpy", "reference", "lean_paced", "lean_numpy_paced"):
        assert lean[v]["cycle"]["p50"] > 0.0
    st = res["startup"]   # issue 26: --help, ctl and status against python -c pass
    assert set(st) >= {"python_c_pass", "help", "ctl", "status"}
    assert all(st[k]["p50_ms"] > 0 for k in ("help", "ctl", "status"))
    prov = res["provenance"]
    assert prov["lapctl_version"] and len(prov["config_sha256"]) == 64
    assert prov["command"] == "lapctl bench --quick --json"
    sp = res["eval_speed"]
    assert sp["real_time_factor"] > 0.0 and sp["s_per_simulated_min"] > 0.0
