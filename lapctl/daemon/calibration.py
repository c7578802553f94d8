"""GP offline initialization (issue 4 item 6): a small excitation through the adapter, recording
the residual samples the controller forms between camera frames.

:class:`ExcitationController` stands in for the controller inside the normal :class:`Daemon`
loop, so the excitation passes the same supervisor, watchdog rules and safety filter as any
command. It still runs the real :class:`lapctl.controller.Controller` on every cycle for its
estimation and its residual-sample formation (the exact online definition of ``z`` and ``y``,
docs/method.md section 6), and collects every sample that controller hands to its GP.

Excitation: per joint ``u_j(t) = a_j w(t) sin(2 pi f_j t + phi_j)``, ``a_j`` a fraction of the
joint's velocity limit, distinct frequencies, a raised-cosine fade ``w`` in and out. Position
excursions stay at ``a_j / (2 pi f_j)`` (tens of mrad); the excitation fades out early when the
tracked point's FoV margin drops below ``min_margin_frac`` of the radius (the view is kept) or
any joint gets within twice the margin of a limit. With a software RCM (``robot.rcm =
"software"``) the excitation is projected onto the joint motions that keep the shaft in the
trocar (the null space of the lateral RCM Jacobian), with a pull back onto the port: a scope in
the port is never levered by a calibration.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from lapctl.config.models import LapctlConfig
from lapctl.controller.types import CycleOutput
from lapctl.kinematics.rcm import RcmModel
from lapctl.messages import CycleStatus
from lapctl.spine.fov import fov_margin_px

Array = np.ndarray


class ExcitationController:
    """The daemon's controller during calibration (see the module docstring)."""

    def __init__(
        self,
        cfg: LapctlConfig,
        controller: Any,
        samples: int,
        amplitude_frac: float = 0.1,
        fade_s: float = 0.5,
        min_margin_frac: float = 0.3,
        on_done: Callable[[], None] | None = None,
    ) -> None:
        self.cfg = cfg
        self.ctrl = controller
        self.strategy = f"calibrate({controller.strategy})"
        self.n = cfg.robot.n_joints
        self.target_samples = samples
        qd_max = np.asarray(cfg.robot.qd_max_rad_s, dtype=float)
        self.amp_rad_s = amplitude_frac * qd_max
        self.freq_hz = 0.3 + 0.11 * np.arange(self.n)
        self.phase_rad = np.pi * np.arange(self.n) / self.n
        self.fade_s = fade_s
        self.min_margin_px = min_margin_frac * cfg.fov.radius_px
        r = cfg.robot
        guard = 2.0 * r.joint_limit_margin_rad
        self.q_lo = np.asarray(r.q_min_rad) + guard
        self.q_hi = np.asarray(r.q_max_rad) - guard
        self.c_px = np.asarray(cfg.fov_center_px, dtype=float)
        # The excitation's own pivot model (the configured port, not the adapted point).
        self._pivot = RcmModel.from_config(cfg) if r.rcm == "software" else None
        self.on_done = on_done
        self.Z: list[Array] = []
        self.Y: list[Array] = []
        self._t0_ns: int | None = None
        self._fade_from_s: float | None = None
        self.stop_reason = ""
        self.finished = False
        self.counters = {"cycles": 0, "samples": 0, "samples_rejected": 0}
        # Collect every residual sample the real controller forms (its GP window is short).
        controller.gp.on_sample.append(self._on_sample)

    def _on_sample(self, z: Array, y: Array, ok: bool) -> None:
        """The GP's sample hook: keep the sample while the excitation runs at full amplitude."""
        collecting = self._t0_ns is not None and self._fade_from_s is None
        if ok and collecting and len(self.Z) < self.target_samples:
            self.Z.append(np.array(z, dtype=float))
            self.Y.append(np.array(y, dtype=float))
            self.counters["samples"] += 1
            if len(self.Z) >= self.target_samples:
                self._finish("collected")
        elif not ok:
            self.counters["samples_rejected"] += 1

    @property
    def rcm(self) -> RcmModel | None:
        """The wrapped controller's trocar model (what the tick checks the filter against)."""
        return self.ctrl.rcm

    # ---------------------------------------------------------------- the controller's port

    def set_strategy(self, name: str) -> None:
        self.ctrl.set_strategy(name)
        self.strategy = f"calibrate({name})"

    def reset(self) -> None:
        self.ctrl.reset()
        self._t0_ns = None
        self._fade_from_s = None

    def on_keypoints(self, frame: Any, now_ns: int) -> None:
        self.ctrl.on_keypoints(frame, now_ns)

    def on_target(self, target: Any) -> None:
        self.ctrl.on_target(target)

    def on_instruments(
        self, tips: dict[str, tuple[float, float, float]], stamp_ns: int | None = None
    ) -> None:
        self.ctrl.on_instruments(tips, stamp_ns)

    def on_wall_force(self, f_in_flange_n: Array | None, why: str = "") -> None:
        self.ctrl.on_wall_force(f_in_flange_n, why)

    def step(self, q: Array, now_ns: int, qd_meas: Array | None = None) -> CycleOutput:
        """The real controller's estimate and status, the excitation as the command."""
        self.counters["cycles"] += 1
        out: CycleOutput = self.ctrl.step(q, now_ns, qd_meas)
        if out.status in (CycleStatus.NO_STATE, CycleStatus.VIEW_LOST):
            self._set_commanded(np.zeros(self.n))
            return out
        if self._t0_ns is None:
            self._t0_ns = now_ns
        t_s = (now_ns - self._t0_ns) * 1e-9
        if out.s_px is not None and self._fade_from_s is None:
            margin = fov_margin_px(out.s_px, self.c_px, self.cfg.fov.radius_px)
            if margin < self.min_margin_px:
                self._begin_fade(t_s, f"FoV margin {margin:.0f} px")
        if self._fade_from_s is None and (np.any(q < self.q_lo) or np.any(q > self.q_hi)):
            self._begin_fade(t_s, "near a joint limit")
        qd = self.excitation(t_s)
        if self._pivot is not None:
            qd = self.rcm_consistent(q, qd)
        self._set_commanded(qd)
        return CycleOutput(qd=qd, status=CycleStatus.OK, s_px=out.s_px, h_px2=out.h_px2,
                           sigma_s_px=out.sigma_s_px, active=True, stage_us=out.stage_us)

    def note_applied(self, qd: Array, now_ns: int) -> None:
        self.ctrl.note_applied(qd, now_ns)

    # ---------------------------------------------------------------- excitation

    def excitation(self, t_s: float) -> Array:
        """The excitation velocity [rad/s] at ``t_s`` since it started, shape (n,)."""
        w = 0.5 - 0.5 * math.cos(math.pi * min(t_s / self.fade_s, 1.0))
        if self._fade_from_s is not None:
            k = (t_s - self._fade_from_s) / self.fade_s
            if k >= 1.0:
                self._finish(self.stop_reason or "faded out")
                return np.zeros(self.n)
            w *= 0.5 + 0.5 * math.cos(math.pi * k)
        return np.asarray(
            w * self.amp_rad_s * np.sin(2.0 * np.pi * self.freq_hz * t_s + self.phase_rad))

    def rcm_consistent(self, q: Array, qd: Array, pull_per_s: float = 2.0) -> Array:
        """``qd`` [rad/s] projected onto the null space of the lateral RCM Jacobian at ``q``,
        plus ``-pull pinv(J_e) e``, scaled into the per-joint amplitude: pivots about the
        trocar, drifting back onto it. A zero ``qd`` (faded out, stopped) stays exactly zero."""
        assert self._pivot is not None
        if not np.any(qd):
            return np.zeros(self.n)
        st = self._pivot.state(q)
        J_pinv = np.linalg.pinv(st.J_lateral, rcond=1e-6)
        qd = np.asarray(qd, dtype=float)
        out = qd - J_pinv @ (st.J_lateral @ qd) - pull_per_s * (J_pinv @ st.lateral_m)
        # Within the excitation's per-joint amplitude (the projection redistributes speed);
        # one factor for the whole vector keeps it a pivot.
        k = float(np.max(np.abs(out) / self.amp_rad_s))
        return np.asarray(out / k if k > 1.0 else out)

    def _begin_fade(self, t_s: float, why: str) -> None:
        self._fade_from_s = t_s
        self.stop_reason = why

    def _finish(self, why: str) -> None:
        if self.finished:
            return
        self.finished = True
        if not self.stop_reason:
            self.stop_reason = why
        if self.on_done is not None:
            self.on_done()

    def _set_commanded(self, qd: Array) -> None:
        # The real controller flags an interval whose applied input differs from what it
        # commanded (saturation) and drops its sample; here the excitation is the command.
        self.ctrl.note_commanded(qd)

    def samples(self) -> tuple[Array, Array]:
        """``(Z (m, D), Y (m, 2))`` collected so far."""
        if not self.Z:
            d = int(self.ctrl.gp.n_inputs)
            return np.zeros((0, d)), np.zeros((0, 2))
        return np.vstack(self.Z), np.vstack(self.Y)
