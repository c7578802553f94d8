"""The software RCM's cycle cost in one run: the same closed loops with and without the trocar.

Usage: python scripts/bench_rcm.py [--cycles 2000] [--config lapctl:default.toml] [--json FILE]

Runs :func:`lapctl.bench.cycle.rcm_overhead` (also part of ``lapctl bench``): per preset (DAQP),
the circle scene's closed loop with the config's software RCM and without it, interleaved in
chunks of 100 cycles so both see the same machine load. Prints p50 / p99 of the tick (controller
step + safety filter + note_applied) and the stages the RCM touches [us].

The two closed loops are not the same workload (with the trocar the camera moves otherwise and
the QP is active in fewer cycles), so the script also times the QP alone on the SAME inputs
("paired"): every active cycle's ``VpcInputs`` of the RCM loop, built (the lean builder the
controller runs; the reference ``build_qp`` beside it) and solved (DAQP, each its own warm
workspace) with the RCM rows and cost and without them, alternately,
plus the per-cycle RCM kinematics outside the QP (the RCM state from the camera Jacobian, the
safety filter's check: the linearization's bound, nearly every cycle, or its forward kinematics).
"""

from __future__ import annotations

import argparse
import json
import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # as the daemon (lapctl/cli.py)

import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from lapctl.bench.cycle import gp_offline_set, make_run, rcm_overhead  # noqa: E402
from lapctl.bench.reference import build_qp  # noqa: E402
from lapctl.config import load_config  # noqa: E402
from lapctl.config.models import LapctlConfig  # noqa: E402
from lapctl.kinematics.rcm import RcmModel  # noqa: E402
from lapctl.resources import resolve_ref  # noqa: E402
from lapctl.vpc import make_workspace  # noqa: E402
from lapctl.vpc.lean import QpBuilder  # noqa: E402


def _pct(v: list[float]) -> dict[str, float]:
    a = np.sort(np.asarray(v)) * 1e6
    return {"p50": float(a[len(a) // 2]), "p99": float(a[int(0.99 * (len(a) - 1))])}


def paired(cfg: LapctlConfig, preset: str, cycles: int, repeats: int = 3) -> dict[str, Any]:
    """Build + solve of the same inputs with and without the RCM terms [us], and the RCM
    kinematics per cycle [us] (see the module doc)."""
    captured: list[Any] = []
    run = make_run(cfg, preset, "daqp", gp_offline_set(cfg), None, 0, record=False)
    ctl = run.ctl
    build = ctl.planner.builder.build

    def capture(x: Any) -> Any:
        captured.append(x)
        return build(x)

    ctl.planner.builder.build = capture  # type: ignore[method-assign]
    run.run(cycles)
    ctl.planner.builder.build = build  # type: ignore[method-assign]
    p = ctl.params
    pn = replace(p, rcm=None)
    builders = {"rcm": QpBuilder(p), "none": QpBuilder(pn)}
    pairs = [(x, replace(x, rcm=None)) for x in captured]
    ws = {"rcm": make_workspace("daqp"), "none": make_workspace("daqp")}
    t: dict[str, list[float]] = {f"{k}_{v}": [] for k in ("build", "solve", "ref_build")
                                 for v in ws}
    for _ in range(repeats):
        for x, xn in pairs:
            for v, xx, pp in (("rcm", x, p), ("none", xn, pn)):
                t0 = time.perf_counter()
                qp = builders[v].build(xx)
                t1 = time.perf_counter()
                ws[v].solve(qp)
                t2 = time.perf_counter()
                build_qp(pp, xx)
                t3 = time.perf_counter()
                t[f"build_{v}"].append(t1 - t0)
                t[f"solve_{v}"].append(t2 - t1)
                t[f"ref_build_{v}"].append(t3 - t2)
    model, rcm = ctl.model, RcmModel.from_config(cfg, ctl.model.arm)
    q = np.asarray(cfg.robot.q_home_rad, dtype=float)
    for k in ("jac_rcm", "jac_none", "rcm_state", "filter_fk", "filter_bound"):
        t[k] = []
    dq = np.full(q.size, 1e-3)  # a command of 0.12 rad/s summed over the joints, held 50 ms
    for _ in range(3000):
        t0 = time.perf_counter()
        T, J_b, _ = model.camera_jacobians(q)
        t1 = time.perf_counter()
        model.camera_jacobian(q)
        t2 = time.perf_counter()
        st = rcm.state_from_pose(T, J_b)
        t3 = time.perf_counter()
        rcm.error(q)
        t4 = time.perf_counter()
        # What the filter runs instead of its forward kinematics when the bound suffices.
        e_lin = st.lateral_m + st.J_lateral @ dq
        float(np.sqrt(e_lin @ e_lin)) + rcm.remainder_bound_m(q, dq, 0.1)
        t5 = time.perf_counter()
        t["filter_bound"].append(t5 - t4)
        t["jac_rcm"].append(t1 - t0)
        t["jac_none"].append(t2 - t1)
        t["rcm_state"].append(t3 - t2)
        t["filter_fk"].append(t4 - t3)
    out: dict[str, Any] = {k: _pct(v) for k, v in t.items()}
    out["qps"] = len(pairs)
    a = [out[f"{s}_rcm"]["p50"] for s in ("build", "solve")]
    b = [out[f"{s}_none"]["p50"] for s in ("build", "solve")]
    out["qp_p50_extra_us"] = sum(a) - sum(b)
    # The filter's check by the bound (nearly every cycle, filter counter rcm_bounded).
    out["kinematics_p50_extra_us"] = (out["jac_rcm"]["p50"] - out["jac_none"]["p50"]
                                      + out["rcm_state"]["p50"] + out["filter_bound"]["p50"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=2000)
    ap.add_argument("--config", default="lapctl:default.toml")
    ap.add_argument("--json", help="also write the figures to this file")
    args = ap.parse_args()
    cfg = load_config(resolve_ref(args.config, None))
    res = rcm_overhead(cfg, args.cycles)
    if not res:
        raise SystemExit(f"{args.config}: robot.rcm is not \"software\": nothing to compare")
    for p, d in res.items():
        r, n = d["rcm"], d["none"]
        print(f"{p}: tick p50 {r['tick']['p50']:.1f} vs {n['tick']['p50']:.1f} us without "
              f"(x{d['tick_p50_ratio']}), p99 {r['tick']['p99']:.1f} vs {n['tick']['p99']:.1f}; "
              f"build p50 {r['build']['p50']:.1f} vs {n['build']['p50']:.1f}, solve p50 "
              f"{r['solve']['p50']:.1f} vs {n['solve']['p50']:.1f}")
    for p in res:
        d = paired(cfg, p, min(args.cycles, 1000))
        res[p]["paired"] = d
        print(f"{p} paired ({d['qps']} QPs x3): build p50 {d['build_rcm']['p50']:.1f} vs "
              f"{d['build_none']['p50']:.1f} us (reference build_qp "
              f"{d['ref_build_rcm']['p50']:.1f} vs {d['ref_build_none']['p50']:.1f}), solve p50 {d['solve_rcm']['p50']:.1f} vs "
              f"{d['solve_none']['p50']:.1f}; QP extra {d['qp_p50_extra_us']:.1f} us; RCM "
              f"kinematics extra {d['kinematics_p50_extra_us']:.1f} us (state "
              f"{d['rcm_state']['p50']:.1f}, filter by the bound {d['filter_bound']['p50']:.1f}; "
              f"its forward kinematics, when the bound does not suffice, "
              f"{d['filter_fk']['p50']:.1f})")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(res, fh, indent=1)


if __name__ == "__main__":
    main()
