"""``lapctl`` command line: one subcommand per module in :mod:`lapctl.commands`."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

# One BLAS thread for every command and its worker processes, set before numpy loads: the
# controller's algebra is small, and OpenBLAS threads spinning on two shared cores made a
# cycle tens of times slower (docs/performance.md).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from lapctl.exceptions import LapctlError  # noqa: E402 - after the BLAS settings

# Each module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``.
COMMAND_MODULES = [
    "lapctl.commands.config",
    "lapctl.commands.run",
    "lapctl.commands.ctl",
    "lapctl.commands.status",
    "lapctl.commands.sim",
    "lapctl.commands.calibrate",
    "lapctl.commands.certs",
    "lapctl.commands.eval",
    "lapctl.commands.bench",
    "lapctl.commands.replay",
    "lapctl.commands.vision",
]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="lapctl", description="VisionSafeEnhanced VPC laparoscope controller"
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        mod = importlib.import_module(name)
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


#: Exit code when the reader of stdout went away (``lapctl ... | head``): 128 + SIGPIPE, as a
#: process killed by SIGPIPE reports it to the shell.
EXIT_BROKEN_PIPE = 141


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``lapctl`` console script; returns the exit code."""
    try:
        args = build_parser().parse_args(argv)
        try:
            return int(args._run(args))
        except LapctlError as e:
            print(f"lapctl {args.command}: {e}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            return 130
        finally:
            sys.stdout.flush()  # here, where a closed pipe is caught, not at exit
    except BrokenPipeError:
        _discard_stdout()
        return EXIT_BROKEN_PIPE


def _discard_stdout() -> None:
    """Point stdout at /dev/null: its reader is gone, and Python's flush at exit would print
    another BrokenPipeError (the documented recipe, docs.python.org "Note on SIGPIPE")."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass


if __name__ == "__main__":
    sys.exit(main())
