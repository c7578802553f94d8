"""The ctl gate: rate per caller, replay window and seen seqs, bounded memory, audit throttle."""

from __future__ import annotations

from typing import Any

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
    """Whatever the order: the same request bytes (seq, stamp) are admitted at most once, a seq
    not again within the window of its first admission, and nothing older than the window or
    beyond the tolerance passes."""
    g = CtlGuard(GuardLimits(window_s=2.0, future_tolerance_s=0.05))
    now = T0
    admitted: dict[int, int] = {}  # seq -> stamp of its last admission
    seen: set[tuple[int, int]] = set()
    for seq, offset in reqs:
        now += S // 10
        stamp = now + offset
        if g.admit_request("op", seq, stamp, now) is None:
            assert now - 2 * S <= stamp <= now + S // 20
            assert (seq, stamp) not in seen
            assert seq not in admitted or stamp - admitted[seq] > 0
            assert seq not in admitted or now - 2 * S > admitted[seq]
            admitted[seq] = stamp
            seen.add((seq, stamp))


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


# --------------------------------------------------------------------------- the gate


class _Bytes:
    def __init__(self, b: bytes) -> None:
        self.b = b

    def to_bytes(self) -> bytes:
        return self.b


class _Query:
    def __init__(self, payload: bytes, attachment: bytes | None = None) -> None:
        self.payload = _Bytes(payload)
        self.attachment = None if attachment is None else _Bytes(attachment)
        self.key_expr = "lapctl/lap0/ctl"
        self.replies: list[bytes] = []
        self.dropped = False

    def reply(self, key: str, payload: bytes) -> None:
        self.replies.append(payload)

    def drop(self) -> None:
        self.dropped = True


class _Ring:
    def __init__(self, items: list[_Query]) -> None:
        self.items = list(items)

    def try_recv(self) -> _Query | None:
        return self.items.pop(0) if self.items else None


class _Link:
    def __init__(self, zid: str, role: str | None) -> None:
        self.zid, self.auth_identifier, self.dst = zid, role, f"tcp/127.0.0.1:{len(zid)}"


class _Info:
    def __init__(self, links: list[_Link]) -> None:
        self._links = links

    def links(self) -> list[_Link]:
        return self._links


class _Session:
    def __init__(self, links: list[_Link]) -> None:
        self.info = _Info(links)


def _gate(links: list[_Link]) -> tuple[Any, list[Any], Any]:
    from lapctl.messages import CtlReply
    from lapctl.security.audit import AuditLog
    from lapctl.security.ctlguard import CtlGate

    handled: list[Any] = []

    def handle(req: Any, now: int) -> CtlReply:
        handled.append(req)
        return CtlReply(True, "active", "", "visionsafe")

    audit = AuditLog(None)
    return CtlGate(_Session(links), audit, handle, lambda: ("active", "visionsafe")), handled, audit


def _att(zid: str) -> bytes:
    import msgpack

    return bytes(msgpack.packb({"node": "console", "zid": zid}))


def test_gate_answers_a_flood_busy_and_still_serves_the_operator() -> None:
    from lapctl.wire import decode_ctl_reply, encode_ctl_request

    gate, handled, audit = _gate([_Link("aa", "operator"), _Link("bb", None)])
    flood = [_Query(b"\xc1") for _ in range(200)]
    op = _Query(encode_ctl_request("enable", seq=7, stamp_ns=T0), _att("aa"))
    gate.serve(_Ring([*flood[:100], op, *flood[100:]]), T0, budget=500)
    assert [r.cmd for r in handled] == ["enable"]
    assert decode_ctl_reply(op.replies[0]).body.ok
    errors = [decode_ctl_reply(q.replies[0]).body.error for q in flood]
    assert sum(e.startswith("busy") for e in errors) == 200 - 20  # the burst decoded, refused
    assert sum(e.startswith("bad request") for e in errors) == 20
    assert all(q.dropped for q in flood)
    # The audit: the operator's request, and one line per (caller, reason) in that second.
    recs = audit.recent()
    assert [(r.cmd, r.ok) for r in recs] == [("<invalid>", False), ("<busy>", False),
                                             ("enable", True)]
    assert recs[2].caller["zid"] == "aa" and recs[2].caller["role"] == "operator"
    assert gate.counters["audit_suppressed"] == 198


def test_gate_refuses_unidentified_and_replayed_but_never_an_estop() -> None:
    from lapctl.wire import decode_ctl_reply, encode_ctl_request

    gate, handled, _ = _gate([_Link("aa", "operator")])
    enable = encode_ctl_request("enable", seq=1, stamp_ns=T0)

    def send(payload: bytes, att: bytes | None, now: int) -> Any:
        q = _Query(payload, att)
        gate.serve(_Ring([q]), now, budget=4)
        return decode_ctl_reply(q.replies[0]).body

    assert "not identified" in send(enable, None, T0).error              # no attachment
    assert "not identified" in send(enable, _att("forged"), T0).error    # no such link
    assert send(enable, _att("aa"), T0).ok
    assert "already used" in send(enable, _att("aa"), T0 + S // 10).error
    assert "replay window" in send(enable, _att("aa"), T0 + 5 * S).error
    old_estop = encode_ctl_request("estop", seq=1, stamp_ns=T0)
    assert send(old_estop, None, T0 + 60 * S).ok                         # always honoured
    assert [r.cmd for r in handled] == ["enable", "estop"]


def test_estop_input_acts_on_every_message() -> None:
    from lapctl.daemon.estop import EstopInput
    from lapctl.wire import encode_estop

    got: list[str] = []
    ei = EstopInput(0.01, lambda detail, now: got.append(detail))
    ei.offer(encode_estop("console1", "bleeding", seq=1, stamp_ns=T0 - 15 * 10**6), T0)
    ei.offer(b"\xc1 garbage", T0)
    ei.offer(b"x" * 100_000, T0)  # over the size cap: still an estop, never decoded
    assert got[0] == "estop key from console1: bleeding"
    assert all("undecodable" in g for g in got[1:]) and len(got) == 3
    snap = ei.snapshot()
    assert snap["received"] == 3 and snap["undecodable"] == 2
    assert snap["ticks_max"] == 2 and snap["latency_ms_max"] == 15.0
