"""The daemon's subscriber of the ``estop`` key, read first in every tick (issue 11).

Transport glue (the subscriber, the size check, the decoder): what it acts on is the tick's
``estop`` request (:meth:`lapctl.spine.Tick.request`), recorded like any request, so a replay
reproduces it without this module. The estop has its own key apart from the ``ctl`` queryable,
so a flood of ``ctl`` queries can neither delay nor drop it. Every message on the key stops: one that does not decode too
(fail-safe; with access control only operator consoles and the controller may publish there).
Stamps are not judged (an old or repeated estop still stops); they give the latency figures.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from lapctl.exceptions import LapctlError
from lapctl.wire.admit import check_size
from lapctl.wire.decode import decode_estop

#: At most this many estop messages are taken per tick (the ring holds as many).
ESTOP_RING = 16


class EstopInput:
    """Drains the estop subscriber and calls ``on_estop(detail, now_ns)`` for each message.

    Counters: ``received``, ``undecodable``, ``ticks_max`` (ticks between the message's stamp
    and the tick that acted on it, rounded up; same-host clocks) and ``latency_ms_max``.
    """

    def __init__(self, period_s: float, on_estop: Callable[[str, int], None]) -> None:
        self.period_ns = int(period_s * 1e9)
        self.on_estop = on_estop
        self.counters: dict[str, float] = {
            "received": 0, "undecodable": 0, "ticks_max": 0, "latency_ms_max": 0.0,
        }

    def offer(self, payload: bytes, now_ns: int) -> None:
        """One message on the estop key at ``now_ns``: always an estop."""
        c = self.counters
        c["received"] += 1
        try:
            check_size(payload)
            env = decode_estop(payload)
        except LapctlError as e:
            c["undecodable"] += 1
            self.on_estop(f"estop key (undecodable message, acted on: {e})", now_ns)
            return
        body = env.body
        age_ns = now_ns - env.stamp_ns
        if 0 <= age_ns < 10**10:
            c["ticks_max"] = max(c["ticks_max"], math.ceil(age_ns / self.period_ns))
            c["latency_ms_max"] = max(c["latency_ms_max"], round(age_ns * 1e-6, 2))
        who = body.source or "unnamed node"
        self.on_estop(f"estop key from {who}" + (f": {body.reason}" if body.reason else ""),
                      now_ns)

    def poll(self, sub: Any, now_ns: int) -> int:
        """Take every waiting message from the subscriber ``sub``; how many there were."""
        n = 0
        while n < ESTOP_RING:
            sample = sub.try_recv()
            if sample is None:
                break
            n += 1
            self.offer(sample.payload.to_bytes(), now_ns)
        return n

    def snapshot(self) -> dict[str, float]:
        return dict(self.counters)


__all__ = ["ESTOP_RING", "EstopInput"]
