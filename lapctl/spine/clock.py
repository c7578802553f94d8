"""Fixed-rate clock with absolute deadlines (``next += period``), after vulp's SynchronousClock.

No drift (deadlines never move with the work done), no burst catch-up: a tick that starts a
whole period or more after its deadline skips the missed deadlines (counted) and runs once.
Times are ``time.monotonic_ns()``; the clock reports slack, lateness and the measured period.

Frame-aligned ticks (``frame_wait_s`` > 0 and an ``early`` event given to :meth:`wait`): a
tick may start up to ``frame_wait_s`` after its deadline, at once when the event is set (a
camera frame arrived; already set at the deadline: at the deadline). The deadlines do not move,
so there is still exactly one tick per period; the time between two ticks then lies between
``period - frame_wait_s`` and ``period + frame_wait_s``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol


class _Event(Protocol):
    """What :meth:`FixedRateClock.wait` needs of its ``early`` event (``threading.Event``)."""

    def is_set(self) -> bool: ...
    def wait(self, timeout: float | None = None) -> bool: ...
    def clear(self) -> None: ...


@dataclass
class ClockTick:
    """One tick of :class:`FixedRateClock` (the instance is reused; copy what you keep).

    ``index`` counts ticks run; ``start_ns`` when this tick started; ``deadline_ns`` the deadline
    it belongs to; ``late_ns`` = start - deadline (>= 0, the wake-up latency when on time);
    ``missed`` deadlines skipped before this tick (> 0 means late by more than one period);
    ``slack_ns`` = deadline - time when :meth:`FixedRateClock.wait` was called (the previous
    cycle's spare time, negative on an overrun); ``period_error_ns`` = measured period minus the
    nominal one (0 on the first tick).
    """

    index: int = -1
    start_ns: int = 0
    deadline_ns: int = 0
    late_ns: int = 0
    missed: int = 0
    slack_ns: int = 0
    period_error_ns: int = 0
    waited_ns: int = 0       # frame-aligned: the wait after the deadline for a frame (in late_ns)
    by_frame: bool = False   # frame-aligned: started by a frame's arrival

    @property
    def late(self) -> bool:
        """True when the tick started a whole period or more after its deadline."""
        return self.missed > 0


class FixedRateClock:
    """Waits for the next absolute deadline every ``period_s``.

    ``spin_s``: sleep until this long before the deadline, then busy-wait (tightens the wake-up on
    a kernel with coarse timers; costs CPU; 0 disables it).
    """

    def __init__(
        self,
        period_s: float,
        spin_s: float = 0.0,
        time_ns: Callable[[], int] = time.monotonic_ns,
        sleep: Callable[[float], None] = time.sleep,
        frame_wait_s: float = 0.0,
    ) -> None:
        if not period_s > 0:
            raise ValueError("period_s must be positive")
        self.period_ns = round(period_s * 1e9)
        self.spin_ns = int(spin_s * 1e9)
        self.frame_wait_ns = round(frame_wait_s * 1e9)
        if not 0 <= self.frame_wait_ns < self.period_ns:
            raise ValueError("frame_wait_s must be in [0, period)")
        self.by_frame = 0       # frame-aligned ticks started by a frame
        self._time_ns = time_ns
        self._sleep = sleep
        self._next_ns: int | None = None
        self._last_start_ns: int | None = None
        self.tick = ClockTick()
        self.skipped = 0        # deadlines skipped in total
        self.late_ticks = 0     # ticks that started more than one period late

    @property
    def next_deadline_ns(self) -> int | None:
        """The deadline the next :meth:`wait` returns at (None before :meth:`start`)."""
        return self._next_ns

    def start(self, now_ns: int | None = None) -> None:
        """Set the first deadline to now (the first :meth:`wait` returns at once)."""
        self._next_ns = self._time_ns() if now_ns is None else now_ns
        self._last_start_ns = None

    def wait(self, early: _Event | None = None) -> ClockTick:
        """Sleep until the next deadline (or skip missed ones) and return the tick started.

        ``early`` (with ``frame_wait_s`` > 0): then wait up to ``frame_wait_s`` more for it to
        be set, and clear it (see the module doc)."""
        if self._next_ns is None:
            self.start()
        deadline = self._next_ns
        assert deadline is not None
        period = self.period_ns
        now = self._time_ns()
        t = self.tick
        t.slack_ns = deadline - now
        missed = 0
        if now < deadline:
            rest = deadline - now - self.spin_ns
            if rest > 0:
                self._sleep(rest * 1e-9)
            now = self._time_ns()
            while now < deadline:
                now = self._time_ns()
        elif now - deadline >= period:
            missed = (now - deadline) // period
            deadline += missed * period
            self.skipped += missed
            self.late_ticks += 1
        waited = 0
        by_frame = False
        if early is not None and self.frame_wait_ns > 0 and missed == 0:
            by_frame = early.is_set()
            rest = deadline + self.frame_wait_ns - now
            if not by_frame and rest > 0:
                by_frame = early.wait(rest * 1e-9)
                now = self._time_ns()
                waited = max(now - deadline, 0)
            early.clear()
            self.by_frame += int(by_frame)
        t.waited_ns = waited
        t.by_frame = by_frame
        t.index += 1
        t.start_ns = now
        t.deadline_ns = deadline
        t.late_ns = now - deadline
        t.missed = missed
        last = self._last_start_ns
        t.period_error_ns = 0 if last is None else (now - last) - period
        self._last_start_ns = now
        self._next_ns = deadline + period
        return t

    def past_end(self, tick: ClockTick, end_ns: int) -> bool:
        """True when ``tick`` belongs to a deadline at or after ``end_ns`` (the end of a run
        of fixed length: not to be run). The deadlines its wait skipped at or after the end
        are then taken out of :attr:`skipped`, so every deadline before the end is either a
        tick run or counted skipped, exactly (a stall over the end skipped some past it)."""
        if tick.deadline_ns < end_ns:
            return False
        self.skipped -= min(tick.missed, (tick.deadline_ns - end_ns) // self.period_ns)
        return True
