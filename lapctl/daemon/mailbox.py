"""Moved to :mod:`lapctl.spine.mailbox`; re-exported for existing imports."""

from lapctl.spine.mailbox import Mailbox

__all__ = ["Mailbox"]
