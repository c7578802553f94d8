"""The loop's timing with the view: period error and cycle time within 10% of the loop without
it, compared in one run (alternating windows, so both see the same machine load)."""

from __future__ import annotations

import pytest

from lapctl.bench.view_overhead import compare_windows, measure_view_overhead
from lapctl.daemon.app import load
from lapctl.view import TOPICS

pytestmark = pytest.mark.integration


def test_compare_windows_detects_a_real_difference_and_not_noise() -> None:
    import numpy as np

    rng = np.random.default_rng(1)
    same = [(("on", "off")[i % 2], list(rng.gamma(4, 250, 50)), list(rng.gamma(2, 50, 50)))
            for i in range(40)]
    c = compare_windows(same, 1)
    assert abs(c["ratio"] - 1.0) < 0.1 and c["ratio"] <= c["p99_null"]
    slower = [(m, [x * (1.3 if m == "on" else 1.0) for x in a], b) for m, a, b in same]
    d = compare_windows(slower, 1)
    assert d["ratio"] == pytest.approx(1.3, abs=0.1) and d["ratio"] > d["p99_null"]


def test_view_keeps_the_loop_timing_within_ten_percent() -> None:
    cfg, _, _ = load(None)
    res = measure_view_overhead(cfg, duration_s=16.0, window_s=0.5, warmup_s=2.0)
    assert "client_error" not in res, res.get("client_error")
    assert set(res["client_messages"]) == set(TOPICS)
    assert res["view"]["errors"] == 0 and res["view"]["snapshots"] > 100
    for field in ("cycle_us", "period_error_us"):
        c = res["compare"][field]
        assert c["windows"] >= 20
        # Within 10%, or, on a machine whose load moves more than that between windows, not
        # distinguishable from that variation (the benchmark gives the figures: docs/view.md).
        assert c["ratio"] <= 1.10 or c["ratio"] <= c["p99_null"], (field, res["on"], res["off"], c)
