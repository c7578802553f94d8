"""``in/wrench`` (the flange F/T sensor of the trocar adaptation) into ``lapctl run`` as a process.

Real Zenoh on loopback (ports picked free), the real daemon as a subprocess:

1. the zenoh adapter, with the bench's robot node also publishing a wrench at the loop rate:
   the adaptation follows it, holds (and says why in ``out/status``) when the sensor stops,
   refuses bad wrenches by reason without holding the arm, and adapts again when it resumes;
2. the in-process simulator (adapter ``sim``) publishing the plant's body-wall force: the
   adapted point moves onto the true port (the sim's DH error moves it by millimetres), and
   the flight recording, wrench included, replays to the same commands bit for bit.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import msgpack
import pytest

from lapctl.cli import main
from lapctl.config import LapctlConfig
from lapctl.recorder import read_recordings, recording_files
from lapctl.wire.encode import Sequencer, encode_wrench
from tests.faults.harness import MS, SIM_TOML, Bench, RobotNode, child_env
from tests.integration.netutil import endpoint, free_port

pytestmark = pytest.mark.integration

#: configs/robots/ur5e-scope-ft.toml's adaptation (wrench stale after 50 ms).
ADAPT = ('[robot.trocar.adapt]\nwall_stiffness_n_per_m = 500.0\ntime_constant_s = 0.1\n'
         'max_offset_m = 0.02\nmax_rate_m_s = 0.01\nmax_model_error_m = 0.001\n'
         'wrench_timeout_s = 0.05\n')


class WrenchRobot(RobotNode):
    """The bench's robot node plus a flange F/T sensor: ``0.3 sin(2 pi t / 2 s)`` N along the
    flange's x (a push to and fro: the adapted point follows it within the anti-windup bound
    of a static arm), every joint-state tick unless ``ft_paused``."""

    def __init__(self, session: Any, cfg: LapctlConfig) -> None:
        self.ft_paused = False
        self.ft_sent = 0
        self._seq_ft = Sequencer()
        k_ft = f"lapctl/{cfg.robot.name}/in/wrench"
        import zenoh

        self.pub_ft = session.declare_publisher(k_ft, congestion_control=zenoh.CongestionControl.DROP)
        super().__init__(session, cfg)

    def joint_state(self, stamp_ns: int, seq: int | None = None) -> bytes:
        if not self.ft_paused and seq is None:
            f = 0.3 * math.sin(math.pi * stamp_ns * 1e-9)
            self.pub_ft.put(encode_wrench([f, 0.0, 0.0], seq=self._seq_ft(), stamp_ns=stamp_ns))
            self.ft_sent += 1
        return super().joint_state(stamp_ns, seq)


def _raw(**body: Any) -> bytes:
    msg: dict[str, Any] = {"v": 1, "seq": 10**9, "stamp_ns": time.time_ns()}
    msg.update(body)
    return bytes(msgpack.packb(msg))


def test_the_daemon_adapts_to_the_wrench_holds_when_it_stops_and_refuses_bad_ones(
        tmp_path: Path) -> None:
    b = Bench(tmp_path, extra_toml='[controller]\nstrategy = "visionsafe"\n' + ADAPT,
              robot_factory=WrenchRobot)
    try:
        b.ensure_active(60.0)
        k = f"lapctl/{b.cfg.robot.name}/in/wrench"

        def adapting(st: dict[str, Any]) -> bool:
            tr = st.get("trocar") or {}
            return tr.get("updates", 0) > 50 and tr.get("state") == "adapting"

        st = b.wait_status(adapting, 20.0)
        assert st is not None, (b.latest().get("trocar"), b.log_tail())
        assert st["state"] == "active"
        assert st["counters"]["inputs"]["in/wrench"]["accepted"] > 50
        assert st["ages_ms"]["wrench"] is not None and st["ages_ms"]["wrench"] < 50.0

        # The sensor stops: the adaptation holds its point and says why; the arm goes on.
        b.robot.ft_paused = True
        t_stop = time.time_ns()
        held = b.wait_status(lambda s: str((s.get("trocar") or {}).get("why", ""))
                             .startswith("wrench stale: "), 5.0, since_ns=t_stop + 60 * MS)
        assert held is not None, (b.latest().get("trocar"), b.log_tail())
        assert held["state"] == "active" and held["trocar"]["state"] == "held"
        time.sleep(0.5)
        later = b.latest()
        assert later["state"] == "active"
        assert later["trocar"]["p_in_base_m"] == held["trocar"]["p_in_base_m"]
        assert later["trocar"]["updates"] == held["trocar"]["updates"]
        assert later["trocar"]["held_stale"] > held["trocar"]["held_stale"]
        assert "trocar adaptation held: wrench stale" in b.log_tail(10**6)

        # Bad wrenches: refused by reason, counted; none makes the adaptation adapt again.
        for payload in (_raw(force=[0.0, math.nan, 0.0]), _raw(force=[0.0, 0.0]),
                        _raw(force=[0.0, 0.0, 5000.0]), _raw(force="1,2,3"),
                        _raw(force=[0.1, 0.0, 0.0], stamp_ns=time.time_ns() - 10**9),
                        _raw(force=[0.1, 0.0, 0.0], v=2), b"\xc1 not msgpack"):
            b.put(k, payload)

        def all_refused(s: dict[str, Any]) -> bool:
            rej = s["counters"]["inputs"]["in/wrench"]["rejected"]
            return all(rej.get(r, 0) >= 1 for r in
                       ("non_finite", "count", "range", "type", "stale", "schema", "malformed"))

        st = b.wait_status(all_refused, 5.0)
        assert st is not None, b.latest()["counters"]["inputs"]["in/wrench"]
        assert st["state"] == "active" and st["trocar"]["why"].startswith("wrench ")
        assert b.alive()

        # The sensor resumes: adapting again.
        b.robot.ft_paused = False
        n0 = b.latest()["trocar"]["updates"]
        again = b.wait_status(lambda s: (s.get("trocar") or {}).get("updates", 0) > n0 + 20,
                              5.0, since_ns=time.time_ns())
        assert again is not None, b.latest().get("trocar")
        assert not again["trocar"]["why"].startswith("wrench")
        assert b.cmds.violations() == []
        assert b.stop() == 0
        assert "Traceback" not in b.log_tail(10**7)
    finally:
        b.close()


def test_the_simulated_ft_sensor_adapts_the_trocar_and_the_recording_replays_exactly(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "ft.toml"
    cfg.write_text(
        f'extends = "{SIM_TOML}"\n'
        f'[zenoh]\nlisten = ["{endpoint(free_port())}"]\n'
        '[recorder]\nenabled = true\ndirectory = "recordings"\nflush_interval_s = 0.5\n'
        + ADAPT, encoding="utf-8")
    summary_path = tmp_path / "summary.json"
    r = subprocess.run(
        [sys.executable, "-m", "lapctl", "run", "--config", str(cfg), "--duration", "15",
         "--enable", "--quiet", "--summary-json", str(summary_path)],
        cwd=tmp_path, capture_output=True, text=True, timeout=180, env=child_env())
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads(summary_path.read_text())
    sim = s["adapter"]
    assert sim["wrenches_published"] >= 0.9 * sim["steps"]
    w = s["inputs"]["in/wrench"]
    # Only age may refuse a reading: beside a busy machine (CI at load 10) 72 of 1417 came
    # later than the 50 ms wrench timeout, as the joint state's can; never malformed or out
    # of order.
    assert w["accepted"] >= 0.5 * s["cycles"] and set(w["rejected"]) <= {"stale"}, w
    tr = s["trocar"]
    # The scenario's 10% DH error puts the true port millimetres from the configured point;
    # the wall's push moved the adapted point toward it.
    assert tr["updates"] > 200 and tr["offset_mm"] > 1.0, tr
    assert sim["rcm_error_max_mm"] < 5.0, sim

    files = recording_files([tmp_path / "recordings"])
    per: dict[str, int] = {}
    for ch, _, _ in read_recordings(files):
        per[ch] = per.get(ch, 0) + 1
    assert per["in/wrench"] >= w["accepted"]
    assert main(["replay", str(tmp_path / "recordings"), "--config", str(cfg), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["controller"]["max_abs_rad_s"] == 0.0
    assert rep["command"]["max_abs_rad_s"] == 0.0
    assert rep["state_mismatches"] == 0 and rep["status_mismatches"] == 0
    assert rep["inputs_fed"] > 0.9 * (per["in/keypoints"] + per["in/joint_state"]
                                      + per["in/wrench"])
