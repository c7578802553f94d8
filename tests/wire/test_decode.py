"""Decoders of schema v1: every kind of bad input gives a DecodeError with the right reason."""

from __future__ import annotations

import contextlib
import math
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lapctl.config import LapctlConfig
from lapctl.exceptions import DecodeError
from lapctl.messages import Keypoint, KeypointFrame, Target
from lapctl.wire import (
    CtlReply,
    RejectReason,
    WireDecodeError,
    WireLimits,
    decode_ctl_reply,
    decode_ctl_request,
    decode_deadman,
    decode_instruments,
    decode_joint_state,
    decode_joint_velocity,
    decode_keypoints,
    decode_status,
    decode_target,
    decode_wrench,
    encode_ctl_reply,
    encode_ctl_request,
    encode_deadman,
    encode_instruments,
    encode_joint_state,
    encode_joint_velocity,
    encode_keypoints,
    encode_status,
    encode_target,
    encode_wrench,
    unpack,
)
from lapctl.wire.limits import MAX_PAYLOAD_BYTES, MAX_POINTS

STAMP = 1_700_000_000_000_000_000
R = RejectReason


@pytest.fixture(scope="module")
def limits(cfg: LapctlConfig) -> WireLimits:
    return WireLimits.from_config(cfg)


def raw(**body: Any) -> bytes:
    msg: dict[str, Any] = {"v": 1, "seq": 3, "stamp_ns": STAMP}
    msg.update(body)
    return msgpack.packb({k: v for k, v in msg.items() if v is not _DROP})


_DROP = object()


def reason_of(fn: Any, payload: bytes, *args: Any) -> RejectReason:
    with pytest.raises(WireDecodeError) as ei:
        fn(payload, *args)
    assert isinstance(ei.value, DecodeError)
    assert str(ei.value).startswith(ei.value.reason.value + ":")
    return ei.value.reason


def js_body(limits: WireLimits, q: Any = None, qd: Any = None) -> dict[str, Any]:
    n = limits.n_joints
    q0 = [0.5 * (lo + hi) for lo, hi in zip(limits.q_min_rad, limits.q_max_rad, strict=True)]
    return {"q": q0 if q is None else q, "qd": [0.0] * n if qd is None else qd}


# --------------------------------------------------------------------------- round trips


def test_joint_state_round_trip(limits: WireLimits) -> None:
    q = np.array([0.1, -1.5, 1.5, -1.5, -1.5, 0.2])
    qd = np.array([0.01, -0.02, 0.0, 0.0, 0.3, -0.1])
    env = decode_joint_state(encode_joint_state(q, qd, seq=7, stamp_ns=STAMP), limits)
    assert (env.seq, env.stamp_ns) == (7, STAMP)
    np.testing.assert_array_equal(env.body.q_rad, q)
    np.testing.assert_array_equal(env.body.qd_rad_s, qd)


def test_keypoints_round_trip(limits: WireLimits) -> None:
    frame = KeypointFrame(STAMP - 40_000_000, (
        Keypoint("tool1", 640.5, 512.25, 0.08, 0.9), Keypoint("tool2", 10.0, 20.0, None, 0.5)))
    env = decode_keypoints(encode_keypoints(frame, seq=1, stamp_ns=STAMP), limits)
    assert env.body == frame


def test_instruments_target_deadman_round_trip(limits: WireLimits) -> None:
    tips = {"tool1": (0.1, -0.2, 0.3), "tool2": (0.0, 0.0, 0.5)}
    assert decode_instruments(encode_instruments(tips, seq=0, stamp_ns=STAMP), limits).body.tips \
        == tips
    t_base = Target("L1", p_in_base_m=(0.1, 0.2, 0.3), phase="work")
    assert decode_target(encode_target(t_base, seq=0, stamp_ns=STAMP), limits).body == t_base
    t_img = Target("L2", s_px=(700.0, -30.0), phase="transit")
    assert decode_target(encode_target(t_img, seq=0, stamp_ns=STAMP), limits).body == t_img
    assert decode_deadman(encode_deadman(True, seq=0, stamp_ns=STAMP), limits).body.held is True


def test_out_and_ctl_round_trip(limits: WireLimits) -> None:
    qd = np.array([0.1, -0.2, 0.3, 0.0, 0.0, -0.4])
    env = decode_joint_velocity(encode_joint_velocity(qd, STAMP + 50, seq=9, stamp_ns=STAMP),
                                limits)
    np.testing.assert_array_equal(env.body.qd_rad_s, qd)
    assert env.body.valid_until_ns == STAMP + 50
    req = decode_ctl_request(encode_ctl_request("set_strategy", "visionsafe", seq=0,
                                                stamp_ns=STAMP)).body
    assert (req.cmd, req.strategy) == ("set_strategy", "visionsafe")
    rep = CtlReply(False, "fault", "reset first", "classical")
    assert decode_ctl_reply(encode_ctl_reply(rep, seq=0, stamp_ns=STAMP)).body == rep
    st_ = decode_status(encode_status({"state": "idle", "strategy": "x", "counters": {"a": 1}},
                                      seq=0, stamp_ns=STAMP)).body
    assert st_["counters"] == {"a": 1}


# --------------------------------------------------------------------------- framing


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"\xc1", R.MALFORMED),                              # reserved msgpack byte
        (b"\x82\xa1v\x01", R.MALFORMED),                      # truncated map
        (msgpack.packb({"v": 1}) + b"\x00", R.MALFORMED),    # trailing bytes
        (msgpack.packb([1, 2, 3]), R.MALFORMED),              # not a map
        (msgpack.packb({1: 2}), R.MALFORMED),                 # non-string key
        (b"\x91" * 5000 + b"\x01", R.MALFORMED),              # nesting beyond the stack
        (b"", R.MALFORMED),
        (b"\x00" * (MAX_PAYLOAD_BYTES + 1), R.TOO_LARGE),
        (msgpack.packb({"v": 1, "x": list(range(1000))}), R.TOO_LARGE),
        (msgpack.packb({"v": 1, "x": "a" * 1000}), R.TOO_LARGE),
        (msgpack.packb({"seq": 1, "stamp_ns": 1}), R.SCHEMA),
        (msgpack.packb({"v": 2, "seq": 1, "stamp_ns": 1}), R.SCHEMA),
        (msgpack.packb({"v": True, "seq": 1, "stamp_ns": 1}), R.SCHEMA),
        (msgpack.packb({"v": 1, "stamp_ns": 1}), R.MISSING),
        (msgpack.packb({"v": 1, "seq": -1, "stamp_ns": 1}), R.RANGE),
        (msgpack.packb({"v": 1, "seq": 1.0, "stamp_ns": 1}), R.TYPE),
        (msgpack.packb({"v": 1, "seq": True, "stamp_ns": 1}), R.TYPE),
        (msgpack.packb({"v": 1, "seq": 1, "stamp_ns": 2**63}), R.RANGE),
    ],
)
def test_framing_errors(payload: bytes, reason: RejectReason) -> None:
    assert reason_of(unpack, payload) is reason


# --------------------------------------------------------------------------- joint state


@pytest.mark.parametrize(
    ("mutate", "reason"),
    [
        (lambda b: b.update(q=b["q"][:-1]), R.COUNT),
        (lambda b: b.update(qd=b["qd"] + [0.0]), R.COUNT),
        (lambda b: b["q"].__setitem__(2, math.nan), R.NON_FINITE),
        (lambda b: b["qd"].__setitem__(0, math.inf), R.NON_FINITE),
        (lambda b: b["q"].__setitem__(1, -math.inf), R.NON_FINITE),
        (lambda b: b["q"].__setitem__(0, "0.1"), R.TYPE),
        (lambda b: b["q"].__setitem__(0, True), R.TYPE),
        (lambda b: b["q"].__setitem__(0, None), R.TYPE),
        (lambda b: b.update(q={"a": 1}), R.TYPE),
        (lambda b: b.update(q=3.0), R.TYPE),
        (lambda b: b["q"].__setitem__(0, 50.0), R.RANGE),
        (lambda b: b["q"].__setitem__(0, 2**60), R.RANGE),
        (lambda b: b["qd"].__setitem__(3, 1e6), R.RANGE),
        (lambda b: b.pop("q"), R.MISSING),
        (lambda b: b.pop("qd"), R.MISSING),
        (lambda b: b.update(q=[0.0] * 300), R.TOO_LARGE),
    ],
)
def test_joint_state_refused(limits: WireLimits, mutate: Any, reason: RejectReason) -> None:
    body = js_body(limits)
    mutate(body)
    assert reason_of(decode_joint_state, raw(**body), limits) is reason


def test_joint_state_slightly_beyond_soft_limits_accepted(limits: WireLimits) -> None:
    body = js_body(limits)
    body["q"][0] = limits.q_max_rad[0] + 0.1
    env = decode_joint_state(raw(**body), limits)
    assert env.body.q_rad[0] == pytest.approx(limits.q_max_rad[0] + 0.1)


# --------------------------------------------------------------------------- keypoints


def kp(**over: Any) -> dict[str, Any]:
    p = {"id": "tool1", "u": 600.0, "v": 500.0, "depth_m": 0.08, "conf": 0.9}
    p.update(over)
    return p


@pytest.mark.parametrize(
    ("points", "reason"),
    [
        ([kp(u=math.nan)], R.NON_FINITE),
        ([kp(conf=1.5)], R.RANGE),
        ([kp(conf=-0.1)], R.RANGE),
        ([kp(depth_m=math.inf)], R.NON_FINITE),
        ([kp(id="")], R.RANGE),
        ([kp(id="x" * 65)], R.RANGE),
        ([kp(id=5)], R.TYPE),
        ([kp(), kp(u=10.0)], R.RANGE),                   # duplicate id
        ([[600.0, 500.0]], R.TYPE),                       # a point that is not a map
        ([{k: v for k, v in kp().items() if k != "u"}], R.MISSING),
        ([kp(id=f"t{i}") for i in range(MAX_POINTS + 1)], R.TOO_LARGE),
    ],
)
def test_keypoints_refused(limits: WireLimits, points: list[Any], reason: RejectReason) -> None:
    payload = raw(frame_stamp_ns=STAMP, points=points)
    assert reason_of(decode_keypoints, payload, limits) is reason


def test_keypoints_partial_frame(limits: WireLimits) -> None:
    """A point outside the undistorted field or the depth range is dropped and named; the others
    are kept."""
    w = limits.width_px
    pts = [kp(id="a", u=-0.5 * w - 1.0), kp(id="b", u=700.0, v=400.0), kp(id="c", v=5000.0),
           kp(id="d", depth_m=0.0), kp(id="e", depth_m=None, u=10.0)]
    env = decode_keypoints(raw(frame_stamp_ns=STAMP, points=pts), limits)
    assert [(k.id, k.u_px, k.v_px) for k in env.body.points] == [("b", 700.0, 400.0), ("e", 10.0, 500.0)]
    assert env.body.dropped == (("a", "outside_image"), ("c", "outside_image"), ("d", "depth_range"))


def test_keypoints_frame_fields(limits: WireLimits) -> None:
    assert reason_of(decode_keypoints, raw(points=[]), limits) is R.MISSING
    assert reason_of(decode_keypoints, raw(frame_stamp_ns=-5, points=[]), limits) is R.RANGE
    assert reason_of(decode_keypoints, raw(frame_stamp_ns=STAMP, points={}), limits) is R.TYPE
    no_depth = {k: v for k, v in kp().items() if k != "depth_m"}
    env = decode_keypoints(raw(frame_stamp_ns=STAMP, points=[no_depth, kp(id="b", depth_m=None)]),
                           limits)
    assert [p.depth_m for p in env.body.points] == [None, None]
    assert decode_keypoints(raw(frame_stamp_ns=STAMP, points=[]), limits).body.points == ()


# --------------------------------------------------------------------------- others


def test_instruments_refused(limits: WireLimits) -> None:
    bad = [
        ([{"id": "a", "p": [0.0, 0.0]}], R.COUNT),
        ([{"id": "a", "p": [0.0, 0.0, 100.0]}], R.RANGE),
        ([{"id": "a", "p": [0.0, math.nan, 0.0]}], R.NON_FINITE),
        ([{"id": "a", "p": [0, 0, 0]}, {"id": "a", "p": [0, 0, 0]}], R.RANGE),
        ([{"p": [0, 0, 0]}], R.MISSING),
        ([{"id": f"t{i}", "p": [0, 0, 0]} for i in range(17)], R.TOO_LARGE),
    ]
    for tips, reason in bad:
        assert reason_of(decode_instruments, raw(tips=tips), limits) is reason, tips


def test_target_refused(limits: WireLimits) -> None:
    bad = [
        ({"id": "L1", "phase": "work"}, R.MISSING),
        ({"id": "L1", "phase": "work", "p": [0, 0, 0.1], "uv": [1.0, 2.0]}, R.TYPE),
        ({"id": "L1", "phase": "resting", "p": [0, 0, 0.1]}, R.RANGE),
        ({"id": "L1", "p": [0, 0, 0.1]}, R.MISSING),
        ({"phase": "work", "p": [0, 0, 0.1]}, R.MISSING),
        ({"id": "L1", "phase": "work", "uv": [1e9, 0.0]}, R.RANGE),
        ({"id": "L1", "phase": "work", "uv": [math.nan, 0.0]}, R.NON_FINITE),
        ({"id": "L1", "phase": "work", "uv": [1.0]}, R.COUNT),
    ]
    for body, reason in bad:
        assert reason_of(decode_target, raw(**body), limits) is reason, body


def test_deadman_and_ctl_refused(limits: WireLimits) -> None:
    assert reason_of(decode_deadman, raw(held=1), limits) is R.TYPE
    assert reason_of(decode_deadman, raw(), limits) is R.MISSING
    assert reason_of(decode_ctl_request, raw(cmd="launch")) is R.RANGE
    assert reason_of(decode_ctl_request, raw(cmd="set_strategy")) is R.MISSING
    assert reason_of(decode_ctl_request, raw(cmd=3)) is R.TYPE
    assert decode_ctl_request(raw(cmd="strategy")).body.strategy is None
    assert reason_of(decode_ctl_reply, raw(ok="yes", state="idle")) is R.TYPE


def test_wrench_round_trip_and_refusals(limits: WireLimits) -> None:
    env = decode_wrench(encode_wrench([0.25, -0.5, 3], seq=7, stamp_ns=STAMP), limits)
    assert (env.seq, env.stamp_ns) == (7, STAMP)
    assert env.body.force_n == (0.25, -0.5, 3.0) and env.body.torque_nm is None
    w = decode_wrench(encode_wrench([0, 0, 1], [0.01, 0.02, -0.03], seq=8, stamp_ns=STAMP), limits)
    assert w.body.torque_nm == (0.01, 0.02, -0.03)
    assert decode_wrench(raw(force=[0, 0, 0], torque=None), limits).body.torque_nm is None
    bad = [
        ({}, R.MISSING),
        ({"force": [0.0, 0.0]}, R.COUNT),
        ({"force": [0.0, math.nan, 0.0]}, R.NON_FINITE),
        ({"force": [0.0, math.inf, 0.0]}, R.NON_FINITE),
        ({"force": [0.0, 0.0, 1001.0]}, R.RANGE),
        ({"force": [True, 0.0, 0.0]}, R.TYPE),
        ({"force": "1,2,3"}, R.TYPE),
        ({"force": [0, 0, 0], "torque": [0.0, 101.0, 0.0]}, R.RANGE),
        ({"force": [0, 0, 0], "torque": [0.0, 0.0]}, R.COUNT),
    ]
    for body, reason in bad:
        assert reason_of(decode_wrench, raw(**body), limits) is reason, body


def test_joint_velocity_beyond_limits_refused(limits: WireLimits) -> None:
    qd = [0.0] * limits.n_joints
    qd[1] = limits.qd_max_rad_s[1] * 1.01
    assert reason_of(decode_joint_velocity, raw(qd=qd, valid_until_ns=STAMP), limits) is R.RANGE
    assert reason_of(decode_joint_velocity, raw(qd=[0.0] * limits.n_joints), limits) is R.MISSING


# --------------------------------------------------------------------------- properties

_leaf = (st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats()
         | st.text(max_size=8))
_values = st.recursive(_leaf, lambda c: st.lists(c, max_size=8)
                       | st.dictionaries(st.text(max_size=6), c, max_size=6), max_leaves=30)
_field_names = st.sampled_from(["v", "seq", "stamp_ns", "q", "qd", "points", "frame_stamp_ns",
                                "tips", "id", "p", "uv", "phase", "held", "cmd", "strategy"])


@settings(max_examples=150, deadline=None)
@given(payload=st.binary(max_size=300))
def test_random_bytes_only_raise_decode_errors(limits: WireLimits, payload: bytes) -> None:
    for fn in (decode_joint_state, decode_keypoints, decode_instruments, decode_target,
               decode_deadman, decode_joint_velocity, decode_wrench):
        with contextlib.suppress(WireDecodeError):
            fn(payload, limits)


@settings(max_examples=150, deadline=None)
@given(body=st.dictionaries(_field_names, _values, max_size=8))
def test_random_maps_decode_to_valid_values_or_raise(limits: WireLimits,
                                                     body: dict[str, Any]) -> None:
    body.setdefault("v", 1)
    body.setdefault("seq", 0)
    body.setdefault("stamp_ns", STAMP)
    payload = msgpack.packb(body)
    try:
        env = decode_joint_state(payload, limits)
    except WireDecodeError:
        return
    q, qd = env.body.q_rad, env.body.qd_rad_s
    assert q.shape == qd.shape == (limits.n_joints,)
    assert np.isfinite(q).all() and np.isfinite(qd).all()
