"""The ctl gate: rate per caller, replay window and seen seqs, bounded memory, audit throttle."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from lapctl.security.audit import Caller
from lapctl.security.ctlguard import UNIDENTIFIED, AuditThrottle, CtlGuard, GuardLimits, caller_key

S = 1_000_000_000
T0 = 1_700_000_000 * S


def test_caller_key_comes_from_a_live_link_only() -> None:
    assert caller_key(None) == UNIDENTIFIED
    assert caller_key(Caller(node="x", zid="ab", linked=False)) == UNIDENTIFIED  # forged zid
    assert caller_key(Caller(node="x", zid="ab", role="operator", linked=True)) == "operator/ab"
    assert caller_key(Caller(zid="ab", linked=True)) == "no-certificate/ab"


def test_rate_limit_per_caller_with_burst_and_refill() -> None:
    g = CtlGuard(GuardLimits(rate_per_s=5.0, burst=10.0))
    got = [g.admit_rate("flood", T0) for _ in range(1000)]
    assert sum(got) == 10 and g.counters["busy"] == 990
    # Another caller is not affected by the flood.
    assert all(g.admit_rate("operator/ab", T0) for _ in range(10))
    # Refill: 5 per second.
    assert sum(g.admit_rate("flood", T0 + S) for _ in range(100)) == 5
    assert sum(g.admit_rate("flood", T0 + 10 * S) for _ in range(100)) == 10  # capped at burst


def test_replay_window_and_seen_seq() -> None:
    g = CtlGuard(GuardLimits(window_s=2.0, future_tolerance_s=0.05))
    assert g.admit_request("op", 1, T0, T0) is None
    # The same bytes again at once: the seq was seen.
    assert "already used" in (g.admit_request("op", 1, T0, T0 + S // 10) or "")
    # ... and 5 s later: too old.
    assert "replay window" in (g.admit_request("op", 1, T0, T0 + 5 * S) or "")
    # A new request of the same caller passes; the same seq from another caller too.
    assert g.admit_request("op", 2, T0 + S, T0 + S) is None
    assert g.admit_request("other", 1, T0 + S, T0 + S) is None
    # Future beyond the tolerance.
    assert "future" in (g.admit_request("op", 3, T0 + 2 * S, T0 + S) or "")
    assert g.admit_request("op", 4, T0 + S + S // 50, T0 + S) is None  # 20 ms ahead: inside
    assert g.counters == {"busy": 0, "replayed": 1, "too_old": 1, "future": 1}


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 50), st.integers(-3 * S, 3 * S)), min_size=1,
                max_size=60))
def test_no_request_is_admitted_twice_within_the_window(reqs: list[tuple[int, int]]) -> None:
    """Whatever the order, a (caller, seq) is admitted at most once while it can pass the
    window, and nothing older than the window or beyond the tolerance passes."""
    g = CtlGuard(GuardLimits(window_s=2.0, future_tolerance_s=0.05))
    now = T0
    admitted: set[int] = set()
    for seq, offset in reqs:
        now += S // 10
        stamp = now + offset
        ok = g.admit_request("op", seq, stamp, now) is None
        if ok:
            assert now - 2 * S <= stamp <= now + S // 20
            assert seq not in admitted
            admitted.add(seq)


def test_memory_is_bounded() -> None:
    g = CtlGuard(GuardLimits(max_callers=8, max_seqs_per_caller=16, window_s=2.0))
    for i in range(1000):
        g.admit_rate(f"c{i}", T0 + i)
        g.admit_request("c999", i, T0 + i, T0 + i)
    assert len(g._callers) <= 8
    assert all(len(b.seen) <= 16 for b in g._callers.values())


def test_audit_throttle_one_per_key_per_interval_with_count() -> None:
    th = AuditThrottle(1.0)
    assert th.admit("flood/busy", T0) == (True, 0)
    assert [th.admit("flood/busy", T0 + i * S // 100)[0] for i in range(1, 100)] == [False] * 99
    assert th.admit("op/too_old", T0) == (True, 0)  # another key is independent
    assert th.admit("flood/busy", T0 + S) == (True, 99)
