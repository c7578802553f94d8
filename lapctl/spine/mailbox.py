"""Latest-value mailboxes: each input key's newest valid message, stamped, with counters.

A mailbox never raises on a message. It refuses (and counts by reason, ``rejected``) what is too
large (measured before decoding), what does not decode, what is stamped in the future beyond the
tolerance (the envelope's ``stamp_ns`` and, for keypoints, the frame's capture stamp), what is
already stale on arrival, and what repeats or goes back in ``seq``. Ordering is per publisher and
follows a stream that restarts or jumps (:class:`lapctl.wire.admit.SeqTracker`): no single
message can make later valid ones be refused for more than one message (issue 11).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Generic, TypeVar

from lapctl.messages import Envelope
from lapctl.wire.admit import SeqTracker, SeqVerdict, check_size, check_stamp
from lapctl.wire.decode import Msg, Parser, unpack
from lapctl.wire.errors import RejectReason, WireDecodeError
from lapctl.wire.limits import WireLimits

T = TypeVar("T")

#: A seq jump larger than this is a resynchronisation, not that many lost messages.
MAX_COUNTED_GAP = 1000


class Mailbox(Generic[T]):
    """The newest accepted message of one key.

    ``stale_after_s``: a message older than this on arrival is refused (None: never stale).
    ``future_tolerance_s``: a ``stamp_ns`` later than ``now`` by more than this is refused.
    Ages use the sender's ``stamp_ns`` against the receiver's time.time_ns() (one clock on one
    machine; across machines the clocks must be synchronized, e.g. PTP or chrony).
    """

    __slots__ = (
        "_inner_stamp", "_limits", "_parser", "_seqs", "counters", "future_tolerance_ns",
        "last_error", "last_raw", "latest", "name", "recv_ns", "rejected", "seq",
        "stale_after_ns", "stamp_ns",
    )

    def __init__(
        self,
        name: str,
        parser: Parser,
        limits: WireLimits,
        stale_after_s: float | None,
        future_tolerance_s: float,
        inner_stamp: Callable[[Any], int] | None = None,
    ) -> None:
        """``inner_stamp(body)``: a second stamp in the body judged against the future
        tolerance too (the keypoint frame's capture stamp)."""
        self.name = name
        self._inner_stamp = inner_stamp
        self._seqs = SeqTracker()
        self._parser = parser
        self._limits = limits
        self.stale_after_ns = None if stale_after_s is None else int(stale_after_s * 1e9)
        self.future_tolerance_ns = int(future_tolerance_s * 1e9)
        self.latest: T | None = None
        self.seq = -1
        self.stamp_ns = 0
        self.recv_ns = 0
        self.last_error = ""
        self.last_raw: Msg | None = None
        self.counters: dict[str, int] = {
            "received": 0, "accepted": 0, "out_of_order": 0, "duplicate": 0, "seq_reset": 0,
            # Messages never seen here (lost in transit or overwritten in the ring before the
            # tick drained it), from gaps in the publisher's seq.
            "seq_gap": 0,
            # A publisher's seq jumped by more than MAX_COUNTED_GAP, or a refused stream
            # continued and was followed (resynchronised).
            "seq_resync": 0,
            "stale": 0, "future": 0,
            # Ticks that found this key's receive ring full: older messages may have been
            # overwritten unread (the runner counts them, :meth:`note_ring_full`; for a
            # sequenced stream the exact number lost is ``seq_gap``).
            "ring_full": 0,
        }
        self.rejected: dict[str, int] = {}

    def offer(self, payload: bytes | bytearray | memoryview, now_ns: int,
              publisher: str = "") -> Envelope[T] | None:
        """Decode and check ``payload`` received at ``now_ns`` from ``publisher`` (its id where
        the transport gives one, else one stream); the envelope if accepted."""
        c = self.counters
        c["received"] += 1
        self.last_raw = None
        try:
            check_size(payload)
            msg = unpack(payload)
            env: Envelope[T] = self._parser(msg, self._limits)
        except WireDecodeError as e:
            self._reject(e.reason.value, str(e))
            return None
        except Exception as e:  # a decoder bug must not take the loop down either
            self._reject("internal", f"decoder error {type(e).__name__}: {e}")
            return None
        self.last_raw = msg
        stamp = env.stamp_ns
        try:
            check_stamp(stamp, now_ns, self.future_tolerance_ns, self.stale_after_ns)
            if self._inner_stamp is not None:
                check_stamp(self._inner_stamp(env.body), now_ns, self.future_tolerance_ns,
                            None, "frame_stamp_ns")
        except WireDecodeError as e:
            c["future" if e.reason is RejectReason.FUTURE else "stale"] += 1
            self._reject(e.reason.value, str(e))
            return None
        j = self._seqs.judge(publisher, env.seq, stamp)
        v = j.verdict
        if v is SeqVerdict.DUPLICATE:
            c["duplicate"] += 1
            self.last_error = f"duplicate seq {env.seq}"
            return None
        if v is SeqVerdict.OUT_OF_ORDER:
            c["out_of_order"] += 1
            self.last_error = f"seq {env.seq} after {self.seq}"
            return None
        if v is SeqVerdict.RESTART:
            c["seq_reset"] += 1
        elif v is SeqVerdict.RESYNC or j.gap > MAX_COUNTED_GAP:
            c["seq_resync"] += 1
        elif j.gap:
            c["seq_gap"] += j.gap
        self.seq = env.seq
        self.stamp_ns = stamp
        self.recv_ns = now_ns
        self.latest = env.body
        c["accepted"] += 1
        return env

    def _reject(self, reason: str, error: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        self.last_error = error

    def note_ring_full(self) -> None:
        """A tick found this key's receive ring full (messages may have been overwritten)."""
        self.counters["ring_full"] += 1

    def age_s(self, now_ns: int) -> float:
        """Seconds since the newest accepted message was stamped; ``inf`` if none yet."""
        if self.latest is None:
            return math.inf
        return (now_ns - self.stamp_ns) * 1e-9

    def clear(self) -> None:
        """Forget the latest value (counters stay)."""
        self.latest = None
        self.seq = -1
        self.stamp_ns = 0
        self._seqs.clear()

    def snapshot(self) -> dict[str, Any]:
        """Counters as plain data: ``received``, ``accepted``, ``rejected`` by reason, ..."""
        out: dict[str, Any] = dict(self.counters)
        out["rejected"] = dict(self.rejected)
        out["last_seq"] = self.seq  # the newest accepted seq (-1: none yet)
        return out
