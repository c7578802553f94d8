"""``lapctl eval`` as a real subprocess: --json output, files written."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REQUIRED = ("fovsr", "avss", "mae", "rmse", "mac", "path_length_m", "out_of_view_events")


def _lapctl(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "lapctl", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_eval_json_stdout(tmp_path: Path) -> None:
    out = tmp_path / "out"
    p = _lapctl(
        "eval", "--scenario", "paper-sim", "--strategies", "classical,visionsafe_enhanced",
        "--seeds", "2", "--duration", "1.0", "--jobs", "1", "--out", str(out), "--json",
        cwd=tmp_path,
    )
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)  # stdout holds the JSON and nothing else
    assert doc["scenario"] == "paper-sim"
    assert doc["seeds"] == 2
    assert list(doc["strategies"]) == ["classical", "visionsafe_enhanced"]
    for stats in doc["strategies"].values():
        for key in (*REQUIRED, "pred_rmse"):
            assert isinstance(stats[key]["mean"], float), key
            assert isinstance(stats[key]["std"], float), key
        assert 0.0 <= stats["fovsr"]["mean"] <= 1.0
    assert json.loads((out / "results.json").read_text()) == doc
    table = (out / "results.md").read_text()
    assert "| visionsafe_enhanced |" in table
    assert "gp_explained" in doc["strategies"]["visionsafe_enhanced"]
    assert "gp_explained" not in doc["strategies"]["classical"]
    assert "| gp_explained |" in table
    # The trocar (the default UR5e holds its scope in one): the RCM error per preset.
    assert "| strategy | true RCM max [mm] | true RCM rms [mm] | model RCM max [mm] |" in table
    for name, stats in doc["strategies"].items():
        row = next(line for line in table.splitlines()
                   if line.startswith(f"| {name} |") and line.count("|") == 6)
        assert f"{stats['rcm_error_max_mm']['mean']:.3f}" in row
    for png in ("image_paths.png", "mac.png", "h_sigma.png", "gp_truth.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "eval paper-sim" in p.stderr  # the progress bar


def test_eval_bad_scenario_exit_code(tmp_path: Path) -> None:
    p = _lapctl("eval", "--scenario", "nope", "--out", str(tmp_path), cwd=tmp_path)
    assert p.returncode == 2
    assert "unknown scenario 'nope'" in p.stderr
    assert p.stdout == ""


def test_eval_sweep_bad_scales_exit_code(tmp_path: Path) -> None:
    p = _lapctl("eval", "--sweep", "--scenario", "paper-sim", "--scales", "0,x",
                "--out", str(tmp_path), cwd=tmp_path)
    assert p.returncode == 2
    assert "--scales" in p.stderr
    p = _lapctl("eval", "--sweep", "--scenario", "paper-sim", "--scales", "-1",
                "--out", str(tmp_path), cwd=tmp_path)
    assert p.returncode == 2 and ">= 0" in p.stderr
