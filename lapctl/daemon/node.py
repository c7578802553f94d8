"""The daemon: Zenoh entities around the shared tick (:class:`lapctl.spine.Tick`).

Each clock tick: poll (the input subscribers into the tick's mailboxes, the ``ctl`` queryable
into its requests, the liveliness tokens) -> :meth:`lapctl.spine.Tick.run` (controller,
supervisor, safety filter, adapter write) -> publish (``out/joint_velocity`` copy, telemetry,
and every ``1 / status_rate_hz`` the ``out/status``). The tick never raises; an exception in
polling or publishing ends that cycle: zero velocity through the tick's zero path, counted, and
logged at most once a second.

Inputs arrive on ``RingChannel`` handlers polled at the start of the tick (callbacks would run
on Zenoh's threads and contend for the GIL with the loop); ``in/keypoints`` has a ring of
:data:`lapctl.spine.inputs.INPUT_RING` (a full FIFO would block Zenoh's receive thread, a ring drops
the oldest and a flood costs at most that many decodes a tick).
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections import ChainMap
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh

from hw_adapters.base import Adapter
from lapctl.config.models import LapctlConfig
from lapctl.controller.types import CycleOutput
from lapctl.daemon.estop import ESTOP_RING, EstopInput
from lapctl.daemon.sdnotify import Notifier
from lapctl.daemon.stall import StallWatchdog
from lapctl.exceptions import AdapterError
from lapctl.messages import CtlReply, Deadman, InstrumentTips, JointState
from lapctl.safety import SafetyFilter, Supervisor, SupervisorState, Transition
from lapctl.security.audit import AuditLog, Caller
from lapctl.security.ctlguard import CtlGate, GuardLimits
from lapctl.spine import Tick, TickResult
from lapctl.spine.clock import ClockTick, FixedRateClock
from lapctl.spine.inputs import CHANNELS, INPUT_BUDGET_NS, INPUT_RING, channels
from lapctl.spine.mailbox import Mailbox
from lapctl.spine.ports import ControllerPort, RecorderPort
from lapctl.spine.ratelog import RateLimitedLog
from lapctl.spine.report import run_summary, status_body
from lapctl.spine.timings import Ring, StageTimes
from lapctl.wire.encode import (
    Sequencer,
    encode_joint_velocity,
    encode_status,
    encode_telemetry,
)
from lapctl.wire.keys import keys, root_for

_log = logging.getLogger("lapctl.daemon")

#: ctl queries answered per tick at most (a refusal costs ~20 us), from a ring of CTL_RING
#: (issue 11: a ring of 8 and 4 a tick let a flood starve every legitimate request).
CTL_PER_TICK = 32
CTL_RING = 64


class Daemon:
    """The controller node. Build it with a Zenoh ``session`` (router, from ``[zenoh]``), an
    unconfigured ``adapter`` and a ``controller``; :meth:`run` configures and activates the
    adapter, loops, and on exit stops and deactivates everything (the session stays open: the
    caller closes it).

    ``enable_on_start``: request ``enable`` as soon as joint state and keypoints are fresh
    (or after ``enable_wait_s`` at the latest), as ``lapctl run --enable`` does.
    ``on_status``: called with each status dict published (the CLI's live line).
    ``on_tick``: called with every :class:`lapctl.spine.TickResult` (live views); must be quick.
    """

    def __init__(
        self,
        cfg: LapctlConfig,
        *,
        session: zenoh.Session,
        adapter: Adapter,
        controller: ControllerPort,
        recorder: RecorderPort | None = None,
        notifier: Notifier | None = None,
        enable_on_start: bool = False,
        enable_wait_s: float = 5.0,
        on_status: Callable[[dict[str, Any]], None] | None = None,
        on_tick: Callable[[TickResult], None] | None = None,
        clock: FixedRateClock | None = None,
        view: Any = None,
    ) -> None:
        self.cfg = cfg
        self.session = session
        self.adapter = adapter
        self.controller = controller
        self.notifier = notifier or Notifier(None)
        self.on_status = on_status
        self.on_tick = on_tick
        self.keys = keys(root_for(cfg.robot.name))
        self.n = cfg.robot.n_joints
        wd = cfg.watchdog
        self.period_s = 1.0 / cfg.loop.rate_hz
        frame_aligned = cfg.loop.tick_align == "frame"
        self.clock = clock or FixedRateClock(
            self.period_s, frame_wait_s=cfg.loop.frame_wait_s)
        # Frame-aligned ticks: set by a callback on in/keypoints (one GIL hand-off per frame,
        # on Zenoh's thread; the message itself still goes through the ring and the tick).
        self._frame_event: threading.Event | None = threading.Event() if frame_aligned else None
        self._frame_sub: Any = None
        self.stall = StallWatchdog(wd.stall_timeout_s, self._on_stall)
        self.period_error_us = Ring()
        self._ratelog = RateLimitedLog(_log, 1.0)
        self._status_every = max(1, round(cfg.loop.rate_hz / cfg.loop.status_rate_hz))
        self._stop = threading.Event()
        self._started = False
        self._enable_pending = enable_on_start
        self._enable_wait_ns = int(enable_wait_s * 1e9)
        self._start_ns = 0
        self._t_start_mono = 0

        if recorder is None and cfg.recorder.enabled:
            from lapctl.recorder import Recorder, recording_metadata

            recorder = Recorder(cfg.recorder, metadata=recording_metadata(cfg))
        self.recorder = recorder
        self.tick = Tick(cfg, controller=controller, adapter=adapter, recorder=recorder,
                         clock=self._command_clock, on_transition=self._on_transition)
        self._now0_ns = 0
        self._virtual = False
        self._subs: dict[str, Any] = {}
        unknown = sorted(adapter.supplies - set(CHANNELS))
        if unknown:
            raise AdapterError(f"adapter {adapter.name} supplies {', '.join(unknown)}: not "
                               f"input channels (known: {', '.join(CHANNELS)})")
        # The inputs the adapter reads from the robot itself (the rest comes from subscribers).
        self._supplied = frozenset(adapter.supplies) & frozenset(channels(cfg))

        # Publishers and entities (declared in start()).
        self._pub_cmd: Any = None
        self._pub_status: Any = None
        self._pub_tele: Any = None
        self._ctl_q: Any = None
        self._estop_sub: Any = None
        self._token: Any = None
        self._alive_sub: Any = None
        self._seq_cmd = Sequencer()
        self._seq_status = Sequencer()
        self._seq_tele = Sequencer()
        self._seq_ctl = Sequencer()
        self.alive: set[str] = set()
        self._own: dict[str, int] = {"publish_errors": 0, "status_published": 0}
        self.last_status: dict[str, Any] | None = None

        # The live view (lapctl/view): a snapshot at its rate, published on its own thread.
        self.view: Any = view
        if view is None and (cfg.view.enabled or (cfg.view.record and cfg.recorder.enabled)):
            from lapctl.view import ViewServer

            self.view = ViewServer(cfg, recorder=self.recorder)

        # Every ctl request is audited: logged always, and appended to a JSON-lines file
        # beside the recordings when the recorder is on.
        audit_path = (cfg.recorder.directory / "ctl-audit.jsonl") if cfg.recorder.enabled else None
        self.audit = AuditLog(audit_path)
        # The ctl path (issue 11): rate per caller, identity from the link, no replay.
        self.ctl_gate = CtlGate(
            session, self.audit, lambda req, now: self.tick.request(req.cmd, req.strategy, now),
            lambda: (self.tick.supervisor.state.value, self.controller.strategy),
            GuardLimits(window_s=2.0, future_tolerance_s=wd.future_stamp_tolerance_s))
        # The estop key, read first in every tick.
        self.estop_in = EstopInput(self.period_s, self._estop_from_key)

    # ------------------------------------------------------------------ views on the tick

    @property
    def supervisor(self) -> Supervisor:
        """The tick's supervisor."""
        return self.tick.supervisor

    @property
    def filter(self) -> SafetyFilter:
        """The tick's safety filter."""
        return self.tick.filter

    @property
    def times(self) -> StageTimes:
        """Per-stage timings (the tick's and the daemon's ``inputs``, ``publish``, ``cycle``)."""
        return self.tick.times

    @property
    def mb_keypoints(self) -> Mailbox[Any]:
        return self.tick.inputs.keypoints

    @property
    def mb_joint_state(self) -> Mailbox[JointState]:
        return self.tick.inputs.joint_state

    @property
    def mb_instruments(self) -> Mailbox[InstrumentTips]:
        return self.tick.inputs.instruments

    @property
    def mb_target(self) -> Mailbox[Any]:
        return self.tick.inputs.target

    @property
    def mb_deadman(self) -> Mailbox[Deadman]:
        return self.tick.inputs.deadman

    @property
    def counters(self) -> ChainMap[str, int]:
        """The tick's counters (cycles, commands, cycle_errors, ctl_requests, ...) and the
        daemon's own (publish_errors, status_published), one view."""
        return ChainMap(self._own, self.tick.counters)

    @property
    def last_output(self) -> CycleOutput | None:
        """The controller's output of the last tick that stepped it (None before)."""
        r = self.tick.last
        return None if r is None else r.output

    @property
    def last_error(self) -> str:
        """``Type: message`` of the last exception that ended a cycle."""
        return self.tick.last_error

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
        k = self.keys
        key_of = {"in/keypoints": k.keypoints, "in/joint_state": k.joint_state,
                  "in/instruments": k.instruments, "in/target": k.target,
                  "in/deadman": k.deadman, "in/wrench": k.wrench}
        for ch in channels(self.cfg):
            if ch in self._supplied:
                continue  # the adapter reads it from the robot itself (Adapter.read)
            self._subs[ch] = s.declare_subscriber(key_of[ch], ring(INPUT_RING))
        self._estop_sub = s.declare_subscriber(k.estop, ring(ESTOP_RING))
        if self._frame_event is not None:
            ev = self._frame_event
            self._frame_sub = s.declare_subscriber(k.keypoints, lambda _sample: ev.set())
        self._ctl_q = s.declare_queryable(k.ctl, ring(CTL_RING))
        if not self.adapter.publishes_commands:
            self._pub_cmd = s.declare_publisher(
                k.joint_velocity, priority=zenoh.Priority.REAL_TIME,
                congestion_control=zenoh.CongestionControl.DROP, express=False)
        self._pub_status = s.declare_publisher(
            k.status, congestion_control=zenoh.CongestionControl.DROP)
        if self.cfg.loop.telemetry:
            self._pub_tele = s.declare_publisher(
                k.telemetry, congestion_control=zenoh.CongestionControl.DROP)
        self._token = s.liveliness().declare_token(k.alive("controller"))
        self._alive_sub = s.liveliness().declare_subscriber(k.alive_all, ring(64), history=True)
        if self.view is not None:
            self.view.start()
        self.adapter.configure()
        self.adapter.activate()
        self._started = True
        self._start_ns = time.time_ns()
        self._t_start_mono = time.monotonic_ns()
        self.stall.start()
        self.notifier.ready()
        _log.info("lapctl daemon up: %s, adapter %s, %.0f Hz", k.root, self.adapter.name,
                  self.cfg.loop.rate_hz)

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
            tick = clock.wait(self._frame_event)
            if end_ns is not None and clock.past_end(tick, end_ns):
                break
            self.cycle(tick)

    def shutdown(self) -> None:
        """Zero velocity first, adapter deactivated and closed, entities undeclared."""
        self.stall.disarm()
        self.notifier.stopping()
        now = time.time_ns()
        self._zero(now)
        if self.adapter.active:
            try:
                self.adapter.deactivate()
            except Exception as e:
                _log.error("adapter deactivate failed: %s", e)
        try:
            self.publish_status(now, final=True)
        except Exception as e:
            _log.error("final status not published: %s", e)
        for ent in [*self._subs.values(), self._estop_sub, self._frame_sub, self._ctl_q, self._pub_cmd, self._pub_status,
                    self._pub_tele, self._token, self._alive_sub]:
            if ent is not None:
                try:
                    ent.undeclare()
                except Exception as e:
                    _log.debug("undeclare failed: %s", e)
        self._subs.clear()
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

    def cycle(self, tick: ClockTick, now_ns: int | None = None) -> TickResult | None:
        """One cycle at ``now_ns`` (time.time_ns() by default; tests pass theirs): poll, tick,
        publish. Never raises; returns the tick's result (None when polling failed)."""
        t0 = time.perf_counter_ns()
        self.stall.kick()
        self._virtual = now_ns is not None
        if now_ns is None:
            now_ns = time.time_ns()
        self._now0_ns = now_ns
        healthy = True
        res: TickResult | None = None
        try:
            self._poll(now_ns)
            t1 = time.perf_counter_ns()
            self.times.add_ns("inputs", t1 - t0)
            res = self.tick.run(now_ns, index=tick.index, late=tick.late,
                                stalled=self.stall.take_pending())
            healthy = not res.error
            t2 = time.perf_counter_ns()
            self._publish(res, tick.index)
            self.times.add_ns("publish", time.perf_counter_ns() - t2)
        except Exception as e:
            healthy = False
            self._cycle_failed(now_ns, tick, e)
        dt_ns = time.perf_counter_ns() - t0
        self.times.add_ns("cycle", dt_ns)
        if tick.index > 0:
            self.period_error_us.add(tick.period_error_ns * 1e-3)
        if healthy and not tick.late:
            self.notifier.watchdog()
        if self.view is not None and res is not None and res.output is not None:
            self._offer_view(res, tick, dt_ns)
        if res is not None and self.on_tick is not None:
            try:
                self.on_tick(res)
            except Exception as e:
                self._ratelog.log(logging.WARNING, "on_tick", f"tick hook failed: {e!r}")
        return res

    def _offer_view(self, r: TickResult, tick: ClockTick, dt_ns: int) -> None:
        """The live view's snapshot of this tick (at the view's own rate)."""
        feed = self.view.feed
        if r.output is None or not feed.due(r.now_ns):
            return
        try:
            feed.put(r.now_ns, r.index, r.output, self.mb_keypoints.latest, r.command,
                     r.state.value, self.controller.strategy, dt_ns * 1e-3,
                     tick.period_error_ns * 1e-3)
        except Exception as e:
            self._ratelog.log(logging.ERROR, "view", f"view snapshot failed: {e!r}")

    def _cycle_failed(self, now_ns: int, tick: ClockTick, e: Exception) -> None:
        """An exception outside the tick (polling, publishing): the tick's :meth:`~Tick.fail`
        (zero to the adapter, counted, logged), and the zero on ``out/joint_velocity``; never
        raises."""
        r = self.tick.fail(now_ns, e, index=tick.index, late=tick.late)
        self._publish_zero(r.send_ns, r.valid_until_ns)

    def _zero(self, now_ns: int, error: str = "") -> None:
        """Zero velocity to the adapter (the tick's zero path) and on ``out/joint_velocity``."""
        send_ns, valid_until, _ = self.tick.zero(now_ns, error)
        self._publish_zero(send_ns, valid_until)

    def _publish_zero(self, send_ns: int, valid_until: int) -> None:
        """A zero command on ``out/joint_velocity`` (when the daemon publishes); never raises."""
        try:
            if self._pub_cmd is not None:
                self._pub_cmd.put(encode_joint_velocity(
                    np.zeros(self.n), valid_until, seq=self._seq_cmd(), stamp_ns=send_ns))
        except Exception:
            with contextlib.suppress(Exception):
                self._own["publish_errors"] += 1

    def _command_clock(self) -> int:
        """The command's instant: ``time.time_ns()``; a caller that passes its own ``now_ns``
        (tests, virtual time) owns the clock, and the instant is that ``now_ns``."""
        return self._now0_ns if self._virtual else time.time_ns()

    # ------------------------------------------------------------------ poll

    def _poll(self, now_ns: int) -> None:
        # The estop key first: nothing queued behind a flood can delay it (issue 11).
        if self._estop_sub is not None:
            self.estop_in.poll(self._estop_sub, now_ns)
        self._poll_inputs(now_ns)
        self._poll_ctl(now_ns)
        self._poll_alive()
        if self._enable_pending:
            self._try_enable(now_ns)

    def _poll_inputs(self, now_ns: int) -> None:
        """Each ring drained up to its budget, joint state first, all within INPUT_BUDGET_NS;
        a ring found full is counted (``ring_full``: older messages may be lost unread)."""
        tick = self.tick
        pc = time.perf_counter_ns
        t_end = pc() + INPUT_BUDGET_NS
        if self._supplied:
            self._offer_read(now_ns)
        for ch, sub in self._subs.items():
            inp = tick.inputs.table[ch]
            n = 0
            while n < inp.drain and pc() < t_end:
                sample = sub.try_recv()
                if sample is None:
                    break
                n += 1
                tick.offer(ch, sample.payload.to_bytes(), now_ns)
            if n >= inp.drain:
                inp.mailbox.note_ring_full()

    def _offer_read(self, now_ns: int) -> None:
        """The adapter's read side (:meth:`Adapter.read`): each ``(channel, payload)`` offered as
        a subscriber's payload; a channel that gave ``read_ring`` messages counts ``ring_full``.
        Channels the config does not read are left (nobody would subscribe to them)."""
        tick = self.tick
        table = tick.inputs.table
        n: dict[str, int] = {}
        for ch, payload in self.adapter.read():
            if ch in self._supplied:
                tick.offer(ch, payload, now_ns)
                n[ch] = n.get(ch, 0) + 1
        ring = self.adapter.read_ring
        if ring > 0:
            for ch, count in n.items():
                if count >= ring:
                    table[ch].mailbox.note_ring_full()

    def _try_enable(self, now_ns: int) -> None:
        wd = self.cfg.watchdog
        fresh = (self.mb_joint_state.age_s(now_ns) <= wd.joint_state_timeout_s
                 and self.mb_keypoints.age_s(now_ns) <= wd.keypoint_timeout_s)
        waited = time.monotonic_ns() - self._t_start_mono > self._enable_wait_ns
        if fresh or waited:
            self._enable_pending = False
            reply = self.tick.request("enable", None, now_ns)
            if not reply.ok:
                _log.warning("enable at start refused: %s", reply.error)

    def _poll_ctl(self, now_ns: int) -> None:
        if self._ctl_q is not None:
            self.ctl_gate.serve(self._ctl_q, now_ns, CTL_PER_TICK)

    def handle_ctl(self, payload: bytes, now_ns: int, caller: Caller | None = None) -> CtlReply:
        """The reply to one ``ctl`` request payload, through the gate (rate, decoding, replay;
        audited with its ``caller``). An in-process call: no link identity is required."""
        return self.ctl_gate.request(payload, now_ns, caller)

    def _estop_from_key(self, detail: str, now_ns: int) -> None:
        """A message on the estop key: the tick's estop (recorded as a request, so a replay
        reproduces it), audited once per burst with where it came from."""
        first = self.tick.supervisor.state is not SupervisorState.ESTOP
        reply = self.tick.request("estop", None, now_ns)
        if first:
            self.audit.record("estop", reply.ok, reply.state, detail, None, stamp_ns=now_ns)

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

    # ------------------------------------------------------------------ publish

    def _publish(self, r: TickResult, index: int) -> None:
        if self._pub_cmd is not None:
            self._pub_cmd.put(encode_joint_velocity(
                r.command, r.valid_until_ns, seq=self._seq_cmd(), stamp_ns=r.send_ns))
        if self._pub_tele is not None and r.output is not None:
            self._publish_telemetry(r)
        if index % self._status_every == 0:
            self.publish_status(r.now_ns)

    def _publish_telemetry(self, r: TickResult) -> None:
        out = r.output
        assert out is not None
        body = {
            "s_px": None if out.s_px is None else [out.s_px[0], out.s_px[1]],
            "u": r.command.tolist(),
            "h": out.h_px2 if math.isfinite(out.h_px2) else None,
            "sigma_s": out.sigma_s_px,
            "slack": out.slack,
            "solve_us": out.solve_us,
            "active": out.active,
            "status": out.status.value,
            "state": r.state.value,
        }
        self._pub_tele.put(encode_telemetry(body, seq=self._seq_tele(), stamp_ns=r.send_ns))

    def _on_transition(self, t: Transition) -> None:
        if self.view is not None:
            self.view.feed.transition(t)
        if self._started:
            self.publish_status(t.stamp_ns)

    def _on_stall(self) -> None:
        self.adapter.stop()  # never raises

    # ------------------------------------------------------------------ status and summary

    def _loop_figures(self) -> dict[str, int]:
        out = {"overruns": self.clock.late_ticks, "skipped": self.clock.skipped}
        if self._frame_event is not None:
            out["frame_started_ticks"] = self.clock.by_frame
        return out

    def status(self, now_ns: int | None = None) -> dict[str, Any]:
        """The ``out/status`` body (without the envelope); no side effects."""
        now = time.time_ns() if now_ns is None else now_ns
        per = self.period_error_us.percentiles((50.0, 99.0))
        st = status_body(
            self.tick, now, adapter_state=self.adapter.state().as_dict(),
            loop=self._loop_figures(), cycle_us=self.times.stats("cycle"),
            period_error_us={"p50": round(per[0], 1), "p99": round(per[1], 1)},
            alive=sorted(self.alive),
            uptime_s=(now - self._start_ns) * 1e-9 if self._start_ns else 0.0,
            counters=self._own)
        st["counters"]["ctl"] = self.ctl_gate.snapshot()
        st["counters"]["estop"] = self.estop_in.snapshot()
        return st

    def publish_status(self, now_ns: int, final: bool = False) -> None:
        """Build and publish ``out/status`` (and pass it to ``on_status``)."""
        self._ratelog.flush()  # the counts of floods that stopped
        self.tick.inputs.ratelog.flush()
        st = self.status(now_ns)
        if final:
            st["stopping"] = True
        self.last_status = st
        if self._pub_status is not None:
            self._pub_status.put(encode_status(st, seq=self._seq_status(), stamp_ns=now_ns))
            self._own["status_published"] += 1
        if self.on_status is not None:
            try:
                self.on_status(st)
            except Exception as e:
                self._ratelog.log(logging.WARNING, "on_status", f"status callback failed: {e!r}")

    def summary(self) -> dict[str, Any]:
        """End-of-run figures: cycles, overruns, timings, FoVSR, faults, adapter figures."""
        dur = (time.monotonic_ns() - self._t_start_mono) * 1e-9 if self._t_start_mono else 0.0
        out = run_summary(
            self.tick, duration_s=dur, loop=self._loop_figures(),
            period_error_us=self.period_error_us.values(),
            adapter_summary=self.adapter.summary(), stages_us=self.times.summary(),
            cycle_us=self.times.stats("cycle"))
        if self.view is not None:
            out["view"] = self.view.summary()
        return out


__all__ = ["Daemon"]
