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


def test_short_one_seed_run_warns_prints_no_spread_and_says_what_made_it(tmp_path: Path) -> None:
    """Issue 26: a 3 s run (the instrument never leaves the comfort disk) warns; one seed prints
    no spread; results.json and results.md carry version, commit, config digest, command."""
    from lapctl.provenance import commit, version

    out = tmp_path / "out"
    p = _lapctl("eval", "--scenario", "paper-sim", "--strategies", "classical,visionsafe_enhanced",
                "--seeds", "1", "--duration", "3", "--jobs", "1", "--figure-format", "png,svg",
                "--out", str(out), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    warning = "the tracked instrument never left the comfort disk (250 px) in any run"
    assert f"lapctl eval: warning: {warning}" in p.stderr
    assert "the scenario runs 20 s, this run 3 s" in p.stderr
    doc = json.loads((out / "results.json").read_text())
    assert any(w.startswith(warning) for w in doc["warnings"])
    prov = doc["provenance"]
    assert prov["lapctl_version"] == version() and prov["commit"] == commit()
    assert len(prov["config_sha256"]) == 64
    assert prov["command"].startswith("lapctl eval --scenario paper-sim --strategies "
                                      "classical,visionsafe_enhanced --seeds 1")
    assert all(v["std"] is None for st in doc["strategies"].values() for v in st.values())
    md = (out / "results.md").read_text()
    assert f"**Warning:** {warning}" in md
    assert "±" not in md.split("| strategy |", 1)[1] and "no spread" in md
    assert f"Made by lapctl {version()}, commit " in md and prov["config_sha256"][:16] in md
    for name in ("results.csv", "results.tex", "results_trocar.csv", "results_gp.tex"):
        assert (out / name).stat().st_size > 0, name
    for fig in ("image_paths", "mac", "h_sigma", "gp_truth"):
        assert (out / f"{fig}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert b"<svg" in (out / f"{fig}.svg").read_bytes()[:2000]
    assert not list(out.glob("*.pdf"))


def test_unknown_figure_format_exit_code(tmp_path: Path) -> None:
    p = _lapctl("eval", "--scenario", "paper-sim", "--figure-format", "png,eps",
                "--out", str(tmp_path), cwd=tmp_path)
    assert p.returncode == 2 and "--figure-format: eps not among png, pdf, svg" in p.stderr
