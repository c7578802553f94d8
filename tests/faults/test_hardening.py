"""Issue 11 against ``lapctl run`` as a real process on loopback: the estop in a ctl flood,
poisoned stamps, replayed ctl, floods on every input key, large payloads from many sessions.

The attackers run as their own processes (tests/faults/attack.py) and talk to the daemon's
router directly, as the independent test client did. Rates are what this machine reached (they
are printed); the assertions are about the daemon's behaviour, not about the rate.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from lapctl.commands.ctl import next_seq, publish_estop
from lapctl.controller.types import Keypoint, KeypointFrame, Target
from lapctl.security.audit import caller_attachment, read_audit
from lapctl.spine.inputs import INPUT_BUDGET_NS
from lapctl.wire import decode_ctl_reply, encode_ctl_request, encode_keypoints, encode_target
from tests.conftest import REPO_ROOT
from tests.faults.harness import Bench, child_env
from tests.integration.netutil import endpoint

pytestmark = pytest.mark.integration

MS = 1_000_000


@pytest.fixture(scope="module")
def bench(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Bench]:
    tmp = tmp_path_factory.mktemp("hardening")
    b = Bench(tmp, extra_toml=f'[recorder]\nenabled = true\ndirectory = "{tmp / "rec"}"\n')
    try:
        b.ensure_active(60.0)
        yield b
    finally:
        b.close()


def _attack(b: Bench, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "tests.faults.attack", args[0], endpoint(b.port), b.keys.root,
         *args[1:]], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=child_env(), cwd=str(REPO_ROOT))


def _report(p: subprocess.Popen[str], timeout_s: float = 120.0) -> dict[str, Any]:
    out, err = p.communicate(timeout=timeout_s)
    assert p.returncode == 0, err
    rep: dict[str, Any] = json.loads(out.strip().splitlines()[-1])
    print("attack:", rep)
    return rep


def _client(b: Bench) -> Any:
    import zenoh

    conf = {"mode": "client", "connect": {"endpoints": [endpoint(b.port)]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}
    return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))


def _counter(st: dict[str, Any], *path: str) -> int:
    x: Any = st["counters"]
    for p in path:
        x = x.get(p, 0) if isinstance(x, dict) else 0
    return int(x or 0)


def _rate_hz(b: Bench, t0_ns: int) -> float:
    """Loop rate between the first status after ``t0_ns`` and the latest [Hz]."""
    sts = b.status.since(t0_ns)
    assert len(sts) >= 2
    a, z = sts[0], sts[-1]
    return (z["counters"]["cycles"] - a["counters"]["cycles"]) / (z["uptime_s"] - a["uptime_s"])


def test_estop_takes_effect_during_a_ctl_flood(bench: Bench) -> None:
    bench.ensure_active()
    st0 = bench.latest()
    floods = [_attack(bench, "ctl-flood", "2500", "6") for _ in range(4)]
    time.sleep(2.0)
    s = _client(bench)
    try:
        t_send = time.time_ns()
        state = publish_estop(s, bench.keys, "test", "estop during a ctl flood", 2.0)
        t_seen = time.time_ns()
    finally:
        s.close()
    seen = [(round(b["uptime_s"], 3), b["state"], b["reason"]) for b in bench.status.since(t_send)]
    assert state == "estop", (f"no estop confirmation in 2 s on a new session; the bench's own "
                              f"status subscriber saw {seen[:20]}: " + bench.log_tail())
    # The first zero command after the estop was put (what the robot sees).
    first_zero = next(c for c in bench.cmds.since(t_send) if not any(c.qd))
    print(f"estop: out/status confirmed after {(t_seen - t_send) / MS:.1f} ms, first zero "
          f"command {(first_zero.recv_ns - t_send) / MS:.1f} ms after the put")
    assert (first_zero.recv_ns - t_send) / MS < 250.0
    reps = [_report(p) for p in floods]
    st = bench.latest()
    assert st["state"] == "estop"
    assert _counter(st, "estop", "received") - _counter(st0, "estop", "received") >= 1
    # The daemon's own measure, from the estop's stamp to the tick that acted on it (transport
    # and scheduling included; that it is the first thing a tick does is shown in
    # tests/daemon/test_node.py::test_estop_key_acts_first_in_the_next_tick).
    est = st["counters"]["estop"]
    print(f"estop: {est['latency_ms_max']} ms from its stamp to the tick, {est['ticks_max']} "
          f"ticks (load average {os.getloadavg()[0]:.1f})")
    assert est["latency_ms_max"] < 250.0
    busy = _counter(st, "ctl", "busy") - _counter(st0, "ctl", "busy")
    total = sum(r["sent"] for r in reps)
    print(f"ctl flood: {total} queries at {sum(r['rate'] for r in reps):.0f}/s; busy {busy}")
    assert busy > 0
    # The command line too, during a second flood of 10,000 queries/s (a new process: lapctl
    # ctl estop publishes the key). The floods run for 20 s, far longer than the command takes
    # even on a loaded machine; that they were still on when it returned is checked.
    bench.ensure_active()
    floods = [_attack(bench, "ctl-flood", "2500", "20") for _ in range(4)]
    time.sleep(2.0)
    t_cli = time.time_ns()
    r = subprocess.run([sys.executable, "-m", "lapctl", "ctl", "estop", "--config",
                        str(bench.cfg_path), "--connect", endpoint(bench.port)],
                       capture_output=True, text=True, timeout=60, env=child_env())
    during = all(p.poll() is None for p in floods)
    t_done = time.time_ns()
    assert r.returncode == 0 and "confirmed by out/status" in r.stdout, r.stdout + r.stderr
    assert during, "the flood ended before lapctl ctl estop returned"
    assert bench.state() == "estop"
    time.sleep(0.2)
    assert not any(c.qd.any() for c in bench.cmds.since(t_done)), "motion after the estop"
    reps = [_report(p) for p in floods]
    print(f"lapctl ctl estop during a flood of {sum(r['rate'] for r in reps):.0f} queries/s: "
          f"exit 0 after {(t_done - t_cli) / MS:.0f} ms (process start included)")
    bench.ensure_active()


def test_poisoned_stamps_do_not_stop_tracking(bench: Bench) -> None:
    bench.ensure_active()
    st0 = bench.latest()
    kp = bench.keys.keypoints
    now = time.time_ns()
    tool = Keypoint("tool1", bench.robot.tool_px[0], bench.robot.tool_px[1], 0.08, 1.0)
    # seq 1e9 with a frame stamped in 2262; then a frame stamped now + 10 s.
    bench.put(kp, encode_keypoints(KeypointFrame(2**63 - 1, (tool,)), seq=10**9, stamp_ns=now))
    bench.put(kp, encode_keypoints(KeypointFrame(now + 10_000 * MS, (tool,)), seq=10**9 + 1,
                                   stamp_ns=now))
    # A valid frame with seq 1e9 + 2 (accepted): the robot node's own seq then restarts below.
    bench.put(kp, encode_keypoints(KeypointFrame(now - 5 * MS, (tool,)), seq=10**9 + 2,
                                   stamp_ns=now))
    # in/target stamped 1970.
    bench.put(bench.keys.target, encode_target(
        Target(id="t", p_in_base_m=None, s_px=(640.0, 512.0), phase="work"), seq=1, stamp_ns=1))
    t0 = time.time_ns()
    time.sleep(1.5)
    st = bench.latest()
    kin0, kin = st0["counters"]["inputs"]["in/keypoints"], st["counters"]["inputs"]["in/keypoints"]
    assert kin["rejected"].get("future", 0) - kin0["rejected"].get("future", 0) == 2
    tin0, tin = st0["counters"]["inputs"]["in/target"], st["counters"]["inputs"]["in/target"]
    assert tin["rejected"].get("stale", 0) - tin0["rejected"].get("stale", 0) == 1
    # Tracking continued: never a hold for the view or the keypoints (what the poisoned frame
    # caused before), no fault, fresh keypoints, the arm moving. (A loaded machine may hold a
    # tick for a late joint state or a solve over its budget: not this test's subject.)
    after = bench.status.since(t0)
    assert not [s for s in after if s["reason"] in ("view_lost", "keypoints_stale")], [
        (s["state"], s["reason"]) for s in after]
    assert all(s["state"] in ("active", "hold") for s in after)
    assert st["counters"]["faults"] == st0["counters"]["faults"]
    assert st["ages_ms"]["keypoints"] is not None and st["ages_ms"]["keypoints"] < 150
    assert bench.cmds.moving_since(t0 + 500 * MS)


def test_replayed_ctl_is_refused_and_every_request_audited(bench: Bench) -> None:
    bench.ensure_active()
    s = _client(bench)
    try:
        att = caller_attachment(s, "replayer")

        def send(payload: bytes) -> Any:
            for reply in s.get(bench.keys.ctl, payload=payload, attachment=att, timeout=3.0):
                if reply.ok is not None:
                    return decode_ctl_reply(reply.ok.payload.to_bytes()).body
            return None

        req = encode_ctl_request("strategy", "visionsafe_enhanced", seq=next_seq(),
                                 stamp_ns=time.time_ns())
        first = send(req)
        assert first is not None and first.ok, first
        again = send(req)
        assert again is not None and not again.ok and "already used" in again.error
        time.sleep(2.3)
        late = send(req)
        assert late is not None and not late.ok and "replay window" in late.error
        zid = str(s.info.zid())
    finally:
        s.close()
    time.sleep(0.3)
    audit = read_audit(Path(bench.cfg.recorder.directory) / "ctl-audit.jsonl")
    mine = [a for a in audit if a["caller"].get("zid") == zid]
    assert [a["ok"] for a in mine] == [True, False, False]
    assert all(a["caller"]["linked"] and a["caller"]["address"] for a in mine)
    assert "already used" in mine[1]["error"] and "replay window" in mine[2]["error"]
    # Every request that was acted on names its caller as the link shows it.
    assert all(a["caller"]["linked"] and a["caller"]["address"] for a in audit
               if a["ok"] and a["cmd"] != "estop")
    unknown = [a for a in audit if not a["caller"]["linked"]]
    assert all(not a["ok"] or a["cmd"] == "estop" for a in unknown)


def _loop_thread(pid: int) -> tuple[int, int]:
    """``(ns on a CPU, ns waiting for one)`` of the daemon's loop thread (its main thread) so
    far, from /proc/PID/task/PID/schedstat; ``(0, 0)`` where the kernel gives none."""
    try:
        run, wait, _ = Path(f"/proc/{pid}/task/{pid}/schedstat").read_text().split()
        return int(run), int(wait)
    except (OSError, ValueError):
        return 0, 0


#: The loop thread waited for a CPU more than this share of the flood's window: the machine,
#: not the flood, sets the loop's rate (quiet: 1-4%; beside two CPU hogs: 42-78%, measured).
STARVED_WAIT_SHARE = 0.15


def test_flood_on_every_input_key_keeps_the_loop_and_tracking(bench: Bench) -> None:
    bench.ensure_active()
    pid = bench.proc.pid
    t_quiet = time.time_ns()
    q0, cq0 = _loop_thread(pid), bench.latest()["counters"]["cycles"]
    time.sleep(3.0)
    quiet = _rate_hz(bench, t_quiet)  # the loop rate this machine gives now, without a flood
    q1 = _loop_thread(pid)
    st0 = bench.latest()
    p = _attack(bench, "input-flood", "5000", "6")
    time.sleep(2.0)  # the flood is on
    t0 = time.time_ns()
    f0, n0, c0 = _loop_thread(pid), time.monotonic_ns(), bench.latest()["counters"]["cycles"]
    time.sleep(3.0)
    t1 = time.time_ns()
    f1, n1, c1 = _loop_thread(pid), time.monotonic_ns(), bench.latest()["counters"]["cycles"]
    rep = _report(p)
    st = bench.latest()
    during = [s for s in bench.status.since(t0) if s["uptime_s"] * 1e9 + bench.t_start_ns < t1]
    assert during, "no status during the flood"
    rate = _rate_hz(bench, t0)
    # The machine's part: how long the loop thread waited for a CPU during the flood. The
    # flood's part, whatever the load: the loop thread's CPU time per tick, with and without.
    wait_share = (f1[1] - f0[1]) / max(1, n1 - n0)
    starved = wait_share > STARVED_WAIT_SHARE
    cpu_quiet_ms = (q1[0] - q0[0]) / max(1, st0["counters"]["cycles"] - cq0) / 1e6
    cpu_flood_ms = (f1[0] - f0[0]) / max(1, c1 - c0) / 1e6
    print(f"input flood {rep['rate_per_key']:.0f}/s per key: loop {rate:.1f} Hz "
          f"({quiet:.1f} Hz just before; load average {os.getloadavg()[0]:.1f}); loop thread "
          f"CPU per tick {cpu_quiet_ms:.2f} -> {cpu_flood_ms:.2f} ms, waited for a CPU "
          f"{100 * wait_share:.0f}% of the flood's window")
    # Nothing latched, tracking on (a loaded machine may hold a tick for a late joint state).
    assert not [(s["state"], s["reason"], s["detail"]) for s in during
                if s["state"] not in ("active", "hold")]
    if f1 != (0, 0):
        # Draining the rings costs at most the per-tick input budget (3 ms), load or not.
        assert cpu_flood_ms - cpu_quiet_ms <= INPUT_BUDGET_NS / 1e6, (cpu_quiet_ms, cpu_flood_ms)
    if not starved:
        # Where the machine gives the loop its CPU: >= 95 Hz on a machine that gives 100 Hz;
        # on a loaded one, the flood costs at most 5%; and it holds at most a quarter of the
        # time. A loop starved of CPU by other processes (two CPU hogs) keeps the rate the
        # machine leaves it, which two windows of 3 s cannot compare (measured beside two
        # hogs without any flood: 86, then 12 Hz).
        held = sum(s["state"] == "hold" for s in during)
        assert held <= len(during) // 4, [(s["state"], s["reason"]) for s in during]
        assert rate >= 0.95 * min(quiet, 100.0)
    assert bench.cmds.moving_since(t0)
    assert bench.latest()["counters"]["faults"] == st0["counters"]["faults"]
    kin0, kin = st0["counters"]["inputs"], st["counters"]["inputs"]
    for ch in ("in/keypoints", "in/joint_state"):
        assert kin[ch]["accepted"] > kin0[ch]["accepted"]  # the valid streams were read
        assert sum(kin[ch]["rejected"].values()) > sum(kin0[ch]["rejected"].values())
    full = {ch: kin[ch]["ring_full"] - kin0[ch]["ring_full"] for ch in kin}
    rej = {ch: sum(kin[ch]["rejected"].values()) - sum(kin0[ch]["rejected"].values())
           for ch in kin}
    print(f"flood: rejected {rej}; ticks with a full ring {full}")
    assert sum(full.values()) > 0  # the rings did fill: counted


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise AssertionError("no VmRSS")


def test_large_payloads_from_many_sessions_leave_memory_bounded(bench: Bench) -> None:
    bench.ensure_active()
    rss0 = _rss_mb(bench.proc.pid)
    rep = _report(_attack(bench, "big-sessions", "40", "20", "1000000"), 300.0)
    time.sleep(1.0)
    rss = _rss_mb(bench.proc.pid)
    print(f"RSS {rss0:.0f} MB -> {rss:.0f} MB after {rep['sent']} x 1 MB from 40 sessions")
    from lapctl import accel

    # The compiled kernels' runtime (numba, LLVM, the loaded kernels) is about 110 MB of the
    # daemon's baseline (docs/performance.md, "Compiled kernels"); the growth bound is the same.
    assert rss < 250.0 + (110.0 if accel.AVAILABLE else 0.0)
    assert rss - rss0 < 40.0
    assert bench.alive()
    bench.ensure_active()
