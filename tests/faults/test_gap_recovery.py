"""After a gap longer than a command's validity, the robot is at rest: the next command ramps.

The daemon on a real Zenoh router, its cycles run at virtual times (``Daemon.cycle(tick,
now_ns)``), inputs handed to its mailboxes stamped at those times; a scripted controller asks
for a constant velocity and the recording adapter is the robot (fakes at the hardware boundary,
as in tests/daemon). The soak found the case: a process frozen while it was sending (SIGSTOP,
or a C call that holds the GIL, which stops the stall watchdog's thread too) resumes with fresh
inputs and no hold, and the rate limit starts from the last command although the robot halted
at its ``valid_until_ns``.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any, cast

import numpy as np
import pytest

from lapctl.config import LapctlConfig
from lapctl.daemon import Daemon
from lapctl.messages import Keypoint, KeypointFrame
from lapctl.spine.clock import ClockTick
from lapctl.wire import encode_ctl_request, encode_joint_state, encode_keypoints
from tests.daemon.doubles import RecordingAdapter, ScriptedController
from tests.integration.netutil import free_port, router

MS = 1_000_000
QD = np.array([0.25, -0.2, 0.15, 0.0, 0.1, -0.05])  # rad/s, within every joint's limit


class VirtualDaemon:
    """A started daemon whose cycles and inputs run at times the test picks."""

    def __init__(self, cfg: LapctlConfig, session: Any) -> None:
        # Scripted joint motions, not a camera pivoting in a port: without the trocar (the
        # safety filter would refuse the commands that lever it), as tests/daemon's Rig.
        robot = cfg.robot.model_copy(update={"name": "gap0", "rcm": "none", "trocar": None})
        wd = cfg.watchdog.model_copy(update={"stall_timeout_s": 60.0})
        self.cfg = cfg.model_copy(update={"robot": robot, "watchdog": wd})
        self.adapter = RecordingAdapter(self.cfg)
        self.ctrl = ScriptedController(self.cfg)
        self.d = Daemon(self.cfg, session=session, adapter=self.adapter,
                        controller=cast(Any, self.ctrl))
        self.d.start()
        self.q = np.asarray(self.cfg.robot.q_home_rad, dtype=float)
        self.now = 1_800_000_000_000_000_000
        self.seq = 0
        self.tick = ClockTick()

    def cycle(self, dt_ms: float = 10.0) -> np.ndarray:
        """Fresh joint state and keypoints at the new time, one cycle; the robot's command."""
        self.now += int(dt_ms * MS)
        self.seq += 1
        self.d.mb_joint_state.offer(encode_joint_state(self.q, np.zeros(6), seq=self.seq,
                                                       stamp_ns=self.now), self.now)
        fr = KeypointFrame(self.now - 5 * MS, (Keypoint("tool1", 1000.0, 512.0, 0.08, 1.0),))
        self.d.mb_keypoints.offer(encode_keypoints(fr, seq=self.seq, stamp_ns=self.now),
                                  self.now)
        t = self.tick
        t.index += 1
        period_ns = int(1e9 / self.cfg.loop.rate_hz)
        t.missed = max(0, int(dt_ms * MS) // period_ns - 1)
        n = len(self.adapter.writes)
        self.d.cycle(t, self.now)
        return self.adapter.writes[-1][0] if len(self.adapter.writes) > n else np.zeros(6)


@pytest.fixture()
def vd(cfg: LapctlConfig) -> Iterator[VirtualDaemon]:
    r = router(cfg, free_port())
    v = VirtualDaemon(cfg, r)
    try:
        yield v
    finally:
        v.d.shutdown()
        r.close()


def test_after_a_gap_longer_than_the_validity_the_command_ramps_from_rest(
        vd: VirtualDaemon) -> None:
    vd.ctrl.qd = QD.copy()
    reply = vd.d.handle_ctl(encode_ctl_request("enable", seq=1, stamp_ns=vd.now), vd.now)
    assert reply.ok
    outs = [vd.cycle() for _ in range(40)]
    np.testing.assert_allclose(outs[-1], QD)           # ramped up, running at QD
    dqd_max = np.asarray(vd.cfg.robot.qdd_max_rad_s2) / vd.cfg.loop.rate_hz
    valid_ms = vd.cfg.watchdog.command_valid_for_s * 1e3
    out = vd.cycle(dt_ms=4 * valid_ms)                 # the last command expired long ago
    assert vd.d.supervisor.state.value == "active"     # fresh inputs, one late tick: no hold
    assert np.all(np.abs(out) <= dqd_max * (1 + 1e-9)), (out, dqd_max)


def test_within_the_validity_the_command_continues(vd: VirtualDaemon) -> None:
    """The same, with a gap shorter than the validity: the robot is still moving, no ramp."""
    vd.ctrl.qd = QD.copy()
    assert vd.d.handle_ctl(encode_ctl_request("enable", seq=2, stamp_ns=vd.now), vd.now).ok
    for _ in range(40):
        vd.cycle()
    valid_ms = vd.cfg.watchdog.command_valid_for_s * 1e3
    out = vd.cycle(dt_ms=0.8 * valid_ms)
    np.testing.assert_allclose(out, QD)
