"""Moved to :mod:`lapctl.spine.report` (status, summary and the FoV tally in one module)."""

from lapctl.spine.report import status_line, summary_text

__all__ = ["status_line", "summary_text"]
