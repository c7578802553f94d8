"""Admission of decoded messages (issue 11): size before decoding, stamps against the local clock,
ordering per publisher with re-synchronisation.

Nothing here trusts a number a sender chose to stay sane: a payload is measured before msgpack
sees it (:func:`check_size`); a stamp is judged against the receiver's clock, never only against
earlier stamps (:func:`check_stamp`), so a message stamped in 2262 or 1970 is refused on its
own; and :class:`SeqTracker` keeps one ordering per publisher and follows a stream that restarts
or jumps, so no single message, whatever its ``seq`` and ``stamp_ns``, can make later valid
messages be refused for longer than one message (property-tested in tests/wire).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from lapctl.wire.errors import RejectReason, WireDecodeError
from lapctl.wire.limits import MAX_PAYLOAD_BYTES


def check_size(payload: bytes | bytearray | memoryview, max_bytes: int = MAX_PAYLOAD_BYTES) -> None:
    """Refuse (``too_large``) a payload over ``max_bytes`` before anything decodes it."""
    n = len(payload)
    if n > max_bytes:
        raise WireDecodeError(RejectReason.TOO_LARGE,
                              f"payload of {n} bytes exceeds {max_bytes}")


def check_stamp(stamp_ns: int, now_ns: int, future_tolerance_ns: int,
                max_age_ns: int | None = None, what: str = "stamp_ns") -> None:
    """Refuse a stamp later than ``now_ns + future_tolerance_ns`` (``future``) or, with
    ``max_age_ns``, older than ``now_ns - max_age_ns`` (``stale``). Times in ns, one clock."""
    if stamp_ns > now_ns + future_tolerance_ns:
        ahead_s = (stamp_ns - now_ns) * 1e-9
        raise WireDecodeError(RejectReason.FUTURE, f"{what} is {ahead_s:.3g} s in the future "
                              f"(tolerance {future_tolerance_ns * 1e-9:g} s)")
    if max_age_ns is not None and now_ns - stamp_ns > max_age_ns:
        age_s = (now_ns - stamp_ns) * 1e-9
        raise WireDecodeError(RejectReason.STALE, f"{what} is {age_s:.3g} s old on arrival "
                              f"(at most {max_age_ns * 1e-9:g} s)")


class SeqVerdict(StrEnum):
    """What :meth:`SeqTracker.judge` made of one message."""

    FIRST = "first"              # first message of this publisher: accepted
    NEXT = "next"                # seq after the last one (possibly with a gap): accepted
    RESTART = "restart"          # seq went back with a newer stamp (publisher restart): accepted
    RESYNC = "resync"            # a refused stream confirmed itself: followed from now on
    DUPLICATE = "duplicate"      # the same seq and stamp again: refused
    OUT_OF_ORDER = "out_of_order"  # older than the last accepted: refused

    @property
    def accepted(self) -> bool:
        return self not in (SeqVerdict.DUPLICATE, SeqVerdict.OUT_OF_ORDER)


@dataclass
class _Stream:
    seq: int
    stamp_ns: int
    # The refused message that may be the start of a restarted stream.
    cand_seq: int = -1
    cand_stamp_ns: int = -1


@dataclass(frozen=True)
class SeqJudgement:
    """The verdict and the number of messages missing before this one (``gap``, NEXT only)."""

    verdict: SeqVerdict
    gap: int = 0


class SeqTracker:
    """Message ordering per publisher, for one key.

    A message is out of order when its ``seq`` and its ``stamp_ns`` are both not after the last
    accepted message of its publisher. A ``seq`` that goes back with a newer stamp is a restart
    (accepted). A refused message is remembered as a candidate: when the next message continues
    it (higher ``seq``, stamp not older), the publisher has evidently jumped or restarted with
    an older clock, and the tracker follows that stream (``RESYNC``). So one message with an
    absurd ``seq`` (or a stamp just inside the future tolerance) costs at most one later valid
    message. ``max_publishers`` bounds the memory; the oldest publisher is forgotten first.
    """

    def __init__(self, max_publishers: int = 16) -> None:
        self.max_publishers = max_publishers
        self._streams: dict[str, _Stream] = {}

    def judge(self, publisher: str, seq: int, stamp_ns: int) -> SeqJudgement:
        """Judge and record message ``(seq, stamp_ns)`` from ``publisher``."""
        st = self._streams.get(publisher)
        if st is None:
            if len(self._streams) >= self.max_publishers:
                self._streams.pop(next(iter(self._streams)))
            self._streams[publisher] = _Stream(seq, stamp_ns)
            return SeqJudgement(SeqVerdict.FIRST)
        if seq == st.seq and stamp_ns == st.stamp_ns:
            return SeqJudgement(SeqVerdict.DUPLICATE)
        if seq > st.seq:
            gap = seq - st.seq - 1
            st.seq, st.stamp_ns, st.cand_seq = seq, stamp_ns, -1
            return SeqJudgement(SeqVerdict.NEXT, gap)
        if stamp_ns > st.stamp_ns:
            st.seq, st.stamp_ns, st.cand_seq = seq, stamp_ns, -1
            return SeqJudgement(SeqVerdict.RESTART)
        # Refused, unless it continues the previously refused message.
        if st.cand_seq >= 0 and seq > st.cand_seq and stamp_ns >= st.cand_stamp_ns:
            st.seq, st.stamp_ns, st.cand_seq = seq, stamp_ns, -1
            return SeqJudgement(SeqVerdict.RESYNC)
        st.cand_seq, st.cand_stamp_ns = seq, stamp_ns
        return SeqJudgement(SeqVerdict.OUT_OF_ORDER)

    def last(self, publisher: str) -> tuple[int, int] | None:
        """``(seq, stamp_ns)`` of the last accepted message of ``publisher``."""
        st = self._streams.get(publisher)
        return None if st is None else (st.seq, st.stamp_ns)

    def clear(self) -> None:
        """Forget every publisher."""
        self._streams.clear()


__all__ = ["SeqJudgement", "SeqTracker", "SeqVerdict", "check_size", "check_stamp"]
