"""The tick's inputs: one mailbox per input key, and what each accepted message does.

Every runner (the daemon's Zenoh subscribers, the adapter's joint-state read, a replay of a
recording, the lockstep eval, the bench) hands raw payloads to :meth:`Inputs.offer`, so each one
accepts and refuses exactly the same messages (the schema v1 decoders, stale / future / seq
checks of :class:`lapctl.spine.mailbox.Mailbox`). ``in/keypoints`` is drained up to
:data:`INPUT_RING` frames a tick (the camera runs at 25-60 Hz beside a 100 Hz loop, two frames
can land in one tick; every frame is a Kalman measurement).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from lapctl.config.models import LapctlConfig
from lapctl.messages import Deadman, Envelope, InstrumentTips, JointState, Wrench
from lapctl.spine.mailbox import Mailbox
from lapctl.spine.ports import ControllerPort
from lapctl.spine.ratelog import RateLimitedLog
from lapctl.wire.decode import (
    parse_deadman,
    parse_instruments,
    parse_joint_state,
    parse_keypoints,
    parse_target,
    parse_wrench,
)
from lapctl.wire.limits import WireLimits

#: Receive ring of every input key [messages] and what a tick drains of it at most (issue 11):
#: under a flood of 5 kHz on a key about 50 messages land per tick and the valid stream's one
#: must be among those read. All inputs together get at most INPUT_BUDGET_NS a tick.
INPUT_RING = 64
INPUT_BUDGET_NS = 3_000_000
_log = logging.getLogger("lapctl.spine")

#: Input channels, in the order a tick drains them. ``in/wrench`` (the flange F/T sensor) is
#: read only with ``robot.trocar.adapt`` (:func:`channels`).
CHANNELS = ("in/keypoints", "in/joint_state", "in/instruments", "in/target", "in/deadman",
            "in/wrench")


def channels(cfg: LapctlConfig) -> tuple[str, ...]:
    """The input channels ``cfg`` reads (``in/wrench`` only with ``robot.trocar.adapt``)."""
    return CHANNELS if wrench_timeout_s(cfg) is not None else CHANNELS[:-1]


def wrench_timeout_s(cfg: LapctlConfig) -> float | None:
    """``robot.trocar.adapt.wrench_timeout_s``; None without the adaptation."""
    tr = cfg.robot.trocar
    return None if tr is None or tr.adapt is None else tr.adapt.wrench_timeout_s

Record = Callable[[str, int, Any], None]


@dataclass(slots=True)
class Input:
    """One input key: channel name (``in/<key>``), mailbox, per-tick drain cap, consumer."""

    channel: str
    mailbox: Mailbox[Any]
    drain: int
    consume: Callable[[Envelope[Any], int], None] | None


class Inputs:
    """The input mailboxes of ``cfg`` feeding ``controller`` (``in/wrench`` is read by the tick
    each cycle, :meth:`lapctl.spine.tick.Tick.run`).

    ``record(channel, now_ns, raw)`` is called with every decodable message (accepted or not),
    as the flight recorder keeps them.
    """

    def __init__(self, cfg: LapctlConfig, controller: ControllerPort,
                 record: Record | None = None) -> None:
        wd = cfg.watchdog
        lim = WireLimits.from_config(cfg)
        tol = wd.future_stamp_tolerance_s
        # The frame's capture stamp is judged against the future tolerance too (issue 11: one
        # frame captured at 2^63-1 ns blocked every later frame).
        self.keypoints: Mailbox[Any] = Mailbox(
            "keypoints", parse_keypoints, lim, wd.keypoint_timeout_s, tol,
            inner_stamp=lambda fr: fr.frame_stamp_ns)
        self.joint_state: Mailbox[JointState] = Mailbox(
            "joint_state", parse_joint_state, lim, wd.joint_state_timeout_s, tol)
        self.instruments: Mailbox[InstrumentTips] = Mailbox(
            "instruments", parse_instruments, lim, wd.keypoint_timeout_s, tol)
        # A target older than the keypoint timeout on arrival is refused (issue 11: one
        # stamped 1970 was accepted); once accepted it stays until the next.
        self.target: Mailbox[Any] = Mailbox("target", parse_target, lim, wd.keypoint_timeout_s,
                                            tol)
        self.deadman: Mailbox[Deadman] = Mailbox(
            "deadman", parse_deadman, lim, wd.deadman_timeout_s, tol)
        # The flange F/T sensor: refused on arrival when older than the adaptation's timeout
        # (without the adaptation nobody subscribes; the mailbox then never sees a message).
        self.wrench: Mailbox[Wrench] = Mailbox(
            "wrench", parse_wrench, lim, wrench_timeout_s(cfg) or wd.keypoint_timeout_s, tol)
        self.channels = channels(cfg)
        self.controller = controller
        self.record = record
        self.ratelog = RateLimitedLog(_log, 1.0)
        ctl = controller
        self.table: dict[str, Input] = {
            "in/keypoints": Input("in/keypoints", self.keypoints, INPUT_RING,
                                  lambda env, now: ctl.on_keypoints(env.body, now)),
            "in/joint_state": Input("in/joint_state", self.joint_state, INPUT_RING, None),
            "in/instruments": Input("in/instruments", self.instruments, INPUT_RING,
                                    lambda env, now: ctl.on_instruments(env.body.tips,
                                                                     env.stamp_ns)),
            "in/target": Input("in/target", self.target, INPUT_RING,
                               lambda env, now: ctl.on_target(env.body)),
            "in/deadman": Input("in/deadman", self.deadman, INPUT_RING, None),
            "in/wrench": Input("in/wrench", self.wrench, INPUT_RING, None),
        }

    def offer(self, channel: str, payload: bytes | bytearray | memoryview,
              now_ns: int) -> Envelope[Any] | None:
        """One received payload of ``channel`` at ``now_ns``: checked, recorded, consumed.

        Returns the envelope when the mailbox accepted it. Never raises on a message (a
        consumer's exception propagates: it is a bug in the controller, not bad input).
        """
        inp = self.table[channel]
        mb = inp.mailbox
        env = mb.offer(payload, now_ns)
        if self.record is not None and mb.last_raw is not None:
            self.record(channel, now_ns, mb.last_raw)
        if env is None:
            # One line per key and reason per second, with the count left out.
            why = mb.last_error.split(":", 1)[0]
            self.ratelog.log(logging.WARNING, f"{channel}/{why}",
                              f"{channel}: message dropped: {mb.last_error}")
        elif inp.consume is not None:
            inp.consume(env, now_ns)
        return env

    def snapshots(self) -> dict[str, dict[str, Any]]:
        """Every mailbox's counters (``received``, ``accepted``, ``rejected`` by reason, ...)."""
        return {ch: self.table[ch].mailbox.snapshot() for ch in self.channels}


__all__ = ["CHANNELS", "INPUT_BUDGET_NS", "INPUT_RING", "Input", "Inputs",
           "channels", "wrench_timeout_s"]
