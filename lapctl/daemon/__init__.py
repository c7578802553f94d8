"""The daemon: Zenoh entities around the shared tick (:mod:`lapctl.spine`), sd_notify, the stall
watchdog. The clock, mailboxes and timings live in :mod:`lapctl.spine`.

The names below are imported lazily (PEP 562): the client commands (``lapctl ctl``, ``status``)
use :mod:`lapctl.daemon.app` without loading the controller.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from lapctl.lazy import lazy_attributes

if TYPE_CHECKING:
    from lapctl.daemon.node import Daemon
    from lapctl.daemon.sdnotify import Notifier
    from lapctl.daemon.stall import StallWatchdog

_LAZY = {"Daemon": "lapctl.daemon.node", "Notifier": "lapctl.daemon.sdnotify",
         "StallWatchdog": "lapctl.daemon.stall"}


__getattr__ = lazy_attributes(__name__, _LAZY, globals())


__all__ = ["Daemon", "Notifier", "StallWatchdog"]
