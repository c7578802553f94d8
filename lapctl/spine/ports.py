"""What the tick needs from outside: the controller, the adapter (robot), the recorder, a clock.

Protocols: :class:`lapctl.controller.Controller`, :class:`hw_adapters.base.Adapter` and
:class:`lapctl.recorder.Recorder` satisfy them. :class:`InProcessArm` is the hardware boundary of
the runners that keep the robot in the tick's own process (eval, replay, bench, tests).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, ClassVar, Protocol

import numpy as np

from lapctl.controller.types import CycleOutput
from lapctl.kinematics.rcm import RcmModel

#: The command clock: ``time.time_ns`` in the daemon, the simulated time in lockstep runs, the
#: recorded instants in a replay. Read once per tick, just before the safety filter.
Clock = Callable[[], int]


class ControllerPort(Protocol):
    """The part of :class:`lapctl.controller.Controller` the tick uses.

    ``rcm``: the controller's RCM model (None without a software RCM). The tick hands the
    controller's RCM linearization to the safety filter only when this model has the filter's
    own geometry; a wrapper (eval's baseline, calibrate's excitation) exposes the model of the
    controller it wraps.
    """

    strategy: str

    @property
    def rcm(self) -> RcmModel | None: ...

    def set_strategy(self, name: str) -> None: ...

    def reset(self) -> None: ...

    def on_keypoints(self, frame: Any, now_ns: int) -> None: ...

    def on_target(self, target: Any) -> None: ...

    def on_instruments(
        self, tips: dict[str, tuple[float, float, float]], stamp_ns: int | None = None
    ) -> None: ...

    def on_wall_force(self, f_in_flange_n: np.ndarray | None, why: str = "") -> None: ...

    def step(self, q: np.ndarray, now_ns: int, qd_meas: np.ndarray | None = None) -> CycleOutput: ...

    def note_applied(self, qd: np.ndarray, now_ns: int) -> None: ...


#: One message an adapter read from the robot: (input channel, e.g. ``"in/joint_state"``;
#: its schema v1 payload, as a Zenoh subscriber of that key would receive it).
Reading = tuple[str, bytes]


class AdapterPort(Protocol):
    """The part of :class:`hw_adapters.base.Adapter` the tick and its runners use.

    The write side: :meth:`write`, :meth:`stop`, :meth:`estop`, the lifecycle, :meth:`health`.
    The read side (ros2_control's read -> update -> write): :meth:`read` returns the messages
    read from the robot since the last call, as ``(channel, payload)`` pairs offered to the
    tick's inputs exactly as a subscriber's payloads are (decoded and checked there).

    Capabilities (class members): ``supplies``, the input channels the adapter provides itself
    through :meth:`read` (the daemon subscribes to the others only); ``publishes_commands``,
    the adapter sends ``out/joint_velocity`` itself (the daemon publishes no second copy);
    ``read_ring``, the most messages of one channel :meth:`read` returns per call (a channel
    that returned that many may have lost older ones: counted as ``ring_full``; 0 = no ring,
    the adapter hands only the newest). ``name`` names the adapter in logs and status.
    """

    supplies: ClassVar[frozenset[str]]
    publishes_commands: ClassVar[bool]
    read_ring: ClassVar[int]

    @property
    def name(self) -> str: ...

    def read(self) -> list[Reading]: ...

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


class InProcessArm:
    """A robot in the tick's own process, satisfying :class:`AdapterPort`.

    The lifecycle of :class:`hw_adapters.base.Adapter`: ``estop`` and ``deactivate`` stop it and
    make it inactive, ``activate`` makes it active again (the tick's reset does). It keeps the
    last command (n,) [rad/s] with its validity [ns] and runs it only until then
    (:meth:`command_at`). :meth:`health` reports ``healthy``. It reads nothing (:meth:`read`
    is empty): the runner offers the plant's messages itself (:mod:`lapctl.spine.driver`).
    """

    name: ClassVar[str] = "in-process"
    supplies: ClassVar[frozenset[str]] = frozenset()
    publishes_commands: ClassVar[bool] = False
    read_ring: ClassVar[int] = 0

    def __init__(self, n: int) -> None:
        self._zero = np.zeros(n)
        self.qd: np.ndarray = self._zero
        self.valid_until_ns = -1
        self.healthy: tuple[bool, str] = (True, "")
        self._active = True

    @property
    def active(self) -> bool:
        return self._active

    @property
    def lifecycle(self) -> str:
        return "active" if self._active else "inactive"

    def read(self) -> list[Reading]:
        return []

    def write(self, qd_rad_s: np.ndarray, valid_until_ns: int) -> None:
        self.qd = np.array(qd_rad_s, dtype=float)
        self.valid_until_ns = int(valid_until_ns)

    def stop(self) -> None:
        self.qd = self._zero
        self.valid_until_ns = -1

    def estop(self) -> None:
        self.stop()
        self._active = False

    def activate(self) -> None:
        self._active = True

    def deactivate(self) -> None:
        self.stop()
        self._active = False

    def health(self) -> tuple[bool, str]:
        return self.healthy

    def command_at(self, t_ns: int) -> np.ndarray:
        """What the arm runs at ``t_ns`` [ns]: the command while valid, else zero (n,) [rad/s]."""
        return self.qd if t_ns <= self.valid_until_ns else self._zero


__all__ = ["AdapterPort", "Clock", "ControllerPort", "InProcessArm", "Reading", "RecorderPort"]
