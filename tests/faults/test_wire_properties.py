"""Property-based tests of the wire decoders (lapctl/wire) and the daemon's input mailbox.

- any bytes, mutated valid messages and random msgpack maps into every decoder: a value that
  satisfies the schema's invariants (finite, sizes, ranges, joint count) or a
  :class:`lapctl.exceptions.DecodeError` whose reason prefixes its message, never another
  exception;
- valid values round-trip through the encoders and decoders unchanged;
- :class:`lapctl.spine.mailbox.Mailbox` never raises, accounts for every message exactly once,
  and what it accepts is neither stale nor in the future.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from lapctl.config import STRATEGIES, LapctlConfig
from lapctl.exceptions import DecodeError
from lapctl.messages import Keypoint, KeypointFrame, Target
from lapctl.spine.mailbox import Mailbox
from lapctl.wire import (
    CTL_COMMANDS,
    CtlReply,
    Envelope,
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
    encode_ctl_reply,
    encode_ctl_request,
    encode_deadman,
    encode_instruments,
    encode_joint_state,
    encode_joint_velocity,
    encode_keypoints,
    encode_status,
    encode_target,
    parse_joint_state,
)
from lapctl.wire.decode import keypoint_field
from lapctl.wire.limits import INT63_MAX, MAX_ID_LEN, MAX_POINTS, MAX_TIPS, UINT64_MAX

SETTINGS = settings(max_examples=200, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


@pytest.fixture(scope="module")
def limits(cfg: LapctlConfig) -> WireLimits:
    return WireLimits.from_config(cfg)


# --------------------------------------------------------------------------- invariants


def _finite(*xs: float) -> bool:
    return all(type(x) is float and math.isfinite(x) for x in xs)


def _check_envelope(env: Envelope[Any]) -> None:
    assert type(env.seq) is int and 0 <= env.seq <= UINT64_MAX
    assert type(env.stamp_ns) is int and 0 <= env.stamp_ns <= INT63_MAX


def _check_joint_state(env: Envelope[Any], L: WireLimits) -> None:
    q, qd = env.body.q_rad, env.body.qd_rad_s
    assert q.dtype == qd.dtype == np.float64 and q.shape == qd.shape == (L.n_joints,)
    assert np.isfinite(q).all() and np.isfinite(qd).all()
    lo = np.asarray(L.q_min_rad) - L.q_tolerance_rad
    hi = np.asarray(L.q_max_rad) + L.q_tolerance_rad
    assert np.all((lo <= q) & (q <= hi))
    assert np.all(np.abs(qd) <= L.measured_qd_factor * np.asarray(L.qd_max_rad_s))


def _check_keypoints(env: Envelope[Any], L: WireLimits) -> None:
    fr = env.body
    assert type(fr.frame_stamp_ns) is int and 0 <= fr.frame_stamp_ns <= INT63_MAX
    assert len(fr.points) <= MAX_POINTS
    ids = [p.id for p in fr.points]
    assert len(set(ids)) == len(ids)
    u_lo, v_lo, u_hi, v_hi = keypoint_field(L)
    for p in fr.points:
        assert type(p.id) is str and 0 < len(p.id) <= MAX_ID_LEN
        assert _finite(p.u_px, p.v_px, p.conf)
        assert u_lo <= p.u_px <= u_hi and v_lo <= p.v_px <= v_hi
        assert 0.0 <= p.conf <= 1.0
        assert p.depth_m is None or (_finite(p.depth_m)
                                     and L.min_depth_m <= p.depth_m <= L.max_depth_m)


def _check_instruments(env: Envelope[Any], L: WireLimits) -> None:
    tips = env.body.tips
    assert len(tips) <= MAX_TIPS
    for tid, p in tips.items():
        assert type(tid) is str and 0 < len(tid) <= MAX_ID_LEN
        assert len(p) == 3 and _finite(*p) and max(abs(c) for c in p) <= L.position_abs_max_m


def _check_target(env: Envelope[Any], L: WireLimits) -> None:
    t = env.body
    assert type(t.id) is str and 0 < len(t.id) <= MAX_ID_LEN
    assert t.phase in ("transit", "work")
    assert (t.p_in_base_m is None) != (t.s_px is None)
    if t.p_in_base_m is not None:
        assert _finite(*t.p_in_base_m)
        assert max(abs(c) for c in t.p_in_base_m) <= L.position_abs_max_m
    else:
        assert t.s_px is not None and len(t.s_px) == 2 and _finite(*t.s_px)


def _check_deadman(env: Envelope[Any], L: WireLimits) -> None:
    assert type(env.body.held) is bool


def _check_joint_velocity(env: Envelope[Any], L: WireLimits) -> None:
    qd = env.body.qd_rad_s
    assert qd.shape == (L.n_joints,) and np.isfinite(qd).all()
    assert np.all(np.abs(qd) <= np.asarray(L.qd_max_rad_s) * (1 + 1e-9))
    assert type(env.body.valid_until_ns) is int and 0 <= env.body.valid_until_ns <= INT63_MAX


def _check_ctl_request(env: Envelope[Any], L: WireLimits) -> None:
    r = env.body
    assert r.cmd in CTL_COMMANDS
    assert r.strategy is None or (type(r.strategy) is str and 0 < len(r.strategy) <= MAX_ID_LEN)
    assert r.cmd != "set_strategy" or r.strategy is not None


def _check_ctl_reply(env: Envelope[Any], L: WireLimits) -> None:
    r = env.body
    assert type(r.ok) is bool and type(r.state) is str and type(r.error) is str


def _check_status(env: Envelope[Any], L: WireLimits) -> None:
    assert type(env.body) is dict
    assert type(env.body["state"]) is str and type(env.body["strategy"]) is str


Decoder = Callable[[bytes, WireLimits], Envelope[Any]]
DECODERS: dict[str, tuple[Decoder, Callable[[Envelope[Any], WireLimits], None]]] = {
    "joint_state": (decode_joint_state, _check_joint_state),
    "keypoints": (decode_keypoints, _check_keypoints),
    "instruments": (decode_instruments, _check_instruments),
    "target": (decode_target, _check_target),
    "deadman": (decode_deadman, _check_deadman),
    "joint_velocity": (decode_joint_velocity, _check_joint_velocity),
    "ctl_request": (lambda b, L: decode_ctl_request(b), _check_ctl_request),
    "ctl_reply": (lambda b, L: decode_ctl_reply(b), _check_ctl_reply),
    "status": (lambda b, L: decode_status(b), _check_status),
}


def decode_all(payload: bytes, L: WireLimits) -> dict[str, str]:
    """Run every decoder on ``payload``: each gives a valid value or a DecodeError.

    Returns the outcome per decoder (``ok`` or the reject reason) for the callers' own checks.
    """
    out = {}
    for name, (decode, check) in DECODERS.items():
        try:
            env = decode(payload, L)
        except DecodeError as e:
            assert isinstance(e, WireDecodeError), type(e)
            assert str(e).startswith(e.reason.value + ": "), str(e)
            out[name] = e.reason.value
            continue
        _check_envelope(env)
        check(env, L)
        out[name] = "ok"
    return out


# --------------------------------------------------------------------------- valid values

_ids = st.text(min_size=1, max_size=MAX_ID_LEN // 4)  # 4 bytes per character at most
_stamps = st.integers(0, INT63_MAX)
_seqs = st.integers(0, UINT64_MAX)


@st.composite
def joint_states(draw: st.DrawFn, L: WireLimits) -> tuple[np.ndarray, np.ndarray]:
    tol = L.q_tolerance_rad
    q = [draw(st.floats(lo - tol, hi + tol)) for lo, hi in zip(L.q_min_rad, L.q_max_rad,
                                                               strict=True)]
    qd = [draw(st.floats(-L.measured_qd_factor * m, L.measured_qd_factor * m))
          for m in L.qd_max_rad_s]
    return np.array(q), np.array(qd)


@st.composite
def keypoint_frames(draw: st.DrawFn, L: WireLimits) -> KeypointFrame:
    ids = draw(st.lists(_ids, max_size=8, unique=True))
    pts = tuple(
        Keypoint(pid, draw(st.floats(0.0, L.width_px)), draw(st.floats(0.0, L.height_px)),
                 draw(st.none() | st.floats(L.min_depth_m, L.max_depth_m)),
                 draw(st.floats(0.0, 1.0)))
        for pid in ids)
    return KeypointFrame(draw(_stamps), pts)


@st.composite
def targets(draw: st.DrawFn, L: WireLimits) -> Target:
    tid, phase = draw(_ids), draw(st.sampled_from(["transit", "work"]))
    if draw(st.booleans()):
        p = tuple(draw(st.floats(-L.position_abs_max_m, L.position_abs_max_m)) for _ in range(3))
        return Target(tid, p_in_base_m=p, phase=phase)  # type: ignore[arg-type]
    uv = (draw(st.floats(-10 * L.width_px, 11 * L.width_px)),
          draw(st.floats(-10 * L.height_px, 11 * L.height_px)))
    return Target(tid, s_px=uv, phase=phase)


_tip_points = st.tuples(*[st.floats(-5.0, 5.0)] * 3)


@st.composite
def valid_payloads(draw: st.DrawFn, L: WireLimits) -> bytes:
    """A valid encoded message of any kind."""
    seq, stamp = draw(_seqs), draw(_stamps)
    kind = draw(st.sampled_from(["js", "kp", "inst", "tgt", "dm", "jv", "ctl", "reply"]))
    if kind == "js":
        q, qd = draw(joint_states(L))
        return encode_joint_state(q, qd, seq=seq, stamp_ns=stamp)
    if kind == "kp":
        return encode_keypoints(draw(keypoint_frames(L)), seq=seq, stamp_ns=stamp)
    if kind == "inst":
        tips = draw(st.dictionaries(_ids, _tip_points, max_size=MAX_TIPS))
        return encode_instruments(tips, seq=seq, stamp_ns=stamp)
    if kind == "tgt":
        return encode_target(draw(targets(L)), seq=seq, stamp_ns=stamp)
    if kind == "dm":
        return encode_deadman(draw(st.booleans()), seq=seq, stamp_ns=stamp)
    if kind == "jv":
        qd_cmd = [draw(st.floats(-m, m)) for m in L.qd_max_rad_s]
        return encode_joint_velocity(qd_cmd, draw(_stamps), seq=seq, stamp_ns=stamp)
    if kind == "ctl":
        cmd = draw(st.sampled_from(CTL_COMMANDS))
        strategy = draw(st.sampled_from(STRATEGIES)) if cmd == "set_strategy" else None
        return encode_ctl_request(cmd, strategy, seq=seq, stamp_ns=stamp)
    reply = CtlReply(draw(st.booleans()), draw(st.sampled_from(["idle", "active", "fault"])),
                     draw(st.text(max_size=40)), draw(st.sampled_from(STRATEGIES)))
    return encode_ctl_reply(reply, seq=seq, stamp_ns=stamp)


# --------------------------------------------------------------------------- bad input


@SETTINGS
@given(payload=st.binary(max_size=2048))
def test_any_bytes_give_a_valid_value_or_a_decode_error(limits: WireLimits,
                                                        payload: bytes) -> None:
    decode_all(payload, limits)


_mutations = st.lists(
    st.tuples(st.sampled_from(["flip", "cut", "insert", "delete", "dup"]),
              st.integers(0, 10_000), st.integers(0, 255)),
    min_size=1, max_size=4)


def mutate(payload: bytes, ops: list[tuple[str, int, int]]) -> bytes:
    b = bytearray(payload)
    for op, pos, val in ops:
        i = pos % (len(b) + 1)
        if op == "flip" and b:
            b[i % len(b)] ^= 1 << (val % 8)
        elif op == "cut":
            del b[i:]
        elif op == "insert":
            b[i:i] = bytes([val])
        elif op == "delete" and b:
            del b[i % len(b)]
        elif op == "dup":
            b[i:i] = b[max(0, i - val % 16):i]
    return bytes(b)


@SETTINGS
@given(data=st.data(), ops=_mutations)
def test_mutated_valid_messages_give_a_valid_value_or_a_decode_error(
        limits: WireLimits, data: st.DataObject, ops: list[tuple[str, int, int]]) -> None:
    good = data.draw(valid_payloads(limits))
    bad = mutate(good, ops)
    assume(bad != good)
    decode_all(bad, limits)


_leaf = (st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1)
         | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=10)
         | st.binary(max_size=8)
         | st.sampled_from([0, 1, -1, 2**53 + 1, 1e308, -0.0, 5e-324, "tool1", "work"]))
_small_maps = st.dictionaries(st.text(max_size=8), _leaf, max_size=5)
_values = (_leaf | st.lists(_leaf, max_size=8) | _small_maps | st.lists(_small_maps, max_size=3)
           | st.lists(st.lists(_leaf, max_size=4), max_size=3))
_fields = st.sampled_from([
    "v", "seq", "stamp_ns", "q", "qd", "points", "frame_stamp_ns", "tips", "id", "p", "uv",
    "phase", "held", "cmd", "strategy", "valid_until_ns", "ok", "state", "error", "u", "conf",
    "depth_m"])


@st.composite
def point_like(draw: st.DrawFn) -> Any:
    keys = draw(st.lists(st.sampled_from(["id", "u", "v", "depth_m", "conf", "p", "x"]),
                         unique=True))
    return {k: draw(_values) for k in keys}


@SETTINGS
@given(body=st.dictionaries(_fields, _values | st.lists(point_like(), max_size=4), max_size=10),
       envelope=st.booleans())
def test_random_maps_give_a_valid_value_or_a_decode_error(
        limits: WireLimits, body: dict[str, Any], envelope: bool) -> None:
    if envelope:
        body.setdefault("v", 1)
        body.setdefault("seq", 0)
        body.setdefault("stamp_ns", 1_700_000_000_000_000_000)
    decode_all(msgpack.packb(body, use_bin_type=True), limits)


@pytest.mark.parametrize("payload", [
    b"\x91" * 100_000 + b"\x00",        # an array nested 100000 deep
    b"\x81\xa1a" * 20_000 + b"\x00",    # maps nested 20000 deep
    b"\xdf\xff\xff\xff\xff",            # a map header of 2^32 - 1 entries
    b"\xdb\xff\xff\xff\xff",            # a string header of 4 GB
    b"\xc7\x01\x05\x00",                # an extension type
], ids=["deep-array", "deep-map", "huge-map-header", "huge-str-header", "ext-type"])
def test_hostile_framing_is_a_decode_error(limits: WireLimits, payload: bytes) -> None:
    outcomes = decode_all(payload, limits)
    assert set(outcomes.values()) <= {"malformed", "too_large"}, outcomes


# --------------------------------------------------------------------------- round trips


@SETTINGS
@given(data=st.data(), seq=_seqs, stamp=_stamps)
def test_valid_messages_round_trip(limits: WireLimits, data: st.DataObject, seq: int,
                                   stamp: int) -> None:
    q, qd = data.draw(joint_states(limits))
    env = decode_joint_state(encode_joint_state(q, qd, seq=seq, stamp_ns=stamp), limits)
    assert (env.seq, env.stamp_ns) == (seq, stamp)
    np.testing.assert_array_equal(env.body.q_rad, q)
    np.testing.assert_array_equal(env.body.qd_rad_s, qd)

    fr = data.draw(keypoint_frames(limits))
    assert decode_keypoints(encode_keypoints(fr, seq=seq, stamp_ns=stamp), limits).body == fr

    tips = data.draw(st.dictionaries(_ids, _tip_points, max_size=MAX_TIPS))
    got = decode_instruments(encode_instruments(tips, seq=seq, stamp_ns=stamp), limits).body
    assert got.tips == tips

    tgt = data.draw(targets(limits))
    assert decode_target(encode_target(tgt, seq=seq, stamp_ns=stamp), limits).body == tgt

    held = data.draw(st.booleans())
    assert decode_deadman(encode_deadman(held, seq=seq, stamp_ns=stamp), limits).body.held is held

    qd_cmd = np.array([data.draw(st.floats(-m, m)) for m in limits.qd_max_rad_s])
    until = data.draw(_stamps)
    jv = decode_joint_velocity(encode_joint_velocity(qd_cmd, until, seq=seq, stamp_ns=stamp),
                               limits)
    np.testing.assert_array_equal(jv.body.qd_rad_s, qd_cmd)
    assert jv.body.valid_until_ns == until

    c = data.draw(st.sampled_from(CTL_COMMANDS))
    strat = data.draw(st.sampled_from(STRATEGIES)) if c == "set_strategy" else None
    req = decode_ctl_request(encode_ctl_request(c, strat, seq=seq, stamp_ns=stamp)).body
    assert (req.cmd, req.strategy) == (c, strat)


@example(error="é" * 200, state="fault", ok=False)  # 200 characters, 400 bytes
@SETTINGS
@given(error=st.text(max_size=400), state=st.sampled_from(["idle", "active", "hold", "fault"]),
       ok=st.booleans())
def test_every_ctl_reply_the_daemon_encodes_decodes(error: str, state: str, ok: bool) -> None:
    """The daemon's replies carry its own error texts (exception messages, user input echoed):
    whatever the text, the client must be able to read the reply."""
    reply = CtlReply(ok, state, error, "visionsafe")
    got = decode_ctl_reply(encode_ctl_reply(reply, seq=1, stamp_ns=1)).body
    assert (got.ok, got.state) == (ok, state)
    assert error.startswith(got.error)


@example(last_error="AdapterError: " + "x" * 300, detail="")  # a long exception message
@SETTINGS
@given(last_error=st.text(max_size=600), detail=st.text(max_size=300))
def test_every_status_the_daemon_encodes_decodes(last_error: str, detail: str) -> None:
    """``out/status`` carries ``last_error`` (the last cycle exception) and ``detail``; a long
    text must not make the whole status unreadable for ``lapctl status`` and the operator."""
    body = {"state": "hold", "reason": "cycle_error", "detail": detail,
            "strategy": "visionsafe_enhanced", "counters": {"cycle_errors": 3},
            "last_error": last_error}
    got = decode_status(encode_status(body, seq=1, stamp_ns=1)).body
    assert got["state"] == "hold" and got["counters"]["cycle_errors"] == 3


# --------------------------------------------------------------------------- the mailbox

_offers = st.lists(
    st.tuples(
        st.one_of(st.binary(max_size=64), st.just(b"valid")),
        st.integers(-(2**40), 2**40),       # stamp relative to now [ns]
        st.integers(0, 50),                 # seq
        st.integers(0, 30_000_000),         # receive time advance [ns]
    ),
    max_size=40)


@SETTINGS
@given(offers=_offers, stale_s=st.none() | st.floats(0.001, 1.0),
       tol_s=st.floats(0.0001, 0.1))
def test_mailbox_never_raises_and_accounts_for_every_message(
        limits: WireLimits, offers: list[tuple[bytes, int, int, int]], stale_s: float | None,
        tol_s: float) -> None:
    mb: Mailbox[Any] = Mailbox("joint_state", parse_joint_state, limits, stale_s, tol_s)
    q = [0.5 * (lo + hi) for lo, hi in zip(limits.q_min_rad, limits.q_max_rad, strict=True)]
    now = 1_700_000_000_000_000_000
    accepted: list[tuple[int, int]] = []
    resyncs0 = 0
    for payload, rel_stamp, seq, advance in offers:
        now += advance
        stamp = max(0, now + rel_stamp)
        if payload == b"valid":
            payload = encode_joint_state(q, [0.0] * limits.n_joints, seq=seq, stamp_ns=stamp)
        before = (mb.seq, mb.stamp_ns)
        env = mb.offer(payload, now)
        if env is None:
            assert (mb.seq, mb.stamp_ns) == before  # a refused message changes nothing
            continue
        assert env.stamp_ns <= now + int(tol_s * 1e9)
        if stale_s is not None:
            assert now - env.stamp_ns <= int(stale_s * 1e9)
        # Newer seq, or an older seq with a newer stamp (the publisher restarted), or a stream
        # that continued a refused message (followed: resynchronised).
        resyncs = mb.counters["seq_resync"]
        assert env.seq > before[0] or env.stamp_ns > before[1] or resyncs > resyncs0
        resyncs0 = resyncs
        assert mb.age_s(now) == (now - env.stamp_ns) * 1e-9
        accepted.append((env.seq, env.stamp_ns))
    c = mb.counters
    # Stale and future stamps are counted in ``rejected`` too (issue 11).
    assert c["stale"] == mb.rejected.get("stale", 0) and c["future"] == mb.rejected.get("future", 0)
    refused = c["out_of_order"] + c["duplicate"] + sum(mb.rejected.values())
    assert c["received"] == len(offers) == c["accepted"] + refused
    assert c["accepted"] == len(accepted)
    assert "internal" not in mb.rejected  # no decoder bug surfaced as a generic exception
