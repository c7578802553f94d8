"""Golden tests of the ROS 2 wire formats, against independent references.

- CDR: rosbags (what the adapter uses) and pycdr2 (Cyclone DDS's IDL serializer, a separate
  implementation) give the same bytes for every message the adapter and the fake speak, and
  each decodes the other's.
- Type hashes: the RIHS01 values published by ROS 2 itself (``ros2 topic info -v`` output and
  rmw_zenoh's design document), not recomputed here.
- The rmw_zenoh attachment, byte for byte as rmw_zenoh's design document lays it out; keys and
  liveliness tokens as in its examples.
"""

# No `from __future__ import annotations`: pycdr2 reads the field types at class creation.
import struct
from dataclasses import dataclass

import numpy as np
import pytest
from pycdr2 import IdlStruct
from pycdr2.types import float64, int32, sequence, uint8, uint32

from hw_adapters.ros2.cdr import (
    EMPTY,
    HUMBLE_HASH,
    JOINT_STATE,
    OPERATING_STATE,
    POSE_STAMPED,
    STRING,
    STRING_STAMPED,
    CdrError,
    RosTypes,
    dds_type_name,
)
from hw_adapters.ros2.transport import (
    ATTACHMENT_LEN,
    AttachmentError,
    QoS,
    TopicLayout,
    decode_attachment,
    encode_attachment,
    entity_token,
    parse_token,
)

# --------------------------------------------------------------------------- pycdr2 types
# Written from the .msg definitions (sensor_msgs, geometry_msgs, std_msgs, crtk_msgs), as the
# ROS IDL generator maps them: string -> str, float64[] -> sequence[float64], bool -> bool.


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    header: Header
    name: sequence[str]
    position: sequence[float64]
    velocity: sequence[float64]
    effort: sequence[float64]


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64
    y: float64
    z: float64
    w: float64


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point
    orientation: Quaternion


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header
    pose: Pose


@dataclass
class OperatingState(IdlStruct, typename="crtk_msgs::msg::dds_::OperatingState_"):
    header: Header
    state: str
    is_homed: bool
    is_busy: bool


@dataclass
class StringStamped(IdlStruct, typename="crtk_msgs::msg::dds_::StringStamped_"):
    header: Header
    string: str


@dataclass
class String(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    data: str


@dataclass
class Empty(IdlStruct, typename="std_msgs::msg::dds_::Empty_"):
    # An empty ROS message becomes a struct with this one member in the IDL.
    structure_needs_at_least_one_member: uint8


STAMP_NS = 1_766_400_000_123_456_789
SEC, NSEC = divmod(STAMP_NS, 1_000_000_000)


@pytest.fixture(scope="module")
def types() -> RosTypes:
    return RosTypes("jazzy")


def _header(frame: str = "") -> Header:
    return Header(Time(SEC, NSEC), frame)


def test_joint_state_bytes_agree(types: RosTypes) -> None:
    names = ["yaw", "pitch", "insertion", "roll"]
    q = [0.1, -0.25, 0.12, 1e-9]
    qd = [0.0, 0.5, -0.01, 3.0]
    ours = types.joint_state(names, q, qd, stamp_ns=STAMP_NS, frame_id="ECM")
    theirs = JointState(_header("ECM"), names, q, qd, []).serialize()
    assert ours == theirs
    assert ours[:4] == b"\x00\x01\x00\x00"  # CDR little endian encapsulation
    back = types.decode_joint_state(theirs)
    assert back.names == tuple(names) and back.stamp_ns == STAMP_NS
    assert back.position.tolist() == q and back.velocity.tolist() == qd
    assert JointState.deserialize(ours) == JointState(_header("ECM"), names, q, qd, [])


def test_pose_operating_state_and_strings_agree(types: RosTypes) -> None:
    p, quat = [0.01, -0.02, 0.18], [0.0, 0.0, 0.3826834, 0.9238795]
    cases = [
        (types.pose_stamped(p, quat, stamp_ns=STAMP_NS, frame_id="PSM1_base"),
         PoseStamped(_header("PSM1_base"), Pose(Point(*p), Quaternion(*quat)))),
        (types.operating_state("ENABLED", True, False, stamp_ns=STAMP_NS),
         OperatingState(_header(), "ENABLED", True, False)),
        (types.string_stamped("home", stamp_ns=STAMP_NS), StringStamped(_header(), "home")),
        (types.string("ECM: PID tracking error"), String("ECM: PID tracking error")),
        (types.empty(), Empty(0)),
    ]
    for ours, ref in cases:
        assert ours == ref.serialize(), type(ref).__name__
        assert type(ref).deserialize(ours) == ref
    pose = types.decode_pose(cases[0][1].serialize())
    assert pose.frame_id == "PSM1_base" and pose.p_m.tolist() == p
    op = types.decode_operating_state(cases[1][1].serialize())
    assert (op.state, op.is_homed, op.is_busy, op.stamp_ns) == ("ENABLED", True, False, STAMP_NS)
    assert types.decode_string_stamped(cases[2][1].serialize()) == (STAMP_NS, "home")


#: Published RIHS01 values (REP-2011): String, Empty and AddTwoInts' String from rmw_zenoh
#: docs/design.md and ROS 2 test suites; JointState from `ros2 topic info -v` output (Jazzy);
#: PoseStamped and TFMessage from published rmw_zenoh keys and type tables.
PUBLISHED = {
    STRING: "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    EMPTY: "RIHS01_20b625256f32d5dbc0d04fee44f43c41e51c70d3502f84b4a08e7a9c26a96312",
    JOINT_STATE: "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
    POSE_STAMPED: "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    "tf2_msgs/msg/TFMessage":
        "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
}


@pytest.mark.parametrize("distro", ["jazzy", "kilted"])
def test_type_hashes_match_the_published_values(distro: str) -> None:
    t = RosTypes(distro)
    for name, want in PUBLISHED.items():
        assert t.type_hash(name) == want, name
    # The vendored crtk_msgs hash (unpublished: take the target's from `ros2 topic info -v`).
    assert t.type_hash(OPERATING_STATE).startswith("RIHS01_")
    assert len(t.type_hash(STRING_STAMPED)) == len("RIHS01_") + 64


def test_humble_keys_carry_the_placeholder() -> None:
    t = RosTypes("humble")
    assert t.type_hash(JOINT_STATE) == HUMBLE_HASH == "TypeHashNotSupported"
    lay = TopicLayout("rmw_zenoh", t, domain_id=3)
    assert lay.key("/ECM/measured_js", JOINT_STATE) == (
        "3/ECM/measured_js/sensor_msgs::msg::dds_::JointState_/TypeHashNotSupported")


def test_keys_of_both_profiles(types: RosTypes) -> None:
    assert TopicLayout("bridge", types).key("/ECM/measured_js", JOINT_STATE) == "ECM/measured_js"
    assert TopicLayout("bridge", types, namespace="/lab1").key(
        "/ECM/measured_js", JOINT_STATE) == "lab1/ECM/measured_js"
    assert TopicLayout("rmw_zenoh", types).key("/ECM/measured_js", JOINT_STATE) == (
        "0/ECM/measured_js/sensor_msgs::msg::dds_::JointState_/"
        "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e")
    # rmw_zenoh docs/design.md: `0/chatter/std_msgs::msg::dds_::String_/RIHS01_df66...`.
    assert TopicLayout("rmw_zenoh", types).key("/chatter", STRING) == (
        "0/chatter/std_msgs::msg::dds_::String_/"
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18")
    assert dds_type_name(OPERATING_STATE) == "crtk_msgs::msg::dds_::OperatingState_"


def test_liveliness_tokens_as_rmw_zenoh_writes_them(types: RosTypes) -> None:
    # rmw_zenoh docs/design.md, the listener's subscription on chatter (domain 2).
    want = ("@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/"
            "std_msgs::msg::dds_::String_/"
            "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,10:,:,:,,")
    got = entity_token(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, 10, "MS", "/", "/", "listener",
                       "/chatter", dds_type_name(STRING), types.type_hash(STRING),
                       QoS(reliable=True, latched=False, depth=10))
    assert got == want
    # The talker's publisher: depth 7.
    assert QoS(depth=7).keyexpr() == "::,7:,:,:,,"
    # Latched, depth 1; best effort.
    assert QoS(latched=True, depth=1).keyexpr() == ":1:,1:,:,:,,"
    assert QoS(reliable=False, depth=42).keyexpr() == "2::,:,:,:,,"
    ent = parse_token(got)
    assert ent is not None and (ent.kind, ent.topic, ent.dds_type) == (
        "MS", "/chatter", "std_msgs::msg::dds_::String_")
    assert parse_token("@ros2_lv/2/aac3/0/0/NN/%/%/listener") is None


def test_attachment_byte_for_byte() -> None:
    gid = bytes(range(0xA0, 0xB0))
    seq, stamp = 42, STAMP_NS
    raw = encode_attachment(seq, stamp, gid)
    # rmw_zenoh docs/design.md: int64 seq LE, int64 ns LE, 1 byte GID length (16), 16 bytes.
    assert raw == struct.pack("<qqB", seq, stamp, 16) + gid
    assert len(raw) == ATTACHMENT_LEN == 33
    back = decode_attachment(raw)
    assert (back.seq, back.stamp_ns, back.gid) == (seq, stamp, gid)
    for bad in (None, b"", raw[:20], struct.pack("<qqB", 1, 2, 8) + gid[:8]):
        with pytest.raises(AttachmentError):
            decode_attachment(bad)
    with pytest.raises(ValueError):
        encode_attachment(1, 2, b"short")


def test_malformed_cdr_is_an_error_not_a_crash(types: RosTypes) -> None:
    good = types.joint_state(["a"], [1.0], [0.0], stamp_ns=STAMP_NS)
    rng = np.random.default_rng(0)
    bad = [b"", b"\x00", b"\x07\x07\x00\x00" + good[4:], good[:-9], good[:12],
           good[:4] + b"\xff" * 40]
    bad += [bytes(rng.integers(0, 256, size=int(rng.integers(0, 80)), dtype=np.uint8))
            for _ in range(200)]
    for raw in bad:
        try:
            types.decode_joint_state(raw)
        except CdrError:
            continue
    # A JointState whose arrays disagree with its names, or with NaN, is refused too.
    with pytest.raises(CdrError, match="2 names but 1 positions"):
        types.decode_joint_state(JointState(_header(), ["a", "b"], [1.0], [], []).serialize())
    with pytest.raises(CdrError, match="non-finite"):
        types.decode_joint_state(JointState(_header(), ["a"], [float("nan")], [], []).serialize())
