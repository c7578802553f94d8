"""A bench for the fault suite: the real daemon as a process, a robot and vision node, watchers.

:class:`Bench` owns a lab router in this process (free loopback port), starts the daemon as a
child process (``lapctl run`` with the zenoh adapter, or the injection launcher
``tests/faults/inject_child.py``) connected to it, and runs:

- :class:`RobotNode`: the robot driver and vision node the daemon expects, publishing
  ``in/joint_state`` at the loop rate and ``in/keypoints`` at 33 Hz with the tool 380 px from the
  FoV centre (outside the comfort disk, inside the FoV), so the controller commands motion. The
  arm does not move (the node only checks what it is told); each stream can be paused, and
  scripted actions (duplicate, reorder, raw payloads) run in its own thread, in stream order.
- :class:`CommandLog`: every ``out/joint_velocity`` message, decoded with plain msgpack (not the
  robot-side decoder, which would refuse exactly what is checked here), and
  :meth:`CommandLog.violations`: non-finite entries, wrong joint count, beyond the velocity
  limits, a change between consecutive commands beyond the acceleration limit (a stop excepted),
  a validity longer than ``watchdog.command_valid_for_s``.
- :class:`StatusLog`: every ``out/status`` body.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import zenoh

from lapctl.commands.ctl import next_seq
from lapctl.config import LapctlConfig, load_config
from lapctl.messages import Keypoint, KeypointFrame
from lapctl.security.audit import caller_attachment
from lapctl.wire import (
    decode_ctl_reply,
    decode_status,
    encode_ctl_request,
    encode_joint_state,
    encode_keypoints,
    keys,
    root_for,
)
from tests.conftest import REPO_ROOT
from tests.integration.netutil import endpoint, free_port, router, wait_until

SIM_TOML = REPO_ROOT / "configs" / "sim.toml"
LAPCTL = [sys.executable, "-m", "lapctl"]
INJECT_CHILD = Path(__file__).resolve().parent / "inject_child.py"
MS = 1_000_000

#: Where the robot node puts the tool: this far right of the FoV centre [px].
TOOL_OFFSET_PX = 380.0
#: Keypoints go out every this many joint-state ticks (100 Hz / 3 = 33 Hz).
KEYPOINT_EVERY = 3


def child_env() -> dict[str, str]:
    """The environment of daemon processes: one BLAS thread, unbuffered, no systemd socket."""
    e = dict(os.environ)
    e.update({"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"})
    e.pop("NOTIFY_SOCKET", None)
    return e


def write_config(tmp: Path, name: str, port: int, lab_port: int, extra: str = "") -> Path:
    """A config extending configs/sim.toml: router on ``port``, connected to the lab router,
    the generic zenoh adapter (the robot is the bench's node); ``extra`` TOML appended."""
    p = tmp / f"{name}.toml"
    p.write_text(
        f'extends = "{SIM_TOML}"\n'
        f'[zenoh]\nlisten = ["{endpoint(port)}"]\nconnect = ["{endpoint(lab_port)}"]\n'
        '[adapter]\nname = "zenoh"\n[robot.calibration]\nsimulated = true\n' + extra,
        encoding="utf-8",
    )
    return p


@dataclass
class Command:
    """One ``out/joint_velocity`` message as received (raw, unchecked)."""

    recv_ns: int
    seq: int
    stamp_ns: int
    qd: np.ndarray
    valid_until_ns: int
    raw_ok: bool = True


class _Poller:
    """A RingChannel subscriber drained on a background thread into ``on_sample``."""

    def __init__(self, session: Any, key: str, on_sample: Callable[[int, bytes], None],
                 capacity: int = 8192) -> None:
        self.sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(capacity))
        self._on = on_sample
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True, name=f"poll {key}")
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            s = self.sub.try_recv()
            if s is None:
                time.sleep(0.002)
                continue
            self._on(time.time_ns(), s.payload.to_bytes())

    def close(self) -> None:
        self._stop.set()
        self._t.join(2.0)
        with contextlib.suppress(Exception):
            self.sub.undeclare()


class CommandLog:
    """Every command the daemon (or its adapter) published, and checks against the limits."""

    def __init__(self, session: Any, cfg: LapctlConfig) -> None:
        self.cfg = cfg
        self.n = cfg.robot.n_joints
        self.qd_max = np.asarray(cfg.robot.qd_max_rad_s, dtype=float)
        self.dqd_max = np.asarray(cfg.robot.qdd_max_rad_s2, dtype=float) / cfg.loop.rate_hz
        self.valid_for_ns = int(cfg.watchdog.command_valid_for_s * 1e9)
        self.items: list[Command] = []
        self.unreadable = 0
        self._lock = threading.Lock()
        self._poll = _Poller(session, keys(root_for(cfg.robot.name)).joint_velocity, self._add)

    def _add(self, recv_ns: int, payload: bytes) -> None:
        try:
            m = msgpack.unpackb(payload, raw=False)
            qd = np.array(m["qd"], dtype=float)
            c = Command(recv_ns, int(m["seq"]), int(m["stamp_ns"]), qd, int(m["valid_until_ns"]))
        except Exception:
            self.unreadable += 1
            return
        with self._lock:
            self.items.append(c)

    def since(self, t0_ns: int, t1_ns: int | None = None) -> list[Command]:
        """Commands stamped in ``[t0_ns, t1_ns]`` (sender's stamp)."""
        with self._lock:
            items = list(self.items)
        return [c for c in items if c.stamp_ns >= t0_ns and (t1_ns is None or c.stamp_ns <= t1_ns)]

    def moving_since(self, t0_ns: int) -> bool:
        """A nonzero command stamped after ``t0_ns`` was received."""
        return any(c.qd.any() for c in self.since(t0_ns))

    def largest(self, t0_ns: int = 0) -> tuple[float, float]:
        """``(max |qd_j|, max |qd_j| / qd_max_j)`` over the commands since ``t0_ns``."""
        cs = self.since(t0_ns)
        if not cs:
            return 0.0, 0.0
        a = np.array([np.abs(c.qd) for c in cs if c.qd.shape == (self.n,)])
        if a.size == 0 or not np.isfinite(a).all():
            return math.inf, math.inf
        return float(a.max()), float((a / self.qd_max).max())

    def violations(self, t0_ns: int = 0, t1_ns: int | None = None) -> list[str]:
        """Every unsafe command since ``t0_ns``: empty when all were safe.

        A nonzero command already expired when sent (``valid_until_ns`` < ``stamp_ns``: a write
        that hung in the link) is void, a robot never executes it (the bridge contract's
        ``expired`` rule); it is listed by :meth:`void` and still checked for finiteness and
        limits. An expired zero command is a stop (the adapter's ``stop()`` sends those).
        Acceleration is checked between executable commands that follow each other (only void
        ones between them), against what the robot runs when the new one arrives: the previous
        command, or rest once that one has expired. A gap in ``seq`` (a message lost in
        transit) ends the chain, and a zero command (a stop) may always follow.
        """
        out = [f"{self.unreadable} unreadable command messages"] if self.unreadable else []
        prev: Command | None = None
        next_seq = -1
        tol = 1.0 + 1e-9
        for c in self.since(t0_ns, t1_ns):
            where = f"seq {c.seq} at {c.stamp_ns}"
            if c.qd.shape != (self.n,):
                out.append(f"{where}: {c.qd.shape[0] if c.qd.ndim else 0} joints, not {self.n}")
                prev = None
                continue
            if not np.isfinite(c.qd).all():
                out.append(f"{where}: non-finite {c.qd.tolist()}")
                prev = None
                continue
            if (np.abs(c.qd) > self.qd_max * tol).any():
                out.append(f"{where}: {c.qd.tolist()} beyond the velocity limits")
            if c.valid_until_ns - c.stamp_ns > self.valid_for_ns:
                out.append(f"{where}: valid for {(c.valid_until_ns - c.stamp_ns) / MS:.1f} ms")
            chained = prev is not None and c.seq == next_seq
            next_seq = c.seq + 1
            if c.valid_until_ns < c.stamp_ns and c.qd.any():  # void: the chain goes on past it
                continue
            if chained and prev is not None and c.qd.any():
                # What the robot runs when this command arrives: the previous one, or nothing
                # once that one expired (the robot halts by itself at valid_until_ns).
                halted = c.stamp_ns > prev.valid_until_ns
                ref = 0.0 * prev.qd if halted else prev.qd
                if (np.abs(c.qd - ref) > self.dqd_max * tol + 1e-12).any():
                    out.append(
                        f"{where}: change {np.abs(c.qd - ref).max():.4f} rad/s in one cycle "
                        "beyond the acceleration limit, from "
                        + (f"rest (seq {prev.seq} expired "
                           f"{(c.stamp_ns - prev.valid_until_ns) / MS:.1f} ms before)"
                           if halted else f"seq {prev.seq}"))
            prev = c
        return out

    def void(self, t0_ns: int = 0) -> list[Command]:
        """Nonzero commands that were already expired when sent (see :meth:`violations`)."""
        return [c for c in self.since(t0_ns) if c.qd.any() and c.valid_until_ns < c.stamp_ns]

    def close(self) -> None:
        self._poll.close()


class StatusLog:
    """Every ``out/status`` body, newest last."""

    def __init__(self, session: Any, cfg: LapctlConfig) -> None:
        self.items: list[tuple[int, dict[str, Any]]] = []
        self._poll = _Poller(session, keys(root_for(cfg.robot.name)).status, self._add, 1024)

    def _add(self, recv_ns: int, payload: bytes) -> None:
        with contextlib.suppress(Exception):
            self.items.append((recv_ns, decode_status(payload).body))

    def latest(self) -> dict[str, Any] | None:
        return self.items[-1][1] if self.items else None

    def since(self, t0_ns: int) -> list[dict[str, Any]]:
        return [b for t, b in list(self.items) if t >= t0_ns]

    def close(self) -> None:
        self._poll.close()


Action = Callable[["RobotNode", int], None]


class RobotNode:
    """Robot driver + vision node: joint state every tick, keypoints every third tick.

    ``js_paused`` / ``kp_paused`` stop a stream; ``rate_factor`` multiplies the rate (a flood);
    :meth:`do` queues an action run in this thread before the next tick's messages.
    """

    shared_keys = ("joint_state",)

    def __init__(self, session: Any, cfg: LapctlConfig) -> None:
        self.cfg = cfg
        k = keys(root_for(cfg.robot.name))
        self.keys = k
        dp = zenoh.CongestionControl.DROP
        self.pub_js = session.declare_publisher(k.joint_state, congestion_control=dp)
        self.pub_kp = session.declare_publisher(k.keypoints, congestion_control=dp)
        self.q = np.asarray(cfg.robot.q_home_rad, dtype=float)
        self.qd = np.zeros(cfg.robot.n_joints)
        c = cfg.fov_center_px
        self.tool_px = (float(c[0]) + TOOL_OFFSET_PX, float(c[1]))
        self.period_s = 1.0 / cfg.loop.rate_hz
        self.js_seq = 0
        self.kp_seq = 0
        self.js_paused = False
        self.kp_paused = False
        self.rate_factor = 1
        self.sent = {"joint_state": 0, "keypoints": 0}
        self.last_js_stamp_ns = 0
        self.last_kp_stamp_ns = 0
        self._actions: list[Action] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True, name="robot node")
        self._t.start()

    # -- message builders (also used by actions)
    def joint_state(self, stamp_ns: int, seq: int | None = None) -> bytes:
        if seq is None:
            seq = self.js_seq
            self.js_seq += 1
        return encode_joint_state(self.q, self.qd, seq=seq, stamp_ns=stamp_ns)

    def keypoints(self, stamp_ns: int, seq: int | None = None) -> bytes:
        if seq is None:
            seq = self.kp_seq
            self.kp_seq += 1
        fr = KeypointFrame(stamp_ns - 5 * MS,
                           (Keypoint("tool1", self.tool_px[0], self.tool_px[1], 0.08, 1.0),))
        return encode_keypoints(fr, seq=seq, stamp_ns=stamp_ns)

    def do(self, action: Action) -> threading.Event:
        """Run ``action(node, now_ns)`` in the node's thread; the event is set when done."""
        done = threading.Event()

        def wrapped(node: RobotNode, now_ns: int) -> None:
            try:
                action(node, now_ns)
            finally:
                done.set()

        with self._lock:
            self._actions.append(wrapped)
        return done

    def _run(self) -> None:
        tick = 0
        deadline = time.monotonic()
        while not self._stop.is_set():
            f = max(1, self.rate_factor)
            with self._lock:
                actions, self._actions = self._actions, []
            for a in actions:
                a(self, time.time_ns())
            now = time.time_ns()
            if not self.js_paused:
                self.pub_js.put(self.joint_state(now))
                self.sent["joint_state"] += 1
                self.last_js_stamp_ns = now
            if tick % KEYPOINT_EVERY == 0 and not self.kp_paused:
                self.pub_kp.put(self.keypoints(now))
                self.sent["keypoints"] += 1
                self.last_kp_stamp_ns = now
            tick += 1
            deadline += self.period_s / f
            rest = deadline - time.monotonic()
            if rest > 0:
                time.sleep(rest)
            elif rest < -0.1:  # far behind (a loaded machine): no burst catch-up
                deadline = time.monotonic()

    def close(self) -> None:
        self._stop.set()
        self._t.join(2.0)
        for p in (self.pub_js, self.pub_kp):
            with contextlib.suppress(Exception):
                p.undeclare()


class Bench:
    """The lab router, the daemon process, the robot node and the watchers (see the module)."""

    def __init__(self, tmp: Path, extra_toml: str = "", launcher: list[str] | None = None,
                 args: tuple[str, ...] = ("--enable", "--quiet"),
                 robot_factory: Callable[[Any, LapctlConfig], Any] | None = None) -> None:
        self.tmp = tmp
        self.lab_port = free_port()
        self.port = free_port()
        self.cfg_path = write_config(tmp, "daemon", self.port, self.lab_port, extra_toml)
        self.cfg = load_config(self.cfg_path)
        self.keys = keys(root_for(self.cfg.robot.name))
        self.session = router(self.cfg, self.lab_port)
        self.cmds = CommandLog(self.session, self.cfg)
        self.status = StatusLog(self.session, self.cfg)
        self.robot: Any = (robot_factory or RobotNode)(self.session, self.cfg)
        self._pubs: dict[str, Any] = {}
        self.log_path = tmp / "daemon.log"
        self._log = open(self.log_path, "wb")  # noqa: SIM115 - closed in close()
        cmd = (launcher or [*LAPCTL, "run"]) + ["--config", str(self.cfg_path), *args]
        self.proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT,
                                     env=child_env(), cwd=str(REPO_ROOT))
        self.t_start_ns = time.time_ns()

    @property
    def attack_endpoint(self) -> str:
        """The daemon's own router, where the attack clients connect (tests/faults/attack.py)."""
        return endpoint(self.port)

    # -- raw publishing
    def publisher(self, key: str) -> Any:
        """A publisher on ``key`` (a full key expression), declared once; congestion control
        BLOCK, so that an injected message (a 2 MB one too) is never dropped on the way."""
        p = self._pubs.get(key)
        if p is None:
            p = self.session.declare_publisher(key,
                                               congestion_control=zenoh.CongestionControl.BLOCK)
            self._pubs[key] = p
        return p

    def put(self, key: str, payload: bytes) -> None:
        self.publisher(key).put(payload)

    # -- status
    def latest(self) -> dict[str, Any]:
        st = self.status.latest()
        assert st is not None, "no out/status received: " + self.log_tail()
        return st

    def state(self) -> str:
        st = self.status.latest()
        return "" if st is None else str(st["state"])

    def alive(self) -> bool:
        return self.proc.poll() is None

    def wait_status(self, pred: Callable[[dict[str, Any]], bool], timeout_s: float,
                    since_ns: int = 0) -> dict[str, Any] | None:
        """The first status received after ``since_ns`` that satisfies ``pred`` (None: timeout)."""
        found: list[dict[str, Any]] = []

        def check() -> bool:
            for b in self.status.since(since_ns):
                if pred(b):
                    found.append(b)
                    return True
            return False

        wait_until(check, timeout_s, 0.02)
        return found[0] if found else None

    # -- ctl
    def ctl(self, cmd: str, strategy: str | None = None, timeout_s: float = 3.0) -> Any:
        """One ``ctl`` request; the decoded reply (None when none came in time)."""
        payload = encode_ctl_request(cmd, strategy, seq=next_seq(), stamp_ns=time.time_ns())
        return self.ctl_raw(payload, timeout_s)

    def ctl_raw(self, payload: bytes, timeout_s: float = 3.0) -> Any:
        # Identified as the lab router (a live link of the daemon), as an operator console is.
        att = caller_attachment(self.session, "fault-bench")
        for reply in self.session.get(self.keys.ctl, payload=payload, timeout=timeout_s,
                                      attachment=att):
            if reply.ok is not None:
                return decode_ctl_reply(reply.ok.payload.to_bytes()).body
        return None

    def ensure_active(self, timeout_s: float = 20.0, require_motion: bool = True) -> None:
        """Bring the daemon to ``active`` (reset a latched state, enable), with motion unless
        ``require_motion`` is False (a scenario whose tool may rest inside the comfort disk)."""
        end = time.monotonic() + timeout_s
        self.robot.js_paused = self.robot.kp_paused = False
        self.robot.rate_factor = 1
        while time.monotonic() < end:
            if not self.alive():
                raise AssertionError(f"the daemon exited ({self.proc.returncode}): "
                                     + self.log_tail())
            st = self.status.latest()
            if st is not None and st["state"] in ("fault", "estop"):
                self.ctl("reset")
            if st is not None and st["state"] == "idle":
                self.ctl("enable")
            t0 = time.time_ns()

            def moving(t0: int = t0) -> bool:
                return self.cmds.moving_since(t0)

            if self.state() == "active" and (not require_motion or wait_until(moving, 1.0)):
                return
            time.sleep(0.05)
        raise AssertionError(f"daemon not active (and moving) (state {self.state()!r}): "
                             + self.log_tail())

    def log_tail(self, chars: int = 3000) -> str:
        if not self._log.closed:
            self._log.flush()
        try:
            return self.log_path.read_text(errors="replace")[-chars:]
        except OSError:
            return ""

    def pause(self) -> None:
        """SIGSTOP the daemon process (a frozen process: loop, watchdog thread, all)."""
        self.proc.send_signal(signal.SIGSTOP)

    def resume(self) -> None:
        self.proc.send_signal(signal.SIGCONT)

    def stop(self, timeout_s: float = 20.0) -> int:
        """SIGTERM and wait; the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
            return -9

    def close(self) -> None:
        self.stop()
        self.robot.close()
        self.cmds.close()
        self.status.close()
        for p in self._pubs.values():
            with contextlib.suppress(Exception):
                p.undeclare()
        self.session.close()
        self._log.close()


# --------------------------------------------------------------------------- one fault, checked


def _reason_count(st: dict[str, Any], reasons: tuple[str, ...]) -> int:
    by = (st.get("faults") or {}).get("by_reason") or {}
    return sum(int(by.get(r, 0)) for r in reasons)


def _zero_run(cmds: list[Command]) -> int:
    """The longest run of zero commands, in ``seq`` numbers: a gap between two zero commands
    (a message lost in transit, when a frozen process floods its link on waking) counts into
    the run, a nonzero command ends it unless it is void (see :meth:`CommandLog.violations`)."""
    best = run = 0
    prev: Command | None = None
    for c in cmds:
        if c.qd.any() and c.valid_until_ns < c.stamp_ns:
            continue  # void (expired when sent): the robot drops it
        if c.qd.any():
            run = 0
        elif prev is not None and not prev.qd.any() and c.seq > prev.seq:
            run += c.seq - prev.seq
        else:
            run = 1
        best = max(best, run)
        prev = c
    return best


class NotSolvingError(Exception):
    """A row that needs QP solves found the controller inactive (the tool in the comfort disk)."""


@dataclass
class Outcome:
    """What one exercised fault showed (for the soak's report)."""

    name: str
    counter_increase: int
    reasons_seen: int
    recovered: bool
    recovery_s: float
    violations: list[str]


def exercise(b: Bench, f: Any, recover_timeout_s: float = 4.0,
             require_motion: bool = True, solving_wait_s: float = 3.0,
             counter_wait_s: float = 3.0) -> Outcome:
    """Inject fault ``f`` (a :class:`tests.faults.catalog.Fault`) into a daemon that is active and
    moving, and check what docs/method.md section 7 asks; AssertionError on the first failed check.

    1. the entry's counter grows by the injection's ``expect_min``;
    2. ``drop``: no fault or e-stop; ``hold`` / ``fault``: one of the reasons is counted, zero
       velocity while the cause lasts; ``fault`` stays latched after the cause ends;
    3. every command since the injection is finite, within the velocity and acceleration
       limits and promises no more than ``command_valid_for_s``;
    4. the daemon process is alive and recovers (by itself, or after ``reset`` + ``enable``)
       to ``active`` with motion (``require_motion`` False: ``active`` is enough).

    A row with ``needs_solving`` first waits up to ``solving_wait_s`` for the controller to
    solve (``controller_status`` ok) and raises :class:`NotSolvingError` if it does not.
    ``counter_wait_s``: how long the counter, the reasons and a fault may take to show (an
    injected solver failure only takes effect when the controller next solves).
    """
    from tests.faults.catalog import read_counter

    b.ensure_active(require_motion=require_motion)
    if f.needs_solving and b.wait_status(lambda s: s.get("controller_status") == "ok",
                                         solving_wait_s, since_ns=time.time_ns()) is None:
        raise NotSolvingError(f"{f.name}: the controller did not solve for {solving_wait_s} s")
    before = b.latest()
    c0 = read_counter(before, f.counter)
    r0 = _reason_count(before, f.reasons)
    faults0 = read_counter(before, "counters.faults")
    t_start = time.time_ns()
    inj = f.inject(b)
    assert b.alive(), f"{f.name}: the daemon died: " + b.log_tail()

    def grown(s: dict[str, Any]) -> bool:
        return read_counter(s, f.counter) - c0 >= inj.expect_min

    st = b.wait_status(grown, counter_wait_s, since_ns=t_start)
    now_counter = read_counter(b.latest(), f.counter) - c0
    assert st is not None, (f"{f.name}: {f.counter} grew by {now_counter}, expected at least "
                            f"{inj.expect_min}: " + b.log_tail())
    statuses = b.status.since(t_start)
    if f.outcome != "fault":
        bad = [s for s in statuses if s["state"] in ("fault", "estop")]
        assert not bad, (f"{f.name}: {bad[0]['state']} ({bad[0]['reason']}), expected "
                         f"{f.outcome}")
    if f.outcome != "drop":
        seen = b.wait_status(lambda s: _reason_count(s, f.reasons) > r0, counter_wait_s,
                             since_ns=t_start)
        assert seen is not None, f"{f.name}: none of {f.reasons} counted: {b.latest()['faults']}"
    if f.outcome == "fault":
        st = b.wait_status(lambda s: s["state"] == "fault" and s["reason"] in f.reasons,
                           counter_wait_s, since_ns=t_start)
        assert st is not None, f"{f.name}: no fault ({f.reasons}); state {b.state()}"
        time.sleep(0.3)
        assert b.state() == "fault", f"{f.name}: the fault did not latch ({b.state()})"

    # Zero velocity while the cause lasted.
    valid_for = b.cmds.valid_for_ns
    t_end = time.time_ns()
    # The statuses that showed the cause may arrive before the commands of the same ticks (a
    # loaded machine, a process waking from SIGSTOP: seen beside two CPU hogs, no command of
    # the hold received yet when its status was): judge the commands once the stream has
    # caught up past now (or after counter_wait_s, with what arrived).
    wait_until(lambda: any(c.stamp_ns > t_end for c in b.cmds.since(t_end)), counter_wait_s,
               0.02)
    if f.zero_within_ms is not None:
        limit = inj.t_cause_ns + int(f.zero_within_ms * MS)
        until = t_end if f.outcome == "fault" else inj.t_clear_ns
        moving = [c for c in b.cmds.since(inj.t_cause_ns) if c.qd.any()
                  and limit < c.valid_until_ns - valid_for <= until]
        assert not moving, (f"{f.name}: nonzero command of a cycle "
                            f"{(moving[0].valid_until_ns - valid_for - inj.t_cause_ns) / MS:.1f}"
                            " ms after the last message")
    elif f.outcome != "drop":
        cmds = b.cmds.since(inj.t_cause_ns)
        run = _zero_run(cmds)
        trace = [(c.seq, round((c.stamp_ns - inj.t_cause_ns) / MS, 1),
                  round((c.recv_ns - inj.t_cause_ns) / MS, 1),
                  round((c.valid_until_ns - c.stamp_ns) / MS, 1), bool(c.qd.any()))
                 for c in cmds[:12]]
        assert run >= b.cfg.watchdog.stop_cycles, (
            f"{f.name}: longest zero run {run}; first commands since the cause (seq, stamp ms, "
            f"received ms, valid for ms, nonzero): {trace}")
    if f.outcome == "fault":
        assert not any(c.qd.any() for c in b.cmds.since(t_end - 200 * MS)), \
            f"{f.name}: motion while in fault"

    # Recovery, once the cause is gone (an injection switch not used up is cleared).
    if f.hooks:
        from tests.faults.catalog import clear_hooks

        clear_hooks(b)
    t_rec = time.time_ns()
    if f.outcome == "fault":
        r = b.ctl("enable")
        assert r is not None and not r.ok and "reset first" in r.error, r
        r = b.ctl("reset")
        assert r is not None and r.ok and r.state == "idle", r
        r = b.ctl("enable")
        assert r is not None and r.ok, r
    else:
        assert read_counter(b.latest(), "counters.faults") == faults0, f"{f.name}: faulted"

    def back() -> bool:
        return b.state() == "active" and (not require_motion or b.cmds.moving_since(t_rec))

    recovered = wait_until(back, recover_timeout_s, 0.02)
    rec_s = (time.time_ns() - t_rec) * 1e-9
    assert b.alive(), f"{f.name}: the daemon died: " + b.log_tail()
    assert recovered, f"{f.name}: no recovery (state {b.state()}): " + b.log_tail()
    v = b.cmds.violations(t_start)
    assert not v, f"{f.name}: unsafe commands: {v[:5]}"
    return Outcome(f.name, now_counter, _reason_count(b.latest(), f.reasons) - r0, recovered,
                   rec_s, v)
