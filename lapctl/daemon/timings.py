"""Moved to :mod:`lapctl.spine.timings`; re-exported for existing imports."""

from lapctl.spine.timings import STAGES, Ring, StageTimes, percentiles

__all__ = ["STAGES", "Ring", "StageTimes", "percentiles"]
