"""The daemon: one Zenoh session, the fixed-rate loop, the supervisor, the filter, the adapter.

Each tick (docs/method.md section 7): poll the input subscribers and the ``ctl`` queryable, step the
controller, let the supervisor apply the watchdog rules, pass the command through the safety
filter, write it to the adapter, publish it (``out/joint_velocity``), and every
``1 / status_rate_hz`` publish ``out/status``. An exception ends the cycle, never the loop: the
adapter gets a zero command through code that cannot raise, the error is counted and logged at
most once a second.

Inputs arrive on ``RingChannel`` handlers polled at the start of the tick (callbacks would run
on Zenoh's threads and contend for the GIL with the loop). ``in/keypoints`` uses a ring of
:data:`KEYPOINT_RING` frames rather than one: the camera runs at 25-60 Hz beside a 100 Hz loop,
so two frames can land within one tick and a ring of one would silently lose the older; every
frame is a Kalman measurement and bounds a GP residual interval. A FIFO channel is no option: a
full FIFO blocks Zenoh's receive thread (and so every other key); a ring drops the oldest, and
a flood still costs at most :data:`KEYPOINT_RING` decodes per tick.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any, Protocol

import numpy as np
import zenoh

from lapctl.config.models import LapctlConfig
from lapctl.controller.types import CycleOutput
from lapctl.daemon.clock import FixedRateClock, Tick
from lapctl.daemon.mailbox import Mailbox
from lapctl.daemon.ratelog import RateLimitedLog
from lapctl.daemon.sdnotify import Notifier
from lapctl.daemon.stall import StallWatchdog
from lapctl.daemon.timings import Ring, StageTimes
from lapctl.exceptions import ConfigError, LapctlError
from lapctl.safety import (
    FAULT_REASONS,
    CycleCheck,
    SafetyFilter,
    Supervisor,
    SupervisorState,
    Transition,
)
from lapctl.security.audit import AuditLog, Caller, caller_from_query
from lapctl.wire.decode import decode_ctl_request as _decode_ctl
from lapctl.wire.decode import (
    parse_deadman,
    parse_instruments,
    parse_joint_state,
    parse_keypoints,
    parse_target,
)
from lapctl.wire.encode import (
    Sequencer,
    encode_ctl_reply,
    encode_joint_velocity,
    encode_status,
    encode_telemetry,
)
from lapctl.wire.keys import keys, root_for
from lapctl.wire.limits import WireLimits
from lapctl.wire.messages import CtlReply, Deadman, InstrumentTips, JointState

_log = logging.getLogger("lapctl.daemon")

KEYPOINT_RING = 8
CTL_PER_TICK = 4
_S = SupervisorState
_FAULT_NAMES = frozenset(r.value for r in FAULT_REASONS)


class RecorderHook(Protocol):
    """What the daemon needs of a flight recorder (``lapctl.recorder.Recorder``)."""

    def record(self, channel: str, stamp_ns: int, msg: Mapping[str, Any]) -> None: ...

    def close(self) -> Any: ...


class ControllerLike(Protocol):
    """The part of :class:`lapctl.controller.Controller` the daemon uses."""

    strategy: str

    def set_strategy(self, name: str) -> None: ...

    def reset(self) -> None: ...

    def on_keypoints(self, frame: Any, now_ns: int) -> None: ...

    def on_target(self, target: Any) -> None: ...

    def on_instruments(
        self, tips: dict[str, tuple[float, float, float]], stamp_ns: int | None = None
    ) -> None: ...

    def step(self, q: np.ndarray, now_ns: int, qd_meas: np.ndarray | None = None) -> CycleOutput: ...

    def note_applied(self, qd: np.ndarray, now_ns: int) -> None: ...


class _Input:
    """One subscribed input key: its mailbox, subscriber, drain cap and consumer."""

    __slots__ = ("channel", "consume", "drain", "mailbox", "sub")

    def __init__(self, channel: str, mailbox: Mailbox[Any], drain: int,
                 consume: Callable[[Any, int], None] | None) -> None:
        self.channel = channel
        self.mailbox = mailbox
        self.drain = drain
        self.consume = consume
        self.sub: Any = None


class Daemon:
    """The controller node. Build it with a Zenoh ``session`` (router, from ``[zenoh]``), an
    unconfigured ``adapter`` and a ``controller``; :meth:`run` configures and activates the
    adapter, loops, and on exit stops and deactivates everything (the session stays open: the
    caller closes it).

    ``enable_on_start``: request ``enable`` as soon as joint state and keypoints are fresh
    (or after ``enable_wait_s`` at the latest), as ``lapctl run --enable`` does.
    ``on_status``: called with each status dict published (the CLI's live line).
    """

    def __init__(
        self,
        cfg: LapctlConfig,
        *,
        session: zenoh.Session,
        adapter: Any,
        controller: ControllerLike,
        recorder: RecorderHook | None = None,
        notifier: Notifier | None = None,
        enable_on_start: bool = False,
        enable_wait_s: float = 5.0,
        on_status: Callable[[dict[str, Any]], None] | None = None,
        clock: FixedRateClock | None = None,
        view: Any = None,
    ) -> None:
        self.cfg = cfg
        self.session = session
        self.adapter = adapter
        self.controller = controller
        self.notifier = notifier or Notifier(None)
        self.on_status = on_status
        self.keys = keys(root_for(cfg.robot.name))
        self.limits = WireLimits.from_config(cfg)
        self.n = cfg.robot.n_joints
        wd = cfg.watchdog
        self.period_s = 1.0 / cfg.loop.rate_hz
        self.clock = clock or FixedRateClock(self.period_s)
        tr = cfg.robot.trocar
        self.supervisor = Supervisor(
            wd, on_transition=self._on_transition,
            rcm_limits_m=None if tr is None else (tr.hold_error_m, tr.fault_error_m),
        )
        self.filter = SafetyFilter.for_config(
            cfg, self.period_s, lookahead_s=wd.command_valid_for_s
        )
        self.stall = StallWatchdog(wd.stall_timeout_s, self._on_stall)
        self.times = StageTimes()
        self.period_error_us = Ring()
        self._ratelog = RateLimitedLog(_log, 1.0)
        self._valid_for_ns = int(wd.command_valid_for_s * 1e9)
        self._status_every = max(1, round(cfg.loop.rate_hz / cfg.loop.status_rate_hz))
        self._stop = threading.Event()
        self._started = False
        self._enable_pending = enable_on_start
        self._enable_wait_ns = int(enable_wait_s * 1e9)
        self._start_ns = 0
        self._t_start_mono = 0

        tol = wd.future_stamp_tolerance_s
        L = self.limits
        self.mb_keypoints: Mailbox[Any] = Mailbox(
            "keypoints", parse_keypoints, L, wd.keypoint_timeout_s, tol)
        self.mb_joint_state: Mailbox[JointState] = Mailbox(
            "joint_state", parse_joint_state, L, wd.joint_state_timeout_s, tol)
        self.mb_instruments: Mailbox[InstrumentTips] = Mailbox(
            "instruments", parse_instruments, L, wd.keypoint_timeout_s, tol)
        self.mb_target: Mailbox[Any] = Mailbox("target", parse_target, L, None, tol)
        self.mb_deadman: Mailbox[Deadman] = Mailbox(
            "deadman", parse_deadman, L, wd.deadman_timeout_s, tol)
        ctl = controller
        self._inputs = [
            _Input("in/keypoints", self.mb_keypoints, KEYPOINT_RING,
                   lambda env, now: ctl.on_keypoints(env.body, now)),
            _Input("in/joint_state", self.mb_joint_state, 1, None),
            _Input("in/instruments", self.mb_instruments, 1,
                   lambda env, now: ctl.on_instruments(env.body.tips, env.stamp_ns)),
            _Input("in/target", self.mb_target, 1, lambda env, now: ctl.on_target(env.body)),
            _Input("in/deadman", self.mb_deadman, 1, None),
        ]
        self._check = CycleCheck()

        # Publishers and entities (declared in start()).
        self._pub_cmd: Any = None
        self._pub_status: Any = None
        self._pub_tele: Any = None
        self._ctl_q: Any = None
        self._token: Any = None
        self._alive_sub: Any = None
        self._seq_cmd = Sequencer()
        self._seq_status = Sequencer()
        self._seq_tele = Sequencer()
        self._seq_ctl = Sequencer()
        self.alive: set[str] = set()

        # Per-run figures.
        self.counters: dict[str, int] = {
            "cycles": 0, "commands": 0, "cycle_errors": 0, "publish_errors": 0,
            "ctl_requests": 0, "ctl_refused": 0, "recorder_errors": 0, "status_published": 0,
        }
        self.last_error = ""
        self.last_output: CycleOutput | None = None
        self._stepped = False
        self._fov_seen = 0
        self._fov_inside = 0
        self._fov_margin_px: float | None = None
        self._fov_s_px: tuple[float, float] | None = None
        self._c_px = np.asarray(cfg.fov_center_px, dtype=float)
        self._r_px = cfg.fov.radius_px
        self._zero = np.zeros(self.n)
        self._last_cmd = np.zeros(self.n)
        self._last_write_ns = 0
        self.last_status: dict[str, Any] | None = None

        # Every ctl request is audited: logged always, and appended to a JSON-lines file
        # beside the recordings when the recorder is on.
        audit_path = (cfg.recorder.directory / "ctl-audit.jsonl") if cfg.recorder.enabled else None
        self.audit = AuditLog(audit_path)

        self.recorder: RecorderHook | None = recorder
        self._rec_mod: Any = None
        if recorder is None and cfg.recorder.enabled:
            from lapctl.recorder import Recorder, recording_metadata

            self.recorder = Recorder(cfg.recorder, metadata=recording_metadata(cfg))
        if self.recorder is not None:
            import lapctl.recorder as rec_mod

            self._rec_mod = rec_mod

        # The live view (lapctl/view): a snapshot at its rate, published on its own thread.
        self.view: Any = view
        if view is None and (cfg.view.enabled or (cfg.view.record and cfg.recorder.enabled)):
            from lapctl.view import ViewServer

            self.view = ViewServer(cfg, recorder=self.recorder)

    # ------------------------------------------------------------------ lifecycle

    def request_stop(self) -> None:
        """Ask the loop to end after the current tick (signal handlers call this)."""
        self._stop.set()

    @property
    def stopping(self) -> bool:
        """True once :meth:`request_stop` was called."""
        return self._stop.is_set()

    def start(self) -> None:
        """Declare the Zenoh entities, configure and activate the adapter, notify READY=1."""
        s = self.session
        ring = zenoh.handlers.RingChannel
        key_of = {
            "in/keypoints": self.keys.keypoints, "in/joint_state": self.keys.joint_state,
            "in/instruments": self.keys.instruments, "in/target": self.keys.target,
            "in/deadman": self.keys.deadman,
        }
        for inp in self._inputs:
            inp.sub = s.declare_subscriber(key_of[inp.channel], ring(inp.drain))
        self._ctl_q = s.declare_queryable(self.keys.ctl, ring(CTL_PER_TICK * 2))
        if not getattr(self.adapter, "publishes_commands", False):
            self._pub_cmd = s.declare_publisher(
                self.keys.joint_velocity,
                priority=zenoh.Priority.REAL_TIME,
                congestion_control=zenoh.CongestionControl.DROP,
                express=False,
            )
        self._pub_status = s.declare_publisher(
            self.keys.status, congestion_control=zenoh.CongestionControl.DROP)
        if self.cfg.loop.telemetry:
            self._pub_tele = s.declare_publisher(
                self.keys.telemetry, congestion_control=zenoh.CongestionControl.DROP)
        self._token = s.liveliness().declare_token(self.keys.alive("controller"))
        self._alive_sub = s.liveliness().declare_subscriber(
            self.keys.alive_all, ring(64), history=True)
        if self.view is not None:
            self.view.start()
        self.adapter.configure()
        self.adapter.activate()
        self._started = True
        self._start_ns = time.time_ns()
        self._t_start_mono = time.monotonic_ns()
        self.stall.start()
        self.notifier.ready()
        _log.info("lapctl daemon up: %s, adapter %s, %.0f Hz", self.keys.root,
                  getattr(self.adapter, "name", "?"), self.cfg.loop.rate_hz)

    def run(self, duration_s: float | None = None) -> dict[str, Any]:
        """:meth:`start`, loop until :meth:`request_stop` (or ``duration_s``), shut down;
        returns :meth:`summary`."""
        try:
            self.start()
            self.loop(duration_s)
        finally:
            self.shutdown()  # also after a failed start: undeclares what was declared
        return self.summary()

    def loop(self, duration_s: float | None = None) -> None:
        """The fixed-rate loop (after :meth:`start`)."""
        clock = self.clock
        clock.start()
        end_ns = None if duration_s is None else time.monotonic_ns() + int(duration_s * 1e9)
        while not self._stop.is_set():
            tick = clock.wait()
            if end_ns is not None and tick.start_ns >= end_ns:
                break
            self.cycle(tick)

    def shutdown(self) -> None:
        """Zero velocity first, adapter deactivated and closed, entities undeclared."""
        self.stall.disarm()
        self.notifier.stopping()
        now = time.time_ns()
        self._write_zero(now)
        if self.adapter.active:
            try:
                self.adapter.deactivate()
            except Exception as e:
                _log.error("adapter deactivate failed: %s", e)
        try:
            self.publish_status(now, final=True)
        except Exception as e:
            _log.error("final status not published: %s", e)
        for ent in [inp.sub for inp in self._inputs] + [
            self._ctl_q, self._pub_cmd, self._pub_status, self._pub_tele, self._token,
            self._alive_sub,
        ]:
            if ent is not None:
                try:
                    ent.undeclare()
                except Exception as e:
                    _log.debug("undeclare failed: %s", e)
        try:
            self.adapter.close()
        except Exception as e:
            _log.error("adapter close failed: %s", e)
        self.stall.stop()
        if self.view is not None:
            self.view.stop()  # never raises; before the recorder closes: its last messages
        if self.recorder is not None:
            try:
                self.recorder.close()
            except Exception as e:
                _log.error("recorder close failed: %s", e)
        self.notifier.close()
        self._started = False

    # ------------------------------------------------------------------ the cycle

    def cycle(self, tick: Tick, now_ns: int | None = None) -> None:
        """One tick at ``now_ns`` (time.time_ns() by default; replays and tests pass theirs).

        Never raises.
        """
        t0 = time.perf_counter_ns()
        self.stall.kick()
        if now_ns is None:
            now_ns = time.time_ns()
        healthy = True
        self._stepped = False
        try:
            self._cycle(tick, now_ns, t0)
        except Exception as e:
            healthy = False
            self._cycle_failed(now_ns, e)
        dt = time.perf_counter_ns() - t0
        self.times.add_ns("cycle", dt)
        if tick.index > 0:
            self.period_error_us.add(tick.period_error_ns * 1e-3)
        self.counters["cycles"] += 1
        if healthy and not tick.late:
            self.notifier.watchdog()
        if self.recorder is not None and self._stepped:
            self._record_cycle(tick, now_ns, dt)
        if self.view is not None and self._stepped:
            self._offer_view(tick, now_ns, dt)

    def _offer_view(self, tick: Tick, now_ns: int, dt_ns: int) -> None:
        out = self.last_output
        feed = self.view.feed
        if out is None or not feed.due(now_ns):
            return
        try:
            feed.put(now_ns, tick.index, out, self.mb_keypoints.latest, self._last_cmd,
                     self.supervisor.state.value, self.controller.strategy, dt_ns * 1e-3,
                     tick.period_error_ns * 1e-3)
        except Exception as e:
            self._ratelog.log(logging.ERROR, "view", f"view snapshot failed: {e!r}")

    def _cycle(self, tick: Tick, now_ns: int, t0: int) -> None:
        sv = self.supervisor
        times = self.times
        pc = time.perf_counter_ns
        if self.stall.take_pending():
            sv.note_stall()

        # 1. inputs and requests
        self._poll_inputs(now_ns)
        self._poll_ctl(now_ns)
        if self._enable_pending:
            self._try_enable(now_ns)
        t1 = pc()
        times.add_ns("inputs", t1 - t0)

        # 2. controller
        js = self.mb_joint_state.latest
        q = None if js is None else js.q_rad
        out = None
        if q is not None:
            assert js is not None
            out = self.controller.step(q, now_ns, js.qd_rad_s)
            self.last_output = out
            self._stepped = True
            for k, v in out.stage_us.items():
                times.add_us(k, v)
            self._track_fov(out)
        t2 = pc()
        times.add_ns("controller", t2 - t1)

        # 3. supervisor
        c = self._check
        c.now_ns = now_ns
        c.joint_state_age_s = self.mb_joint_state.age_s(now_ns)
        c.keypoints_age_s = self.mb_keypoints.age_s(now_ns)
        dm = self.mb_deadman.latest
        c.deadman_held = dm is not None and dm.held
        c.deadman_age_s = self.mb_deadman.age_s(now_ns)
        c.late = tick.late
        c.controller = None if out is None else out.status
        c.rcm_error_m = math.nan if out is None else out.rcm_error_m
        ok, why = self.adapter.health()
        c.adapter_ok = ok or not self.adapter.active
        c.adapter_detail = why
        allow = sv.evaluate(c)
        t3 = pc()
        times.add_ns("supervisor", t3 - t2)

        # 4. safety filter. After a gap longer than a command's validity the robot side has
        # halted by itself: the rate limit must ramp from rest, not from the old command.
        if now_ns - self._last_write_ns > self._valid_for_ns:
            self.filter.reset()
        cmd = self.filter.apply(out.qd, q) if allow and out is not None else self.filter.stop()
        self.controller.note_applied(cmd, now_ns)
        self._last_cmd = cmd
        t4 = pc()
        times.add_ns("filter", t4 - t3)

        # 5. adapter
        valid_until = now_ns + self._valid_for_ns
        if self.adapter.active:
            self.adapter.write(cmd, valid_until)
        self._last_write_ns = now_ns
        t5 = pc()
        times.add_ns("adapter", t5 - t4)

        # 6. publish
        self.counters["commands"] += 1
        if self._pub_cmd is not None:
            self._pub_cmd.put(
                encode_joint_velocity(cmd, valid_until, seq=self._seq_cmd(), stamp_ns=now_ns))
        if self.recorder is not None:
            self._record("out/joint_velocity", now_ns,
                         self._rec_mod.command_message(tick.index, cmd, valid_until))
        if self._pub_tele is not None and out is not None:
            self._publish_telemetry(out, cmd, now_ns)
        if tick.index % self._status_every == 0:
            self.publish_status(now_ns)
        times.add_ns("publish", pc() - t5)
        sv.note_cycle_done()

    def _cycle_failed(self, now_ns: int, e: Exception) -> None:
        """Zero command, count, rate-limited log; nothing here may raise."""
        try:
            self.counters["cycle_errors"] += 1
            self.last_error = f"{type(e).__name__}: {e}"
        except Exception:
            pass
        self._write_zero(now_ns)
        with contextlib.suppress(Exception):
            self.controller.note_applied(self._zero, now_ns)
        with contextlib.suppress(Exception):
            self.supervisor.note_cycle_error(now_ns, self.last_error)
        self._ratelog.log(logging.ERROR, "cycle", f"cycle error (zero velocity sent): {e!r}")

    def _write_zero(self, now_ns: int) -> None:
        """Send zero velocity to the adapter and on ``out/joint_velocity``; never raises."""
        zero = self._zero
        valid_until = now_ns + self._valid_for_ns
        with contextlib.suppress(Exception):
            self.filter.stop()
        try:
            if self.adapter.active:
                self.adapter.write(zero, valid_until)
        except Exception:
            self.adapter.stop()  # never raises
        try:
            if self._pub_cmd is not None:
                self._pub_cmd.put(encode_joint_velocity(
                    zero, valid_until, seq=self._seq_cmd(), stamp_ns=now_ns))
        except Exception:
            with contextlib.suppress(Exception):
                self.counters["publish_errors"] += 1
        if self.recorder is not None:
            with contextlib.suppress(Exception):
                self._record("out/joint_velocity", now_ns, {
                    "qd": [0.0] * self.n, "valid_until_ns": valid_until,
                    "zero": True})

    # ------------------------------------------------------------------ inputs

    def _poll_inputs(self, now_ns: int) -> None:
        rec = self.recorder
        for inp in self._inputs:
            sub, mb, consume = inp.sub, inp.mailbox, inp.consume
            for _ in range(inp.drain):
                sample = sub.try_recv()
                if sample is None:
                    break
                env = mb.offer(sample.payload.to_bytes(), now_ns)
                if rec is not None and mb.last_raw is not None:
                    self._record(inp.channel, now_ns, mb.last_raw)
                if env is None:
                    self._ratelog.log(logging.WARNING, inp.channel,
                                      f"{inp.channel}: message dropped: {mb.last_error}")
                elif consume is not None:
                    consume(env, now_ns)

    def _try_enable(self, now_ns: int) -> None:
        wd = self.cfg.watchdog
        fresh = (self.mb_joint_state.age_s(now_ns) <= wd.joint_state_timeout_s
                 and self.mb_keypoints.age_s(now_ns) <= wd.keypoint_timeout_s)
        waited = time.monotonic_ns() - self._t_start_mono > self._enable_wait_ns
        if fresh or waited:
            self._enable_pending = False
            reply = self._handle_request("enable", None, now_ns)
            if not reply.ok:
                _log.warning("enable at start refused: %s", reply.error)

    # ------------------------------------------------------------------ ctl

    def _poll_ctl(self, now_ns: int) -> None:
        qq = self._ctl_q
        for _ in range(CTL_PER_TICK):
            query = qq.try_recv()
            if query is None:
                return
            try:
                payload = query.payload
                caller = None
                with contextlib.suppress(Exception):
                    caller = caller_from_query(query, self.session)
                reply = self.handle_ctl(b"" if payload is None else payload.to_bytes(), now_ns,
                                        caller)
                query.reply(query.key_expr,
                            encode_ctl_reply(reply, seq=self._seq_ctl(), stamp_ns=time.time_ns()))
            except Exception as e:
                self._ratelog.log(logging.ERROR, "ctl", f"ctl reply failed: {e!r}")
            finally:
                with contextlib.suppress(Exception):
                    query.drop()

    def handle_ctl(self, payload: bytes, now_ns: int, caller: Caller | None = None) -> CtlReply:
        """The reply to one ``ctl`` request payload (decoded and validated here), audited with
        its ``caller`` (the certificate name and claimed node, where the transport gives them)."""
        self.counters["ctl_requests"] += 1
        try:
            req = _decode_ctl(payload).body
        except LapctlError as e:
            self.counters["ctl_refused"] += 1
            state = self.supervisor.state.value
            self.audit.record("<invalid>", False, state, f"bad request: {e}", caller,
                              stamp_ns=now_ns)
            return CtlReply(False, state, f"bad request: {e}", self.controller.strategy)
        reply = self._handle_request(req.cmd, req.strategy, now_ns)
        self.audit.record(req.cmd, reply.ok, reply.state, reply.error, caller,
                          strategy=req.strategy, stamp_ns=now_ns)
        if not reply.ok:
            self.counters["ctl_refused"] += 1
        if self.recorder is not None:
            self._record("ctl", now_ns, {"cmd": req.cmd, "strategy": req.strategy,
                                         "ok": reply.ok, "error": reply.error,
                                         "state": reply.state})
        return reply

    def _handle_request(self, cmd: str, strategy: str | None, now_ns: int) -> CtlReply:
        sv = self.supervisor
        ok, err = True, ""
        if cmd == "enable":
            if not self.adapter.active and not sv.latched:
                ok, err = False, f"adapter is {self.adapter.lifecycle.value}"
            else:
                ok, err = sv.enable(now_ns)
        elif cmd == "disable":
            ok, err = sv.disable(now_ns)
        elif cmd == "estop":
            ok, err = sv.estop(now_ns, "ctl request")
            self.filter.stop()
            self.adapter.estop()  # never raises
        elif cmd == "reset":
            was_latched = sv.latched
            ok, err = sv.reset(now_ns)
            if ok and was_latched:
                self.controller.reset()
                self.filter.reset()
                try:
                    # An adapter whose fault latched while active (e.g. a Toumai bridge fault)
                    # re-runs its activation (the enable handshake) on reset.
                    if self.adapter.active and not self.adapter.health()[0]:
                        self.adapter.deactivate()
                    if not self.adapter.active:
                        self.adapter.activate()
                except LapctlError as e:
                    ok, err = False, f"reset, but the adapter did not re-activate: {e}"
        elif cmd in ("set_strategy", "strategy"):
            if strategy is not None:
                try:
                    self.controller.set_strategy(strategy)
                except ConfigError as e:
                    ok, err = False, str(e)
                except Exception as e:
                    ok, err = False, f"{type(e).__name__}: {e}"
        else:  # the decoder only lets the known commands through
            ok, err = False, f"unknown command {cmd!r}"
        return CtlReply(ok, sv.state.value, err, self.controller.strategy)

    # ------------------------------------------------------------------ status

    def _on_transition(self, t: Transition) -> None:
        if self.view is not None:
            level = "error" if t.new in (_S.FAULT, _S.ESTOP) else (
                "warning" if t.new is _S.HOLD else "info")
            text = f"{t.old.value} -> {t.new.value} ({t.reason.value})"
            self.view.feed.event(t.stamp_ns, level, text + (f": {t.detail}" if t.detail else ""))
        if self.recorder is not None:
            msg = self._rec_mod.state_message(
                self.counters["cycles"], t.old.value, t.new.value, t.reason.value,
                self.controller.strategy)
            msg["detail"] = t.detail
            self._record("state", t.stamp_ns, msg)
        if self._started:
            self.publish_status(t.stamp_ns)

    def _on_stall(self) -> None:
        self.adapter.stop()  # never raises

    def _track_fov(self, out: CycleOutput) -> None:
        s = out.s_px
        if s is None:
            self._fov_margin_px = None
            self._fov_s_px = None
            return
        d = math.hypot(s[0] - self._c_px[0], s[1] - self._c_px[1])
        margin = self._r_px - d
        self._fov_margin_px = margin
        self._fov_s_px = s
        if self.supervisor.engaged:
            self._fov_seen += 1
            if margin >= 0.0:
                self._fov_inside += 1

    def _poll_alive(self) -> None:
        sub = self._alive_sub
        if sub is None:
            return
        while (s := sub.try_recv()) is not None:
            node = self.keys.node_of(str(s.key_expr))
            if node is None:
                continue
            if s.kind == zenoh.SampleKind.PUT:
                self.alive.add(node)
            else:
                self.alive.discard(node)

    def status(self, now_ns: int | None = None) -> dict[str, Any]:
        """The ``out/status`` body (without the envelope)."""
        now = time.time_ns() if now_ns is None else now_ns
        sv = self.supervisor
        self._poll_alive()
        out = self.last_output
        last_fault = sv.last_fault.as_dict() if sv.last_fault is not None else None
        per = self.period_error_us.percentiles((50.0, 99.0))
        counters: dict[str, Any] = dict(self.counters)
        counters.update({
            "overruns": self.clock.late_ticks, "skipped": self.clock.skipped,
            "faults": sv.counters["faults"], "holds": sv.counters["holds"],
            "estops": sv.counters["estops"], "transitions": sv.counters["transitions"],
            "solve_failed": sv.counters["solve_failed"], "stalls": sv.counters["stalls"],
            "filter": dict(self.filter.counters),
            "inputs": self._input_snapshots(),
        })
        ctrl_counters = getattr(self.controller, "counters", None)
        if isinstance(ctrl_counters, dict):
            counters["controller"] = dict(ctrl_counters)
        ad = self.adapter.state()
        return {
            "state": sv.state.value,
            "reason": "" if sv.state is _S.ACTIVE or sv.state is _S.IDLE else sv.reason.value,
            "detail": sv.detail,
            "strategy": self.controller.strategy,
            "faults": {"last": last_fault, "by_reason": dict(sv.reason_counts)},
            "counters": counters,
            "cycle_us": self.times.stats("cycle"),
            "period_error_us": {"p50": round(per[0], 1), "p99": round(per[1], 1)},
            "fov": {
                "s_px": None if self._fov_s_px is None else list(self._fov_s_px),
                "margin_px": None if self._fov_margin_px is None else round(self._fov_margin_px, 1),
                "radius_px": self._r_px,
                "inside": None if self._fov_margin_px is None else self._fov_margin_px >= 0.0,
                "h_px2": None if out is None or not math.isfinite(out.h_px2) else out.h_px2,
            },
            "controller_status": None if out is None else out.status.value,
            "adapter": ad.as_dict(),
            "alive": sorted(self.alive),
            "ages_ms": {
                "joint_state": _ms(self.mb_joint_state.age_s(now)),
                "keypoints": _ms(self.mb_keypoints.age_s(now)),
            },
            "uptime_s": round((now - self._start_ns) * 1e-9, 3) if self._start_ns else 0.0,
            "last_error": self.last_error,
        }

    def _input_snapshots(self) -> dict[str, dict[str, Any]]:
        return {inp.channel: inp.mailbox.snapshot() for inp in self._inputs}

    def publish_status(self, now_ns: int, final: bool = False) -> None:
        """Build and publish ``out/status`` (and pass it to ``on_status``)."""
        st = self.status(now_ns)
        if final:
            st["stopping"] = True
        self.last_status = st
        if self._pub_status is not None:
            self._pub_status.put(encode_status(st, seq=self._seq_status(), stamp_ns=now_ns))
            self.counters["status_published"] += 1
        if self.on_status is not None:
            try:
                self.on_status(st)
            except Exception as e:
                self._ratelog.log(logging.WARNING, "on_status", f"status callback failed: {e!r}")

    def _publish_telemetry(self, out: CycleOutput, cmd: np.ndarray, now_ns: int) -> None:
        body = {
            "s_px": None if out.s_px is None else [out.s_px[0], out.s_px[1]],
            "u": cmd.tolist(),
            "h": out.h_px2 if math.isfinite(out.h_px2) else None,
            "sigma_s": out.sigma_s_px,
            "slack": out.slack,
            "solve_us": out.solve_us,
            "active": out.active,
            "status": out.status.value,
            "state": self.supervisor.state.value,
        }
        self._pub_tele.put(encode_telemetry(body, seq=self._seq_tele(), stamp_ns=now_ns))

    # ------------------------------------------------------------------ recorder

    def _record(self, channel: str, stamp_ns: int, msg: Mapping[str, Any]) -> None:
        rec = self.recorder
        if rec is None:
            return
        try:
            rec.record(channel, stamp_ns, msg)
        except Exception as e:
            self.counters["recorder_errors"] += 1
            self._ratelog.log(logging.ERROR, "recorder", f"recorder failed: {e!r}")

    def _record_cycle(self, tick: Tick, now_ns: int, dt_ns: int) -> None:
        out = self.last_output
        js = self.mb_joint_state.latest
        if out is None or js is None:
            return
        try:
            msg = self._rec_mod.cycle_message(
                tick.index, now_ns, js.q_rad, out, state=self.supervisor.state.value,
                strategy=self.controller.strategy, qd_cmd_rad_s=self._last_cmd,
                cycle_us=dt_ns * 1e-3, late_us=tick.late_ns * 1e-3)
        except Exception as e:
            self.counters["recorder_errors"] += 1
            self._ratelog.log(logging.ERROR, "recorder", f"cycle record failed: {e!r}")
            return
        self._record("cycle", now_ns, msg)

    # ------------------------------------------------------------------ summary

    def summary(self) -> dict[str, Any]:
        """End-of-run figures: cycles, overruns, timings, FoVSR, faults, adapter figures."""
        sv = self.supervisor
        dur = (time.monotonic_ns() - self._t_start_mono) * 1e-9 if self._t_start_mono else 0.0
        per = self.period_error_us.values()
        absper = np.abs(per) if per.size else np.zeros(1)
        ad = self.adapter.summary()
        faults = {k: v for k, v in sv.reason_counts.items() if k in _FAULT_NAMES}
        out: dict[str, Any] = {
            "cycles": self.counters["cycles"],
            "duration_s": round(dur, 3),
            "rate_hz": round(self.counters["cycles"] / dur, 2) if dur > 0 else 0.0,
            "overruns": self.clock.late_ticks,
            "skipped": self.clock.skipped,
            "cycle_errors": self.counters["cycle_errors"],
            "cycle_us": self.times.stats("cycle"),
            "period_error_us": {
                "p50": round(float(np.median(per)), 1) if per.size else 0.0,
                "abs_p50": round(float(np.median(absper)), 1),
                "abs_p99": round(float(np.percentile(absper, 99)), 1),
            },
            "stages_us": self.times.summary(),
            "faults": sv.counters["faults"],
            "fault_reasons": faults,
            "holds": sv.counters["holds"],
            "estops": sv.counters["estops"],
            "transitions": [t.as_dict() for t in sv.transitions],
            "state": sv.state.value,
            "strategy": self.controller.strategy,
            "fovsr_estimated": (self._fov_inside / self._fov_seen) if self._fov_seen else None,
            "fovsr": ad.get("fovsr"),
            "adapter": ad,
            "inputs": self._input_snapshots(),
            "filter": dict(self.filter.counters),
        }
        if self.view is not None:
            out["view"] = self.view.summary()
        return out


def _ms(age_s: float) -> float | None:
    return None if math.isinf(age_s) else round(age_s * 1e3, 1)


__all__ = ["KEYPOINT_RING", "ControllerLike", "Daemon", "RecorderHook"]
