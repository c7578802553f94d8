"""Moved to :mod:`lapctl.spine.ratelog`; re-exported for existing imports."""

from lapctl.spine.ratelog import RateLimitedLog

__all__ = ["RateLimitedLog"]
