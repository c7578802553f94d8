"""ROS 2 messages as CDR bytes, through rosbags (no hand-packed layout anywhere).

The standard messages (``sensor_msgs``, ``geometry_msgs``, ``std_msgs``) come from rosbags' type
store of the configured distro; the crtk_msgs definitions are vendored in ``msg/`` (MIT) and
registered here. Payloads carry the 4-byte CDR encapsulation header (little endian: ``00 01 00
00``), as both zenoh-bridge-ros2dds and rmw_zenoh put them on the wire. Stamps are
``builtin_interfaces/Time`` (int32 s, uint32 ns) on the sender's clock [ns since the epoch].
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any, Literal

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

Distro = Literal["humble", "jazzy", "kilted"]
DISTROS: tuple[str, ...] = ("humble", "jazzy", "kilted")
_STORES = {"humble": Stores.ROS2_HUMBLE, "jazzy": Stores.ROS2_JAZZY, "kilted": Stores.ROS2_KILTED}
#: What third-party rmw_zenoh clients put in the key where Jazzy and later put the RIHS01 hash
#: (Humble has no type hashes; not confirmed in rmw_zenoh's own humble branch, docs/ros2.md).
HUMBLE_HASH = "TypeHashNotSupported"
MSG_DIR = Path(__file__).resolve().parent / "msg"
VENDORED = ("crtk_msgs/msg/OperatingState", "crtk_msgs/msg/StringStamped")

JOINT_STATE = "sensor_msgs/msg/JointState"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
OPERATING_STATE = "crtk_msgs/msg/OperatingState"
STRING_STAMPED = "crtk_msgs/msg/StringStamped"
STRING = "std_msgs/msg/String"
EMPTY = "std_msgs/msg/Empty"

_NS = 1_000_000_000
_INT32_MAX = 2**31 - 1


class CdrError(ValueError):
    """A payload that is not a CDR message of the expected type (the reason in the text)."""


def dds_type_name(typename: str) -> str:
    """``pkg/msg/Name`` -> ``pkg::msg::dds_::Name_`` (the DDS name rmw_zenoh puts in keys)."""
    pkg, kind, name = typename.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


@dataclass(frozen=True)
class JointStateMsg:
    """A decoded ``sensor_msgs/JointState``: stamp [ns], names, and arrays (k,) [rad or m, /s]."""

    stamp_ns: int
    frame_id: str
    names: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray


@dataclass(frozen=True)
class PoseMsg:
    """A decoded ``geometry_msgs/PoseStamped``: stamp [ns], frame, position (3,) [m], quaternion
    (x, y, z, w)."""

    stamp_ns: int
    frame_id: str
    p_m: np.ndarray
    q_xyzw: np.ndarray


@dataclass(frozen=True)
class OperatingStateMsg:
    """A decoded ``crtk_msgs/OperatingState``."""

    stamp_ns: int
    state: str
    is_homed: bool
    is_busy: bool

    def describe(self) -> str:
        """``ENABLED, homed, busy`` style text for errors."""
        return (f"{self.state or '(empty)'}, {'homed' if self.is_homed else 'not homed'}, "
                f"{'busy' if self.is_busy else 'not busy'}")


class RosTypes:
    """Encoders and decoders of the messages the dVRK speaks, for one ROS 2 distro."""

    def __init__(self, distro: str) -> None:
        if distro not in _STORES:
            raise ValueError(f"unknown ROS 2 distro {distro!r}; one of {', '.join(DISTROS)}")
        self.distro = distro
        self.store = _typestore(distro)
        t = self.store.types
        self._Time = t["builtin_interfaces/msg/Time"]
        self._Header = t["std_msgs/msg/Header"]
        self._JointState = t[JOINT_STATE]
        self._PoseStamped = t[POSE_STAMPED]
        self._Pose = t["geometry_msgs/msg/Pose"]
        self._Point = t["geometry_msgs/msg/Point"]
        self._Quaternion = t["geometry_msgs/msg/Quaternion"]
        self._OperatingState = t[OPERATING_STATE]
        self._StringStamped = t[STRING_STAMPED]
        self._String = t[STRING]
        self._Empty = t[EMPTY]

    # ------------------------------------------------------------------ names and hashes

    def type_hash(self, typename: str) -> str:
        """The hash rmw_zenoh puts in the key: RIHS01 (REP-2011) from Iron on, the Humble
        placeholder :data:`HUMBLE_HASH` on Humble."""
        if self.distro == "humble":
            return HUMBLE_HASH
        return str(self.store.hash_rihs01(typename))

    # ------------------------------------------------------------------ generic

    def encode(self, msg: Any, typename: str) -> bytes:
        """CDR bytes (with the encapsulation header) of a rosbags message object."""
        return bytes(self.store.serialize_cdr(msg, typename))

    def decode(self, data: bytes | bytearray | memoryview, typename: str) -> Any:
        """The rosbags message object of ``data``; :class:`CdrError` when it is not one."""
        raw = bytes(data)
        if len(raw) < 4 or raw[0] != 0 or raw[1] not in (0, 1):
            raise CdrError(f"{typename}: no CDR encapsulation header "
                           f"({raw[:4].hex() or 'empty payload'})")
        try:
            return self.store.deserialize_cdr(raw, typename)
        except Exception as e:  # rosbags raises struct, index, unicode and assertion errors
            raise CdrError(f"{typename}: malformed CDR ({type(e).__name__}: {e})") from e

    # ------------------------------------------------------------------ constructors

    def header(self, stamp_ns: int, frame_id: str = "") -> Any:
        """``std_msgs/Header`` at ``stamp_ns`` [ns since the epoch]."""
        sec, nsec = divmod(int(stamp_ns), _NS)
        return self._Header(stamp=self._Time(sec=min(sec, _INT32_MAX), nanosec=nsec),
                            frame_id=frame_id)

    def joint_state(self, names: Sequence[str], position: Sequence[float] | np.ndarray,
                    velocity: Sequence[float] | np.ndarray | None = None, *, stamp_ns: int,
                    frame_id: str = "") -> bytes:
        """``sensor_msgs/JointState`` CDR (no effort)."""
        msg = self._JointState(
            header=self.header(stamp_ns, frame_id), name=list(names),
            position=np.asarray(position, dtype=np.float64),
            velocity=np.asarray([] if velocity is None else velocity, dtype=np.float64),
            effort=np.zeros(0, dtype=np.float64))
        return self.encode(msg, JOINT_STATE)

    def pose_stamped(self, p_m: Sequence[float] | np.ndarray,
                     q_xyzw: Sequence[float] | np.ndarray, *, stamp_ns: int,
                     frame_id: str) -> bytes:
        """``geometry_msgs/PoseStamped`` CDR: position [m] and unit quaternion (x, y, z, w)."""
        p = [float(x) for x in p_m]
        q = [float(x) for x in q_xyzw]
        pose = self._Pose(position=self._Point(x=p[0], y=p[1], z=p[2]),
                          orientation=self._Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))
        return self.encode(self._PoseStamped(header=self.header(stamp_ns, frame_id), pose=pose),
                           POSE_STAMPED)

    def operating_state(self, state: str, is_homed: bool, is_busy: bool, *,
                        stamp_ns: int) -> bytes:
        """``crtk_msgs/OperatingState`` CDR."""
        return self.encode(self._OperatingState(header=self.header(stamp_ns), state=state,
                                                is_homed=bool(is_homed), is_busy=bool(is_busy)),
                           OPERATING_STATE)

    def string_stamped(self, text: str, *, stamp_ns: int) -> bytes:
        """``crtk_msgs/StringStamped`` CDR (``state_command``)."""
        return self.encode(self._StringStamped(header=self.header(stamp_ns), string=text),
                           STRING_STAMPED)

    def string(self, text: str) -> bytes:
        """``std_msgs/String`` CDR (``error``, ``warning``)."""
        return self.encode(self._String(data=text), STRING)

    def empty(self) -> bytes:
        """``std_msgs/Empty`` CDR (``hold``)."""
        return self.encode(self._Empty(), EMPTY)

    # ------------------------------------------------------------------ decoders

    def decode_joint_state(self, data: bytes | bytearray | memoryview) -> JointStateMsg:
        """A JointState; :class:`CdrError` when malformed, non-finite or inconsistent."""
        m = self.decode(data, JOINT_STATE)
        names = tuple(str(n) for n in m.name)
        pos = np.asarray(m.position, dtype=float)
        vel = np.asarray(m.velocity, dtype=float)
        if pos.shape != (len(names),):
            raise CdrError(f"JointState: {len(names)} names but {pos.shape[0]} positions")
        if vel.size and vel.shape != pos.shape:
            raise CdrError(f"JointState: {pos.shape[0]} positions but {vel.shape[0]} velocities")
        if not (np.isfinite(pos).all() and np.isfinite(vel).all()):
            raise CdrError("JointState: non-finite position or velocity")
        return JointStateMsg(_stamp(m.header), str(m.header.frame_id), names, pos, vel)

    def decode_pose(self, data: bytes | bytearray | memoryview) -> PoseMsg:
        """A PoseStamped; :class:`CdrError` when malformed or non-finite."""
        m = self.decode(data, POSE_STAMPED)
        pp, qq = m.pose.position, m.pose.orientation
        p = np.array([pp.x, pp.y, pp.z], dtype=float)
        q = np.array([qq.x, qq.y, qq.z, qq.w], dtype=float)
        if not (np.isfinite(p).all() and np.isfinite(q).all()):
            raise CdrError("PoseStamped: non-finite position or orientation")
        return PoseMsg(_stamp(m.header), str(m.header.frame_id), p, q)

    def decode_operating_state(self, data: bytes | bytearray | memoryview) -> OperatingStateMsg:
        """An OperatingState."""
        m = self.decode(data, OPERATING_STATE)
        return OperatingStateMsg(_stamp(m.header), str(m.state), bool(m.is_homed),
                                 bool(m.is_busy))

    def decode_string_stamped(self, data: bytes | bytearray | memoryview) -> tuple[int, str]:
        """``(stamp_ns, text)`` of a StringStamped."""
        m = self.decode(data, STRING_STAMPED)
        return _stamp(m.header), str(m.string)

    def decode_string(self, data: bytes | bytearray | memoryview) -> str:
        """The text of a std_msgs/String."""
        return str(self.decode(data, STRING).data)

    def decode_empty(self, data: bytes | bytearray | memoryview) -> None:
        """Checks a std_msgs/Empty."""
        self.decode(data, EMPTY)


def _stamp(header: Any) -> int:
    sec, nsec = int(header.stamp.sec), int(header.stamp.nanosec)
    if nsec >= _NS or sec < 0:
        raise CdrError(f"header stamp {sec} s {nsec} ns is not a time")
    return sec * _NS + nsec


@cache
def _typestore(distro: str) -> Any:
    store = get_typestore(_STORES[distro])
    defs: dict[str, Any] = {}
    for name in VENDORED:
        text = (MSG_DIR / f"{name.rsplit('/', 1)[1]}.msg").read_text(encoding="utf-8")
        defs.update(get_types_from_msg(text, name))
    store.register(defs)
    return store


__all__ = [
    "DISTROS", "EMPTY", "HUMBLE_HASH", "JOINT_STATE", "OPERATING_STATE", "POSE_STAMPED",
    "STRING", "STRING_STAMPED", "CdrError", "Distro", "JointStateMsg", "OperatingStateMsg",
    "PoseMsg", "RosTypes", "dds_type_name",
]
