"""Decoders of schema v1 (docs/wire.md): bytes in, typed values or :class:`WireDecodeError` out.

Every decoder checks the msgpack framing, the envelope (``v``, ``seq``, ``stamp_ns``), each
field's presence and type (bools are not numbers), finiteness, array sizes against the schema
caps, the joint count and physical ranges. Unknown extra keys are ignored (forward
compatibility inside v1); they cannot reach a command. Nothing here raises anything else.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import msgpack
import numpy as np

from lapctl.messages import (
    CTL_COMMANDS,
    SCHEMA_VERSION,
    CtlReply,
    CtlRequest,
    Deadman,
    Envelope,
    Estop,
    InstrumentTips,
    JointState,
    JointVelocityCommand,
    Keypoint,
    KeypointFrame,
    Target,
    Wrench,
)
from lapctl.wire.errors import RejectReason, WireDecodeError
from lapctl.wire.limits import (
    INT63_MAX,
    MAX_ARRAY_LEN,
    MAX_ID_LEN,
    MAX_MAP_LEN,
    MAX_PAYLOAD_BYTES,
    MAX_POINTS,
    MAX_STR_LEN,
    MAX_TIPS,
    UINT64_MAX,
    WireLimits,
)

Msg = dict[str, Any]
_R = RejectReason
#: Why a keypoint was dropped from a frame that was otherwise kept.
DROP_OUTSIDE_IMAGE = "outside_image"
DROP_DEPTH_RANGE = "depth_range"
#: Keypoints may lie this fraction of the image's width (height) beyond its left and right (top
#: and bottom) edges: the undistorted field of a barrel lens, whose periphery undistorts beyond
#: ``[0, W] x [0, H]`` in the same intrinsics (docs/wire.md section 3, docs/vision.md).
UNDISTORTED_FIELD_FRACTION = 0.5
_PHASES = ("transit", "work")


def _fail(reason: RejectReason, message: str) -> WireDecodeError:
    return WireDecodeError(reason, message)


# --------------------------------------------------------------------------- framing


def unpack(payload: bytes | bytearray | memoryview) -> Msg:
    """The msgpack map of ``payload``, envelope checked (``v`` == 1, ``seq``, ``stamp_ns``)."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise _fail(_R.TOO_LARGE, f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        msg = msgpack.unpackb(
            payload,
            raw=False,
            strict_map_key=True,
            use_list=True,
            max_str_len=MAX_STR_LEN,
            max_bin_len=0,
            max_array_len=MAX_ARRAY_LEN,
            max_map_len=MAX_MAP_LEN,
            max_ext_len=0,
        )
    except ValueError as e:
        # msgpack reports caps as ValueError("... exceeds max_...") and framing errors as
        # ValueError subclasses (FormatError, StackError, ExtraData).
        text = str(e)
        if "exceeds max_" in text:
            raise _fail(_R.TOO_LARGE, text) from e
        raise _fail(_R.MALFORMED, f"not a msgpack message ({type(e).__name__}: {text})") from e
    except Exception as e:  # msgpack can raise TypeError / UnicodeDecodeError on odd input
        raise _fail(_R.MALFORMED, f"not a msgpack message ({type(e).__name__}: {e})") from e
    if not isinstance(msg, dict):
        raise _fail(_R.MALFORMED, f"top level is a {type(msg).__name__}, not a map")
    v = msg.get("v")
    if v is None:
        raise _fail(_R.SCHEMA, "schema version 'v' is missing")
    if type(v) is not int or v != SCHEMA_VERSION:
        raise _fail(_R.SCHEMA, f"schema version {v!r} is not supported (need {SCHEMA_VERSION})")
    _uint(msg, "seq", UINT64_MAX)
    _uint(msg, "stamp_ns", INT63_MAX)
    return msg


# --------------------------------------------------------------------------- field helpers


def _get(msg: Msg, key: str, where: str = "") -> Any:
    try:
        return msg[key]
    except KeyError:
        raise _fail(_R.MISSING, f"field '{where}{key}' is missing") from None


def _uint(msg: Msg, key: str, max_value: int, where: str = "") -> int:
    x = _get(msg, key, where)
    if type(x) is not int:
        raise _fail(_R.TYPE, f"'{where}{key}' must be an unsigned integer, got {type(x).__name__}")
    if not 0 <= x <= max_value:
        raise _fail(_R.RANGE, f"'{where}{key}' = {x} is outside [0, {max_value}]")
    return x


def _number(x: Any, name: str) -> float:
    """A finite float from an int or float (bools refused)."""
    tx = type(x)
    if tx is float:
        if not math.isfinite(x):
            raise _fail(_R.NON_FINITE, f"'{name}' is {x}")
        return x
    if tx is int:
        if abs(x) > 2**53:
            raise _fail(_R.RANGE, f"'{name}' = {x} is beyond float precision")
        return float(x)
    raise _fail(_R.TYPE, f"'{name}' must be a number, got {tx.__name__}")


def _ranged(x: Any, name: str, lo: float, hi: float) -> float:
    f = _number(x, name)
    if not lo <= f <= hi:
        raise _fail(_R.RANGE, f"'{name}' = {f:g} is outside [{lo:g}, {hi:g}]")
    return f


def _text(x: Any, name: str, max_len: int = MAX_ID_LEN) -> str:
    if type(x) is not str:
        raise _fail(_R.TYPE, f"'{name}' must be a string, got {type(x).__name__}")
    if not 0 < len(x) <= max_len:
        raise _fail(_R.RANGE, f"'{name}' must have 1 to {max_len} characters, has {len(x)}")
    return x


def _list(x: Any, name: str, max_len: int) -> list[Any]:
    if type(x) is not list:
        raise _fail(_R.TYPE, f"'{name}' must be an array, got {type(x).__name__}")
    if len(x) > max_len:
        raise _fail(_R.TOO_LARGE, f"'{name}' has {len(x)} entries, at most {max_len} allowed")
    return x


def _map(x: Any, name: str) -> Msg:
    if type(x) is not dict:
        raise _fail(_R.TYPE, f"'{name}' must be a map, got {type(x).__name__}")
    return x


def _vector(x: Any, name: str, n: int) -> list[float]:
    """A list of exactly ``n`` finite numbers."""
    items = _list(x, name, MAX_ARRAY_LEN)
    if len(items) != n:
        raise _fail(_R.COUNT, f"'{name}' has {len(items)} entries, expected {n}")
    return [_number(v, f"{name}[{i}]") for i, v in enumerate(items)]


def _point3(x: Any, name: str, abs_max_m: float) -> tuple[float, float, float]:
    p = _vector(x, name, 3)
    for i, c in enumerate(p):
        if abs(c) > abs_max_m:
            raise _fail(_R.RANGE, f"'{name}[{i}]' = {c:g} m is beyond {abs_max_m:g} m")
    return (p[0], p[1], p[2])


def _envelope(msg: Msg) -> tuple[int, int]:
    return msg["seq"], msg["stamp_ns"]


# --------------------------------------------------------------------------- in/*


def keypoint_field(limits: WireLimits) -> tuple[float, float, float, float]:
    """``(u_min, v_min, u_max, v_max)`` [px]: where a keypoint may lie, the image widened by
    :data:`UNDISTORTED_FIELD_FRACTION` of its size on every side (plus ``image_margin_px``)."""
    mu = UNDISTORTED_FIELD_FRACTION * limits.width_px + limits.image_margin_px
    mv = UNDISTORTED_FIELD_FRACTION * limits.height_px + limits.image_margin_px
    return (-mu, -mv, limits.width_px + mu, limits.height_px + mv)


def parse_keypoints(msg: Msg, limits: WireLimits) -> Envelope[KeypointFrame]:
    """``in/keypoints``: ``frame_stamp_ns`` and ``points: [{id, u, v, depth_m|nil, conf}]`` [px].

    Judged point by point: a well-formed point outside the undistorted field
    (:func:`keypoint_field`) or outside the depth range is dropped and named in
    ``KeypointFrame.dropped``; the others are kept. A malformed point (missing field, wrong
    type, non-finite, bad id or confidence) still refuses the whole message: the sender is
    broken, not the scene.
    """
    frame_stamp_ns = _uint(msg, "frame_stamp_ns", INT63_MAX)
    raw_points = _list(_get(msg, "points"), "points", MAX_POINTS)
    u_lo, v_lo, u_hi, v_hi = keypoint_field(limits)
    points = []
    dropped: list[tuple[str, str]] = []
    seen: set[str] = set()
    for i, rp in enumerate(raw_points):
        where = f"points[{i}]."
        p = _map(rp, f"points[{i}]")
        pid = _text(_get(p, "id", where), where + "id")
        if pid in seen:
            raise _fail(_R.RANGE, f"keypoint id {pid!r} appears twice")
        seen.add(pid)
        u = _number(_get(p, "u", where), where + "u")
        v = _number(_get(p, "v", where), where + "v")
        conf = _ranged(_get(p, "conf", where), where + "conf", 0.0, 1.0)
        d = p.get("depth_m")
        depth = None if d is None else _number(d, where + "depth_m")
        if not (u_lo <= u <= u_hi and v_lo <= v <= v_hi):
            dropped.append((pid, DROP_OUTSIDE_IMAGE))
            continue
        if depth is not None and not limits.min_depth_m <= depth <= limits.max_depth_m:
            dropped.append((pid, DROP_DEPTH_RANGE))
            continue
        points.append(Keypoint(id=pid, u_px=u, v_px=v, depth_m=depth, conf=conf))
    seq, stamp = _envelope(msg)
    return Envelope(
        seq, stamp,
        KeypointFrame(frame_stamp_ns=frame_stamp_ns, points=tuple(points), dropped=tuple(dropped)),
    )


def parse_joint_state(msg: Msg, limits: WireLimits) -> Envelope[JointState]:
    """``in/joint_state``: ``q: [n]`` [rad or m], ``qd: [n]`` [rad/s or m/s]."""
    n = limits.n_joints
    q = _vector(_get(msg, "q"), "q", n)
    qd = _vector(_get(msg, "qd"), "qd", n)
    tol = limits.q_tolerance_rad
    for j in range(n):
        lo, hi = limits.q_min_rad[j] - tol, limits.q_max_rad[j] + tol
        if not lo <= q[j] <= hi:
            raise _fail(_R.RANGE, f"'q[{j}]' = {q[j]:g} is outside [{lo:g}, {hi:g}]")
        qd_hi = limits.measured_qd_factor * limits.qd_max_rad_s[j]
        if abs(qd[j]) > qd_hi:
            raise _fail(_R.RANGE, f"'qd[{j}]' = {qd[j]:g} is beyond +-{qd_hi:g}")
    seq, stamp = _envelope(msg)
    return Envelope(seq, stamp, JointState(np.array(q), np.array(qd)))


def parse_instruments(msg: Msg, limits: WireLimits) -> Envelope[InstrumentTips]:
    """``in/instruments``: ``tips: [{id, p: [x, y, z]}]`` in ``base`` [m]."""
    raw = _list(_get(msg, "tips"), "tips", MAX_TIPS)
    tips: dict[str, tuple[float, float, float]] = {}
    for i, rt in enumerate(raw):
        where = f"tips[{i}]."
        t = _map(rt, f"tips[{i}]")
        tid = _text(_get(t, "id", where), where + "id")
        if tid in tips:
            raise _fail(_R.RANGE, f"instrument id {tid!r} appears twice")
        tips[tid] = _point3(_get(t, "p", where), where + "p", limits.position_abs_max_m)
    seq, stamp = _envelope(msg)
    return Envelope(seq, stamp, InstrumentTips(tips))


def parse_target(msg: Msg, limits: WireLimits) -> Envelope[Target]:
    """``in/target``: ``id``, ``p: [x, y, z]`` in ``base`` [m] or ``uv: [u, v]`` [px], ``phase``.

    The image point is ``uv``, not top-level ``u``/``v`` as the first draft of the contract wrote it:
    a top-level ``v`` is the schema version of every message.
    """
    tid = _text(_get(msg, "id"), "id")
    phase = _text(_get(msg, "phase"), "phase")
    if phase not in _PHASES:
        raise _fail(_R.RANGE, f"'phase' = {phase!r} is not one of {_PHASES}")
    has_p = msg.get("p") is not None
    has_uv = msg.get("uv") is not None
    if has_p and has_uv:
        raise _fail(_R.TYPE, "target has both 'p' and 'uv'; give exactly one")
    if not (has_p or has_uv):
        raise _fail(_R.MISSING, "target needs 'p' (base frame, m) or 'uv' (image, px)")
    p_in_base = s_px = None
    if has_p:
        p_in_base = _point3(msg["p"], "p", limits.position_abs_max_m)
    else:
        # A target may lie outside the image (it is where the camera should go), not far beyond.
        uv = _vector(msg["uv"], "uv", 2)
        w, h = limits.width_px, limits.height_px
        s_px = (_ranged(uv[0], "uv[0]", -10.0 * w, 11.0 * w),
                _ranged(uv[1], "uv[1]", -10.0 * h, 11.0 * h))
    seq, stamp = _envelope(msg)
    return Envelope(seq, stamp, Target(id=tid, p_in_base_m=p_in_base, s_px=s_px, phase=phase))


def parse_deadman(msg: Msg, limits: WireLimits) -> Envelope[Deadman]:
    """``in/deadman``: ``held: bool``."""
    held = _get(msg, "held")
    if type(held) is not bool:
        raise _fail(_R.TYPE, f"'held' must be a bool, got {type(held).__name__}")
    seq, stamp = _envelope(msg)
    return Envelope(seq, stamp, Deadman(held))


def _bounded3(x: Any, name: str, abs_max: float, unit: str) -> tuple[float, float, float]:
    p = _vector(x, name, 3)
    for i, c in enumerate(p):
        if abs(c) > abs_max:
            raise _fail(_R.RANGE, f"'{name}[{i}]' = {c:g} {unit} is beyond {abs_max:g} {unit}")
    return (p[0], p[1], p[2])


def parse_wrench(msg: Msg, limits: WireLimits) -> Envelope[Wrench]:
    """``in/wrench``: ``force: [fx, fy, fz]`` [N] and optional ``torque: [tx, ty, tz]`` [N m]
    (nil or absent: none), the F/T sensor between flange and scope, in ``flange``."""
    force = _bounded3(_get(msg, "force"), "force", limits.force_abs_max_n, "N")
    raw = msg.get("torque")
    torque = None if raw is None else _bounded3(raw, "torque", limits.torque_abs_max_nm, "N m")
    seq, stamp = _envelope(msg)
    return Envelope(seq, stamp, Wrench(force, torque))


def parse_ctl_request(msg: Msg) -> Envelope[CtlRequest]:
    """``ctl`` request: ``cmd`` in :data:`CTL_COMMANDS`; ``strategy`` names a preset."""
    cmd = _text(_get(msg, "cmd"), "cmd")
    if cmd not in CTL_COMMANDS:
        raise _fail(_R.RANGE, f"'cmd' = {cmd!r} is not one of {', '.join(CTL_COMMANDS)}")
    raw = msg.get("strategy")
    strategy = None if raw is None else _text(raw, "strategy")
    if cmd == "set_strategy" and strategy is None:
        raise _fail(_R.MISSING, "field 'strategy' is missing (set_strategy needs a name)")
    seq, stamp = _envelope(msg)
    return Envelope(seq, stamp, CtlRequest(cmd=cmd, strategy=strategy))


def parse_estop(msg: Msg) -> Envelope[Estop]:
    """``estop``: optional ``source`` (node name) and ``reason`` (text)."""
    raw_src, raw_reason = msg.get("source"), msg.get("reason")
    source = "" if raw_src in (None, "") else _text(raw_src, "source")
    reason = "" if raw_reason in (None, "") else _text(raw_reason, "reason", MAX_STR_LEN)
    seq, stamp = _envelope(msg)
    return Envelope(seq, stamp, Estop(source=source, reason=reason))


# --------------------------------------------------------------------------- out/*


def parse_joint_velocity(msg: Msg, limits: WireLimits) -> Envelope[JointVelocityCommand]:
    """``out/joint_velocity`` (robot side): ``qd: [n]`` within the limits, ``valid_until_ns``."""
    n = limits.n_joints
    qd = _vector(_get(msg, "qd"), "qd", n)
    for j in range(n):
        hi = limits.qd_max_rad_s[j] * (1.0 + 1e-9)
        if abs(qd[j]) > hi:
            raise _fail(_R.RANGE, f"'qd[{j}]' = {qd[j]:g} is beyond the limit {hi:g}")
    valid_until = _uint(msg, "valid_until_ns", INT63_MAX)
    seq, stamp = _envelope(msg)
    return Envelope(seq, stamp, JointVelocityCommand(np.array(qd), valid_until))


def parse_ctl_reply(msg: Msg) -> Envelope[CtlReply]:
    """``ctl`` reply: ``ok``, ``state``, ``error`` (nil or text), optional ``strategy``."""
    ok = _get(msg, "ok")
    if type(ok) is not bool:
        raise _fail(_R.TYPE, f"'ok' must be a bool, got {type(ok).__name__}")
    state = _text(_get(msg, "state"), "state")
    err = msg.get("error")
    error = "" if err in (None, "") else _text(err, "error", MAX_STR_LEN)
    raw = msg.get("strategy")
    strategy = "" if raw in (None, "") else _text(raw, "strategy")
    seq, stamp = _envelope(msg)
    return Envelope(seq, stamp, CtlReply(ok=ok, state=state, error=error, strategy=strategy))


def parse_status(msg: Msg) -> Envelope[Msg]:
    """``out/status``: the map as is, after checking ``state`` and ``strategy`` are strings."""
    _text(_get(msg, "state"), "state")
    _text(_get(msg, "strategy"), "strategy")
    seq, stamp = _envelope(msg)
    return Envelope(seq, stamp, msg)


# --------------------------------------------------------------------------- bytes -> value


def decode_keypoints(payload: bytes, limits: WireLimits) -> Envelope[KeypointFrame]:
    """Decode an ``in/keypoints`` payload."""
    return parse_keypoints(unpack(payload), limits)


def decode_joint_state(payload: bytes, limits: WireLimits) -> Envelope[JointState]:
    """Decode an ``in/joint_state`` payload."""
    return parse_joint_state(unpack(payload), limits)


def decode_instruments(payload: bytes, limits: WireLimits) -> Envelope[InstrumentTips]:
    """Decode an ``in/instruments`` payload."""
    return parse_instruments(unpack(payload), limits)


def decode_target(payload: bytes, limits: WireLimits) -> Envelope[Target]:
    """Decode an ``in/target`` payload."""
    return parse_target(unpack(payload), limits)


def decode_deadman(payload: bytes, limits: WireLimits) -> Envelope[Deadman]:
    """Decode an ``in/deadman`` payload."""
    return parse_deadman(unpack(payload), limits)


def decode_wrench(payload: bytes, limits: WireLimits) -> Envelope[Wrench]:
    """Decode an ``in/wrench`` payload."""
    return parse_wrench(unpack(payload), limits)


def decode_joint_velocity(payload: bytes, limits: WireLimits) -> Envelope[JointVelocityCommand]:
    """Decode an ``out/joint_velocity`` payload (what a robot-side driver does)."""
    return parse_joint_velocity(unpack(payload), limits)


def decode_ctl_request(payload: bytes) -> Envelope[CtlRequest]:
    """Decode a ``ctl`` query payload."""
    return parse_ctl_request(unpack(payload))


def decode_estop(payload: bytes) -> Envelope[Estop]:
    """Decode an ``estop`` payload."""
    return parse_estop(unpack(payload))


def decode_ctl_reply(payload: bytes) -> Envelope[CtlReply]:
    """Decode a ``ctl`` reply payload."""
    return parse_ctl_reply(unpack(payload))


def decode_status(payload: bytes) -> Envelope[Msg]:
    """Decode an ``out/status`` payload."""
    return parse_status(unpack(payload))


#: The parser of each input key's message, by key suffix (``in/keypoints`` -> ``keypoints``).
Parser = Callable[[Msg, WireLimits], Envelope[Any]]
INPUT_PARSERS: dict[str, Parser] = {
    "keypoints": parse_keypoints,
    "joint_state": parse_joint_state,
    "instruments": parse_instruments,
    "target": parse_target,
    "deadman": parse_deadman,
    "wrench": parse_wrench,
}
