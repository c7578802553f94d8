"""The loop's cycle time and period error with the live view on and off, in one run.

    python scripts/bench_view.py [--duration 60] [--window 0.5] [--json]

Runs the embedded default (configs/sim.toml: the sim adapter in-process, a real Zenoh session)
with the view server and a subscribed WebSocket client; the view is switched on and off in
alternating windows (lapctl/bench/view_overhead.py). Needs the test extras (websockets).
"""

from __future__ import annotations

import argparse
import json
import logging

from lapctl.bench.view_overhead import measure_view_overhead
from lapctl.daemon.app import limit_blas_threads, load


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--window", type=float, default=0.5)
    ap.add_argument("--rate", type=float, default=None, help="[view] rate_hz (default: config)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    limit_blas_threads()
    cfg, _, _ = load(None)
    if args.rate is not None:
        cfg = cfg.model_copy(update={"view": cfg.view.model_copy(update={"rate_hz": args.rate})})
    res = measure_view_overhead(cfg, args.duration, args.window)
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    print(f"view at {res['rate_hz']:.0f} Hz, {args.duration:.0f} s in {args.window} s windows; "
          f"client received {res.get('client_messages')}")
    print(f"{'':22}{'p50':>10}{'p90':>10}{'p99':>10}{'n':>8}")
    for field in ("cycle_us", "period_error_us"):
        for mode in ("off", "on"):
            st = res[mode][field]
            print(f"{field + ' ' + mode:22}{st['p50']:>10}{st['p90']:>10}{st['p99']:>10}"
                  f"{st['n']:>8}")
        c = res["compare"][field]
        print(f"  median ratio on/off {c['ratio']:.3f} (label-shuffled p99 {c['p99_null']:.3f}, "
              f"{c['windows']} windows)")
    print(f"publisher: {res['view']['snapshots']} snapshots, p50 "
          f"{res['view']['publish_us_p50']} us each (on its own thread)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
