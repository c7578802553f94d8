"""Stage timing rings and their percentiles."""

from __future__ import annotations

import numpy as np
import pytest

from lapctl.spine.timings import Ring, StageTimes


def test_stats_over_the_window() -> None:
    t = StageTimes(("a",), window=100)
    for i in range(1, 101):
        t.add_ns("a", i * 1000)  # 1..100 us
    s = t.stats("a")
    assert s["p50"] == pytest.approx(50.5, abs=0.1)
    assert s["p99"] == pytest.approx(99.0, abs=0.1)
    assert s["max"] == 100.0
    for _ in range(100):          # the window forgets the old values
        t.add_ns("a", 5000)
    assert t.stats("a") == {"p50": 5.0, "p99": 5.0, "max": 5.0}
    assert t.count("a") == 200


def test_new_stages_and_empty() -> None:
    t = StageTimes(("a",))
    assert t.stats("a") == {"p50": 0.0, "p99": 0.0, "max": 0.0}
    t.add_us("solve", 12.5)
    assert t.summary() == {"solve": {"p50": 12.5, "p99": 12.5, "max": 12.5}}
    assert t.values_us("solve").tolist() == [12.5]


def test_ring_percentiles() -> None:
    r = Ring(window=10)
    assert r.percentiles((50.0,)) == [0.0]
    for x in range(20):
        r.add(float(x))
    np.testing.assert_array_equal(np.sort(r.values()), np.arange(10.0, 20.0))
    assert r.percentiles((0.0, 100.0)) == [10.0, 19.0]


def test_percentiles_match_numpy() -> None:
    from lapctl.spine.timings import percentiles

    rng = np.random.default_rng(3)
    for n in (1, 2, 7, 100, 2048):
        v = rng.normal(size=n)
        qs = (0.0, 12.5, 50.0, 99.0, 100.0)
        np.testing.assert_allclose(percentiles(v, qs), np.percentile(v, qs), rtol=1e-12)
