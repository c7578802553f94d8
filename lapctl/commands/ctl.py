"""``lapctl ctl enable|disable|estop|reset|strategy [NAME]``: one request to the daemon.

``estop`` is published on the ``estop`` key (highest priority, express, never dropped by
congestion control), which the daemon reads first in every tick, apart from the ``ctl``
queryable a flood could fill; it is confirmed by ``out/status`` showing ``estop``, and only
without that confirmation is it also sent as a ``ctl`` query. Every ``ctl`` request carries a
``seq`` of its own (nanoseconds since the epoch, so increasing across invocations) and its
``stamp_ns``: the daemon refuses a request it has seen or one older than its replay window.
"""

from __future__ import annotations

import argparse
import sys
import time

from lapctl.commands import CONFIG_HELP

NAME = "ctl"
HELP = "send a control request to the daemon (enable, disable, estop, reset, strategy NAME)"

TIMEOUT_S = 2.0
EXIT_REFUSED = 1
EXIT_USAGE = 2
EXIT_NO_ANSWER = 3

#: The presets a daemon runs (``lapctl.config.models.STRATEGIES``; tests/commands keep them equal).
PRESETS = ("classical", "fully_tracking", "visionsafe", "visionsafe_enhanced")
#: ``lapctl eval``'s own runs, which a daemon cannot run, and why.
EVAL_ONLY = {
    "oracle": "an evaluation-only variant: VisionSafe whose prediction uses the simulator's TRUE "
              "plant residual (exact kinematics, friction, lag, payload), which a daemon on a "
              "real or separately simulated arm does not have; run it with "
              "`lapctl eval --strategies oracle`",
    "no_controller": "lapctl eval's still-camera baseline, not a controller preset; to hold "
                     "the camera still, `lapctl ctl disable`",
}
EPILOG = f"""\
presets: {', '.join(PRESETS)} (the evaluation-only oracle and no_controller are refused here:
they need the simulator's truth, or are no controller at all).
exit codes: 0 done; {EXIT_REFUSED} the daemon refused the request (its reason is printed);
{EXIT_USAGE} no router reachable at the endpoint, a config problem, or a request that cannot be
sent (an evaluation-only strategy, an argument where none is taken); {EXIT_NO_ANSWER} connected,
but no answer from the daemon within --timeout."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("cmd", choices=["enable", "disable", "estop", "reset", "strategy"])
    p.add_argument("name", nargs="?", metavar="PRESET",
                   help="for 'strategy': the preset to switch to, one of "
                   f"{', '.join(PRESETS)} (none: show the current one)")
    p.add_argument("--config", help=CONFIG_HELP + "; the daemon's config, for its robot name "
                   "and router endpoint (default: lapctl:sim.toml)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="router endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--timeout", type=float, default=TIMEOUT_S,
                   help="seconds to wait for the answer (default 2)")


_last_seq = 0


def next_seq() -> int:
    """A ``seq`` no earlier request of this host used: time.time_ns(), strictly increasing."""
    global _last_seq
    _last_seq = max(_last_seq + 1, time.time_ns())
    return _last_seq


def publish_estop(session: object, keys: object, source: str, reason: str,
                  timeout_s: float) -> str | None:
    """Put an estop on ``keys.estop``; the daemon's state once ``out/status`` shows ``estop``
    within ``timeout_s`` (None: no confirmation)."""
    import zenoh

    from lapctl.exceptions import DecodeError
    from lapctl.wire import decode_status, encode_estop

    seen: list[str] = []
    sub = session.declare_subscriber(  # type: ignore[attr-defined]
        keys.status, zenoh.handlers.RingChannel(16))  # type: ignore[attr-defined]
    try:
        payload = encode_estop(source, reason, seq=next_seq(), stamp_ns=time.time_ns())
        session.put(keys.estop, payload,  # type: ignore[attr-defined]
                    priority=zenoh.Priority.REAL_TIME, express=True,
                    congestion_control=zenoh.CongestionControl.BLOCK)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.005)
                continue
            try:
                state = decode_status(sample.payload.to_bytes()).body.get("state")
            except DecodeError:
                continue
            seen.append(str(state))
            if state == "estop":
                return "estop"
    finally:
        sub.undeclare()
    return None


def request(session: object, key: str, cmd: str, strategy: str | None,
            timeout_s: float) -> tuple[bool, str, str, str] | None:
    """``(ok, state, error, strategy)`` of the daemon's reply, None without one in time."""
    from lapctl.exceptions import DecodeError
    from lapctl.wire import decode_ctl_reply, encode_ctl_request

    wire_cmd = "set_strategy" if cmd == "strategy" and strategy else cmd
    payload = encode_ctl_request(wire_cmd, strategy, seq=next_seq(), stamp_ns=time.time_ns())
    from lapctl.security.audit import caller_attachment

    # Who asks, for the daemon's audit log (the certificate name comes from the link itself).
    attachment = caller_attachment(session, "lapctl-ctl")  # type: ignore[arg-type]
    replies = session.get(key, payload=payload, timeout=timeout_s,  # type: ignore[attr-defined]
                          attachment=attachment)
    for reply in replies:
        if reply.ok is None:
            continue
        try:
            r = decode_ctl_reply(reply.ok.payload.to_bytes()).body
        except DecodeError as e:
            return False, "?", f"unreadable reply: {e}", ""
        return r.ok, r.state, r.error, r.strategy
    return None


def run(args: argparse.Namespace) -> int:
    from lapctl.daemon.app import client_endpoints, connect_hint, load, open_client
    from lapctl.wire import keys, root_for

    if args.cmd != "strategy" and args.name:
        print(f"lapctl ctl {args.cmd}: takes no argument", file=sys.stderr)
        return EXIT_USAGE
    if args.cmd == "strategy" and args.name in EVAL_ONLY:
        print(f"lapctl ctl strategy {args.name}: refused: {args.name} is "
              f"{EVAL_ONLY[args.name]}. A daemon runs: {', '.join(PRESETS)}", file=sys.stderr)
        return EXIT_USAGE
    cfg, _, _ = load(args.config)
    session = open_client(cfg, args.connect)
    k = keys(root_for(cfg.robot.name))
    key = k.ctl
    try:
        if args.cmd == "estop":
            # The estop key first; the ctl query only if out/status does not confirm it soon.
            first = min(args.timeout, 0.5)
            if publish_estop(session, k, "lapctl-ctl", "lapctl ctl estop", first) is not None:
                print(f"estop: ok; state estop (published on {k.estop}, confirmed by out/status)")
                return 0
        res = request(session, key, args.cmd, args.name, args.timeout)
    finally:
        session.close()
    if res is None:
        eps = ", ".join(client_endpoints(cfg, args.connect))
        print(f"lapctl ctl {args.cmd}: connected to {eps}, but no answer from {key} within "
              f"{args.timeout:g} s: is a lapctl daemon with robot name {cfg.robot.name!r} "
              f"running there? Otherwise {connect_hint(cfg)}", file=sys.stderr)
        return EXIT_NO_ANSWER
    ok, state, error, strategy = res
    word = "ok" if ok else "refused"
    line = f"{args.cmd}: {word}; state {state}, strategy {strategy or '?'}"
    if error:
        line += f"; {error}"
    print(line)
    return 0 if ok else EXIT_REFUSED
