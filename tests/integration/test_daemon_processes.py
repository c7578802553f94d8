"""The daemon as a real process over real Zenoh on loopback (ports picked free at test time).

1. daemon + in-process simulator keep the instrument in view for the 20 s scripted scenario;
2. a vision node that stops publishing gives zero velocity within 200 ms;
3. SIGKILL of the daemon halts the simulated arm (``lapctl sim`` in its own process) through
   ``valid_until_ns``;
4. ``lapctl ctl estop`` stops motion, ``reset`` + ``enable`` resume it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from lapctl.config import LapctlConfig, load_config
from lapctl.messages import Keypoint, KeypointFrame
from lapctl.wire import (
    WireLimits,
    decode_joint_state,
    decode_joint_velocity,
    decode_status,
    encode_joint_state,
    encode_keypoints,
    keys,
    root_for,
)
from tests.conftest import REPO_ROOT
from tests.integration.netutil import endpoint, free_port, router, wait_until

pytestmark = pytest.mark.integration

LAPCTL = [sys.executable, "-m", "lapctl"]
SIM_TOML = REPO_ROOT / "configs" / "sim.toml"
MS = 1_000_000


def env() -> dict[str, str]:
    e = dict(os.environ)
    e.update({"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"})
    e.pop("NOTIFY_SOCKET", None)
    return e


def write_config(tmp: Path, name: str, body: str) -> Path:
    p = tmp / f"{name}.toml"
    p.write_text(f'extends = "{SIM_TOML}"\n{body}', encoding="utf-8")
    return p


def start(args: list[str], log: Path) -> subprocess.Popen[bytes]:
    fh = open(log, "wb")  # noqa: SIM115 - closed with the process by the caller
    return subprocess.Popen(LAPCTL + args, stdout=fh, stderr=subprocess.STDOUT, env=env(),
                            cwd=str(REPO_ROOT))


def stop(p: subprocess.Popen[bytes], sig: int = signal.SIGTERM, timeout: float = 15.0) -> int:
    if p.poll() is None:
        p.send_signal(sig)
    try:
        return p.wait(timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        return p.wait(5)


class Watch:
    """Collects decoded messages of one key on a background thread (a RingChannel poller)."""

    def __init__(self, session: Any, key: str, decode: Any) -> None:
        self.sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(4096))
        self.decode = decode
        self.items: list[tuple[int, Any]] = []   # (local receive time.time_ns, envelope)
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            s = self.sub.try_recv()
            if s is None:
                time.sleep(0.002)
                continue
            self.items.append((time.time_ns(), self.decode(s.payload.to_bytes())))

    def close(self) -> None:
        self._stop.set()
        self._t.join(2.0)
        self.sub.undeclare()


def ctl(cfg_path: Path, *cmd: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*LAPCTL, "ctl", *cmd, "--config", str(cfg_path)], env=env(),
                          capture_output=True, text=True, timeout=30, cwd=str(REPO_ROOT))


@pytest.fixture()
def lab(tmp_path: Path) -> Iterator[tuple[LapctlConfig, int, Any]]:
    """A router of the test's own on a free port (the 'lab network' other nodes reach)."""
    cfg = load_config(SIM_TOML)
    port = free_port()
    r = router(cfg, port)
    yield cfg, port, r
    r.close()


# --------------------------------------------------------------------------- 1


def test_daemon_and_sim_keep_the_instrument_in_view(tmp_path: Path) -> None:
    port = free_port()
    cfg_path = write_config(tmp_path, "run", f'[zenoh]\nlisten = ["{endpoint(port)}"]\n')
    out = tmp_path / "summary.json"
    p = start(["run", "--config", str(cfg_path), "--duration", "21", "--enable", "--quiet",
               "--summary-json", str(out)], tmp_path / "run.log")
    rc = p.wait(120)
    log = (tmp_path / "run.log").read_text()
    assert rc == 0, log[-3000:]
    s = json.loads(out.read_text())
    assert s["adapter"]["scenario"] == "paper-sim"
    assert s["adapter"]["sim_time_s"] >= 20.0
    # Every 10 ms period of the run either ran a tick or was counted skipped (a busy machine
    # may skip some; none vanishes), and most of them ran.
    periods = 21 * 100  # --duration 21 at 100 Hz
    assert abs(s["cycles"] + s["skipped"] - periods) <= 1, (s["cycles"], s["skipped"], periods)
    assert s["cycles"] > 0.5 * periods, (s["cycles"], periods)
    # The true (noise-free) tracked point stayed inside the FoV circle.
    assert s["fovsr"] >= 0.98, (s["fovsr"], s["transitions"])
    assert s["faults"] == 0 and s["cycle_errors"] == 0, s["transitions"]
    assert s["state"] in ("active", "hold")
    assert "FoVSR" in log and "cycles" in log


# --------------------------------------------------------------------------- 2


def test_vision_loss_gives_zero_velocity_within_200_ms(
        tmp_path: Path, lab: tuple[LapctlConfig, int, Any]) -> None:
    cfg, lab_port, r = lab
    port = free_port()
    cfg_path = write_config(tmp_path, "zen", (
        f'[zenoh]\nlisten = ["{endpoint(port)}"]\nconnect = ["{endpoint(lab_port)}"]\n'
        '[adapter]\nname = "zenoh"\n[robot.calibration]\nsimulated = true\n'))
    k = keys(root_for(cfg.robot.name))
    lim = WireLimits.from_config(cfg)
    cmds = Watch(r, k.joint_velocity, lambda b: decode_joint_velocity(b, lim))
    stat = Watch(r, k.status, decode_status)
    p = start(["run", "--config", str(cfg_path), "--enable", "--quiet"], tmp_path / "d.log")
    js_pub = r.declare_publisher(k.joint_state)
    kp_pub = r.declare_publisher(k.keypoints)
    q = np.asarray(cfg.robot.q_home_rad)
    stop_vision = threading.Event()
    last_kp_stamp = [0]
    running = threading.Event()
    running.set()

    def robot_and_vision() -> None:
        i = 0
        while running.is_set():
            now = time.time_ns()
            js_pub.put(encode_joint_state(q, np.zeros(6), seq=i, stamp_ns=now))
            if i % 3 == 0 and not stop_vision.is_set():
                # The tip near the FoV edge (380 px from the centre): the controller moves.
                fr = KeypointFrame(now, (Keypoint("tool1", 640.0 + 380.0, 512.0, 0.08, 1.0),))
                kp_pub.put(encode_keypoints(fr, seq=i, stamp_ns=now))
                last_kp_stamp[0] = now
            i += 1
            time.sleep(0.01)

    th = threading.Thread(target=robot_and_vision, daemon=True)
    th.start()
    try:
        def moving() -> bool:
            return any(e.body.qd_rad_s.any() for _, e in cmds.items[-20:])

        assert wait_until(moving, 60.0), (tmp_path / "d.log").read_text()[-3000:]
        time.sleep(0.5)
        stop_vision.set()
        t_stop = last_kp_stamp[0]
        assert wait_until(lambda: bool(cmds.items) and cmds.items[-1][1].stamp_ns
                          > t_stop + 400 * MS, 10.0)
        after = [e for _, e in cmds.items if e.stamp_ns > t_stop]
        first_zero = next(e for e in after if not e.body.qd_rad_s.any())
        # The daemon's own stamps: its first zero command within 200 ms of the last frame...
        assert first_zero.stamp_ns - t_stop <= 200 * MS, (first_zero.stamp_ns - t_stop) / MS
        # ...and nothing but zero from then on.
        assert all(not e.body.qd_rad_s.any() for e in after if e.stamp_ns >= first_zero.stamp_ns)
        assert any(e.body.qd_rad_s.any() for _, e in cmds.items if e.stamp_ns <= t_stop)
        st = stat.items[-1][1].body
        assert st["state"] == "hold" and st["reason"] in ("keypoints_stale", "view_lost")
    finally:
        running.clear()
        th.join(2.0)
        assert stop(p) == 0, (tmp_path / "d.log").read_text()[-3000:]
        cmds.close()
        stat.close()
        js_pub.undeclare()
        kp_pub.undeclare()
    log = (tmp_path / "d.log").read_text()
    assert "supervisor active -> hold" in log


# --------------------------------------------------------------------------- 3


def test_sigkill_of_the_daemon_halts_the_arm(tmp_path: Path,
                                             lab: tuple[LapctlConfig, int, Any]) -> None:
    cfg, lab_port, r = lab
    port = free_port()
    cfg_path = write_config(tmp_path, "zen", (
        f'[zenoh]\nlisten = ["{endpoint(port)}"]\nconnect = ["{endpoint(lab_port)}"]\n'
        '[adapter]\nname = "zenoh"\n[robot.calibration]\nsimulated = true\n'))
    k = keys(root_for(cfg.robot.name))
    lim = WireLimits.from_config(cfg)
    js = Watch(r, k.joint_state, lambda b: decode_joint_state(b, lim))
    sim_summary = tmp_path / "sim.json"
    sim = start(["sim", "--config", str(cfg_path), "--connect", endpoint(lab_port),
                 "--summary-json", str(sim_summary)], tmp_path / "sim.log")
    daemon = start(["run", "--config", str(cfg_path), "--enable", "--quiet"],
                   tmp_path / "d.log")
    try:
        def moved(t0: int, t1: int) -> float:
            """Largest joint displacement between the first and last state in [t0, t1] [rad]."""
            w = [e.body.q_rad for t, e in js.items if t0 <= t <= t1]
            return float(np.max(np.abs(w[-1] - w[0]))) if len(w) > 1 else 0.0

        # The scenario sends the tool to L2 after 1.5 s: the daemon moves the arm after it.
        assert wait_until(lambda: moved(time.time_ns() - 300 * MS, time.time_ns()) > 0.006,
                          60.0), ((tmp_path / "d.log").read_text()[-2000:]
                                  + (tmp_path / "sim.log").read_text()[-2000:])
        daemon.send_signal(signal.SIGKILL)
        t_kill = time.time_ns()
        daemon.wait(10)
        assert wait_until(lambda: bool(js.items) and js.items[-1][0] > t_kill + 900 * MS, 10.0)
        assert sum(1 for t, _ in js.items if t_kill + 300 * MS <= t <= t_kill + 900 * MS) > 20
        moved_before = moved(t_kill - 300 * MS, t_kill)
        moved_after = moved(t_kill + 300 * MS, t_kill + 900 * MS)
        # 0.3 s before the kill the arm was moving; 0.6 s after it only the simulated
        # velocity noise (std 5 mrad/s, a random walk of about 0.4 mrad) is left.
        assert moved_before > 0.004, moved_before
        assert moved_after < 0.002, moved_after
    finally:
        if daemon.poll() is None:
            daemon.kill()
        assert stop(sim) == 0, (tmp_path / "sim.log").read_text()[-3000:]
        js.close()
    s = json.loads(sim_summary.read_text())
    assert s["expired"] >= 1 and s["commands"] > 50 and s["commands_rejected"] == 0


# --------------------------------------------------------------------------- 4


def test_estop_stops_and_reset_enable_resume(tmp_path: Path,
                                             lab: tuple[LapctlConfig, int, Any]) -> None:
    cfg, lab_port, r = lab
    port = free_port()
    # The real EndoVis'15 motion (40.8 s): the tool still moves when the enable after the reset
    # comes, even on a loaded machine where each `lapctl ctl` takes seconds (paper-sim's 20 s
    # script could be over by then, leaving nothing to follow).
    cfg_path = write_config(tmp_path, "run", (
        f'[zenoh]\nlisten = ["{endpoint(port)}"]\nconnect = ["{endpoint(lab_port)}"]\n'
        '[sim]\nscenario = "endovis-replay"\n'))
    k = keys(root_for(cfg.robot.name))
    lim = WireLimits.from_config(cfg)
    cmds = Watch(r, k.joint_velocity, lambda b: decode_joint_velocity(b, lim))
    p = start(["run", "--config", str(cfg_path), "--enable", "--quiet"], tmp_path / "d.log")

    def moving_since(t0: int) -> bool:
        return any(e.body.qd_rad_s.any() for _, e in cmds.items if e.stamp_ns > t0)

    try:
        assert wait_until(lambda: moving_since(0), 60.0), (tmp_path / "d.log").read_text()[-3000:]
        res = ctl(cfg_path, "estop")
        assert res.returncode == 0 and "state estop" in res.stdout, res.stdout + res.stderr
        t_estop = time.time_ns()
        time.sleep(1.0)
        after = [e for _, e in cmds.items if e.stamp_ns > t_estop]
        assert len(after) > 50 and not any(e.body.qd_rad_s.any() for e in after)
        refused = ctl(cfg_path, "enable")
        assert refused.returncode == 1 and "reset first" in refused.stdout
        res = ctl(cfg_path, "reset")
        assert res.returncode == 0 and "state idle" in res.stdout, res.stdout + res.stderr
        res = ctl(cfg_path, "enable")
        assert res.returncode == 0 and "state active" in res.stdout, res.stdout + res.stderr
        t_enable = time.time_ns()
        # The scenario keeps moving the tool (L2 -> L3 -> L1): the camera follows again.
        assert wait_until(lambda: moving_since(t_enable), 30.0)
    finally:
        assert stop(p) == 0, (tmp_path / "d.log").read_text()[-3000:]
        cmds.close()
    log = (tmp_path / "d.log").read_text()
    assert "-> estop (estop_request" in log and "estop -> idle (reset)" in log
