"""The subcommands of ``lapctl`` (one module each, registered in :data:`lapctl.cli.COMMAND_MODULES`).

Each module defines ``NAME``, ``HELP``, optionally ``EPILOG`` (exit codes), ``add_arguments`` and
``run``, and imports nothing heavy at module level: ``lapctl --help`` imports them all.
"""

from __future__ import annotations

import argparse

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")


def add_log_level(p: argparse.ArgumentParser) -> None:
    """``--log-level`` with its choices (case-insensitive) and default."""
    p.add_argument("--log-level", default="INFO", type=str.upper, choices=LOG_LEVELS,
                   metavar="{" + ",".join(LOG_LEVELS) + "}",
                   help="log lines at this level and above (default: INFO)")


CONFIG_HELP = ("the config: a file, or lapctl:NAME for one lapctl carries "
               "(lapctl:sim.toml, lapctl:robots/ur5e-scope.toml, ...)")

__all__ = ["CONFIG_HELP", "LOG_LEVELS", "add_log_level"]
