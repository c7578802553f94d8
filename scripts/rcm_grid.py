"""The trocar figures of every scenario x preset x arm: true RCM error, FoVSR, MAC (issue 15).

Usage::

    nice -n 10 python scripts/rcm_grid.py --arms ur5e=lapctl:default.toml,ecm=configs/robots/dvrk-ecm.toml \
        --scenarios all --strategies classical,fully_tracking,visionsafe,visionsafe_enhanced \
        --seeds 1 --jobs 1 --json out/rcm_grid.json

Runs the disturbed closed loop of :func:`lapctl.eval.runner.run_closed_loop` only (the nominal
twin that ``lapctl eval`` also runs feeds MAE/RMSE, which these figures do not need: half the
time) and prints one markdown row per (arm, scenario, preset): FoVSR [%], MAC, true RCM error
max / rms [mm] (the simulated port's displacement), the controller's model RCM error max [mm],
supervisor holds. ``--set KEY=VALUE`` (repeatable) overrides a ``robot.trocar`` field of every
arm's config, e.g. ``--set error_weight=1.0``; ``--adapt K,TAU,MAX_OFFSET,MAX_RATE,MAX_MODEL_ERROR`` turns on the
wall-force trocar adaptation (``robot.trocar.adapt``); ``--point calibrated`` gives the
controller the trocar a user calibrates through the nominal kinematics and ``--force-std N``
the F/T sensor's noise (scenario ``[trocar]``).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time
from typing import Any

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

from lapctl.config.models import LapctlConfig, TrocarAdaptConfig  # noqa: E402
from lapctl.eval.runner import run_closed_loop, run_metrics  # noqa: E402
from lapctl.exceptions import ConfigError  # noqa: E402
from lapctl.resources import resolve_ref  # noqa: E402
from lapctl.sim.scenario import (  # noqa: E402
    Scenario,
    available_scenarios,
    load_scenario,
    load_scenario_config,
)

KEYS = ("fovsr", "mac", "rcm_error_max_mm", "rcm_error_rms_mm", "rcm_model_error_max_mm")


def _config(scn: Scenario, path: str, sets: dict[str, Any]) -> LapctlConfig:
    cfg = load_scenario_config(scn, resolve_ref(path, None))
    if sets and cfg.robot.trocar is not None:
        upd = dict(sets)
        if "adapt" in upd:
            upd["adapt"] = TrocarAdaptConfig(**upd["adapt"])
        tr = cfg.robot.trocar.model_copy(update=upd)
        cfg = cfg.model_copy(update={"robot": cfg.robot.model_copy(update={"trocar": tr})})
    return cfg


def _job(args: tuple[str, str, str, str, int, dict[str, Any], dict[str, Any]]) -> dict[str, Any]:
    arm, path, scn_name, strategy, seed, sets, scn_sets = args
    scn = load_scenario(scn_name)
    if scn_sets:
        scn = scn.model_copy(update={"trocar": scn.trocar.model_copy(update=scn_sets)})
    cfg = _config(scn, path, sets)
    t0 = time.perf_counter()
    try:
        tr = run_closed_loop(cfg, scn, strategy, seed)
    except ConfigError as e:  # a scenario that does not fit the arm (csv-replay on the ECM)
        return {"arm": arm, "scenario": scn_name, "strategy": strategy, "seed": seed,
                "refused": str(e).splitlines()[0]}
    met = run_metrics(cfg, tr, None)
    row = {k: float(met.get(k, np.nan)) for k in KEYS}
    row.update(arm=arm, scenario=scn_name, strategy=strategy, seed=seed,
               holds=int(tr.counters.get("supervisor_holds", 0)),
               faults=int(tr.counters.get("supervisor_faults", 0)),
               cal_residual_mm=tr.counters.get("trocar_calibration_residual_um", -1) / 1e3,
               adapt_offset_mm=tr.counters.get("trocar_adapt_offset_um", -1) / 1e3,
               wall_s=time.perf_counter() - t0)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arms", default="ur5e=lapctl:default.toml,ecm=configs/robots/dvrk-ecm.toml",
                    help="comma list of label=config")
    ap.add_argument("--scenarios", default="all")
    ap.add_argument("--strategies",
                    default="classical,fully_tracking,visionsafe,visionsafe_enhanced")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--seed-start", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--set", action="append", default=[], help="robot.trocar KEY=VALUE")
    ap.add_argument("--adapt", help="K,TAU,MAX_OFFSET,MAX_RATE,MAX_MODEL_ERROR: "
                    "robot.trocar.adapt")
    ap.add_argument("--point", choices=("config", "calibrated"), default="config")
    ap.add_argument("--force-std", type=float, default=0.0, help="F/T sensor noise [N]")
    ap.add_argument("--wrench-timeout", type=float, default=0.05,
                    help="robot.trocar.adapt.wrench_timeout_s with --adapt [s]")
    ap.add_argument("--json", help="write every row to this file")
    args = ap.parse_args()
    arms = [a.split("=", 1) for a in args.arms.split(",")]
    scns = available_scenarios() if args.scenarios == "all" else args.scenarios.split(",")
    sets: dict[str, Any] = {k: float(v) for k, v in (s.split("=", 1) for s in args.set)}
    if args.adapt:
        k, tau, off, rate, em = (float(v) for v in args.adapt.split(","))
        sets["adapt"] = {"wall_stiffness_n_per_m": k, "time_constant_s": tau,
                         "max_offset_m": off, "max_rate_m_s": rate, "max_model_error_m": em,
                         "wrench_timeout_s": args.wrench_timeout}
    scn_sets: dict[str, Any] = {"controller_point": args.point,
                                "force_sensor_std_n": args.force_std}
    todo = [(a, p, s, st, seed, sets, scn_sets) for a, p in arms for s in scns
            for st in args.strategies.split(",")
            for seed in range(args.seed_start, args.seed_start + args.seeds)]
    rows: list[dict[str, Any]] = []
    print("| arm | scenario | preset | seed | FoVSR [%] | MAC | true RCM max [mm] | "
          "true RCM rms [mm] | model RCM max [mm] | holds | cal. residual [mm] | "
          "adapted offset [mm] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    with mp.get_context("spawn").Pool(max(1, args.jobs)) as pool:
        for r in pool.imap(_job, todo):
            rows.append(r)
            if "refused" in r:
                print(f"| {r['arm']} | {r['scenario']} | {r['strategy']} | {r['seed']} | "
                      f"refused: {r['refused']} |", flush=True)
                continue
            print(f"| {r['arm']} | {r['scenario']} | {r['strategy']} | {r['seed']} | "
                  f"{100 * r['fovsr']:.2f} | {r['mac']:.4f} | {r['rcm_error_max_mm']:.2f} | "
                  f"{r['rcm_error_rms_mm']:.2f} | {r['rcm_model_error_max_mm']:.2f} | "
                  f"{r['holds']} | {r['cal_residual_mm']:.2f} | {r['adapt_offset_mm']:.2f} |",
                  flush=True)
            if args.json:
                with open(args.json, "w", encoding="utf-8") as fh:
                    json.dump(rows, fh, indent=1)
    sys.stdout.flush()


if __name__ == "__main__":
    main()
