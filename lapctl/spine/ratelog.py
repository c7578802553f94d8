"""Rate-limited logging for errors that can repeat every cycle."""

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

    def log(self, level: int, key: str, message: str) -> None:
        """Log ``message`` under ``key`` unless one went out less than ``interval_s`` ago."""
        try:
            now = time.monotonic_ns()
            last = self._last.get(key)
            if last is not None and now - last < self.interval_ns:
                self._suppressed[key] = self._suppressed.get(key, 0) + 1
                return
            n = self._suppressed.pop(key, 0)
            self._last[key] = now
            more = f" ({n} more suppressed)" if n else ""
            self.logger.log(level, "%s%s", message, more)
        except Exception:  # logging must never take the loop down
            pass
