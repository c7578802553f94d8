"""The control tick every runner shares (daemon, eval, replay, bench, calibrate); no Zenoh.

- :mod:`~lapctl.spine.tick`: :class:`Tick` (``run(now) -> TickResult``, requests, the zero path)
- :mod:`~lapctl.spine.inputs`: the input mailboxes and what each message does
- :mod:`~lapctl.spine.ports`: the controller, adapter, recorder and clock it needs, and
  :class:`~lapctl.spine.ports.InProcessArm` (the robot of the in-process runners)
- :mod:`~lapctl.spine.driver`: :class:`~lapctl.spine.driver.InProcessLoop`, the tick closed over
  an in-process plant (eval, bench, tests)
- :mod:`~lapctl.spine.fov`: "inside the FoV" and the FoV tally (a leaf: numpy only)
- :mod:`~lapctl.spine.report`: status and summary
- :mod:`~lapctl.spine.mailbox`, :mod:`~lapctl.spine.clock`, :mod:`~lapctl.spine.timings`,
  :mod:`~lapctl.spine.records`: the pieces (latest-value mailbox, fixed-rate clock, stage
  timings, the records of one tick)

The names below are imported lazily (PEP 562): ``import lapctl.spine.fov`` from the simulator
or the view does not load the tick, the safety filter and the controller.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from lapctl.lazy import lazy_attributes

if TYPE_CHECKING:
    from lapctl.spine.clock import FixedRateClock
    from lapctl.spine.driver import InProcessLoop, Plant, SimClock
    from lapctl.spine.fov import FovJudgement, FovTally, fov_margin_px, inside_fov
    from lapctl.spine.inputs import CHANNELS, INPUT_RING, Inputs
    from lapctl.spine.mailbox import Mailbox
    from lapctl.spine.ports import (
        AdapterPort,
        Clock,
        ControllerPort,
        InProcessArm,
        Reading,
        RecorderPort,
    )
    from lapctl.spine.tick import Command, Tick, TickResult

_LAZY = {
    "FixedRateClock": "lapctl.spine.clock",
    "InProcessLoop": "lapctl.spine.driver",
    "Plant": "lapctl.spine.driver",
    "SimClock": "lapctl.spine.driver",
    "CHANNELS": "lapctl.spine.inputs",
    "INPUT_RING": "lapctl.spine.inputs",
    "Inputs": "lapctl.spine.inputs",
    "Mailbox": "lapctl.spine.mailbox",
    "AdapterPort": "lapctl.spine.ports",
    "Clock": "lapctl.spine.ports",
    "ControllerPort": "lapctl.spine.ports",
    "InProcessArm": "lapctl.spine.ports",
    "Reading": "lapctl.spine.ports",
    "RecorderPort": "lapctl.spine.ports",
    "FovJudgement": "lapctl.spine.fov",
    "FovTally": "lapctl.spine.fov",
    "fov_margin_px": "lapctl.spine.fov",
    "inside_fov": "lapctl.spine.fov",
    "Command": "lapctl.spine.tick",
    "Tick": "lapctl.spine.tick",
    "TickResult": "lapctl.spine.tick",
}


__getattr__ = lazy_attributes(__name__, _LAZY, globals())


__all__ = [
    "CHANNELS",
    "INPUT_RING",
    "AdapterPort",
    "Clock",
    "Command",
    "ControllerPort",
    "FixedRateClock",
    "FovJudgement",
    "FovTally",
    "InProcessArm",
    "InProcessLoop",
    "Inputs",
    "Mailbox",
    "Plant",
    "Reading",
    "RecorderPort",
    "SimClock",
    "Tick",
    "TickResult",
    "fov_margin_px",
    "inside_fov",
]
