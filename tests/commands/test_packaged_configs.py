"""Issue 26: every command that takes a config accepts ``lapctl:NAME``, a config lapctl carries.

One test per command, each as a real subprocess from an empty directory (no checkout paths): the
packaged config is found and loaded (the command gets past loading to its own next step), and a
name lapctl does not carry is refused with the list of what it does carry. ``replay`` is tested
with an eval recording in tests/recorder/test_eval_recording.py.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.integration.netutil import endpoint, free_port


def _lapctl(*args: str, cwd: Path, timeout: float = 240.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "lapctl", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout, check=False)


def _unknown_name_refused(r: subprocess.CompletedProcess[str]) -> None:
    assert r.returncode == 2, r.stdout + r.stderr
    assert "lapctl has no packaged file 'nosuch.toml' (it has: " in r.stderr, r.stderr
    assert "sim.toml" in r.stderr and "Traceback" not in r.stderr


def test_config_check(tmp_path: Path) -> None:
    for name in ("lapctl:sim.toml", "lapctl:default.toml", "lapctl:robots/ur5e-scope.toml",
                 "lapctl:robots/dvrk-ecm.toml", "lapctl:sim-node.toml"):
        r = _lapctl("config", "check", name, cwd=tmp_path)
        assert r.returncode == 0, (name, r.stderr)
        assert r.stdout.startswith(f"{name}: OK\n"), r.stdout
    _unknown_name_refused(_lapctl("config", "check", "lapctl:nosuch.toml", cwd=tmp_path))


def test_run(tmp_path: Path) -> None:
    # Loaded, then refused by the preflight for the bad preset: nothing is opened or started.
    r = _lapctl("run", "--config", "lapctl:robots/dvrk-ecm.toml", "--strategy", "bogus",
                cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert "--strategy: 'bogus' is not one of" in r.stderr, r.stderr
    assert "dvrk-ecm.toml: 1 problem(s)" in r.stderr
    _unknown_name_refused(_lapctl("run", "--config", "lapctl:nosuch.toml", cwd=tmp_path))


@pytest.mark.parametrize("cmd", [["ctl", "enable"], ["status", "--once"], ["sim"]])
def test_client_commands(tmp_path: Path, cmd: list[str]) -> None:
    ep = endpoint(free_port())
    r = _lapctl(*cmd, "--config", "lapctl:sim-node.toml", "--connect", ep, cwd=tmp_path)
    # The config was read (its robot name is in the hint); no daemon there.
    assert r.returncode == 2, r.stderr
    assert f"no lapctl daemon reachable at {ep}" in r.stderr, r.stderr
    assert "now robot 'lap0'" in r.stderr
    _unknown_name_refused(_lapctl(*cmd, "--config", "lapctl:nosuch.toml", "--connect", ep,
                                  cwd=tmp_path))


def test_calibrate(tmp_path: Path) -> None:
    # trocar: the config is loaded (its arm built), then the joints file is read.
    r = _lapctl("calibrate", "trocar", "--config", "lapctl:robots/ur5e-scope.toml",
                "--joints", "missing.csv", "--out", "t.toml", cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert "missing.csv: cannot read joint states" in r.stderr, r.stderr
    _unknown_name_refused(_lapctl("calibrate", "trocar", "--config", "lapctl:nosuch.toml",
                                  "--joints", "missing.csv", "--out", "t.toml", cwd=tmp_path))


def test_eval(tmp_path: Path) -> None:
    r = _lapctl("eval", "--scenario", "paper-sim", "--config", "lapctl:robots/ur5e-scope.toml",
                "--strategies", "classical", "--duration", "0.3", "--jobs", "1", "--no-plots",
                "--out", "out", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "out" / "results.json").is_file()
    _unknown_name_refused(_lapctl("eval", "--scenario", "paper-sim", "--config",
                                  "lapctl:nosuch.toml", "--out", "out", cwd=tmp_path))


def test_bench(tmp_path: Path) -> None:
    from lapctl.commands.bench import bench_config_path
    from lapctl.config import load_config
    from lapctl.resources import packaged_file

    # The path the bench loads (the run itself is `lapctl bench`, minutes long).
    assert bench_config_path("lapctl:sim.toml") == packaged_file("sim.toml")
    assert bench_config_path(None) == packaged_file("default.toml")
    load_config(bench_config_path("lapctl:robots/ur5e-scope.toml"))
    _unknown_name_refused(_lapctl("bench", "--quick", "--config", "lapctl:nosuch.toml",
                                  cwd=tmp_path))
