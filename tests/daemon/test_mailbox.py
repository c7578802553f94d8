"""Latest-value mailboxes: validation, stamps, and every counter."""

from __future__ import annotations

import msgpack
import pytest

from lapctl.config import LapctlConfig
from lapctl.spine.mailbox import Mailbox
from lapctl.wire import WireLimits, encode_joint_state, parse_joint_state

NOW = 1_700_000_000_000_000_000
MS = 1_000_000


@pytest.fixture()
def mb(cfg: LapctlConfig) -> Mailbox:
    return Mailbox("joint_state", parse_joint_state, WireLimits.from_config(cfg), 0.03, 0.05)


def js(cfg: LapctlConfig, seq: int, stamp_ns: int, q0: float = 0.0) -> bytes:
    q = list(cfg.robot.q_home_rad)
    q[0] = q0
    return encode_joint_state(q, [0.0] * len(q), seq=seq, stamp_ns=stamp_ns)


def test_accepts_and_keeps_the_latest(cfg: LapctlConfig, mb: Mailbox) -> None:
    assert mb.latest is None and mb.age_s(NOW) == float("inf")
    assert mb.offer(js(cfg, 0, NOW - 2 * MS, 0.1), NOW) is not None
    assert mb.offer(js(cfg, 1, NOW - 1 * MS, 0.2), NOW) is not None
    assert mb.latest is not None and mb.latest.q_rad[0] == 0.2
    assert mb.seq == 1 and mb.recv_ns == NOW
    assert mb.age_s(NOW + 9 * MS) == pytest.approx(0.010)
    assert mb.counters["received"] == 2 and mb.counters["accepted"] == 2


def test_rejects_by_reason_and_keeps_the_last_good(cfg: LapctlConfig, mb: Mailbox) -> None:
    mb.offer(js(cfg, 0, NOW, 0.1), NOW)
    mb.offer(b"\xc1", NOW)
    q = list(cfg.robot.q_home_rad)
    q[1] = float("nan")
    mb.offer(encode_joint_state(q, [0.0] * 6, seq=5, stamp_ns=NOW), NOW)
    mb.offer(encode_joint_state(q[:5], [0.0] * 5, seq=6, stamp_ns=NOW), NOW)
    mb.offer(msgpack.packb({"v": 1, "seq": 7, "stamp_ns": NOW}), NOW)
    assert mb.rejected == {"malformed": 1, "non_finite": 1, "count": 1, "missing": 1}
    assert mb.latest is not None and mb.latest.q_rad[0] == 0.1
    assert mb.counters["accepted"] == 1 and mb.counters["received"] == 5
    assert "missing" in mb.last_error


def test_out_of_order_duplicate_and_publisher_restart(cfg: LapctlConfig, mb: Mailbox) -> None:
    assert mb.offer(js(cfg, 10, NOW - 3 * MS, 0.1), NOW) is not None
    assert mb.offer(js(cfg, 10, NOW - 3 * MS, 0.1), NOW) is None          # duplicate
    assert mb.offer(js(cfg, 9, NOW - 4 * MS, 0.3), NOW) is None            # older: out of order
    assert mb.offer(js(cfg, 0, NOW - 1 * MS, 0.4), NOW) is not None        # restarted publisher
    c = mb.counters
    assert (c["duplicate"], c["out_of_order"], c["seq_reset"]) == (1, 1, 1)
    assert mb.latest is not None and mb.latest.q_rad[0] == 0.4


def test_stale_and_future_stamps(cfg: LapctlConfig, mb: Mailbox) -> None:
    assert mb.offer(js(cfg, 0, NOW - 31 * MS), NOW) is None
    assert mb.offer(js(cfg, 1, NOW + 51 * MS), NOW) is None
    assert mb.offer(js(cfg, 2, NOW + 40 * MS), NOW) is not None   # within the tolerance
    assert (mb.counters["stale"], mb.counters["future"]) == (1, 1)
    assert mb.rejected == {"stale": 1, "future": 1}


def test_never_stale_key(cfg: LapctlConfig) -> None:
    mb = Mailbox("target", parse_joint_state, WireLimits.from_config(cfg), None, 0.05)
    assert mb.offer(js(cfg, 0, NOW - 3600 * 1000 * MS), NOW) is not None


def test_decoder_bug_is_contained(cfg: LapctlConfig) -> None:
    def broken(msg: object, limits: object) -> object:
        raise ZeroDivisionError("bug")

    mb = Mailbox("x", broken, WireLimits.from_config(cfg), None, 0.05)  # type: ignore[arg-type]
    assert mb.offer(js(cfg, 0, NOW), NOW) is None
    assert mb.rejected == {"internal": 1}
    snap = mb.snapshot()
    assert snap["rejected"] == {"internal": 1} and snap["received"] == 1


def test_poisoned_seq_and_frame_stamp_cannot_block_the_stream(cfg: LapctlConfig) -> None:
    """issue 11: seq 1e9 with a frame stamped in 2262 held the daemon in view_lost for good."""
    from lapctl.controller.types import Keypoint, KeypointFrame
    from lapctl.wire import encode_keypoints, parse_keypoints

    lim = WireLimits.from_config(cfg)
    mb = Mailbox("keypoints", parse_keypoints, lim, 0.15, 0.05,
                 inner_stamp=lambda fr: fr.frame_stamp_ns)
    tool = (Keypoint("tool1", 640.0, 512.0, 0.08, 1.0),)

    def kp(seq: int, stamp: int, frame: int) -> bytes:
        return encode_keypoints(KeypointFrame(frame, tool), seq=seq, stamp_ns=stamp)

    assert mb.offer(kp(1, NOW, NOW - 5 * MS), NOW) is not None
    assert mb.offer(kp(10**9, NOW, 2**63 - 1), NOW) is None                   # frame in 2262
    assert mb.offer(kp(10**9, NOW, NOW + 10_000 * MS), NOW) is None           # frame now + 10 s
    assert mb.rejected == {"future": 2} and mb.counters["future"] == 2
    # A valid frame with seq 1e9 (accepted), then the publisher's own seq: followed at once.
    assert mb.offer(kp(10**9, NOW + 1 * MS, NOW - 4 * MS), NOW + 1 * MS) is not None
    assert all(mb.offer(kp(i, NOW + i * MS, NOW + i * MS - 5 * MS), NOW + i * MS) is not None
               for i in range(2, 20))
    assert mb.counters["seq_reset"] == 1 and mb.counters["seq_gap"] == 0
    assert mb.counters["seq_resync"] == 1  # the jump to 1e9, not counted as lost messages


def test_target_stamped_1970_is_stale(cfg: LapctlConfig) -> None:
    from lapctl.wire import parse_target

    mb = Mailbox("target", parse_target, WireLimits.from_config(cfg), 0.15, 0.05)
    body = {"v": 1, "seq": 1, "stamp_ns": 1, "id": "t", "phase": "work", "uv": [1.0, 2.0]}
    assert mb.offer(msgpack.packb(body), NOW) is None
    assert mb.rejected == {"stale": 1}


def test_oversized_payload_is_refused_unread(cfg: LapctlConfig, mb: Mailbox) -> None:
    assert mb.offer(b"\x00" * (64 * 1024 + 1), NOW) is None
    assert mb.rejected == {"too_large": 1} and mb.last_raw is None
