"""Recording metadata; the per-tick message builders live in :mod:`lapctl.spine.records`.
"""

from __future__ import annotations

import importlib.metadata
import socket

from lapctl.config.models import LapctlConfig
from lapctl.spine.records import command_message, cycle_message, state_message


def recording_metadata(cfg: LapctlConfig) -> dict[str, str]:
    """The metadata a daemon passes to :class:`Recorder`: what ``lapctl replay`` needs.

    ``config_json`` is the whole validated configuration (paths already absolute).
    """
    try:
        version = importlib.metadata.version("lapctl")
    except importlib.metadata.PackageNotFoundError:
        version = "unknown"
    return {
        "config_json": cfg.model_dump_json(),
        "robot": cfg.robot.name,
        "strategy": cfg.controller.strategy,
        "lapctl_version": version,
        "host": socket.gethostname(),
    }


__all__ = ["command_message", "cycle_message", "recording_metadata", "state_message"]
