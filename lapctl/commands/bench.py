"""``lapctl bench``: cycle, solver, loop and e2e figures (docs/performance.md)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

NAME = "bench"
HELP = "measure the controller cycle, the solvers, the loop and the e2e latency"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print only the JSON figures on stdout")
    p.add_argument("--quick", action="store_true", help="a short run (under a minute)")
    p.add_argument("--config", help="config file (default: the packaged configs/default.toml)")
    p.add_argument("--blas-threads", type=int, default=1,
                   help="BLAS threads (1, as the daemon; 0 leaves the library default)")


#: Packages ``lapctl bench`` needs beyond the base install: the reference QP solvers it compares.
BENCH_EXTRA = ("osqp", "clarabel")


def missing_bench_packages() -> list[str]:
    """The packages of :data:`BENCH_EXTRA` that cannot be imported here."""
    import importlib.util

    return [m for m in BENCH_EXTRA if importlib.util.find_spec(m) is None]


def run(args: argparse.Namespace) -> int:
    missing = missing_bench_packages()
    if missing:
        print(f"lapctl bench compares the QP solvers against {', '.join(BENCH_EXTRA)}, and "
              f"{', '.join(missing)} {'is' if len(missing) == 1 else 'are'} not installed: "
              "install the bench extra, pip install 'lapctl[bench]' "
              "(from a checkout: pip install '.[bench]')", file=sys.stderr)
        return 2
    from tqdm import tqdm

    from lapctl.bench.run import BenchOptions, run_bench
    from lapctl.config.load import load_config
    from lapctl.daemon.app import limit_blas_threads
    from lapctl.resources import packaged_file, resolve_ref

    if args.blas_threads == 1:
        limit_blas_threads()
    elif args.blas_threads > 1:
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=args.blas_threads, user_api="blas")
    path = resolve_ref(args.config, None) if args.config else packaged_file("default.toml")
    cfg = load_config(path)
    opts = BenchOptions.quick_run() if args.quick else BenchOptions()
    with tqdm(total=opts.steps(), file=sys.stderr, unit="step", desc="lapctl bench",
              disable=False, mininterval=0.5) as bar:
        res = run_bench(cfg, opts, progress=bar.update, config_path=Path(path))
    res["config"] = str(path)
    res["blas_threads"] = args.blas_threads
    if args.json:
        json.dump(res, sys.stdout)
        sys.stdout.write("\n")
        return 0
    print(_text(res))
    return 0


def _text(res: dict[str, Any]) -> str:
    lines = ["cycle [us] (active cycles: estimate + GP + build + solve), p50 / p99 / max"]
    for p, d in res["cycle_us"].items():
        for s, v in d.items():
            share = res["closed_loop"][p][s]["active_share"]
            lines.append(f"  {p:20s} {s:9s} {v['p50']:9.1f} {v['p99']:9.1f} {v['max']:9.1f}"
                         f"   active {share:.0%}")
    for p, d in (res.get("rcm_overhead") or {}).items():
        lines.append(f"software RCM, {p} (DAQP, same run): tick p50 {d['rcm']['tick']['p50']:.1f} "
                     f"vs {d['none']['tick']['p50']:.1f} us without (x{d['tick_p50_ratio']}), "
                     f"p99 {d['rcm']['tick']['p99']:.1f} vs {d['none']['tick']['p99']:.1f} us")
    lp = res["loop"]
    lines.append(f"loop {lp['rate_hz']:g} Hz period error p50 {lp['period_error_us']['p50']} us, "
                 f"p99 {lp['period_error_us']['p99']} us; max sustained {lp['max_sustained_hz']:g} Hz")
    e = res["e2e_latency_us"]
    w = e["at_loop_rate"]
    lines.append(f"e2e (no tick wait) p50 {e['p50']} us, p99 {e['p99']} us; at loop rate: total "
                 f"p50 {w['total_us']['p50']} us, tick wait p50 {w['tick_wait_us']['p50']} us")
    d = e.get("daemon") or {}
    if d.get("ok"):
        lines.append(f"daemon e2e total p50 {d['total_us']['p50']} us, tick wait p50 "
                     f"{d['tick_wait_us']['p50']} us, after tick start p50 "
                     f"{d['after_tick_start_us']['p50']} us")
    else:
        lines.append(f"daemon e2e not measured: {d.get('error')}")
    lines.append(f"rss {res['rss_mb']} MB")
    return "\n".join(lines)
