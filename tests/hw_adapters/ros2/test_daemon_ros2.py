"""The daemon over the ros2 adapter against the fake dVRK, over real Zenoh on loopback.

1. End to end, both profiles, as a user runs them: ``lapctl run`` and ``lapctl-fake-dvrk`` as
   two processes; enable -> home -> track both PSM tips along the two-tool EndoVis'15 motion;
   each tip's ground truth (the fake projects the true tips through the true camera) in view
   >= 99% of the run.
2. Stops, in-process with the test driving the daemon's cycles (ticks counted, not timed): an
   estop holds the arm in the first tick after it arrived; a robot error faults; a stale
   ``measured_js`` holds and the arm resumes.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from hw_adapters.ros2 import Ros2Adapter
from hw_adapters.ros2.fake_dvrk import FakeDvrk, open_fake_session
from lapctl.config import LapctlConfig
from lapctl.controller import Controller
from lapctl.daemon import Daemon
from lapctl.safety import SupervisorState
from lapctl.spine.clock import ClockTick
from lapctl.wire import encode_estop, keys, root_for
from tests.conftest import REPO_ROOT
from tests.hw_adapters.ros2.conftest import EVENTUALLY_S, FAST, ros2_cfg
from tests.integration.netutil import endpoint, free_port, router, wait_until

pytestmark = pytest.mark.integration
S = SupervisorState


def _env() -> dict[str, str]:
    e = dict(os.environ)
    e.update({"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"})
    e.pop("NOTIFY_SOCKET", None)
    return e


def _stop(p: subprocess.Popen[bytes], timeout: float = 30.0) -> int:
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
    try:
        return p.wait(timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        return p.wait(5)


# --------------------------------------------------------------------------- 1. end to end


@pytest.mark.parametrize("profile,toml", [("bridge", "dvrk-ros2.toml"),
                                          ("rmw_zenoh", "dvrk-ros2-rmw.toml")])
def test_end_to_end_tracks_both_psm_tips(tmp_path: Path, profile: str, toml: str) -> None:
    port = free_port()
    cfg_path = tmp_path / "run.toml"
    cfg_path.write_text(f'extends = "{REPO_ROOT / "configs" / toml}"\n'
                        f'[zenoh]\nlisten = ["{endpoint(port)}"]\n', encoding="utf-8")
    fake_json, daemon_json = tmp_path / "fake.json", tmp_path / "daemon.json"
    # The fake plays the track once (41.8 s from the end of homing) and outlives the daemon,
    # whose loop runs 44 s from its activation (= the end of homing).
    fake = subprocess.Popen(
        [sys.executable, "-m", "hw_adapters.ros2.fake_dvrk", "--config", str(cfg_path),
         "--no-loop", "--summary-json", str(fake_json), "--duration", "200"],
        stdout=subprocess.DEVNULL, stderr=open(tmp_path / "fake.log", "wb"),  # noqa: SIM115
        env=_env(), cwd=str(REPO_ROOT))
    try:
        daemon = subprocess.run(
            [sys.executable, "-m", "lapctl", "run", "--config", str(cfg_path), "--enable",
             "--duration", "44", "--quiet", "--summary-json", str(daemon_json)],
            capture_output=True, text=True, env=_env(), cwd=str(REPO_ROOT), timeout=300)
    finally:
        rc_fake = _stop(fake)
    log = daemon.stdout[-3000:] + daemon.stderr[-3000:]
    assert daemon.returncode == 0, log
    assert rc_fake == 0, (tmp_path / "fake.log").read_text()[-3000:]
    truth = json.loads(fake_json.read_text())
    summ = json.loads(daemon_json.read_text())
    tips = truth["tips"]
    holds = Counter(t["reason"] for t in summ["transitions"] if t["to"] == "hold")
    print(f"\n{profile}: ground truth in view {tips}, track {truth['track_s']:.1f} s, "
          f"{truth['servo_jp_accepted']} servo_jp; daemon FoVSR (estimated) {summ.get('fovsr_estimated')}, "
          f"faults {summ['faults']}, holds {dict(holds)}, cycles {summ['cycles']}, "
          f"skipped {summ.get('skipped')}, load {os.getloadavg()[0]:.1f}")
    assert truth["profile"] == profile and truth["arm_state"] == "HOMED"
    assert truth["track_s"] >= 41.0          # the whole recording was played
    for tool in ("tool1", "tool2"):
        assert tips[tool]["n"] > 3000, tips
        assert tips[tool]["in_fov"] >= 0.99, (tool, tips, log)
    assert summ["faults"] == 0, summ["transitions"]
    assert summ["adapter"]["counters"]["tips"] > 3000
    assert summ["adapter"]["fault"] is None


# --------------------------------------------------------------------------- 2. stops


class Rig:
    """An in-process daemon (router session, real controller, ros2 adapter) and the fake on its
    own client session and thread. The test calls :meth:`tick` at the loop's period."""

    def __init__(self, cfg: LapctlConfig, **fake_kw: Any) -> None:
        self.port = free_port()
        z = cfg.zenoh.model_copy(update={"listen": [endpoint(self.port)]})
        self.cfg = cfg.model_copy(update={"zenoh": z})
        self.session = router(self.cfg, self.port)
        self.fake = FakeDvrk(open_fake_session(self.cfg, endpoint(self.port)), self.cfg,
                             timing=FAST, camera=True, own_session=True, **fake_kw).start()
        self.adapter = Ros2Adapter(self.cfg, self.session)
        self.daemon = Daemon(self.cfg, session=self.session, adapter=self.adapter,
                             controller=Controller(self.cfg))
        self.daemon.start()
        self.k = 0
        self.states: list[tuple[int, S, str]] = []

    def tick(self, n: int = 1) -> Any:
        res = None
        for _ in range(n):
            t = ClockTick(index=self.k, start_ns=time.monotonic_ns())
            res = self.daemon.cycle(t)
            if res is not None and (not self.states or self.states[-1][1] is not res.state):
                self.states.append((self.k, res.state, res.detail))
            self.k += 1
            time.sleep(0.01)
        return res

    def tick_until(self, pred: Any, max_ticks: int) -> bool:
        for _ in range(max_ticks):
            self.tick()
            if pred():
                return True
        return False

    def close(self) -> None:
        self.daemon.shutdown()
        self.fake.close()
        self.session.close()
        assert not self.fake.crashed, self.fake.crashed


@pytest.fixture()
def rig(profile: str) -> Iterator[Rig]:
    r = Rig(ros2_cfg(profile))
    yield r
    r.close()


def _active(r: Rig) -> None:
    """Enable and run until the arm has followed commands for a while."""
    assert r.tick_until(lambda: r.daemon.mb_keypoints.latest is not None, 500)
    assert r.daemon.tick.request("enable", None, time.time_ns()).ok
    assert r.tick_until(lambda: r.daemon.supervisor.state is S.ACTIVE
                        and r.fake.snapshot().accepted > 50, 1000), r.states


def test_estop_holds_the_arm_in_the_tick_it_arrives(rig: Rig) -> None:
    _active(rig)
    # A sibling subscriber on the daemon's own session sees when the estop has arrived there.
    k = keys(root_for(rig.cfg.robot.name))
    seen = rig.session.declare_subscriber(k.estop, zenoh.handlers.RingChannel(8))
    client = open_fake_session(rig.cfg, endpoint(rig.port))
    holds0 = rig.adapter.counters["holds"]
    t_put = time.time_ns()
    client.put(k.estop, encode_estop("test", "estop latency", seq=1, stamp_ns=t_put),
               priority=zenoh.Priority.REAL_TIME, express=True,
               congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_until(lambda: seen.try_recv() is not None, EVENTUALLY_S)
    ticks = 0
    while rig.daemon.supervisor.state is not S.ESTOP and ticks < 5:
        rig.tick()
        ticks += 1
    print(f"\nestop: {ticks} tick(s) after it arrived; estop counters "
          f"{rig.daemon.estop_in.snapshot()}")
    assert rig.daemon.supervisor.state is S.ESTOP
    assert ticks <= 2, ticks
    # The hold and the zero servo_jp went out in that tick.
    assert rig.adapter.counters["holds"] == holds0 + 1
    assert wait_until(lambda: rig.fake.snapshot().holds >= 1, EVENTUALLY_S)
    rig.tick(20)
    t_hold = rig.fake.hold_log[0]
    assert rig.fake.moves_after(t_hold) == 0
    sent_after = [s for s in rig.fake.servo_log if s.stamp_ns > t_put]
    assert len(sent_after) <= 2, sent_after   # <= 2 ticks of commands after the put, then still
    q_a = rig.fake.snapshot().q_setpoint
    rig.tick(20)
    np.testing.assert_array_equal(rig.fake.snapshot().q_setpoint, q_a)
    seen.undeclare()
    client.close()


def test_robot_error_faults_the_daemon(rig: Rig) -> None:
    _active(rig)
    rig.fake.inject_error("ECM: PID tracking error (injected)")
    assert rig.tick_until(lambda: rig.daemon.supervisor.state is S.FAULT, 500), rig.states
    assert rig.daemon.supervisor.reason.value == "adapter_fault"
    assert "robot error: ECM: PID tracking error (injected)" in rig.daemon.supervisor.detail


def test_stale_measured_js_holds_then_resumes(rig: Rig) -> None:
    _active(rig)
    rig.fake.pause_measured(0.2)     # shorter than joint_state_fault_s (0.5 s)
    assert rig.tick_until(lambda: rig.daemon.supervisor.state is S.HOLD, 200), rig.states
    assert rig.daemon.supervisor.reason.value == "joint_state_stale"
    assert rig.tick_until(lambda: rig.daemon.supervisor.state is S.ACTIVE, 500), rig.states
    assert rig.adapter.fault is None
