"""``lapctl bench``: cycle, solver, loop and e2e figures (docs/performance.md)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from lapctl.commands import CONFIG_HELP

NAME = "bench"
HELP = "measure the controller cycle, the solvers, the loop, the e2e latency and the start-up"
EPILOG = """\
the JSON carries "provenance" (lapctl version, commit, config digest, command line) and
"startup" (lapctl --help, ctl and status against python -c pass).
exit codes: 0 done; 2 the bench extra is missing, or a config problem."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print only the JSON figures on stdout")
    p.add_argument("--quick", action="store_true", help="a short run (under a minute)")
    p.add_argument("--startup", action="store_true",
                   help="only the start-up figures of lapctl --help, ctl and status (seconds)")
    p.add_argument("--runs", type=int, default=30,
                   help="--startup: fresh processes per command (default 30)")
    p.add_argument("--config", help=CONFIG_HELP + " (default: lapctl:default.toml)")
    p.add_argument("--blas-threads", type=int, default=1,
                   help="BLAS threads (1, as the daemon; 0 leaves the library default)")


#: Packages ``lapctl bench`` needs beyond the base install: the reference QP solvers it compares.
BENCH_EXTRA = ("osqp", "clarabel")


def missing_bench_packages() -> list[str]:
    """The packages of :data:`BENCH_EXTRA` that cannot be imported here."""
    import importlib.util

    return [m for m in BENCH_EXTRA if importlib.util.find_spec(m) is None]


def run(args: argparse.Namespace) -> int:
    if getattr(args, "startup", False):
        return _startup_only(args)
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

    if args.blas_threads == 1:
        limit_blas_threads()
    elif args.blas_threads > 1:
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=args.blas_threads, user_api="blas")
    path = bench_config_path(args.config)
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


def bench_config_path(ref: str | None) -> Path:
    """The config ``--config`` names (a file or ``lapctl:NAME``; None: the packaged default)."""
    from lapctl.resources import packaged_file, resolve_ref

    return resolve_ref(ref, None) if ref else packaged_file("default.toml")


def _startup_only(args: argparse.Namespace) -> int:
    from lapctl.bench.startup import measure_startup, startup_text
    from lapctl.provenance import provenance

    if args.runs < 1:
        print("lapctl bench: --runs must be at least 1", file=sys.stderr)
        return 2
    res = {"startup": measure_startup(args.runs), "provenance": provenance()}
    if args.json:
        json.dump(res, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(startup_text(res["startup"]))
    return 0


def _text(res: dict[str, Any]) -> str:
    from lapctl.bench.startup import startup_text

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
    if res.get("startup"):
        lines.append(startup_text(res["startup"]))
    return "\n".join(lines)
