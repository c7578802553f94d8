"""hw_adapters.toumai against the emulated bridge (tools/toumai_bridge_emulator.py).

Real Zenoh on loopback: one router session per module (the daemon's), the emulator on its own
client session (in-process) or as its own process; each test uses its own robot name.
"""

from __future__ import annotations

import json
import math
import select
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from itertools import count
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from hw_adapters.base import Lifecycle
from hw_adapters.registry import adapter_class
from hw_adapters.toumai import JointMap, ToumaiAdapter, ToumaiJointOptions, TrackingMonitor
from hw_adapters.toumai.protocol import (
    BridgeFault,
    BridgeInfo,
    BridgeJoint,
    BridgeState,
    CtlReply,
    FaultCode,
    Mode,
    bridge_keys,
    decode_command,
    decode_ctl_reply,
    decode_ctl_request,
    decode_state,
    encode_command,
    encode_ctl_reply,
    encode_ctl_request,
    encode_state,
)
from lapctl.config.models import AdapterConfig, LapctlConfig
from lapctl.exceptions import AdapterError
from lapctl.wire.decode import decode_joint_state
from lapctl.wire.encode import pack
from lapctl.wire.errors import RejectReason, WireDecodeError
from lapctl.wire.limits import WireLimits
from tools.toumai_bridge_emulator import FaultPlan, ToumaiBridgeEmulator, default_joints

REPO_ROOT = Path(__file__).resolve().parents[2]
VALID_NS = 50_000_000
_names = count()


# --------------------------------------------------------------------------- fixtures


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _zconf(mode: str, listen: list[str], connect: list[str]) -> zenoh.Config:
    return zenoh.Config.from_json5(json.dumps({
        "mode": mode, "listen": {"endpoints": listen}, "connect": {"endpoints": connect},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": mode != "client"}},
    }))


@pytest.fixture(scope="module")
def router() -> Iterator[tuple[zenoh.Session, str]]:
    """The daemon's session (router on a free loopback port) and its endpoint."""
    ep = f"tcp/127.0.0.1:{_free_port()}"
    s = zenoh.open(_zconf("router", [ep], []))
    yield s, ep
    s.close()


def _client(ep: str) -> zenoh.Session:
    return zenoh.open(_zconf("client", [], [ep]))


def _opts(**kw: Any) -> dict[str, Any]:
    joints = [{"name": f"J{i + 1}", "unit": "deg", "sign": 1} for i in range(6)]
    base: dict[str, Any] = {"joints": joints, "connect_timeout_s": 2.0, "enable_timeout_s": 1.0,
                            "state_timeout_s": 0.3}
    base.update(kw)
    return base


def _cfg(cfg: LapctlConfig, **opts: Any) -> LapctlConfig:
    """``cfg`` with a fresh robot name and the toumai adapter with ``opts``."""
    robot = cfg.robot.model_copy(update={"name": f"toumai{next(_names)}"})
    return cfg.model_copy(update={"robot": robot,
                                  "adapter": AdapterConfig(name="toumai", options=_opts(**opts))})


def _q0_deg(cfg: LapctlConfig) -> np.ndarray:
    return np.degrees(np.asarray(cfg.robot.q_home_rad))


class Rig:
    """One emulated bridge (own client session) and one adapter on the router session."""

    def __init__(self, router: tuple[zenoh.Session, str], cfg: LapctlConfig,
                 plan: FaultPlan | None = None, q0_deg: np.ndarray | None = None,
                 **emu_kw: Any) -> None:
        self.session, self.ep = router
        self.cfg = cfg
        self.emu = ToumaiBridgeEmulator(
            _client(self.ep), cfg.robot.name, q0=_q0_deg(cfg) if q0_deg is None else q0_deg,
            faults=plan, own_session=True, **emu_kw).start()
        self.adapter = ToumaiAdapter(cfg, self.session)

    def up(self) -> ToumaiAdapter:
        self.adapter.configure()
        self.adapter.activate()
        return self.adapter

    def close(self) -> None:
        self.adapter.close()
        self.emu.close()


@pytest.fixture()
def rigs(router: tuple[zenoh.Session, str]) -> Iterator[Callable[..., Rig]]:
    made: list[Rig] = []

    def make(cfg: LapctlConfig, plan: FaultPlan | None = None, **kw: Any) -> Rig:
        r = Rig(router, cfg, plan, **kw)
        made.append(r)
        return r

    yield make
    for r in made:
        r.close()


def wait_for(pred: Callable[[], bool], timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


class Driver:
    """The daemon's part: health() then write() every 10 ms (zero while unhealthy)."""

    def __init__(self, adapter: ToumaiAdapter, qd: np.ndarray) -> None:
        self.adapter, self.qd = adapter, qd
        self.unhealthy: list[str] = []
        self.errors: list[str] = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            ok, why = self.adapter.health()
            if not ok:
                self.unhealthy.append(why)
            if self.adapter.active:
                try:
                    self.adapter.write(self.qd if ok else np.zeros_like(self.qd),
                                       time.time_ns() + VALID_NS)
                except AdapterError as e:
                    self.errors.append(str(e))
            self._stop.wait(0.01)

    def stop(self) -> None:
        self._stop.set()
        self._t.join(2.0)


def _qd(j: int, v: float, n: int = 6) -> np.ndarray:
    qd = np.zeros(n)
    qd[j] = v
    return qd


# --------------------------------------------------------------------------- protocol


def test_protocol_round_trip_and_refusals() -> None:
    st = BridgeState(seq=4, stamp_ns=123, q=np.array([1.0, -2.5]), qd=np.array([0.0, 0.5]),
                     mode=Mode.FAULT, holding=False, session=None, nonce=None, cmd_seq=9,
                     faults=(BridgeFault(6, "hardware", "J2 overcurrent"),), rejected=3,
                     last_reject="limit")
    back = decode_state(encode_state(st), 2)
    assert back.q.tolist() == [1.0, -2.5] and back.qd.tolist() == [0.0, 0.5]
    assert (back.mode, back.cmd_seq, back.rejected, back.last_reject) == (Mode.FAULT, 9, 3, "limit")
    assert back.faults[0].describe() == "hardware (6): J2 overcurrent"
    c = decode_command(encode_command([1.0, 2.0], 99, session="s1", nonce=7, seq=1, stamp_ns=5), 2)
    assert (c.session, c.nonce, c.valid_until_ns, c.qd.tolist()) == ("s1", 7, 99, [1.0, 2.0])
    with pytest.raises(WireDecodeError) as e:
        decode_command(encode_command([1.0, math.nan], 99, session="s", nonce=7, seq=1,
                                      stamp_ns=5), 2)
    assert e.value.reason is RejectReason.NON_FINITE
    with pytest.raises(WireDecodeError) as e:
        decode_command(encode_command([1.0], 99, session="s", nonce=7, seq=1, stamp_ns=5), 2)
    assert e.value.reason is RejectReason.COUNT
    with pytest.raises(WireDecodeError) as e:
        decode_state(pack({"q": [0.0], "qd": [0.0], "mode": "flying", "holding": False,
                           "faults": []}, seq=0, stamp_ns=0))
    assert e.value.reason is RejectReason.RANGE
    with pytest.raises(WireDecodeError) as e:  # enable needs a nonce
        decode_ctl_request(encode_ctl_request("enable", session="s", nonce=None, seq=0, stamp_ns=0))
    assert e.value.reason is RejectReason.MISSING
    info = BridgeInfo("emu", "1.0", default_joints(2), 100.0, 100.0, 1000.0, 200.0)
    rep = decode_ctl_reply(encode_ctl_reply(CtlReply("info", True, 0, "", None, info=info),
                                            seq=0, stamp_ns=0))
    assert rep.info is not None and [j.name for j in rep.info.joints] == ["J1", "J2"]
    assert rep.info.joints[1].qd_max == 30.0 and rep.info.max_validity_ms == 200.0


def test_joint_map_sign_offset_units() -> None:
    joints = [ToumaiJointOptions(name="ins", unit="mm", sign=-1, offset_rad=0.1),
              ToumaiJointOptions(name="yaw", unit="deg", sign=1)]
    bridge = (BridgeJoint("yaw", "deg", -90, 90, 30, 180), BridgeJoint("ins", "mm", 0, 200, 50, 500))
    m = JointMap.build(joints, bridge)
    assert m.index.tolist() == [1, 0]
    q = m.q_to_lapctl(np.array([45.0, 20.0]))
    np.testing.assert_allclose(q, [-0.02 + 0.1, math.pi / 4])
    np.testing.assert_allclose(m.qd_to_bridge(np.array([0.01, math.pi / 6])), [30.0, -10.0])
    np.testing.assert_allclose(m.qd_to_lapctl(m.qd_to_bridge(np.array([0.01, 0.2]))), [0.01, 0.2])
    assert m.interval_to_lapctl(0, 0.0, 200.0) == pytest.approx((-0.1, 0.1))


def test_tracking_monitor_follows_and_trips() -> None:
    ms = 1_000_000
    t = TrackingMonitor(np.array([0.05]), leak_s=2.0)
    t.reset(np.zeros(1), 0)
    for k in range(100):  # a joint that follows 0.3 rad/s, 20 ms behind: no fault
        t.command(np.array([0.3]), k * 10 * ms, k * 10 * ms + VALID_NS)
        stamp = (k + 1) * 10 * ms
        assert t.update(np.array([0.3 * max(stamp / 1e9 - 0.02, 0.0)]), stamp) is None
    assert -t.error[0] == pytest.approx(0.006 * math.exp(-0.98 / 2.0), rel=0.05)  # lag leaks away
    t.reset(np.zeros(1), 0)
    tripped = None
    for k in range(100):  # the same command, the joint frozen
        t.command(np.array([0.3]), k * 10 * ms, k * 10 * ms + VALID_NS)
        if t.update(np.zeros(1), (k + 1) * 10 * ms) is not None:
            tripped = k
            break
    assert tripped is not None and 15 <= tripped <= 20  # 0.17 s at 0.3 rad/s (docs)
    # Piecewise: 0.2 rad/s from 0 to 5 ms, then -0.1 rad/s valid until 12 ms (then nothing).
    t.reset(np.zeros(1), 0)
    t.command(np.array([0.2]), 0, VALID_NS)
    t.command(np.array([-0.1]), 5 * ms, 12 * ms)
    t.update(np.zeros(1), 10 * ms)
    assert -t.error[0] == pytest.approx(0.2 * 0.005 - 0.1 * 0.005, rel=1e-9)
    t.reset(np.zeros(1), 0)
    t.command(np.array([0.2]), 0, VALID_NS)
    t.command(np.array([-0.1]), 5 * ms, 12 * ms)
    t.update(np.zeros(1), 30 * ms)
    assert -t.error[0] == pytest.approx(0.001 - 0.0007, rel=1e-9)
    for k in range(4, 54):  # nothing in force any more: the reference only leaks toward q
        t.update(np.zeros(1), k * 10 * ms)
    assert t.q_ref[0] == pytest.approx(0.0003 * (1 - 0.015) * (1 - 0.005) ** 50, rel=1e-9)


def test_options_are_checked_against_the_robot(cfg: LapctlConfig) -> None:
    with pytest.raises(AdapterError, match=r"adapter.options.joints: required key is missing"):
        ToumaiAdapter(cfg.model_copy(update={"adapter": AdapterConfig(name="toumai", options={})}))
    bad = _cfg(cfg)
    opts = _opts()
    opts["joints"] = opts["joints"][:5]
    with pytest.raises(AdapterError, match=r"adapter\.options\.joints: lists 5 joints, robot has 6"):
        ToumaiAdapter(bad.model_copy(update={"adapter": AdapterConfig(name="toumai", options=opts)}))
    opts = _opts()
    opts["joints"][3] = {"name": "J4", "unit": "mm", "sign": 1, "qd_max_rad_s": 0.2}
    with pytest.raises(AdapterError) as e:
        ToumaiAdapter(bad.model_copy(update={"adapter": AdapterConfig(name="toumai", options=opts)}))
    assert "'mm' does not fit a revolute joint" in str(e.value)
    assert "robot.qd_max_rad_s[3]: 0.4 exceeds 0.2, the limit of the arm" in str(e.value)
    assert adapter_class("toumai") is ToumaiAdapter


# --------------------------------------------------------------------------- against the bridge


def test_enable_and_commands_move_the_arm(router: tuple[zenoh.Session, str], cfg: LapctlConfig,
                                          rigs: Callable[..., Rig]) -> None:
    # Joint 2 (J2) is mounted reversed with an offset: q = -rad(q_bridge) + 0.1.
    c = _cfg(cfg)
    opts = _opts()
    opts["joints"][1] = {"name": "J2", "unit": "deg", "sign": -1, "offset_rad": 0.1}
    c = c.model_copy(update={"adapter": AdapterConfig(name="toumai", options=opts)})
    q_home = np.asarray(c.robot.q_home_rad)
    q0 = _q0_deg(c)
    q0[1] = -math.degrees(q_home[1] - 0.1)
    rig = rigs(c, q0_deg=q0)
    js = router[0].declare_subscriber(f"lapctl/{c.robot.name}/in/joint_state",
                                      zenoh.handlers.RingChannel(1))
    a = rig.up()
    assert a.lifecycle is Lifecycle.ACTIVE and a.health() == (True, "")
    q_rad = a.q_rad
    assert q_rad is not None
    np.testing.assert_allclose(q_rad, q_home, atol=1e-9)
    d = Driver(a, np.array([0.2, 0.2, 0.0, 0.0, 0.0, 0.0]))
    time.sleep(0.6)
    d.stop()
    a.stop()
    assert d.errors == [] and d.unhealthy == []
    time.sleep(0.15)  # stopped: the lag settles
    truth = rig.emu.snapshot()
    moved_bridge_deg = truth.q_arm - q0
    # J1 and J2 moved 0.2 rad/s for about 0.6 s; J2 the other way in bridge units.
    assert 0.07 < math.radians(moved_bridge_deg[0]) < 0.13
    assert -0.13 < math.radians(moved_bridge_deg[1]) < -0.07
    assert np.abs(moved_bridge_deg[2:]).max() < 1e-9
    assert truth.mode is Mode.ENABLED and truth.faults == () and truth.rejected == 0
    # What the daemon reads from the adapter: lapctl order and rad, the same arm; the same
    # message is put on in/joint_state for observers (from read(), not from a callback).
    limits = WireLimits.from_config(c)
    read = a.read()
    assert len(read) == 1 and read[0][0] == "in/joint_state"
    env = decode_joint_state(read[0][1], limits)
    # The newest state, once: a second read has nothing unless a newer state came meanwhile
    # (the bridge keeps sending at 100 Hz; on a busy machine 10 ms can pass between the calls).
    again = a.read()
    assert again == [] or (len(again) == 1
                           and decode_joint_state(again[0][1], limits).seq > env.seq)
    got: list[bytes] = []

    def observed() -> bool:
        sample = js.try_recv()
        if sample is not None:
            got.append(bytes(sample.payload.to_bytes()))
        return bool(got)

    assert wait_for(observed, 2.0) and got[-1] in (read[0][1], *(p for _, p in again))
    expect = np.radians(truth.q_arm)
    expect[1] = -expect[1] + 0.1
    np.testing.assert_allclose(env.body.q_rad, expect, atol=2e-3)
    q_rad = a.q_rad
    assert q_rad is not None
    np.testing.assert_allclose(q_rad, expect, atol=2e-3)
    js.undeclare()
    a.deactivate()
    assert wait_for(lambda: rig.emu.snapshot().mode is Mode.DISABLED, 1.0)
    assert rig.emu.snapshot().holder is None
    assert a.counters["cmd_sent"] >= 30 and a.counters["state_rx"] >= 30
    with pytest.raises(AdapterError, match="write refused while inactive"):
        a.write(np.zeros(6), time.time_ns() + VALID_NS)


def test_commands_stop_then_arm_halts_then_brakes(cfg: LapctlConfig,
                                                  rigs: Callable[..., Rig]) -> None:
    rig = rigs(_cfg(cfg), brake_after_ms=400.0)
    a = rig.up()
    d = Driver(a, _qd(0, 0.3))
    time.sleep(0.4)
    d.stop()  # the daemon hangs: no more commands
    t_last = time.monotonic()
    q_last = rig.emu.snapshot().q_arm[0]
    assert wait_for(lambda: rig.emu.snapshot().holding, 0.5)
    time.sleep(0.25)  # valid_until (50 ms) + stop time (100 ms) + lag
    s1 = rig.emu.snapshot()
    assert s1.v_sp[0] == 0.0 and s1.mode is Mode.ENABLED
    # Coasting after the last command: at most 0.3 rad/s for 50 ms + 100 ms stop + lag.
    assert 0.0 <= math.radians(s1.q_arm[0] - q_last) < 0.3 * 0.25
    time.sleep(0.1)
    assert abs(rig.emu.snapshot().q_arm[0] - s1.q_arm[0]) < 1e-3  # at rest
    # brake_after without a valid command: the bridge latches command_timeout, the adapter sees it.
    assert wait_for(lambda: not a.health()[0], 1.5)
    assert time.monotonic() - t_last >= 0.35
    assert rig.emu.snapshot().mode is Mode.FAULT
    ok, why = a.health()
    assert not ok and why.startswith("bridge_fault: command_timeout (1)")
    assert a.fault == why


def test_bridge_that_never_answers_enable(cfg: LapctlConfig, rigs: Callable[..., Rig]) -> None:
    rig = rigs(_cfg(cfg, enable_timeout_s=0.4), FaultPlan("ignore_enable"))
    rig.adapter.configure()  # info is still answered
    t0 = time.monotonic()
    with pytest.raises(AdapterError, match=r"did not answer the enable request .* within 0.4 s"):
        rig.adapter.activate()
    waited = time.monotonic() - t0
    assert 0.4 <= waited < 2.0
    assert rig.adapter.lifecycle is Lifecycle.INACTIVE
    with pytest.raises(AdapterError, match="write refused while inactive"):
        rig.adapter.write(_qd(0, 0.1), time.time_ns() + VALID_NS)
    assert rig.emu.snapshot().mode is Mode.DISABLED


def test_bridge_that_answers_late(cfg: LapctlConfig, rigs: Callable[..., Rig]) -> None:
    # Late but within the timeout: enabled.
    rig = rigs(_cfg(cfg, enable_timeout_s=1.0), FaultPlan("late_enable", delay_s=0.3))
    a = rig.up()
    assert a.active and a.health() == (True, "")
    # Later than the timeout: refused, and the enable the bridge did grant is released.
    rig2 = rigs(_cfg(cfg, enable_timeout_s=0.3), FaultPlan("late_enable", delay_s=0.8))
    rig2.adapter.configure()
    with pytest.raises(AdapterError, match="did not answer the enable request"):
        rig2.adapter.activate()
    assert wait_for(lambda: rig2.emu.snapshot().holder is None, 1.0)
    assert rig2.emu.snapshot().mode is Mode.DISABLED


def test_bridge_that_refuses_enable(cfg: LapctlConfig, rigs: Callable[..., Rig]) -> None:
    rig = rigs(_cfg(cfg), FaultPlan("refuse_enable"))
    rig.adapter.configure()
    with pytest.raises(AdapterError, match=r"refused enable: arm not ready.*\(code 102\)"):
        rig.adapter.activate()


def test_bridge_process_dies_mid_run(router: tuple[zenoh.Session, str], cfg: LapctlConfig) -> None:
    session, ep = router
    c = _cfg(cfg)
    q0 = " ".join(f"{x:.9f}" for x in _q0_deg(c))
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.toumai_bridge_emulator", "--connect", ep, "--robot",
         c.robot.name, "--q0-deg", *q0.split(), "--fault", "die", "--fault-after-s", "0.4"],
        cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    a = ToumaiAdapter(c, session)
    try:
        assert proc.stdout is not None
        assert select.select([proc.stdout], [], [], 10.0)[0], "emulator did not start"
        assert "toumai-bridge-emulator ready" in proc.stdout.readline()
        a.configure()
        a.activate()
        d = Driver(a, _qd(0, 0.2))
        assert wait_for(lambda: bool(d.unhealthy), 3.0)
        d.stop()
        assert proc.wait(5.0) == 3
        ok, why = a.health()
        # Liveliness drops when the TCP link closes; staleness would follow 0.3 s later.
        assert not ok and why.split(":")[0] in ("bridge_lost", "state_stale"), why
        assert a.fault == why
        with pytest.raises(AdapterError, match=r"command refused: (bridge_lost|state_stale)"):
            a.write(_qd(0, 0.2), time.time_ns() + VALID_NS)
        a.write(np.zeros(6), time.time_ns() + VALID_NS)  # zero still passes (a stop)
        assert a.counters["fault_refused"] >= 1
        a.stop()
        a.estop()  # never raise, bridge or not
        with pytest.raises(AdapterError, match="cannot enable: bridge_lost"):
            a.activate()
    finally:
        a.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_bridge_that_hangs_goes_stale(cfg: LapctlConfig, rigs: Callable[..., Rig]) -> None:
    rig = rigs(_cfg(cfg), FaultPlan("hang", after_s=0.3))
    d = Driver(rig.up(), _qd(0, 0.1))
    assert wait_for(lambda: bool(d.unhealthy), 3.0)
    d.stop()
    why = d.unhealthy[0]
    assert why.startswith("state_stale: no bridge state for")
    assert rig.adapter.health() == (False, why)  # latched, liveliness notwithstanding


def test_garbage_states_are_a_fault(router: tuple[zenoh.Session, str], cfg: LapctlConfig,
                                    rigs: Callable[..., Rig]) -> None:
    c = _cfg(cfg)
    rig = rigs(c, FaultPlan("hang", after_s=0.05))  # the real states stop; liveliness stays
    a = rig.up()
    time.sleep(0.1)
    rogue = _client(router[1])
    try:
        pub = rogue.declare_publisher(bridge_keys(f"lapctl/{c.robot.name}").state)
        good = {"q": [0.0] * 6, "qd": [0.0] * 6, "mode": "enabled", "holding": True,
                "faults": []}
        for k in range(12):
            bad = dict(good, q=[math.nan] * 6) if k % 3 else dict(good, q=[0.0] * 5)
            pub.put(pack(bad, seq=k, stamp_ns=time.time_ns()))
        assert wait_for(lambda: a.counters["state_invalid"] >= 10, 1.0)
    finally:
        rogue.close()
    ok, why = a.health()
    assert not ok and why.startswith("state_invalid: 1") and "bad states in a row" in why
    with pytest.raises(AdapterError, match="command refused: state_invalid"):
        a.write(_qd(0, 0.1), time.time_ns() + VALID_NS)


def test_bridge_reports_a_fault_then_recovers(cfg: LapctlConfig, rigs: Callable[..., Rig]) -> None:
    # This test is about the bridge's own fault report: a stale timeout of 1 s keeps the
    # emulator (threads of this process) starved by a busy machine from latching state_stale
    # first; staleness has its own test above.
    rig = rigs(_cfg(cfg, state_timeout_s=1.0), FaultPlan("fault", after_s=0.3, joint=2))
    a = rig.up()
    d = Driver(a, _qd(0, 0.1))
    assert wait_for(lambda: bool(d.unhealthy), 3.0)
    d.stop()
    assert d.unhealthy[0] == ("bridge_fault: hardware (6): J3: joint drive overcurrent "
                              "(emulated)")
    assert rig.emu.snapshot().mode is Mode.FAULT
    with pytest.raises(AdapterError, match="command refused: bridge_fault: hardware"):
        a.write(_qd(0, 0.1), time.time_ns() + VALID_NS)
    # reset: deactivate + activate runs the handshake again; the bridge clears its fault.
    a.deactivate()
    a.activate()
    assert a.health() == (True, "")
    q_before = rig.emu.snapshot().q_arm[0]
    d = Driver(a, _qd(0, 0.2))
    time.sleep(0.3)
    d.stop()
    assert d.unhealthy == [] and rig.emu.snapshot().q_arm[0] > q_before + 1.0  # > 1 deg


def test_disagreeing_joint_states_are_a_tracking_fault(cfg: LapctlConfig,
                                                       rigs: Callable[..., Rig]) -> None:
    rig = rigs(_cfg(cfg), FaultPlan("disagree", after_s=0.2, joint=1))
    d = Driver(rig.up(), _qd(1, 0.3))
    assert wait_for(lambda: bool(d.unhealthy), 3.0)
    d.stop()
    assert d.unhealthy[0].startswith("tracking: joint 1 (J2) is 0.0")
    assert "tolerance 0.05" in d.unhealthy[0]
    assert rig.emu.snapshot().faults == ()  # the bridge itself saw nothing wrong
    # No false alarm on the joints that did follow.
    assert np.abs(rig.adapter.tracking.error[[0, 2, 3, 4, 5]]).max() < 1e-6


def test_stuck_joint_trips_the_bridges_own_tracking_check(cfg: LapctlConfig,
                                                          rigs: Callable[..., Rig]) -> None:
    # The adapter's own check set loose (0.2 rad) so that the bridge's 3 deg check acts first.
    c = _cfg(cfg)
    opts = _opts()
    opts["joints"][0]["tracking_tolerance_rad"] = 0.2
    c = c.model_copy(update={"adapter": AdapterConfig(name="toumai", options=opts)})
    rig = rigs(c, FaultPlan("stuck", after_s=0.2, joint=0))
    d = Driver(rig.up(), _qd(0, 0.3))
    assert wait_for(lambda: bool(d.unhealthy), 3.0)
    d.stop()
    assert d.unhealthy[0].startswith("bridge_fault: tracking_error (2): J1: |q_sp - q| = 3.")
    assert rig.emu.snapshot().faults[0].code == FaultCode.TRACKING_ERROR


def test_commands_only_from_the_session_that_enabled(router: tuple[zenoh.Session, str],
                                                     cfg: LapctlConfig,
                                                     rigs: Callable[..., Rig]) -> None:
    c = _cfg(cfg)
    rig = rigs(c)
    a = rig.up()
    d = Driver(a, np.zeros(6))  # the holder keeps its enable fresh with zero commands
    # Another controller cannot take the arm while the holder is fresh.
    other = ToumaiAdapter(c, router[0])
    try:
        other.configure()
        with pytest.raises(AdapterError, match=r"refused enable: enabled by session lapctl-.*code 100"):
            other.activate()
    finally:
        other.close()
    # A rogue publisher with a guessed nonce moves nothing.
    rogue = _client(router[1])
    try:
        pub = rogue.declare_publisher(bridge_keys(f"lapctl/{c.robot.name}").cmd)
        q_before = rig.emu.snapshot().q_arm.copy()
        now = time.time_ns()
        for k in range(20):
            pub.put(encode_command([10.0, 0, 0, 0, 0, 0], now + VALID_NS, session=a.session_id,
                                   nonce=12345, seq=10_000 + k, stamp_ns=now))
            time.sleep(0.005)
        assert wait_for(lambda: rig.emu.snapshot().rejected >= 20, 1.0)
    finally:
        rogue.close()
    d.stop()
    s = rig.emu.snapshot()
    assert s.last_reject == "wrong_session"
    np.testing.assert_allclose(s.q_arm, q_before, atol=1e-9)


def test_estop_brakes_and_reactivation(cfg: LapctlConfig, rigs: Callable[..., Rig]) -> None:
    rig = rigs(_cfg(cfg))
    a = rig.up()
    a.estop()
    assert a.lifecycle is Lifecycle.INACTIVE
    assert wait_for(lambda: rig.emu.snapshot().mode is Mode.FAULT, 1.0)
    assert rig.emu.snapshot().faults[0].name == "estop"
    a.activate()
    assert rig.emu.snapshot().mode is Mode.ENABLED and a.health() == (True, "")


def test_configure_fails_clearly(cfg: LapctlConfig, rigs: Callable[..., Rig],
                                 router: tuple[zenoh.Session, str]) -> None:
    nobody = ToumaiAdapter(_cfg(cfg, connect_timeout_s=0.3), router[0])
    with pytest.raises(AdapterError, match=r"no bridge liveliness token lapctl/toumai\d+/alive/robot"):
        nobody.configure()
    assert nobody.lifecycle is Lifecycle.UNCONFIGURED
    nobody.close()
    # A bridge whose joints are in rad where the config says deg, and whose speed is too low.
    joints = tuple(BridgeJoint(j.name, "rad", -3.0, 3.0, 0.35, 3.0) for j in default_joints(6))
    c = _cfg(cfg)
    rig = rigs(c, q0_deg=np.asarray(c.robot.q_home_rad), joints=joints)
    with pytest.raises(AdapterError) as e:
        rig.adapter.configure()
    assert "joint J1: the bridge uses 'rad', the config says 'deg'" in str(e.value)
    opts = _opts()
    for j in opts["joints"]:
        j["unit"] = "rad"
    c2 = c.model_copy(update={"adapter": AdapterConfig(name="toumai", options=opts)})
    slow = ToumaiAdapter(c2, router[0])
    with pytest.raises(AdapterError) as e:
        slow.configure()
    slow.close()
    assert "joint J4: robot.qd_max_rad_s 0.4 exceeds the bridge's 0.35" in str(e.value)
    assert "joint J1" not in str(e.value)
