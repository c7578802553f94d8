"""One controller cycle: estimate, learn, predict, build, solve (the daemon, the simulator and
the evaluation all run this same code)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from lapctl import accel
from lapctl.camera.eye_in_hand import EyeInHand
from lapctl.config.models import LapctlConfig
from lapctl.controller.estimate import Estimator
from lapctl.controller.rcm_state import RcmTrack
from lapctl.controller.types import CycleOutput
from lapctl.estimation.tips import TipState, TipTracker
from lapctl.gp import ResidualGP, propagate_sigma_s
from lapctl.gp.horizon import gp_horizon
from lapctl.gp.sampler import ResidualSampler
from lapctl.kinematics.rcm import RcmModel
from lapctl.kinematics.trocar_adapt import TrocarAdapter
from lapctl.messages import CycleStatus, KeypointFrame, Target
from lapctl.vpc.build import build_qp, structure
from lapctl.vpc.constraints import tip_cbf_rows
from lapctl.vpc.lean import QpBuilder
from lapctl.vpc.params import params_for
from lapctl.vpc.prediction import predict_free
from lapctl.vpc.presets import get_preset
from lapctl.vpc.problem import QP, TipInputs, VpcInputs
from lapctl.vpc.solvers import Workspace, make_workspace

Array = NDArray[np.float64]
_ZERO_TOL = 1e-12

#: ``oracle(J_f (2, n), U (Np, n), dt_s) -> mu (Np, 2)``: a residual mean from outside the
#: controller (the simulator's true plant, for the ``oracle`` evaluation variant).
ResidualOracle = Callable[[Array, Array, float], Array]


# Priority rule hysteresis: the tips "cannot both fit" when their predicted separation exceeds
# the diameter 2 (rho - margin) of the disk their barriers allow, and fit again below this share
# of it.
_CONFLICT_ENTER = 1.0
_CONFLICT_EXIT = 0.9
# The margins' start covariance under controller.margin_source = "gp" (read only).
_ZERO_COV = np.zeros((2, 2))
_ZERO_COV.flags.writeable = False


def _rows_active(qp: QP, x: Array, block: str, tol: float = 1e-6) -> bool:
    """Whether a row of ``block`` of ``qp`` is at one of its bounds at ``x`` (relative ``tol``)."""
    rows = qp.rows.get(block)
    if rows is None:
        return False
    ax = qp.A[rows] @ x
    lo, hi = qp.l[rows], qp.u[rows]
    scale = tol * (1.0 + np.abs(ax))
    return bool(np.any(ax >= hi - scale) or np.any(ax <= lo + scale))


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
        #: The lean path (one-pass QP builder, closed-form filter step); False runs the reference
        #: path (build_qp, filterpy) on the same state: the same results, for before/after figures.
        self.lean = True
        # Frame-aligned ticks are not evenly spaced: u_0's acceleration row then uses the time
        # since the previous cycle when it is shorter than the period.
        self._uneven_ticks = cfg.loop.tick_align == "frame"
        self.model = model or EyeInHand.from_config(cfg)
        self.n = cfg.robot.n_joints
        self.f = cfg.camera.f_px
        self.c_px = np.asarray(cfg.fov_center_px, dtype=float)
        self.counters: dict[str, int] = {
            "frames": 0,
            "frames_stale": 0,
            "frames_out_of_order": 0,
            "frames_without_point": 0,
            "gp_samples": 0,
            "gp_rejected": 0,
            "solve_failed": 0,
            "internal_errors": 0,
            "slack_used": 0,
            "frames_partial": 0,
            "points_dropped": 0,
            "tip_slack_used": 0,
            "tip_priority_cycles": 0,
        }
        self.gp = ResidualGP(cfg.gp, n_inputs=ResidualSampler.n_inputs(cfg))
        self.sampler = ResidualSampler(cfg, self.gp, self.counters)
        self.est = Estimator(cfg, self.model, self.counters, on_frame=self.sampler.on_frame)
        if gp_offline is not None:
            self.gp.set_offline(*gp_offline)
        self.ws: Workspace = make_workspace(cfg.controller.solver, cfg.controller.max_iterations)
        self.trocar = RcmTrack(cfg, self.model)
        self.strategy = ""
        self.set_strategy(strategy or cfg.controller.strategy)
        # Replaces the solve-time check (solve CPU time [us] -> over budget?) when set: a replay
        # gives the recorded verdicts, so a solve the daemon found too slow is too slow again.
        self.budget_verdict: Callable[[float], bool] | None = None
        self.reset()

    @property
    def tracker(self) -> TipTracker:
        """The tips' filters (virtual mode)."""
        return self.est.tracker

    @property
    def rcm(self) -> RcmModel | None:
        """The trocar model about the current (adapted) point; None without a trocar."""
        return self.trocar.rcm

    @property
    def trocar_adapter(self) -> TrocarAdapter | None:
        """The online trocar adaptation (``robot.trocar.adapt``), None without it."""
        return self.trocar.adapter

    # ------------------------------------------------------------------ configuration

    def set_strategy(self, name: str) -> None:
        """Switch preset (``classical``, ``fully_tracking``, ``visionsafe``, ``visionsafe_enhanced``)."""
        preset = get_preset(name)
        if self.residual_oracle is not None:
            # The oracle's mean enters the QP as the GP's would (EQpred), with zero variance.
            preset = replace(preset, gp=True)
        self.preset = preset
        self.params = params_for(self.cfg, preset)
        # The QP is built in one pass into arrays of its own (the same QP as build_qp).
        self.builder = QpBuilder(self.params)
        self.strategy = name
        self._U = np.zeros(self.params.nu)
        self.ws.reset()

    def set_lean(self, lean: bool) -> None:
        """Run the lean path (True) or the reference path (False) from the next cycle on."""
        self.lean = lean
        self.est.kf.closed_form = lean

    def reset(self) -> None:
        """Forget the track, the online GP window, the warm start and the latched target."""
        self.est.reset()
        self.gp.clear_window()
        self.ws.reset()
        self._U = np.zeros(self.params.nu)
        self._u_applied = np.zeros(self.n)
        self._u_commanded = np.zeros(self.n)
        self._conflict = False
        self.sampler.reset()
        self._mu_prev = np.zeros((self.params.Np, 2))
        self._holding = False
        self.trocar.reset()

    # ------------------------------------------------------------------ inputs

    def on_wall_force(self, f_in_flange_n: Array | None, why: str = "") -> None:
        """The wall's force on the shaft from the flange F/T sensor [N] (3,), for the trocar
        adapter (ignored without ``robot.trocar.adapt``); used by the next :meth:`step`.
        None: no fresh force this cycle, ``why`` says why (the tick: the wrench is stale or
        never came); the adapted point is then held."""
        self.trocar.on_wall_force(f_in_flange_n, why)

    def on_target(self, target: Target) -> None:
        """The current surgical target; an image-only target is latched in ``base`` at once."""
        self.est.on_target(target)

    def on_instruments(
        self, tips: dict[str, tuple[float, float, float]], stamp_ns: int | None = None
    ) -> None:
        """Instrument tip positions in ``base`` [m] (from the instrument arms' kinematics),
        reported at ``stamp_ns`` (None: now). In virtual mode they are fused into the tips'
        filters at the next :meth:`step`, measured ``estimator.instruments_latency_s`` earlier."""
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
            self.ws.reset()
            self._U = np.zeros(self.params.nu)  # never linearize about a bad solution
            self._mu_prev = np.zeros((self.params.Np, 2))
            self._u_commanded = np.zeros(self.n)
            self.counters["internal_errors"] += 1
            return CycleOutput(qd=np.zeros(self.n), status=CycleStatus.INTERNAL_ERROR,
                               error=f"{type(e).__name__}: {e}")

    def _step(self, q: Array, now_ns: int, t0: int, qd_meas: Array | None) -> CycleOutput:
        p = self.params
        t_s = now_ns * 1e-9
        zero = np.zeros(self.n)
        loop_dt: float | None = None
        est = self.est
        if self._uneven_ticks and est.t_last_s is not None:
            gap = t_s - est.t_last_s
            if 0.0 < gap < p.loop_dt_s * (1.0 - 1e-6):  # not a float-rounded period
                loop_dt = gap
        if q.shape != (self.n,) or not np.all(np.isfinite(q)):
            self._u_commanded = zero
            return CycleOutput(qd=zero, status=CycleStatus.NO_STATE, error="bad joint state")
        est.q = q
        rc = self.trocar.step(q, self._u_applied)
        T, J_r, rcm_err, rcm_gap = rc.T, rc.J_r, rc.error_m, rc.gap_m
        # Estimation: roll the filters forward with the camera motion since the last cycle.
        moved = est.advance(t_s, qd_meas, self._u_applied)
        if moved is not None:
            self.sampler.on_cycle(t_s, moved.dt_s, moved.J, self._u_applied, moved.v)
        self.sampler.qd_now = qd_meas
        est.fuse(T, t_s)
        view = est.view(T, J_r, t_s)
        if view is None:
            self._u_commanded = zero
            self._U[:] = 0.0
            return CycleOutput(qd=zero, status=CycleStatus.VIEW_LOST, error=est.lost_reason,
                               rcm_error_m=rcm_err, rcm_gap_m=rcm_gap)
        common: dict[str, object] = self.trocar.outputs(rc)
        if est.virtual:
            common.update(tips_px=view.tips_px, tips_fresh=view.tips_fresh,
                          tips_sigma_px=view.tips_sigma_px)
        common["vp_fresh"] = view.fresh
        s0, drift, Sigma0, J, tips = view.s0, view.drift, view.Sigma0, view.J, view.tips
        s0_px = self.c_px + self.f * s0
        t1 = time.perf_counter_ns()

        # Linearization trajectory: the previous solution shifted by one step.
        U_shift = np.concatenate([self._U[self.n :], self._U[-self.n :]])
        blocks = U_shift.reshape(p.Nc, self.n)
        steps = blocks[np.minimum(np.arange(p.Np), p.Nc - 1)]  # (Np, n)
        vel = steps @ J.T + drift[None, :] + self._mu_prev
        s_bar = np.empty((p.Np + 1, 2))
        s_bar[0] = s0
        s_bar[1:] = s0 + p.dt_s * np.cumsum(vel, axis=0)

        # GP: mean and variance along the horizon at the linearization points (EQpred, EQcov).
        var_gp: Array | None = None  # GP variances along the horizon, when the GP is used
        if self.residual_oracle is not None:
            mu = np.asarray(self.residual_oracle(J, steps, p.dt_s), dtype=float)
            sigma = np.zeros(p.Np + 1)
        elif self.preset.gp:
            lag = self.sampler.lag_along(steps, p.dt_s, J)
            Z = self.sampler.features(s_bar[:-1], steps, q, lag)
            gpc = self.cfg.gp
            realized = None if lag is None else (steps - lag[0]) @ J.T
            mu, var_gp, sigma = gp_horizon(
                self.gp, Z, steps @ J.T, realized, self._margin_cov(Sigma0), p.dt_s,
                gpc.mean_max_ratio, gpc.min_confidence, gpc.process_noise_variance)
        else:
            mu = np.zeros((p.Np, 2))
            sigma = np.zeros(p.Np + 1)
        tip_inputs = self._tip_inputs(tips, steps, var_gp)
        self._mu_prev = mu
        t2 = time.perf_counter_ns()

        target_s, J_target = None, None
        if self.preset.tracking == "target":
            target_s, J_target = est.target_feature(T, J_r, s0)

        h_px2 = float(self.cfg.fov.radius_px**2 - np.sum((s0_px - self.c_px) ** 2))
        sigma_px = float(sigma[1] * self.f)
        rcm_lin = self.trocar.linearization(rc.state)
        x = VpcInputs(
            s0=s0, J=J, drift=drift, mu=mu, sigma=sigma, q0=q, u_prev=self._u_applied,
            s_bar=s_bar, target=target_s, J_target=J_target, rcm=rcm_lin, tips=tip_inputs,
            loop_dt_s=loop_dt,
        )
        common.update({
            "s_px": (float(s0_px[0]), float(s0_px[1])),
            "h_px2": h_px2,
            "sigma_s_px": sigma_px,
            "rcm_error_m": rcm_err,
            "rcm_gap_m": rcm_gap,
        })
        if self._conflict:
            common["tip_priority"] = self._priority_id(tips)
            self.counters["tip_priority_cycles"] += 1

        if self._inactive(x, mu):
            self._U[:] = 0.0
            self._u_commanded = zero
            common["s_next_px"] = self._next_px(x, mu, zero)
            end = self.c_px + self.f * (
                x.s0 + p.dt_s * (p.Np * x.drift + (np.sum(mu, axis=0) if self._uses_mu else 0.0))
            )
            common["s_horizon_px"] = (float(end[0]), float(end[1]))
            free = np.empty((p.Np + 1, 2))
            free[0] = x.s0
            free[1:] = predict_free(x.s0, x.drift, mu if self._uses_mu else np.zeros_like(mu),
                                    p.dt_s)
            common["plan_px"] = self.c_px + self.f * free
            common["plan_sigma_px"] = self.f * sigma
            t_end = time.perf_counter_ns()
            return CycleOutput(
                qd=zero, status=CycleStatus.INACTIVE, active=False,
                stage_us={"estimate": (t1 - t0) / 1e3, "gp": (t2 - t1) / 1e3,
                          "build": 0.0, "solve": 0.0, "total": (t_end - t0) / 1e3},
                **common,  # type: ignore[arg-type]
            )

        qp = self.builder.build(x) if self.lean else build_qp(p, x)
        t3 = time.perf_counter_ns()
        c3 = time.thread_time_ns()
        sol = self.ws.solve(qp)
        c4 = time.thread_time_ns()
        t4 = time.perf_counter_ns()
        solve_cpu_us = (c4 - c3) / 1e3
        stage = {"estimate": (t1 - t0) / 1e3, "gp": (t2 - t1) / 1e3,
                 "build": (t3 - t2) / 1e3, "solve": (t4 - t3) / 1e3, "solve_cpu": solve_cpu_us}
        solve_us = float(sol.extras.get("solve_us", (t4 - t3) / 1e3))
        too_slow = self.over_budget(solve_cpu_us)
        if not sol.found or sol.x is None or too_slow or not np.all(np.isfinite(sol.x)):
            self.counters["solve_failed"] += 1
            self._U[:] = 0.0
            self._u_commanded = zero
            self.ws.reset()
            why = "solve over budget" if too_slow and sol.found else str(sol.extras.get("status"))
            stage["total"] = (time.perf_counter_ns() - t0) / 1e3
            return CycleOutput(
                qd=zero, status=CycleStatus.SOLVE_FAILED, solve_us=solve_us,
                solve_cpu_us=solve_cpu_us, stage_us=stage, error=why,
                **common,  # type: ignore[arg-type]
            )
        xs = np.asarray(sol.x, dtype=float)
        self._U = xs[: p.nu].copy()
        u0 = np.clip(xs[: self.n], -p.qd_max_rad_s, p.qd_max_rad_s)
        eps = xs[p.nu : p.nu + p.Np]
        slack = float(np.max(eps, initial=0.0))
        rcm_slack_mm = float(xs[-1]) if p.rcm is not None else 0.0

        slack_used = slack > 1e-6
        if slack_used:
            self.counters["slack_used"] += 1
        if p.n_tips:
            tip_slack = float(np.max(xs[p.nu + p.Np : p.nu + p.Np + p.n_tips], initial=0.0))
            common["tip_slack"] = tip_slack
            if tip_slack > 1e-6:
                self.counters["tip_slack_used"] += 1
        gap = self._cbf_gap(x, mu, sigma, u0, s_bar)
        self._u_commanded = u0.copy()
        common["s_next_px"] = self._next_px(x, mu, u0)
        plan = np.empty((p.Np + 1, 2))
        plan[0] = x.s0
        plan[1:] = qp.S0 + (qp.Gamma @ self._U).reshape(p.Np, 2)
        plan = self.c_px + self.f * plan
        common["s_horizon_px"] = (float(plan[-1, 0]), float(plan[-1, 1]))
        common["plan_px"] = plan
        common["plan_sigma_px"] = self.f * sigma
        barrier = _rows_active(qp, xs, "cbf") or _rows_active(qp, xs, "tips")
        common["plan_qd_rad_s"] = self._U.reshape(-1, self.n).copy()
        stage["total"] = (time.perf_counter_ns() - t0) / 1e3
        return CycleOutput(
            qd=u0, status=CycleStatus.OK, slack=slack, slack_used=slack_used, cbf_gap=gap,
            rcm_slack_mm=rcm_slack_mm,
            solve_us=solve_us, solve_cpu_us=solve_cpu_us, active=True, stage_us=stage,
            cbf_active=barrier,
            **common,  # type: ignore[arg-type]
        )

    # ------------------------------------------------------------------ pieces

    def tracker_depth(self, tip_id: str, default: float) -> float:
        """The depth [m] the tip's track holds (``default`` without a track)."""
        return self.est.tracker_depth(tip_id, default)

    @property
    def _uses_mu(self) -> bool:
        return self.preset.gp or self.residual_oracle is not None

    def gp_at(self, u: Array) -> tuple[Array, float] | None:
        """GP posterior ``(mean (2,) [f-units/s], variance [(f-units/s)^2])`` at the current
        estimate, joint angles and command ``u`` (n,); None without an estimate or a joint state.

        The GP's own answer, whatever the preset; for evaluation against the true residual."""
        est = self.est
        if est.q is None or not est.kf.initialized:
            return None
        J = est.J_last if est.J_last is not None else np.zeros((2, self.n))
        return self.sampler.posterior_at(est.kf.s, u, est.q, J, self.params.loop_dt_s)

    def _inactive(self, x: VpcInputs, mu: Array) -> bool:
        """True when zero velocity is optimal: dead-band mode, the zero-input prediction stays
        inside the comfort disk, and stopping now respects the acceleration limit."""
        p = self.params
        if (self.trocar.adapter is not None and x.rcm is not None and p.rcm is not None
                and float(x.rcm.e0_mm @ x.rcm.e0_mm) > (0.25 * p.rcm.tolerance_mm) ** 2):
            # The adapted trocar moved off the shaft: the RCM cost wants the arm to follow
            # (without it the integrator walks on the sensor noise while the arm stays still).
            return False
        if self.preset.tracking == "target":
            return self._target_reached(x)
        if self.preset.tracking != "comfort":
            return False
        if np.any(np.abs(x.u_prev) > p.qdd_max_rad_s2 * p.loop_dt_s + _ZERO_TOL):
            return False
        S0 = predict_free(x.s0, x.drift, mu, p.dt_s)
        r_in = p.r_comfort
        if self.preset.gp:
            # Keep the margins of the enhanced preset satisfied by the zero input too.
            r_in = min(r_in, float(np.min(p.r_fov - max(p.beta, p.kappa_s) * x.sigma[1:])))
        inside = float(np.max(np.sum(S0 * S0, axis=1))) <= r_in * r_in
        if not (inside and float(x.s0 @ x.s0) <= p.r_comfort**2):
            return False
        if p.n_tips and any(t.active for t in x.tips):
            # Zero input must satisfy every tip's barrier too (the QP is skipped).
            _, _, b = tip_cbf_rows(p, x, structure(p).C)
            if float(np.min(b)) < 0.0:
                return False
        return True

    def _target_reached(self, x: VpcInputs) -> bool:
        """Classical VPC holds still at the target: its image within ``target_tolerance_px`` of
        the FoV centre (and again only beyond twice that), and stopping is within the
        acceleration limit."""
        p = self.params
        if x.target is None or np.any(np.abs(x.u_prev) > p.qdd_max_rad_s2 * p.loop_dt_s + _ZERO_TOL):
            self._holding = False
            return False
        err_px = float(np.linalg.norm(x.target)) * self.f
        tol = self.cfg.controller.target_tolerance_px
        self._holding = err_px <= (2.0 * tol if self._holding else tol)
        return self._holding

    def _next_px(self, x: VpcInputs, mu: Array, u0: Array) -> tuple[float, float]:
        """EQpred one loop period ahead with the command ``u0`` [px]."""
        m0 = mu[0] if self._uses_mu else 0.0
        s1 = x.s0 + self.params.loop_dt_s * (x.J @ u0 + x.drift + m0)
        px = self.c_px + self.f * s1
        return (float(px[0]), float(px[1]))

    def _cbf_gap(self, x: VpcInputs, mu: Array, sigma: Array, u0: Array, s_bar: Array) -> float:
        """Exact minus linearized first-step CBF value (EQ114): ``|s_1 - s_bar_1|^2`` [f-units^2]."""
        if not self.preset.cbf:
            return 0.0
        p = self.params
        m0 = mu[0] if self._uses_mu else 0.0
        s1 = x.s0 + p.dt_s * (x.J @ u0 + x.drift + m0)
        d = s1 - s_bar[1]
        return float(d @ d)

    def _priority_id(self, tips: list[TipState | None]) -> str:
        """The tip that keeps its barrier when the tips cannot all fit (the active tool,
        ``estimator.priority_tip`` or else ``tip_id``; without its track, the first live slot)."""
        est = self.cfg.estimator
        want = est.priority_tip or est.tip_id
        live = [st.id for st in tips if st is not None]
        return want if want in live else (live[0] if live else "")

    def _margin_cov(self, cov: Array) -> Array:
        """The start covariance (2, 2) [f-units^2] of EQcov for the margins: the filter's
        ``cov`` under ``controller.margin_source = "estimate_and_gp"``, zero under ``"gp"``
        (only the GP's posterior variance and the process noise widen the margin)."""
        if self.cfg.controller.margin_source == "gp":
            return _ZERO_COV
        return cov

    def _tip_inputs(
        self, tips: list[TipState | None], steps: Array, var: Array | None
    ) -> tuple[TipInputs, ...]:
        """The per-tip barrier slots (:class:`TipInputs`), with the priority rule applied."""
        p = self.params
        if not p.n_tips:
            return ()
        out: list[TipInputs] = []
        ends: dict[str, Array] = {}
        sig_min = np.inf
        for slot in range(p.n_tips):
            st = tips[slot] if slot < len(tips) else None
            Jj = None if st is None else self.est.tip_J.get(st.id)
            if st is None or Jj is None:
                z2 = np.zeros(2)
                out.append(TipInputs(z2, np.zeros((2, self.n)), z2, np.zeros((p.Np + 1, 2)),
                                     np.zeros(p.Np + 1), active=False))
                continue
            vel = steps @ Jj.T + st.s_dot[None, :] + self._mu_prev
            sb = np.empty((p.Np + 1, 2))
            sb[0] = st.s
            sb[1:] = st.s + p.dt_s * np.cumsum(vel, axis=0)
            if var is not None:
                sig = propagate_sigma_s(self._margin_cov(st.cov), var, p.dt_s,
                                        self.cfg.gp.process_noise_variance)
            else:
                sig = np.zeros(p.Np + 1)
            sig_min = min(sig_min, float(sig[-1]))
            ends[st.id] = sb[-1]
            out.append(TipInputs(st.s.copy(), Jj, st.s_dot.copy(), sb, sig))
        # Priority rule: tips farther apart than (a share of) the view's diameter cannot both
        # stay inside; only the priority tip keeps its barrier (the others' rows go inert).
        rho = p.r_fov - (p.beta * sig_min if var is not None and np.isfinite(sig_min) else 0.0)
        rho = max(rho - p.tip_margin, p.rho_min_fraction * p.r_fov)
        prio = self._priority_id(tips)
        far = False
        if prio in ends and len(ends) > 1:
            sep = max(float(np.linalg.norm(e - ends[prio])) for e in ends.values())
            share = _CONFLICT_EXIT if self._conflict else _CONFLICT_ENTER
            far = sep > share * 2.0 * rho
        self._conflict = far
        if far:
            out = [
                t if (slot < len(tips) and tips[slot] is not None and tips[slot].id == prio)  # type: ignore[union-attr]
                else TipInputs(t.s0, t.J, t.drift, t.s_bar, t.sigma, active=False)
                for slot, t in enumerate(out)
            ]
        return tuple(out)
