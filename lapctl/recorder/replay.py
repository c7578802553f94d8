"""Re-run the controller on a recording and find where its commands differ from the recorded ones.

A recording is cut into the daemon's ticks (:func:`ticks`). In one tick the daemon records, in
this order: the inputs it received (``in/*``, stamped with the tick's ``now_ns``), ``ctl``
requests and ``state`` transitions, the command sent (``out/joint_velocity``), then the
``cycle`` message (``q`` and ``now_ns`` given to ``Controller.step``, its output ``qd_ctrl``,
the supervisor state after the cycle). :class:`Replayer` feeds each tick's inputs through the
daemon's own mailboxes and decoders (:class:`lapctl.daemon.mailbox.Mailbox`, the schema v1
parsers) at the recorded times, so it accepts and refuses exactly what the daemon did; it applies
the recorded strategy switches and controller resets, steps a fresh
:class:`lapctl.controller.Controller` at the recorded ``q`` and ``now_ns``, passes the result
through the same :class:`lapctl.safety.SafetyFilter` when the recorded state was ``active`` (the
supervisor lets the command through only then) and compares:

- ``controller``: the replayed ``step`` output against the recorded ``qd_ctrl``;
- ``command``: the replayed command against the recorded ``out/joint_velocity``.

The controller is then told the recorded command (``note_applied``), so the replay stays
anchored to what the arm really received and one difference does not snowball through the GP
samples. Differences in ``status`` (ok, inactive, view_lost, solve_failed) are counted too: a
solve over its time budget on a slower machine shows up there.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass, field
from typing import Any

import msgpack
import numpy as np

from lapctl.config.models import LapctlConfig
from lapctl.controller.controller import Controller
from lapctl.daemon.mailbox import Mailbox
from lapctl.safety.filter import SafetyFilter
from lapctl.wire.decode import (
    parse_deadman,
    parse_instruments,
    parse_joint_state,
    parse_keypoints,
    parse_target,
)
from lapctl.wire.limits import WireLimits

from .schemas import CH_COMMAND, CH_CYCLE, CH_IN_PREFIX, CH_STATE

Record = tuple[str, int, Any]
_LATCHED = ("fault", "estop")


@dataclass
class Tick:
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


def _cycle_index(msg: Any) -> int | None:
    if isinstance(msg, dict) and isinstance(msg.get("cycle"), int):
        return int(msg["cycle"])
    return None


_TICK_CHANNELS = frozenset((CH_COMMAND, CH_CYCLE, CH_STATE, "ctl"))


def ticks(records: Iterable[Record]) -> Iterator[Tick]:
    """Group recorded messages into ticks (see the module docstring for the order).

    A ``cycle`` record belongs to the command just before it when their ``cycle`` indexes
    agree; a ``cycle`` with no command of its own is a tick whose command was lost (a cycle
    error). Records after the last command form a last tick without command or cycle.
    """
    cur = Tick(None)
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
                cur = Tick(None)
                continue
            yield cur
            cur = Tick(None)
        if ch == CH_COMMAND and isinstance(msg, dict):
            cur.index = _cycle_index(msg)
            cur.command = msg
            cur.command_stamp_ns = stamp
            waiting = True
        elif ch == CH_CYCLE and isinstance(msg, dict):
            cur.index = _cycle_index(msg)
            cur.cycle = msg
            yield cur
            cur = Tick(None)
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
    not_stepped: int = 0          # ticks where the daemon did not step the controller
    commands_without_cycle: int = 0
    cycles_without_command: int = 0
    inputs_fed: int = 0
    inputs_refused: int = 0       # refused by the mailboxes again (stale, out of order, ...)
    strategy_switches: int = 0
    controller_resets: int = 0
    status_mismatches: int = 0
    first_status_mismatch: dict[str, Any] | None = None
    first_stamp_ns: int | None = None
    controller: Divergence = field(default_factory=lambda: Divergence(1e-6))
    command: Divergence = field(default_factory=lambda: Divergence(1e-6))

    @property
    def diverged(self) -> bool:
        return self.controller.over_tolerance > 0 or self.command.over_tolerance > 0

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["diverged"] = self.diverged
        return d


class Replayer:
    """Re-runs ``cfg``'s controller on recorded ticks; see the module docstring.

    ``solve_budget_s`` replaces ``controller.max_solve_time_s`` (None keeps it): the budget
    guards the live loop, and a replay on a busy or slower machine should not fail solves the
    daemon finished in time. A solve that was over budget in the recording then shows as a
    status difference (recorded solve_failed, replayed ok) with its command difference.
    ``controller_factory`` builds the controller (default: :func:`default_controller`).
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
        wd = cfg.watchdog
        period_s = 1.0 / cfg.loop.rate_hz
        self.filter = SafetyFilter.for_config(cfg, period_s, lookahead_s=wd.command_valid_for_s)
        self.report = ReplayReport(
            controller=Divergence(tolerance_rad_s), command=Divergence(tolerance_rad_s)
        )
        self.state = "idle"
        lim = WireLimits.from_config(cfg)
        tol = wd.future_stamp_tolerance_s
        ctl = self.ctrl
        # The daemon's input table (lapctl.daemon.node.Daemon): key, mailbox, consumer.
        self._inputs: dict[str, tuple[Mailbox[Any], Callable[[Any, int], None] | None]] = {
            "in/keypoints": (Mailbox("keypoints", parse_keypoints, lim, wd.keypoint_timeout_s, tol),
                             lambda env, now: ctl.on_keypoints(env.body, now)),
            "in/joint_state": (Mailbox("joint_state", parse_joint_state, lim,
                                       wd.joint_state_timeout_s, tol), None),
            "in/instruments": (Mailbox("instruments", parse_instruments, lim,
                                       wd.keypoint_timeout_s, tol),
                               lambda env, now: ctl.on_instruments(env.body.tips)),
            "in/target": (Mailbox("target", parse_target, lim, None, tol),
                          lambda env, now: ctl.on_target(env.body)),
            "in/deadman": (Mailbox("deadman", parse_deadman, lim, wd.deadman_timeout_s, tol),
                           None),
        }

    def run(self, recorded_ticks: Iterable[Tick]) -> ReplayReport:
        """Replay every tick; the report is also kept in ``self.report``."""
        for t in recorded_ticks:
            self.tick(t)
        return self.report

    def tick(self, t: Tick) -> None:
        """Replay one tick: its events in order, then the step and the comparisons."""
        rep = self.report
        rep.ticks += 1
        for ch, stamp, msg in t.events:
            if rep.first_stamp_ns is None:
                rep.first_stamp_ns = stamp
            self._event(ch, stamp, msg)
        cyc, cmd = t.cycle, t.command
        if cyc is not None and cmd is None:
            rep.cycles_without_command += 1
        if cmd is not None and cyc is None:
            rep.commands_without_cycle += 1
        stepped = (
            cyc is not None and cmd is not None and "qd_ctrl" in cyc and "q" in cyc
            and isinstance(cyc.get("now_ns"), int)
        )
        if not stepped:
            if cmd is not None:
                rep.not_stepped += 1
                self.filter.stop()
                self.ctrl.note_applied(_vector(cmd.get("qd"), self.ctrl.n), t.command_stamp_ns)
            return
        assert cyc is not None and cmd is not None
        if rep.first_stamp_ns is None:
            rep.first_stamp_ns = cyc["now_ns"]
        strategy = cyc.get("strategy")
        if isinstance(strategy, str) and strategy and strategy != self.ctrl.strategy:
            self.ctrl.set_strategy(strategy)
            rep.strategy_switches += 1
        now_ns = int(cyc["now_ns"])
        q = _vector(cyc["q"], self.ctrl.n)
        out = self.ctrl.step(q, now_ns)
        rep.stepped += 1
        state = cyc.get("state", self.state)
        self.state = state
        replayed_cmd = self.filter.apply(out.qd, q) if state == "active" else self.filter.stop()
        index = t.index
        rep.controller.add(index, now_ns, cyc["qd_ctrl"], np.asarray(out.qd, dtype=float))
        rep.command.add(index, now_ns, cmd.get("qd"), replayed_cmd)
        rec_status = cyc.get("status")
        if rec_status is not None and rec_status != out.status.value:
            rep.status_mismatches += 1
            if rep.first_status_mismatch is None:
                rep.first_status_mismatch = {
                    "cycle": index, "stamp_ns": now_ns, "recorded": rec_status,
                    "replayed": out.status.value, "error": out.error,
                }
        self.ctrl.note_applied(_vector(cmd.get("qd"), self.ctrl.n), now_ns)

    def _event(self, ch: str, stamp_ns: int, msg: Any) -> None:
        rep = self.report
        if ch == CH_STATE and isinstance(msg, dict):
            new, old = msg.get("to"), msg.get("from")
            if msg.get("reason") == "reset" and old in _LATCHED:
                # The daemon resets controller and filter when a reset clears a latched state.
                self.ctrl.reset()
                self.filter.reset()
                rep.controller_resets += 1
            if isinstance(new, str):
                self.state = new
            return
        if ch == "ctl" and isinstance(msg, dict):
            if msg.get("cmd") == "estop":
                self.filter.stop()
            name = msg.get("strategy")
            if (msg.get("cmd") in ("set_strategy", "strategy") and msg.get("ok")
                    and isinstance(name, str) and name != self.ctrl.strategy):
                self.ctrl.set_strategy(name)
                rep.strategy_switches += 1
            return
        entry = self._inputs.get(ch)
        if entry is None or not isinstance(msg, dict):
            return
        mb, consume = entry
        try:
            payload = msgpack.packb(msg)
        except (TypeError, ValueError, OverflowError):
            rep.inputs_refused += 1
            return
        env = mb.offer(payload, stamp_ns)
        if env is None:
            rep.inputs_refused += 1
            return
        rep.inputs_fed += 1
        if consume is not None:
            consume(env, stamp_ns)


def _vector(x: Any, n: int) -> np.ndarray:
    """``x`` as a float vector of ``n`` entries; zeros when it is not one."""
    try:
        v = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        return np.zeros(n)
    return v if v.shape == (n,) else np.zeros(n)


def default_controller(cfg: LapctlConfig) -> Controller:
    """The controller ``lapctl run`` builds for ``cfg``, GP offline samples included."""
    from lapctl.daemon.app import load_gp_offline

    return Controller(cfg, gp_offline=load_gp_offline(cfg))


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
    m = rep.first_status_mismatch
    lines.append(f"status     {rep.status_mismatches} cycles with another status"
                 + ("" if m is None else f" (first at {at(m['cycle'], m['stamp_ns'])}: recorded "
                                         f"{m['recorded']}, replayed {m['replayed']})"))
    lines.append("result     " + ("DIFFERENT" if rep.diverged else "same commands"))
    return "\n".join(lines)
