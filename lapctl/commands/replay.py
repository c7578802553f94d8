"""``lapctl replay FILE...``: re-run the controller on a recording, report where commands differ."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lapctl.exceptions import ConfigError

if TYPE_CHECKING:
    from lapctl.config import LapctlConfig
    from lapctl.recorder.reader import RecordingInfo

NAME = "replay"
HELP = "re-run the controller on a recording and compare its commands with the recorded ones"

#: The recording differs from its re-run (a command, a controller output or a state).
EXIT_DIFFERENT = 1
#: Nothing to re-run or nothing compared (the reason is printed), or a bad file or config.
EXIT_REFUSED = 2
EPILOG = f"""\
Recordings: the daemon's flight recorder ([recorder] enabled = true) and `lapctl eval --record`
(OUT/recordings/<strategy>-seed<k>.mcap). A recording without the inputs a replay needs (the
ticks' cycle records, joint states) is refused with the reason; so is an eval run of the oracle,
whose prediction used the simulator's truth.
exit codes: 0 every cycle compared is the same; {EXIT_DIFFERENT} a difference (the first is
printed); {EXIT_REFUSED} nothing to re-run or nothing compared (never reported as the same),
an unreadable file, or a config problem."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    from lapctl.commands import CONFIG_HELP

    p.add_argument("files", nargs="+", metavar="FILE",
                   help="recording files (.mcap) or directories of them, replayed in name "
                   "order (the rotated files of one run)")
    p.add_argument("--config", metavar="CFG",
                   help=CONFIG_HELP + " (default: the one stored in the recording)")
    p.add_argument("--tol", type=float, default=1e-6, metavar="RAD_S",
                   help="a cycle differs when any joint differs by more than this (default 1e-6)")
    p.add_argument("--keep-solve-budget", action="store_true",
                   help="keep controller.max_solve_time_s (default: lifted, see lapctl.recorder"
                        ".replay)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")


def recording_config(path: Path) -> LapctlConfig:
    """The configuration a recording was made with (metadata ``lapctl.config_json``)."""
    from lapctl.config.load import config_from_dict
    from lapctl.recorder.reader import read_metadata

    meta = read_metadata(path).get("lapctl", {})
    raw = meta.get("config_json")
    if raw is None:
        raise ConfigError(f"{path} holds no configuration: give one with --config")
    try:
        data = json.loads(raw)
    except ValueError as e:
        raise ConfigError(f"{path}: the stored configuration is not valid JSON: {e}") from e
    return config_from_dict(data, f"{path} (stored configuration)")


def _refuse(args: argparse.Namespace, reason: str, extra: dict[str, Any] | None = None) -> int:
    if args.json:
        print(json.dumps({"outcome": "refused", "reason": reason, **(extra or {})}, indent=2))
    print(f"lapctl replay: refused: {reason}", file=sys.stderr)
    return EXIT_REFUSED


def run(args: argparse.Namespace) -> int:
    # Imported here: the controller stack is heavy and other subcommands do not need it.
    from lapctl.config import load_config
    from lapctl.daemon.app import limit_blas_threads
    from lapctl.recorder.reader import (
        RecordingError,
        read_metadata,
        read_recordings,
        recording_files,
    )
    from lapctl.recorder.replay import Replayer, format_report, missing_inputs, ticks

    limit_blas_threads()

    files = recording_files(args.files)
    if not files:
        raise RecordingError(f"no .mcap files in {' '.join(args.files)}")
    for f in files:
        if not f.is_file():
            raise RecordingError(f"no such recording: {f}")
    meta = read_metadata(files[0]).get("lapctl", {})
    replayable = meta.get("replayable", "yes")
    if replayable.startswith("no"):
        return _refuse(args, f"{files[0]} ({meta.get('source', 'a recording')}, strategy "
                             f"{meta.get('eval_strategy', '?')}) cannot be re-run: "
                             f"{replayable[3:].strip() or replayable}")
    cfg = load_config(args.config) if args.config else recording_config(files[0])
    budget = None if args.keep_solve_budget else 10.0
    factory = None
    if meta.get("eval_strategy") == "no_controller":
        from lapctl.controller import Controller
        from lapctl.eval.runner import BaselineController

        def factory(c: Any) -> Any:
            return BaselineController(Controller(c, "visionsafe"))

    replayer = Replayer(cfg, tolerance_rad_s=args.tol, solve_budget_s=budget,
                        controller_factory=factory)
    infos: list[RecordingInfo] = []
    try:
        offset = int(meta.get("log_time_offset_ns", "0"))
    except ValueError:
        offset = 0
    records = read_recordings(files, infos)
    if offset:  # lapctl eval --record: log times = simulated time + the run's wall start
        records = ((ch, st - offset, msg) for ch, st, msg in records)
    report = replayer.run(ticks(records))
    per_channel: dict[str, int] = {}
    for i in infos:
        for ch, n in i.per_channel.items():
            per_channel[ch] = per_channel.get(ch, 0) + n
    files_json = [{"path": str(i.path), "messages": i.messages, "complete": i.complete,
                   "error": i.error, "per_channel": i.per_channel} for i in infos]
    why = missing_inputs(per_channel)
    if why and report.compared == 0:
        return _refuse(args, f"{files[0]}: {why}", {"files": files_json})

    if args.json:
        out: dict[str, Any] = report.as_dict()
        out["files"] = files_json
        out["source"] = meta.get("source", "")
        print(json.dumps(out, indent=2))
    else:
        n_msgs = sum(i.messages for i in infos)
        cut = [i for i in infos if not i.complete]
        span = ""
        starts = [i.first_stamp_ns for i in infos if i.first_stamp_ns is not None]
        ends = [i.last_stamp_ns for i in infos if i.last_stamp_ns is not None]
        if starts and ends:
            span = f", {(max(ends) - min(starts)) * 1e-9:.1f} s"
        src = meta.get("source") or "flight recorder"
        if meta.get("eval_strategy"):
            src += f" ({meta['eval_strategy']}, seed {meta.get('seed', '?')})"
        print(f"recording  {len(infos)} file(s), {n_msgs} messages{span}, {src}; config "
              f"{args.config or 'stored in the recording'}, strategy {cfg.controller.strategy}")
        if meta.get("lapctl_version"):
            print(f"made by    lapctl {meta['lapctl_version']}, commit "
                  f"{meta.get('commit') or 'unknown'}: {meta.get('command') or '-'}")
        for i in cut:
            print(f"           {i.path.name}: {i.error}", file=sys.stderr)
        print(format_report(report))
    if report.diverged:
        return EXIT_DIFFERENT
    if report.compared == 0:
        print(f"lapctl replay: nothing compared in {report.ticks} ticks: "
              f"{why or 'no tick had a controller output or a command'}; not a match",
              file=sys.stderr)
        return EXIT_REFUSED
    return 0
