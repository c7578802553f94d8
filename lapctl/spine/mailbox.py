"""Latest-value mailboxes: each input key's newest valid message, stamped, with counters.

A mailbox never raises on a message. It refuses (and counts by reason) what does not decode, what
is stamped in the future beyond the tolerance, what is already stale on arrival, and what repeats
or goes back in ``seq``. A ``seq`` that goes back with a newer ``stamp_ns`` is a publisher
restart: accepted and counted as ``seq_reset``.
"""

from __future__ import annotations

import math
from typing import Any, Generic, TypeVar

from lapctl.wire.decode import Msg, Parser, unpack
from lapctl.wire.errors import WireDecodeError
from lapctl.wire.limits import WireLimits
from lapctl.wire.messages import Envelope

T = TypeVar("T")


class Mailbox(Generic[T]):
    """The newest accepted message of one key.

    ``stale_after_s``: a message older than this on arrival is refused (None: never stale).
    ``future_tolerance_s``: a ``stamp_ns`` later than ``now`` by more than this is refused.
    Ages use the sender's ``stamp_ns`` against the receiver's time.time_ns() (one clock on one
    machine; across machines the clocks must be synchronized, e.g. PTP or chrony).
    """

    __slots__ = (
        "_limits", "_parser", "counters", "future_tolerance_ns", "last_error", "last_raw",
        "latest", "name", "recv_ns", "rejected", "seq", "stale_after_ns", "stamp_ns",
    )

    def __init__(
        self,
        name: str,
        parser: Parser,
        limits: WireLimits,
        stale_after_s: float | None,
        future_tolerance_s: float,
    ) -> None:
        self.name = name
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
            "stale": 0, "future": 0,
        }
        self.rejected: dict[str, int] = {}

    def offer(self, payload: bytes | bytearray | memoryview, now_ns: int) -> Envelope[T] | None:
        """Decode and check ``payload`` received at ``now_ns``; the envelope if accepted."""
        c = self.counters
        c["received"] += 1
        self.last_raw = None
        try:
            msg = unpack(payload)
            env: Envelope[T] = self._parser(msg, self._limits)
        except WireDecodeError as e:
            self.rejected[e.reason.value] = self.rejected.get(e.reason.value, 0) + 1
            self.last_error = str(e)
            return None
        except Exception as e:  # a decoder bug must not take the loop down either
            self.rejected["internal"] = self.rejected.get("internal", 0) + 1
            self.last_error = f"decoder error {type(e).__name__}: {e}"
            return None
        self.last_raw = msg
        stamp = env.stamp_ns
        if stamp > now_ns + self.future_tolerance_ns:
            c["future"] += 1
            self.last_error = f"stamp {(stamp - now_ns) * 1e-6:.1f} ms in the future"
            return None
        if self.stale_after_ns is not None and now_ns - stamp > self.stale_after_ns:
            c["stale"] += 1
            self.last_error = f"stale on arrival ({(now_ns - stamp) * 1e-6:.1f} ms old)"
            return None
        if env.seq <= self.seq:
            if env.seq == self.seq and stamp == self.stamp_ns:
                c["duplicate"] += 1
                self.last_error = f"duplicate seq {env.seq}"
                return None
            if stamp > self.stamp_ns:  # the publisher restarted its count
                c["seq_reset"] += 1
            else:
                c["out_of_order"] += 1
                self.last_error = f"seq {env.seq} after {self.seq}"
                return None
        if self.latest is not None and env.seq > self.seq + 1 and stamp > self.stamp_ns:
            c["seq_gap"] += env.seq - self.seq - 1
        self.seq = env.seq
        self.stamp_ns = stamp
        self.recv_ns = now_ns
        self.latest = env.body
        c["accepted"] += 1
        return env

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

    def snapshot(self) -> dict[str, Any]:
        """Counters as plain data: ``received``, ``accepted``, ``rejected`` by reason, ..."""
        out: dict[str, Any] = dict(self.counters)
        out["rejected"] = dict(self.rejected)
        return out
