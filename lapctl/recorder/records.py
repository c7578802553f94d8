"""Recording metadata; the per-tick message builders live in :mod:`lapctl.spine.records`.
"""

from __future__ import annotations

import socket

from lapctl.config.models import LapctlConfig
from lapctl.spine.records import command_message, cycle_message, state_message


def recording_metadata(cfg: LapctlConfig, **extra: str) -> dict[str, str]:
    """The metadata a daemon (or ``lapctl eval --record``) passes to :class:`Recorder`: what
    ``lapctl replay`` needs, and where the recording came from.

    ``config_json`` is the whole validated configuration (paths already absolute);
    ``lapctl_version``, ``commit`` ("" outside a git checkout), ``config_sha256`` and
    ``command`` are :func:`lapctl.provenance.provenance`'s; ``extra`` adds keys (``source``,
    ``eval_strategy``, ``replayable``, ...).
    """
    from lapctl.provenance import provenance

    p = provenance(cfg)
    out = {
        "config_json": cfg.model_dump_json(),
        "robot": cfg.robot.name,
        "strategy": cfg.controller.strategy,
        "lapctl_version": str(p["lapctl_version"]),
        "commit": str(p["commit"] or ""),
        "config_sha256": str(p["config_sha256"]),
        "command": str(p["command"]),
        "host": socket.gethostname(),
    }
    out.update({str(k): str(v) for k, v in extra.items()})
    return out


__all__ = ["command_message", "cycle_message", "recording_metadata", "state_message"]
