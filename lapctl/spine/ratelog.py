"""Rate-limited logging for errors that can repeat every cycle (or thousands of times a second
under a flood): one line per key per interval, with the count of those left out."""

from __future__ import annotations

import logging
import time


class RateLimitedLog:
    """Logs the first message of each ``key`` and then at most one per ``interval_s``,
    saying how many were suppressed in between."""

    def __init__(self, logger: logging.Logger, interval_s: float = 1.0) -> None:
        self.logger = logger
        self.interval_ns = int(interval_s * 1e9)
        self._last: dict[str, int] = {}
        self._suppressed: dict[str, int] = {}
        self._level: dict[str, int] = {}
        self._text: dict[str, str] = {}

    def log(self, level: int, key: str, message: str) -> None:
        """Log ``message`` under ``key`` unless one went out less than ``interval_s`` ago."""
        try:
            now = time.monotonic_ns()
            last = self._last.get(key)
            if last is not None and now - last < self.interval_ns:
                self._suppressed[key] = self._suppressed.get(key, 0) + 1
                self._level[key], self._text[key] = level, message
                return
            n = self._suppressed.pop(key, 0)
            self._last[key] = now
            more = f" ({n} more suppressed)" if n else ""
            self.logger.log(level, "%s%s", message, more)
        except Exception:  # logging must never take the loop down
            pass

    def flush(self) -> None:
        """For every key whose last line is older than the interval and that has suppressed
        messages, one line with the last of them and the count (so the count of a flood that
        stopped is not lost); call it now and then (the daemon does with each status)."""
        try:
            now = time.monotonic_ns()
            for key in [k for k, n in self._suppressed.items() if n]:
                if now - self._last.get(key, 0) >= self.interval_ns:
                    n = self._suppressed.pop(key)
                    self._last[key] = now
                    self.logger.log(self._level.pop(key, logging.WARNING), "%s (%d like it "
                                    "in the last %g s)", self._text.pop(key, key), n,
                                    self.interval_ns * 1e-9)
        except Exception:
            pass
