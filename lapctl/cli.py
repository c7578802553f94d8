"""``lapctl`` command line: one subcommand per module in :mod:`lapctl.commands`.

The parser is lazy: ``lapctl --help`` imports the command modules only for their ``NAME`` and
``HELP`` (each keeps its heavy imports inside ``run``), and only the subcommand named on the
command line gets its arguments. ``lapctl bench`` measures the start-up of ``--help``, ``ctl``
and ``status`` against ``python -c pass`` (``startup`` in its JSON).
"""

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

# Each module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``,
# and imports nothing heavy (numpy, pydantic, zenoh, matplotlib) at module level.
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

#: Every subcommand gets its arguments (``build_parser()``'s default: tests, docs).
ALL = "*"


def _version_text() -> str:
    from lapctl.provenance import version_line

    return version_line()


class _VersionAction(argparse.Action):
    """``--version``: the version line, computed only when asked (it may run ``git``)."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS,
                 default: str = argparse.SUPPRESS, help: str | None = None) -> None:
        super().__init__(option_strings=option_strings, dest=dest, default=default, nargs=0,
                         help=help)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: object, option_string: str | None = None) -> None:
        print(_version_text())
        parser.exit()


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions and epilogs as written; every option's default shown where it has one
    (unless its help already says it)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        d = action.default
        if ("default" in text.lower() or f"[{d}]" in text or f"({d})" in text
                or d is None or d is False or d == argparse.SUPPRESS
                or (not action.option_strings and action.nargs in ("*", "+"))):
            return text
        return text + " (default: %(default)s)"


def selected_command(argv: Sequence[str]) -> str | None:
    """The subcommand named in ``argv`` (its first word that is not an option), None if none."""
    for a in argv:
        if a == "--":
            return None
        if not a.startswith("-"):
            return a
    return None


def build_parser(selected: str | None = ALL) -> argparse.ArgumentParser:
    """The argument parser; subcommand ``selected`` (every one with :data:`ALL`) gets its
    arguments, the others only their name and help line (enough for ``lapctl --help``)."""
    parser = argparse.ArgumentParser(
        prog="lapctl", description="VisionSafeEnhanced VPC laparoscope controller",
        epilog="lapctl COMMAND --help shows a command's options, defaults and exit codes; "
               "a config may be a file or lapctl:NAME, a config lapctl carries "
               "(lapctl:sim.toml, lapctl:default.toml, lapctl:robots/ur5e-scope.toml, ...).")
    parser.add_argument("--version", action=_VersionAction,
                        help="print the version, the commit when run from a git checkout, "
                             "and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        mod = importlib.import_module(name)
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP,
                           epilog=getattr(mod, "EPILOG", None),
                           formatter_class=HelpFormatter)
        if selected in (ALL, mod.NAME):
            mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


#: Exit code when the reader of stdout went away (``lapctl ... | head``): 128 + SIGPIPE, as a
#: process killed by SIGPIPE reports it to the shell.
EXIT_BROKEN_PIPE = 141


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``lapctl`` console script; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    from lapctl.provenance import set_command

    set_command(argv)
    try:
        args = build_parser(selected_command(argv)).parse_args(argv)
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
