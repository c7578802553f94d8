"""Fixed-rate clock with absolute deadlines (``next += period``), after vulp's SynchronousClock.

No drift (deadlines never move with the work done), no burst catch-up: a tick that starts a
whole period or more after its deadline skips the missed deadlines (counted) and runs once.
Times are ``time.monotonic_ns()``; the clock reports slack, lateness and the measured period.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass


@dataclass
class Tick:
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
    ) -> None:
        if not period_s > 0:
            raise ValueError("period_s must be positive")
        self.period_ns = round(period_s * 1e9)
        self.spin_ns = int(spin_s * 1e9)
        self._time_ns = time_ns
        self._sleep = sleep
        self._next_ns: int | None = None
        self._last_start_ns: int | None = None
        self.tick = Tick()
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

    def wait(self) -> Tick:
        """Sleep until the next deadline (or skip missed ones) and return the tick started."""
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
