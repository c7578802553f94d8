"""Why a wire message was refused: one reason code per rejection, counted by the mailboxes."""

from __future__ import annotations

from enum import StrEnum

from lapctl.exceptions import DecodeError


class RejectReason(StrEnum):
    """The class of a decode failure (the key of the ``rejected`` counters)."""

    MALFORMED = "malformed"      # not msgpack, trailing bytes, not a map, nesting too deep
    TOO_LARGE = "too_large"      # payload, array, string or map beyond the schema's caps
    SCHEMA = "schema"            # missing or unsupported schema version ``v``
    MISSING = "missing"          # a required field is absent
    TYPE = "type"                # a field has the wrong type
    NON_FINITE = "non_finite"    # NaN or Inf in a number
    COUNT = "count"              # wrong number of joints / coordinates
    RANGE = "range"              # a number or string outside its allowed range
    FUTURE = "future"            # stamped later than the receiver's clock plus the tolerance
    STALE = "stale"              # stamped too long before the receiver's clock


class WireDecodeError(DecodeError):
    """A wire message was refused; ``reason`` says which class of problem (for the counters)."""

    def __init__(self, reason: RejectReason, message: str) -> None:
        super().__init__(f"{reason.value}: {message}")
        self.reason = reason
