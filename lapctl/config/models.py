"""Strict pydantic v2 models of a lapctl TOML configuration.

Every model forbids unknown keys and is frozen. Safety limits (joint position, velocity and
acceleration limits, watchdog timeouts) have no defaults: a file that omits them is refused.
Units are in the key names (``_rad``, ``_m``, ``_px``, ``_s``).
"""

from __future__ import annotations

import datetime
import math
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

PositiveFloat = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Probability = Annotated[float, Field(gt=0.5, lt=1.0)]
Vec3 = Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)]

# Upper bounds of the safety values (issue 11): a value past these is a typo or a test left in a
# file, never a setting. A command is trusted by the robot side for at most MAX_VALIDITY_S; a
# watchdog that waits longer than MAX_WATCHDOG_S does not watch. The joint limits have an
# absolute ceiling here and the adapter's hardware limits on top
# (``hw_adapters.base.Adapter.hardware_limits``, checked by ``config check`` and at configure).
MAX_VALIDITY_S = 0.2
MAX_WATCHDOG_S = 2.0
MAX_QD_RAD_S = 2.0 * math.pi
MAX_QDD_RAD_S2 = 50.0
MAX_FUTURE_TOLERANCE_S = 0.5
WatchdogSeconds = Annotated[float, Field(gt=0.0, le=MAX_WATCHDOG_S, allow_inf_nan=False)]

STRATEGIES = ("classical", "fully_tracking", "visionsafe", "visionsafe_enhanced")
Strategy = Literal["classical", "fully_tracking", "visionsafe", "visionsafe_enhanced"]
SolverName = Literal["daqp", "piqp", "osqp", "clarabel", "quadprog"]


class Strict(BaseModel):
    """Base of every config model: unknown keys are errors, values are frozen."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)


# --------------------------------------------------------------------------- robot


class TrocarAdaptConfig(Strict):
    """Online trocar adaptation from the wall force on the shaft (lapctl/kinematics/trocar_adapt.py).

    Needs a force/torque sensor between the flange and the scope (gravity-compensated, in the
    flange frame), read on ``in/wrench`` (docs/wire.md; the adapter names where it comes from).
    No defaults: the gain and the limits are the integrator's safety.
    """

    # Assumed lateral stiffness of the abdominal wall at the port [N/m] (scales the gain only).
    wall_stiffness_n_per_m: PositiveFloat
    # Integrator time constant [s].
    time_constant_s: PositiveFloat
    # Largest distance of the adapted point from p_in_base_m [m], and its largest speed [m/s].
    max_offset_m: PositiveFloat
    max_rate_m_s: PositiveFloat
    # Anti-windup: the adapted point stays this close to the model's shaft line [m] (below
    # hold_error_m, so the adaptation alone never holds the arm).
    max_model_error_m: PositiveFloat
    # A wrench older than this [s] is stale: the adaptation holds the point (the arm keeps
    # pivoting about the last adapted one) until a fresh one arrives; also refused on arrival.
    wrench_timeout_s: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)]
    # Adapt the pivot's change with the pose too (a linear map of the joints, normalized LMS),
    # the joints' scale of that map [rad] (None: the point only).
    pose_scale_rad: PositiveFloat | None = None


class TrocarConfig(Strict):
    """The port the scope passes through (docs/method.md section 10, "Trocar").

    ``p_in_base_m``: the trocar point in ``base`` [m] (``lapctl calibrate trocar`` estimates it).
    ``shaft_axis_in_camera``: the scope shaft's direction in ``camera`` (hand-eye calibration;
    ``[0, 0, 1]`` for a 0-degree scope); the shaft line passes through the camera origin.
    The limits are safety limits and have no defaults.
    """

    p_in_base_m: Vec3
    shaft_axis_in_camera: Vec3 = [0.0, 0.0, 1.0]
    # QP bound on the lateral RCM error at every prediction step [m] (software RCM).
    lateral_tolerance_m: PositiveFloat
    # Along-shaft insertion (lens ahead of the trocar point) [m].
    insertion_min_m: FiniteFloat
    insertion_max_m: FiniteFloat
    # Supervisor: hold beyond the first, fault beyond the second; the safety filter refuses a
    # command that would take the error beyond hold_error_m within the command's validity [m].
    hold_error_m: PositiveFloat
    fault_error_m: PositiveFloat
    # Weights of the RCM rows' own slack (per mm and mm^2): far heavier than the FoV slack.
    slack_linear_weight: PositiveFloat = 1.0e4
    slack_quadratic_weight: PositiveFloat = 1.0e5
    # Cost on the planned lateral error [1/mm^2] (0: none): pulls the shaft back to the port
    # inside the tolerance, where the rows are inactive (without it the error rode at the
    # tolerance and execution error pushed it past: docs/results.md "Trocar").
    error_weight: NonNegFloat = 0.1
    # Cost on the planned insertion's change from the one at enable [1/mm^2] (0: none), in the
    # tracking presets (classical, fully_tracking): their image objective leaves the insertion
    # free, and without it centring drifted the lens into the tissue (docs/results.md "Trocar").
    insertion_weight: NonNegFloat = 0.0
    # Adapt the trocar point to the measured wall force (None: the configured point, fixed).
    adapt: TrocarAdaptConfig | None = None

    @model_validator(mode="after")
    def _check(self) -> TrocarConfig:
        if math.fsum(a * a for a in self.shaft_axis_in_camera) < 1e-12:
            raise ValueError("shaft_axis_in_camera must not be zero")
        if not self.insertion_min_m < self.insertion_max_m:
            raise ValueError("insertion_min_m must be below insertion_max_m")
        if not self.lateral_tolerance_m < self.hold_error_m < self.fault_error_m:
            raise ValueError("need lateral_tolerance_m < hold_error_m < fault_error_m")
        if self.adapt is not None and not self.adapt.max_model_error_m < self.hold_error_m:
            raise ValueError("need adapt.max_model_error_m < hold_error_m")
        return self


class CalibrationConfig(Strict):
    """When and how the robot's values were measured (``[robot.calibration]``).

    Required with every adapter but ``sim``: ``lapctl config check`` and ``lapctl run`` refuse
    the file until ``date`` and the methods are filled in (``lapctl.config.calibration``);
    ``lapctl config init`` writes them as ``"REPLACE: ..."`` placeholders. ``geometry``: how the
    DH table, ``q_home_rad`` and the joint limits were obtained; ``camera``: the intrinsics and
    the hand-eye transform ``camera_in_flange_*``; ``trocar``: ``robot.trocar.p_in_base_m`` and
    ``shaft_axis_in_camera`` (required when there is a ``[robot.trocar]``). ``simulated = true``
    instead says that the robot on the other end is the simulator (``lapctl sim``): nothing was
    measured, and a real arm must never be driven with this file.
    """

    simulated: bool = False
    # A TOML date (2025-03-14); a string only as the template's placeholder (refused).
    date: datetime.date | str | None = None
    geometry: str = ""
    camera: str = ""
    trocar: str = ""


class RobotConfig(Strict):
    """Arm kinematics (DH table) and joint limits; angles in rad, lengths in m."""

    name: str = Field("lap0", pattern=r"^[A-Za-z0-9_\-]+$")
    dh_convention: Literal["standard", "modified"]
    joint_types: list[Literal["revolute", "prismatic"]]
    dh_a_m: list[FiniteFloat]
    dh_d_m: list[FiniteFloat]
    dh_alpha_rad: list[FiniteFloat]
    dh_theta_offset_rad: list[FiniteFloat]
    q_home_rad: list[FiniteFloat]
    # Safety limits: no defaults.
    q_min_rad: list[FiniteFloat]
    q_max_rad: list[FiniteFloat]
    qd_max_rad_s: list[Annotated[float, Field(gt=0.0, le=MAX_QD_RAD_S, allow_inf_nan=False)]]
    qdd_max_rad_s2: list[Annotated[float, Field(gt=0.0, le=MAX_QDD_RAD_S2, allow_inf_nan=False)]]
    joint_limit_margin_rad: NonNegFloat
    # Diagonal of M(q_ref) used by the MAC metric [kg m^2]; ones if not given.
    mac_inertia_diag: list[PositiveFloat] | None = None
    # Remote centre of motion: "software" (a serial arm: the QP keeps the shaft in the trocar,
    # needs [robot.trocar]), "mechanical" (the arm's joints pivot about the RCM by
    # construction, e.g. the dVRK ECM; [robot.trocar] optional, for monitoring) or "none"
    # (no port: a bench without a patient). No default: it decides what the QP may command.
    rcm: Literal["software", "mechanical", "none"]
    trocar: TrocarConfig | None = None
    # When and how the values above were measured; required with a real adapter (not "sim").
    calibration: CalibrationConfig | None = None

    @property
    def n_joints(self) -> int:
        return len(self.dh_a_m)

    @model_validator(mode="after")
    def _check_lengths(self) -> RobotConfig:
        n = len(self.dh_a_m)
        if n < 1:
            raise ValueError("dh_a_m must list at least one joint")
        for key in (
            "joint_types",
            "dh_d_m",
            "dh_alpha_rad",
            "dh_theta_offset_rad",
            "q_home_rad",
            "q_min_rad",
            "q_max_rad",
            "qd_max_rad_s",
            "qdd_max_rad_s2",
        ):
            if len(getattr(self, key)) != n:
                raise ValueError(f"{key} has {len(getattr(self, key))} entries, dh_a_m has {n}")
        if self.mac_inertia_diag is not None and len(self.mac_inertia_diag) != n:
            raise ValueError(f"mac_inertia_diag has {len(self.mac_inertia_diag)} entries, need {n}")
        if self.rcm == "software" and self.trocar is None:
            raise ValueError('rcm = "software" needs a [robot.trocar] table')
        if self.rcm == "none" and self.trocar is not None:
            raise ValueError('[robot.trocar] given but rcm = "none": say "software" or "mechanical"')
        if self.rcm == "mechanical" and self.trocar is not None and self.trocar.adapt is not None:
            raise ValueError('robot.trocar.adapt given but rcm = "mechanical": a mechanical RCM '
                             'pivots about the port by construction, there is nothing to adapt')
        for j, (lo, hi, q0) in enumerate(
            zip(self.q_min_rad, self.q_max_rad, self.q_home_rad, strict=True)
        ):
            if not lo < hi:
                raise ValueError(f"joint {j}: q_min_rad {lo} must be below q_max_rad {hi}")
            if not lo + self.joint_limit_margin_rad <= q0 <= hi - self.joint_limit_margin_rad:
                raise ValueError(f"joint {j}: q_home_rad {q0} is outside the limits minus margin")
        return self


# --------------------------------------------------------------------------- camera


class CameraConfig(Strict):
    """Pinhole intrinsics [px], image size [px] and hand-eye transform T_camera_in_flange."""

    fx_px: PositiveFloat
    fy_px: PositiveFloat
    u0_px: FiniteFloat
    v0_px: FiniteFloat
    width_px: Annotated[int, Field(gt=0)]
    height_px: Annotated[int, Field(gt=0)]
    # T_camera_in_flange: translation [m] and roll-pitch-yaw (XYZ fixed axes) [rad].
    camera_in_flange_xyz_m: Vec3
    camera_in_flange_rpy_rad: Vec3
    working_depth_m: PositiveFloat
    min_depth_m: PositiveFloat = 0.005
    max_depth_m: PositiveFloat = 0.5
    frame_rate_hz: PositiveFloat = 30.0

    @model_validator(mode="after")
    def _check_depths(self) -> CameraConfig:
        if not self.min_depth_m < self.max_depth_m:
            raise ValueError("min_depth_m must be below max_depth_m")
        if not self.min_depth_m <= self.working_depth_m <= self.max_depth_m:
            raise ValueError("working_depth_m must lie within [min_depth_m, max_depth_m]")
        return self

    @property
    def f_px(self) -> float:
        """Mean focal length [px], the unit of the normalized working coordinates."""
        return 0.5 * (self.fx_px + self.fy_px)


class FovConfig(Strict):
    """The safe field of view: a disk in the image [px]."""

    center_px: Annotated[list[FiniteFloat], Field(min_length=2, max_length=2)] | None = None
    radius_px: PositiveFloat
    comfort_radius_px: PositiveFloat

    @model_validator(mode="after")
    def _check(self) -> FovConfig:
        if not self.comfort_radius_px < self.radius_px:
            raise ValueError("comfort_radius_px must be smaller than radius_px")
        return self


# --------------------------------------------------------------------------- controller


class ControllerConfig(Strict):
    """VPC weights, horizons and CBF parameters (paper Table "Controller Parameters")."""

    strategy: Strategy
    solver: SolverName = "daqp"
    horizon_np: Annotated[int, Field(ge=1, le=100)] = 10
    horizon_nc: Annotated[int, Field(ge=1, le=100)] = 5
    prediction_step_s: PositiveFloat = 0.01
    q_weight: PositiveFloat = 1.0
    r_weight: PositiveFloat = 0.1
    alpha: Annotated[float, Field(gt=0.0, le=1.0)] = 0.5
    beta: NonNegFloat = 1.0
    # What widens the barrier margin beta sigma_s (EQhs, EQcov) and the chance rows' kappa_s
    # sigma_s: "gp" = the GP's posterior variance and the process noise along the horizon
    # (Sigma_0 = 0); "estimate_and_gp" = also the filter's covariance at the start (Sigma_0 =
    # the Kalman position covariance; the tips' own for their barriers). docs/results.md,
    # issue 14 session 4, measured why "gp" is the default.
    margin_source: Literal["gp", "estimate_and_gp"] = "gp"
    p_s: Probability = 0.95
    p_u: Probability = 0.95
    # Calibrated std of joint velocity execution [rad/s] (EQcc_input sigma_u).
    sigma_u_rad_s: NonNegFloat = 0.0
    slack_linear_weight: PositiveFloat = 1.0e3
    slack_quadratic_weight: PositiveFloat = 1.0e4
    # Each instrument tip's own barrier slack (virtual point of two tips, per-tip FoV rows).
    tip_slack_linear_weight: PositiveFloat = 1.0e3
    tip_slack_quadratic_weight: PositiveFloat = 1.0e4
    # The tips' barriers hold each tip's estimate this far inside the FoV radius [px]: with no
    # tracking cost on a single tip, a tip pushed out rides its barrier, and estimation error
    # (noise, latency, model error) decides which side of r the true tip is. 30 px: about two
    # std of the 13 px image noise (1 mm at 80 mm).
    tip_margin_px: NonNegFloat = 30.0
    cbf_form: Literal["linearized", "polygon"] = "linearized"
    cbf_polygon_sides: Annotated[int, Field(ge=4, le=64)] = 16
    # Classical VPC holds still once the target's image is this close to the FoV centre [px]
    # and moves again only when it is twice as far (issue 14: "the laparoscope remains fixed").
    target_tolerance_px: NonNegFloat = 20.0
    # CPU time of the loop thread in one QP solve above which the solve counts as failed [s]
    # (time.thread_time_ns: the solver's own work, not the time it was preempted).
    max_solve_time_s: PositiveFloat = 0.004
    max_iterations: Annotated[int, Field(ge=1)] = 200

    @model_validator(mode="after")
    def _check(self) -> ControllerConfig:
        if self.horizon_nc > self.horizon_np:
            raise ValueError("horizon_nc must not exceed horizon_np")
        return self


class GPConfig(Strict):
    """GP residual model (EQgp, kk). Outputs are residual image velocities [1/s] in f-units."""

    # "squared_exponential" (paper eq. kk) or "se_linear_u": SE in the other inputs times
    # (u . u') / linear_scale_rad_s^2 in the joint velocities (docs/results.md says why).
    kernel: Literal["squared_exponential", "se_linear_u"] = "squared_exponential"
    linear_scale_rad_s: PositiveFloat = 1.0
    # Scales of the lag inputs in se_linear_u's linear factor: e = u - qd [rad/s] ("lag") and
    # J_s e [f-units/s] ("lag_image"); the lag inputs along the horizon roll the measured qd
    # toward the planned command through a first-order lag of lag_time_constant_s.
    lag_scale_rad_s: PositiveFloat = 1.0
    lag_image_scale: PositiveFloat = 1.0
    lag_time_constant_s: PositiveFloat = 0.05
    # Prior mean of the GP: zero (the paper), or "lag": -J_s (u - qd), the image velocity the
    # arm withholds from the command by the measured joint velocity (needs "lag_image").
    prior_mean: Literal["zero", "lag"] = "zero"
    # Residual targets (EQy) from the detections ("frame") or from the filter's estimate at the
    # two captures ("filtered": less image noise, but the filter has absorbed part of the
    # residual into its own-velocity state).
    target_source: Literal["frame", "filtered"] = "frame"
    signal_variance: PositiveFloat = 0.1
    length_scale: PositiveFloat = 0.5
    noise_variance: PositiveFloat = 1.0e-3
    process_noise_variance: NonNegFloat = 1.0e-4
    offline_max: Annotated[int, Field(ge=0, le=500)] = 50
    window: Annotated[int, Field(ge=1, le=500)] = 30
    features: list[Literal["s", "u", "q", "lag", "lag_image"]] = ["s", "u"]
    offline_samples_path: Path | None = None
    # A residual sample spans at least this many loop cycles (between camera frames).
    min_sample_interval_s: PositiveFloat = 0.02
    max_sample_interval_s: PositiveFloat = 0.2
    # Which window sample a new one replaces once the window is full: the oldest ("newest"
    # kept, the paper's sliding window) or the one most like it in the kernel ("informative").
    window_policy: Literal["newest", "informative"] = "newest"
    # Fallback to VisionSafe (a bounded correction): the mean the QP uses is at most
    # mean_max_ratio |J_s u| of the nominal camera-induced image velocity at each horizon step,
    # and zero where the GP's posterior variance is above (1 - min_confidence) of its prior.
    mean_max_ratio: NonNegFloat = 1.0
    min_confidence: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0

    @field_validator("features")
    @classmethod
    def _features(cls, v: list[str]) -> list[str]:
        if not v or len(set(v)) != len(v):
            raise ValueError("features must be a non-empty list without repeats")
        return v


class ActuatorConfig(Strict):
    """The arm's actuator learned from its joint state (issue 27; :mod:`lapctl.gp.actuator`): per
    joint a dead band, a gain and a first-order lag identified online from the command, the
    measured joint velocity and position (no image data), and a GP on what they leave."""

    # Identification: the per-joint statistics forget with this time constant [s].
    memory_s: PositiveFloat = 10.0
    # Dead bands are searched in [0, dead_band_max_rad_s] at this resolution [rad/s].
    dead_band_max_rad_s: PositiveFloat = 0.03
    dead_band_resolution_rad_s: PositiveFloat = 0.0005
    # Lag time constants are searched from 0 to lag_max_s [s].
    lag_max_s: PositiveFloat = 0.3
    # Ridge toward the identity model (no dead band, gain 1, no lag), in samples' worth (of a
    # third of dead_band_max_rad_s each): keeps a joint without data at the identity.
    prior_samples: NonNegFloat = 1.0
    # Confidence per joint: none below half of confident_samples samples outside the dead band
    # (within the memory), full at confident_samples; none while the gain's relative std is
    # above max_gain_rel_std. Not confident: the model contributes nothing (identity).
    confident_samples: Annotated[int, Field(ge=2, le=100000)] = 200
    max_gain_rel_std: PositiveFloat = 0.1
    # Process noise of the lag state's filter [rad/s per cycle].
    state_noise_std_rad_s: PositiveFloat = 0.001
    # The parameters are refitted every refit_every cycles.
    refit_every: Annotated[int, Field(ge=1, le=1000)] = 10
    # Feed-forward compensation: the command departs from the plan by at most this [rad/s];
    # planned velocities below inverse_min_rad_s are not lifted over the whole dead band.
    max_correction_rad_s: PositiveFloat = 0.1
    inverse_min_rad_s: NonNegFloat = 0.0005
    # GP on the physical model's residual of the executed (mean) joint velocity, per joint, on
    # inputs (command, lag state) [rad/s]: its kernel ("none": off) and values are chosen by
    # marginal likelihood on a calibration run (lapctl.gp.actuator_gp.fit_actuator_gp). On the
    # simulator (30 s of excitation, paper-sim's actuator) the structure leaves only noise: the
    # squared exponential gains 1.3 nats over white noise (< 3), so "none", noise 1.9e-5.
    gp_kernel: Literal["none", "squared_exponential"] = "none"
    gp_window: Annotated[int, Field(ge=2, le=200)] = 30
    gp_sample_every: Annotated[int, Field(ge=1, le=1000)] = 5
    gp_signal_variance: PositiveFloat = 1.0e-6
    gp_length_scales_rad_s: Annotated[list[PositiveFloat], Field(min_length=2, max_length=2)] = [
        0.05, 0.05]
    gp_noise_variance: PositiveFloat = 1.9e-5
    # The GP's mean is used where its posterior variance is below (1 - gp_min_confidence) of
    # its prior (else zero), and never beyond max_correction_rad_s.
    gp_min_confidence: Annotated[float, Field(ge=0.0, le=1.0)] = 0.5

    @model_validator(mode="after")
    def _check(self) -> ActuatorConfig:
        if self.dead_band_resolution_rad_s > self.dead_band_max_rad_s:
            raise ValueError("dead_band_resolution_rad_s is above dead_band_max_rad_s")
        if self.dead_band_max_rad_s / self.dead_band_resolution_rad_s > 1000:
            raise ValueError("dead_band_max_rad_s / dead_band_resolution_rad_s above 1000 bins")
        return self


class EstimatorConfig(Strict):
    """Kalman filter on the tracked image point (state [s; s_dot_inst], f-units)."""

    tracked: Literal["tip", "virtual"] = "tip"
    tip_id: str = "tool1"
    measurement_std_px: PositiveFloat = 3.0
    accel_std_px_s2: PositiveFloat = 400.0
    initial_velocity_std_px_s: PositiveFloat = 100.0
    max_latency_s: PositiveFloat = 0.2
    min_confidence: Annotated[float, Field(ge=0.0, le=1.0)] = 0.3
    # Virtual point (experiment section): w_l = w_max * clip(1 - dist / d0, 0, 1).
    target_weight_max: Annotated[float, Field(ge=0.0, lt=1.0)] = 0.4
    target_weight_distance_px: PositiveFloat = 300.0
    # Virtual mode: one filter per tip (ids in `tools`; empty = the first `max_tips` ids seen
    # that are not the target). A tip unmeasured (no camera, no kinematics) for `max_coast_s`
    # loses its track; a camera measurement younger than `fresh_s` counts as fresh.
    tools: list[str] = []
    max_tips: Annotated[int, Field(ge=1, le=8)] = 2
    max_coast_s: PositiveFloat = 1.0
    fresh_s: PositiveFloat = 0.1
    # One FoV barrier row set per tip (visionsafe presets); when the tips are too far apart to
    # fit in the view, only `priority_tip` keeps its barrier (unset: `tip_id`, the active tool).
    tip_barriers: bool = True
    priority_tip: str | None = None
    # in/instruments (tip positions in `base` from the instrument arms' kinematics): delay from
    # measurement to the report's stamp [s] and position noise std [m]; `use_instruments`
    # false ignores them.
    use_instruments: bool = True
    instruments_latency_s: NonNegFloat = 0.0
    instruments_std_m: PositiveFloat = 0.002

    @model_validator(mode="after")
    def _check(self) -> EstimatorConfig:
        if len(set(self.tools)) != len(self.tools):
            raise ValueError(f"tools repeat: {self.tools}")
        return self


# --------------------------------------------------------------------------- daemon


class LoopConfig(Strict):
    rate_hz: Annotated[float, Field(gt=0.0, le=5000.0)] = 100.0
    status_rate_hz: PositiveFloat = 10.0
    telemetry: bool = False
    # Frame-aligned ticks (issue 16, docs/performance.md): "deadline" starts every tick at its
    # deadline; "frame" lets a tick start up to frame_wait_share of the period after its
    # deadline, at once when a camera frame arrives (one tick per period still; the
    # acceleration limits then use the actual time since the previous command).
    tick_align: Literal["deadline", "frame"] = "frame"
    frame_wait_share: Annotated[float, Field(ge=0.0, lt=1.0, allow_inf_nan=False)] = 0.6

    @property
    def frame_wait_s(self) -> float:
        """The longest wait for a frame after a deadline [s] (0 with deadline ticks)."""
        return self.frame_wait_share / self.rate_hz if self.tick_align == "frame" else 0.0


class WatchdogConfig(Strict):
    """Safety supervisor limits (docs/method.md section 7). No defaults: each must be written down."""

    # Bounded above (issue 11): timeouts <= MAX_WATCHDOG_S, validity <= MAX_VALIDITY_S.
    keypoint_timeout_s: WatchdogSeconds
    joint_state_timeout_s: WatchdogSeconds
    joint_state_fault_s: WatchdogSeconds
    solver_fail_limit: Annotated[int, Field(ge=1, le=1000)]
    overrun_fault_limit: Annotated[int, Field(ge=1, le=1000)]
    stall_timeout_s: WatchdogSeconds
    command_valid_for_s: Annotated[float, Field(gt=0.0, le=MAX_VALIDITY_S, allow_inf_nan=False)]
    deadman_required: bool
    deadman_timeout_s: WatchdogSeconds
    # Anything stamped later than now + this is refused and counted (``future``).
    future_stamp_tolerance_s: Annotated[
        float, Field(gt=0.0, le=MAX_FUTURE_TOLERANCE_S, allow_inf_nan=False)] = 0.05
    stop_cycles: Annotated[int, Field(ge=1)] = 3

    @model_validator(mode="after")
    def _check(self) -> WatchdogConfig:
        if not self.joint_state_timeout_s < self.joint_state_fault_s:
            raise ValueError("joint_state_timeout_s must be below joint_state_fault_s")
        return self


class TlsConfig(Strict):
    """Mutual TLS material for the Zenoh session (paths to PEM files, docs/security.md).

    One certificate per node, used both to listen and to connect; its common name is the
    node's role (``lapctl certs issue DIR ROLE NAME``). Checked at start-up.
    """

    # The deployment CA (``lapctl certs init``): the only issuer this node trusts.
    ca_path: Path
    # This node's certificate and private key (mode 0600).
    cert_path: Path
    key_path: Path
    # Check the name or address dialled against the peer certificate's subjectAltName.
    verify_name_on_connect: bool = True
    # A private key readable by group or others is refused unless this says so (issue 11).
    allow_group_readable_key: bool = False


class ZenohConfig(Strict):
    """One Zenoh session per process. Loopback-only by default."""

    mode: Literal["router", "peer", "client"] = "router"
    listen: list[str] = ["tcp/127.0.0.1:7447"]
    connect: list[str] = []
    multicast_scouting: bool = False
    lease_s: PositiveFloat = 1.0
    tls: TlsConfig | None = None
    # Per-role access control on the router (lapctl/security/roles.py); needs tls.
    access_control: bool = False
    # Plain TCP on a non-loopback address is refused unless this says so in so many words.
    lab_bench_insecure: bool = False

    @model_validator(mode="after")
    def _check_tls(self) -> ZenohConfig:
        if self.access_control and self.tls is None:
            raise ValueError("access_control matches certificate names: it needs [zenoh.tls]")
        for ep in [*self.listen, *self.connect]:
            if ep.split("/", 1)[0] in ("tls", "quic") and self.tls is None:
                raise ValueError(f"endpoint {ep!r} needs [zenoh.tls] (ca_path, cert_path, key_path)")
        return self


class AdapterConfig(Strict):
    """Which hardware adapter plugin to load (entry-point group ``lapctl.adapters``)."""

    name: str
    # Adapter-specific options, validated by the adapter's own model.
    options: dict[str, object] = {}


class RecorderConfig(Strict):
    enabled: bool = False
    directory: Path = Path("recordings")
    max_file_mb: PositiveFloat = 256.0
    flush_interval_s: PositiveFloat = 0.5


class ViewConfig(Strict):
    """The live view (lapctl/view, docs/view.md): a read-only Foxglove WebSocket server.

    ``listen`` is ``host:port``; a host other than loopback needs ``[zenoh.tls]`` (the server
    then serves ``wss://`` with that certificate) or the configuration is refused.
    """

    enabled: bool = False
    listen: str = "127.0.0.1:8765"
    # Messages per channel per second (the scene, the plots); never more than the loop's rate.
    rate_hz: Annotated[float, Field(gt=0.0, le=100.0)] = 30.0
    # How much of the executed image path the scene draws [s].
    trail_s: Annotated[float, Field(gt=0.0, le=60.0)] = 3.0
    # Write the view's channels into the flight recorder's files too (when it is enabled).
    record: bool = True

    @field_validator("listen")
    @classmethod
    def _check_listen(cls, v: str) -> str:
        host, port = split_host_port(v)
        if not 0 <= port <= 65535:
            raise ValueError(f"port {port} out of range")
        if not host:
            raise ValueError("listen needs a host, e.g. 127.0.0.1:8765")
        return v

    @property
    def host(self) -> str:
        return split_host_port(self.listen)[0]

    @property
    def port(self) -> int:
        return split_host_port(self.listen)[1]

    @property
    def loopback(self) -> bool:
        return is_loopback_host(self.host)


def split_host_port(text: str) -> tuple[str, int]:
    """``"host:port"`` (IPv6 in brackets: ``"[::1]:8765"``) as ``(host, port)``."""
    host, sep, port = text.strip().rpartition(":")
    if not sep or not port.isdigit():
        raise ValueError(f"{text!r} is not host:port")
    return host.strip("[]"), int(port)


def is_loopback_host(host: str) -> bool:
    """True for ``localhost`` and loopback addresses (127.0.0.0/8, ::1)."""
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class SimConfig(Strict):
    """Closed-loop simulation: the scenario to run and its seed."""

    scenario: str = "paper-sim"
    seed: int = 0
    realtime: bool = True


class LapctlConfig(Strict):
    """The whole configuration file."""

    robot: RobotConfig
    camera: CameraConfig
    fov: FovConfig
    controller: ControllerConfig
    gp: GPConfig = GPConfig()
    actuator: ActuatorConfig = ActuatorConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    loop: LoopConfig = LoopConfig()
    watchdog: WatchdogConfig
    zenoh: ZenohConfig = ZenohConfig()
    adapter: AdapterConfig | None = None
    recorder: RecorderConfig = RecorderConfig()
    sim: SimConfig = SimConfig()
    view: ViewConfig = ViewConfig()

    @model_validator(mode="after")
    def _check(self) -> LapctlConfig:
        c = self.fov.center_px or [self.camera.u0_px, self.camera.v0_px]
        w, h = self.camera.width_px, self.camera.height_px
        if not (0 <= c[0] <= w and 0 <= c[1] <= h):
            raise ValueError(f"fov centre {c} lies outside the {w}x{h} image")
        if self.controller.prediction_step_s < 0.5 / self.loop.rate_hz:
            raise ValueError("controller.prediction_step_s is shorter than half a loop period")
        if not math.isfinite(self.fov.radius_px):
            raise ValueError("fov.radius_px must be finite")
        if not self.view.loopback and self.zenoh.tls is None:
            raise ValueError(
                f"view.listen {self.view.listen!r} is not loopback: it needs [zenoh.tls] "
                "(the view then serves wss:// with that certificate)")
        return self

    @property
    def fov_center_px(self) -> tuple[float, float]:
        c = self.fov.center_px or [self.camera.u0_px, self.camera.v0_px]
        return (float(c[0]), float(c[1]))
