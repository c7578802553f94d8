"""Closed-loop cycle timings per preset and solver, and the solvers' agreement on the same QPs.

Every (preset, solver) pair runs its own closed loop: the shared tick over a
:class:`~lapctl.bench.scene.CircleScene` (:class:`~lapctl.bench.scene.SceneLoop`, simulated time,
cycles back to back). The loops advance round-robin in chunks, so load from other
processes on the shared machine spreads over all pairs alike. Per cycle the controller's own
``stage_us`` (estimate, gp, build, solve, total) is kept, plus the tick's ``controller`` stage
(``cycle``), the safety filter, the adapter write (``publish``: encode + ``put`` on a Zenoh
publisher when one is given), the whole tick with its inputs (``tick``) and ``gp_update`` (the
GP's ``add_sample`` inside the estimate stage, on frame cycles). Timings are kept for active
cycles (status OK and let through by the supervisor); the share of active cycles is reported.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import qpsolvers
from numpy.typing import NDArray

from lapctl.bench.scene import CircleScene, SceneLoop
from lapctl.bench.stats import summary_us
from lapctl.config.models import LapctlConfig
from lapctl.controller.controller import Controller
from lapctl.messages import CycleStatus
from lapctl.vpc.problem import QP
from lapctl.vpc.solvers import Workspace, make_workspace

Array = NDArray[np.float64]

PRESETS = ("classical", "fully_tracking", "visionsafe", "visionsafe_enhanced")
SOLVERS = ("daqp", "piqp", "osqp", "clarabel")
#: Stages reported per cycle [us], in cycle order; ``cycle`` = the controller's whole step.
STAGES = ("estimate", "gp_update", "gp", "build", "solve", "filter", "publish", "cycle", "tick")

Publish = Callable[[bytes], None]


def copy_qp(qp: QP) -> QP:
    """A copy of ``qp`` that owns its arrays."""
    return QP(P=qp.P.copy(), c=qp.c.copy(), A=qp.A.copy(), l=qp.l.copy(), u=qp.u.copy(),
              lb=qp.lb.copy(), ub=qp.ub.copy(), S0=qp.S0.copy(), Gamma=qp.Gamma.copy(),
              rows=dict(qp.rows))


class _RecordingWorkspace(Workspace):
    """Delegates to a real workspace and keeps every ``keep_every``-th QP it is given."""

    def __init__(self, inner: Workspace, keep_every: int, keep_max: int) -> None:
        self.inner = inner
        self.name = inner.name
        self.kept: list[QP] = []
        self._k = 0
        self._every = keep_every
        self._max = keep_max

    def solve(self, qp: QP) -> qpsolvers.Solution:
        self._k += 1
        if self._k % self._every == 0 and len(self.kept) < self._max:
            # A copy: the controller's builder reuses its arrays every cycle.
            self.kept.append(copy_qp(qp))
        return self.inner.solve(qp)

    def reset(self) -> None:
        self.inner.reset()


def gp_offline_set(cfg: LapctlConfig, seed: int = 1, n_frames: int = 60) -> tuple[Array, Array]:
    """Residual samples (Z, Y) from a short visionsafe_enhanced run of the scene (the paper's
    offline set: ``gp.offline_max`` samples); the benchmark then runs at N = offline + window."""
    ctl = Controller(cfg, "visionsafe_enhanced")
    loop = SceneLoop(cfg, ctl, CircleScene(cfg, seed=seed))
    while ctl.gp.n_window < ctl.gp.window and loop.k < 100 * n_frames:
        loop.step()
    Z, Y = ctl.gp.data()
    # Two passes of the window make the offline set when it is larger than the window.
    while Z.shape[0] < cfg.gp.offline_max:
        Z = np.vstack([Z, Z + 1e-3])
        Y = np.vstack([Y, Y])
    return Z[: cfg.gp.offline_max], Y[: cfg.gp.offline_max]


@dataclass
class LoopRun:
    """One (preset, solver) closed loop (the shared tick over the scene) and its samples [us]."""

    preset: str
    solver: str
    ctl: Controller
    loop: SceneLoop
    recorder: _RecordingWorkspace | None
    samples: dict[str, list[float]] = field(default_factory=dict)
    statuses: dict[str, int] = field(default_factory=dict)
    slack_used: int = 0
    gp_update_ns: list[int] = field(default_factory=list)

    def run(self, n_cycles: int) -> None:
        """Advance the loop by ``n_cycles`` (simulated 1 / loop.rate_hz each)."""
        S = self.samples
        for _ in range(n_cycles):
            self.gp_update_ns.clear()
            t0 = time.perf_counter_ns()
            res = self.loop.step()
            t1 = time.perf_counter_ns()
            out = res.output
            if out is None:
                continue
            st = out.status.value
            self.statuses[st] = self.statuses.get(st, 0) + 1
            if out.status is not CycleStatus.OK or not res.allowed:
                continue
            self.slack_used += int(out.slack_used)
            su = out.stage_us
            for name in ("estimate", "gp", "build", "solve"):
                S.setdefault(name, []).append(su[name])
            S.setdefault("cycle", []).append(res.stage_us["controller"])
            S.setdefault("filter", []).append(res.stage_us["filter"])
            S.setdefault("publish", []).append(res.stage_us["adapter"])
            S.setdefault("tick", []).append((t1 - t0) / 1e3)
            if self.gp_update_ns:
                S.setdefault("gp_update", []).append(sum(self.gp_update_ns) / 1e3)

    def result(self) -> dict[str, Any]:
        """Stage summaries, status counts and the share of active cycles."""
        total = sum(self.statuses.values())
        ok = self.statuses.get(CycleStatus.OK.value, 0)
        return {
            "stages_us": {s: summary_us(self.samples.get(s, [])) for s in STAGES},
            "cycles": total,
            "active_share": round(ok / total, 4) if total else 0.0,
            "statuses": dict(self.statuses),
            "slack_used": self.slack_used,
            "solve_failed": self.ctl.counters["solve_failed"],
            "fault_recoveries": self.loop.recoveries,
        }


def with_solver(cfg: LapctlConfig, solver: str) -> LapctlConfig:
    """A copy of ``cfg`` with ``controller.solver = solver`` (the models are frozen).

    The reference solvers (not DAQP / PIQP) get a 1 s solve budget: with the configured 4 ms they
    fail "over budget" often, the controller then stops the camera and their loop is no longer
    the same closed loop as the others'.
    """
    upd: dict[str, Any] = {"solver": solver}
    if solver not in ("daqp", "piqp"):
        upd["max_solve_time_s"] = 1.0
    return cfg.model_copy(update={"controller": cfg.controller.model_copy(update=upd)})


def make_run(
    cfg: LapctlConfig,
    preset: str,
    solver: str,
    gp_offline: tuple[Array, Array] | None,
    publish: Publish | None,
    seed: int,
    record: bool,
) -> LoopRun:
    """A fresh closed loop of ``preset`` solved by ``solver``."""
    c = with_solver(cfg, solver)
    ctl = Controller(c, preset, gp_offline=gp_offline)
    rec = None
    if record:
        rec = _RecordingWorkspace(ctl.ws, keep_every=7, keep_max=150)
        ctl.ws = rec
    run = LoopRun(preset, solver, ctl, SceneLoop(c, ctl, CircleScene(c, seed=seed), publish), rec)
    add = ctl.gp.add_sample

    def timed_add(z: Any, y: Any) -> bool:
        t0 = time.perf_counter_ns()
        ok = add(z, y)
        run.gp_update_ns.append(time.perf_counter_ns() - t0)
        return ok

    ctl.gp.add_sample = timed_add  # type: ignore[method-assign]
    return run


def run_cycles(
    cfg: LapctlConfig,
    n_cycles: int,
    presets: tuple[str, ...] = PRESETS,
    solvers: tuple[str, ...] = SOLVERS,
    publish: Publish | None = None,
    chunk: int = 100,
    seed: int = 0,
    progress: Callable[[int], None] | None = None,
    ref_cycles: int | None = None,
) -> tuple[dict[str, dict[str, Any]], dict[str, list[QP]]]:
    """Closed-loop timings ``{preset: {solver: result}}`` and QPs kept from the DAQP loops.

    ``ref_cycles`` (default ``n_cycles``): cycles of the reference solvers (not DAQP / PIQP),
    which take milliseconds each; their loops run in the same round-robin, for fewer rounds.
    """
    n_ref = n_cycles if ref_cycles is None else min(ref_cycles, n_cycles)
    offline = gp_offline_set(cfg)
    runs = [
        make_run(cfg, p, s, offline, publish, seed, record=(s == solvers[0]))
        for p in presets for s in solvers
    ]
    for r in runs:  # warm-up: imports, first setup, caches (not recorded)
        r.run(30)
        r.samples.clear()
        r.statuses.clear()
        r.slack_used = 0
    done = 0
    while done < n_cycles:
        m = min(chunk, n_cycles - done)
        for r in runs:
            if r.solver not in ("daqp", "piqp") and done >= n_ref:
                continue
            k = min(m, n_ref - done) if r.solver not in ("daqp", "piqp") else m
            r.run(k)
            if progress is not None:
                progress(k)
        done += m
    out: dict[str, dict[str, Any]] = {}
    qps: dict[str, list[QP]] = {}
    for r in runs:
        out.setdefault(r.preset, {})[r.solver] = r.result()
        if r.recorder is not None:
            qps[r.preset] = r.recorder.kept
    return out, qps


def without_trocar(cfg: LapctlConfig) -> LapctlConfig:
    """``cfg`` without its port (``robot.rcm = "none"``): no RCM rows, no RCM check."""
    robot = cfg.robot.model_copy(update={"rcm": "none", "trocar": None})
    return cfg.model_copy(update={"robot": robot})


def rcm_overhead(
    cfg: LapctlConfig,
    n_cycles: int,
    presets: tuple[str, ...] = ("visionsafe", "visionsafe_enhanced"),
    chunk: int = 100,
    seed: int = 0,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """The software RCM's cost, measured in one run: per preset (DAQP), the same closed loop
    with and without the trocar, interleaved in chunks so that both see the same load.

    ``{preset: {"rcm": {stage: summary}, "none": {...}, "tick_p50_ratio", "cycle_p50_ratio"}}``
    (``tick``: controller step + safety filter + note_applied, the part the RCM touches);
    ``{}`` when ``cfg`` has no software RCM.
    """
    if cfg.robot.rcm != "software":
        return {}
    offline = gp_offline_set(cfg)
    variants = {"rcm": cfg, "none": without_trocar(cfg)}
    runs = {(p, v): make_run(c, p, "daqp", offline, None, seed, record=False)
            for p in presets for v, c in variants.items()}
    for r in runs.values():
        r.run(30)
        r.samples.clear()
        r.statuses.clear()
    done = 0
    while done < n_cycles:
        m = min(chunk, n_cycles - done)
        for r in runs.values():
            r.run(m)
            if progress is not None:
                progress(m)
        done += m
    out: dict[str, Any] = {}
    for p in presets:
        res = {v: runs[(p, v)].result() for v in variants}
        entry: dict[str, Any] = {v: {k: res[v]["stages_us"][k] for k in ("cycle", "tick",
                                                                         "build", "solve")}
                                 for v in variants}
        for k in ("tick", "cycle"):
            a, b = entry["rcm"][k]["p50"], entry["none"][k]["p50"]
            entry[f"{k}_p50_ratio"] = round(a / b, 3) if a and b else None
        for v in variants:
            entry[v]["active_share"] = res[v]["active_share"]
        out[p] = entry
    return out


def lean_vs_reference(
    cfg: LapctlConfig,
    n_cycles: int,
    preset: str = "visionsafe_enhanced",
    chunk: int = 50,
    seed: int = 0,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """The lean cycle against the reference path, and back-to-back against paced, in one run.

    Two closed loops (``preset``, DAQP) of the same scene and seed, advanced in turn in chunks
    of ``chunk`` cycles so that both see the same load: the controller's own, and one on the
    reference path (:func:`lapctl.bench.reference.use_reference`: ``build_qp`` and filterpy,
    the same results to rounding). The variants run on them:

    - ``lean`` / ``reference``: cycles back to back (as every other bench loop runs them);
      ``lean`` with the compiled kernels of :mod:`lapctl.accel` where numba is installed,
      ``lean_numpy`` the same path without them, ``reference`` the reference path in numpy;
      ``lean_numpy_paced`` the numpy lean path paced as ``lean_paced``;
    - ``lean_paced``: the lean path with a sleep to the next ``1 / loop.rate_hz`` deadline after
      each cycle, as the daemon runs it (the caches and the CPU go cold between ticks: the
      daemon's overhead, docs/performance.md "Daemon overhead").

    ``{variant: {stage: summary}, "cycle_p50_ratio_reference_over_lean",
    "cycle_p50_ratio_paced_over_back_to_back"}``.
    """
    from lapctl.bench.reference import use_reference

    offline = gp_offline_set(cfg)
    run = make_run(cfg, preset, "daqp", offline, None, seed, record=False)
    ref = make_run(cfg, preset, "daqp", offline, None, seed, record=False)
    use_reference(ref.ctl)
    run.run(30)
    ref.run(30)
    period = 1.0 / cfg.loop.rate_hz
    samples: dict[str, dict[str, list[float]]] = {}
    from lapctl import accel

    compiled = accel.enabled()
    variants = ("lean", "lean_numpy", "reference", "lean_paced", "lean_numpy_paced")
    done = 0
    while done < n_cycles:
        m = min(chunk, n_cycles - done)
        for v in variants:
            r = ref if v == "reference" else run
            accel.set_enabled(compiled and v in ("lean", "lean_paced"))
            r.samples = {}
            if v.endswith("_paced"):
                for _ in range(m):
                    t0 = time.perf_counter()
                    r.run(1)
                    rest = period - (time.perf_counter() - t0)
                    if rest > 0:
                        time.sleep(rest)
            else:
                r.run(m)
            for k, vals in r.samples.items():
                samples.setdefault(v, {}).setdefault(k, []).extend(vals)
            if progress is not None:
                progress(m)
        done += m
    accel.set_enabled(compiled)
    out: dict[str, Any] = {v: {k: summary_us(samples.get(v, {}).get(k, []))
                               for k in ("estimate", "gp", "build", "solve", "cycle", "filter",
                                         "tick")}
                           for v in variants}

    def ratio(a: str, b: str) -> float | None:
        x, y = out[a]["cycle"]["p50"], out[b]["cycle"]["p50"]
        return round(x / y, 3) if x and y else None

    out["cycle_p50_ratio_reference_over_lean"] = ratio("reference", "lean")
    out["cycle_p50_ratio_numpy_over_compiled"] = ratio("lean_numpy", "lean")
    out["cycle_p50_ratio_numpy_over_compiled_paced"] = ratio("lean_numpy_paced", "lean_paced")
    out["compiled_kernels"] = compiled
    out["cycle_p50_ratio_paced_over_back_to_back"] = ratio("lean_paced", "lean")
    out["preset"] = preset
    return out


def _qpsolvers_default(qp: QP, solver: str) -> Array | None:
    """What a user would write: the QP as it is (infinite slack bounds), default settings."""
    P, c, G, h, lb, ub = qp.as_qpsolvers()
    if solver == "quadprog":  # quadprog refuses infinite bounds
        ub = np.minimum(ub, 1e6)
    x = qpsolvers.solve_qp(P, c, G, h, lb=lb, ub=ub, solver=solver)
    return None if x is None else np.asarray(x, dtype=float)


def compare_solvers(
    qps: dict[str, list[QP]], n_joints: int,
    solvers: tuple[str, ...] = SOLVERS,
    default_solvers: tuple[str, ...] = ("piqp", "osqp", "clarabel", "daqp"),
) -> dict[str, Any]:
    """On the QPs of the closed loops: each workspace (warm, in sequence) and each solver through
    ``qpsolvers.solve_qp`` with its default settings, against DAQP's solution.

    Returns per preset: the largest ``|x - x_daqp|`` over the inputs U and over the first command
    u_0 [rad/s], the solve times [us] and the failures.
    """
    result: dict[str, Any] = {}
    for preset, lst in qps.items():
        if not lst:
            continue
        ref_ws = make_workspace("daqp")
        ref = []
        for qp in lst:
            sol = ref_ws.solve(qp)
            ref.append(None if not sol.found else np.asarray(sol.x))
        entry: dict[str, Any] = {"qps": len(lst), "workspace": {}, "qpsolvers_default": {}}
        for s in solvers:
            ws = make_workspace(s)
            entry["workspace"][s] = _agreement(lst, ref, n_joints, _bind_ws(ws))
        for s in default_solvers:
            if s not in qpsolvers.available_solvers:
                continue
            entry["qpsolvers_default"][s] = _agreement(lst, ref, n_joints, _bind_default(s))
        result[preset] = entry
    return result


def _bind_ws(ws: Workspace) -> Callable[[QP], Array | None]:
    def solve(qp: QP) -> Array | None:
        sol = ws.solve(qp)
        return np.asarray(sol.x) if sol.found and sol.x is not None else None
    return solve


def _bind_default(solver: str) -> Callable[[QP], Array | None]:
    def solve(qp: QP) -> Array | None:
        return _qpsolvers_default(qp, solver)
    return solve


def _agreement(
    lst: list[QP], ref: list[Array | None], n: int,
    solve: Callable[[QP], Array | None],
) -> dict[str, Any]:
    times, dx, du0 = [], [0.0], [0.0]
    failed = 0
    for qp, xr in zip(lst, ref, strict=True):
        t0 = time.perf_counter_ns()
        try:
            x = solve(qp)
        except Exception:
            x = None
        times.append((time.perf_counter_ns() - t0) / 1e3)
        if x is None or xr is None or not np.all(np.isfinite(x)):
            failed += 1
            continue
        nu = qp.Gamma.shape[1]
        dx.append(float(np.max(np.abs(x[:nu] - xr[:nu]))))
        du0.append(float(np.max(np.abs(x[:n] - xr[:n]))))
    return {"solve_us": summary_us(times), "max_abs_diff_U_rad_s": float(max(dx)),
            "max_abs_diff_u0_rad_s": float(max(du0)), "failed": failed}
