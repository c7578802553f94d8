"""The daemon: Zenoh entities around the shared tick (:mod:`lapctl.spine`), sd_notify, the stall
watchdog. The clock, mailboxes and timings live in :mod:`lapctl.spine`."""

from lapctl.daemon.node import Daemon
from lapctl.daemon.sdnotify import Notifier
from lapctl.daemon.stall import StallWatchdog

__all__ = ["Daemon", "Notifier", "StallWatchdog"]
