"""Hardware adapter base class; lifecycle after ros2_control's ``SystemInterface``.

``configure()`` (open links, no motion) -> ``activate()`` (ready for commands) -> ``write()`` each
cycle -> ``deactivate()`` -> ``close()``. The base class owns the lifecycle: writes while not
active are refused (:class:`AdapterError`), every command is checked again (shape, finite,
velocity limits) before it reaches the subclass, and ``stop()`` / ``estop()`` never raise.
``estop()`` also leaves ``active``: writes are refused until ``activate()`` is called again.
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray
from pydantic import ValidationError

from lapctl.config.load import validation_problems
from lapctl.config.models import LapctlConfig, Strict
from lapctl.exceptions import AdapterError

Array = NDArray[np.float64]
_log = logging.getLogger("lapctl.adapter")


class Lifecycle(StrEnum):
    """Adapter lifecycle states."""

    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"      # configured: links open, no commands accepted
    ACTIVE = "active"          # commands accepted
    FINALIZED = "finalized"    # closed


class NoOptions(Strict):
    """Adapters without options accept an empty ``[adapter.options]`` table only."""


@dataclass
class AdapterState:
    """What an adapter reports about itself (shown in ``out/status``)."""

    name: str
    lifecycle: Lifecycle
    healthy: bool
    message: str
    counters: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """Plain-data form."""
        return {
            "name": self.name, "lifecycle": self.lifecycle.value, "healthy": self.healthy,
            "message": self.message, "counters": dict(self.counters),
        }


#: What an adapter assumes of an arm it knows nothing about: a laparoscope holder moves the
#: camera slowly (the shipped configs use 0.3-0.4 rad/s and 2-3 rad/s^2). An adapter that knows
#: its hardware declares the real figures (:meth:`Adapter.hardware_limits`).
GENERIC_QD_MAX_RAD_S = 1.0
GENERIC_QDD_MAX_RAD_S2 = 10.0
_REL = 1e-9


@dataclass(frozen=True)
class HardwareLimits:
    """Velocity [rad/s or m/s] and acceleration [rad/s^2 or m/s^2] limits of the arm, per joint;
    ``source`` says where the figures come from (shown in errors)."""

    qd_max_rad_s: tuple[float, ...]
    qdd_max_rad_s2: tuple[float, ...]
    source: str


class Adapter(ABC):
    """A robot behind the daemon: takes joint velocity commands [rad/s] with a validity time.

    It satisfies :class:`lapctl.spine.ports.AdapterPort`. Subclasses set ``name``, optionally
    ``Options`` (a strict pydantic model of ``[adapter.options]``) and the capabilities below,
    and implement the ``_on_*`` hooks. Adapters own both directions (ros2_control's read ->
    update -> write):

    - ``supplies``: the input channels (``in/joint_state``, ``in/instruments``, ...) the adapter
      reads from the robot itself and returns from :meth:`read` each tick; the daemon does not
      subscribe to those keys (it subscribes to every other input the config reads);
    - ``read_ring``: the most messages of one channel :meth:`read` returns per call (its
      receive ring); a channel that returned that many is counted ``ring_full`` (older ones may
      be lost unread); 0 when the adapter hands only the newest message;
    - ``publishes_commands``: the adapter itself sends ``out/joint_velocity``, so the daemon
      does not publish a second copy.
    """

    name: ClassVar[str] = "adapter"
    Options: ClassVar[type[Strict]] = NoOptions
    publishes_commands: ClassVar[bool] = False
    supplies: ClassVar[frozenset[str]] = frozenset()
    read_ring: ClassVar[int] = 0
    #: Where ``in/wrench`` (the flange F/T sensor the trocar adaptation needs, docs/wire.md)
    #: comes from with this adapter; "" when it has none: ``robot.trocar.adapt`` is refused.
    wrench_source: ClassVar[str] = ""

    def __init__(self, cfg: LapctlConfig, session: Any = None) -> None:
        self.cfg = cfg
        self.session = session
        self.n = cfg.robot.n_joints
        self._qd_max = np.asarray(cfg.robot.qd_max_rad_s, dtype=float) * (1.0 + 1e-9)
        self.options = self.parse_options(cfg)
        problems = (self.limit_problems(cfg, self.options) + self.wrench_problems(cfg)
                    + self.static_problems(cfg, self.options))
        if problems:
            raise AdapterError(
                f"adapter {self.name}: options do not fit the robot\n"
                + "\n".join(f"  {p}: {m}" for p, m in problems)
            )
        self.lifecycle = Lifecycle.UNCONFIGURED
        self.message = ""
        self._stops_at_write = 0
        self.counters: dict[str, int] = {
            "writes": 0, "refused": 0, "stops": 0, "estops": 0, "errors": 0, "read_errors": 0,
        }

    # ------------------------------------------------------------------ static checks

    @classmethod
    def parse_options(cls, cfg: LapctlConfig) -> Strict:
        """``[adapter.options]`` validated by :attr:`Options`; :class:`AdapterError` if not."""
        raw = dict(cfg.adapter.options) if cfg.adapter is not None else {}
        try:
            return cls.Options.model_validate(raw)
        except ValidationError as e:
            problems = [(f"adapter.options.{p}", m) for p, m in validation_problems(e)]
            raise AdapterError(
                f"adapter {cls.name}: invalid options\n"
                + "\n".join(f"  {p}: {m}" for p, m in problems)
            ) from e

    @classmethod
    def hardware_limits(cls, cfg: LapctlConfig, options: Strict) -> HardwareLimits:
        """The arm's own velocity and acceleration limits; ``robot.*`` must lie within them.

        The default is the generic laparoscope holder (:data:`GENERIC_QD_MAX_RAD_S`,
        :data:`GENERIC_QDD_MAX_RAD_S2`); adapters that know their arm override this.
        """
        n = cfg.robot.n_joints
        return HardwareLimits((GENERIC_QD_MAX_RAD_S,) * n, (GENERIC_QDD_MAX_RAD_S2,) * n,
                              f"the generic arm of adapter {cls.name}")

    @classmethod
    def static_problems(cls, cfg: LapctlConfig, options: Strict) -> list[tuple[str, str]]:
        """Adapter-specific ``(toml_path, problem)`` pairs found without touching hardware."""
        return []

    @classmethod
    def wrench_problems(cls, cfg: LapctlConfig) -> list[tuple[str, str]]:
        """``robot.trocar.adapt`` needs a wrench source (:attr:`wrench_source`)."""
        tr = cfg.robot.trocar
        if tr is None or tr.adapt is None or cls.wrench_source:
            return []
        return [("robot.trocar.adapt", f"adapter {cls.name} has no wrench source (no flange "
                 "F/T reading on in/wrench): the trocar adaptation would never adapt; remove "
                 "[robot.trocar.adapt] or use an adapter that provides one (zenoh, sim)")]

    @classmethod
    def limit_problems(cls, cfg: LapctlConfig, options: Strict) -> list[tuple[str, str]]:
        """``robot.qd_max_rad_s`` / ``qdd_max_rad_s2`` against :meth:`hardware_limits`."""
        hw = cls.hardware_limits(cfg, options)
        r = cfg.robot
        out: list[tuple[str, str]] = []
        for key, mine, arm in (("qd_max_rad_s", r.qd_max_rad_s, hw.qd_max_rad_s),
                               ("qdd_max_rad_s2", r.qdd_max_rad_s2, hw.qdd_max_rad_s2)):
            for j, (a, b) in enumerate(zip(mine, arm, strict=False)):
                if a > b * (1.0 + _REL):
                    out.append((f"robot.{key}[{j}]", f"{a:g} exceeds {b:g}, the limit of "
                                f"{hw.source}"))
        return out

    @classmethod
    def check_config(cls, cfg: LapctlConfig) -> list[tuple[str, str]]:
        """Every problem :meth:`__init__` would raise for ``cfg``, as ``(toml_path, problem)``
        pairs (what ``lapctl config check`` reports); empty when the adapter would accept it."""
        raw = dict(cfg.adapter.options) if cfg.adapter is not None else {}
        try:
            options = cls.Options.model_validate(raw)
        except ValidationError as e:
            return ([(f"adapter.options.{p}", m) for p, m in validation_problems(e)]
                    + cls.wrench_problems(cfg))
        return (cls.limit_problems(cfg, options) + cls.wrench_problems(cfg)
                + cls.static_problems(cfg, options))

    # ------------------------------------------------------------------ lifecycle

    def configure(self) -> None:
        """Open links and check the robot; no motion. UNCONFIGURED -> INACTIVE."""
        self._require(Lifecycle.UNCONFIGURED, "configure")
        self._call("configure", self._on_configure)
        self.lifecycle = Lifecycle.INACTIVE

    def activate(self) -> None:
        """Become ready for commands. INACTIVE -> ACTIVE."""
        self._require(Lifecycle.INACTIVE, "activate")
        self._call("activate", self._on_activate)
        self.lifecycle = Lifecycle.ACTIVE
        self.message = ""

    def deactivate(self) -> None:
        """Stop the robot and refuse further commands. ACTIVE -> INACTIVE (no-op if INACTIVE)."""
        if self.lifecycle is Lifecycle.INACTIVE:
            return
        self._require(Lifecycle.ACTIVE, "deactivate")
        self.stop()
        self.lifecycle = Lifecycle.INACTIVE
        self._call("deactivate", self._on_deactivate)

    def close(self) -> None:
        """Release every resource (deactivates first). Idempotent; never raises."""
        if self.lifecycle is Lifecycle.FINALIZED:
            return
        if self.lifecycle is Lifecycle.ACTIVE:
            try:
                self.deactivate()
            except AdapterError as e:
                _log.error("%s", e)
        try:
            self._on_close()
        except Exception as e:
            self.counters["errors"] += 1
            _log.error("adapter %s: close failed: %s: %s", self.name, type(e).__name__, e)
        self.lifecycle = Lifecycle.FINALIZED

    @property
    def active(self) -> bool:
        """True when commands are accepted."""
        return self.lifecycle is Lifecycle.ACTIVE

    # ------------------------------------------------------------------ commands

    def write(self, qd_rad_s: Array, valid_until_ns: int) -> None:
        """Send one command [rad/s], shape (n,), to execute until ``valid_until_ns`` at most.

        Refused (:class:`AdapterError`) while not active, or when the command has the wrong
        shape, a non-finite entry or exceeds the velocity limits (the safety filter upstream
        makes these impossible; this is the adapter's own guard).
        """
        if self.lifecycle is not Lifecycle.ACTIVE:
            self.counters["refused"] += 1
            raise AdapterError(f"adapter {self.name}: write refused while {self.lifecycle.value}")
        qd = np.asarray(qd_rad_s, dtype=float)
        if qd.shape != (self.n,) or not np.isfinite(qd).all() or (np.abs(qd) > self._qd_max).any():
            self.counters["refused"] += 1
            raise AdapterError(f"adapter {self.name}: unsafe command refused: {qd!r}")
        # The stops so far: a subclass whose hand-over can block compares before sending
        # (:meth:`stopped_since_write`), so a command overtaken by a stop is not sent.
        self._stops_at_write = self.counters["stops"] + self.counters["estops"]
        self._on_write(qd, int(valid_until_ns))
        self.counters["writes"] += 1

    def read(self) -> list[tuple[str, bytes]]:
        """What the adapter read from the robot since the last call, oldest first per channel,
        as ``(channel, payload)`` pairs: ``channel`` one of :attr:`supplies` (e.g.
        ``"in/joint_state"``), ``payload`` a schema v1 message of that key (lapctl order and
        units, the robot's stamp), offered to the tick exactly as a subscriber's payload (the
        tick checks it like any input). [] when none (or not configured).

        Never raises: a failed read is counted (``read_errors``) and gives []; a pair on a
        channel the adapter does not declare in :attr:`supplies` is dropped, counted
        (``read_errors``) and said in :attr:`message`.
        """
        if self.lifecycle is Lifecycle.UNCONFIGURED or self.lifecycle is Lifecycle.FINALIZED:
            return []
        try:
            got = self._on_read()
        except Exception as e:
            self.counters["read_errors"] += 1
            self.message = f"read failed: {type(e).__name__}: {e}"
            return []
        supplies = self.supplies
        if all(ch in supplies for ch, _ in got):
            return got
        bad = sorted({str(ch) for ch, _ in got if ch not in supplies})
        self.counters["read_errors"] += 1
        self.message = (f"read gave messages on {', '.join(bad)}, not among the channels the "
                        f"adapter supplies ({', '.join(sorted(supplies)) or 'none'}): dropped")
        _log.error("adapter %s: %s", self.name, self.message)
        return [(ch, p) for ch, p in got if ch in supplies]

    def stopped_since_write(self) -> bool:
        """True when :meth:`stop` or :meth:`estop` ran since the current :meth:`write` began
        (e.g. the stall watchdog's stop while the write was blocked)."""
        return self.counters["stops"] + self.counters["estops"] != self._stops_at_write

    def stop(self) -> None:
        """Bring the robot to rest now (zero velocity). Never raises."""
        self.counters["stops"] += 1
        try:
            self._on_stop()
        except Exception as e:
            self.counters["errors"] += 1
            self.message = f"stop failed: {type(e).__name__}: {e}"
            _log.error("adapter %s: %s", self.name, self.message)

    def estop(self) -> None:
        """Emergency stop: halt and leave ``active`` (writes refused until ``activate``).

        Never raises.
        """
        self.counters["estops"] += 1
        try:
            self._on_estop()
        except Exception as e:
            self.counters["errors"] += 1
            self.message = f"estop failed: {type(e).__name__}: {e}"
            _log.error("adapter %s: %s", self.name, self.message)
        if self.lifecycle is Lifecycle.ACTIVE:
            self.lifecycle = Lifecycle.INACTIVE

    # ------------------------------------------------------------------ reporting

    def health(self) -> tuple[bool, str]:
        """``(healthy, why not)``; cheap, called every cycle. Never raises."""
        try:
            return self._health()
        except Exception as e:
            return False, f"health check failed: {type(e).__name__}: {e}"

    def state(self) -> AdapterState:
        """Lifecycle, health and counters."""
        ok, why = self.health()
        return AdapterState(self.name, self.lifecycle, ok, why or self.message, dict(self.counters))

    def summary(self) -> dict[str, Any]:
        """End-of-run figures of the adapter (the simulator adds its ground-truth metrics)."""
        return {}

    # ------------------------------------------------------------------ hooks

    def _on_configure(self) -> None:  # noqa: B027 - optional hook
        """Open links; no motion."""

    def _on_activate(self) -> None:  # noqa: B027 - optional hook
        """Prepare to accept commands."""

    def _on_read(self) -> list[tuple[str, bytes]]:
        """The ``(channel, payload)`` pairs read since the last call (adapters that supply
        inputs, :attr:`supplies`)."""
        return []

    @abstractmethod
    def _on_write(self, qd_rad_s: Array, valid_until_ns: int) -> None:
        """Hand a checked command to the robot (non-blocking)."""

    @abstractmethod
    def _on_stop(self) -> None:
        """Command zero velocity now."""

    def _on_estop(self) -> None:
        """Emergency stop; by default the same as :meth:`_on_stop`."""
        self._on_stop()

    def _on_deactivate(self) -> None:  # noqa: B027 - optional hook
        """Stop accepting commands (the robot was stopped just before)."""

    def _on_close(self) -> None:  # noqa: B027 - optional hook
        """Release links and threads."""

    def _health(self) -> tuple[bool, str]:
        return True, ""

    # ------------------------------------------------------------------ internals

    def _require(self, state: Lifecycle, what: str) -> None:
        if self.lifecycle is not state:
            raise AdapterError(
                f"adapter {self.name}: cannot {what} while {self.lifecycle.value}"
                f" (needs {state.value})"
            )

    def _call(self, what: str, fn: Any) -> None:
        try:
            fn()
        except AdapterError:
            self.counters["errors"] += 1
            raise
        except Exception as e:
            self.counters["errors"] += 1
            self.message = f"{what} failed: {type(e).__name__}: {e}"
            raise AdapterError(f"adapter {self.name}: {self.message}") from e
