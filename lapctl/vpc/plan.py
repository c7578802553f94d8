"""One cycle's plan (docs/method.md sections 3-4): linearize about the previous plan -> the GP
along the horizon -> the tip priority rule -> build the QP -> solve -> the plan's outputs.

Two calls per cycle: :meth:`Planner.horizon` (the linearization trajectory ``s_bar``, the
residual mean ``mu`` and the image std ``sigma`` along it, EQpred / EQcov, and the per-tip
barrier inputs), then :meth:`Planner.solve` on the cycle's :class:`VpcInputs` (the dead-band
test, the one-pass QP build (EQfinal), the solve and the command ``u_0``). Image quantities in
f-units inside, px in :class:`Plan`; joint velocities in rad/s.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from lapctl.config.models import LapctlConfig
from lapctl.estimation.tips import TipState
from lapctl.gp import ResidualGP, propagate_sigma_s
from lapctl.gp.horizon import gp_horizon
from lapctl.gp.sampler import ResidualSampler
from lapctl.messages import CycleStatus
from lapctl.vpc.build import structure
from lapctl.vpc.constraints import tip_cbf_rows
from lapctl.vpc.lean import QpBuilder
from lapctl.vpc.params import params_for
from lapctl.vpc.prediction import predict_free
from lapctl.vpc.presets import get_preset
from lapctl.vpc.problem import QP, TipInputs, VpcInputs, VpcParams
from lapctl.vpc.solvers import Workspace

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


class View(Protocol):
    """The estimate the plan starts from (:class:`lapctl.controller.estimate.ViewState`)."""

    @property
    def s0(self) -> Array: ...          # (2,) [f-units]
    @property
    def drift(self) -> Array: ...       # (2,) [f-units/s]
    @property
    def Sigma0(self) -> Array: ...      # (2, 2) [f-units^2]
    @property
    def J(self) -> Array: ...           # (2, n) [f-units/rad]
    @property
    def tips(self) -> list[TipState | None]: ...
    @property
    def tip_J(self) -> dict[str, Array]: ...


class Builder(Protocol):
    """Builds the QP of one cycle (:class:`~lapctl.vpc.lean.QpBuilder`; a benchmark or a test
    may put the reference builder here)."""

    def build(self, x: VpcInputs) -> QP: ...


@dataclass
class Horizon:
    """The linearization and the GP along the horizon.

    ``steps`` (Np, n) the previous plan shifted by one step [rad/s]; ``s_bar`` (Np + 1, 2) the
    points it predicts [f-units] (EQpred with ``mu_prev``); ``mu`` (Np, 2) the residual mean
    the QP uses [f-units/s]; ``sigma`` (Np + 1,) the image std [f-units] (EQcov); ``tips`` the
    per-tip barrier slots; ``priority`` the tip keeping its barrier when the tips cannot all
    fit ("" otherwise); ``t_ns`` when it was done (``perf_counter_ns``).
    """

    steps: Array
    s_bar: Array
    mu: Array
    sigma: Array
    tips: tuple[TipInputs, ...]
    priority: str
    t_ns: int


@dataclass
class Plan:
    """A cycle's plan; its fields are :class:`lapctl.controller.CycleOutput`'s of the same name
    (image quantities in px, ``qd`` (n,) [rad/s], zero unless ``status`` is OK)."""

    qd: Array
    status: CycleStatus
    s_px: tuple[float, float] | None = None
    h_px2: float = float("nan")
    sigma_s_px: float = 0.0
    s_next_px: tuple[float, float] | None = None
    s_horizon_px: tuple[float, float] | None = None
    plan_px: Array | None = None
    plan_sigma_px: Array | None = None
    plan_qd_rad_s: Array | None = None
    cbf_active: bool = False
    slack: float = 0.0
    slack_used: bool = False
    cbf_gap: float = 0.0
    rcm_slack_mm: float = 0.0
    tip_slack: float = 0.0
    tip_priority: str = ""
    solve_us: float = 0.0
    solve_cpu_us: float = 0.0
    active: bool = False
    stage_us: dict[str, float] = field(default_factory=dict)
    error: str = ""


def rows_active(qp: QP, x: Array, block: str, tol: float = 1e-6) -> bool:
    """Whether a row of ``block`` of ``qp`` is at one of its bounds at ``x`` (relative ``tol``)."""
    rows = qp.rows.get(block)
    if rows is None:
        return False
    ax = qp.A[rows] @ x
    lo, hi = qp.l[rows], qp.u[rows]
    scale = tol * (1.0 + np.abs(ax))
    return bool(np.any(ax >= hi - scale) or np.any(ax <= lo + scale))


class Planner:
    """The planning half of the controller cycle, with the state it keeps between cycles: the
    previous plan ``U`` (nu,) (warm start and linearization), the residual mean ``mu_prev``
    (Np, 2) of the last horizon, the priority rule's and the target hold's hysteresis.

    ``preset`` the name of the preset to start with; ``over_budget(solve_cpu_us)`` judges the
    solve time; ``counters`` (shared) gets ``solve_failed``, ``slack_used``, ``tip_slack_used``,
    ``tip_priority_cycles``; ``trocar_adapts``: the trocar point adapts (robot.trocar.adapt).
    """

    def __init__(
        self, cfg: LapctlConfig, preset: str, gp: ResidualGP, sampler: ResidualSampler,
        ws: Workspace, counters: dict[str, int], over_budget: Callable[[float], bool],
        residual_oracle: ResidualOracle | None = None, trocar_adapts: bool = False,
    ) -> None:
        self.cfg = cfg
        self.gp = gp
        self.sampler = sampler
        self.ws = ws
        self.counters = counters
        self.over_budget = over_budget
        self.residual_oracle = residual_oracle
        self.trocar_adapts = trocar_adapts
        self.n = cfg.robot.n_joints
        self.f = cfg.camera.f_px
        self.c_px = np.asarray(cfg.fov_center_px, dtype=float)
        #: Makes the QP builder of a preset's parameters.
        self.make_builder: Callable[[VpcParams], Builder] = QpBuilder
        self.set_preset(preset)
        self.reset()

    def set_preset(self, name: str) -> None:
        """Plan with preset ``name`` from the next cycle (ConfigError for an unknown name)."""
        preset = get_preset(name)
        if self.residual_oracle is not None:
            # The oracle's mean enters the QP as the GP's would (EQpred), with zero variance.
            preset = replace(preset, gp=True)
        self.preset = preset
        self.params = params_for(self.cfg, preset)
        self.builder = self.make_builder(self.params)
        self.U = np.zeros(self.params.nu)
        self.ws.reset()

    def reset(self) -> None:
        """Forget the plan, the warm start and the hysteresis."""
        self.ws.reset()
        self.U = np.zeros(self.params.nu)
        self.mu_prev = np.zeros((self.params.Np, 2))
        self.conflict = False
        self._holding = False

    def clear(self) -> None:
        """No view this cycle: the next plan starts from rest."""
        self.U[:] = 0.0

    def fail(self) -> None:
        """The cycle failed: never linearize about (or warm-start from) its state."""
        self.ws.reset()
        self.U = np.zeros(self.params.nu)
        self.mu_prev = np.zeros((self.params.Np, 2))

    @property
    def uses_mu(self) -> bool:
        """The prediction carries a residual mean (the GP's or the oracle's)."""
        return self.preset.gp or self.residual_oracle is not None

    # ------------------------------------------------------------------ the horizon

    def horizon(self, view: View, q: Array) -> Horizon:
        """Linearize about the previous plan shifted by one step, and the GP's mean and variance
        at those points (EQpred, EQcov); the tips' barrier slots (priority rule applied)."""
        p, n = self.params, self.n
        s0, J = view.s0, view.J
        U_shift = np.concatenate([self.U[n:], self.U[-n:]])
        blocks = U_shift.reshape(p.Nc, n)
        steps = blocks[np.minimum(np.arange(p.Np), p.Nc - 1)]  # (Np, n)
        vel = steps @ J.T + view.drift[None, :] + self.mu_prev
        s_bar = np.empty((p.Np + 1, 2))
        s_bar[0] = s0
        s_bar[1:] = s0 + p.dt_s * np.cumsum(vel, axis=0)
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
                self.gp, Z, steps @ J.T, realized, self._margin_cov(view.Sigma0), p.dt_s,
                gpc.mean_max_ratio, gpc.min_confidence, gpc.process_noise_variance)
        else:
            mu = np.zeros((p.Np, 2))
            sigma = np.zeros(p.Np + 1)
        tips = self.tip_inputs(view.tips, view.tip_J, steps, var_gp)
        self.mu_prev = mu
        prio = self._priority_id(view.tips) if self.conflict else ""
        return Horizon(steps, s_bar, mu, sigma, tips, prio, time.perf_counter_ns())

    def _margin_cov(self, cov: Array) -> Array:
        """The start covariance (2, 2) [f-units^2] of EQcov for the margins: the filter's
        ``cov`` under ``controller.margin_source = "estimate_and_gp"``, zero under ``"gp"``
        (only the GP's posterior variance and the process noise widen the margin)."""
        if self.cfg.controller.margin_source == "gp":
            return _ZERO_COV
        return cov

    def _priority_id(self, tips: list[TipState | None]) -> str:
        """The tip that keeps its barrier when the tips cannot all fit (the active tool,
        ``estimator.priority_tip`` or else ``tip_id``; without its track, the first live slot)."""
        est = self.cfg.estimator
        want = est.priority_tip or est.tip_id
        live = [st.id for st in tips if st is not None]
        return want if want in live else (live[0] if live else "")

    def tip_inputs(
        self, tips: list[TipState | None], tip_J: dict[str, Array], steps: Array,
        var: Array | None,
    ) -> tuple[TipInputs, ...]:
        """The per-tip barrier slots (:class:`TipInputs`) of the tips' states with their image
        Jacobians ``tip_J`` (2, n), along ``steps`` (Np, n) with the GP variances ``var``
        (Np,) (None: no GP), the priority rule applied."""
        p = self.params
        if not p.n_tips:
            return ()
        out: list[TipInputs] = []
        ends: dict[str, Array] = {}
        sig_min = np.inf
        for slot in range(p.n_tips):
            st = tips[slot] if slot < len(tips) else None
            Jj = None if st is None else tip_J.get(st.id)
            if st is None or Jj is None:
                z2 = np.zeros(2)
                out.append(TipInputs(z2, np.zeros((2, self.n)), z2, np.zeros((p.Np + 1, 2)),
                                     np.zeros(p.Np + 1), active=False))
                continue
            vel = steps @ Jj.T + st.s_dot[None, :] + self.mu_prev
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
        # Priority rule: tips farther apart than (a share of) the view's diameter 2 rho (the
        # radius shrunk by the GP's std as in EQhs) cannot both stay inside; only the priority
        # tip keeps its barrier (the others' rows go inert).
        rho = p.r_fov - (p.beta * sig_min if var is not None and np.isfinite(sig_min) else 0.0)
        rho = max(rho - p.tip_margin, p.rho_min_fraction * p.r_fov)
        prio = self._priority_id(tips)
        far = False
        if prio in ends and len(ends) > 1:
            sep = max(float(np.linalg.norm(e - ends[prio])) for e in ends.values())
            share = _CONFLICT_EXIT if self.conflict else _CONFLICT_ENTER
            far = sep > share * 2.0 * rho
        self.conflict = far
        if far:
            out = [
                t if (slot < len(tips) and tips[slot] is not None and tips[slot].id == prio)  # type: ignore[union-attr]
                else TipInputs(t.s0, t.J, t.drift, t.s_bar, t.sigma, active=False)
                for slot, t in enumerate(out)
            ]
        return tuple(out)

    # ------------------------------------------------------------------ build and solve

    def solve(self, x: VpcInputs, h: Horizon, t0_ns: int, t1_ns: int) -> Plan:
        """The plan of the cycle with inputs ``x`` (its ``mu``, ``sigma``, ``s_bar`` and tips
        from ``h``): zero when the dead band holds, else the QP's first input ``u_0`` (clipped
        to the velocity limits). ``t0_ns``, ``t1_ns``: the cycle's start and end of estimation
        (``perf_counter_ns``) for ``stage_us``."""
        p, f, c = self.params, self.f, self.c_px
        mu, sigma = h.mu, h.sigma
        zero = np.zeros(self.n)
        s0_px = c + f * x.s0
        out = Plan(
            qd=zero, status=CycleStatus.INACTIVE, s_px=(float(s0_px[0]), float(s0_px[1])),
            h_px2=float(self.cfg.fov.radius_px**2 - np.sum((s0_px - c) ** 2)),
            sigma_s_px=float(sigma[1] * f), tip_priority=h.priority,
        )
        if h.priority:
            self.counters["tip_priority_cycles"] += 1
        est_us, gp_us = (t1_ns - t0_ns) / 1e3, (h.t_ns - t1_ns) / 1e3
        if self._inactive(x, mu):
            self.U[:] = 0.0
            out.s_next_px = self._next_px(x, mu, zero)
            m = mu if self.uses_mu else np.zeros_like(mu)
            end = c + f * (x.s0 + p.dt_s * (p.Np * x.drift
                                            + (np.sum(mu, axis=0) if self.uses_mu else 0.0)))
            out.s_horizon_px = (float(end[0]), float(end[1]))
            free = np.empty((p.Np + 1, 2))
            free[0] = x.s0
            free[1:] = predict_free(x.s0, x.drift, m, p.dt_s)
            out.plan_px = c + f * free
            out.plan_sigma_px = f * sigma
            out.stage_us = {"estimate": est_us, "gp": gp_us, "build": 0.0, "solve": 0.0,
                            "total": (time.perf_counter_ns() - t0_ns) / 1e3}
            return out

        qp = self.builder.build(x)
        t3 = time.perf_counter_ns()
        c3 = time.thread_time_ns()
        sol = self.ws.solve(qp)
        c4 = time.thread_time_ns()
        t4 = time.perf_counter_ns()
        solve_cpu_us = (c4 - c3) / 1e3
        stage = {"estimate": est_us, "gp": gp_us, "build": (t3 - h.t_ns) / 1e3,
                 "solve": (t4 - t3) / 1e3, "solve_cpu": solve_cpu_us}
        out.stage_us = stage
        out.solve_us = float(sol.extras.get("solve_us", (t4 - t3) / 1e3))
        out.solve_cpu_us = solve_cpu_us
        too_slow = self.over_budget(solve_cpu_us)
        if not sol.found or sol.x is None or too_slow or not np.all(np.isfinite(sol.x)):
            self.counters["solve_failed"] += 1
            self.U[:] = 0.0
            self.ws.reset()
            out.status = CycleStatus.SOLVE_FAILED
            out.error = ("solve over budget" if too_slow and sol.found
                         else str(sol.extras.get("status")))
            stage["total"] = (time.perf_counter_ns() - t0_ns) / 1e3
            return out
        xs = np.asarray(sol.x, dtype=float)
        self.U = xs[: p.nu].copy()
        u0 = np.clip(xs[: self.n], -p.qd_max_rad_s, p.qd_max_rad_s)
        out.slack = float(np.max(xs[p.nu : p.nu + p.Np], initial=0.0))
        out.rcm_slack_mm = float(xs[-1]) if p.rcm is not None else 0.0
        out.slack_used = out.slack > 1e-6
        if out.slack_used:
            self.counters["slack_used"] += 1
        if p.n_tips:
            out.tip_slack = float(np.max(xs[p.nu + p.Np : p.nu + p.Np + p.n_tips], initial=0.0))
            if out.tip_slack > 1e-6:
                self.counters["tip_slack_used"] += 1
        out.cbf_gap = self._cbf_gap(x, mu, u0, h.s_bar)
        out.s_next_px = self._next_px(x, mu, u0)
        plan = np.empty((p.Np + 1, 2))
        plan[0] = x.s0
        plan[1:] = qp.S0 + (qp.Gamma @ self.U).reshape(p.Np, 2)
        plan = c + f * plan
        out.s_horizon_px = (float(plan[-1, 0]), float(plan[-1, 1]))
        out.plan_px = plan
        out.plan_sigma_px = f * sigma
        out.cbf_active = rows_active(qp, xs, "cbf") or rows_active(qp, xs, "tips")
        out.plan_qd_rad_s = self.U.reshape(-1, self.n).copy()
        out.qd, out.status, out.active = u0, CycleStatus.OK, True
        stage["total"] = (time.perf_counter_ns() - t0_ns) / 1e3
        return out

    def _inactive(self, x: VpcInputs, mu: Array) -> bool:
        """True when zero velocity is optimal: dead-band mode, the zero-input prediction stays
        inside the comfort disk, and stopping now respects the acceleration limit."""
        p = self.params
        if (self.trocar_adapts and x.rcm is not None and p.rcm is not None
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
            # Keep the margins of the enhanced preset (EQhs, EQcc_state) satisfied by zero too.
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
        m0 = mu[0] if self.uses_mu else 0.0
        s1 = x.s0 + self.params.loop_dt_s * (x.J @ u0 + x.drift + m0)
        px = self.c_px + self.f * s1
        return (float(px[0]), float(px[1]))

    def _cbf_gap(self, x: VpcInputs, mu: Array, u0: Array, s_bar: Array) -> float:
        """Exact minus linearized first-step CBF value (EQ114): ``|s_1 - s_bar_1|^2`` [f-units^2]."""
        if not self.preset.cbf:
            return 0.0
        p = self.params
        m0 = mu[0] if self.uses_mu else 0.0
        s1 = x.s0 + p.dt_s * (x.J @ u0 + x.drift + m0)
        d = s1 - s_bar[1]
        return float(d @ d)


__all__ = ["Builder", "Horizon", "Plan", "Planner", "ResidualOracle", "View", "rows_active"]
