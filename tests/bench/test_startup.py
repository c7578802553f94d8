"""``lapctl bench --startup``: the start-up figures of ``--help``, ``ctl`` and ``status`` against
``python -c pass`` (shape and exit codes; the speed is the benchmark's figure, never asserted)."""

from __future__ import annotations

import json
import subprocess
import sys


def test_startup_json_has_each_command_with_its_ratio_and_exit_code() -> None:
    p = subprocess.run([sys.executable, "-m", "lapctl", "bench", "--startup", "--runs", "2",
                        "--json"], capture_output=True, text=True, timeout=300, check=False)
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    s = doc["startup"]
    assert s["runs"] == 2 and s["target_s"] == 0.5
    assert s["python_c_pass"]["ratio_p50"] == 1.0 and s["python_c_pass"]["exit"] == [0]
    assert s["help"]["exit"] == [0]
    # Against a closed port, ctl and status exit 2 at their first connection attempt.
    assert s["ctl"]["exit"] == [2] and s["status"]["exit"] == [2]
    for name in ("help", "ctl", "status"):
        row = s[name]
        assert 0.0 < row["p50_ms"] <= row["p99_ms"] and row["ratio_p50"] > 0.0
        assert row["met"] == (row["p99_ms"] <= 500.0)
    assert doc["provenance"]["lapctl_version"] and doc["provenance"]["command"] == (
        "lapctl bench --startup --runs 2 --json")
