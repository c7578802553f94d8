"""The loop's side of the live view: a snapshot handed over at the view's rate, and log events.

:meth:`ViewFeed.offer` is called by the control loop every cycle. It returns at once unless a
snapshot is due (one per ``1 / rate_hz`` of the loop's clock); then it copies the command
((n,) floats) and stores one small frozen object by reference assignment, which is atomic under
the GIL: no lock, no queue, nothing the loop could wait on. The publisher thread reads the
latest snapshot; one it did not take in time is replaced, never queued. Events (supervisor
transitions) go to a bounded deque (append is atomic; the oldest is dropped when full).
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lapctl.controller.types import CycleOutput, KeypointFrame
from lapctl.safety.states import SupervisorState, Transition

Array = NDArray[np.float64]
EVENTS_MAX = 256


@dataclass(frozen=True, slots=True)
class ViewSnapshot:
    """One cycle as the view needs it; ``out`` and ``keypoints`` are shared, not copied (the loop
    makes new ones each cycle and never mutates them); ``qd_cmd`` [rad/s] (n,) is a copy."""

    now_ns: int                 # the loop's clock at the cycle (ns; simulated time in eval)
    cycle: int
    out: CycleOutput
    keypoints: KeypointFrame | None  # the latest camera frame (every instrument's point)
    qd_cmd: Array               # the command after the safety filter
    state: str                  # supervisor state
    strategy: str
    cycle_us: float             # the cycle's compute time
    period_error_us: float      # tick start minus its deadline


@dataclass(frozen=True, slots=True)
class LogEvent:
    """A line for the view's log channel (a supervisor transition, a start or stop)."""

    stamp_ns: int
    level: str                  # "info", "warning", "error"
    text: str


class ViewFeed:
    """Handover from the loop to the publisher thread; see the module docstring."""

    def __init__(self, rate_hz: float) -> None:
        self.period_ns = max(1, round(1e9 / rate_hz))
        self._next_ns: int | None = None
        self.latest: ViewSnapshot | None = None
        self.events: deque[LogEvent] = deque(maxlen=EVENTS_MAX)
        self.offered = 0
        self.wake = threading.Event()

    def due(self, now_ns: int) -> bool:
        """True when a snapshot is due at ``now_ns`` (then the next one is one period later)."""
        nxt = self._next_ns
        if nxt is not None and now_ns < nxt:
            return False
        # Keep the phase; after a gap (a pause, a clock jump) restart from now.
        self._next_ns = now_ns + self.period_ns if nxt is None or now_ns - nxt > self.period_ns \
            else nxt + self.period_ns
        return True

    def offer(self, now_ns: int, cycle: int, out: CycleOutput, keypoints: KeypointFrame | None,
              qd_cmd: Array, state: str, strategy: str, cycle_us: float,
              period_error_us: float) -> bool:
        """Hand over this cycle if a snapshot is due; True if it was taken. Never raises
        on well-typed input; never blocks."""
        if not self.due(now_ns):
            return False
        self.put(now_ns, cycle, out, keypoints, qd_cmd, state, strategy, cycle_us,
                 period_error_us)
        return True

    def put(self, now_ns: int, cycle: int, out: CycleOutput, keypoints: KeypointFrame | None,
            qd_cmd: Array, state: str, strategy: str, cycle_us: float,
            period_error_us: float) -> None:
        """Hand over this cycle (the caller checked :meth:`due`)."""
        self.latest = ViewSnapshot(now_ns, cycle, out, keypoints, np.array(qd_cmd, dtype=float),
                                   state, strategy, cycle_us, period_error_us)
        self.offered += 1
        self.wake.set()

    def transition(self, t: Transition, stamp_ns: int | None = None) -> None:
        """Queue a supervisor transition as a log line: ``active -> hold (reason): detail`` at
        level error (to fault, estop), warning (to hold) or info."""
        level = "error" if t.new in (SupervisorState.FAULT, SupervisorState.ESTOP) else (
            "warning" if t.new is SupervisorState.HOLD else "info")
        text = f"{t.old.value} -> {t.new.value} ({t.reason.value})"
        self.event(t.stamp_ns if stamp_ns is None else stamp_ns, level,
                   text + (f": {t.detail}" if t.detail else ""))

    def event(self, stamp_ns: int, level: str, text: str) -> None:
        """Queue a log line (bounded; the oldest goes when full)."""
        self.events.append(LogEvent(stamp_ns, level, text))
        self.wake.set()


__all__ = ["EVENTS_MAX", "LogEvent", "ViewFeed", "ViewSnapshot"]
