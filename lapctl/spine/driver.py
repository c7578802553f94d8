"""The driver of the runners that keep the robot in the tick's own process (eval, bench, tests).

:class:`InProcessLoop` closes the tick (:class:`lapctl.spine.Tick`) over a :class:`Plant`; one
:meth:`InProcessLoop.step` at ``now_ns`` is, in this order:

1. the plant's messages (``(channel, payload)`` pairs, as an adapter's :meth:`read` gives them)
   offered to the tick's inputs: the wire decoders and the mailboxes judge them as in the daemon;
2. ``enable`` requested at the first step (as ``lapctl run --enable``); with ``recover``, a
   latched fault is reset and autonomy enabled again, as an operator would (``recoveries``);
3. the tick run;
4. what the arm runs at the command's instant read from the tick's :class:`InProcessArm`
   (:meth:`~lapctl.spine.ports.InProcessArm.command_at`: the command while valid, else zero);
5. the plant moved one loop period with it.

Time is the caller's: ``now_ns`` of each step. A tick whose clock is a :class:`SimClock`
(lockstep: simulated time) gets the step's ``now_ns`` as its command instant; one on the wall
clock (the bench) reads it itself.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from lapctl.messages import Envelope
from lapctl.spine.ports import InProcessArm, Reading
from lapctl.spine.tick import Tick, TickResult

Array = NDArray[np.float64]


class Plant(Protocol):
    """What an in-process runner closes the loop over (a simulated arm, camera and instruments).

    :meth:`messages`: what the robot driver and the vision node send at ``now_ns`` [ns], as
    ``(channel, schema v1 payload)`` pairs in the order they arrive. :meth:`move`: run
    ``qd_rad_s`` (n,) [rad/s] for one loop period.
    """

    def messages(self, now_ns: int) -> Iterable[Reading]: ...

    def move(self, qd_rad_s: Array) -> None: ...


class SimClock:
    """The command clock of a lockstep run: the simulated time [ns] the runner set last."""

    __slots__ = ("now_ns",)

    def __init__(self, now_ns: int = 0) -> None:
        self.now_ns = now_ns

    def __call__(self) -> int:
        return self.now_ns


@dataclass(slots=True)
class Step:
    """One step: the tick's result, what the arm ran (n,) [rad/s] and the messages offered
    (channel, the envelope the mailbox accepted or None), in offer order."""

    result: TickResult
    qd_rad_s: Array
    offered: list[tuple[str, Envelope[Any] | None]] = field(default_factory=list)


class InProcessLoop:
    """``tick`` over ``plant`` (see the module doc). The tick's adapter must be an
    :class:`InProcessArm` (the robot in this process). ``recover``: reset a latched fault and
    enable again at the next step (benchmarks keep measuring; eval keeps the fault)."""

    def __init__(self, tick: Tick, plant: Plant, *, recover: bool = False) -> None:
        arm = tick.adapter
        if not isinstance(arm, InProcessArm):
            raise TypeError(f"InProcessLoop needs the tick's adapter to be an InProcessArm, "
                            f"not {type(arm).__name__}")
        self.tick = tick
        self.arm: InProcessArm = arm
        self.plant = plant
        self.recover = recover
        self.k = 0  # steps so far (the next step's cycle index)
        self.recoveries = 0

    def step(self, now_ns: int) -> Step:
        """One step at ``now_ns`` [ns] (cycle index :attr:`k`)."""
        t = self.tick
        if isinstance(t.clock, SimClock):
            t.clock.now_ns = now_ns
        offered = [(ch, t.offer(ch, payload, now_ns))
                   for ch, payload in self.plant.messages(now_ns)]
        if self.k == 0:
            t.request("enable", None, now_ns)
        elif self.recover and t.supervisor.latched:
            t.request("reset", None, now_ns)
            t.request("enable", None, now_ns)
            self.recoveries += 1
        res = t.run(now_ns, index=self.k)
        qd = self.arm.command_at(res.send_ns)
        self.plant.move(qd)
        self.k += 1
        return Step(res, qd, offered)


__all__ = ["InProcessLoop", "Plant", "SimClock", "Step"]
