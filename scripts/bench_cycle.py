"""Time one full controller cycle (estimate, GP update and prediction, build, solve) per preset
and solver at the default config (Np=10, Nc=5, six joints) in a closed loop; print median and p99.

Usage: python scripts/bench_cycle.py [--cycles 1000] [--profile] [--solvers daqp,piqp,osqp,clarabel]
``--profile`` adds a pyinstrument profile of 2000 visionsafe_enhanced DAQP cycles (top items).
One BLAS thread, as the daemon (lapctl.daemon.app.limit_blas_threads). The full set of figures
(loop, e2e, memory) comes from ``lapctl bench``; this script is the cycle part alone.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

from lapctl.bench import cycle as cyc
from lapctl.config.load import load_config
from lapctl.daemon.app import limit_blas_threads

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--cycles", type=int, default=1000)
    parser.add_argument("--solvers", default=",".join(cyc.SOLVERS))
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--config", default=str(ROOT / "configs" / "default.toml"))
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    limit_blas_threads()
    cfg = load_config(args.config)
    solvers = tuple(s for s in args.solvers.split(",") if s)
    res, _ = cyc.run_cycles(cfg, args.cycles, solvers=solvers)
    print(f"{'preset':20s} {'solver':9s} {'p50 us':>9s} {'p99 us':>9s} {'max us':>9s}  active")
    for p, d in res.items():
        for s, r in d.items():
            c = r["stages_us"]["cycle"]
            print(f"{p:20s} {s:9s} {c['p50']:9.1f} {c['p99']:9.1f} {c['max']:9.1f}  "
                  f"{r['active_share']:.0%}")
    if args.profile:
        try:
            from pyinstrument import Profiler
        except ImportError:
            print("--profile needs pyinstrument: pip install '.[bench]'", file=sys.stderr)
            return 2

        run = cyc.make_run(cfg, "visionsafe_enhanced", "daqp", cyc.gp_offline_set(cfg), None,
                           seed=0, record=False)
        run.run(100)
        prof = Profiler(interval=0.0001)
        prof.start()
        run.run(2000)
        prof.stop()
        print(prof.output_text(unicode=False, color=False, show_all=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
