"""Client commands say what they tried and how to point elsewhere; ``lapctl sim`` refuses a daemon
that simulates in-process; ``lapctl bench`` names its extra (real processes, loopback Zenoh)."""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import time
from pathlib import Path

import pytest

from lapctl.commands import bench
from tests.integration.netutil import endpoint, free_port
from tests.integration.test_daemon_processes import env, start, stop

LAPCTL = [sys.executable, "-m", "lapctl"]


def _run(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*LAPCTL, *args], capture_output=True, text=True, timeout=timeout,
                          env=env())


@pytest.mark.parametrize("cmd", [["status", "--once"], ["ctl", "enable"], ["sim"]])
def test_no_daemon_names_the_endpoint_and_the_way_out(cmd: list[str]) -> None:
    ep = endpoint(free_port())
    r = _run(*cmd, "--connect", ep)
    assert r.returncode == 2, r.stdout + r.stderr
    err = r.stderr
    assert f"no lapctl daemon reachable at {ep}" in err, err
    assert "--connect ENDPOINT" in err and "--config FILE" in err, err
    assert ".rs:" not in err and ".cargo" not in err, err   # no library source paths
    assert "Traceback" not in err, err


@pytest.mark.integration
def test_sim_refuses_a_daemon_with_the_sim_adapter(tmp_path: Path) -> None:
    port = free_port()
    cfg = tmp_path / "run.toml"
    cfg.write_text(f'extends = "lapctl:sim.toml"\n[zenoh]\nlisten = ["{endpoint(port)}"]\n')
    daemon = start(["run", "--config", str(cfg), "--duration", "120", "--quiet"],
                   tmp_path / "d.log")
    try:
        # Wait for the daemon's status, then start a second simulator against it.
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            if _run("status", "--once", "--config", str(cfg), "--timeout", "2").returncode == 0:
                break
            time.sleep(0.5)
        else:
            pytest.fail((tmp_path / "d.log").read_text()[-3000:])
        r = _run("sim", "--config", str(cfg), "--duration", "3")
        assert r.returncode == 2, r.stdout + r.stderr
        assert "runs its own simulator (its adapter is 'sim')" in r.stderr, r.stderr
        assert "lapctl:sim-node.toml" in r.stderr, r.stderr
    finally:
        stop(daemon)


def test_bench_names_its_extra(monkeypatch: pytest.MonkeyPatch,
                               capsys: pytest.CaptureFixture[str]) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "clarabel" else real(name, *a))
    args = argparse.Namespace(json=False, quick=True, config=None, blas_threads=1)
    assert bench.run(args) == 2
    err = capsys.readouterr().err
    assert "clarabel is not installed" in err and "pip install 'lapctl[bench]'" in err
