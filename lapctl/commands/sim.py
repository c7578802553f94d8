"""``lapctl sim --config FILE``: the simulator as its own process (robot + vision node)."""

from __future__ import annotations

import argparse
import json
import logging

from lapctl.commands import CONFIG_HELP, add_log_level

NAME = "sim"
HELP = "run the simulated arm, camera and instruments as a separate Zenoh node"
EPILOG = """\
exit codes: 0 stopped; 1 the simulation reported an error; 2 no router reachable at the
endpoint, a daemon that simulates in-process (adapter "sim") or another simulator already
there, or a config problem."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help=CONFIG_HELP + "; the daemon's config, whose adapter must be "
                   "'zenoh' (default: lapctl:sim-node.toml)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="router endpoint(s) to connect to (default: the config's listen list)")
    p.add_argument("--scenario", help="scenario name or file (default: [sim].scenario)")
    p.add_argument("--seed", type=int, help="seed (default: [sim].seed)")
    p.add_argument("--rate", type=float, help="plant steps per second (default: loop.rate_hz)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S s of simulated time")
    p.add_argument("--summary-json", metavar="FILE", help="write the ground-truth summary as JSON")
    add_log_level(p)


def run(args: argparse.Namespace) -> int:
    from hw_adapters.sim import SimRunner
    from lapctl.daemon.app import (
        client_endpoints,
        limit_blas_threads,
        load,
        open_client,
        setup_logging,
        stop_on_signals,
    )

    setup_logging(args.log_level)
    limit_blas_threads()
    log = logging.getLogger("lapctl.sim")
    cfg, _, _ = load(args.config or "lapctl:sim-node.toml")
    eps = client_endpoints(cfg, args.connect)
    session = open_client(cfg, args.connect)
    try:
        refusal = _other_simulator(session, cfg)
        if refusal:
            log.error("%s", refusal)
            return 2
        runner = SimRunner(
            cfg, session, args.scenario or cfg.sim.scenario,
            cfg.sim.seed if args.seed is None else args.seed,
            args.rate or cfg.loop.rate_hz)
        runner.subscribe_commands()
        with stop_on_signals(runner.stop):
            log.info("simulator up: scenario %s, %s, connected to %s", runner.scenario.name,
                     runner.keys.root, ", ".join(eps))
            runner.run(args.duration)
        summary = runner.summary()
        runner.close()
    finally:
        session.close()
    log.info("simulator stopped: %s", json.dumps(summary, default=str))
    if args.summary_json:
        with open(args.summary_json, "w", encoding="utf-8") as fh:
            json.dump(summary, fh, indent=1, default=str)
    return 0 if not summary.get("error") else 1


def _other_simulator(session: object, cfg: object, wait_s: float = 0.6) -> str:
    """Why this simulator must not start (empty: it may): a daemon on these keys whose adapter is
    ``sim`` already simulates its own arm and would drop these frames (their ``seq`` and poses
    clash with its own), and a second ``lapctl sim`` would do the same."""
    import time

    import zenoh

    from lapctl.exceptions import DecodeError
    from lapctl.wire import decode_status, keys, root_for

    k = keys(root_for(cfg.robot.name))  # type: ignore[attr-defined]
    sub = session.declare_subscriber(k.status, zenoh.handlers.RingChannel(1))  # type: ignore[attr-defined]
    try:
        end = time.monotonic() + wait_s
        while time.monotonic() < end:
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.02)
                continue
            try:
                adapter = decode_status(sample.payload.to_bytes()).body.get("adapter") or {}
            except DecodeError:
                continue
            if isinstance(adapter, dict) and adapter.get("name") == "sim":
                return (f"the lapctl daemon on {k.root} runs its own simulator (its adapter is "
                        "'sim') and would drop this one's frames. Run the daemon with "
                        "adapter = 'zenoh' instead: lapctl run --config lapctl:sim-node.toml, "
                        "then lapctl sim, then lapctl ctl enable --config lapctl:sim-node.toml "
                        "(or just lapctl run, which simulates in-process)")
            break
    finally:
        sub.undeclare()
    replies = session.liveliness().get(k.alive("sim"), timeout=0.5)  # type: ignore[attr-defined]
    for r in replies:
        if r.ok is not None:
            return (f"another simulator already publishes on {k.root} (liveliness token "
                    f"{k.alive('sim')}); stop it first")
    return ""
