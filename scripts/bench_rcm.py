"""The software RCM's cycle cost in one run: the same closed loops with and without the trocar.

Usage: python scripts/bench_rcm.py [--cycles 2000] [--config lapctl:default.toml] [--json FILE]

Runs :func:`lapctl.bench.cycle.rcm_overhead` (also part of ``lapctl bench``): per preset (DAQP),
the circle scene's closed loop with the config's software RCM and without it, interleaved in
chunks of 100 cycles so both see the same machine load. Prints p50 / p99 of the tick (controller
step + safety filter + note_applied) and the stages the RCM touches [us].
"""

from __future__ import annotations

import argparse
import json
import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # as the daemon (lapctl/cli.py)

from lapctl.bench.cycle import rcm_overhead  # noqa: E402
from lapctl.config import load_config  # noqa: E402
from lapctl.resources import resolve_ref  # noqa: E402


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
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(res, fh, indent=1)


if __name__ == "__main__":
    main()
