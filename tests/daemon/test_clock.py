"""Fixed-rate clock on a simulated time source: deadlines, skips, slack, period error."""

from __future__ import annotations

import itertools

import pytest

from lapctl.spine.clock import FixedRateClock

MS = 1_000_000


class FakeTime:
    """A monotonic clock the test moves; sleep advances it (plus a wake-up latency)."""

    def __init__(self, latency_ns: int = 0) -> None:
        self.now = 1_000 * MS
        self.latency_ns = latency_ns
        self.sleeps: list[float] = []

    def time_ns(self) -> int:
        return self.now

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.now += round(s * 1e9) + self.latency_ns


def test_absolute_deadlines_do_not_drift() -> None:
    ft = FakeTime(latency_ns=70_000)
    clk = FixedRateClock(0.01, time_ns=ft.time_ns, sleep=ft.sleep)
    clk.start()
    t0 = ft.now
    starts = []
    for _ in range(100):
        tick = clk.wait()
        starts.append(tick.start_ns)
        ft.now += 3 * MS  # the work of a cycle
    # Every tick starts latency after its own deadline: no accumulation.
    for i, s in enumerate(starts[1:], start=1):
        assert s == t0 + i * 10 * MS + 70_000
    assert clk.skipped == 0 and clk.late_ticks == 0
    assert clk.tick.period_error_ns == 0
    assert clk.tick.late_ns == 70_000
    assert clk.tick.slack_ns == 7 * MS - 70_000


def test_overrun_skips_missed_deadlines_without_burst() -> None:
    ft = FakeTime()
    clk = FixedRateClock(0.01, time_ns=ft.time_ns, sleep=ft.sleep)
    clk.start()
    t0 = ft.now
    clk.wait()                       # deadline t0
    ft.now += 35 * MS                # past deadlines t0+10, +20 and +30
    tick = clk.wait()
    assert tick.missed == 2 and tick.late  # runs once for t0+30; t0+10 and t0+20 skipped
    assert tick.deadline_ns == t0 + 30 * MS
    assert tick.start_ns == t0 + 35 * MS and tick.late_ns == 5 * MS
    assert tick.slack_ns == -25 * MS
    assert clk.skipped == 2 and clk.late_ticks == 1
    ft.now += 1 * MS
    tick = clk.wait()                # next deadline t0+40: a normal sleep, not a burst
    assert tick.missed == 0 and tick.start_ns == t0 + 40 * MS
    assert tick.period_error_ns == -5 * MS


def test_late_within_one_period_is_not_a_skip() -> None:
    ft = FakeTime()
    clk = FixedRateClock(0.01, time_ns=ft.time_ns, sleep=ft.sleep)
    clk.start()
    clk.wait()
    ft.now += 14 * MS
    tick = clk.wait()
    assert tick.missed == 0 and not tick.late and tick.late_ns == 4 * MS
    assert tick.period_error_ns == 4 * MS


def test_spin_sleeps_short_then_waits() -> None:
    ft = FakeTime()
    clk = FixedRateClock(0.01, spin_s=0.001, time_ns=ft.time_ns, sleep=ft.sleep)
    clk.start()
    clk.wait()
    ft.now += 2 * MS
    calls = {"n": 0}

    def busy_time() -> int:
        calls["n"] += 1
        ft.now += 100_000
        return ft.now

    clk._time_ns = busy_time  # the spin phase reads the clock repeatedly
    tick = clk.wait()
    assert ft.sleeps[-1] == pytest.approx(0.007 - 0.0001, abs=1e-9)
    assert tick.start_ns >= tick.deadline_ns
    assert calls["n"] > 3


def test_bad_period() -> None:
    with pytest.raises(ValueError):
        FixedRateClock(0.0)


class FakeFrames:
    """A frame-arrival event on :class:`FakeTime`: frames at given instants [ns]."""

    def __init__(self, ft: FakeTime, arrivals_ns: list[int]) -> None:
        self.ft = ft
        self.arrivals = sorted(arrivals_ns)
        self.seen = 0  # arrivals consumed by clear()

    def _pending(self) -> bool:
        return any(a <= self.ft.now for a in self.arrivals[self.seen:])

    def is_set(self) -> bool:
        return self._pending()

    def wait(self, timeout: float | None = None) -> bool:
        assert timeout is not None
        end = self.ft.now + round(timeout * 1e9)
        nxt = [a for a in self.arrivals[self.seen:] if a > self.ft.now]
        if self._pending():
            return True
        if nxt and nxt[0] <= end:
            self.ft.now = nxt[0]
            return True
        self.ft.now = end
        return False

    def clear(self) -> None:
        self.seen = sum(1 for a in self.arrivals if a <= self.ft.now)


def test_frame_aligned_ticks_start_at_a_frame_within_the_wait_and_keep_one_tick_a_period() -> None:
    ft = FakeTime()
    clk = FixedRateClock(0.01, time_ns=ft.time_ns, sleep=ft.sleep, frame_wait_s=0.006)
    t0 = ft.now
    # Frames at 30 Hz, the first 2 ms after the start.
    frames = FakeFrames(ft, [t0 + 2 * MS + round(k * 1e9 / 30) for k in range(30)])
    clk.start()
    starts, by_frame = [], []
    for _ in range(90):
        tick = clk.wait(frames)
        starts.append(tick.start_ns - t0)
        by_frame.append(tick.by_frame)
        assert tick.deadline_ns == t0 + tick.index * 10 * MS  # the deadlines do not move
        assert 0 <= tick.start_ns - tick.deadline_ns <= 6 * MS
        ft.now += 1 * MS  # work
    for i, s in enumerate(starts):
        d = i * 10 * MS
        arrivals = [a - t0 for a in frames.arrivals if d <= a - t0 <= d + 6 * MS]
        if arrivals:  # a frame inside the window starts the tick at that frame
            assert s == arrivals[0] and by_frame[i]
        elif i > 0 and any(starts[i - 1] < a - t0 < d for a in frames.arrivals):
            assert s == d and by_frame[i]  # one that came after the last tick: at the deadline
        else:
            assert s == d + 6 * MS and not by_frame[i]  # no frame: the latest start
    gaps = [b - a for a, b in itertools.pairwise(starts)]
    assert min(gaps) >= 4 * MS and max(gaps) <= 16 * MS
    # Every frame started exactly one tick (they are 33 ms apart: never two in one period).
    assert clk.by_frame == sum(by_frame) == sum(1 for a in frames.arrivals if a - t0 <= starts[-1])
    assert clk.skipped == 0


def test_frame_wait_must_be_below_the_period() -> None:
    with pytest.raises(ValueError):
        FixedRateClock(0.01, frame_wait_s=0.01)


@pytest.mark.parametrize("stall_ms", [0, 35, 75, 240])
@pytest.mark.parametrize("stall_before_end_ms", [5, 25, 60])
def test_a_run_of_fixed_length_accounts_every_period_before_its_end(
        stall_ms: int, stall_before_end_ms: int) -> None:
    """The daemon's ``--duration`` loop: every deadline before the end either ran a tick or is
    counted skipped, exactly, also when a stall runs over the end (its skipped deadlines past
    the end are not the run's)."""
    ft = FakeTime(latency_ns=50_000)
    clk = FixedRateClock(0.01, time_ns=ft.time_ns, sleep=ft.sleep)
    clk.start()
    t0 = ft.now
    end = t0 + 1_000 * MS  # 100 periods
    stall_at = end - stall_before_end_ms * MS
    ran = 0
    stalled = False
    while True:
        tick = clk.wait()
        if clk.past_end(tick, end):
            break
        ran += 1
        ft.now += 2 * MS
        if not stalled and ft.now >= stall_at:
            ft.now += stall_ms * MS
            stalled = True
    assert ran + clk.skipped == 100, (ran, clk.skipped)
    assert ran >= 100 - stall_ms // 10 - 1
