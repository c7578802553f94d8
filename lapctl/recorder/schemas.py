"""Channel names of a recording and the JSON Schemas written for them.

Foxglove needs schema encoding ``jsonschema`` with a top-level ``"type": "object"`` for JSON
messages; the properties listed here let it offer the fields for plots. Schemas are
descriptive, not enforcing: extra fields are allowed, and a non-finite float is recorded as the
string ``"NaN"``/``"Infinity"`` (see :mod:`lapctl.recorder.encode`), hence ``number|string``.
"""

from __future__ import annotations

import json
from typing import Any

CH_IN_PREFIX = "in/"
"""Every received message: ``in/<key>``, the key below ``lapctl/<robot>/`` (``in/keypoints``)."""
CH_COMMAND = "out/joint_velocity"
"""Every command handed to the adapter (after the safety filter)."""
CH_STATE = "state"
"""Every supervisor state transition."""
CH_CYCLE = "cycle"
"""One message per control cycle with its key numbers."""
CH_RECORDER = "recorder/stats"
"""The recorder's own counters (written at each flush when they changed)."""

_NUM: dict[str, Any] = {"type": ["number", "string", "null"]}
_NUMS: dict[str, Any] = {"type": "array", "items": _NUM}
_INT: dict[str, Any] = {"type": "integer"}
_STR: dict[str, Any] = {"type": "string"}


def _obj(title: str, props: dict[str, Any]) -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": props,
        "additionalProperties": True,
    }


_WIRE = {"v": _INT, "seq": _INT, "stamp_ns": _INT}

SCHEMAS: dict[str, dict[str, Any]] = {
    "in/keypoints": _obj(
        "lapctl.in.keypoints",
        {
            **_WIRE,
            "frame_stamp_ns": _INT,
            "points": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {"id": _STR, "u": _NUM, "v": _NUM, "depth_m": _NUM,
                                   "conf": _NUM},
                },
            },
        },
    ),
    "in/joint_state": _obj("lapctl.in.joint_state", {**_WIRE, "q": _NUMS, "qd": _NUMS}),
    "in/instruments": _obj(
        "lapctl.in.instruments",
        {
            **_WIRE,
            "tips": {
                "type": "array",
                "items": {"type": "object", "properties": {"id": _STR, "p": _NUMS}},
            },
        },
    ),
    "in/target": _obj(
        "lapctl.in.target",
        {**_WIRE, "id": _STR, "p": _NUMS, "u": _NUM, "v": _NUM, "phase": _STR},
    ),
    "in/deadman": _obj("lapctl.in.deadman", {**_WIRE, "held": {"type": "boolean"}}),
    "in/wrench": _obj("lapctl.in.wrench", {**_WIRE, "force": _NUMS, "torque": _NUMS}),
    CH_COMMAND: _obj(
        "lapctl.out.joint_velocity",
        {**_WIRE, "cycle": _INT, "qd": _NUMS, "valid_until_ns": _INT},
    ),
    CH_STATE: _obj(
        "lapctl.state",
        {"cycle": _INT, "from": _STR, "to": _STR, "reason": _STR, "strategy": _STR},
    ),
    CH_CYCLE: _obj(
        "lapctl.cycle",
        {
            "cycle": _INT,
            "now_ns": _INT,
            "state": _STR,
            "strategy": _STR,
            "status": _STR,
            "q": _NUMS,
            "qd_ctrl": _NUMS,
            "qd_cmd": _NUMS,
            "s_px": _NUMS,
            "h_px2": _NUM,
            "sigma_s_px": _NUM,
            "slack": _NUM,
            "solve_us": _NUM,
            "cycle_us": _NUM,
            "late_us": _NUM,
            "active": {"type": "boolean"},
            "stage_us": {"type": "object", "additionalProperties": _NUM},
            "error": _STR,
        },
    ),
    CH_RECORDER: _obj(
        "lapctl.recorder.stats",
        {"queued": _INT, "written": _INT, "dropped": _INT, "io_errors": _INT, "files": _INT},
    ),
}

GENERIC_SCHEMA: dict[str, Any] = _obj("lapctl.message", {})


def schema_for(channel: str) -> tuple[str, bytes]:
    """``(schema name, JSON Schema bytes)`` for ``channel``; a generic object for unknown ones."""
    s = SCHEMAS.get(channel, GENERIC_SCHEMA)
    return str(s["title"]), json.dumps(s, separators=(",", ":")).encode("utf-8")
