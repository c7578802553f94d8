"""``lapctl eval``: closed-loop comparison of the controller presets on a simulated scenario."""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lapctl.commands import CONFIG_HELP
from lapctl.exceptions import ConfigError

if TYPE_CHECKING:
    from lapctl.eval.runner import Job

NAME = "eval"
HELP = "run the presets in closed loop on a simulated scenario; write results and plots"

#: What ``--strategies`` accepts (``lapctl.eval.runner.ALL_STRATEGIES`` and ``NO_CONTROLLER``;
#: tests/eval keeps them equal): the daemon's presets, then the evaluation-only runs.
PRESETS = ("classical", "fully_tracking", "visionsafe", "visionsafe_enhanced")
EVAL_ONLY = ("oracle", "no_controller")
EPILOG = """\
strategies: classical, fully_tracking, visionsafe, visionsafe_enhanced (the daemon's presets);
oracle (VisionSafe predicting with the simulator's TRUE residual: the upper bound of what
residual learning can give; evaluation only); no_controller (the camera held still; not part of
'all').
outputs in --out: results.json, results.md, results.csv, results.tex (the tables), and the
figures (image_paths, mac, h_sigma, gp_truth, tip_paths) in each --figure-format.
exit codes: 0 done; 2 a config, scenario or option problem."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True,
                   help="scenario name (lapctl's configs/scenarios, e.g. paper-sim) or file")
    p.add_argument("--strategies", default="all", metavar="LIST",
                   help="'all' (every preset and oracle) or a comma list of: "
                   f"{', '.join(PRESETS + EVAL_ONLY)} (default: all)")
    p.add_argument("--seeds", type=int, default=1, help="number of seeds (0..N-1) [default 1]")
    p.add_argument("--seed-start", type=int, default=0, help="first seed [default 0]")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--json", action="store_true", help="print results.json on stdout (only that)")
    p.add_argument("--config", type=Path,
                   help=CONFIG_HELP + "; instead of the scenario's own")
    p.add_argument("--duration", type=float, help="override the scenario duration [s]")
    p.add_argument(
        "--jobs", default="auto",
        help="worker processes: a number, or 'auto' (every CPU this process may use) [auto]")
    p.add_argument(
        "--cluster", metavar="ADDRESS",
        help="run on an existing Dask distributed cluster (scheduler address, e.g. "
             "tcp://10.0.0.5:8786; pip install 'lapctl[cluster]'); results as a local run")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--figure-format", default="png", metavar="LIST",
                   help="comma list of figure formats: png, pdf, svg (vector, for a paper); "
                   "figures are sized for a two-column paper (default: png)")
    p.add_argument(
        "--sweep", action="store_true",
        help="mismatch sweep: scale every systematic model error (see --scales), image noise on "
        "and off; writes sweep.json, sweep.md and the sweep figure",
    )
    p.add_argument("--scales", default="0,1,2,3", help="sweep: comma list of scales (default 0,1,2,3)")
    p.add_argument(
        "--noise", choices=("both", "on", "off"), default="both", help="sweep: image noise levels"
    )
    p.add_argument("--view", action="store_true",
                   help="stream each run live to Foxglove ([view] listen; runs in real time, "
                        "one at a time: pick one strategy and seed)")
    p.add_argument("--record", action="store_true",
                   help="write one MCAP per run to OUT/recordings/: the view's channels and "
                   "the tick's records, so that `lapctl replay FILE` re-runs it")


def speed_figures(wall_s: float, sim_s: float, jobs: int, cluster: str | None) -> dict[str, Any]:
    """Wall time, simulated time (every run, nominal twins included), seconds per simulated
    minute and the real-time factor of one evaluation."""
    return {"wall_s": round(wall_s, 2), "simulated_s": round(sim_s, 1),
            "s_per_simulated_min": round(60.0 * wall_s / sim_s, 3) if sim_s > 0 else None,
            "real_time_factor": round(sim_s / wall_s, 1) if wall_s > 0 else None,
            "jobs": jobs, "cluster": cluster or None}


def short_run_warnings(res: Any, cfg: Any, duration_s: float,
                       scenario_duration_s: float | None) -> list[str]:
    """Why the metrics of this evaluation may mean nothing (empty: no reason found).

    - the tracked instrument never left the comfort disk in any disturbed run: no controller
      had anything to do, and every metric is a still camera's (the 3 s run of issue 26);
    - a controller strategy was never active in any of its runs.
    Each names the run's length against the scenario's own when ``--duration`` cut it.
    """
    import numpy as np

    from lapctl.eval.runner import NO_CONTROLLER

    c = np.asarray(cfg.fov_center_px, dtype=float)
    rc = float(cfg.fov.comfort_radius_px)
    cut = (f"; the scenario runs {scenario_duration_s:g} s, this run {duration_s:g} s "
           "(drop --duration, or give a longer one)"
           if scenario_duration_s is not None and duration_s < scenario_duration_s - 1e-9
           else f"; the run lasted {duration_s:g} s")
    out: list[str] = []
    left = False
    for (_st, _seed, nominal), tr in res.traces.items():
        if nominal:
            continue
        s = tr.s_true_px
        ok = np.isfinite(s).all(axis=1)
        if ok.any() and np.any(np.hypot(*(s[ok] - c).T) > rc):
            left = True
            break
    idle = [s for s in res.strategies if s != NO_CONTROLLER
            and not any(tr.active.any() for (st, _sd, nom), tr in res.traces.items()
                        if st == s and not nom)]
    if not left:
        who = (f"{', '.join(idle)} never moved the camera, so "
               f"{'its' if len(idle) == 1 else 'their'} FoVSR, AVSS, MAE, RMSE and "
               "MAC are a still camera's and compare nothing" if idle else
               "the comparison says little about the barrier")
        out.append(f"the tracked instrument never left the comfort disk ({rc:g} px) in any run: "
                   f"{who}{cut}")
    elif idle:
        out.append(f"{', '.join(idle)} never became active in any run: its metrics are a still "
                   f"camera's{cut}")
    return out


def _formats(args: argparse.Namespace) -> tuple[str, ...]:
    from lapctl.eval.style import parse_formats

    try:
        return parse_formats(args.figure_format)
    except ValueError as e:
        raise ConfigError(str(e)) from None


def _run_sweep(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from lapctl.eval.parallel import parse_jobs
    from lapctl.eval.report import results_json
    from lapctl.eval.runner import parse_strategies
    from lapctl.eval.sweep import SweepJob, run_sweep, sweep_markdown, write_sweep_plot
    from lapctl.provenance import provenance, provenance_markdown
    from lapctl.sim.scenario import load_scenario, load_scenario_config, scenario_with

    try:
        scales = [float(x) for x in args.scales.split(",") if x.strip()]
    except ValueError as e:
        raise ConfigError(f"--scales must be a comma list of numbers: {e}") from None
    if not scales or any(not (s >= 0.0) for s in scales):
        raise ConfigError("--scales needs at least one scale, each >= 0")
    formats = _formats(args)
    noises = {"both": [True, False], "on": [True], "off": [False]}[args.noise]
    strategies = parse_strategies(args.strategies)
    scn = load_scenario(args.scenario)
    if args.duration is not None:
        scn = scenario_with(scn, duration_s=args.duration)
    cfg = load_scenario_config(scn, args.config)
    seeds = list(range(args.seed_start, args.seed_start + args.seeds))
    total = len(strategies) * len(seeds) * (1 + len(scales) * len(noises))
    bar = tqdm(total=total, desc=f"sweep {scn.name}", unit="run", file=sys.stderr)

    def done(job: SweepJob) -> None:
        bar.set_postfix_str(
            f"{job.strategy} seed {job.seed} " + ("nominal" if job.nominal else f"x{job.scale:g}")
        )
        bar.update(1)

    try:
        res = run_sweep(cfg, scn, strategies, seeds, scales, noises, parse_jobs(args.jobs), done)
    finally:
        bar.close()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    summary = res.summary()
    summary["provenance"] = prov = provenance(cfg)
    doc = results_json(summary)
    (out / "sweep.json").write_text(doc + "\n", encoding="utf-8")
    md = sweep_markdown(res) + "\nMade by " + provenance_markdown(prov) + "\n"
    (out / "sweep.md").write_text(md, encoding="utf-8")
    if not args.no_plots:
        write_sweep_plot(res, out, formats)
    sys.stdout.write((doc if args.json else md) + "\n")
    return 0


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from lapctl.eval.gp_report import gp_markdown, write_gp_plot
    from lapctl.eval.parallel import parse_jobs
    from lapctl.eval.report import (
        provenance_footer,
        results_json,
        results_markdown,
        write_plots,
        write_tables,
    )
    from lapctl.eval.runner import evaluate, parse_strategies
    from lapctl.provenance import provenance
    from lapctl.resources import layout_hint
    from lapctl.sim.scenario import load_scenario, load_scenario_config, scenario_with

    if args.seeds < 1:
        raise ConfigError("--seeds must be at least 1")
    jobs = parse_jobs(args.jobs)
    if args.duration is not None and not args.duration > 0:
        raise ConfigError("--duration must be positive")
    if args.sweep:
        return _run_sweep(args)
    formats = _formats(args)
    strategies = parse_strategies(args.strategies)
    scn = load_scenario(args.scenario)
    scenario_duration_s = scn.duration_s
    if args.duration is not None:
        scn = scenario_with(scn, duration_s=args.duration)
    cfg = load_scenario_config(scn, args.config)
    seeds = list(range(args.seed_start, args.seed_start + args.seeds))

    bar = tqdm(
        total=len(strategies) * len(seeds) * 2, desc=f"eval {scn.name}", unit="run", file=sys.stderr
    )

    def done(job: Job) -> None:
        bar.set_postfix_str(f"{job.strategy} seed {job.seed}{' nominal' if job.nominal else ''}")
        bar.update(1)

    view = None
    if args.view or args.record:
        from lapctl.view.evalview import EvalView

        view = EvalView(cfg, live=args.view,
                        record_dir=(args.out / "recordings") if args.record else None)
    try:
        with view if view is not None else contextlib.nullcontext():
            if view is not None and view.url:
                bar.write(f"live view: open in Foxglove {view.url} "
                          f"(layout: {layout_hint()})", file=sys.stderr)
            t_wall = time.monotonic()
            res = evaluate(cfg, scn, strategies, seeds, jobs=jobs, on_done=done,
                           observe=None if view is None else view.observe,
                           cluster=args.cluster)
            t_wall = time.monotonic() - t_wall
    finally:
        bar.close()
    summary = res.summary()
    summary["description"] = scn.description
    duration_s = float(res.traces[(strategies[0], seeds[0], False)].t_s.size) / cfg.loop.rate_hz
    summary["duration_s"] = duration_s
    sim_s = float(sum(tr.t_s.size for tr in res.traces.values())) / cfg.loop.rate_hz
    summary["speed"] = speed_figures(t_wall, sim_s, jobs, args.cluster)
    summary["warnings"] = warnings = short_run_warnings(res, cfg, duration_s,
                                                        scenario_duration_s)
    summary["provenance"] = provenance(cfg)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    text = results_json(summary)
    (out / "results.json").write_text(text + "\n", encoding="utf-8")
    gp_text = gp_markdown(summary)
    md = (results_markdown(summary, scn.description) + ("\n" + gp_text + "\n" if gp_text else "")
          + "\n" + provenance_footer(summary))
    (out / "results.md").write_text(md, encoding="utf-8")
    written = write_tables(summary, out)
    if not args.no_plots:
        write_plots(res, cfg, out, formats=formats)
        write_gp_plot(res, cfg, out, formats=formats)
    for w in warnings:
        print(f"lapctl eval: warning: {w}", file=sys.stderr)
    if args.json:
        sys.stdout.write(text + "\n")
    else:
        print(md)
        sp = summary["speed"]
        where = f"cluster {sp['cluster']}" if sp["cluster"] else f"{sp['jobs']} job(s)"
        print(f"speed: {sp['s_per_simulated_min']} s per simulated minute "
              f"({sp['real_time_factor']}x real time; {sp['simulated_s']:.0f} s simulated in "
              f"{sp['wall_s']:.1f} s, {where})")
        print(f"wrote {out}/results.json, results.md, "
              + ", ".join(p.name for p in written)
              + ("" if args.no_plots else f" and the figures ({', '.join(formats)})"))
        if view is not None and view.files:
            print(f"wrote {len(view.files)} MCAP recordings to {out}/recordings/ "
                  f"(open in Foxglove with the layout {layout_hint()}; lapctl replay FILE "
                  "re-runs one)")
    return 0
