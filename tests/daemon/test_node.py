"""The daemon node over real Zenoh on loopback: every watchdog rule seen at the adapter (the
command a robot would receive) and in the state, ctl, status, liveliness, shutdown, sd_notify.

Inputs travel through a real client session to the daemon's router; the tests pick the time
each cycle runs at (``Daemon.cycle(tick, now_ns)``) so ages are exact, not raced.
"""

from __future__ import annotations

import itertools
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh

from lapctl.config import LapctlConfig
from lapctl.daemon import Daemon, Notifier
from lapctl.kinematics.rcm import RcmModel
from lapctl.messages import CycleStatus, Keypoint, KeypointFrame, Target
from lapctl.safety import SupervisorState
from lapctl.security.audit import caller_attachment
from lapctl.spine.clock import ClockTick
from lapctl.wire import (
    decode_ctl_reply,
    decode_joint_velocity,
    decode_status,
    encode_ctl_request,
    encode_deadman,
    encode_instruments,
    encode_joint_state,
    encode_keypoints,
    encode_target,
    keys,
    root_for,
)
from lapctl.wire.limits import WireLimits
from tests.daemon.doubles import RecordingAdapter, ScriptedController
from tests.integration.netutil import client, free_port, router, wait_until

#: How long a message may take to arrive through the loopback router before a test calls it
#: lost: an upper bound, not a speed (waits return as soon as the message is there). 3 s was
#: not enough for the suite at load 10.
EVENTUALLY_S = 10.0

S = SupervisorState
MS = 1_000_000
_names = itertools.count()


@pytest.fixture(scope="module")
def net(cfg: LapctlConfig) -> Iterator[tuple[Any, Any]]:
    port = free_port()
    r = router(cfg, port)
    c = client(cfg, port)
    yield r, c
    c.close()
    r.close()


class Rig:
    """A started daemon with a scripted controller and a recording adapter, plus a client."""

    def __init__(self, cfg: LapctlConfig, net: tuple[Any, Any], notifier: Notifier | None = None,
                 stall_timeout_s: float = 60.0, trocar: bool = False):
        # The tests wait for Zenoh between cycles: the stall watchdog only where it is tested.
        # The scripted commands are arbitrary joint motions: without a trocar unless asked for
        # (the safety filter would refuse those that lever the port).
        over: dict[str, Any] = {"name": f"node{next(_names)}"}
        if not trocar:
            over.update(rcm="none", trocar=None)
        robot = cfg.robot.model_copy(update=over)
        wd = cfg.watchdog.model_copy(update={"stall_timeout_s": stall_timeout_s})
        self.cfg = cfg.model_copy(update={"robot": robot, "watchdog": wd})
        self.router, self.client = net
        self.keys = keys(root_for(robot.name))
        self.adapter = RecordingAdapter(self.cfg)
        self.ctrl = ScriptedController(self.cfg)
        self.d = Daemon(self.cfg, session=self.router, adapter=self.adapter,
                        controller=self.ctrl, notifier=notifier)
        self.d.start()
        c = self.client
        self.pub_js = c.declare_publisher(self.keys.joint_state)
        self.pub_kp = c.declare_publisher(self.keys.keypoints)
        self.pub = {k: c.declare_publisher(getattr(self.keys, k))
                    for k in ("instruments", "target", "deadman")}
        self.cmd_sub = c.declare_subscriber(self.keys.joint_velocity,
                                            zenoh.handlers.RingChannel(256))
        self.status_sub = c.declare_subscriber(self.keys.status, zenoh.handlers.RingChannel(64))
        self.seq = itertools.count()
        self.tick = ClockTick()
        self.t0 = time.time_ns()
        self.now = self.t0
        self.q = np.asarray(self.cfg.robot.q_home_rad, dtype=float).copy()

    def close(self) -> None:
        for e in [self.pub_js, self.pub_kp, self.cmd_sub, self.status_sub, *self.pub.values()]:
            e.undeclare()
        if self.d._started:
            self.d.shutdown()

    # -- inputs (stamped with the virtual time), delivered before the next cycle
    def _deliver(self, mb: Any, before: int) -> None:
        ok = wait_until(lambda: (self.d._poll_inputs(self.now) or True)
                        and mb.counters["received"] > before, EVENTUALLY_S)
        assert ok, f"{mb.name} never arrived"

    def send_js(self, q: np.ndarray | None = None) -> None:
        mb = self.d.mb_joint_state
        before = mb.counters["received"]
        self.pub_js.put(encode_joint_state(self.q if q is None else q, np.zeros(6),
                                           seq=next(self.seq), stamp_ns=self.now))
        self._deliver(mb, before)

    def send_kp(self) -> None:
        mb = self.d.mb_keypoints
        before = mb.counters["received"]
        fr = KeypointFrame(self.now - 5 * MS, (Keypoint("tool1", 650.0, 500.0, 0.08, 1.0),))
        self.pub_kp.put(encode_keypoints(fr, seq=next(self.seq), stamp_ns=self.now))
        self._deliver(mb, before)

    def send_raw(self, key: str, payload: bytes, mb: Any) -> None:
        before = mb.counters["received"]
        getattr(self, "pub_js" if key == "joint_state" else "pub_kp").put(payload) \
            if key in ("joint_state", "keypoints") else self.pub[key].put(payload)
        self._deliver(mb, before)

    def fresh(self) -> None:
        self.send_js()
        self.send_kp()

    # -- cycles
    def cycle(self, dt_ms: float = 10.0, late: bool = False) -> np.ndarray:
        """Advance the virtual time, run one cycle, return what the robot got (zero if nothing)."""
        self.now += int(dt_ms * MS)
        t = self.tick
        t.index += 1
        t.missed = 1 if late else 0
        n_before = len(self.adapter.writes)
        self.d.cycle(t, self.now)
        if len(self.adapter.writes) == n_before:
            return np.zeros(6)
        return self.adapter.writes[-1][0]

    def run(self, cycles: int, **kw: Any) -> list[np.ndarray]:
        """``cycles`` cycles with inputs fresh enough: joint state every 20 ms (< 30 ms),
        keypoints every 100 ms (< 150 ms)."""
        out = []
        for i in range(cycles):
            if i % 2 == 0:
                self.send_js()
            if i % 10 == 0:
                self.send_kp()
            out.append(self.cycle(**kw))
        return out

    def ctl(self, cmd: str, strategy: str | None = None) -> Any:
        """A ctl query over Zenoh; the daemon answers it in the next cycles."""
        return self.ctl_raw(encode_ctl_request(cmd, strategy, seq=next(self.seq),
                                               stamp_ns=self.now))

    def ctl_raw(self, payload: bytes) -> Any:
        # Identified by its session's link (the gate refuses anonymous ctl over Zenoh).
        replies = self.client.get(self.keys.ctl, payload=payload, timeout=EVENTUALLY_S,
                                  attachment=caller_attachment(self.client, "test"))
        got: list[Any] = []
        deadline = time.monotonic() + EVENTUALLY_S
        while not got and time.monotonic() < deadline:
            self.d._poll_ctl(self.now)
            r = replies.try_recv()
            if r is not None and r.ok is not None:
                got.append(decode_ctl_reply(r.ok.payload.to_bytes()).body)
            time.sleep(0.005)
        assert got, f"no reply to {payload!r}"
        return got[0]

    def enable_and_move(self, qd: np.ndarray) -> np.ndarray:
        self.ctrl.qd = qd
        assert self.ctl("enable").ok
        outs = self.run(20)
        assert self.d.supervisor.state is S.ACTIVE
        return outs[-1]


@pytest.fixture()
def rig(cfg: LapctlConfig, net: tuple[Any, Any]) -> Iterator[Rig]:
    r = Rig(cfg, net)
    yield r
    r.close()


QD = np.array([0.05, -0.04, 0.03, 0.0, 0.02, -0.01])


# --------------------------------------------------------------------------- start, enable


def test_lifecycle_and_explicit_enable(rig: Rig) -> None:
    assert rig.adapter.events[:2] == ["configure", "activate"]
    rig.ctrl.qd = QD
    for out in rig.run(5):
        np.testing.assert_array_equal(out, 0.0)           # idle: zero until enabled
    assert rig.d.supervisor.state is S.IDLE
    reply = rig.ctl("enable")
    assert (reply.ok, reply.state) == (True, "active")
    out = rig.run(60)[-1]
    np.testing.assert_allclose(out, QD)                    # ramped up to the command
    # Every command also went out on out/joint_velocity, valid for command_valid_for_s.
    lim = WireLimits.from_config(rig.cfg)
    msgs = []
    assert wait_until(lambda: (msgs.extend(iter(lambda: rig.cmd_sub.try_recv(), None)) or True)
                      and len(msgs) >= 65, EVENTUALLY_S)
    last = decode_joint_velocity(msgs[-1].payload.to_bytes(), lim)
    np.testing.assert_allclose(last.body.qd_rad_s, QD)
    assert last.body.valid_until_ns == last.stamp_ns + int(rig.cfg.watchdog.command_valid_for_s
                                                           * 1e9)
    # One time base: the command's instant is after the tick's time (the compute in between),
    # its validity command_valid_for_s from that instant (stamp and adapter alike).
    assert 0 <= last.stamp_ns - rig.now < 50 * MS
    assert rig.adapter.writes[-1][1] == last.body.valid_until_ns
    assert [m.seq for m in (decode_joint_velocity(x.payload.to_bytes(), lim) for x in msgs)] == \
        sorted(m.seq for m in (decode_joint_velocity(x.payload.to_bytes(), lim) for x in msgs))


def test_inputs_reach_the_controller(rig: Rig) -> None:
    rig.send_kp()
    mbt, mbi = rig.d.mb_target, rig.d.mb_instruments
    rig.send_raw("target", encode_target(Target("L1", p_in_base_m=(0.1, 0.2, 0.3)),
                                         seq=1, stamp_ns=rig.now), mbt)
    rig.send_raw("instruments", encode_instruments({"tool1": (0.1, 0.0, 0.4)}, seq=1,
                                                   stamp_ns=rig.now), mbi)
    assert rig.ctrl.frames[-1].points[0].id == "tool1"
    assert rig.ctrl.targets[-1].id == "L1"
    assert rig.ctrl.tips[-1] == {"tool1": (0.1, 0.0, 0.4)}


# --------------------------------------------------------------------------- rules


def test_stale_keypoints_hold_then_resume(rig: Rig) -> None:
    rig.enable_and_move(QD)
    for _ in range(16):                                    # 160 ms without keypoints
        rig.send_js()
        out = rig.cycle()
    np.testing.assert_array_equal(out, 0.0)
    assert (rig.d.supervisor.state, rig.d.supervisor.reason.value) == (S.HOLD, "keypoints_stale")
    outs = rig.run(30)
    assert rig.d.supervisor.state is S.ACTIVE
    np.testing.assert_allclose(outs[-1], QD)


def test_stale_joint_state_zero_then_fault(rig: Rig) -> None:
    rig.enable_and_move(QD)
    rig.send_kp()
    out = rig.cycle(dt_ms=35)                               # joint state 35 ms old
    np.testing.assert_array_equal(out, 0.0)
    assert rig.d.supervisor.reason.value == "joint_state_stale"
    for _ in range(50):                                      # 500 ms more without joint state
        rig.send_kp()
        out = rig.cycle()
    np.testing.assert_array_equal(out, 0.0)
    assert (rig.d.supervisor.state, rig.d.supervisor.reason.value) == (S.FAULT,
                                                                         "joint_state_lost")
    rig.run(5)
    assert rig.d.supervisor.state is S.FAULT                # latched
    reply = rig.ctl("enable")
    assert not reply.ok and reply.state == "fault" and "reset" in reply.error
    assert rig.ctl("reset").ok and rig.ctrl.resets == 1
    assert rig.ctl("enable").ok
    np.testing.assert_allclose(rig.run(60)[-1], QD)


def test_malformed_inputs_are_dropped_and_counted(rig: Rig) -> None:
    rig.enable_and_move(QD)
    d = rig.d
    garbage = [b"\xc1", msgpack.packb([1, 2]), msgpack.packb({"v": 9, "seq": 1, "stamp_ns": 1}),
               encode_joint_state([float("nan")] * 6, [0.0] * 6, seq=10**6, stamp_ns=rig.now),
               encode_joint_state([0.0] * 5, [0.0] * 5, seq=10**6 + 1, stamp_ns=rig.now),
               b"\x00" * 70000]
    for g in garbage:
        rig.send_raw("joint_state", g, d.mb_joint_state)
        rig.send_raw("keypoints", g, d.mb_keypoints)
        rig.send_raw("deadman", g, d.mb_deadman)
        rig.send_kp()
        rig.send_js()
        out = rig.cycle()
        np.testing.assert_allclose(out, QD)                  # never disturbed the command
    assert d.supervisor.state is S.ACTIVE
    st = d.status(rig.now)
    rej = st["counters"]["inputs"]["in/joint_state"]["rejected"]
    assert rej == {"malformed": 2, "schema": 1, "non_finite": 1, "count": 1, "too_large": 1}
    assert sum(st["counters"]["inputs"]["in/deadman"]["rejected"].values()) == 6


def test_solver_failure_zero_then_fault(rig: Rig) -> None:
    rig.enable_and_move(QD)
    rig.ctrl.status = CycleStatus.SOLVE_FAILED
    limit = rig.cfg.watchdog.solver_fail_limit
    outs = rig.run(limit - 1)
    assert all(not o.any() for o in outs)
    assert (rig.d.supervisor.state, rig.d.supervisor.reason.value) == (S.HOLD, "solve_failed")
    np.testing.assert_array_equal(rig.run(1)[0], 0.0)
    assert (rig.d.supervisor.state, rig.d.supervisor.reason.value) == (S.FAULT,
                                                                         "solver_failures")


def test_view_lost_holds(rig: Rig) -> None:
    rig.enable_and_move(QD)
    rig.ctrl.status = CycleStatus.VIEW_LOST
    np.testing.assert_array_equal(rig.run(1)[0], 0.0)
    assert rig.d.supervisor.reason.value == "view_lost"
    rig.ctrl.status = CycleStatus.OK
    assert rig.run(40)[-1].any()


def test_command_beyond_limits_is_scaled(rig: Rig) -> None:
    qd_max = np.asarray(rig.cfg.robot.qd_max_rad_s)
    big = 3.0 * qd_max * np.array([1, -1, 0.5, 0, 0, 0.2])
    out = rig.enable_and_move(big)
    k = np.max(np.abs(big) / qd_max)
    np.testing.assert_allclose(out, big / k, rtol=1e-9)     # direction kept, at the limit
    assert np.max(np.abs(out) / qd_max) == pytest.approx(1.0)
    rig.ctrl.qd = np.full(6, np.nan)
    np.testing.assert_array_equal(rig.run(1)[0], 0.0)       # non-finite never leaves
    assert rig.d.filter.counters["non_finite"] == 1


def test_joint_limit_stops_motion_toward_it(rig: Rig) -> None:
    r = rig.cfg.robot
    q = rig.q
    q[0] = r.q_max_rad[0] - r.joint_limit_margin_rad      # at the margin boundary
    rig.ctrl.qd = np.array([0.1, 0.05, 0, 0, 0, 0])
    assert rig.ctl("enable").ok
    out = rig.run(60)[-1]
    assert out[0] == 0.0 and out[1] == pytest.approx(0.05)
    rig.ctrl.qd = np.array([-0.1, 0.05, 0, 0, 0, 0])
    assert rig.run(60)[-1][0] == pytest.approx(-0.1)


def test_rcm_error_holds_then_faults_and_levering_commands_are_refused(
    cfg: LapctlConfig, net: tuple[Any, Any]
) -> None:
    rig = Rig(cfg, net, trocar=True)
    try:
        tr = rig.cfg.robot.trocar
        assert tr is not None
        # A pivot about the trocar passes; the controller reports the shaft on the port.
        st = RcmModel.from_config(rig.cfg).state(rig.q)
        pivot = np.linalg.svd(np.vstack([st.J_lateral, st.J_insertion]))[2][-1]
        pivot *= 0.02 / np.max(np.abs(pivot))
        rig.ctrl.rcm_error_m = 0.0
        np.testing.assert_allclose(rig.enable_and_move(pivot), pivot, atol=1e-12)
        # A wrist swing levers the port: refused by the filter, the robot gets zero.
        rig.ctrl.qd = np.array([0.0, 0.0, 0.0, 0.0, 0.4, 0.0])
        outs = rig.run(20)
        assert rig.d.filter.counters["rcm_refused"] > 0
        assert all(np.linalg.norm(RcmModel.from_config(rig.cfg).error(
            rig.q + o * rig.cfg.watchdog.command_valid_for_s)[0]) <= tr.hold_error_m for o in outs)
        # The shaft reported off the port: hold (zero), then back once it is within the limit.
        rig.ctrl.qd = pivot
        rig.ctrl.rcm_error_m = 1.5 * tr.hold_error_m
        np.testing.assert_array_equal(rig.run(1)[0], 0.0)
        assert (rig.d.supervisor.state, rig.d.supervisor.reason.value) == (S.HOLD, "rcm_error")
        rig.ctrl.rcm_error_m = 0.5 * tr.hold_error_m
        assert rig.run(40)[-1].any() and rig.d.supervisor.state is S.ACTIVE
        rig.ctrl.rcm_error_m = 1.5 * tr.fault_error_m
        np.testing.assert_array_equal(rig.run(1)[0], 0.0)
        assert (rig.d.supervisor.state, rig.d.supervisor.reason.value) == (S.FAULT, "rcm_fault")
    finally:
        rig.close()


def test_late_ticks_then_hold_then_resume(rig: Rig) -> None:
    rig.enable_and_move(QD)
    limit = rig.cfg.watchdog.overrun_fault_limit
    outs = rig.run(limit - 1, late=True)
    assert all(o.any() for o in outs)                        # counted, still moving
    np.testing.assert_array_equal(rig.run(1, late=True)[0], 0.0)
    assert (rig.d.supervisor.state, rig.d.supervisor.reason.value) == (S.HOLD, "overruns")
    assert rig.run(40)[-1].any()                             # on time again: moving
    assert rig.d.supervisor.state is S.ACTIVE and rig.d.supervisor.counters["faults"] == 0


def test_deadman(cfg: LapctlConfig, net: tuple[Any, Any]) -> None:
    wd = cfg.watchdog.model_copy(update={"deadman_required": True})
    r = Rig(cfg.model_copy(update={"watchdog": wd}), net)
    try:
        r.ctrl.qd = QD
        assert r.ctl("enable").ok
        np.testing.assert_array_equal(r.run(10)[-1], 0.0)
        assert r.d.supervisor.reason.value == "deadman"
        outs = []
        for _ in range(25):
            r.send_raw("deadman", encode_deadman(True, seq=next(r.seq), stamp_ns=r.now),
                       r.d.mb_deadman)
            outs += r.run(1)
        np.testing.assert_allclose(outs[-1], QD)
        for _ in range(25):                                  # 250 ms without a heartbeat
            out = r.run(1)[0]
        np.testing.assert_array_equal(out, 0.0)
        assert r.d.supervisor.reason.value == "deadman"
    finally:
        r.close()


def test_stall_watchdog_stops_the_adapter(cfg: LapctlConfig, net: tuple[Any, Any]) -> None:
    rig = Rig(cfg, net, stall_timeout_s=0.05)
    try:
        rig.ctrl.qd = QD
        assert rig.ctl("enable").ok
        stops = rig.adapter.stops
        rig.run(1)
        assert wait_until(lambda: rig.adapter.stops > stops, EVENTUALLY_S)  # no cycles: the thread acts
        rig.fresh()
        out = rig.cycle()
        np.testing.assert_array_equal(out, 0.0)
        assert (rig.d.supervisor.state, rig.d.supervisor.reason.value) == (S.HOLD, "stall")
        assert rig.d.supervisor.counters["stalls"] >= 1
    finally:
        rig.close()


def test_estop_and_reset(rig: Rig) -> None:
    rig.enable_and_move(QD)
    reply = rig.ctl("estop")
    assert (reply.ok, reply.state) == (True, "estop")
    assert rig.adapter.estops == 1 and not rig.adapter.active
    n = len(rig.adapter.writes)
    for out in rig.run(10):
        np.testing.assert_array_equal(out, 0.0)
    assert len(rig.adapter.writes) == n                      # nothing written while e-stopped
    assert not rig.ctl("enable").ok
    reply = rig.ctl("reset")
    assert (reply.ok, reply.state) == (True, "idle") and rig.adapter.active
    assert rig.ctl("enable").ok
    np.testing.assert_allclose(rig.run(60)[-1], QD)


def test_estop_key_acts_first_in_the_next_tick(rig: Rig) -> None:
    """issue 11: an estop behind a full ctl ring and full input rings stops in the very next
    tick, before any input or request of that tick is read; no reply or identity needed."""
    from lapctl.wire import decode_ctl_reply, encode_estop

    rig.enable_and_move(QD)
    c = rig.client
    att = caller_attachment(c, "flood")
    replies = [c.get(rig.keys.ctl, payload=b"\xc1", attachment=att, timeout=EVENTUALLY_S)
               for _ in range(100)]
    seen_kp = c.declare_subscriber(rig.keys.keypoints, zenoh.handlers.FifoChannel(256))
    seen_estop = c.declare_subscriber(rig.keys.estop, zenoh.handlers.FifoChannel(4))
    for _ in range(100):
        rig.pub_kp.put(b"\xc1")
    c.put(rig.keys.estop, encode_estop("console1", "test", seq=1, stamp_ns=rig.now))
    # Everything has gone through the router (a second subscriber saw it) and waits in the
    # daemon's rings.
    kp: list[Any] = []
    assert wait_until(lambda: (kp.extend(iter(lambda: seen_kp.try_recv(), None)) or True)
                      and len(kp) >= 100 and seen_estop.try_recv() is not None, EVENTUALLY_S)
    time.sleep(0.05)
    seen_kp.undeclare()
    seen_estop.undeclare()
    req0 = rig.d.ctl_gate.counters["requests"]
    np.testing.assert_array_equal(rig.cycle(), 0.0)       # one tick
    assert rig.d.supervisor.state is S.ESTOP and rig.adapter.estops == 1
    assert "estop key from console1: test" in [r.error for r in rig.d.audit.recent()]
    # That same tick then served its budget of the flood, already answering "estop".
    assert rig.d.ctl_gate.counters["requests"] - req0 > 0
    got: list[str] = []

    def collect() -> bool:
        for r in replies:
            try:
                x = r.try_recv()
            except zenoh.ZError:  # no reply: overwritten in the ctl ring, or not served yet
                continue
            if x is not None and x.ok is not None:
                got.append(decode_ctl_reply(x.ok.payload.to_bytes()).body.state)
        return bool(got)

    assert wait_until(collect, EVENTUALLY_S)
    assert set(got) == {"estop"}
    assert rig.d.mb_keypoints.rejected.get("malformed", 0) > 0


def test_cycle_exceptions_give_zero_then_fault(rig: Rig) -> None:
    rig.enable_and_move(QD)
    rig.ctrl.raise_on_step = RuntimeError("controller bug")
    limit = rig.cfg.watchdog.solver_fail_limit
    outs = rig.run(limit - 1)
    assert all(not o.any() for o in outs)
    assert (rig.d.supervisor.state, rig.d.supervisor.reason.value) == (S.HOLD, "cycle_error")
    rig.run(1)
    assert (rig.d.supervisor.state, rig.d.supervisor.reason.value) == (S.FAULT, "cycle_errors")
    assert rig.d.counters["cycle_errors"] == limit
    assert "controller bug" in rig.d.last_error
    np.testing.assert_array_equal(rig.ctrl.applied[-1], 0.0)


def test_adapter_write_failure_stops_it(rig: Rig) -> None:
    rig.enable_and_move(QD)
    rig.adapter.fail_writes = True
    stops = rig.adapter.stops
    rig.run(1)
    assert rig.adapter.stops == stops + 1
    assert rig.d.counters["cycle_errors"] == 1
    assert rig.d.supervisor.reason.value == "cycle_error"


def test_unhealthy_adapter_faults(rig: Rig) -> None:
    rig.enable_and_move(QD)
    rig.adapter.healthy = False
    np.testing.assert_array_equal(rig.run(1)[0], 0.0)
    assert (rig.d.supervisor.state, rig.d.supervisor.reason.value) == (S.FAULT, "adapter_fault")


def test_strategy_requests(rig: Rig) -> None:
    r = rig.ctl("strategy")
    assert r.ok and r.strategy == rig.cfg.controller.strategy
    r = rig.ctl("set_strategy", "classical")
    assert r.ok and r.strategy == "classical" == rig.ctrl.strategy
    r = rig.ctl("set_strategy", "bogus")
    assert not r.ok and "bogus" in r.error and r.strategy == "classical"
    # A malformed request gets a refusal, not silence.
    rep = rig.ctl_raw(b"\xc1")
    assert not rep.ok and "bad request" in rep.error and rep.state == "idle"
    # The gate refused the malformed one; the daemon the unknown strategy.
    assert rig.d.ctl_gate.counters["refused"] == 2 and rig.d.ctl_gate.counters["invalid"] == 1
    assert rig.d.counters["ctl_refused"] == 1


def test_status_and_liveliness(rig: Rig) -> None:
    tok = rig.client.liveliness().declare_token(rig.keys.alive("vision"))
    try:
        rig.run(25)
        msgs: list[Any] = []
        assert wait_until(lambda: (msgs.extend(iter(lambda: rig.status_sub.try_recv(), None))
                                   or True) and len(msgs) >= 3, EVENTUALLY_S)
        st = decode_status(msgs[-1].payload.to_bytes()).body
        assert st["state"] == "idle" and st["strategy"] == rig.cfg.controller.strategy
        assert set(st["cycle_us"]) == {"p50", "p99", "max"}
        assert st["counters"]["cycles"] >= 20
        assert st["fov"]["margin_px"] == pytest.approx(420.0 - np.hypot(0.0, 0.0))
        assert st["adapter"]["lifecycle"] == "active"
        assert wait_until(lambda: "vision" in rig.d.status()["alive"], EVENTUALLY_S)
        assert "controller" in rig.d.status()["alive"]
    finally:
        tok.undeclare()
    assert wait_until(lambda: (rig.run(1) and False) or "vision" not in rig.d.status()["alive"],
                      3.0)


def test_shutdown_zero_first_then_deactivate_and_close(rig: Rig) -> None:
    rig.enable_and_move(QD)
    live = rig.client.liveliness().declare_subscriber(rig.keys.alive("controller"),
                                                      zenoh.handlers.RingChannel(8), history=True)
    assert wait_until(lambda: live.try_recv() is not None, EVENTUALLY_S)
    rig.d.shutdown()
    np.testing.assert_array_equal(rig.adapter.writes[-1][0], 0.0)
    assert rig.adapter.events[-3:] == ["stop", "deactivate", "close"]
    assert rig.adapter.lifecycle.value == "finalized"
    gone = []
    assert wait_until(lambda: (gone.extend(iter(lambda: live.try_recv(), None)) or True)
                      and any(s.kind == zenoh.SampleKind.DELETE for s in gone), EVENTUALLY_S)
    live.undeclare()


def test_sd_notify(cfg: LapctlConfig, net: tuple[Any, Any], tmp_path: Path) -> None:
    path = str(tmp_path / "n.sock")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    s.settimeout(2.0)
    try:
        r = Rig(cfg, net, notifier=Notifier(path, watchdog_usec=30_000))
        assert s.recv(64) == b"READY=1"
        r.run(1)
        assert s.recv(64) == b"WATCHDOG=1"
        time.sleep(0.015)
        r.run(1, late=True)                                  # a late tick pings nothing
        time.sleep(0.015)
        r.ctrl.raise_on_step = RuntimeError("x")
        r.run(1)                                             # nor a failed one
        r.ctrl.raise_on_step = None
        time.sleep(0.015)
        r.run(1)
        assert s.recv(64) == b"WATCHDOG=1"
        r.close()
        assert s.recv(64) == b"STOPPING=1"
    finally:
        s.close()


def test_failed_start_cleans_up(cfg: LapctlConfig, net: tuple[Any, Any]) -> None:
    class NoRobot(RecordingAdapter):
        def _on_configure(self) -> None:
            raise OSError("robot unreachable")

    robot = cfg.robot.model_copy(update={"name": f"node{next(_names)}"})
    c2 = cfg.model_copy(update={"robot": robot})
    a = NoRobot(c2)
    d = Daemon(c2, session=net[0], adapter=a, controller=ScriptedController(c2))
    from lapctl.exceptions import AdapterError

    with pytest.raises(AdapterError, match="robot unreachable"):
        d.run(1.0)
    assert a.lifecycle.value == "finalized"
    assert d.counters["cycles"] == 0


# --------------------------------------------------------------------------- the adapter's read side


class ReadingAdapter(RecordingAdapter):
    """Supplies joint state and instruments itself (a robot driver in the adapter's process):
    each read hands what was queued, up to ``read_ring`` per channel; ``stray`` is a message on
    a channel it does not declare."""

    name = "reading"
    supplies = frozenset({"in/joint_state", "in/instruments"})
    read_ring = 3

    def __init__(self, cfg: LapctlConfig, session: Any = None) -> None:
        super().__init__(cfg, session)
        self.queue: list[tuple[str, bytes]] = []

    def _on_read(self) -> list[tuple[str, bytes]]:
        out, per = [], dict.fromkeys(self.supplies, 0)
        for ch, p in self.queue:
            if ch not in per or per[ch] < self.read_ring:
                out.append((ch, p))
                per[ch] = per.get(ch, 0) + 1
        self.queue = []
        return out


def test_an_adapter_that_reads_its_inputs_is_not_subscribed_for_them(
        cfg: LapctlConfig, net: tuple[Any, Any]) -> None:
    robot = cfg.robot.model_copy(update={"name": f"node{next(_names)}", "rcm": "none",
                                         "trocar": None})
    c2 = cfg.model_copy(update={"robot": robot})
    a = ReadingAdapter(c2)
    ctrl = ScriptedController(c2)
    d = Daemon(c2, session=net[0], adapter=a, controller=ctrl)
    d.start()
    try:
        assert "in/joint_state" not in d._subs and "in/instruments" not in d._subs
        assert "in/keypoints" in d._subs
        now = time.time_ns()
        q = np.asarray(c2.robot.q_home_rad, dtype=float)
        a.queue = [("in/joint_state", encode_joint_state(q, 0 * q, seq=i, stamp_ns=now))
                   for i in range(5)]
        a.queue += [("in/instruments", encode_instruments({"tool1": (0.1, 0.0, 0.3)}, seq=1,
                                                          stamp_ns=now)),
                    ("in/deadman", encode_deadman(True, seq=1, stamp_ns=now))]
        d._poll_inputs(now)
        js = d.mb_joint_state.snapshot()
        # Three joint states read (the adapter's ring), the channel counted full; the tips
        # reached the controller; the stray deadman was dropped and said.
        assert js["received"] == 3 and js["ring_full"] == 1
        assert ctrl.tips == [{"tool1": (0.1, 0.0, 0.3)}]
        assert d.mb_instruments.snapshot()["ring_full"] == 0
        assert d.mb_deadman.counters["received"] == 0
        assert a.counters["read_errors"] == 1 and "in/deadman" in a.message
    finally:
        d.shutdown()


def test_an_adapter_that_supplies_an_unknown_channel_is_refused(cfg: LapctlConfig,
                                                                net: tuple[Any, Any]) -> None:
    from lapctl.exceptions import AdapterError

    class Odd(RecordingAdapter):
        supplies = frozenset({"in/joint_state", "in/lidar"})

    with pytest.raises(AdapterError, match="in/lidar"):
        Daemon(cfg, session=net[0], adapter=Odd(cfg), controller=ScriptedController(cfg))


def test_an_exception_in_polling_ends_the_cycle_through_the_ticks_fail(
        rig: Rig, monkeypatch: pytest.MonkeyPatch) -> None:
    """Outside the tick (polling): zero to the adapter and on out/joint_velocity, counted, the
    supervisor told; the same path as an exception inside the tick (Tick.fail)."""
    rig.enable_and_move(QD)
    cmds_before = rig.cmd_sub.try_recv()
    while cmds_before is not None:
        cmds_before = rig.cmd_sub.try_recv()

    def broken(_now: int) -> None:
        raise RuntimeError("ctl queue gone")

    monkeypatch.setattr(rig.d, "_poll_ctl", broken)
    errors = rig.d.counters["cycle_errors"]
    out = rig.cycle()
    np.testing.assert_array_equal(out, 0.0)
    assert rig.d.counters["cycle_errors"] == errors + 1
    assert rig.d.last_error == "RuntimeError: ctl queue gone"
    assert rig.d.supervisor.reason.value == "cycle_error"
    limits = WireLimits.from_config(rig.cfg)

    def zero_published() -> bool:
        s = rig.cmd_sub.try_recv()
        return s is not None and not decode_joint_velocity(
            s.payload.to_bytes(), limits).body.qd_rad_s.any()

    assert wait_until(zero_published, EVENTUALLY_S)
