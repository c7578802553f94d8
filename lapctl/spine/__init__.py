"""The control tick every runner shares (daemon, eval, replay, bench, calibrate); no Zenoh.

- :mod:`~lapctl.spine.tick`: :class:`Tick` (``run(now) -> TickResult``, requests, the zero path)
- :mod:`~lapctl.spine.inputs`: the input mailboxes and what each message does
- :mod:`~lapctl.spine.ports`: the controller, adapter, recorder and clock it needs, and
  :class:`~lapctl.spine.ports.InProcessArm` (the robot of the in-process runners)
- :mod:`~lapctl.spine.report`: "inside the FoV", the FoV tally, status and summary
- :mod:`~lapctl.spine.mailbox`, :mod:`~lapctl.spine.clock`, :mod:`~lapctl.spine.timings`,
  :mod:`~lapctl.spine.records`: the pieces (latest-value mailbox, fixed-rate clock, stage
  timings, the records of one tick)
"""

from lapctl.spine.clock import FixedRateClock
from lapctl.spine.inputs import CHANNELS, KEYPOINT_RING, Inputs
from lapctl.spine.mailbox import Mailbox
from lapctl.spine.ports import AdapterPort, Clock, ControllerPort, InProcessArm, RecorderPort
from lapctl.spine.report import FovJudgement, FovTally, fov_margin_px, inside_fov
from lapctl.spine.tick import Command, Tick, TickResult

__all__ = [
    "CHANNELS",
    "KEYPOINT_RING",
    "AdapterPort",
    "Clock",
    "Command",
    "ControllerPort",
    "FixedRateClock",
    "FovJudgement",
    "FovTally",
    "InProcessArm",
    "Inputs",
    "Mailbox",
    "RecorderPort",
    "Tick",
    "TickResult",
    "fov_margin_px",
    "inside_fov",
]
