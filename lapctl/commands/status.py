"""``lapctl status [--once] [--json]``: watch the daemon's ``out/status``."""

from __future__ import annotations

import argparse
import json
import sys
import time

from lapctl.commands import CONFIG_HELP

NAME = "status"
HELP = "show the daemon's status (live, or --once; --json for the raw message)"

#: Connected to a router, but no status from the daemon within ``--timeout``.
EXIT_NO_STATUS = 3
#: No router reachable at the endpoint, or a config problem (a :class:`LapctlError`).
EXIT_UNREACHABLE = 2
EPILOG = f"""\
exit codes: 0 a status arrived (--once) or stopped by Ctrl-C / SIGTERM; {EXIT_UNREACHABLE} no
router reachable at the endpoint (no daemon running there), or a config problem;
{EXIT_NO_STATUS} connected, but no status on out/status for --timeout seconds (another robot
name, or a daemon that stopped publishing)."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help=CONFIG_HELP + "; the daemon's config, for its robot name and "
                   "router endpoint (default: lapctl:sim.toml)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="router endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--once", action="store_true", help="print one status and exit")
    p.add_argument("--json", action="store_true", help="print the status message as JSON")
    p.add_argument("--timeout", type=float, default=3.0,
                   help=f"exit {EXIT_NO_STATUS} when connected but no status arrives for this "
                   "long [s] (default 3)")


def run(args: argparse.Namespace) -> int:
    import zenoh

    from lapctl.daemon.app import client_endpoints, connect_hint, load, open_client
    from lapctl.exceptions import DecodeError
    from lapctl.spine.report import status_line
    from lapctl.wire import decode_status, keys, root_for

    cfg, _, _ = load(args.config)
    session = open_client(cfg, args.connect)
    key = keys(root_for(cfg.robot.name)).status
    stop = {"now": False}

    def on_signal(*_: object) -> None:
        stop["now"] = True

    import signal

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(1))
        last = time.monotonic()
        while not stop["now"]:
            sample = sub.try_recv()
            if sample is None:
                if time.monotonic() - last > args.timeout:
                    eps = ", ".join(client_endpoints(cfg, args.connect))
                    print(f"lapctl status: connected to {eps}, but no status on {key} for "
                          f"{args.timeout:g} s: is a lapctl daemon with robot name "
                          f"{cfg.robot.name!r} running there? Otherwise {connect_hint(cfg)}",
                          file=sys.stderr)
                    return EXIT_NO_STATUS
                time.sleep(0.02)
                continue
            last = time.monotonic()
            try:
                env = decode_status(sample.payload.to_bytes())
            except DecodeError as e:
                print(f"lapctl status: unreadable status: {e}", file=sys.stderr)
                continue
            body = dict(env.body)
            if args.json:
                print(json.dumps(body, default=str), flush=True)
            else:
                print(status_line(body), flush=True)
            if args.once:
                return 0
        sub.undeclare()
    finally:
        session.close()
    return 0
