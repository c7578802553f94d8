"""``[adapter.options]`` of the ros2 adapter (docs/ros2.md section 3).

Topic names are ROS names relative to the arm's namespace (``arm``): ``measured_js`` of arm
``ECM`` is the topic ``/ECM/measured_js``. The safety-relevant figures (joint names and order,
the arm's tracking tolerance and limits, the stale-state timeout) have no defaults.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field, model_validator

from lapctl.config.models import PositiveFloat, Strict, Vec3
from lapctl.kinematics.transforms import make_transform, rpy_to_matrix

#: A relative ROS name (``measured_js``, ``ECM``, ``PSM1/local``): tokens of letters, digits
#: and underscores, not starting with a digit, joined by single slashes.
ROS_NAME = r"^[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$"
RosName = Annotated[str, Field(pattern=ROS_NAME, max_length=128)]
JointName = Annotated[str, Field(min_length=1, max_length=64)]
ToolId = Annotated[str, Field(min_length=1, max_length=64)]
Share = Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)]


class ArmTopics(Strict):
    """The arm's CRTK topics (relative to ``arm``)."""

    measured_js: RosName = "measured_js"
    setpoint_js: RosName = "setpoint_js"
    operating_state: RosName = "operating_state"
    error: RosName = "error"
    warning: RosName = "warning"
    servo_jp: RosName = "servo_jp"
    state_command: RosName = "state_command"
    hold: RosName = "hold"


class PsmOptions(Strict):
    """One instrument arm whose ``measured_cp`` is a tool tip (``in/instruments``).

    ``registration_*``: the PSM's base frame in the ECM's base frame (lapctl ``base``), e.g. from
    jhu-dvrk/dvrk_camera_registration; the tip in ``base`` is ``T_reg @ p``.
    """

    # The lapctl tool id the tip reports as (the camera's keypoint id of the same tool).
    id: ToolId
    # The arm's namespace: PSM1 reads /PSM1/measured_cp.
    arm: RosName
    topic: RosName = "measured_cp"
    # header.frame_id every message must carry (unset: "<arm>_base", the dVRK's base frame
    # name without setup joints).
    frame_id: str | None = Field(None, min_length=1, max_length=128)
    registration_xyz_m: Vec3
    registration_rpy_rad: Vec3

    @property
    def expected_frame(self) -> str:
        """The ``header.frame_id`` accepted from this arm."""
        return self.frame_id or f"{self.arm}_base"

    def registration(self) -> np.ndarray:
        """``T_psm_base_in_base`` (4, 4)."""
        return make_transform(rpy_to_matrix(self.registration_rpy_rad), self.registration_xyz_m)


class Ros2Options(Strict):
    """``[adapter.options]`` for ``name = "ros2"``."""

    # "bridge": zenoh-bridge-ros2dds keys; "rmw_zenoh": typed keys, attachments, tokens.
    profile: Literal["bridge", "rmw_zenoh"]
    # The distro of the robot's ROS 2 (rmw_zenoh: which type hashes the keys carry).
    distro: Literal["humble", "jazzy", "kilted"] = "jazzy"
    # ROS_DOMAIN_ID (rmw_zenoh profile).
    domain_id: Annotated[int, Field(ge=0, le=232)] = 0
    # The bridge's `namespace` setting (bridge profile); "" for none.
    bridge_namespace: str = Field("", pattern=r"^(/?[A-Za-z_][A-Za-z0-9_]*)*$", max_length=128)
    # This node's name in the ROS graph (rmw_zenoh liveliness tokens).
    node_name: Annotated[str, Field(pattern=r"^[A-Za-z_][A-Za-z0-9_]*$", max_length=64)] = "lapctl"
    # The ECM's namespace: its topics are /<arm>/<topic>.
    arm: RosName = "ECM"
    topics: ArmTopics = ArmTopics()
    # The arm's joint names in lapctl's joint order, which must be the arm's own order
    # (servo_jp ignores names). dVRK >= 2.3: yaw, pitch, insertion, roll.
    joints: Annotated[list[JointName], Field(min_length=1, max_length=32)]
    # The arm's fault threshold |setpoint - measured| per joint [rad or m] (dVRK ECM:
    # p_measured_setpoint_tolerance 0.6, 0.6, 0.03, 0.25) and the share of it a servo_jp may
    # be ahead of measured_js.
    tracking_tolerance: Annotated[list[PositiveFloat], Field(min_length=1, max_length=32)]
    tracking_share: Share
    # The arm's own velocity / acceleration limits [rad/s, rad/s^2 or m/s, m/s^2]; robot.*
    # must lie within (dVRK ECM planner: 30 deg/s, 90 deg/s^2; 60 mm/s, 60 mm/s^2).
    arm_qd_max_rad_s: Annotated[list[PositiveFloat], Field(min_length=1, max_length=32)]
    arm_qdd_max_rad_s2: Annotated[list[PositiveFloat], Field(min_length=1, max_length=32)]
    # No measured_js for this long (receive time) while active: adapter fault [s]. The
    # daemon's own watchdog holds after watchdog.joint_state_timeout_s already.
    measured_js_timeout_s: PositiveFloat
    # configure(): the first operating_state and measured_js within this [s].
    connect_timeout_s: PositiveFloat = 5.0
    # activate(): ENABLED after `enable` within this [s]; the homing run within home_timeout_s;
    # the ready state must then hold for home_settle_s with no busy again (the homing trap).
    enable_timeout_s: PositiveFloat = 5.0
    home_timeout_s: PositiveFloat = 60.0
    home_settle_s: PositiveFloat = 0.3
    # The instrument arms whose tips feed in/instruments.
    psms: Annotated[list[PsmOptions], Field(default_factory=list, max_length=8)]

    @model_validator(mode="after")
    def _check(self) -> Ros2Options:
        if len(set(self.joints)) != len(self.joints):
            raise ValueError(f"joint names repeat: {self.joints}")
        ids = [p.id for p in self.psms]
        if len(set(ids)) != len(ids):
            raise ValueError(f"psms ids repeat: {ids}")
        arms = [p.arm for p in self.psms]
        if len(set(arms)) != len(arms):
            raise ValueError(f"psms arms repeat: {arms}")
        return self

    def topic(self, name: str) -> str:
        """The fully qualified name of the arm's topic ``name`` (a field of ``topics``)."""
        return f"/{self.arm}/{getattr(self.topics, name)}"


__all__ = ["ROS_NAME", "ArmTopics", "PsmOptions", "Ros2Options"]
