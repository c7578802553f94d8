#!/usr/bin/env python
"""Measure the daemon loop: cycle compute time (p50/p99/max) and period error at 100 Hz.

Runs the real daemon (real Zenoh router on a free loopback port, real controller with the
chosen preset, supervisor, safety filter) against the simulator for ``--duration`` seconds:
either in-process (the ``sim`` adapter, what ``lapctl run`` does: the plant thread shares the
GIL with the loop) or, with ``--separate-sim``, as its own ``lapctl sim`` process driven over
``out/joint_velocity`` (the ``zenoh`` adapter, as with a real robot).

Cycle compute = tick start to the end of the cycle's work (inputs, controller, supervisor,
filter, adapter write, publishing). Period error = measured period between consecutive tick
starts minus the nominal period. Pauses of the VM show as ticks late by a whole period or more
("overruns"); they are reported apart.

    python scripts/measure_loop.py --duration 30 [--separate-sim] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--strategy", default="visionsafe_enhanced")
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--spin-us", type=float, default=0.0,
                    help="busy-wait the last N us before each deadline (default 0: sleep only)")
    ap.add_argument("--separate-sim", action="store_true")
    ap.add_argument("--switch-interval-us", type=float, default=None,
                    help="sys.setswitchinterval for this run (default: the daemon's)")
    ap.add_argument("--json", help="write the figures as JSON")
    args = ap.parse_args()

    from hw_adapters.registry import load_adapter
    from lapctl.config import load_config
    from lapctl.controller import Controller
    from lapctl.daemon import Daemon
    from lapctl.daemon.app import limit_blas_threads
    from lapctl.net import open_session
    from lapctl.spine.clock import FixedRateClock
    from lapctl.spine.timings import Ring, StageTimes

    limit_blas_threads()
    if args.switch_interval_us is not None:
        sys.setswitchinterval(args.switch_interval_us * 1e-6)
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    cfg = load_config(REPO / "configs" / "sim.toml")
    z = cfg.zenoh.model_copy(update={"listen": [ep]})
    loop = cfg.loop.model_copy(update={"rate_hz": args.rate})
    adapter_name = "zenoh" if args.separate_sim else "sim"
    assert cfg.adapter is not None
    ad = cfg.adapter.model_copy(update={"name": adapter_name, "options": {}})
    cfg = cfg.model_copy(update={"zenoh": z, "loop": loop, "adapter": ad})

    sim_proc = None
    session = open_session(cfg.zenoh)
    try:
        if args.separate_sim:
            tmp = Path(tempfile.mkdtemp())
            cfg_file = tmp / "m.toml"
            cfg_file.write_text(
                f'extends = "{REPO / "configs" / "sim.toml"}"\n[zenoh]\nlisten = ["{ep}"]\n'
                f"[loop]\nrate_hz = {args.rate}\n")
            env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
            sim_proc = subprocess.Popen(
                [sys.executable, "-m", "lapctl", "sim", "--config", str(cfg_file),
                 "--log-level", "WARNING"], env=env)
        adapter = load_adapter(adapter_name, cfg, session)
        ctrl = Controller(cfg, strategy=args.strategy)
        clock = FixedRateClock(1.0 / args.rate, spin_s=args.spin_us * 1e-6)
        d = Daemon(cfg, session=session, adapter=adapter, controller=ctrl,
                   enable_on_start=True, clock=clock)
        # Keep every cycle of the run (the daemon's own rings hold the last 10 s).
        n_keep = int(args.duration * args.rate * 1.2) + 100
        d.times = StageTimes(window=n_keep)
        d.period_error_us = Ring(window=n_keep)
        summary = d.run(args.duration)
        per = d.period_error_us.values()
        cyc = d.times.values_us("cycle")
    finally:
        session.close()
        if sim_proc is not None:
            sim_proc.terminate()
            sim_proc.wait(10)

    late = per[np.abs(per) >= 1e6 / args.rate]
    steady = per[np.abs(per) < 1e6 / args.rate]
    out = {
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                    "python": platform.python_version(), "load_avg": os.getloadavg()},
        "mode": "separate sim process" if args.separate_sim else "in-process sim",
        "strategy": args.strategy, "rate_hz": args.rate, "duration_s": args.duration,
        "spin_us": args.spin_us,
        "cycles": summary["cycles"], "overruns": summary["overruns"],
        "skipped": summary["skipped"], "faults": summary["faults"],
        "fovsr": summary["fovsr"],
        "cycle_us": {"p50": float(np.percentile(cyc, 50)), "p99": float(np.percentile(cyc, 99)),
                     "max": float(cyc.max())},
        "period_error_us": {
            "median": float(np.median(per)), "median_abs": float(np.median(np.abs(per))),
            "p99_abs": float(np.percentile(np.abs(per), 99)),
            "median_abs_without_pauses": float(np.median(np.abs(steady))) if steady.size else 0,
            "pauses_over_one_period": int(late.size),
        },
        "stages_us": summary["stages_us"],
    }
    print(json.dumps(out, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    print(f"\ncycle compute p50 {out['cycle_us']['p50']:.0f} us, p99 "
          f"{out['cycle_us']['p99']:.0f} us, max {out['cycle_us']['max']:.0f} us; period error "
          f"median |e| {out['period_error_us']['median_abs']:.0f} us "
          f"(signed median {out['period_error_us']['median']:.1f} us); "
          f"{out['period_error_us']['pauses_over_one_period']} pauses over one period",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    t0 = time.time()
    sys.exit(main())
