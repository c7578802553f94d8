"""Generic Zenoh adapter: hands each command to any robot-side driver over ``out/joint_velocity``.

The driver subscribes to ``lapctl/<robot>/out/joint_velocity`` (schema v1: ``qd``,
``valid_until_ns``), publishes ``in/joint_state`` (and ``in/wrench`` from a flange F/T sensor
when the trocar adapts, ``robot.trocar.adapt``) and halts by itself when ``valid_until_ns``
passes without a newer command. The adapter subscribes to ``in/joint_state`` itself and hands the
messages to the tick each cycle (:meth:`read`: ``supplies`` ``in/joint_state``, up to
``read_ring`` a tick). ``stop()`` sends a zero command that is already expired.
With ``require_robot_alive``, the adapter is unhealthy (the supervisor faults) while the
driver's liveliness token ``alive/<robot_node>`` is absent.
"""

from __future__ import annotations

import contextlib
import time
from typing import Any

import numpy as np
import zenoh

from hw_adapters.base import Adapter, Array, HardwareLimits
from lapctl.config.models import LapctlConfig, PositiveFloat, Strict
from lapctl.exceptions import AdapterError
from lapctl.wire.encode import Sequencer, encode_joint_velocity
from lapctl.wire.keys import keys, root_for


class ZenohAdapterOptions(Strict):
    """``[adapter.options]`` of the zenoh adapter."""

    robot_node: str = "robot"
    require_robot_alive: bool = False
    # The arm's own limits per joint, from its datasheet [rad/s, rad/s^2 or m/s, m/s^2];
    # robot.qd_max_rad_s / qdd_max_rad_s2 must lie within. Default: the generic holder
    # (hw_adapters.base.GENERIC_QD_MAX_RAD_S, GENERIC_QDD_MAX_RAD_S2).
    arm_qd_max_rad_s: list[PositiveFloat] | None = None
    arm_qdd_max_rad_s2: list[PositiveFloat] | None = None


class ZenohAdapter(Adapter):
    """Publishes commands on ``out/joint_velocity`` (REAL_TIME priority, DROP, not express)."""

    name = "zenoh"
    Options = ZenohAdapterOptions
    publishes_commands = True
    supplies = frozenset({"in/joint_state"})
    #: Joint-state messages :meth:`read` returns per tick at most (its ring's size).
    read_ring = 64
    wrench_source = "the robot bridge's in/wrench (the daemon subscribes)"

    @classmethod
    def hardware_limits(cls, cfg: LapctlConfig, options: Strict) -> HardwareLimits:
        """``arm_qd_max_rad_s`` / ``arm_qdd_max_rad_s2`` where given, else the generic arm."""
        o: ZenohAdapterOptions = options  # type: ignore[assignment]
        base = super().hardware_limits(cfg, options)
        return HardwareLimits(
            tuple(o.arm_qd_max_rad_s) if o.arm_qd_max_rad_s else base.qd_max_rad_s,
            tuple(o.arm_qdd_max_rad_s2) if o.arm_qdd_max_rad_s2 else base.qdd_max_rad_s2,
            "the arm (adapter.options.arm_*)" if (o.arm_qd_max_rad_s or o.arm_qdd_max_rad_s2)
            else base.source)

    @classmethod
    def static_problems(cls, cfg: LapctlConfig, options: Strict) -> list[tuple[str, str]]:
        """The ``arm_*`` lists have one entry per joint."""
        o: ZenohAdapterOptions = options  # type: ignore[assignment]
        n = cfg.robot.n_joints
        return [(f"adapter.options.{k}", f"has {len(v)} entries, robot has {n} joints")
                for k, v in (("arm_qd_max_rad_s", o.arm_qd_max_rad_s),
                             ("arm_qdd_max_rad_s2", o.arm_qdd_max_rad_s2))
                if v is not None and len(v) != n]

    def __init__(self, cfg: LapctlConfig, session: Any = None) -> None:
        super().__init__(cfg, session)
        self.keys = keys(root_for(cfg.robot.name))
        self._pub: zenoh.Publisher | None = None
        self._alive_sub: Any = None
        self._js_sub: Any = None
        self._robot_alive = False
        self._seq = Sequencer()
        self._zero = [0.0] * self.n

    def _on_configure(self) -> None:
        if self.session is None:
            raise AdapterError("the zenoh adapter needs the daemon's Zenoh session")
        self._pub = self.session.declare_publisher(
            self.keys.joint_velocity,
            priority=zenoh.Priority.REAL_TIME,
            congestion_control=zenoh.CongestionControl.DROP,
            express=False,
        )
        # A ring of READ_RING, all of it read each tick (issue 11: under a flood of malformed
        # joint states a ring of one held the garbage and lost the robot's own message).
        self._js_sub = self.session.declare_subscriber(
            self.keys.joint_state, zenoh.handlers.RingChannel(self.read_ring))
        opts: ZenohAdapterOptions = self.options  # type: ignore[assignment]
        self._alive_sub = self.session.liveliness().declare_subscriber(
            self.keys.alive(opts.robot_node), zenoh.handlers.RingChannel(16), history=True
        )

    def _put(self, qd: Array | list[float], valid_until_ns: int) -> None:
        if self._pub is None:
            raise AdapterError("zenoh adapter: not configured")
        now = time.time_ns()
        self._pub.put(encode_joint_velocity(qd, valid_until_ns, seq=self._seq(), stamp_ns=now))

    def _on_read(self) -> list[tuple[str, bytes]]:
        sub = self._js_sub
        if sub is None:
            return []
        out: list[tuple[str, bytes]] = []
        while len(out) < self.read_ring and (sample := sub.try_recv()) is not None:
            out.append(("in/joint_state", sample.payload.to_bytes()))
        return out

    def _on_write(self, qd_rad_s: Array, valid_until_ns: int) -> None:
        if self.stopped_since_write() and bool(np.any(qd_rad_s)):
            # A stop (the stall watchdog's) went out while this write waited: the robot is at
            # rest, and this command was limited against what it ran before. Not sent.
            self.counters["overtaken"] = self.counters.get("overtaken", 0) + 1
            return
        self._put(qd_rad_s, valid_until_ns)

    def _on_stop(self) -> None:
        self._put(self._zero, time.time_ns())

    def _poll_alive(self) -> None:
        sub = self._alive_sub
        if sub is None:
            return
        while (s := sub.try_recv()) is not None:
            self._robot_alive = s.kind == zenoh.SampleKind.PUT

    def _health(self) -> tuple[bool, str]:
        self._poll_alive()
        opts: ZenohAdapterOptions = self.options  # type: ignore[assignment]
        if opts.require_robot_alive and not self._robot_alive and self.active:
            return False, f"robot driver {opts.robot_node!r} not alive"
        return True, ""

    def _on_close(self) -> None:
        for ent in (self._js_sub, self._alive_sub, self._pub):
            if ent is not None:
                with contextlib.suppress(Exception):
                    ent.undeclare()
        self._pub = None
        self._alive_sub = None
        self._js_sub = None

    @property
    def robot_alive(self) -> bool:
        """Whether the driver's liveliness token is present."""
        self._poll_alive()
        return self._robot_alive
