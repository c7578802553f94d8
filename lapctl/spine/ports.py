"""What the tick needs from outside: the controller, the adapter (robot), the recorder, a clock.

Protocols only: :class:`lapctl.controller.Controller`, :class:`hw_adapters.base.Adapter` and
:class:`lapctl.recorder.Recorder` satisfy them; runners (eval, replay, bench) pass their own
implementations at the hardware boundary.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, Protocol

import numpy as np

from lapctl.controller.types import CycleOutput

#: The command clock: ``time.time_ns`` in the daemon, the simulated time in lockstep runs, the
#: recorded instants in a replay. Read once per tick, just before the safety filter.
Clock = Callable[[], int]


class ControllerPort(Protocol):
    """The part of :class:`lapctl.controller.Controller` the tick uses."""

    strategy: str

    def set_strategy(self, name: str) -> None: ...

    def reset(self) -> None: ...

    def on_keypoints(self, frame: Any, now_ns: int) -> None: ...

    def on_target(self, target: Any) -> None: ...

    def on_instruments(
        self, tips: dict[str, tuple[float, float, float]], stamp_ns: int | None = None
    ) -> None: ...

    def step(self, q: np.ndarray, now_ns: int, qd_meas: np.ndarray | None = None) -> CycleOutput: ...

    def note_applied(self, qd: np.ndarray, now_ns: int) -> None: ...


class AdapterPort(Protocol):
    """The part of :class:`hw_adapters.base.Adapter` the tick uses (write, stop, health, ...)."""

    @property
    def active(self) -> bool: ...

    @property
    def lifecycle(self) -> Any: ...

    def write(self, qd_rad_s: np.ndarray, valid_until_ns: int) -> None: ...

    def stop(self) -> None: ...

    def estop(self) -> None: ...

    def activate(self) -> None: ...

    def deactivate(self) -> None: ...

    def health(self) -> tuple[bool, str]: ...


class RecorderPort(Protocol):
    """What the tick needs of a flight recorder (``lapctl.recorder.Recorder``)."""

    def record(self, channel: str, stamp_ns: int, msg: Mapping[str, Any]) -> None: ...

    def close(self) -> Any: ...


__all__ = ["AdapterPort", "Clock", "ControllerPort", "RecorderPort"]
