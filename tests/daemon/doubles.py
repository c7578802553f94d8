"""Test doubles for the daemon tests: a scripted controller and a recording adapter.

The adapter is a fake at the hardware boundary (it records what a robot would receive); the
controller double scripts statuses and commands so each supervisor rule can be provoked.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hw_adapters.base import Adapter
from lapctl.config import STRATEGIES, LapctlConfig
from lapctl.controller.types import CycleOutput
from lapctl.exceptions import AdapterError, ConfigError
from lapctl.kinematics.rcm import RcmModel
from lapctl.messages import CycleStatus


class ScriptedController:
    """Returns ``status`` and ``qd`` each step (``raise_on_step`` raises instead)."""

    def __init__(self, cfg: LapctlConfig) -> None:
        self.n = cfg.robot.n_joints
        self.strategy = cfg.controller.strategy
        self.status = CycleStatus.OK
        self.qd = np.zeros(self.n)
        self.s_px: tuple[float, float] | None = (640.0, 512.0)
        self.raise_on_step: Exception | None = None
        self.frames: list[Any] = []
        self.targets: list[Any] = []
        self.tips: list[Any] = []
        self.forces: list[tuple[Any, str]] = []
        self.applied: list[np.ndarray] = []
        self.steps: list[np.ndarray] = []
        self.resets = 0
        self.counters = {"frames": 0}
        self.rcm_error_m = float("nan")
        self.rcm: RcmModel | None = None  # no RCM model: the filter gets no linearization

    def set_strategy(self, name: str) -> None:
        if name not in STRATEGIES:
            raise ConfigError(f"unknown strategy {name!r}")
        self.strategy = name

    def reset(self) -> None:
        self.resets += 1

    def on_keypoints(self, frame: Any, now_ns: int) -> None:
        self.frames.append(frame)
        self.counters["frames"] += 1

    def on_target(self, target: Any) -> None:
        self.targets.append(target)

    def on_instruments(
        self, tips: dict[str, tuple[float, float, float]], stamp_ns: int | None = None
    ) -> None:
        self.tips.append(tips)

    def on_wall_force(self, f_in_flange_n: np.ndarray | None, why: str = "") -> None:
        self.forces.append((None if f_in_flange_n is None else np.array(f_in_flange_n), why))

    def step(self, q: np.ndarray, now_ns: int, qd_meas: np.ndarray | None = None) -> CycleOutput:
        self.steps.append(np.array(q))
        if self.raise_on_step is not None:
            raise self.raise_on_step
        qd = self.qd.copy() if self.status is CycleStatus.OK else np.zeros(self.n)
        return CycleOutput(qd=qd, status=self.status, s_px=self.s_px, h_px2=1000.0,
                           active=self.status is CycleStatus.OK,
                           stage_us={"solve": 10.0}, rcm_error_m=self.rcm_error_m)

    def note_applied(self, qd: np.ndarray, now_ns: int) -> None:
        self.applied.append(np.array(qd))


class RecordingAdapter(Adapter):
    """Records every command, stop and e-stop; can be told to fail or report itself unhealthy."""

    name = "recording"

    def __init__(self, cfg: LapctlConfig, session: Any = None) -> None:
        super().__init__(cfg, session)
        self.writes: list[tuple[np.ndarray, int]] = []
        self.stops = 0
        self.estops = 0
        self.fail_writes = False
        self.healthy = True
        self.events: list[str] = []

    def _on_configure(self) -> None:
        self.events.append("configure")

    def _on_activate(self) -> None:
        self.events.append("activate")

    def _on_write(self, qd_rad_s: np.ndarray, valid_until_ns: int) -> None:
        if self.fail_writes:
            raise AdapterError("link lost")
        self.writes.append((qd_rad_s.copy(), valid_until_ns))

    def _on_stop(self) -> None:
        self.stops += 1
        self.events.append("stop")

    def _on_estop(self) -> None:
        self.estops += 1
        self.events.append("estop")

    def _on_deactivate(self) -> None:
        self.events.append("deactivate")

    def _on_close(self) -> None:
        self.events.append("close")

    def _health(self) -> tuple[bool, str]:
        return (True, "") if self.healthy else (False, "robot reports a fault")
