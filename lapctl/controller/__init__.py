"""The controller cycle shared by the daemon, the simulator and the evaluation."""

from lapctl.controller.controller import Controller, params_for
from lapctl.controller.types import CycleOutput
from lapctl.messages import CycleStatus, Keypoint, KeypointFrame, Target

__all__ = [
    "Controller",
    "CycleOutput",
    "CycleStatus",
    "Keypoint",
    "KeypointFrame",
    "Target",
    "params_for",
]
