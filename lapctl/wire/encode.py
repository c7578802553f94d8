"""Encoders of schema v1: typed values in, msgpack bytes out.

The daemon encodes ``out/*`` and ``ctl`` replies; the simulator, vision-node emulators and tests
encode ``in/*``. Numbers are sent as Python floats (numpy arrays via ``tolist``).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import msgpack
import numpy as np

from lapctl.messages import SCHEMA_VERSION, CtlReply, KeypointFrame, Target
from lapctl.wire.limits import MAX_ID_LEN, MAX_STR_LEN

_packb = msgpack.Packer(use_bin_type=True, autoreset=True).pack


class Sequencer:
    """Per-publisher ``seq`` counter (0, 1, 2, ...)."""

    __slots__ = ("_next",)

    def __init__(self, start: int = 0) -> None:
        self._next = start

    def __call__(self) -> int:
        """The next sequence number."""
        s = self._next
        self._next = s + 1
        return s


def _floats(x: Sequence[float] | np.ndarray) -> list[float]:
    if isinstance(x, np.ndarray):
        return x.astype(float, copy=False).tolist()
    return [float(v) for v in x]


def pack(body: Mapping[str, Any], *, seq: int, stamp_ns: int) -> bytes:
    """The msgpack bytes of ``body`` with the envelope ``v``, ``seq``, ``stamp_ns`` added."""
    msg = {"v": SCHEMA_VERSION, "seq": int(seq), "stamp_ns": int(stamp_ns)}
    msg.update(body)
    return bytes(_packb(msg))


def encode_keypoints(frame: KeypointFrame, *, seq: int, stamp_ns: int) -> bytes:
    """``in/keypoints`` of a camera frame (points in px, ``depth_m`` nil when unknown)."""
    points = [
        {"id": k.id, "u": float(k.u_px), "v": float(k.v_px),
         "depth_m": None if k.depth_m is None else float(k.depth_m), "conf": float(k.conf)}
        for k in frame.points
    ]
    return pack(
        {"frame_stamp_ns": int(frame.frame_stamp_ns), "points": points}, seq=seq, stamp_ns=stamp_ns
    )


def encode_joint_state(
    q_rad: Sequence[float] | np.ndarray, qd_rad_s: Sequence[float] | np.ndarray, *, seq: int,
    stamp_ns: int,
) -> bytes:
    """``in/joint_state``: positions [rad or m] and velocities [rad/s or m/s], shape (n,)."""
    return pack({"q": _floats(q_rad), "qd": _floats(qd_rad_s)}, seq=seq, stamp_ns=stamp_ns)


def encode_instruments(
    tips: Mapping[str, Sequence[float]] | Iterable[tuple[str, Sequence[float]]], *, seq: int,
    stamp_ns: int,
) -> bytes:
    """``in/instruments``: tip positions in ``base`` [m] by instrument id."""
    items = tips.items() if isinstance(tips, Mapping) else tips
    body = {"tips": [{"id": str(i), "p": _floats(p)} for i, p in items]}
    return pack(body, seq=seq, stamp_ns=stamp_ns)


def encode_target(target: Target, *, seq: int, stamp_ns: int) -> bytes:
    """``in/target``: ``p`` in ``base`` [m] when known, else the image point ``uv`` [px]."""
    body: dict[str, Any] = {"id": target.id, "phase": target.phase}
    if target.p_in_base_m is not None:
        body["p"] = _floats(target.p_in_base_m)
    elif target.s_px is not None:
        body["uv"] = [float(target.s_px[0]), float(target.s_px[1])]
    return pack(body, seq=seq, stamp_ns=stamp_ns)


def encode_deadman(held: bool, *, seq: int, stamp_ns: int) -> bytes:
    """``in/deadman``: whether the operator holds the deadman."""
    return pack({"held": bool(held)}, seq=seq, stamp_ns=stamp_ns)


def encode_wrench(
    force_n: Sequence[float] | np.ndarray, torque_nm: Sequence[float] | np.ndarray | None = None,
    *, seq: int, stamp_ns: int,
) -> bytes:
    """``in/wrench``: the F/T sensor's force [N] (and torque [N m]) in ``flange``."""
    body: dict[str, Any] = {"force": _floats(force_n)}
    if torque_nm is not None:
        body["torque"] = _floats(torque_nm)
    return pack(body, seq=seq, stamp_ns=stamp_ns)


def encode_joint_velocity(
    qd_rad_s: Sequence[float] | np.ndarray, valid_until_ns: int, *, seq: int, stamp_ns: int
) -> bytes:
    """``out/joint_velocity``: the command [rad/s] and the time after which the robot halts."""
    return pack(
        {"qd": _floats(qd_rad_s), "valid_until_ns": int(valid_until_ns)}, seq=seq, stamp_ns=stamp_ns
    )


def cut_text(text: str, max_bytes: int = MAX_STR_LEN) -> str:
    """``text`` cut to at most ``max_bytes`` UTF-8 bytes (the decoders' cap), never mid-character."""
    b = text.encode("utf-8")
    if len(b) <= max_bytes:
        return text
    return b[:max_bytes].decode("utf-8", errors="ignore")


def _cut_texts(value: Any) -> Any:
    if isinstance(value, str):
        return cut_text(value)
    if isinstance(value, Mapping):
        return {k: _cut_texts(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_cut_texts(v) for v in value]
    return value


def encode_status(status: Mapping[str, Any], *, seq: int, stamp_ns: int) -> bytes:
    """``out/status``: ``state``, ``strategy``, ``faults``, ``counters``, ``cycle_us``, ``fov``.

    Every text is cut to the decoders' string cap, so one long exception message cannot make
    every later status unreadable."""
    return pack(_cut_texts(status), seq=seq, stamp_ns=stamp_ns)


def encode_telemetry(telemetry: Mapping[str, Any], *, seq: int, stamp_ns: int) -> bytes:
    """``out/telemetry``: per-cycle numbers (``s_px``, ``u``, ``h``, ``sigma_s``, ``slack``)."""
    return pack(telemetry, seq=seq, stamp_ns=stamp_ns)


def encode_ctl_request(cmd: str, strategy: str | None = None, *, seq: int, stamp_ns: int) -> bytes:
    """A ``ctl`` query payload."""
    body: dict[str, Any] = {"cmd": cmd}
    if strategy is not None:
        body["strategy"] = strategy
    return pack(body, seq=seq, stamp_ns=stamp_ns)


def encode_estop(source: str = "", reason: str = "", *, seq: int, stamp_ns: int) -> bytes:
    """An ``estop`` put: ``source`` (the sending node), ``reason`` (free text), both optional."""
    body: dict[str, Any] = {}
    if source:
        body["source"] = cut_text(source, MAX_ID_LEN)
    if reason:
        body["reason"] = cut_text(reason)
    return pack(body, seq=seq, stamp_ns=stamp_ns)


def encode_ctl_reply(reply: CtlReply, *, seq: int, stamp_ns: int) -> bytes:
    """A ``ctl`` reply payload (``error`` nil when empty, cut to the schema's string cap)."""
    body = {
        "ok": bool(reply.ok),
        "state": reply.state,
        "error": cut_text(reply.error) or None,
        "strategy": reply.strategy or None,
    }
    return pack(body, seq=seq, stamp_ns=stamp_ns)
