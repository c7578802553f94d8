"""Rate-limited log: one line per key per interval, the count of those left out never lost."""

from __future__ import annotations

import logging
import time

import pytest

from lapctl.spine.ratelog import RateLimitedLog


def test_one_line_per_key_per_interval_with_the_count(caplog: pytest.LogCaptureFixture) -> None:
    lg = logging.getLogger("test.ratelog")
    rl = RateLimitedLog(lg, 0.2)
    with caplog.at_level(logging.WARNING, logger="test.ratelog"):
        for i in range(5000):
            rl.log(logging.WARNING, "in/keypoints/malformed", f"bad {i}")
            rl.log(logging.WARNING, "in/target/stale", f"old {i}")
        assert [r.getMessage() for r in caplog.records] == ["bad 0", "old 0"]
        rl.flush()  # too early: nothing
        assert len(caplog.records) == 2
        time.sleep(0.25)
        rl.flush()  # the flood stopped: its count still comes out, once
        rl.flush()
    msgs = sorted(r.getMessage() for r in caplog.records[2:])
    assert msgs == ["bad 4999 (4999 like it in the last 0.2 s)",
                    "old 4999 (4999 like it in the last 0.2 s)"]
