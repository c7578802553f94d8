"""Closed-loop evaluation: the deployed tick and the simulated plant in lockstep, faster than real time.

Per strategy and seed, two runs with the same instrument motion: the disturbed plant and its
nominal (undisturbed) twin; the metrics compare them (docs/method.md section 8). One plant step
per tick (``1 / loop.rate_hz``); sim time is the tick's clock. The tick is the daemon's
(:class:`lapctl.spine.Tick`): the wire decoders and mailboxes, the supervisor's rules, the safety
filter and the command's validity all act as on the robot.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lapctl.config.models import STRATEGIES, LapctlConfig
from lapctl.controller.controller import Controller
from lapctl.controller.types import CycleOutput
from lapctl.eval import metrics as m
from lapctl.eval.parallel import run_all
from lapctl.exceptions import ConfigError
from lapctl.kinematics.rcm import RcmModel
from lapctl.messages import CycleStatus, KeypointFrame
from lapctl.safety import SupervisorState
from lapctl.sim.plant import SimPlant
from lapctl.sim.scenario import Scenario
from lapctl.spine import InProcessArm, Tick, TickResult
from lapctl.spine.driver import InProcessLoop, SimClock
from lapctl.wire.encode import (
    encode_instruments,
    encode_joint_state,
    encode_keypoints,
    encode_target,
    encode_wrench,
)

Array = NDArray[np.float64]

Observer = Callable[[int, int, TickResult, KeypointFrame | None, Array], None]
"""Called after each tick: ``(cycle, now_ns, tick result, latest keypoints, command [rad/s])``."""
ObserverRun = AbstractContextManager[Observer]

_STATUS_CODES = {s: i for i, s in enumerate(CycleStatus)}
_STATE_CODES = {s: i for i, s in enumerate(SupervisorState)}
#: Evaluation-only variants: name -> the preset it runs. ``oracle``: VisionSafe whose prediction
#: uses the TRUE plant's residual (exact DH, friction, lag, payload; noise and latency still on),
#: the upper bound of what residual learning can give (``SimPlant.oracle_residual``).
EVAL_VARIANTS = {"oracle": "visionsafe"}
ALL_STRATEGIES = (*STRATEGIES, *EVAL_VARIANTS)
#: The baseline the evaluation can run beside the strategies: the camera held still
#: (``--strategies ...,no_controller``; not part of ``all``).
NO_CONTROLLER = "no_controller"
# Wall-clock solve budget in lockstep runs [s]: large, so a run does not depend on machine load.
LOCKSTEP_SOLVE_BUDGET_S = 1.0


def lockstep_config(cfg: LapctlConfig) -> LapctlConfig:
    """``cfg`` for a faster-than-real-time run: the solve-time budget lifted.

    The budget guards the real-time loop; in lockstep, wall-clock solve times measure the machine
    (2 shared cores here: 4 ms overruns came and went with the load), so they would make results
    depend on it. Overruns of the configured budget are still counted (``solve_over_budget``).
    """
    ctl = cfg.controller.model_copy(update={"max_solve_time_s": LOCKSTEP_SOLVE_BUDGET_S})
    return cfg.model_copy(update={"controller": ctl})


@dataclass
class Trace:
    """Per-cycle record of one closed-loop run (K cycles; NaN where a value does not exist).

    ``s_true_px`` (K, 2) the noise-free tracked point at the cycle's start, ``s_est_px`` the
    controller's estimate, ``s_pred_px`` its prediction of the next cycle's point [px];
    ``qd_rad_s`` (K, n) what the arm ran over the cycle (the command sent, while valid); ``camera_m`` (K, 3) the true camera
    origin in ``base``; ``h_px2``, ``sigma_s_px``, ``slack``, ``solve_us`` (K,); ``active`` (K,)
    bool; ``status`` (K,) CycleStatus index (no_state when not stepped); ``state`` (K,) the
    supervisor's state after the tick (SupervisorState index); ``target`` (K,) the current target id ("" if none).
    ``true_residual`` (K, 2): the plant's true model residual over the cycle
    (``SimPlant.last_true_residual``) [f-units/s]; ``gp_mean`` (K, 2), ``gp_var`` (K,): the GP's
    posterior at the cycle's estimate and applied command (NaN in presets without the GP).
    """

    strategy: str
    seed: int
    nominal: bool
    dt_s: float
    t_s: Array
    s_true_px: Array
    s_est_px: Array
    s_pred_px: Array
    qd_rad_s: Array
    camera_m: Array
    h_px2: Array
    sigma_s_px: Array
    slack: Array
    solve_us: Array
    active: NDArray[np.bool_]
    status: NDArray[np.int64]
    state: NDArray[np.int64]
    tips_px: dict[str, Array] = field(default_factory=dict)
    target: list[str] = field(default_factory=list)
    counters: dict[str, int] = field(default_factory=dict)
    true_residual: Array = field(default_factory=lambda: np.zeros((0, 2)))
    gp_mean: Array = field(default_factory=lambda: np.zeros((0, 2)))
    gp_var: Array = field(default_factory=lambda: np.zeros(0))
    s_horizon_px: Array = field(default_factory=lambda: np.zeros((0, 2)))
    # The true shaft against the simulated port (lapctl/sim/trocar.py) [m], (K,).
    rcm_error_m: Array = field(default_factory=lambda: np.zeros(0))
    # The controller's own model of it at the reported joints (NaN without a trocar) [m].
    rcm_model_error_m: Array = field(default_factory=lambda: np.zeros(0))
    # The true insertion (lens ahead of the port's rest point along the true shaft) [m], (K,).
    rcm_insertion_m: Array = field(default_factory=lambda: np.zeros(0))


def load_gp_offline(cfg: LapctlConfig) -> tuple[Array, Array] | None:
    """The GP offline samples named by ``gp.offline_samples_path`` (None when unset)."""
    from lapctl.gp import load_offline_for

    return load_offline_for(cfg)


class BaselineController:
    """The ``no_controller`` baseline: the estimate of the wrapped controller, never a command
    (INACTIVE, zero velocity): the camera stays where it is."""

    def __init__(self, inner: Controller) -> None:
        self.inner = inner
        self.preset = inner.preset
        self.counters = inner.counters

    @property
    def strategy(self) -> str:
        return NO_CONTROLLER

    @property
    def rcm(self) -> RcmModel | None:
        """The wrapped controller's RCM model (:attr:`lapctl.spine.ControllerPort.rcm`)."""
        return self.inner.rcm

    def set_strategy(self, name: str) -> None:
        return None

    def reset(self) -> None:
        self.inner.reset()

    def on_keypoints(self, frame: Any, now_ns: int) -> None:
        self.inner.on_keypoints(frame, now_ns)

    def on_target(self, target: Any) -> None:
        self.inner.on_target(target)

    def on_instruments(self, tips: dict[str, tuple[float, float, float]],
                       stamp_ns: int | None = None) -> None:
        self.inner.on_instruments(tips, stamp_ns)

    def on_wall_force(self, f_in_flange_n: Array | None, why: str = "") -> None:
        self.inner.on_wall_force(f_in_flange_n, why)

    def step(self, q: Array, now_ns: int, qd_meas: Array | None = None) -> CycleOutput:
        out = self.inner.step(q, now_ns, qd_meas)
        return CycleOutput(qd=np.zeros(self.inner.n), status=CycleStatus.INACTIVE,
                           s_px=out.s_px)

    def note_applied(self, qd: Array, now_ns: int) -> None:
        self.inner.note_applied(qd, now_ns)

    def gp_at(self, qd: Array) -> Any:
        return None


class LockstepRobot(InProcessArm):
    """The hardware boundary of a lockstep run: the simulated arm's command interface.

    Honours a command until its ``valid_until_ns`` (sim time), as a robot side must: after that,
    zero; counts the commands that ran out (``expired``). Healthy always (the plant has no link
    to lose).
    """

    name = "lockstep"

    def __init__(self, n: int) -> None:
        super().__init__(n)
        self.expired = 0

    def command_at(self, t_ns: int) -> Array:
        """What the arm runs at sim time ``t_ns`` [ns] (n,) [rad/s]."""
        if t_ns > self.valid_until_ns >= 0:
            self.expired += 1
            self.valid_until_ns = -1
        return super().command_at(t_ns)


class LockstepPlant:
    """The simulated plant as the in-process driver's :class:`lapctl.spine.driver.Plant`, one
    plant step per loop period ``dt_s``.

    Its messages are the wire messages a robot driver and vision node send: ``in/joint_state``
    every cycle, ``in/keypoints`` per delivered frame, ``in/target`` on change, ``in/wrench``
    every cycle when the plant has a body wall, and ``in/instruments`` from the instrument
    arms' kinematics every ``kin_every`` cycles when the scenario has them (0: never). The
    observation of the current cycle is kept in :attr:`obs` (the trace's ground truth).
    """

    def __init__(self, plant: SimPlant, dt_s: float, kin_every: int = 0) -> None:
        self.plant = plant
        self.dt_s = dt_s
        self.kin_every = kin_every
        self.k = 0  # cycles observed so far
        self.obs: Any = None
        self._seq = {ch: 0 for ch in ("js", "kp", "inst", "tgt", "ft")}
        self._last_target: tuple[str, str] | None = None

    def _next(self, ch: str) -> int:
        self._seq[ch] += 1
        return self._seq[ch]

    def messages(self, now_ns: int) -> list[tuple[str, bytes]]:
        """Observe the plant and give its messages at sim time ``now_ns``."""
        obs = self.obs = self.plant.observe()
        out = [("in/joint_state", encode_joint_state(obs.q_rad, obs.qd_rad_s,
                                                     seq=self._next("js"), stamp_ns=now_ns))]
        if obs.keypoints is not None:
            out.append(("in/keypoints", encode_keypoints(obs.keypoints, seq=self._next("kp"),
                                                         stamp_ns=now_ns)))
        tgt = obs.target
        if tgt is not None and (tgt.id, tgt.phase) != self._last_target:
            out.append(("in/target", encode_target(tgt, seq=self._next("tgt"), stamp_ns=now_ns)))
            self._last_target = (tgt.id, tgt.phase)
        if obs.wall_force_in_flange_n is not None:  # the flange F/T sensor (in/wrench)
            out.append(("in/wrench", encode_wrench(obs.wall_force_in_flange_n,
                                                   seq=self._next("ft"), stamp_ns=now_ns)))
        if self.kin_every and self.k % self.kin_every == 0:
            # The instrument arms' tip positions in base [m].
            tips = self.plant.kinematic_tips(obs.t_s)
            out.append(("in/instruments", encode_instruments(tips, seq=self._next("inst"),
                                                             stamp_ns=now_ns)))
        self.k += 1
        return out

    def move(self, qd_rad_s: Array) -> None:
        """One plant step of ``dt_s`` with what the arm runs."""
        self.plant.step(qd_rad_s, self.dt_s)


def run_closed_loop(
    cfg: LapctlConfig,
    scenario: Scenario,
    strategy: str,
    seed: int,
    nominal: bool = False,
    observer: Observer | None = None,
) -> Trace:
    """One closed-loop run of ``strategy`` on ``scenario`` (disturbed, or the nominal twin),
    through the deployed loop: :class:`lapctl.spine.Tick` (supervisor, safety filter, command
    validity) with the plant behind :class:`LockstepRobot`.

    Each cycle at sim time ``k / rate_hz`` is one step of the in-process driver
    (:class:`lapctl.spine.driver.InProcessLoop`): the plant's observation goes in as wire
    messages (:class:`LockstepPlant`), the tick runs (autonomy enabled at the first cycle, as
    ``lapctl run`` on the sim does), and the plant advances one loop period with what the arm
    runs (the command while valid, else zero). The controller runs under
    :func:`lockstep_config` (no wall-clock budget), so a run is a function of the seed.
    ``observer`` (the live view of ``lapctl eval --view``) is called after each tick with
    ``(cycle, now_ns, tick result, latest keypoints, command)``.
    """
    plant = SimPlant(cfg, scenario, seed, nominal=nominal)
    cal = None
    if scenario.trocar.controller_point == "calibrated" and cfg.robot.trocar is not None:
        # The controller holds the trocar a user calibrates through its own kinematics.
        cal = plant.calibrated_trocar()
        tr_cfg = cfg.robot.trocar.model_copy(
            update={"p_in_base_m": [float(v) for v in cal.p_trocar_in_base_m]})
        cfg = cfg.model_copy(update={"robot": cfg.robot.model_copy(update={"trocar": tr_cfg})})
    oracle = plant.oracle_residual if strategy in EVAL_VARIANTS else None
    baseline = strategy == NO_CONTROLLER
    ccfg = lockstep_config(cfg)
    inner = Controller(
        # The baseline steps a cheap preset for the estimate only; its commands are not applied.
        ccfg, "visionsafe" if baseline else EVAL_VARIANTS.get(strategy, strategy),
        gp_offline=None if baseline else load_gp_offline(cfg), residual_oracle=oracle,
    )
    ctrl: Any = BaselineController(inner) if baseline else inner
    robot = LockstepRobot(plant.n)
    tick = Tick(ccfg, controller=ctrl, adapter=robot, clock=SimClock(),
                recorder=getattr(observer, "recorder_for", lambda _c: None)(ccfg))
    dt = 1.0 / cfg.loop.rate_hz
    kin = scenario.kinematics
    lockstep = LockstepPlant(
        plant, dt, max(1, round(cfg.loop.rate_hz / kin.rate_hz)) if kin.enabled else 0)
    loop = InProcessLoop(tick, lockstep)
    K = int(np.ceil(plant.duration_s / dt - 1e-9))
    n = plant.n
    nan2 = np.full((K, 2), np.nan)
    tr = Trace(
        strategy=strategy,
        seed=seed,
        nominal=nominal,
        dt_s=dt,
        t_s=np.arange(K, dtype=float) * dt,
        s_true_px=nan2.copy(),
        s_est_px=nan2.copy(),
        s_pred_px=nan2.copy(),
        qd_rad_s=np.zeros((K, n)),
        camera_m=np.zeros((K, 3)),
        h_px2=np.full(K, np.nan),
        sigma_s_px=np.zeros(K),
        slack=np.zeros(K),
        solve_us=np.zeros(K),
        active=np.zeros(K, dtype=bool),
        status=np.full(K, _STATUS_CODES[CycleStatus.NO_STATE], dtype=np.int64),
        state=np.zeros(K, dtype=np.int64),
        tips_px={tool: nan2.copy() for tool in plant.tool_ids},
        true_residual=nan2.copy(),
        gp_mean=nan2.copy(),
        gp_var=np.full(K, np.nan),
        s_horizon_px=nan2.copy(),
        rcm_error_m=np.zeros(K),
        rcm_model_error_m=np.full(K, np.nan),
        rcm_insertion_m=np.zeros(K),
    )
    with_gp = ctrl.preset.gp and oracle is None and not baseline
    last_kp = None
    for k in range(K):
        now_ns = round(k * dt * 1e9)
        step = loop.step(now_ns)  # observe, offer, (enable), tick, command, plant step
        obs, res, qd = lockstep.obs, step.result, step.qd_rad_s
        out = res.output
        if obs.true_s_px is not None:
            tr.s_true_px[k] = obs.true_s_px
        for tool, s in obs.true_tips_px.items():
            tr.tips_px[tool][k] = s
        if observer is not None:
            last_kp = obs.keypoints if obs.keypoints is not None else last_kp
            observer(k, now_ns, res, last_kp, qd)
        if out is not None:
            if out.s_px is not None:
                tr.s_est_px[k] = out.s_px
            if out.s_next_px is not None:
                tr.s_pred_px[k] = out.s_next_px
            if out.s_horizon_px is not None:
                tr.s_horizon_px[k] = out.s_horizon_px
            tr.h_px2[k] = out.h_px2
            tr.sigma_s_px[k] = out.sigma_s_px
            tr.slack[k] = out.slack
            tr.solve_us[k] = out.solve_us
            tr.active[k] = out.active
            tr.status[k] = _STATUS_CODES[out.status]
            tr.rcm_model_error_m[k] = out.rcm_error_m
        tr.qd_rad_s[k] = qd
        tr.camera_m[k] = obs.camera_position_m
        tr.rcm_error_m[k] = obs.rcm_error_m
        tr.rcm_insertion_m[k] = obs.rcm_insertion_m
        tr.state[k] = _STATE_CODES[res.state]
        tr.target.append(obs.target.id if obs.target is not None else "")
        if with_gp and (g := ctrl.gp_at(qd)) is not None:
            tr.gp_mean[k], tr.gp_var[k] = g
        tr.true_residual[k] = plant.last_true_residual  # of the plant step just made
    tr.counters = dict(ctrl.counters)
    sv = tick.supervisor
    for name in ("holds", "faults", "estops", "transitions"):
        tr.counters[f"supervisor_{name}"] = sv.counters[name]
    tr.counters.update({f"filter_{k}": v for k, v in tick.filter.counters.items()})
    tr.counters["commands_expired"] = robot.expired
    tr.counters["plant_frames"] = plant.frames_captured
    tr.counters["plant_detections_dropped"] = plant.detections_dropped
    if cal is not None:
        tr.counters["trocar_calibration_residual_um"] = round(1e6 * cal.residual_rms_m)
    ad = inner.trocar_adapter
    if ad is not None:
        tr.counters["trocar_adapt_offset_um"] = round(1e6 * ad.offset_m())
        tr.counters["trocar_adapt_clamped"] = ad.clamped
    return tr


def run_metrics(
    cfg: LapctlConfig, disturbed: Trace, nominal: Trace | None
) -> dict[str, float]:
    """Every metric of one disturbed run (MAE / RMSE against its nominal twin when given)."""
    c = cfg.fov_center_px
    r = cfg.fov.radius_px
    s = disturbed.s_true_px
    inertia = cfg.robot.mac_inertia_diag or [1.0] * cfg.robot.n_joints
    out: dict[str, float] = {
        "fovsr": m.fovsr(s, c, r),
        "avss": m.avss(s, c, r),
        "mac": m.mac(disturbed.qd_rad_s, inertia, disturbed.dt_s),
        "path_length_m": m.path_length(disturbed.camera_m),
        "out_of_view_events": float(m.out_of_view_events(s, c, r)),
        "pred_rmse": m.pred_rmse(disturbed.s_pred_px, s, r),
        "horizon_pred_rmse": m.pred_rmse(
            disturbed.s_horizon_px, s, r,
            steps=round(cfg.controller.horizon_np * cfg.controller.prediction_step_s / disturbed.dt_s),
        ),
        "pred_disp_rmse": m.pred_disp_rmse(disturbed.s_pred_px, disturbed.s_est_px, s, r),
        "est_rmse": m.est_rmse(disturbed.s_est_px, s, r),
        "rcm_error_max_mm": m.rcm_error_max_mm(disturbed.rcm_error_m),
        "rcm_error_rms_mm": m.rcm_error_rms_mm(disturbed.rcm_error_m),
        "rcm_model_error_max_mm": m.rcm_error_max_mm(disturbed.rcm_model_error_m),
        "insertion_change_max_mm": (
            1e3 * float(np.max(np.abs(disturbed.rcm_insertion_m - disturbed.rcm_insertion_m[0])))
            if disturbed.rcm_insertion_m.size else 0.0),
        "active_share": float(np.mean(disturbed.active)),
        "slack_share": float(np.mean(disturbed.slack > 1e-6)),
        "sigma_s_mean_px": float(np.mean(disturbed.sigma_s_px)),
        "view_lost_share": float(
            np.mean(disturbed.status == _STATUS_CODES[CycleStatus.VIEW_LOST])
        ),
        "solve_failed": float(
            np.sum(disturbed.status == _STATUS_CODES[CycleStatus.SOLVE_FAILED])
        ),
        "hold_share": float(np.mean(disturbed.state == _STATE_CODES[SupervisorState.HOLD])),
        "fault_share": float(np.mean(disturbed.state == _STATE_CODES[SupervisorState.FAULT])),
        "solve_over_budget": float(
            np.sum(disturbed.solve_us > cfg.controller.max_solve_time_s * 1e6)
        ),
        "solve_us_p50": float(np.median(disturbed.solve_us[disturbed.solve_us > 0]))
        if np.any(disturbed.solve_us > 0)
        else 0.0,
    }
    # Two or more instruments: each tip's FoVSR and the true midpoint's (issue 13).
    if len(disturbed.tips_px) > 1:
        for tool, tp in disturbed.tips_px.items():
            out[f"fovsr_{tool}"] = m.fovsr(tp, c, r)
        mid = np.mean(np.stack(list(disturbed.tips_px.values())), axis=0)
        out["fovsr_midpoint"] = m.fovsr(mid, c, r)
        out["fovsr_all_tips"] = float(
            np.mean(np.all([m.inside_fov(tp, c, r) for tp in disturbed.tips_px.values()], axis=0))
        )
    # Cumulative MAC at the end of each target's segment (the paper's L0 -> L1 table: "L1").
    series = m.mac_series(disturbed.qd_rad_s, inertia, disturbed.dt_s)
    for tid in dict.fromkeys(t for t in disturbed.target if t):
        last = max(k for k, t in enumerate(disturbed.target) if t == tid)
        out[f"mac_until_{tid}"] = float(series[last])
    if nominal is not None:
        mae, rmse = m.deviation(s, nominal.s_true_px, r)
        out["mae"], out["rmse"] = mae, rmse
        out["nominal_fovsr"] = m.fovsr(nominal.s_true_px, c, r)
        out["nominal_pred_rmse"] = m.pred_rmse(nominal.s_pred_px, nominal.s_true_px, r)
    out.update(m.gp_truth_metrics(
        disturbed.true_residual, disturbed.gp_mean, disturbed.gp_var, disturbed.active
    ))
    return out


@dataclass(frozen=True)
class Job:
    """One closed-loop run to do."""

    strategy: str
    seed: int
    nominal: bool


def _run_job(args: tuple[LapctlConfig, Scenario, Job],
             observe: Callable[[Job], ObserverRun] | None = None) -> Trace:
    cfg, scn, job = args
    if observe is None:
        return run_closed_loop(cfg, scn, job.strategy, job.seed, job.nominal)
    with observe(job) as obs:
        return run_closed_loop(cfg, scn, job.strategy, job.seed, job.nominal, observer=obs)


@dataclass
class EvalResult:
    """All runs of an evaluation: metrics per strategy and seed, and the traces."""

    scenario: str
    seeds: list[int]
    strategies: list[str]
    per_seed: dict[str, list[dict[str, float]]]
    traces: dict[tuple[str, int, bool], Trace]

    def summary(self) -> dict[str, Any]:
        """The ``results.json`` document: per strategy, mean and std (and min, max) of each metric."""
        out: dict[str, Any] = {"scenario": self.scenario, "seeds": len(self.seeds), "strategies": {}}
        for s in self.strategies:
            rows = self.per_seed[s]
            keys = sorted({k for r in rows for k in r})
            out["strategies"][s] = {k: m.mean_std([r.get(k, np.nan) for r in rows]) for k in keys}
        out["seed_list"] = list(self.seeds)
        return out


def parse_strategies(text: str | Sequence[str]) -> list[str]:
    """``all`` or a comma list of preset names, validated."""
    items = [t.strip() for t in (text.split(",") if isinstance(text, str) else text) if t.strip()]
    if items == ["all"]:
        return list(ALL_STRATEGIES)
    bad = [s for s in items if s not in ALL_STRATEGIES and s != NO_CONTROLLER]
    if bad or not items:
        raise ConfigError(
            f"unknown strategy {bad or items}; known: all, {', '.join(ALL_STRATEGIES)}, "
            f"{NO_CONTROLLER}"
        )
    return items


def evaluate(
    cfg: LapctlConfig,
    scenario: Scenario,
    strategies: Sequence[str],
    seeds: Sequence[int],
    jobs: int = 1,
    on_done: Callable[[Job], None] | None = None,
    observe: Callable[[Job], ObserverRun] | None = None,
    cluster: str | None = None,
) -> EvalResult:
    """Run every (strategy, seed) on the disturbed plant and its nominal twin; collect metrics.

    ``jobs`` > 1 runs them in that many worker processes, ``cluster`` (a Dask scheduler's
    address) on that cluster (:mod:`lapctl.eval.parallel`: the same results either way).
    ``on_done`` is called per finished run.
    ``observe(job)`` (the live view, in this process: ``jobs`` is then 1) gives a context
    manager whose value observes the run's cycles.
    """
    if observe is not None:
        jobs, cluster = 1, None
    todo = [Job(s, seed, nom) for s in strategies for seed in seeds for nom in (False, True)]
    traces: dict[tuple[str, int, bool], Trace] = {}
    payload = [(cfg, scenario, j) for j in todo]
    if cluster or jobs > 1:
        for job, tr in zip(todo, run_all(_run_job, payload, jobs, cluster), strict=True):
            traces[(job.strategy, job.seed, job.nominal)] = tr
            if on_done:
                on_done(job)
    else:
        for p in payload:
            tr = _run_job(p, observe)
            job = p[2]
            traces[(job.strategy, job.seed, job.nominal)] = tr
            if on_done:
                on_done(job)
    per_seed = {
        s: [run_metrics(cfg, traces[(s, seed, False)], traces[(s, seed, True)]) for seed in seeds]
        for s in strategies
    }
    return EvalResult(scenario.name, list(seeds), list(strategies), per_seed, traces)


__all__ = [
    "ALL_STRATEGIES",
    "EVAL_VARIANTS",
    "NO_CONTROLLER",
    "BaselineController",
    "EvalResult",
    "Job",
    "LockstepPlant",
    "LockstepRobot",
    "Trace",
    "evaluate",
    "load_gp_offline",
    "lockstep_config",
    "parse_strategies",
    "run_closed_loop",
    "run_metrics",
]
