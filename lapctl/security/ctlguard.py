"""The gate in front of the ``ctl`` queryable (issue 11): rate per caller, no replay, and a
bounded audit of refusals.

Order of the checks for one query, cheapest first, before its payload is decoded:

1. :meth:`CtlGuard.admit_rate`: a token bucket per caller (``rate_per_s``, ``burst``); the
   excess is answered ``busy`` at once, so a flood costs one reply each and never the loop.
2. the request is decoded (size checked first);
3. :meth:`CtlGuard.admit_request`: the request's ``stamp_ns`` must lie within ``window_s`` of the
   daemon's clock (and not beyond the future tolerance), and its ``seq`` must not have been seen
   from that caller within the window. The bytes of an ``enable`` sent again 5 s later are
   refused (too old); sent again at once, refused (seen seq).

A caller is keyed by what the link says (:func:`caller_key`): the Zenoh id of a live link it
claims, with that link's certificate role; a caller whose claim matches no live link shares one
``unidentified`` bucket with every other such caller.

:class:`AuditThrottle` keeps the audit and the log bounded under a flood: the first refusal per
(caller, reason) per ``interval_s`` is written, the rest counted and reported with the next one.
Accepted requests are always written.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lapctl.security.audit import Caller

BUSY = "busy"
UNIDENTIFIED = "unidentified"


def caller_key(caller: Caller | None) -> str:
    """The rate-limit and replay key of ``caller``: ``<role>/<zid>`` of a live link, else
    ``unidentified``."""
    if caller is None or not caller.linked or caller.zid is None:
        return UNIDENTIFIED
    return f"{caller.role or 'no-certificate'}/{caller.zid}"


@dataclass(frozen=True)
class GuardLimits:
    """Per-caller rate [requests/s] and burst, the replay window [s], the future tolerance [s].

    An operator sends a handful of requests a minute; 5/s with a burst of 10 leaves a console
    room for scripted sequences (disable, strategy, enable) and stops a flood at the door.
    """

    rate_per_s: float = 5.0
    burst: float = 10.0
    window_s: float = 2.0
    future_tolerance_s: float = 0.05
    max_callers: int = 64
    max_seqs_per_caller: int = 256


@dataclass
class _Bucket:
    tokens: float
    t_ns: int
    # seq -> stamp_ns of the requests accepted within the window.
    seen: dict[int, int] = field(default_factory=dict)


class CtlGuard:
    """Rate limit and replay protection of ``ctl`` requests, per caller. Not thread-safe: the
    daemon's loop thread is its only user. Memory is bounded by ``max_callers`` and
    ``max_seqs_per_caller``."""

    def __init__(self, limits: GuardLimits | None = None) -> None:
        self.limits = limits or GuardLimits()
        self._callers: dict[str, _Bucket] = {}
        self.counters: dict[str, int] = {"busy": 0, "replayed": 0, "too_old": 0, "future": 0}

    def _bucket(self, key: str, now_ns: int) -> _Bucket:
        b = self._callers.get(key)
        if b is None:
            if len(self._callers) >= self.limits.max_callers:
                # Forget the caller idle longest (an unidentified flood keeps one key).
                oldest = min(self._callers, key=lambda k: self._callers[k].t_ns)
                del self._callers[oldest]
            b = self._callers[key] = _Bucket(self.limits.burst, now_ns)
        return b

    def admit_rate(self, key: str, now_ns: int) -> bool:
        """Take one token from ``key``'s bucket at ``now_ns``; False: answer ``busy``."""
        lim = self.limits
        b = self._bucket(key, now_ns)
        dt_s = max(0, now_ns - b.t_ns) * 1e-9
        b.tokens = min(lim.burst, b.tokens + dt_s * lim.rate_per_s)
        b.t_ns = max(b.t_ns, now_ns)
        if b.tokens < 1.0:
            self.counters["busy"] += 1
            return False
        b.tokens -= 1.0
        return True

    def admit_request(self, key: str, seq: int, stamp_ns: int, now_ns: int) -> str | None:
        """None if request ``(seq, stamp_ns)`` of ``key`` is fresh and new (then it is recorded);
        else why it is refused."""
        lim = self.limits
        window_ns = int(lim.window_s * 1e9)
        if stamp_ns > now_ns + int(lim.future_tolerance_s * 1e9):
            self.counters["future"] += 1
            return (f"request stamped {(stamp_ns - now_ns) * 1e-9:.3g} s in the future "
                    "(clocks not synchronized?)")
        if now_ns - stamp_ns > window_ns:
            self.counters["too_old"] += 1
            return (f"request stamped {(now_ns - stamp_ns) * 1e-9:.3g} s ago, beyond the "
                    f"{lim.window_s:g} s replay window")
        b = self._bucket(key, now_ns)
        seen = b.seen
        if seq in seen:
            self.counters["replayed"] += 1
            return f"seq {seq} was already used by this caller (replayed request)"
        # Forget what the window has already made too old to be replayed.
        horizon = now_ns - window_ns
        for s in [s for s, t in seen.items() if t < horizon]:
            del seen[s]
        if len(seen) >= lim.max_seqs_per_caller:
            del seen[min(seen, key=seen.__getitem__)]
        seen[seq] = stamp_ns
        return None


class AuditThrottle:
    """Which refusals to write: the first per key per ``interval_s``, with the count of those
    left out since the last one written."""

    def __init__(self, interval_s: float = 1.0, max_keys: int = 256) -> None:
        self.interval_ns = int(interval_s * 1e9)
        self.max_keys = max_keys
        self._last: dict[str, int] = {}
        self._held: dict[str, int] = {}

    def admit(self, key: str, now_ns: int) -> tuple[bool, int]:
        """``(write it, how many were left out before it)``."""
        last = self._last.get(key)
        if last is not None and now_ns - last < self.interval_ns:
            self._held[key] = self._held.get(key, 0) + 1
            return False, 0
        if last is None and len(self._last) >= self.max_keys:
            oldest = min(self._last, key=self._last.__getitem__)
            del self._last[oldest]
            self._held.pop(oldest, None)
        self._last[key] = now_ns
        return True, self._held.pop(key, 0)


__all__ = ["BUSY", "UNIDENTIFIED", "AuditThrottle", "CtlGuard", "GuardLimits", "caller_key"]
