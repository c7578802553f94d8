"""One control tick, the same for every runner: the daemon, eval, replay, bench and calibrate.

``Tick.run(now_ns)`` = controller step -> supervisor -> safety filter -> adapter write ->
``note_applied``, then the recorder's ``out/joint_velocity`` and ``cycle`` records; it returns a
:class:`TickResult` with everything a consumer of one cycle needs. Inputs reach it before
:meth:`Tick.run` through :meth:`Tick.offer` (raw payloads, the daemon's decoders) and requests
through :meth:`Tick.request` (an enum-keyed table). Nothing here knows Zenoh.

One time base for a command (the command's instant ``send_ns``): read from the clock port once,
after the controller and the supervisor, just before the safety filter. The stamp,
``valid_until_ns = send_ns + command_valid_for_s`` and the filter's idea of what the robot runs
when the command arrives all come from it: when the previous command written will have expired
at ``send_ns`` (``send_ns > its valid_until_ns``) the robot is at rest, and the rate limit ramps
from zero rather than from that command; when it expires within :data:`HANDOFF_MARGIN_NS` after
``send_ns`` the tick stops (zero). The adapter's ``write`` must hand the command over without
blocking (the adapter contract); a delay before the instant (a slow stage, preemption) is
accounted for, whatever its length.

The zero path (:meth:`Tick.zero`) sends zero velocity through code that cannot raise; an
exception anywhere in a tick ends it there, sends zero, and is reported with its type and
message (``cycle_error``); an exception inside the controller's own step is reported by the
controller as ``internal_error``, distinct from a solver that found no solution.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lapctl.config.models import LapctlConfig
from lapctl.controller.types import CycleOutput
from lapctl.exceptions import ConfigError, LapctlError
from lapctl.kinematics.rcm import RcmModel
from lapctl.messages import CtlReply, Envelope
from lapctl.safety import (
    CycleCheck,
    Reason,
    SafetyFilter,
    Supervisor,
    SupervisorState,
    Transition,
)
from lapctl.spine.fov import FovJudgement, FovTally, judge_fov
from lapctl.spine.inputs import Inputs, wrench_timeout_s
from lapctl.spine.ports import AdapterPort, Clock, ControllerPort, RecorderPort
from lapctl.spine.ratelog import RateLimitedLog
from lapctl.spine.records import command_message, cycle_message, state_message
from lapctl.spine.timings import StageTimes

Array = NDArray[np.float64]
_log = logging.getLogger("lapctl.spine")

#: How long a command may take from its instant to the robot [ns] (handing it over, transport,
#: and the preemption of a loaded machine between the two: 2 ms was seen exceeded beside two
#: CPU hogs). When the previous command expires within this margin after ``send_ns`` nobody can
#: tell whether the robot still runs it on arrival or is at rest: the tick then sends zero (a
#: stop, never rate-limited) and ramps from rest afterwards. Counted as ``expiry_stops``. A
#: hand-over delayed beyond the margin can still meet a robot at rest.
HANDOFF_MARGIN_NS = 10_000_000


class Command(StrEnum):
    """The requests a tick serves (``ctl`` commands; ``strategy`` is a synonym of
    ``set_strategy``)."""

    ENABLE = "enable"
    DISABLE = "disable"
    ESTOP = "estop"
    RESET = "reset"
    SET_STRATEGY = "set_strategy"

    @classmethod
    def parse(cls, text: str) -> Command | None:
        """The command named ``text`` (``strategy`` -> SET_STRATEGY), None if unknown."""
        if text == "strategy":
            return cls.SET_STRATEGY
        try:
            return cls(text)
        except ValueError:
            return None


@dataclass(slots=True)
class TickResult:
    """Everything one tick decided, for its consumers (status, FoV tally, live view, eval).

    Times [ns] on the tick's clocks: ``now_ns`` the tick's time (inputs, controller);
    ``send_ns`` the command's instant (its stamp) and ``valid_until_ns`` its validity.
    ``q_rad`` (n,) the joint positions stepped at (None: no joint state); ``output`` the
    controller's result with its plan (None when it was not stepped); ``allowed``: the
    supervisor let the controller's command through; ``state``/``reason``/``detail`` the
    supervisor after the tick and ``transitions`` the changes during it (requests included);
    ``command`` (n,) [rad/s] what was sent; ``wrote``: handed to an active adapter;
    ``from_rest``: the previous command had expired at ``send_ns``; ``filter_flags`` the filter
    stages that acted; ``fov`` the FoV judgement of the estimate; ``stage_us`` stage times;
    ``error``: ``"Type: message"`` of an exception that ended the tick ("" otherwise).
    """

    index: int
    now_ns: int
    send_ns: int
    valid_until_ns: int
    q_rad: Array | None
    output: CycleOutput | None
    allowed: bool
    state: SupervisorState
    reason: Reason
    detail: str
    command: Array
    wrote: bool
    from_rest: bool
    late: bool = False
    stalled: bool = False
    adapter_ok: bool = True
    adapter_detail: str = ""
    filter_flags: tuple[str, ...] = ()
    transitions: tuple[Transition, ...] = ()
    fov: FovJudgement | None = None
    stage_us: dict[str, float] = field(default_factory=dict)
    error: str = ""

    @property
    def stepped(self) -> bool:
        """True when the controller was stepped this tick."""
        return self.output is not None


class Tick:
    """The control tick of ``cfg`` over ``controller`` and ``adapter`` (see the module doc).

    ``recorder``: gets every input, request, transition, command and cycle (None: not
    recorded). ``clock``: the command clock (:data:`lapctl.spine.ports.Clock`).
    ``on_transition``: called after each supervisor transition (never raises into the tick).
    ``stop_count``: how often the robot was stopped so far (default: the adapter's ``stops`` and
    ``estops`` counters; a replay gives the recorded values).
    """

    def __init__(
        self,
        cfg: LapctlConfig,
        *,
        controller: ControllerPort,
        adapter: AdapterPort,
        recorder: RecorderPort | None = None,
        clock: Clock = time.time_ns,
        on_transition: Callable[[Transition], None] | None = None,
        stop_count: Callable[[], int] | None = None,
    ) -> None:
        self.cfg = cfg
        self.controller = controller
        self.adapter = adapter
        self.recorder = recorder
        self.clock = clock
        self.on_transition = on_transition
        wd = cfg.watchdog
        self.n = cfg.robot.n_joints
        self.period_s = 1.0 / cfg.loop.rate_hz
        self.valid_for_ns = int(wd.command_valid_for_s * 1e9)
        tr = cfg.robot.trocar
        self.supervisor = Supervisor(
            wd, on_transition=self._transition,
            rcm_limits_m=None if tr is None else (tr.hold_error_m, tr.fault_error_m))
        self.filter = SafetyFilter.for_config(cfg, self.period_s,
                                              lookahead_s=wd.command_valid_for_s)
        self.inputs = Inputs(cfg, controller, record=self._record if recorder else None)
        # The controller's RCM linearization reaches the filter only when it is about the
        # filter's own kinematics (the same arm, hand-eye and shaft).
        frc, crc = self.filter.rcm, controller.rcm
        self._rcm_lin_ok = (frc is not None and isinstance(crc, RcmModel)
                            and frc.same_geometry(crc))
        self.times = StageTimes()
        self._c_px = np.asarray(cfg.fov_center_px, dtype=float)
        self._r_px = cfg.fov.radius_px
        est = cfg.estimator
        self.fov_tally = FovTally(
            tuple(est.tools) if est.tracked == "virtual" else (), self._c_px, self._r_px
        )
        self._check = CycleCheck()
        self._zero = np.zeros(self.n)
        self._ratelog = RateLimitedLog(_log, 1.0)
        self._tick_transitions: list[Transition] = []
        self._valid_until_ns = 0  # of the last command handed to the adapter
        # Frame-aligned ticks (loop.tick_align = "frame") are not evenly spaced: the filter's
        # acceleration limit then uses the time since the previous command's instant.
        self._uneven = cfg.loop.tick_align == "frame"
        self._last_send_ns: int | None = None
        self._stop_count = stop_count or (lambda: _stops(adapter))
        self._stop_reads: list[int] = []  # this tick's reads of it (recorded for a replay)
        self._stops_seen = self._stops()  # the robot's stop count at that write
        self._js_timeout_s = wd.joint_state_timeout_s
        # robot.trocar.adapt: the newest wrench goes to the controller every tick while fresh.
        self._wrench_timeout_s = wrench_timeout_s(cfg)
        self._wrench_fresh: bool | None = None  # at the last tick (None: not yet judged)
        self._kp_timeout_s = wd.keypoint_timeout_s
        self._index = 0
        self.last: TickResult | None = None
        self.last_error = ""
        self.counters: dict[str, int] = {
            "cycles": 0, "commands": 0, "cycle_errors": 0, "ctl_requests": 0,
            "ctl_refused": 0, "recorder_errors": 0, "expiry_stops": 0, "stale_at_send": 0,
        }
        self._handlers: dict[Command, Callable[[str | None, int], tuple[bool, str]]] = {
            Command.ENABLE: self._enable,
            Command.DISABLE: lambda _s, now: self.supervisor.disable(now),
            Command.ESTOP: self._estop,
            Command.RESET: self._reset,
            Command.SET_STRATEGY: self._set_strategy,
        }

    # ------------------------------------------------------------------ inputs and requests

    def offer(self, channel: str, payload: bytes | bytearray | memoryview,
              now_ns: int) -> Envelope[Any] | None:
        """One received payload of ``channel`` (``in/<key>``) at ``now_ns``; see :class:`Inputs`."""
        return self.inputs.offer(channel, payload, now_ns)

    def request(self, cmd: str, strategy: str | None, now_ns: int) -> CtlReply:
        """Serve one request (a decoded ``ctl`` command); recorded; never raises."""
        self.counters["ctl_requests"] += 1
        command = Command.parse(cmd)
        try:
            if command is None:
                ok, err = False, f"unknown command {cmd!r}"
            else:
                ok, err = self._handlers[command](strategy, now_ns)
        except Exception as e:  # a request must not end the loop
            ok, err = False, f"{type(e).__name__}: {e}"
        if not ok:
            self.counters["ctl_refused"] += 1
        reply = CtlReply(ok, self.supervisor.state.value, err, self.controller.strategy)
        if self.recorder is not None:
            self._record("ctl", now_ns, {"cmd": cmd, "strategy": strategy, "ok": ok,
                                         "error": err, "state": reply.state})
        return reply

    def _enable(self, _s: str | None, now_ns: int) -> tuple[bool, str]:
        if not self.adapter.active and not self.supervisor.latched:
            return False, f"adapter is {_lifecycle(self.adapter)}"
        return self.supervisor.enable(now_ns)

    def _estop(self, _s: str | None, now_ns: int) -> tuple[bool, str]:
        res = self.supervisor.estop(now_ns, "ctl request")
        self.filter.stop()
        self.adapter.estop()  # never raises
        return res

    def _reset(self, _s: str | None, now_ns: int) -> tuple[bool, str]:
        sv = self.supervisor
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
                return False, f"reset, but the adapter did not re-activate: {e}"
        return ok, err

    def _set_strategy(self, strategy: str | None, now_ns: int) -> tuple[bool, str]:
        if strategy is None:  # reads the current one
            return True, ""
        try:
            self.controller.set_strategy(strategy)
        except ConfigError as e:
            return False, str(e)
        return True, ""

    # ------------------------------------------------------------------ the tick

    def run(self, now_ns: int, *, index: int | None = None, late: bool = False,
            stalled: bool = False) -> TickResult:
        """One tick at ``now_ns`` (inputs offered before). ``late``: started a period or more
        after its deadline; ``stalled``: the stall watchdog fired since the last tick. Never
        raises: an exception sends zero and is in ``TickResult.error``."""
        idx = self._index if index is None else index
        self._index = idx + 1
        self.counters["cycles"] += 1
        try:
            res = self._run(now_ns, idx, late, stalled)
        except Exception as e:
            res = self.fail(now_ns, e, index=idx, late=late, stalled=stalled)
        # Cleared after the result took them: a request between two ticks (ctl, enable at
        # start) is reported with the next tick's result rather than lost.
        self._tick_transitions = []
        self.last = res
        return res

    def _run(self, now_ns: int, idx: int, late: bool, stalled: bool) -> TickResult:
        sv = self.supervisor
        pc = time.perf_counter_ns
        stage: dict[str, float] = {}
        t1 = pc()
        if stalled:
            sv.note_stall()

        # 1. controller (the wall force first: the trocar adaptation uses it in this step)
        if self._wrench_timeout_s is not None:
            self._offer_wrench(now_ns)
        js = self.inputs.joint_state.latest
        q = None if js is None else js.q_rad
        out: CycleOutput | None = None
        fov = None
        if js is not None:
            out = self.controller.step(js.q_rad, now_ns, js.qd_rad_s)
            fov = judge_fov(out.s_px, out.h_px2, self._c_px, self._r_px)
            self.fov_tally.add(fov, sv.engaged, out)
        else:
            self.fov_tally.add(None, sv.engaged)
        t2 = pc()
        stage["controller"] = (t2 - t1) / 1e3

        # 2. supervisor
        c = self._check
        inp = self.inputs
        c.now_ns = now_ns
        c.joint_state_age_s = inp.joint_state.age_s(now_ns)
        c.keypoints_age_s = inp.keypoints.age_s(now_ns)
        dm = inp.deadman.latest
        c.deadman_held = dm is not None and dm.held
        c.deadman_age_s = inp.deadman.age_s(now_ns)
        c.late = late
        c.controller = None if out is None else out.status
        c.controller_error = "" if out is None else out.error
        c.rcm_error_m = math.nan if out is None else out.rcm_error_m
        ad_ok, ad_why = self.adapter.health()
        active = self.adapter.active
        c.adapter_ok = ad_ok or not active
        c.adapter_detail = ad_why
        allow = sv.evaluate(c)
        t3 = pc()
        stage["supervisor"] = (t3 - t2) / 1e3

        # 3. the command's instant, then the safety filter against what the robot runs then
        send_ns = int(self.clock())
        gap_ns = self._valid_until_ns - send_ns  # the previous command's validity left
        self._stop_reads = []
        stops = self._stops()
        # At rest when this arrives: the previous command expired, or the robot was stopped
        # since (the stall watchdog's stop, an e-stop) and nothing was written after it.
        from_rest = gap_ns < 0 or stops != self._stops_seen
        unsure = 0 <= gap_ns < HANDOFF_MARGIN_NS and not from_rest
        if from_rest:
            self.filter.reset()
        go = allow and out is not None
        if go and (inp.joint_state.age_s(send_ns) > self._js_timeout_s
                   or inp.keypoints.age_s(send_ns) > self._kp_timeout_s):
            # Fresh at the tick's time, stale at the command's instant (a slow tick): no
            # motion from inputs older than the watchdog allows; the next tick holds. Judged
            # before the hand-over margin: stale data is the cause to report.
            self.counters["stale_at_send"] += 1
            go = False
        if go and unsure:
            self.counters["expiry_stops"] += 1
            go = False
        if out is not None and out.trocar_in_base_m is not None:
            self.filter.set_trocar(out.trocar_in_base_m)  # the controller's adapted trocar
        if self._rcm_lin_ok and out is not None and out.rcm_linearization is not None \
                and q is not None:
            # The controller's RCM error at these joints: the filter's check needs no
            # kinematics when its remainder bound already proves the command within the limit.
            e_l, J_l, w_l = out.rcm_linearization
            self.filter.set_rcm_linearization(q, e_l, J_l, w_l)
        dt_cmd = (None if not self._uneven or self._last_send_ns is None
                  else (send_ns - self._last_send_ns) * 1e-9)
        def limited() -> Array:  # the safety filter's command, or its stop
            return (self.filter.apply(out.qd, q, dt_cmd) if go and out is not None
                    else self.filter.stop())

        cmd = limited()
        flags = self.filter.last_flags
        valid_until = send_ns + self.valid_for_ns
        t4 = pc()
        stage["filter"] = (t4 - t3) / 1e3

        # 4. adapter
        wrote = False
        if active:
            if self._stops() != stops and cmd.any():
                # The robot was stopped while this command was computed: ramp from rest.
                from_rest = True
                self.filter.reset()
                cmd = limited()
            self.adapter.write(cmd, valid_until)
            self._valid_until_ns = valid_until
            self._stops_seen = self._stops()
            wrote = True
        self.controller.note_applied(cmd, send_ns)
        self._last_send_ns = send_ns
        self.counters["commands"] += 1
        t5 = pc()
        stage["adapter"] = (t5 - t4) / 1e3
        if out is not None:
            for k, v in out.stage_us.items():
                self.times.add_us(k, v)
        for k in ("controller", "supervisor", "filter", "adapter"):
            self.times.add_us(k, stage[k])
        sv.note_cycle_done()
        res = TickResult(
            index=idx, now_ns=now_ns, send_ns=send_ns, valid_until_ns=valid_until, q_rad=q,
            output=out, allowed=allow, state=sv.state, reason=sv.reason, detail=sv.detail,
            command=cmd, wrote=wrote, from_rest=from_rest, late=late, stalled=stalled,
            adapter_ok=ad_ok, adapter_detail=ad_why, filter_flags=flags,
            transitions=tuple(self._tick_transitions), fov=fov, stage_us=stage)
        if self.recorder is not None:
            self._record_tick(res, active)
        return res

    def _offer_wrench(self, now_ns: int) -> None:
        """The trocar adaptation's force: the newest wrench while it is fresh (reused each tick
        until a newer one comes; a sensor slower than the loop integrates at the loop's rate),
        else None and why. A stale wrench does not stop the arm: the adapted point is held and
        the RCM rows keep the shaft on it (the RCM hold and fault limits still apply)."""
        mb = self.inputs.wrench
        timeout = self._wrench_timeout_s
        assert timeout is not None
        age = mb.age_s(now_ns)
        fresh = mb.latest is not None and age <= timeout
        if fresh:
            assert mb.latest is not None
            self.controller.on_wall_force(np.asarray(mb.latest.force_n, dtype=float))
            why = ""
        else:
            why = ("wrench never received" if mb.latest is None else
                   f"wrench stale: {age * 1e3:.0f} ms old (limit {timeout * 1e3:.0f} ms)")
            self.controller.on_wall_force(None, why)
        if fresh != self._wrench_fresh:
            if fresh:
                _log.info("trocar adaptation: wrench fresh, adapting")
            elif self._wrench_fresh is not None:
                _log.warning("trocar adaptation held: %s; the arm pivots about the last "
                             "adapted point", why)
            self._wrench_fresh = fresh

    def fail(self, now_ns: int, e: Exception, *, index: int | None = None,
             late: bool = False, stalled: bool = False) -> TickResult:
        """End the cycle at ``now_ns`` for the exception ``e``: zero velocity through
        :meth:`zero` (recorded with ``"Type: message"``), counted in ``cycle_errors``, told to
        the supervisor (:meth:`~lapctl.safety.Supervisor.note_cycle_error`) and logged at most
        once a second. Never raises.

        :meth:`run` calls it for an exception inside the tick; a runner calls it for one in its
        own part of the cycle (the daemon's polling and publishing). ``index``: the cycle's
        number (default: the next tick's). Returns the cycle's result (``error`` set). Called
        outside :meth:`run`, its transitions are reported again with the next tick's result.
        """
        idx = self._index if index is None else index
        err = f"{type(e).__name__}: {e}"
        with contextlib.suppress(Exception):
            self.counters["cycle_errors"] += 1
            self.last_error = err
        send_ns, valid_until, wrote = self.zero(now_ns, err)
        with contextlib.suppress(Exception):
            self.supervisor.note_cycle_error(now_ns, err)
        self._ratelog.log(logging.ERROR, "cycle", f"cycle error (zero velocity sent): {e!r}")
        sv = self.supervisor
        return TickResult(
            index=idx, now_ns=now_ns, send_ns=send_ns, valid_until_ns=valid_until, q_rad=None,
            output=None, allowed=False, state=sv.state, reason=sv.reason, detail=sv.detail,
            command=self._zero.copy(), wrote=wrote, from_rest=True, late=late, stalled=stalled,
            transitions=tuple(self._tick_transitions), error=err)

    def zero(self, now_ns: int, error: str = "") -> tuple[int, int, bool]:
        """Send zero velocity to the adapter (recorded, with ``error``: the exception that ended
        the tick, "" for a stop such as the shutdown's); never raises.

        Returns ``(send_ns, valid_until_ns, written)``.
        """
        try:
            send_ns = int(self.clock())
        except Exception:
            send_ns = now_ns
        valid_until = send_ns + self.valid_for_ns
        wrote = False
        with contextlib.suppress(Exception):
            self.filter.stop()
        try:
            if self.adapter.active:
                self.adapter.write(self._zero, valid_until)
                self._valid_until_ns = valid_until
                self._stops_seen = self._stops()
                wrote = True
        except Exception:
            self.adapter.stop()  # never raises
        with contextlib.suppress(Exception):
            self.controller.note_applied(self._zero, send_ns)
        if self.recorder is not None:
            with contextlib.suppress(Exception):
                msg: dict[str, object] = {
                    "cycle": self._index - 1, "qd": [0.0] * self.n,
                    "valid_until_ns": valid_until, "stamp_ns": send_ns, "zero": True}
                if error:
                    msg["error"] = error
                self._record("out/joint_velocity", send_ns, msg)
        return send_ns, valid_until, wrote

    def _stops(self) -> int:
        n = int(self._stop_count())
        self._stop_reads.append(n)
        return n

    # ------------------------------------------------------------------ recorder

    def _transition(self, t: Transition) -> None:
        self._tick_transitions.append(t)
        if self.recorder is not None:
            msg = state_message(self._index - 1, t.old.value, t.new.value, t.reason.value,
                                self.controller.strategy)
            msg["detail"] = t.detail
            self._record("state", t.stamp_ns, msg)
        if self.on_transition is not None:
            try:
                self.on_transition(t)
            except Exception as e:
                self._ratelog.log(logging.WARNING, "on_transition", f"transition hook: {e!r}")

    def _record(self, channel: str, stamp_ns: int, msg: Mapping[str, Any]) -> None:
        rec = self.recorder
        if rec is None:
            return
        try:
            rec.record(channel, stamp_ns, msg)
        except Exception as e:
            self.counters["recorder_errors"] += 1
            self._ratelog.log(logging.ERROR, "recorder", f"recorder failed: {e!r}")

    def _record_tick(self, r: TickResult, active: bool) -> None:
        """The ``out/joint_velocity`` and ``cycle`` records of one tick (see
        :mod:`lapctl.spine.records`): what a replay needs to run the same tick."""
        try:
            cmd = command_message(r.index, r.command, r.valid_until_ns)
            cmd["stamp_ns"] = r.send_ns
            self._record("out/joint_velocity", r.send_ns, cmd)
            extra: dict[str, object] = {
                "send_ns": r.send_ns, "late": r.late, "stalled": r.stalled,
                "adapter_ok": r.adapter_ok, "adapter_detail": r.adapter_detail,
                "adapter_active": active, "allowed": r.allowed, "from_rest": r.from_rest,
                "stepped": r.output is not None, "adapter_stops": list(self._stop_reads),
            }
            st, strat = r.state.value, self.controller.strategy
            if r.output is not None and r.q_rad is not None:
                msg = cycle_message(r.index, r.now_ns, r.q_rad, r.output, state=st,
                                    strategy=strat, qd_cmd_rad_s=r.command, extra=extra)
            else:
                msg = {"cycle": r.index, "now_ns": r.now_ns, "state": st, "strategy": strat,
                       "qd_cmd": [float(x) for x in r.command], **extra}
            self._record("cycle", r.now_ns, msg)
        except Exception as e:
            self.counters["recorder_errors"] += 1
            self._ratelog.log(logging.ERROR, "recorder", f"cycle record failed: {e!r}")


def _stops(adapter: AdapterPort) -> int:
    """How often the adapter was stopped or e-stopped (its ``counters``; 0 without them)."""
    c = getattr(adapter, "counters", None)
    if not isinstance(c, dict):
        return 0
    return int(c.get("stops", 0)) + int(c.get("estops", 0))


def _lifecycle(adapter: AdapterPort) -> str:
    lc = getattr(adapter, "lifecycle", None)
    return str(getattr(lc, "value", lc))


__all__ = ["Command", "Tick", "TickResult"]
