"""Moved to :mod:`lapctl.spine.clock`; re-exported for existing imports."""

from lapctl.spine.clock import FixedRateClock, Tick

__all__ = ["FixedRateClock", "Tick"]
