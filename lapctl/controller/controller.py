"""One controller cycle: estimate, learn, predict, build, solve (the daemon, the simulator and
the evaluation all run this same code). :class:`Controller` orchestrates one part per concern:
the trocar (:mod:`~lapctl.controller.rcm_state`), the estimate (:mod:`~lapctl.controller.estimate`),
the GP's samples (:mod:`lapctl.gp.sampler`) and the plan (:mod:`lapctl.vpc.plan`)."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from lapctl import accel
from lapctl.camera.eye_in_hand import EyeInHand
from lapctl.config.models import LapctlConfig
from lapctl.controller.estimate import Estimator
from lapctl.controller.rcm_state import RcmTrack
from lapctl.controller.types import CycleOutput
from lapctl.estimation.tips import TipTracker
from lapctl.gp import ResidualGP
from lapctl.gp.sampler import ResidualSampler
from lapctl.kinematics.rcm import RcmModel
from lapctl.kinematics.trocar_adapt import TrocarAdapter
from lapctl.messages import CycleStatus, KeypointFrame, Target
from lapctl.vpc.plan import Planner, ResidualOracle
from lapctl.vpc.presets import Preset
from lapctl.vpc.problem import VpcInputs, VpcParams
from lapctl.vpc.solvers import Workspace, make_workspace

Array = NDArray[np.float64]

_COUNTERS = ("frames", "frames_stale", "frames_out_of_order", "frames_without_point",
             "gp_samples", "gp_rejected", "solve_failed", "internal_errors", "slack_used",
             "frames_partial", "points_dropped", "tip_slack_used", "tip_priority_cycles")


class Controller:
    """VisionSafeEnhanced VPC and its baselines, one :meth:`step` per loop cycle.

    Times are given by the caller in ns on one clock shared with the frames' capture stamps
    (``time.time_ns()`` in the daemon, simulated time in the simulator). Image points are
    handled internally in f-units: pixels relative to the FoV centre over the focal length.
    """

    def __init__(
        self,
        cfg: LapctlConfig,
        strategy: str | None = None,
        gp_offline: tuple[Array, Array] | None = None,
        model: EyeInHand | None = None,
        residual_oracle: ResidualOracle | None = None,
    ) -> None:
        """``residual_oracle``: use its mean instead of the GP's (zero variance), evaluation only."""
        self.cfg = cfg
        self.residual_oracle = residual_oracle
        accel.warm()  # compile / load the kernels now, not in the first cycle
        # Frame-aligned ticks are not evenly spaced: u_0's acceleration row then uses the time
        # since the previous cycle when it is shorter than the period.
        self._uneven_ticks = cfg.loop.tick_align == "frame"
        self.model = model or EyeInHand.from_config(cfg)
        self.n = cfg.robot.n_joints
        self.f = cfg.camera.f_px
        self.c_px = np.asarray(cfg.fov_center_px, dtype=float)
        self.counters: dict[str, int] = dict.fromkeys(_COUNTERS, 0)
        self.gp = ResidualGP(cfg.gp, n_inputs=ResidualSampler.n_inputs(cfg))
        if gp_offline is not None:
            self.gp.set_offline(*gp_offline)
        self.sampler = ResidualSampler(cfg, self.gp, self.counters)
        self.est = Estimator(cfg, self.model, self.counters, on_frame=self.sampler.on_frame)
        self.trocar = RcmTrack(cfg, self.model)
        ws = make_workspace(cfg.controller.solver, cfg.controller.max_iterations)
        self.strategy = strategy or cfg.controller.strategy
        self.planner = Planner(cfg, self.strategy, self.gp, self.sampler, ws, self.counters,
                               self.over_budget, residual_oracle,
                               trocar_adapts=self.trocar.adapter is not None)
        # Replaces the solve-time check (solve CPU time [us] -> over budget?) when set: a replay
        # gives the recorded verdicts, so a solve the daemon found too slow is too slow again.
        self.budget_verdict: Callable[[float], bool] | None = None
        self.reset()

    # ------------------------------------------------------------------ the parts

    @property
    def tracker(self) -> TipTracker:
        return self.est.tracker

    @property
    def rcm(self) -> RcmModel | None:
        """The trocar model about the current (adapted) point; None without a trocar."""
        return self.trocar.rcm

    @property
    def trocar_adapter(self) -> TrocarAdapter | None:
        return self.trocar.adapter

    @property
    def preset(self) -> Preset:
        return self.planner.preset

    @property
    def params(self) -> VpcParams:
        return self.planner.params

    @property
    def ws(self) -> Workspace:
        """The QP solver's workspace (replaceable, e.g. by a test's or a benchmark's wrapper)."""
        return self.planner.ws

    @ws.setter
    def ws(self, ws: Workspace) -> None:
        self.planner.ws = ws

    # ------------------------------------------------------------------ configuration

    def set_strategy(self, name: str) -> None:
        """Switch preset (``classical``, ``fully_tracking``, ``visionsafe``, ``visionsafe_enhanced``)."""
        self.planner.set_preset(name)
        self.strategy = name

    def reset(self) -> None:
        """Forget the track, the online GP window, the warm start and the latched target."""
        self.est.reset()
        self.gp.clear_window()
        self.planner.reset()
        self.sampler.reset()
        self.trocar.reset()
        self._u_applied = np.zeros(self.n)
        self._u_commanded = np.zeros(self.n)

    # ------------------------------------------------------------------ inputs

    def on_wall_force(self, f_in_flange_n: Array | None, why: str = "") -> None:
        """The wall's force on the shaft [N] (3,) in ``flange`` for the trocar adapter, or None
        with the reason (:meth:`RcmTrack.on_wall_force`); used by the next :meth:`step`."""
        self.trocar.on_wall_force(f_in_flange_n, why)

    def on_target(self, target: Target) -> None:
        """The current surgical target; an image-only target is latched in ``base`` at once."""
        self.est.on_target(target)

    def on_instruments(
        self, tips: dict[str, tuple[float, float, float]], stamp_ns: int | None = None
    ) -> None:
        """Instrument tip positions in ``base`` [m] reported at ``stamp_ns`` (None: now); fused
        at the next :meth:`step` (virtual mode, :meth:`Estimator.on_instruments`)."""
        self.est.on_instruments(tips, stamp_ns)

    def on_keypoints(self, frame: KeypointFrame, now_ns: int) -> None:
        """Queue a camera frame; it is fused at the next :meth:`step`."""
        self.est.on_keypoints(frame, now_ns)

    def note_commanded(self, qd: Array) -> None:
        """Declare ``qd`` [rad/s] as this cycle's intended command (for callers that command the
        arm themselves, e.g. a calibration excitation), so applying it is not taken as the safety
        filter saturating the controller's own command."""
        self._u_commanded = np.array(qd, dtype=float)

    def note_applied(self, qd: Array, now_ns: int) -> None:
        """The command actually sent to the arm this cycle (after the safety filter)."""
        qd = np.asarray(qd, dtype=float)
        if not np.all(np.isfinite(qd)):
            qd = np.zeros(self.n)
        if np.max(np.abs(qd - self._u_commanded), initial=0.0) > 1e-9:
            self.sampler.invalidate()
        self._u_applied = qd.copy()

    def over_budget(self, solve_cpu_us: float) -> bool:
        """True when a QP solve that took ``solve_cpu_us`` [us] of this thread's CPU time is over
        ``controller.max_solve_time_s`` (the recorded verdict in a replay).

        The budget judges the solver's own work, not the wall time: a solve preempted by other
        processes is not a solver failure. How late the command is, whatever the cause, is the
        tick's to judge at the command's instant (stale inputs, validity, hand-over margin) and
        the supervisor's (late ticks: hold). docs/reliability.md, "Solve budget"."""
        verdict = self.budget_verdict
        if verdict is not None:
            return verdict(solve_cpu_us)
        return solve_cpu_us > self.cfg.controller.max_solve_time_s * 1e6

    # ------------------------------------------------------------------ the cycle

    def step(self, q: Array, now_ns: int, qd_meas: Array | None = None) -> CycleOutput:
        """One cycle at joint position ``q`` [rad] and time ``now_ns``; ``qd`` always finite.

        ``qd_meas`` [rad/s], the measured joint velocity, when the robot reports it: the
        filter then rolls forward with the camera motion that happened (cable lag, friction)
        rather than the one commanded.
        """
        t0 = time.perf_counter_ns()
        try:
            if qd_meas is not None:
                qd_meas = np.asarray(qd_meas, dtype=float)
                if qd_meas.shape != (self.n,) or not np.all(np.isfinite(qd_meas)):
                    qd_meas = None
            return self._step(np.asarray(q, dtype=float), now_ns, t0, qd_meas)
        except Exception as e:  # a cycle never raises: zero velocity and the reason
            self.planner.fail()  # never linearize about a bad solution
            self._u_commanded = np.zeros(self.n)
            self.counters["internal_errors"] += 1
            return CycleOutput(qd=np.zeros(self.n), status=CycleStatus.INTERNAL_ERROR,
                               error=f"{type(e).__name__}: {e}")

    def _step(self, q: Array, now_ns: int, t0: int, qd_meas: Array | None) -> CycleOutput:
        t_s = now_ns * 1e-9
        zero = np.zeros(self.n)
        est = self.est
        loop_dt: float | None = None
        if self._uneven_ticks and est.t_last_s is not None:
            gap = t_s - est.t_last_s
            if 0.0 < gap < self.params.loop_dt_s * (1.0 - 1e-6):  # not a float-rounded period
                loop_dt = gap
        if q.shape != (self.n,) or not np.all(np.isfinite(q)):
            self._u_commanded = zero
            return CycleOutput(qd=zero, status=CycleStatus.NO_STATE, error="bad joint state")
        est.q = q
        rc = self.trocar.step(q, self._u_applied)
        # Estimation: roll the filters forward with the camera motion since the last cycle,
        # fuse the queued inputs (each frame of the tracked point may give a GP sample).
        moved = est.advance(t_s, qd_meas, self._u_applied)
        if moved is not None:
            self.sampler.on_cycle(t_s, moved.dt_s, moved.J, self._u_applied, moved.v)
        self.sampler.qd_now = qd_meas
        est.fuse(rc.T, t_s)
        view = est.view(rc.T, rc.J_r, t_s)
        if view is None:
            self._u_commanded = zero
            self.planner.clear()
            return CycleOutput(qd=zero, status=CycleStatus.VIEW_LOST, error=est.lost_reason,
                               rcm_error_m=rc.error_m, rcm_gap_m=rc.gap_m)
        t1 = time.perf_counter_ns()
        # Planning: the horizon, then the QP on this cycle's inputs.
        h = self.planner.horizon(view, q)
        target, J_target = (est.target_feature(rc.T, rc.J_r, view.s0)
                            if self.preset.tracking == "target" else (None, None))
        x = VpcInputs(
            s0=view.s0, J=view.J, drift=view.drift, mu=h.mu, sigma=h.sigma, q0=q,
            u_prev=self._u_applied, s_bar=h.s_bar, target=target, J_target=J_target,
            rcm=self.trocar.linearization(rc.state), tips=h.tips, loop_dt_s=loop_dt,
        )
        plan = self.planner.solve(x, h, t0, t1)
        self._u_commanded = plan.qd.copy() if plan.status is CycleStatus.OK else plan.qd
        return CycleOutput(
            **vars(plan), **self.trocar.outputs(rc), vp_fresh=view.fresh,
            tips_px=view.tips_px, tips_fresh=view.tips_fresh, tips_sigma_px=view.tips_sigma_px,
            rcm_error_m=rc.error_m, rcm_gap_m=rc.gap_m,
        )

    # ------------------------------------------------------------------ queries

    def tracker_depth(self, tip_id: str, default: float) -> float:
        """The depth [m] the tip's track holds (``default`` without a track)."""
        return self.est.tracker_depth(tip_id, default)

    def gp_at(self, u: Array) -> tuple[Array, float] | None:
        """GP posterior ``(mean (2,) [f-units/s], variance [(f-units/s)^2])`` at the current
        estimate, joint angles and command ``u`` (n,); None without an estimate or a joint state.

        The GP's own answer, whatever the preset; for evaluation against the true residual."""
        est = self.est
        if est.q is None or not est.kf.initialized:
            return None
        J = est.J_last if est.J_last is not None else np.zeros((2, self.n))
        return self.sampler.posterior_at(est.kf.s, u, est.q, J, self.params.loop_dt_s)
