"""The one home of lapctl's message types: decoded wire messages and the controller's cycle status.

Every layer (wire, controller, safety, spine, daemon, recorder) imports them from here."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
T = TypeVar("T")

SCHEMA_VERSION = 1

#: ``cmd`` values of a ``ctl`` request; ``strategy`` without a name reads the current one.
CTL_COMMANDS = ("enable", "disable", "estop", "reset", "set_strategy", "strategy")


@dataclass(frozen=True)
class Keypoint:
    """One detected image point [px]; ``depth_m`` None when the vision node gives no depth."""

    id: str
    u_px: float
    v_px: float
    depth_m: float | None = None
    conf: float = 1.0


@dataclass(frozen=True)
class KeypointFrame:
    """Keypoints of one camera frame, stamped at capture (sender clock, ns)."""

    frame_stamp_ns: int
    points: tuple[Keypoint, ...]
    # Points the decoder dropped from this frame: (id, reason) (outside the image or depth range).
    dropped: tuple[tuple[str, str], ...] = ()


@dataclass(frozen=True)
class Target:
    """The current surgical target: in ``base`` [m] or directly in the image [px]."""

    id: str
    p_in_base_m: tuple[float, float, float] | None = None
    s_px: tuple[float, float] | None = None
    phase: str = "transit"


class CycleStatus(StrEnum):
    """Outcome of one controller cycle."""

    OK = "ok"                    # a command was computed
    INACTIVE = "inactive"        # tracked point inside the comfort disk: exactly zero velocity
    VIEW_LOST = "view_lost"      # no tracked point estimate: zero velocity
    SOLVE_FAILED = "solve_failed"  # the QP solver returned no (finite, timely) solution
    NO_STATE = "no_state"        # no joint state yet
    # An exception inside the controller (a bug or an impossible input, not a solver verdict):
    # zero velocity; CycleOutput.error holds "ExceptionType: message".
    INTERNAL_ERROR = "internal_error"


@dataclass(frozen=True, slots=True)
class Envelope(Generic[T]):
    """A decoded message: the sender's ``seq`` and ``stamp_ns`` (time.time_ns()) and the body."""

    seq: int
    stamp_ns: int
    body: T


@dataclass(frozen=True, slots=True)
class JointState:
    """Measured joint positions ``q_rad`` [rad or m] and velocities ``qd_rad_s``, shape (n,)."""

    q_rad: Array
    qd_rad_s: Array


@dataclass(frozen=True, slots=True)
class InstrumentTips:
    """Instrument tip positions in ``base`` [m], by instrument id."""

    tips: dict[str, tuple[float, float, float]]


@dataclass(frozen=True, slots=True)
class Deadman:
    """The operator's deadman (camera pedal) state; sent at >= 10 Hz while held."""

    held: bool


@dataclass(frozen=True, slots=True)
class Wrench:
    """A force/torque sensor's reading between the flange and the scope: the force the body
    wall (and anything else) exerts on the scope [N] and its torque [N m] (None when the sender
    gives none), both in the ``flange`` frame, gravity of the scope and sensor bias removed."""

    force_n: tuple[float, float, float]
    torque_nm: tuple[float, float, float] | None = None


@dataclass(frozen=True, slots=True)
class JointVelocityCommand:
    """A joint velocity command ``qd_rad_s`` (n,) the robot may execute until ``valid_until_ns``."""

    qd_rad_s: Array
    valid_until_ns: int


@dataclass(frozen=True, slots=True)
class Estop:
    """An emergency stop on the ``estop`` key: who sent it (``source``, the node's own name)
    and why (free text); both may be empty."""

    source: str = ""
    reason: str = ""


@dataclass(frozen=True, slots=True)
class CtlRequest:
    """A ``ctl`` query: ``cmd`` one of :data:`CTL_COMMANDS`, ``strategy`` a preset name or None."""

    cmd: str
    strategy: str | None = None


@dataclass(frozen=True, slots=True)
class CtlReply:
    """The answer to a ``ctl`` query: ``ok``, the supervisor state after it, an error text."""

    ok: bool
    state: str
    error: str = ""
    strategy: str = ""
