"""The real daemon (``lapctl run`` with the in-process simulator) records; replay matches it.

Two daemon processes on loopback, one after the other: one runs its course and its recording is
replayed cycle by cycle; the other is killed with SIGKILL mid-run and its file must hold
everything but the last second, and still replay.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from lapctl.cli import main
from lapctl.recorder import RecordingInfo, read_recording, read_recordings, recording_files

pytestmark = pytest.mark.integration

SIM_TOML = Path(__file__).resolve().parents[2] / "configs" / "sim.toml"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def write_config(tmp_path: Path) -> Path:
    cfg = tmp_path / "rec.toml"
    cfg.write_text(
        f'extends = "{SIM_TOML}"\n'
        f'[zenoh]\nlisten = ["tcp/127.0.0.1:{free_port()}"]\n'
        '[recorder]\nenabled = true\ndirectory = "recordings"\nflush_interval_s = 0.5\n'
    )
    return cfg


#: ctl requests sent during the 30 s recording: (seconds after start, arguments).
CTL_SCRIPT = [
    (8.0, ["strategy", "classical"]),
    (13.0, ["estop"]),
    (15.0, ["reset"]),
    (15.5, ["enable"]),
    (20.0, ["strategy", "visionsafe_enhanced"]),
    (24.0, ["disable"]),
    (25.0, ["enable"]),
]


def test_a_30_s_daemon_recording_replays_to_the_same_commands(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """30 s of ``lapctl run`` on the embedded default with strategy changes, an e-stop, a reset,
    disable and enable sent by ``lapctl ctl`` while it runs: the replay gives the same commands
    bit for bit, and the same supervisor state at every tick."""
    cfg = write_config(tmp_path)
    summary_path = tmp_path / "summary.json"
    log_path = tmp_path / "daemon.log"
    log = log_path.open("w")
    d = subprocess.Popen(
        [sys.executable, "-m", "lapctl", "run", "--config", str(cfg), "--duration", "30",
         "--enable", "--quiet", "--summary-json", str(summary_path)],
        stdout=log, stderr=subprocess.STDOUT, text=True)
    replies = []
    try:
        # The script's times count from the loop's start (as --duration does), not from the
        # process's: start-up (imports, numba's kernels) takes seconds on a busy machine.
        deadline = time.monotonic() + 120
        while "daemon up" not in log_path.read_text():
            assert d.poll() is None and time.monotonic() < deadline, log_path.read_text()
            time.sleep(0.05)
        t0 = time.monotonic()
        for at, args in CTL_SCRIPT:
            time.sleep(max(0.0, at - (time.monotonic() - t0)))
            # `lapctl ctl` in this process (its own Zenoh client session, the same code as the
            # console script): a new interpreter per request took seconds to start at load 10+,
            # so the later requests of the script came after the 30 s run had ended.
            sent = time.monotonic() - t0
            rc = main(["ctl", *args, "--config", str(cfg), "--timeout", "10"])
            out = capsys.readouterr()
            replies.append((args, rc, f"sent at {sent:.1f} s, answered at "
                            f"{time.monotonic() - t0:.1f} s: {out.out}{out.err}"))
        d.wait(timeout=120)
    finally:
        if d.poll() is None:
            d.kill()
        log.close()
    assert d.returncode == 0, log_path.read_text()[-2000:]
    # Answered and not refused (a load-induced fault before the e-stop is fine: the e-stop and
    # the reset work from any state, the enable after the reset from idle).
    assert all(rc == 0 for _, rc, _ in replies[:4]), replies
    summary = json.loads(summary_path.read_text())
    files = recording_files([tmp_path / "recordings"])
    infos: list[RecordingInfo] = []
    msgs = list(read_recordings(files, infos))
    assert all(i.complete for i in infos)
    per: dict[str, int] = {}
    for ch, _, _ in msgs:
        per[ch] = per.get(ch, 0) + 1
    # A command and a cycle record for every tick, plus the zero of the stop at shutdown.
    assert per["cycle"] == summary["cycles"]
    # Every 10 ms period either ran a tick or was counted skipped; most of them ran.
    periods = 30 * 100  # --duration 30 at 100 Hz
    assert abs(summary["cycles"] + summary["skipped"] - periods) <= 1, (summary, periods)
    assert summary["cycles"] > 0.5 * periods, (summary["cycles"], periods)
    assert per["out/joint_velocity"] == summary["cycles"] + 1
    assert 5 <= per["ctl"] <= len(CTL_SCRIPT) + 1  # and the enable at start
    assert per["in/keypoints"] >= summary["inputs"]["in/keypoints"]["accepted"]
    states = {(m["from"], m["to"]) for ch, _, m in msgs if ch == "state"}
    assert any(to == "estop" for _, to in states) and ("estop", "idle") in states, states

    assert main(["replay", str(tmp_path / "recordings"), "--config", str(cfg), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["ticks"] >= per["cycle"]
    assert rep["stepped"] + rep["not_stepped"] == per["cycle"] and rep["stepped"] > 0.5 * periods
    assert rep["controller"]["max_abs_rad_s"] == 0.0
    assert rep["command"]["max_abs_rad_s"] == 0.0
    assert rep["command"]["compared"] == per["cycle"]
    assert rep["state_mismatches"] == 0 and rep["status_mismatches"] == 0
    assert rep["strategy_switches"] >= 1 and rep["controller_resets"] >= 1
    assert rep["inputs_fed"] > 0.9 * (per["in/keypoints"] + per["in/joint_state"])


def test_sigkilled_daemon_leaves_all_but_the_last_second(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = write_config(tmp_path)
    log = (tmp_path / "daemon.log").open("w")
    child = subprocess.Popen(
        [sys.executable, "-m", "lapctl", "run", "--config", str(cfg), "--enable", "--quiet"],
        stdout=log, stderr=subprocess.STDOUT, text=True,
    )
    try:
        deadline = time.monotonic() + 60
        while "daemon up" not in (tmp_path / "daemon.log").read_text():
            assert child.poll() is None and time.monotonic() < deadline, "daemon did not start"
            time.sleep(0.05)
        time.sleep(2.5)
        kill_ns = time.time_ns()
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=10)
    finally:
        child.kill()
        child.wait()
        log.close()
    assert child.returncode == -signal.SIGKILL

    (path,) = recording_files([tmp_path / "recordings"])
    info = RecordingInfo(path)
    msgs = list(read_recording(path, info))
    assert not info.complete and info.error
    cycles = [m for ch, _, m in msgs if ch == "cycle"]
    assert len(cycles) >= 100  # well over a second of 100 Hz cycles before the cut
    lost_s = (kill_ns - cycles[-1]["now_ns"]) * 1e-9
    assert 0.0 <= lost_s <= 1.0, f"the file ends {lost_s:.3f} s before the kill"
    ids = [m["cycle"] for m in cycles]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)

    assert main(["replay", str(path), "--config", str(cfg), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["stepped"] >= len(cycles) - 1 and rep["command"]["max_abs_rad_s"] == 0.0
    assert rep["files"][0]["complete"] is False
    print(f"killed daemon: {len(cycles)} cycles in the file, it ends {lost_s:.3f} s before the kill")
