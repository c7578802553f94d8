"""Admission functions of lapctl.wire.admit: size before decode, stamps against the local clock,
ordering per publisher that no single message can block."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lapctl.wire.admit import SeqTracker, SeqVerdict, check_size, check_stamp
from lapctl.wire.errors import RejectReason, WireDecodeError
from lapctl.wire.limits import INT63_MAX, UINT64_MAX

MS = 1_000_000
T0 = 1_700_000_000_000 * MS


def test_size_is_checked_before_decoding() -> None:
    check_size(b"x" * 100, 100)
    with pytest.raises(WireDecodeError) as e:
        check_size(memoryview(b"x" * 101), 100)
    assert e.value.reason is RejectReason.TOO_LARGE


@pytest.mark.parametrize(("stamp", "reason"), [
    (INT63_MAX, RejectReason.FUTURE),          # year 2262
    (T0 + 10_000 * MS, RejectReason.FUTURE),   # now + 10 s
    (T0 + 51 * MS, RejectReason.FUTURE),
    (0, RejectReason.STALE),                   # 1970
    (T0 - 201 * MS, RejectReason.STALE),
])
def test_stamps_judged_against_the_local_clock(stamp: int, reason: RejectReason) -> None:
    with pytest.raises(WireDecodeError) as e:
        check_stamp(stamp, T0, 50 * MS, 200 * MS)
    assert e.value.reason is reason


def test_stamps_inside_the_limits_pass() -> None:
    for stamp in (T0, T0 + 50 * MS, T0 - 200 * MS):
        check_stamp(stamp, T0, 50 * MS, 200 * MS)
    check_stamp(0, T0, 50 * MS, None)  # no age rule: only the future is judged


def test_restart_gap_duplicate_and_reorder() -> None:
    t = SeqTracker()
    assert t.judge("a", 10, T0).verdict is SeqVerdict.FIRST
    j = t.judge("a", 13, T0 + 1)
    assert j.verdict is SeqVerdict.NEXT and j.gap == 2
    assert t.judge("a", 13, T0 + 1).verdict is SeqVerdict.DUPLICATE
    assert t.judge("a", 12, T0).verdict is SeqVerdict.OUT_OF_ORDER  # late in transit
    assert t.judge("a", 14, T0 + 2).verdict is SeqVerdict.NEXT
    assert t.judge("a", 0, T0 + 3).verdict is SeqVerdict.RESTART    # publisher restarted
    # Another publisher has its own order.
    assert t.judge("b", 5, T0 - 100).verdict is SeqVerdict.FIRST


def test_poisoned_seq_costs_at_most_one_valid_message() -> None:
    t = SeqTracker()
    for i in range(5):
        assert t.judge("a", i, T0 + i * MS).verdict.accepted
    # seq 1e9 stamped just inside the future tolerance (what a vision node with a bad clock or
    # an attacker can send): the real stream loses one message, then is followed again.
    assert t.judge("a", 10**9, T0 + 40 * MS).verdict is SeqVerdict.NEXT
    assert t.judge("a", 5, T0 + 5 * MS).verdict is SeqVerdict.OUT_OF_ORDER
    assert t.judge("a", 6, T0 + 6 * MS).verdict is SeqVerdict.RESYNC
    assert all(t.judge("a", i, T0 + i * MS).verdict is SeqVerdict.NEXT for i in range(7, 20))


def test_publishers_are_bounded() -> None:
    t = SeqTracker(max_publishers=4)
    for i in range(100):
        t.judge(f"p{i}", 0, T0)
    assert len(t._streams) == 4 and t.last("p99") == (0, T0) and t.last("p0") is None


@settings(max_examples=500, deadline=None)
@given(
    n_before=st.integers(0, 20), n_after=st.integers(2, 30),
    start=st.integers(0, 2**40), step_ms=st.integers(1, 40),
    bad_seq=st.integers(0, UINT64_MAX), bad_stamp=st.integers(0, INT63_MAX),
)
def test_no_single_message_blocks_later_valid_ones(
    n_before: int, n_after: int, start: int, step_ms: int, bad_seq: int, bad_stamp: int
) -> None:
    """A valid stream (seq + 1, stamp + step) with one arbitrary message anywhere in it: at most
    one later valid message is refused, and every valid message after that is accepted."""
    t = SeqTracker()
    valid = [(start + i, T0 + i * step_ms * MS) for i in range(n_before + n_after)]
    for seq, stamp in valid[:n_before]:
        assert t.judge("a", seq, stamp).verdict.accepted
    t.judge("a", bad_seq, bad_stamp)
    refused = [i for i, (seq, stamp) in enumerate(valid[n_before:])
               if not t.judge("a", seq, stamp).verdict.accepted]
    assert refused in ([], [0])
