"""Run every part of ``lapctl bench`` in one process and collect the figures (JSON-ready)."""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lapctl.bench import cycle as cyc
from lapctl.bench import loop as lp
from lapctl.bench.actuator import actuator_cost
from lapctl.bench.daemon_e2e import daemon_e2e
from lapctl.bench.startup import measure_startup
from lapctl.bench.stats import machine, peak_rss_mb, rss_mb
from lapctl.config.models import LapctlConfig
from lapctl.provenance import provenance


@dataclass(frozen=True)
class BenchOptions:
    """Sizes of one run; :meth:`quick` finishes in under a minute on the 2-core machine."""

    cycles: int = 1000            # closed-loop cycles per (preset, DAQP / PIQP)
    ref_cycles: int = 300         # closed-loop cycles per (preset, OSQP / Clarabel)
    loop_s: float = 10.0          # the 100 Hz period-error run
    rate_s: float = 10.0          # each candidate rate of the sustained-rate search
    rates_hz: tuple[float, ...] = (100.0, 200.0, 333.0, 500.0, 1000.0, 1500.0, 2000.0)
    e2e_frames: int = 300         # keypoints per e2e mode
    daemon_s: float = 10.0        # the real daemon run (after its start-up)
    eval_seeds: int = 10          # the eval speed figure: paper-sim, every strategy
    eval_duration_s: float | None = None  # None: the scenario's own duration
    startup_runs: int = 30        # fresh processes per command of the start-up figures
    quick: bool = False

    @classmethod
    def quick_run(cls) -> BenchOptions:
        return cls(cycles=60, ref_cycles=60, loop_s=2.0, rate_s=1.5,
                   rates_hz=(100.0, 250.0, 500.0, 1000.0),
                   e2e_frames=40, daemon_s=3.0, eval_seeds=1, eval_duration_s=4.0,
                   startup_runs=8, quick=True)

    def steps(self) -> int:
        """Progress units: cycles of all loops, rates, e2e frames (both modes)."""
        n = len(cyc.PRESETS)
        cyc_steps = n * 2 * self.cycles + n * (len(cyc.SOLVERS) - 2) * self.ref_cycles
        cyc_steps += 4 * self.cycles  # rcm_overhead: 2 presets x with / without the trocar
        cyc_steps += 5 * self.cycles  # lean_vs_reference: lean, lean numpy, reference, 2 paced
        return cyc_steps + len(self.rates_hz) + 3 * self.e2e_frames + 3 + self.startup_runs


def run_bench(cfg: LapctlConfig, opts: BenchOptions,
              progress: Callable[[int], None] | None = None,
              config_path: Path | None = None) -> dict[str, Any]:
    """All figures: ``cycle_us``, ``stages_us``, ``solvers``, ``loop``, ``e2e_latency_us``,
    ``startup``, ``rss_mb``, ``machine``, ``provenance`` (version, commit, config digest,
    command line; see docs/performance.md for their meaning)."""
    warnings.simplefilter("ignore")  # qpsolvers' sparse-conversion / OSQP status warnings
    t_start = time.monotonic()
    info = machine()
    # First, while this process is still small: the start-up of --help, ctl and status.
    startup = measure_startup(opts.startup_runs, progress)
    runs, qps = cyc.run_cycles(cfg, opts.cycles, publish=None, progress=progress,
                               ref_cycles=opts.ref_cycles)
    cycle_us = {p: {s: {k: r["stages_us"]["cycle"][k] for k in ("p50", "p99", "max")}
                    for s, r in d.items()} for p, d in runs.items()}
    solvers = cyc.compare_solvers(qps, cfg.robot.n_joints)
    rcm_cost = cyc.rcm_overhead(cfg, opts.cycles, progress=progress)
    lean = cyc.lean_vs_reference(cfg, opts.cycles, progress=progress)
    offline = cyc.gp_offline_set(cfg)
    with lp.loopback_pair() as (router, _client):
        loop100 = lp.run_loop(cfg, cfg.loop.rate_hz, opts.loop_s, offline, router)
        if progress is not None:
            progress(1)
        best, per_rate = lp.max_sustained_rate(cfg, list(opts.rates_hz), opts.rate_s, offline,
                                               router, progress=progress)
    e2e_clock = lp.e2e_latency(cfg, offline, opts.e2e_frames, "clock", progress)
    e2e_kp = lp.e2e_latency(cfg, offline, opts.e2e_frames, "keypoint", progress)
    e2e_frame = lp.e2e_latency(cfg, offline, opts.e2e_frames, "frame", progress)
    eval_speed = _eval_speed(opts)
    if progress is not None:
        progress(1)
    dmn: dict[str, Any] = {"ok": False, "error": "no config path given"}
    if config_path is not None:
        try:
            dmn = daemon_e2e(config_path, offline, opts.daemon_s,
                             startup_s=2.0 if opts.quick else 3.0)
        except Exception as e:  # the other figures stand without it
            dmn = {"ok": False, "error": f"{type(e).__name__}: {e}"}
    if progress is not None:
        progress(1)
    if dmn.get("ok"):
        dpe = dmn["daemon"]["period_error_us"]
        period_error = {"p50": dpe["abs_p50"], "p99": dpe["abs_p99"],
                        "source": "lapctl run (the daemon's own summary, |error|)"}
    else:
        period_error = {k: loop100["period_error_us"][k] for k in ("p50", "p99")}
        period_error["source"] = "in-bench node (daemon clock), |error|"
    return {
        "cycle_us": cycle_us,
        "stages_us": {p: {s: r["stages_us"] for s, r in d.items()} for p, d in runs.items()},
        "closed_loop": {p: {s: {k: r[k] for k in ("cycles", "active_share", "statuses",
                                                  "slack_used", "solve_failed")}
                            for s, r in d.items()} for p, d in runs.items()},
        "solvers": solvers,
        "rcm_overhead": rcm_cost,
        "lean_vs_reference": lean,
        "actuator_model": actuator_cost(cfg, opts.cycles),
        "loop": {
            "rate_hz": cfg.loop.rate_hz,
            "period_error_us": period_error,
            "max_sustained_hz": best,
            "bench_node_at_rate": loop100,
            "daemon": dmn.get("daemon"),
            "sustained_search": per_rate,
            "overrun_limit_share": 0.001,
            "pause_threshold_ms": lp.PAUSE_MS,
            "sustained_method": "in-bench node: daemon clock + mailbox + controller + filter + "
                                "publish, keypoints in process",
        },
        "e2e_latency_us": {
            "p50": e2e_kp["total_us"]["p50"],
            "p99": e2e_kp["total_us"]["p99"],
            "excludes": "tick wait (keypoint-triggered tick)",
            "keypoint_triggered": e2e_kp,
            "at_loop_rate": e2e_clock,
            "frame_aligned": e2e_frame,
            "daemon": dmn,
        },
        "eval_speed": eval_speed,
        "startup": startup,
        "issue16": issue16_table(cycle_us, lean, dmn, e2e_kp, e2e_clock, e2e_frame, best,
                                 eval_speed, cfg),
        "issue16_anchors": issue16_anchors(cycle_us, solvers, dmn),
        "rss_mb": round(rss_mb(), 1),
        "peak_rss_mb": round(peak_rss_mb(), 1),
        "machine": info,
        "provenance": provenance(cfg),
        "quick": opts.quick,
        "options": {"cycles": opts.cycles, "ref_cycles": opts.ref_cycles, "loop_s": opts.loop_s, "rate_s": opts.rate_s,
                    "rates_hz": list(opts.rates_hz), "e2e_frames": opts.e2e_frames},
        "wall_s": round(time.monotonic() - t_start, 1),
    }


def _eval_speed(opts: BenchOptions) -> dict[str, Any]:
    """``lapctl eval --scenario paper-sim --strategies all --seeds N --jobs auto`` timed
    (``opts.eval_seeds``; the quick run: one seed of 4 s)."""
    from lapctl.commands.eval import speed_figures
    from lapctl.eval.parallel import available_cpus
    from lapctl.eval.runner import ALL_STRATEGIES, evaluate
    from lapctl.sim.scenario import load_scenario, load_scenario_config, scenario_with

    try:
        scn = load_scenario("paper-sim")
        if opts.eval_duration_s is not None:
            scn = scenario_with(scn, duration_s=opts.eval_duration_s)
        cfg = load_scenario_config(scn)
        jobs = available_cpus()
        t0 = time.monotonic()
        res = evaluate(cfg, scn, list(ALL_STRATEGIES), list(range(opts.eval_seeds)), jobs=jobs)
        wall = time.monotonic() - t0
        sim_s = float(sum(tr.t_s.size for tr in res.traces.values())) / cfg.loop.rate_hz
        out = speed_figures(wall, sim_s, jobs, None)
        out.update({"scenario": "paper-sim", "strategies": list(ALL_STRATEGIES),
                    "seeds": opts.eval_seeds, "duration_s": scn.duration_s})
        return out
    except Exception as e:  # the other figures stand without it
        return {"error": f"{type(e).__name__}: {e}"}


def issue16_table(cycle_us: dict[str, Any], lean: dict[str, Any], dmn: dict[str, Any],
                  e2e_kp: dict[str, Any], e2e_clock: dict[str, Any], e2e_frame: dict[str, Any],
                  best_hz: float, eval_speed: dict[str, Any], cfg: LapctlConfig) -> dict[str, Any]:
    """Every figure of issue 16's table from this run, each with its target and whether it is
    met (None when the figure is missing)."""
    c = cycle_us.get("visionsafe_enhanced", {}).get("daqp", {})
    paced = lean.get("lean_paced", {}).get("cycle", {})
    d_st = ((dmn.get("daemon") or {}).get("stages_us") or {}).get("controller", {})
    d50 = d_st.get("p50")

    def ratio(a: float | None, b: float | None) -> float | None:
        return round(a / b, 3) if a and b else None

    rows: dict[str, dict[str, Any]] = {
        "cycle_p50_us": {"value": c.get("p50"), "target": 250.0, "le": True},
        "cycle_p99_us": {"value": c.get("p99"), "target": 500.0, "le": True},
        "daemon_controller_over_bench_p50": {
            "value": ratio(d50, c.get("p50")), "target": 1.3, "le": True,
            "daemon_controller_us": {"p50": d50, "p99": d_st.get("p99")},
            "over_paced_bench_p50": ratio(d50, paced.get("p50")),
            "paced_bench_cycle_us": {"p50": paced.get("p50"), "p99": paced.get("p99")}},
        "e2e_keypoint_triggered_p50_us": {"value": e2e_kp["total_us"]["p50"], "target": 1000.0,
                                          "le": True},
        "e2e_at_loop_rate_p50_us": {
            "value": (e2e_frame if cfg.loop.tick_align == "frame" else e2e_clock
                      )["total_us"]["p50"],
            "target": 3000.0, "le": True, "tick_align": cfg.loop.tick_align,
            "deadline_ticks_p50_us": e2e_clock["total_us"]["p50"],
            "frame_aligned_ticks_p50_us": e2e_frame["total_us"]["p50"]},
        "max_sustained_hz": {"value": best_hz, "target": 1000.0, "le": False},
        "eval_real_time_factor": {"value": eval_speed.get("real_time_factor"), "target": 50.0,
                                  "le": False,
                                  "s_per_simulated_min": eval_speed.get("s_per_simulated_min")},
    }
    for r in rows.values():
        v, t, le = r["value"], r["target"], r.pop("le")
        r["met"] = None if v is None else bool(v <= t if le else v >= t)
        r["target"] = ("<= " if le else ">= ") + f"{t:g}"
    return rows


def issue16_anchors(cycle_us: dict[str, Any], solvers: dict[str, Any],
                    dmn: dict[str, Any]) -> dict[str, Any]:
    """Issue 16's anchors beside this run's figures: the published ones (AutoCam, acados NMPC;
    not measured here) and, measured in this run on the visionsafe_enhanced QPs, the native
    DAQP solve alone (warm workspace), DAQP and OSQP through ``qpsolvers.solve_qp`` with its
    defaults (OSQP's distance from DAQP's ``u_0`` included), the controller cycle and the
    daemon's whole cycle [us]."""
    sv = solvers.get("visionsafe_enhanced", {})
    ws = sv.get("workspace", {}).get("daqp", {})
    qd = sv.get("qpsolvers_default", {})
    d = (dmn.get("daemon") or {}).get("cycle_us", {})
    c = cycle_us.get("visionsafe_enhanced", {}).get("daqp", {})

    def solve(x: dict[str, Any]) -> dict[str, Any]:
        st = x.get("solve_us", {})
        return {"p50": st.get("p50"), "p99": st.get("p99"),
                "max_abs_diff_u0_rad_s": x.get("max_abs_diff_u0_rad_s")}

    return {
        "published": {"autocam_dvrk_python_ros_ms_per_loop": {"mean": 6.8, "std": 12.8},
                      "acados_nmpc_from_python_ms": 2.0},
        "daqp_native_solve_us": solve(ws),
        "qpsolvers_daqp_default_us": solve(qd.get("daqp", {})),
        "qpsolvers_osqp_default_us": solve(qd.get("osqp", {})),
        "controller_cycle_us": {"p50": c.get("p50"), "p99": c.get("p99")},
        "daemon_whole_cycle_us": {"p50": d.get("p50"), "p99": d.get("p99")},
    }
