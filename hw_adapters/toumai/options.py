"""``[adapter.options]`` of the toumai adapter, and the joint mapping lapctl <-> bridge.

Mapping (docs/toumai-bridge.md section 4), lapctl joint ``j`` on bridge joint ``b(j)``::

    q[j]         = sign_j * scale_j * q_bridge[b(j)] + offset_rad_j     [rad or m]
    qd_bridge[b] = sign_j * qd[j] / scale_j                             [deg/s, mm/s, ...]
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, model_validator

from hw_adapters.toumai.protocol import UNIT_SCALE, BridgeJoint
from lapctl.config.models import FiniteFloat, PositiveFloat, Strict

Array = np.ndarray
Name = Annotated[str, Field(min_length=1, max_length=64)]

#: Conservative Toumai laparoscope-arm limits seen from lapctl (the real ones are not public):
#: 30 deg/s is the dVRK ECM's planner limit for yaw, pitch and roll.
DEFAULT_QD_MAX_RAD_S = 0.5236
DEFAULT_QDD_MAX_RAD_S2 = 3.0
DEFAULT_TRACKING_TOLERANCE_RAD = 0.05


class ToumaiJointOptions(Strict):
    """One lapctl joint (lapctl order) and the bridge joint it drives."""

    # The bridge's joint name (``info`` reply).
    name: Name
    # The bridge's unit for this joint: deg or rad (revolute), mm or m (prismatic).
    unit: Literal["deg", "rad", "mm", "m"]
    # No default: a wrong sign drives the arm the wrong way.
    sign: Literal[-1, 1]
    offset_rad: FiniteFloat = 0.0
    # Limits of the arm in lapctl units [rad/s, rad/s^2 or m/s, m/s^2]; robot.* must lie within.
    qd_max_rad_s: PositiveFloat = DEFAULT_QD_MAX_RAD_S
    qdd_max_rad_s2: PositiveFloat = DEFAULT_QDD_MAX_RAD_S2
    # Optional site limits [rad or m], tighter than the bridge's.
    q_min_rad: FiniteFloat | None = None
    q_max_rad: FiniteFloat | None = None
    # |q_measured - q_reference| beyond this is a tracking fault [rad or m].
    tracking_tolerance_rad: PositiveFloat = DEFAULT_TRACKING_TOLERANCE_RAD

    @model_validator(mode="after")
    def _check(self) -> ToumaiJointOptions:
        if self.q_min_rad is not None and self.q_max_rad is not None and not (
            self.q_min_rad < self.q_max_rad
        ):
            raise ValueError("q_min_rad must be below q_max_rad")
        return self


class ToumaiOptions(Strict):
    """``[adapter.options]`` for ``name = "toumai"`` (docs/toumai-bridge.md)."""

    # One entry per lapctl joint, in lapctl order. Required: the mapping is safety-relevant.
    joints: Annotated[list[ToumaiJointOptions], Field(min_length=1, max_length=32)]
    # The bridge's liveliness token is lapctl/<robot>/alive/<bridge_node>.
    bridge_node: str = Field("robot", pattern=r"^[A-Za-z0-9_\-]+$")
    # This controller's session id in the handshake (default: random per adapter instance).
    session_id: str | None = Field(None, pattern=r"^[A-Za-z0-9_\-.:]{1,64}$")
    # configure(): bridge liveliness, the info reply and the first state within this [s].
    connect_timeout_s: PositiveFloat = 2.0
    # activate(): the enable reply and a state confirming it within this [s].
    enable_timeout_s: PositiveFloat = 1.0
    # No valid bridge state for this long (receive time): the bridge counts as lost [s].
    state_timeout_s: PositiveFloat = 0.1
    # So many undecodable bridge states in a row: fault.
    invalid_state_limit: Annotated[int, Field(ge=1)] = 10
    # Time constant pulling the tracking reference toward the measurement [s].
    tracking_leak_s: PositiveFloat = 2.0
    # Also put each bridge state the daemon reads on in/joint_state (lapctl order, rad), for
    # observers (monitors, recorders on other hosts); the daemon reads it from the adapter.
    republish_joint_state: bool = True

    @model_validator(mode="after")
    def _check(self) -> ToumaiOptions:
        names = [j.name for j in self.joints]
        if len(set(names)) != len(names):
            raise ValueError(f"joint names repeat: {names}")
        return self


@dataclass(frozen=True)
class JointMap:
    """Index, sign, scale and offset per lapctl joint; arrays of shape (n,)."""

    index: np.ndarray   # bridge index of each lapctl joint (int)
    sign: Array
    scale: Array        # bridge unit -> rad or m
    offset: Array       # [rad or m]
    m: int              # bridge joint count

    @classmethod
    def build(cls, joints: list[ToumaiJointOptions], bridge: tuple[BridgeJoint, ...]) -> JointMap:
        """The map of configured ``joints`` onto the bridge's joint list (names checked before)."""
        pos = {b.name: i for i, b in enumerate(bridge)}
        return cls(
            index=np.array([pos[j.name] for j in joints], dtype=int),
            sign=np.array([float(j.sign) for j in joints]),
            scale=np.array([UNIT_SCALE[j.unit] for j in joints]),
            offset=np.array([j.offset_rad for j in joints]),
            m=len(bridge),
        )

    def q_to_lapctl(self, q_bridge: Array) -> Array:
        """Positions [rad or m], lapctl order, from bridge positions (m,)."""
        return self.sign * self.scale * q_bridge[self.index] + self.offset

    def qd_to_lapctl(self, qd_bridge: Array) -> Array:
        """Velocities [rad/s or m/s], lapctl order, from bridge velocities (m,)."""
        return self.sign * self.scale * qd_bridge[self.index]

    def qd_to_bridge(self, qd: Array) -> Array:
        """Bridge velocities (m,) [bridge unit/s] from lapctl velocities (n,)."""
        out = np.zeros(self.m)
        out[self.index] = self.sign * qd / self.scale
        return out

    def interval_to_lapctl(self, j: int, lo: float, hi: float) -> tuple[float, float]:
        """Bridge interval ``[lo, hi]`` of lapctl joint ``j``'s bridge joint, in lapctl units."""
        a = self.sign[j] * self.scale[j] * lo + self.offset[j]
        b = self.sign[j] * self.scale[j] * hi + self.offset[j]
        return (min(a, b), max(a, b))
