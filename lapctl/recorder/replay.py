"""Re-run the shared tick on a recording and find where its commands differ from the recorded ones.

A recording is cut into the daemon's ticks (:func:`ticks`). In one tick the daemon records, in
this order: the inputs it received (``in/*``, stamped with the tick's ``now_ns``), ``ctl``
requests, ``state`` transitions, the command sent (``out/joint_velocity``), then the ``cycle``
message (see :mod:`lapctl.spine.records`). :class:`Replayer` runs a fresh
:class:`lapctl.spine.Tick` (the daemon's: mailboxes and decoders, requests, supervisor, safety
filter) over them: each tick's inputs and requests are applied in file order at their recorded
times, then ``Tick.run`` at the recorded ``now_ns`` with what the daemon read from outside and a
replay cannot recompute: the command's instant ``send_ns``, ``late``, ``stalled``, the adapter's
lifecycle and health, and the solve-time verdict (a solve the daemon found over budget is over
budget again). Everything else is recomputed, the supervisor's state included, and compared:

- ``controller``: the replayed ``step`` output against the recorded ``qd_ctrl``;
- ``command``: the replayed command against the recorded ``out/joint_velocity``;
- ``status`` and ``state``: the controller's status and the supervisor's state per tick.

A tick that ended in an exception (a zero command recorded without a ``cycle``) is replayed as
such: zero through the tick's zero path, counted by the supervisor as a cycle error.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass, field
from typing import Any

import msgpack
import numpy as np

from lapctl.config.models import LapctlConfig
from lapctl.controller.controller import Controller
from lapctl.spine import InProcessArm, Tick

from .schemas import CH_COMMAND, CH_CYCLE, CH_IN_PREFIX, CH_STATE

Record = tuple[str, int, Any]


@dataclass
class RecordedTick:
    """One daemon tick of a recording.

    ``events``: its ``in/*``, ``ctl`` and ``state`` records in file order; ``command``: the
    ``out/joint_velocity`` message (None if the tick sent none, e.g. after a cycle error);
    ``cycle``: the ``cycle`` message (None when the controller was not stepped).
    """

    index: int | None
    events: list[Record] = field(default_factory=list)
    command: dict[str, Any] | None = None
    command_stamp_ns: int = 0
    cycle: dict[str, Any] | None = None

    @property
    def stop(self) -> bool:
        """A zero command from the zero path without a cycle (a stop, or a failed tick)."""
        return self.cycle is None and self.command is not None and bool(self.command.get("zero"))

    @property
    def failed(self) -> bool:
        """A tick that ended in an exception: a zero-path command with its ``error``."""
        return self.stop and bool(self.command and self.command.get("error"))


def _cycle_index(msg: Any) -> int | None:
    if isinstance(msg, dict) and isinstance(msg.get("cycle"), int):
        return int(msg["cycle"])
    return None


_TICK_CHANNELS = frozenset((CH_COMMAND, CH_CYCLE, CH_STATE, "ctl"))


def ticks(records: Iterable[Record]) -> Iterator[RecordedTick]:
    """Group recorded messages into ticks (see the module docstring for the order).

    A ``cycle`` record belongs to the command just before it when their ``cycle`` indexes
    agree; a ``cycle`` with no command of its own is a tick whose command was lost (a cycle
    error). Records after the last command form a last tick without command or cycle.
    """
    cur = RecordedTick(None)
    waiting = False  # cur has its command: the next record may be its cycle
    for ch, stamp, msg in records:
        if not (ch in _TICK_CHANNELS or ch.startswith(CH_IN_PREFIX)):
            # Written from other threads (the live view's channels, the recorder's stats), so
            # they may fall between a command and its cycle: not part of any tick.
            continue
        if waiting:
            waiting = False
            if ch == CH_CYCLE and _cycle_index(msg) == cur.index:
                cur.cycle = msg
                yield cur
                cur = RecordedTick(None)
                continue
            yield cur
            cur = RecordedTick(None)
        if ch == CH_COMMAND and isinstance(msg, dict):
            cur.index = _cycle_index(msg)
            cur.command = msg
            cur.command_stamp_ns = stamp
            waiting = True
        elif ch == CH_CYCLE and isinstance(msg, dict):
            cur.index = _cycle_index(msg)
            cur.cycle = msg
            yield cur
            cur = RecordedTick(None)
        elif ch.startswith(CH_IN_PREFIX) or ch in (CH_STATE, "ctl"):
            cur.events.append((ch, stamp, msg))
    if waiting or cur.events or cur.cycle is not None:
        yield cur


@dataclass
class Divergence:
    """Largest difference between replayed and recorded joint velocity vectors [rad/s]."""

    tolerance_rad_s: float
    compared: int = 0
    max_abs_rad_s: float = 0.0
    max_at_cycle: int | None = None
    over_tolerance: int = 0
    first_cycle: int | None = None
    first_stamp_ns: int | None = None
    first_recorded: list[float] | None = None
    first_replayed: list[float] | None = None

    def add(self, cycle: int | None, stamp_ns: int, recorded: Any, replayed: np.ndarray) -> None:
        """Compare one cycle; a recorded vector of the wrong size or non-numeric counts as over."""
        self.compared += 1
        try:
            rec = np.asarray(recorded, dtype=float)
            d = float(np.max(np.abs(rec - replayed))) if rec.shape == replayed.shape else np.inf
        except (TypeError, ValueError):
            rec, d = np.full(replayed.shape, np.nan), np.inf
        if not np.isfinite(d):
            d = np.inf
        if d > self.max_abs_rad_s:
            self.max_abs_rad_s, self.max_at_cycle = d, cycle
        if d > self.tolerance_rad_s:
            self.over_tolerance += 1
            if self.first_cycle is None:
                self.first_cycle, self.first_stamp_ns = cycle, stamp_ns
                self.first_recorded = [float(x) for x in np.ravel(rec)]
                self.first_replayed = [float(x) for x in replayed]


@dataclass
class ReplayReport:
    """What :meth:`Replayer.run` found. ``diverged``: any cycle over the tolerance."""

    ticks: int = 0
    stepped: int = 0
    not_stepped: int = 0          # ticks where the controller was not stepped (no joint state)
    commands_without_cycle: int = 0
    cycles_without_command: int = 0
    cycles_failed: int = 0        # ticks that ended in an exception (zero sent)
    inputs_fed: int = 0
    inputs_refused: int = 0       # refused by the mailboxes again (stale, out of order, ...)
    strategy_switches: int = 0
    controller_resets: int = 0
    status_mismatches: int = 0
    first_status_mismatch: dict[str, Any] | None = None
    state_mismatches: int = 0
    first_state_mismatch: dict[str, Any] | None = None
    request_mismatches: int = 0   # requests answered otherwise than recorded
    first_stamp_ns: int | None = None
    controller: Divergence = field(default_factory=lambda: Divergence(1e-6))
    command: Divergence = field(default_factory=lambda: Divergence(1e-6))

    @property
    def diverged(self) -> bool:
        return (self.controller.over_tolerance > 0 or self.command.over_tolerance > 0
                or self.state_mismatches > 0)

    @property
    def compared(self) -> int:
        """Cycles compared (controller outputs and commands): 0 is never "the same"."""
        return self.controller.compared + self.command.compared

    @property
    def outcome(self) -> str:
        """``"different"``, ``"same"`` or ``"nothing_compared"``."""
        if self.diverged:
            return "different"
        return "same" if self.compared > 0 else "nothing_compared"

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["diverged"] = self.diverged
        d["compared"] = self.compared
        d["outcome"] = self.outcome
        return d


#: The channels a replay needs: the ticks' ``cycle`` records, and the inputs the controller
#: steps on (joint states; keypoints may be absent, a recording of a blind camera).
NEEDED_CHANNELS = (CH_CYCLE, "in/joint_state")


def missing_inputs(per_channel: dict[str, int]) -> str:
    """Why a recording with these message counts per channel cannot be replayed ("" when it
    can): it lacks the ticks' records or the joint states the controller steps on."""
    have = ", ".join(f"{ch} ({n})" for ch, n in sorted(per_channel.items())) or "none"
    if not per_channel.get(CH_CYCLE):
        return (f"no '{CH_CYCLE}' records of the daemon's ticks (JSON channels found: {have}), "
                "so there is nothing to re-run: a replay needs a file of the flight recorder "
                "([recorder] enabled = true) or of `lapctl eval --record` (an older eval "
                "recorded only the live view's channels)")
    if not per_channel.get("in/joint_state"):
        return (f"no 'in/joint_state' records (channels found: {have}): the controller was "
                "never stepped, so there is nothing to compare")
    return ""


class ReplayAdapter(InProcessArm):
    """The robot as the recording saw it: lifecycle and health from each tick's ``cycle``
    record (``adapter_active``, ``adapter_ok``, ``adapter_detail``); the last write is kept
    in ``last`` (command (n,) [rad/s], valid until [ns])."""

    name = "replay"

    def __init__(self, n: int) -> None:
        super().__init__(n)
        self.last: tuple[np.ndarray, int] = (np.zeros(n), 0)

    def set_recorded(self, active: bool, ok: bool, detail: str) -> None:
        self._active = active
        self.healthy = (ok, detail)

    def write(self, qd_rad_s: np.ndarray, valid_until_ns: int) -> None:
        super().write(qd_rad_s, valid_until_ns)
        self.last = (self.qd, self.valid_until_ns)


class Replayer:
    """Re-runs ``cfg``'s tick on recorded ticks; see the module docstring.

    ``solve_budget_s`` replaces ``controller.max_solve_time_s`` (None keeps it): a replay on a
    busy or slower machine must not fail solves the daemon finished in time; the daemon's own
    over-budget verdicts are replayed from the recording. ``controller_factory`` builds the
    controller (default: :func:`default_controller`).
    """

    def __init__(
        self,
        cfg: LapctlConfig,
        tolerance_rad_s: float = 1e-6,
        solve_budget_s: float | None = 10.0,
        controller_factory: Callable[[LapctlConfig], Any] | None = None,
    ) -> None:
        self.cfg = cfg
        ctrl_cfg = cfg
        if solve_budget_s is not None:
            ctrl_cfg = cfg.model_copy(update={"controller": cfg.controller.model_copy(
                update={"max_solve_time_s": float(solve_budget_s)})})
        self.ctrl = (controller_factory or default_controller)(ctrl_cfg)
        self._over_budget = False
        if hasattr(self.ctrl, "budget_verdict"):
            self.ctrl.budget_verdict = lambda _us: self._over_budget
        self.adapter = ReplayAdapter(cfg.robot.n_joints)
        self._send_ns = 0
        self._stop_reads: list[int] = []
        self._stops_last = 0
        self.spine = Tick(cfg, controller=self.ctrl, adapter=self.adapter,
                               clock=lambda: self._send_ns, stop_count=self._recorded_stops)
        self.report = ReplayReport(
            controller=Divergence(tolerance_rad_s), command=Divergence(tolerance_rad_s)
        )

    def _recorded_stops(self) -> int:
        """The robot's stop count as the daemon read it, in the order it read it this tick."""
        if self._stop_reads:
            self._stops_last = self._stop_reads.pop(0)
        return self._stops_last

    @property
    def filter(self) -> Any:
        """The replayed tick's safety filter."""
        return self.spine.filter

    def run(self, recorded_ticks: Iterable[RecordedTick]) -> ReplayReport:
        """Replay every tick; the report is also kept in ``self.report``."""
        for t in recorded_ticks:
            self.tick(t)
        return self.report

    def tick(self, t: RecordedTick) -> None:
        """Replay one tick: its inputs and requests in order, then the tick and the comparisons."""
        rep = self.report
        rep.ticks += 1
        for ch, stamp, msg in t.events:
            if rep.first_stamp_ns is None:
                rep.first_stamp_ns = stamp
            self._event(ch, stamp, msg)
        cyc, cmd = t.cycle, t.command
        if t.stop:
            assert cmd is not None
            err = str(cmd.get("error", ""))
            self.spine.zero(t.command_stamp_ns, err)
            if t.failed:
                rep.cycles_failed += 1
                self.spine.supervisor.note_cycle_error(t.command_stamp_ns, err)
            return
        if cyc is None or not isinstance(cyc.get("now_ns"), int):
            if cmd is not None:
                rep.commands_without_cycle += 1
            return
        if cmd is None:
            rep.cycles_without_command += 1
        if rep.first_stamp_ns is None:
            rep.first_stamp_ns = cyc["now_ns"]
        now_ns = int(cyc["now_ns"])
        # What the daemon read from outside (older recordings: the tick's time, not late, ...).
        send = cyc.get("send_ns")
        self._send_ns = int(send) if isinstance(send, int) else now_ns
        self.adapter.set_recorded(bool(cyc.get("adapter_active", True)),
                                  bool(cyc.get("adapter_ok", True)),
                                  str(cyc.get("adapter_detail", "")))
        self._over_budget = cyc.get("error") == "solve over budget"
        stops = cyc.get("adapter_stops")
        self._stop_reads = [int(x) for x in stops] if isinstance(stops, list) else []
        res = self.spine.run(now_ns, index=int(cyc.get("cycle", 0)),
                             late=bool(cyc.get("late", False)),
                             stalled=bool(cyc.get("stalled", False)))
        index = t.index
        out = res.output
        if out is None:
            rep.not_stepped += 1
        else:
            rep.stepped += 1
            if "qd_ctrl" in cyc:
                rep.controller.add(index, now_ns, cyc["qd_ctrl"], np.asarray(out.qd, dtype=float))
            rec_status = cyc.get("status")
            if rec_status is not None and rec_status != out.status.value:
                rep.status_mismatches += 1
                if rep.first_status_mismatch is None:
                    rep.first_status_mismatch = {
                        "cycle": index, "stamp_ns": now_ns, "recorded": rec_status,
                        "replayed": out.status.value, "error": out.error,
                    }
        if cmd is not None:
            rep.command.add(index, now_ns, cmd.get("qd"), res.command)
        rec_state = cyc.get("state")
        if isinstance(rec_state, str) and rec_state != res.state.value:
            rep.state_mismatches += 1
            if rep.first_state_mismatch is None:
                rep.first_state_mismatch = {"cycle": index, "stamp_ns": now_ns,
                                            "recorded": rec_state, "replayed": res.state.value}

    def _event(self, ch: str, stamp_ns: int, msg: Any) -> None:
        rep = self.report
        if ch == CH_STATE or not isinstance(msg, dict):
            return  # transitions are the replayed supervisor's own: compared per tick
        if ch == "ctl":
            cmd = msg.get("cmd")
            if not isinstance(cmd, str):
                return
            strategy = msg.get("strategy")
            strategy = strategy if isinstance(strategy, str) else None
            before, latched = self.ctrl.strategy, self.spine.supervisor.latched
            reply = self.spine.request(cmd, strategy, stamp_ns)
            if self.ctrl.strategy != before:
                rep.strategy_switches += 1
            if cmd == "reset" and reply.ok and latched:
                rep.controller_resets += 1
            if reply.ok != bool(msg.get("ok", reply.ok)):
                rep.request_mismatches += 1
            return
        if not ch.startswith(CH_IN_PREFIX) or ch not in self.spine.inputs.table:
            return
        try:
            payload = msgpack.packb(msg)
        except (TypeError, ValueError, OverflowError):
            rep.inputs_refused += 1
            return
        if self.spine.offer(ch, payload, stamp_ns) is None:
            rep.inputs_refused += 1
        else:
            rep.inputs_fed += 1


def default_controller(cfg: LapctlConfig) -> Controller:
    """The controller ``lapctl run`` builds for ``cfg``, GP offline samples included."""
    from lapctl.gp import load_offline_for

    return Controller(cfg, gp_offline=load_offline_for(cfg))


def format_report(rep: ReplayReport, t0_ns: int | None = None) -> str:
    """A few lines for people: counts, then each comparison's largest and first difference."""
    t0 = rep.first_stamp_ns if t0_ns is None else t0_ns

    def at(cycle: int | None, stamp: int | None) -> str:
        rel = "" if stamp is None or t0 is None else f", t = {(stamp - t0) * 1e-9:.3f} s"
        return f"cycle {cycle}{rel}"

    def vec(v: list[float] | None) -> str:
        return "-" if v is None else "[" + ", ".join(f"{x:+.6f}" for x in v) + "]"

    lines = [
        f"ticks      {rep.ticks}: {rep.stepped} stepped, {rep.not_stepped} without a step, "
        f"{rep.cycles_without_command} cycles without a command",
        f"inputs     {rep.inputs_fed} fed, {rep.inputs_refused} refused by the mailboxes; "
        f"{rep.strategy_switches} strategy switches, {rep.controller_resets} controller resets",
    ]
    for name, d in (("controller", rep.controller), ("command", rep.command)):
        line = (f"{name:<10} {d.compared} compared, max |diff| {d.max_abs_rad_s:.3e} rad/s"
                + (f" ({at(d.max_at_cycle, None)})" if d.max_at_cycle is not None else "")
                + f", {d.over_tolerance} over {d.tolerance_rad_s:g} rad/s")
        lines.append(line)
        if d.first_cycle is not None:
            lines.append(f"           first difference at {at(d.first_cycle, d.first_stamp_ns)}: "
                         f"recorded {vec(d.first_recorded)} replayed {vec(d.first_replayed)}")
    for name, count, m in (("status", rep.status_mismatches, rep.first_status_mismatch),
                           ("state", rep.state_mismatches, rep.first_state_mismatch)):
        lines.append(f"{name:<10} {count} cycles with another {name}"
                     + ("" if m is None else f" (first at {at(m['cycle'], m['stamp_ns'])}: "
                                             f"recorded {m['recorded']}, replayed "
                                             f"{m['replayed']})"))
    if rep.diverged:
        lines.append("result     DIFFERENT")
    elif rep.compared == 0:
        lines.append(f"result     NOTHING COMPARED: {rep.ticks} ticks, none with a controller "
                     "output or a command to compare (this is not a match)")
    else:
        lines.append(f"result     same commands ({rep.compared} comparisons)")
    return "\n".join(lines)
