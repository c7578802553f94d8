"""A daemon-shaped closed loop that writes a recording, for the replay tests.

It runs the daemon's own tick (:class:`lapctl.spine.Tick`) with a real recorder, so it records
what the daemon records, in the same order. The arm is perfect (q += qd dt); one instrument tip
moves sideways in front of the camera so that it leaves the comfort disk and the controller has
to move the camera.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from lapctl.camera.eye_in_hand import EyeInHand
from lapctl.config import load_config
from lapctl.config.models import LapctlConfig
from lapctl.controller.controller import Controller
from lapctl.messages import Keypoint, KeypointFrame
from lapctl.recorder import Recorder, recording_files, recording_metadata
from lapctl.spine import InProcessArm, Tick
from lapctl.wire.encode import encode_joint_state, encode_keypoints

ROOT = Path(__file__).resolve().parents[2]
T0_NS = 1_700_000_000_000_000_000
ENABLE_AT = 10           # ticks in idle before the enable transition
FRAME_EVERY = 3          # a camera frame every 3 ticks (33 Hz)
FRAME_LATENCY_NS = 20_000_000


def config(strategy: str = "visionsafe", **controller: object) -> LapctlConfig:
    """The default config; no solve time budget (a loaded test machine must not fail solves),
    and 4 kB recording chunks (so that a cut file still holds whole chunks)."""
    cfg = load_config(ROOT / "configs" / "default.toml")
    upd = {"strategy": strategy, "max_solve_time_s": 1.0, **controller}
    c = cfg.controller.model_copy(update=upd)
    r = cfg.recorder.model_copy(update={"max_file_mb": 0.06})
    return cfg.model_copy(update={"controller": c, "recorder": r})


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """OpenBLAS threads make the GP's small factorizations several times slower here."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        yield
        return
    with threadpool_limits(1):
        yield


def raw(payload: bytes) -> dict[str, object]:
    return dict(msgpack.unpackb(payload, raw=False))


class PerfectArm(InProcessArm):
    """The robot of the synthetic loop: ``q += qd dt`` with the command while it is valid."""

    name = "perfect"

    def __init__(self, q: np.ndarray) -> None:
        super().__init__(len(q))
        self.q = q.copy()

    def advance(self, now_ns: int, dt_s: float) -> np.ndarray:
        qd = self.command_at(now_ns)
        self.q = self.q + qd * dt_s
        return qd


class _Tamper:
    """A recorder in front of the real one that may change the recorded commands."""

    def __init__(self, rec: Recorder, change: Callable[[int, np.ndarray], np.ndarray] | None):
        self.rec = rec
        self.change = change

    def record(self, channel: str, stamp_ns: int, msg: Mapping[str, Any]) -> None:
        if self.change is not None and channel == "out/joint_velocity" and not msg.get("zero"):
            m = dict(msg)
            m["qd"] = [float(x) for x in self.change(int(m["cycle"]), np.array(m["qd"]))]
            msg = m
        self.rec.record(channel, stamp_ns, msg)

    def close(self) -> bool:
        return self.rec.close()


def make_recording(
    cfg: LapctlConfig,
    directory: Path,
    n_ticks: int = 150,
    recorded_command: Callable[[int, np.ndarray], np.ndarray] | None = None,
    switch_at: tuple[int, str] | None = None,
    fault_at: tuple[int, int] | None = None,
) -> list[Path]:
    """Run ``n_ticks`` of the daemon's tick (:class:`lapctl.spine.Tick`, real recorder) at
    ``cfg.loop.rate_hz`` over a :class:`PerfectArm` and record them into ``directory``.

    ``recorded_command(tick, cmd)`` may change what is written as the command of a tick (the
    arm and the controller still get the real one): a recording that disagrees with a replay.
    ``switch_at = (tick, strategy)``: a ``set_strategy`` request at that tick.
    ``fault_at = (fault_tick, reset_tick)``: the arm reports a fault from ``fault_tick`` (the
    supervisor latches ``adapter_fault``), recovers at ``reset_tick`` where a ``reset`` request
    follows (resetting the controller and the filter), and an ``enable`` two ticks later.
    """
    rcfg = cfg.recorder.model_copy(update={"enabled": True, "directory": directory})
    rec = Recorder(rcfg, metadata=recording_metadata(cfg), fsync=False)
    ctrl = Controller(cfg)
    period_s = 1.0 / cfg.loop.rate_hz
    model = EyeInHand.from_config(cfg)
    arm = PerfectArm(np.array(cfg.robot.q_home_rad, dtype=float))
    now_box = [T0_NS]
    tick = Tick(cfg, controller=ctrl, adapter=arm, recorder=_Tamper(rec, recorded_command),
                clock=lambda: now_box[0])
    T = model.camera_pose(arm.q)
    depth = cfg.camera.working_depth_m
    p0 = T[:3, 3] + depth * T[:3, 2]                  # on the optical axis at the working depth
    side = T[:3, 0]                                   # image +u direction, in base
    sweep_m = 400.0 / cfg.camera.f_px * depth         # about 400 px in the image
    qd = np.zeros_like(arm.q)
    for k in range(n_ticks):
        now = T0_NS + int(k * period_s * 1e9)
        now_box[0] = now
        tick.offer("in/joint_state", encode_joint_state(arm.q, qd, seq=k, stamp_ns=now), now)
        if k % FRAME_EVERY == 0:
            cap = now - FRAME_LATENCY_NS
            p_tip = p0 + side * sweep_m * min(1.0, k / (0.6 * n_ticks))
            s_px, d = model.project_base_point(arm.q, p_tip)
            frame = KeypointFrame(cap, (Keypoint("tool1", float(s_px[0]), float(s_px[1]),
                                                 float(d), 0.9),))
            tick.offer("in/keypoints", encode_keypoints(frame, seq=k // FRAME_EVERY,
                                                        stamp_ns=now), now)
        if switch_at is not None and k == switch_at[0]:
            tick.request("set_strategy", switch_at[1], now)
        if fault_at is not None and k == fault_at[0]:
            arm.healthy = (False, "arm reports a fault")
        if fault_at is not None and k == fault_at[1]:
            arm.healthy = (True, "")
            tick.request("reset", None, now)
        enable_at = [ENABLE_AT] + ([fault_at[1] + 2] if fault_at is not None else [])
        if k in enable_at:
            tick.request("enable", None, now)
        tick.run(now, index=k)
        qd = arm.advance(now, period_s)
    assert rec.close()
    return recording_files([directory])
