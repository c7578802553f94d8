"""``lapctl run``: the daemon (one Zenoh session, the 100 Hz loop, supervisor, adapter)."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from typing import Any

from lapctl.commands import CONFIG_HELP, add_log_level

NAME = "run"
HELP = "run the controller daemon (default: the in-process simulator, configs/sim.toml)"
EPILOG = """exit codes: 0 stopped (--duration elapsed, SIGTERM or Ctrl-C); 2 the config fails a check
(each problem with its TOML path: what `lapctl config check` prints), or a start-up error;
130 interrupted before the loop started. A real arm (any adapter but "sim") needs a
filled-in [robot.calibration] and waits for `lapctl ctl enable`."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help=CONFIG_HELP + "; default: lapctl:sim.toml, the in-process "
                   "simulator, which also enables autonomy")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds and print a summary")
    p.add_argument("--enable", action="store_true",
                   help="enable autonomy as soon as joint state and keypoints arrive")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.add_argument("--summary-json", metavar="FILE", help="also write the summary as JSON")
    p.add_argument("--strategy", metavar="PRESET",
                   help="start with this preset instead of controller.strategy: classical, "
                   "fully_tracking, visionsafe or visionsafe_enhanced")
    add_log_level(p)


class _LiveLine:
    """The one-line status on stderr: rewritten in place on a terminal, a line every 2 s else."""

    def __init__(self) -> None:
        self.tty = sys.stderr.isatty()
        self.every_ns = int((0.2 if self.tty else 2.0) * 1e9)
        self.last_ns = 0

    def __call__(self, status: dict[str, Any]) -> None:
        now = time.monotonic_ns()
        if now - self.last_ns < self.every_ns and not status.get("stopping"):
            return
        self.last_ns = now
        from lapctl.spine.report import status_line

        line = status_line(status)
        if self.tty:
            sys.stderr.write("\r\x1b[2K" + line)
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()

    def end(self) -> None:
        if self.tty:
            sys.stderr.write("\n")
            sys.stderr.flush()


def lock_memory(log: logging.Logger) -> None:
    """``mlockall(MCL_CURRENT | MCL_FUTURE)`` when the memory-lock limit allows it (the systemd
    unit sets LimitMEMLOCK=infinity), so page faults cannot stall the loop; else a note."""
    import ctypes
    import ctypes.util
    import resource

    soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    if soft != resource.RLIM_INFINITY:
        log.info("memory not locked (RLIMIT_MEMLOCK is %d bytes; the systemd unit lifts it)", soft)
        return
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(1 | 2) != 0:  # MCL_CURRENT | MCL_FUTURE
            log.warning("mlockall failed: %s", ctypes.get_errno())
        else:
            log.info("memory locked (mlockall)")
    except OSError as e:
        log.warning("mlockall unavailable: %s", e)


def run(args: argparse.Namespace) -> int:
    from hw_adapters.registry import load_adapter
    from lapctl.controller import Controller
    from lapctl.daemon.app import (
        limit_blas_threads,
        load,
        load_gp_offline,
        setup_logging,
        stop_on_signals,
    )
    from lapctl.daemon.node import Daemon
    from lapctl.daemon.sdnotify import Notifier
    from lapctl.net.session import open_session
    from lapctl.spine.report import summary_text

    setup_logging(args.log_level)
    limit_blas_threads()
    log = logging.getLogger("lapctl.run")
    cfg, path, is_default = load(args.config)
    # Everything `config check` checks, before anything is opened or created on disk.
    from lapctl.preflight import preflight

    pf = preflight(cfg, strategy=args.strategy)
    pf.raise_if_failed(str(path))
    for w in pf.warnings:
        if w.startswith(("robot.calibration", "robot.trocar", "camera.")):
            log.warning("%s", w)  # the link warnings are logged by open_session itself
    assert cfg.adapter is not None
    controller = Controller(cfg, strategy=args.strategy, gp_offline=load_gp_offline(cfg))
    lock_memory(log)
    session = open_session(cfg.zenoh, robot_name=cfg.robot.name, role="controller")
    live = None if args.quiet else _LiveLine()
    try:
        adapter = load_adapter(cfg.adapter.name, cfg, session)
        daemon = Daemon(cfg, session=session, adapter=adapter, controller=controller,
                        notifier=Notifier.from_env(),
                        # The simulator needs no surgeon: its configs enable autonomy at once.
                        # A real arm waits for an explicit `lapctl ctl enable`.
                        enable_on_start=args.enable or is_default or cfg.adapter.name == "sim",
                        on_status=live)
        with stop_on_signals(daemon.request_stop):
            summary = daemon.run(args.duration)
    finally:
        if live is not None:
            live.end()
        session.close()
    log.info("stopped after %d cycles", summary["cycles"])
    if args.duration is not None or daemon.stopping:
        print(summary_text(summary), flush=True)
    if args.summary_json:
        with open(args.summary_json, "w", encoding="utf-8") as fh:
            json.dump(summary, fh, indent=1, default=str)
    return 0
