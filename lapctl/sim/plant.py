"""The simulated plant: the true (disturbed) arm, the camera on it and the moving instruments.

The controller keeps the nominal model from the config; this plant moves the TRUE arm (DH table
perturbed per the scenario) with friction, cable lag, payload deflection and velocity noise, and
delivers keypoint frames at the camera rate after a latency, with pixel noise and dropouts.
``nominal=True`` switches every disturbance off: the undisturbed twin that gives the ground truth.

Randomness: one numpy Generator per stream (DH, process noise, image noise, dropouts, instrument
jitter), each seeded from ``(seed, stream)``, so switching one disturbance off leaves the others'
draws unchanged. Instrument motion depends on the seed only (the same in both twins).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from lapctl.camera.eye_in_hand import EyeInHand
from lapctl.config.models import LapctlConfig
from lapctl.estimation.virtual_point import virtual_point
from lapctl.exceptions import ConfigError
from lapctl.kinematics.pivot import PivotEstimate, calibrate_trocar, simulate_pivots
from lapctl.kinematics.rcm import RcmModel
from lapctl.kinematics.transforms import invert_transform
from lapctl.messages import Keypoint, KeypointFrame, Target
from lapctl.sim.paths import ScriptedPath, TipPath
from lapctl.sim.replay import csv_path, endovis_path
from lapctl.sim.scenario import (
    CsvInstrument,
    Disturbances,
    EndoVisInstrument,
    Scenario,
    ScriptedInstrument,
)
from lapctl.sim.trocar import BodyWallModel, sim_trocar

Array = NDArray[np.float64]

GRAVITY_IN_BASE_M_S2 = np.array([0.0, 0.0, -9.81])
# Fixed stream numbers: adding a stream must not renumber the others.
STREAMS = {"dh": 0, "process": 1, "image": 2, "dropout": 3, "instrument": 4, "hand_eye": 5, "kinematics": 6,
           "ft_sensor": 7, "trocar_calibration": 8}
_EPS_S = 1e-9


def stream_rng(seed: int, stream: str) -> np.random.Generator:
    """The Generator of one randomness stream of a seed."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), STREAMS[stream]]))


def effective_disturbances(d: Disturbances, nominal: bool) -> Disturbances:
    """``d`` with every ``enabled`` switched off when ``nominal``."""
    if not nominal:
        return d
    off = {
        name: getattr(d, name).model_copy(update={"enabled": False})
        for name in type(d).model_fields
    }
    return d.model_copy(update=off)


def _axis_angle(axis: Array, angle_rad: float) -> Array:
    """Rotation matrix of ``angle_rad`` about the unit ``axis`` (Rodrigues)."""
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.asarray(np.eye(3) + math.sin(angle_rad) * K + (1.0 - math.cos(angle_rad)) * (K @ K))


def friction_velocity(qd: Array, coulomb_rad_s: float, viscous_ratio: float) -> Array:
    """Velocity left after friction: ``sign(qd) max(|qd| - coulomb, 0) (1 - viscous_ratio)``."""
    return np.sign(qd) * np.maximum(np.abs(qd) - coulomb_rad_s, 0.0) * (1.0 - viscous_ratio)


def friction_velocity_inverse(v: Array, coulomb_rad_s: float, viscous_ratio: float) -> Array:
    """The command whose :func:`friction_velocity` is ``v``: ``sign(v) (coulomb + |v| / (1 -
    viscous_ratio))`` (a dead band makes even a small velocity need more than ``coulomb``);
    zero for zero."""
    v = np.asarray(v, dtype=float)
    return np.asarray(np.sign(v) * (coulomb_rad_s + np.abs(v) / (1.0 - viscous_ratio)))


@dataclass
class SimObservation:
    """What the plant shows at ``t_s``.

    ``q_rad`` / ``qd_rad_s``: joint state as the robot reports it (motor side) [rad, rad/s].
    ``keypoints``: a camera frame whose delivery time has come (else None), stamped at capture
    in sim-time ns. ``target``: the current target as the controller knows it (``p_in_base_m``
    registered through the nominal model at the start view). ``true_*``: noise-free ground truth
    of the tracked point in the true camera (None when it is behind the camera).
    """

    t_s: float
    q_rad: Array
    qd_rad_s: Array
    keypoints: KeypointFrame | None
    tips_in_base_m: dict[str, tuple[float, float, float]]
    target: Target | None
    true_s_px: tuple[float, float] | None
    true_depth_m: float | None
    camera_position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    true_tips_px: dict[str, tuple[float, float]] = field(default_factory=dict)
    true_target_px: tuple[float, float] | None = None
    target_phase: str = "transit"
    # The true shaft against the port's rest point (lapctl/sim/trocar.py) [m].
    rcm_error_m: float = 0.0
    rcm_insertion_m: float = 0.0
    # The body wall's force on the shaft as a flange F/T sensor reads it (gravity compensated,
    # plus the scenario's sensor noise) [N] in the TRUE flange frame; None without a wall.
    wall_force_in_flange_n: tuple[float, float, float] | None = None


@dataclass
class _Pending:
    deliver_t_s: float
    frame: KeypointFrame


class SimPlant:
    """The true arm + camera + instruments, stepped by the caller (lockstep with the controller).

    Frames: instrument scenes are placed per ``scenario.anchor`` (see :class:`Scenario`).
    """

    def __init__(
        self, cfg: LapctlConfig, scenario: Scenario, seed: int, nominal: bool = False
    ) -> None:
        self.cfg = cfg
        self.scenario = scenario
        self.seed = int(seed)
        self.nominal = nominal
        self.dist = effective_disturbances(scenario.disturbances, nominal)
        d = self.dist

        self.nominal_model = EyeInHand.from_config(cfg)
        arm = self.nominal_model.arm
        if d.dh_perturbation.enabled and d.dh_perturbation.rel > 0.0:
            arm = arm.perturbed(d.dh_perturbation.rel, stream_rng(self.seed, "dh"))
        self.true_model = EyeInHand.from_config(cfg, arm)
        he = d.hand_eye
        if he.enabled and (he.rotation_deg > 0.0 or he.translation_m > 0.0):
            rng_he = stream_rng(self.seed, "hand_eye")
            axis, shift = rng_he.normal(size=3), rng_he.normal(size=3)
            R_err = _axis_angle(axis / np.linalg.norm(axis), math.radians(he.rotation_deg))
            T_err = np.eye(4)
            T_err[:3, :3] = R_err
            T_err[:3, 3] = he.translation_m * shift / np.linalg.norm(shift)
            self.true_model = EyeInHand(
                arm, self.true_model.T_camera_in_flange @ T_err, self.true_model.camera
            )
        self._depth_scale = 1.0 + (d.depth_bias.rel if d.depth_bias.enabled else 0.0)
        self.n: int = arm.n
        self._q_min = np.asarray(cfg.robot.q_min_rad, dtype=float)
        # The port: on the true shaft at the start pose (under the payload's sag, before the
        # wall pushes); the body wall pushes back when the shaft leaves it.
        self._wall = BodyWallModel(None, d.body_wall)
        q_start = self._link_angles(np.asarray(cfg.robot.q_home_rad, dtype=float))
        self.true_rcm = sim_trocar(
            cfg, scenario, arm, self.true_model.T_camera_in_flange, q_start
        )
        self._wall = BodyWallModel(self.true_rcm, d.body_wall)
        self._q_max = np.asarray(cfg.robot.q_max_rad, dtype=float)

        self._rng_process = stream_rng(self.seed, "process")
        self._rng_image = stream_rng(self.seed, "image")
        self._rng_dropout = stream_rng(self.seed, "dropout")
        self._rng_kin = stream_rng(self.seed, "kinematics")
        self._rng_ft = stream_rng(self.seed, "ft_sensor")
        rng_inst = stream_rng(self.seed, "instrument")

        self.t_s: float = 0.0
        self._q_motor = np.asarray(cfg.robot.q_home_rad, dtype=float).copy()
        self._qd_lag = np.zeros(self.n)
        self._qd_noise = np.zeros(self.n)
        self._q_link = self._link_angles(self._q_motor)
        #: :meth:`_true_residual` of the last :meth:`step` (2,) [f-units/s].
        self.last_true_residual = np.full(2, np.nan)

        # Scene placement: the true camera at the start pose sees what the nominal one would.
        T_true_home = self.true_model.camera_pose(self._q_link)
        T_nom_home = self.nominal_model.camera_pose(self._q_motor)
        self._T_scene_camera = T_true_home
        if scenario.anchor == "view":
            self._T_scene_base = T_true_home @ invert_transform(T_nom_home)
        else:
            self._T_scene_base = np.eye(4)
        # What the controller's model believes about base coordinates (targets, tips).
        self._T_true_to_nominal = invert_transform(self._T_scene_base)

        self.tool_ids: list[str] = [i.id for i in scenario.instruments]
        self._paths: dict[str, TipPath] = {}
        self._path_frame: dict[str, str] = {}
        for inst in scenario.instruments:
            path: TipPath
            if isinstance(inst, ScriptedInstrument):
                # One child Generator per instrument: adding a tool keeps the others' jitter.
                path = ScriptedPath(inst, np.random.default_rng(rng_inst.integers(2**63)))
                frame = inst.frame
            elif isinstance(inst, EndoVisInstrument):
                path = endovis_path(inst, self.true_model.camera)
                frame = "camera_home"
            elif isinstance(inst, CsvInstrument):
                path = csv_path(inst)
                frame = inst.frame
            else:  # pragma: no cover - the union is closed
                raise TypeError(type(inst))
            self._paths[inst.id] = path
            self._path_frame[inst.id] = frame

        self._targets_true: dict[str, Array] = {
            t.id: self._scene_to_base(np.asarray(t.p_m, dtype=float), t.frame)
            for t in scenario.targets
        }
        self._check_base_paths(cfg, scenario)
        tracked_path = self._paths[scenario.tracked.tip_id]
        if isinstance(tracked_path, ScriptedPath):
            self._schedule = tracked_path.target_schedule(scenario.initial_target)
        else:
            self._schedule = [(0.0, scenario.initial_target, "transit")]

        self.duration_s: float = (
            scenario.duration_s
            if scenario.duration_s is not None
            else max(p.end_s for p in self._paths.values())
        )
        if not self.duration_s > 0.0:
            raise ValueError(f"scenario {scenario.name}: duration is {self.duration_s} s")

        rate = scenario.sensor.frame_rate_hz or cfg.camera.frame_rate_hz
        self.frame_period_s = 1.0 / rate
        self.latency_s = d.latency.latency_s if d.latency.enabled else 0.0
        self.noise_std_px = (
            cfg.camera.f_px * d.image_noise.std_m / cfg.camera.working_depth_m
            if d.image_noise.enabled
            else 0.0
        )
        self._next_capture = 0
        self._pending: deque[_Pending] = deque()
        self._dropout_left: dict[str, int] = dict.fromkeys(self.tool_ids, 0)
        self.frames_captured = 0
        self.frames_superseded = 0
        self.detections_dropped = 0
        self._capture_due()

    # ------------------------------------------------------------------ state

    @property
    def q_rad(self) -> Array:
        """True link angles [rad] (motor angles plus the payload deflection)."""
        return self._q_link.copy()

    @property
    def q_motor_rad(self) -> Array:
        """Motor-side joint angles [rad], what the robot reports."""
        return self._q_motor.copy()

    def actuator_state(self) -> Array:
        """The TRUE lag state: the motor velocity the cable lag has reached (n,) [rad/s]
        (noise-free; ``observe().qd_rad_s`` adds the step's process noise)."""
        return self._qd_lag.copy()

    @property
    def done(self) -> bool:
        """True once the scenario's duration is reached."""
        return self.t_s >= self.duration_s - _EPS_S

    def T_camera_in_base(self) -> Array:
        """True camera pose now, 4x4."""
        return self.true_model.camera_pose(self._q_link)

    def _check_base_paths(self, cfg: LapctlConfig, scenario: Scenario) -> None:
        """A tip path given in ``base`` is written for one arm's base frame: it must start in
        front of THIS arm's camera and inside its image at the start pose (the nominal model's
        view), else the scenario does not fit the arm (:class:`ConfigError`, with the TOML
        path). ``camera_home`` paths fit every arm by construction."""
        T = self.nominal_model.camera_pose(np.asarray(cfg.robot.q_home_rad, dtype=float))
        R, o = T[:3, :3], T[:3, 3]
        cam = self.nominal_model.camera
        w, h = cfg.camera.width_px, cfg.camera.height_px
        problems: list[tuple[str, str]] = []
        for i, inst in enumerate(scenario.instruments):
            if self._path_frame[inst.id] != "base":
                continue
            pc = R.T @ (self._paths[inst.id].position(0.0) - o)
            if pc[2] > 1e-6:
                u, v = cam.project(pc)
                if 0.0 <= u <= w and 0.0 <= v <= h:
                    continue
                where = f"at ({u:.0f}, {v:.0f}) px, outside the {w} x {h} image"
            else:
                where = f"{-pc[2]:.3f} m behind the camera"
            problems.append((
                f"instruments[{i}].frame",
                f"{inst.id}'s path is in frame \"base\" and starts {where} of robot "
                f"{cfg.robot.name} at its start pose: base-frame paths fit the arm they were "
                "written for only; give them in frame \"camera_home\" or use that arm"))
        if problems:
            raise ConfigError(f"scenario {scenario.name} does not fit robot {cfg.robot.name}",
                              problems)

    def tip_in_base(self, tool: str, t_s: float) -> Array:
        """True base-frame position of a tool tip at ``t_s`` [m]."""
        return self._scene_to_base(self._paths[tool].position(t_s), self._path_frame[tool])

    def kinematic_tips(self, t_s: float) -> dict[str, tuple[float, float, float]]:
        """What ``in/instruments`` reports at ``t_s`` (scenario ``kinematics``): every tip at
        ``t_s - latency_s`` in ``base`` as the controller's model knows it (the same registration
        as the targets), plus white noise ``std_m`` [m]. Empty when the spec is off."""
        k = self.scenario.kinematics
        if not k.enabled:
            return {}
        t_meas = max(t_s - k.latency_s, 0.0)
        A = self._T_true_to_nominal
        out = {}
        for tool in self.tool_ids:
            p = A[:3, :3] @ self.tip_in_base(tool, t_meas) + A[:3, 3]
            p = p + self._rng_kin.normal(0.0, 1.0, 3) * k.std_m
            out[tool] = (float(p[0]), float(p[1]), float(p[2]))
        return out

    def current_target(self, t_s: float) -> tuple[str | None, str]:
        """``(target id, phase)`` at ``t_s``."""
        tid, phase = self._schedule[0][1], self._schedule[0][2]
        for t0, i, ph in self._schedule:
            if t0 <= t_s + _EPS_S:
                tid, phase = i, ph
        return tid, phase

    def _scene_to_base(self, p: Array, frame: str) -> Array:
        T = self._T_scene_camera if frame == "camera_home" else self._T_scene_base
        return T[:3, :3] @ p + T[:3, 3]

    def _payload_sag(self, q_motor: Array) -> Array:
        """The payload's joint deflection at ``q_motor`` [rad] (zeros when off)."""
        pl = self.dist.payload
        if not pl.enabled or pl.mass_kg == 0.0 or pl.compliance_rad_per_nm == 0.0:
            return np.zeros_like(q_motor)
        J = self.true_model.arm.jacobian(q_motor, self.true_model.T_camera_in_flange)
        tau_nm = J[:3].T @ (pl.mass_kg * GRAVITY_IN_BASE_M_S2)
        return np.asarray(pl.compliance_rad_per_nm * tau_nm, dtype=float)

    def _link_angles(self, q_motor: Array) -> Array:
        """Motor angles plus the payload's and then the body wall's deflection."""
        q = q_motor + self._payload_sag(q_motor)
        if self._wall.enabled:
            q = q + self._wall.deflection(q)
        return q

    def calibrated_trocar(self) -> PivotEstimate:
        """What ``lapctl calibrate trocar`` gives a user of this plant (scenario
        ``[trocar] controller_point = "calibrated"``): the TRUE arm pivoted by hand about the
        true port (:func:`simulate_pivots` on the true shaft, under the payload's sag; the shaft
        in the port, so the wall does not push), its reported motor angles plus encoder noise,
        intersected through the NOMINAL kinematics of the config."""
        spec = self.scenario.trocar
        rng = stream_rng(self.seed, "trocar_calibration")
        q0 = self._link_angles(np.asarray(self.cfg.robot.q_home_rad, dtype=float))
        Q_link = simulate_pivots(self.true_rcm, q0, spec.calibration_pivots, rng)
        Q = np.empty_like(Q_link)
        for k, ql in enumerate(Q_link):
            qm = ql.copy()
            for _ in range(3):  # link = motor + sag(motor): a fixed point, sag is small
                qm = ql - self._payload_sag(qm)
            Q[k] = qm + rng.normal(0.0, spec.calibration_noise_rad, ql.shape[0])
        return calibrate_trocar(RcmModel.from_config(self.cfg, self.nominal_model.arm), Q)

    # ------------------------------------------------------------------ stepping

    def step(self, qd_cmd: Array, dt_s: float) -> None:
        """Apply the joint velocity command ``qd_cmd`` [rad/s] for ``dt_s`` [s].

        The realized velocity is the command after friction, through the first-order cable lag
        (integrated exactly per substep), plus the process noise drawn once for this step.
        Motor angles stop at the joint position limits (hard stops).
        """
        qd = np.asarray(qd_cmd, dtype=float)
        if qd.shape != (self.n,) or not np.all(np.isfinite(qd)):
            raise ValueError(f"qd_cmd must be {self.n} finite values, got {qd_cmd!r}")
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be positive, got {dt_s}")
        d = self.dist
        v = friction_velocity(qd, d.friction.coulomb_rad_s, d.friction.viscous_ratio) if (
            d.friction.enabled
        ) else qd
        pn = d.process_noise
        if pn.enabled and pn.joint_velocity_std_rad_s > 0.0:
            self._qd_noise = self._rng_process.normal(0.0, pn.joint_velocity_std_rad_s, self.n)
            if pn.only_while_moving:
                self._qd_noise[qd == 0.0] = 0.0
        else:
            self._qd_noise = np.zeros(self.n)
        tau = d.cable_elasticity.time_constant_s if d.cable_elasticity.enabled else 0.0
        t0, q_motor0, q_link0 = self.t_s, self._q_motor.copy(), self._q_link.copy()
        t_end = self.t_s + dt_s
        sub = self.scenario.plant_substep_s
        while self.t_s < t_end - _EPS_S:
            t_cap = self._next_capture * self.frame_period_s
            h = min(sub, t_end - self.t_s)
            if self.t_s < t_cap < self.t_s + h:
                h = t_cap - self.t_s
            self._integrate(v, tau, h)
            self.t_s += h
            if abs(self.t_s - t_cap) < _EPS_S:
                self.t_s = t_cap
            self._capture_due()
        self.t_s = t_end
        self._q_link = self._link_angles(self._q_motor)
        self._capture_due()
        self.last_true_residual = self._true_residual(t0, q_motor0, q_link0, qd, dt_s)

    # ------------------------------------------------------------------ ground truth of the GP

    def _true_residual(
        self, t_s: float, q_motor0: Array, q_link0: Array, qd_cmd: Array, dt_s: float
    ) -> Array:
        """The model residual the GP should learn over the step just taken (EQy, noise-free).

        ``(s(T_1, p) - s(T_0, p)) / dt - J_s^nom u`` [f-units/s]: the image motion of the tracked
        point caused by the TRUE camera motion over the step (the instruments held at ``t_s``),
        minus the nominal model's ``J_s u`` for the same command ``u``, reported joint angles
        and true point and depth at the step's start. NaN when the point has no projection.
        """
        a = self._tracked_px(self.true_model.camera_pose(q_link0), t_s)
        b = self._tracked_px(self.true_model.camera_pose(self._q_link), t_s)
        if a is None or b is None:
            return np.full(2, np.nan)
        (s_a, d_a), (s_b, _) = a, b
        _, J_r = self.nominal_model.camera_jacobian(q_motor0)
        J_nom = self.nominal_model.image_jacobian(s_a, d_a, J_r)
        return np.asarray(((s_b - s_a) / dt_s - J_nom @ qd_cmd) / self.cfg.camera.f_px)

    def _tracked_px(self, T: Array, t_s: float) -> tuple[Array, float] | None:
        """The tracked point [px] and its depth [m] seen by a camera at pose ``T`` at ``t_s``."""
        R, o = T[:3, :3], T[:3, 3]
        cam = self.true_model.camera
        tips_px: dict[str, Array] = {}
        tips_d: dict[str, float] = {}
        for tool in self.tool_ids:
            pc = R.T @ (self.tip_in_base(tool, t_s) - o)
            if pc[2] > 1e-6:
                tips_px[tool] = cam.project(pc)
                tips_d[tool] = float(pc[2])
        s_tgt: Array | None = None
        d_tgt: float | None = None
        tid, _ = self.current_target(t_s)
        if tid is not None:
            pc = R.T @ (self._targets_true[tid] - o)
            if pc[2] > 1e-6:
                s_tgt, d_tgt = cam.project(pc), float(pc[2])
        s, d = self._tracked_truth(tips_px, tips_d, s_tgt, d_tgt)
        if s is None or d is None:
            return None
        return np.array(s), d

    def oracle_residual(self, J_f: Array, U: Array, dt_s: float, t_s: float | None = None) -> Array:
        """The TRUE plant's residual along a planned command sequence (the ``oracle`` variant).

        ``U`` (Np, n) joint velocity commands, one per prediction step of ``dt_s`` [s], from the
        plant's state now (motor angles, cable-lag velocity); ``J_f`` (2, n) the controller's
        image Jacobian [f-units/rad]. Returns ``mu`` (Np, 2) [f-units/s] such that
        ``s_i+1 = s_i + dt (J_f u_i + s_dot_inst + mu_i)`` is the true plant's image motion of the
        tracked point (exact DH, friction, cable lag, payload; no noise): the mean a perfect
        residual model would give the QP. The instruments are held at ``t_s`` (default now).
        """
        U = np.asarray(U, dtype=float)
        t = self.t_s if t_s is None else t_s
        d = self.dist
        tau = d.cable_elasticity.time_constant_s if d.cable_elasticity.enabled else 0.0
        q_motor, qd_lag = self._q_motor.copy(), self._qd_lag.copy()
        mu = np.zeros((U.shape[0], 2))
        prev = self._tracked_px(self.true_model.camera_pose(self._link_angles(q_motor)), t)
        if prev is None:
            return mu
        f = self.cfg.camera.f_px
        for i, u in enumerate(U):
            v = friction_velocity(u, d.friction.coulomb_rad_s, d.friction.viscous_ratio) if (
                d.friction.enabled
            ) else u
            if tau > 0.0:
                e = math.exp(-dt_s / tau)
                q_motor = q_motor + v * dt_s + (qd_lag - v) * tau * (1.0 - e)
                qd_lag = v + (qd_lag - v) * e
            else:
                q_motor = q_motor + v * dt_s
            q_motor = np.clip(q_motor, self._q_min, self._q_max)
            nxt = self._tracked_px(self.true_model.camera_pose(self._link_angles(q_motor)), t)
            if nxt is None:
                break
            mu[i] = (nxt[0] - prev[0]) / (f * dt_s) - J_f @ u
            prev = nxt
        return mu

    def _integrate(self, v: Array, tau: float, h: float) -> None:
        if tau > 0.0:
            e = math.exp(-h / tau)
            dq = v * h + (self._qd_lag - v) * tau * (1.0 - e)
            self._qd_lag = v + (self._qd_lag - v) * e
        else:
            dq = v * h
            self._qd_lag = v.copy()
        q = self._q_motor + dq + self._qd_noise * h
        hit = (q < self._q_min) | (q > self._q_max)
        if np.any(hit):
            q = np.clip(q, self._q_min, self._q_max)
            self._qd_lag[hit] = 0.0
        self._q_motor = q

    # ------------------------------------------------------------------ camera

    def _capture_due(self) -> None:
        while self._next_capture * self.frame_period_s <= self.t_s + _EPS_S:
            t_cap = self._next_capture * self.frame_period_s
            self._capture(t_cap)
            self._next_capture += 1

    def _capture(self, t_cap: float) -> None:
        q_link = self._link_angles(self._q_motor)
        T = self.true_model.camera_pose(q_link)
        R, o = T[:3, :3], T[:3, 3]
        cam = self.true_model.camera
        points = []
        dp = self.dist.dropouts
        for tool in self.tool_ids:
            # Draw every stream's numbers whatever happens, so one stream never shifts another.
            noise = self._rng_image.normal(0.0, 1.0, 2) * self.noise_std_px
            u_drop = self._rng_dropout.random()
            dropped = False
            if dp.enabled:
                if self._dropout_left[tool] > 0:
                    dropped = True
                    self._dropout_left[tool] -= 1
                elif u_drop < dp.probability:
                    dropped = True
                    self._dropout_left[tool] = dp.burst_frames - 1
            p_cam = R.T @ (self.tip_in_base(tool, t_cap) - o)
            if p_cam[2] <= 1e-6:
                continue
            s = cam.project(p_cam)
            if not (0.0 <= s[0] < cam.width_px and 0.0 <= s[1] < cam.height_px):
                continue
            if dropped:
                self.detections_dropped += 1
                continue
            points.append(
                Keypoint(
                    id=tool,
                    u_px=float(s[0] + noise[0]),
                    v_px=float(s[1] + noise[1]),
                    depth_m=float(p_cam[2]) * self._depth_scale,
                    conf=1.0,
                )
            )
        frame = KeypointFrame(frame_stamp_ns=round(t_cap * 1e9), points=tuple(points))
        self._pending.append(_Pending(t_cap + self.latency_s, frame))
        self.frames_captured += 1

    # ------------------------------------------------------------------ observation

    def observe(self) -> SimObservation:
        """The robot's joint state, a newly delivered camera frame (if any) and the ground truth."""
        frame = None
        while self._pending and self._pending[0].deliver_t_s <= self.t_s + _EPS_S:
            if frame is not None:
                self.frames_superseded += 1
            frame = self._pending.popleft().frame
        t = self.t_s
        T = self.true_model.camera_pose(self._q_link)
        R, o = T[:3, :3], T[:3, 3]
        cam = self.true_model.camera
        tips = {tool: self.tip_in_base(tool, t) for tool in self.tool_ids}
        tips_px: dict[str, Array] = {}
        tips_d: dict[str, float] = {}
        for tool, p in tips.items():
            pc = R.T @ (p - o)
            if pc[2] > 1e-6:
                tips_px[tool] = cam.project(pc)
                tips_d[tool] = float(pc[2])
        tid, phase = self.current_target(t)
        target = None
        s_tgt: Array | None = None
        d_tgt: float | None = None
        if tid is not None:
            p_true = self._targets_true[tid]
            p_nom = self._T_true_to_nominal[:3, :3] @ p_true + self._T_true_to_nominal[:3, 3]
            target = Target(
                id=tid, p_in_base_m=(float(p_nom[0]), float(p_nom[1]), float(p_nom[2])), phase=phase
            )
            pc = R.T @ (p_true - o)
            if pc[2] > 1e-6:
                s_tgt, d_tgt = cam.project(pc), float(pc[2])
        true_s, true_d = self._tracked_truth(tips_px, tips_d, s_tgt, d_tgt)
        e_rcm, d_rcm = self.true_rcm.error(self._q_link)
        force = None
        if self._wall.enabled:
            # F = k e on the shaft, toward the port (lapctl/sim/trocar.py), read in the flange.
            R_fl = self.true_model.arm.fk(self._q_link)[:3, :3]
            f = R_fl.T @ (self.dist.body_wall.stiffness_n_per_m * e_rcm)
            std = self.scenario.trocar.force_sensor_std_n
            if std > 0.0:
                f = f + self._rng_ft.normal(0.0, std, 3)
            force = (float(f[0]), float(f[1]), float(f[2]))
        return SimObservation(
            t_s=t,
            q_rad=self._q_motor.copy(),
            qd_rad_s=self._qd_lag + self._qd_noise,
            keypoints=frame,
            tips_in_base_m={k: (float(v[0]), float(v[1]), float(v[2])) for k, v in tips.items()},
            target=target,
            true_s_px=true_s,
            true_depth_m=true_d,
            camera_position_m=(float(o[0]), float(o[1]), float(o[2])),
            true_tips_px={k: (float(v[0]), float(v[1])) for k, v in tips_px.items()},
            true_target_px=None if s_tgt is None else (float(s_tgt[0]), float(s_tgt[1])),
            target_phase=phase,
            rcm_error_m=float(np.sqrt(e_rcm @ e_rcm)),
            rcm_insertion_m=d_rcm,
            wall_force_in_flange_n=force,
        )

    def _tracked_truth(
        self,
        tips_px: dict[str, Array],
        tips_d: dict[str, float],
        s_tgt: Array | None,
        d_tgt: float | None,
    ) -> tuple[tuple[float, float] | None, float | None]:
        scn = self.scenario
        if scn.tracked.mode == "tip":
            tool = scn.tracked.tip_id
            if tool not in tips_px:
                return None, None
            s = tips_px[tool]
            return (float(s[0]), float(s[1])), tips_d[tool]
        # The same weighting the controller's estimator applies (docs/method.md section 5).
        used = {k: (v, tips_d[k]) for k, v in tips_px.items() if k in scn.tracked_tools}
        tgt = None if s_tgt is None or d_tgt is None else (s_tgt, d_tgt)
        est = self.cfg.estimator
        vp = virtual_point(used, tgt, est.target_weight_max, est.target_weight_distance_px)
        if vp is None:
            return None, None
        return (float(vp.s_px[0]), float(vp.s_px[1])), float(vp.depth_m)


__all__ = [
    "STREAMS",
    "SimObservation",
    "SimPlant",
    "effective_disturbances",
    "friction_velocity",
    "friction_velocity_inverse",
    "stream_rng",
]
