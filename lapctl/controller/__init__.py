"""The controller cycle shared by the daemon, the simulator and the evaluation."""

from lapctl.controller.controller import Controller
from lapctl.controller.types import CycleOutput
from lapctl.messages import CycleStatus, Keypoint, KeypointFrame, Target
from lapctl.vpc.params import params_for

__all__ = [
    "Controller",
    "CycleOutput",
    "CycleStatus",
    "Keypoint",
    "KeypointFrame",
    "Target",
    "params_for",
]
