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

import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from lapctl.exceptions import LapctlError
from lapctl.messages import CtlReply, CtlRequest
from lapctl.security.audit import AuditLog, Caller, caller_from_links
from lapctl.wire.admit import check_size
from lapctl.wire.decode import decode_ctl_request
from lapctl.wire.encode import Sequencer, encode_ctl_reply

log = logging.getLogger("lapctl.ctl")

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

    An operator sends a handful of requests a minute; 10/s with a burst of 20 leaves a console
    and test scripts room for sequences (disable, strategy, enable, reset) and stops a flood
    at the door.
    """

    rate_per_s: float = 10.0
    burst: float = 20.0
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


class CtlGate:
    """The whole ``ctl`` path in front of the daemon's request handler, for one Zenoh queryable.

    :meth:`serve` takes up to ``budget`` queries from the queryable's ring and answers each:
    ``busy`` past the caller's rate, refused when the caller is not identified by a live link
    (no or a forged ``{node, zid}`` attachment), when it does not decode, or when it is a replay
    (:meth:`CtlGuard.admit_request`); else ``handle(request, now_ns)``. Accepted requests are
    always audited; refusals one line per (caller, reason) per second with the count of those
    left out (:class:`AuditThrottle`). Never raises.

    ``handle`` returns the :class:`lapctl.messages.CtlReply`; ``state()`` gives
    ``(state, strategy)`` for the replies to refused requests.
    """

    def __init__(self, session: Any, audit: AuditLog, handle: Callable[[CtlRequest, int], CtlReply],
                 state: Callable[[], tuple[str, str]], limits: GuardLimits | None = None,
                 require_identity: bool = True) -> None:
        self.session = session
        self.audit = audit
        self.handle = handle
        self.state = state
        self.guard = CtlGuard(limits)
        self.throttle = AuditThrottle(1.0)
        self.require_identity = require_identity
        self._seq = Sequencer()
        self.counters: dict[str, int] = {
            "requests": 0, "accepted": 0, "refused": 0, "busy": 0, "unidentified": 0,
            "invalid": 0, "replayed": 0, "audit_suppressed": 0,
        }

    # -- the Zenoh side
    def serve(self, queryable: Any, now_ns: int, budget: int) -> int:
        """Answer up to ``budget`` queries waiting in ``queryable``; how many were taken."""
        links: list[Any] | None = None
        n = 0
        while n < budget:
            try:
                query = queryable.try_recv()
            except Exception:
                return n
            if query is None:
                return n
            n += 1
            try:
                if links is None:  # once per tick, and only when a query came
                    try:
                        links = list(self.session.info.links())
                    except Exception:
                        links = []
                att = query.attachment
                caller = caller_from_links(None if att is None else att.to_bytes(), links)
                payload = query.payload
                reply = self.request(b"" if payload is None else payload.to_bytes(), now_ns,
                                     caller, from_link=True)
                query.reply(query.key_expr, encode_ctl_reply(reply, seq=self._seq(),
                                                             stamp_ns=time.time_ns()))
            except Exception as e:
                log.error("ctl reply failed: %r", e)
            finally:
                with contextlib.suppress(Exception):
                    query.drop()
        return n

    # -- the request itself
    def request(self, payload: bytes, now_ns: int, caller: Caller | None = None,
                from_link: bool = False) -> CtlReply:
        """The reply to one request ``payload`` from ``caller`` at ``now_ns``.

        ``from_link`` False (an in-process call, e.g. a test or the enable-at-start) skips the
        identity requirement; rate, decoding and replay apply to every request.
        """
        c = self.counters
        c["requests"] += 1
        key = caller_key(caller)
        state, strategy = self.state()
        if not self.guard.admit_rate(key, now_ns):
            c["busy"] += 1
            return self._refuse("<busy>", BUSY, "busy: too many requests from this caller, "
                                "retry later", caller, key, now_ns, state, strategy)
        try:
            check_size(payload)
            env = decode_ctl_request(payload)
        except LapctlError as e:
            c["invalid"] += 1
            return self._refuse("<invalid>", "invalid", f"bad request: {e}", caller, key, now_ns,
                                state, strategy)
        req = env.body
        # An estop is honoured from anyone, however old or repeated: stopping is always safe.
        if req.cmd == "estop":
            return self._accept(req, now_ns, caller)
        if from_link and self.require_identity and key == UNIDENTIFIED:
            c["unidentified"] += 1
            return self._refuse(req.cmd, "unidentified", "caller not identified: attach "
                                "{node, zid} of this session (lapctl ctl does)", caller, key,
                                now_ns, state, strategy)
        why = self.guard.admit_request(key, env.seq, env.stamp_ns, now_ns)
        if why is not None:
            c["replayed"] += 1
            return self._refuse(req.cmd, "replay", why, caller, key, now_ns, state, strategy)
        return self._accept(req, now_ns, caller)

    def _accept(self, req: CtlRequest, now_ns: int, caller: Caller | None) -> CtlReply:
        reply = self.handle(req, now_ns)
        self.counters["accepted" if reply.ok else "refused"] += 1
        self.audit.record(req.cmd, reply.ok, reply.state, reply.error, caller,
                          strategy=req.strategy, stamp_ns=now_ns)
        return reply

    def _refuse(self, cmd: str, reason: str, error: str, caller: Caller | None, key: str,
                now_ns: int, state: str, strategy: str) -> CtlReply:
        self.counters["refused"] += 1
        write, held = self.throttle.admit(f"{key}/{reason}", now_ns)
        if write:
            text = error if not held else f"{error} ({held} more like it since the last line)"
            self.audit.record(cmd, False, state, text, caller, stamp_ns=now_ns)
        else:
            self.counters["audit_suppressed"] += 1
        return CtlReply(False, state, error, strategy)

    def snapshot(self) -> dict[str, int]:
        """Counters for ``out/status``."""
        return dict(self.counters)


__all__ = ["BUSY", "UNIDENTIFIED", "AuditThrottle", "CtlGate", "CtlGuard", "GuardLimits",
           "caller_key"]
