"""Adapter ``ros2``: a dVRK ECM (or any CRTK arm) over ROS 2, through lapctl's Zenoh session.

Profiles (``hw_adapters.ros2.transport``): ``bridge`` (zenoh-bridge-ros2dds keys) and
``rmw_zenoh`` (typed keys, attachments, liveliness tokens). CDR through rosbags.

Lifecycle (read -> update -> write, docs/ros2.md section 4):

- ``configure()``: declares the topics, waits for ``operating_state`` (latched) and
  ``measured_js``, checks the joint names and their order against ``joints``.
- ``activate()``: ``enable`` then ``home`` (skipped when the arm has been ENABLED, homed and not
  busy for ``home_settle_s``), waits for the homing to run and end (:class:`HomingWatch`: the
  homing trap), then seeds the integration from ``setpoint_js``.
- ``read()``: each ``measured_js`` as ``in/joint_state`` (joints matched by name, lapctl order,
  the header stamp), and the PSM tips as one ``in/instruments`` message (lapctl ``base``, the
  header stamps).
- ``write()``: ``servo_jp`` from :class:`ServoIntegrator` (validity honoured, clamped to the
  limits and to the tracking window around ``measured_js``, velocity as feed-forward).
- ``stop()``: a ``servo_jp`` where the integration stands, zero velocity; ``estop()`` and
  ``deactivate()`` add ``hold``.
- ``health()``: a message on ``error``, ``operating_state`` leaving ENABLED / homed, a stale
  ``measured_js``, joints that change: latched while active (the supervisor faults).

Everything runs on the caller's thread: the subscribers are rings drained by :meth:`_poll`
(``read``, ``health``, the waits); a lock covers the integration and the sends, because the
stall watchdog calls ``stop()`` from its own thread.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from hw_adapters.base import Adapter, Array, HardwareLimits, Lifecycle
from hw_adapters.ros2.cdr import (
    EMPTY,
    JOINT_STATE,
    OPERATING_STATE,
    POSE_STAMPED,
    STRING,
    STRING_STAMPED,
    CdrError,
    JointStateMsg,
    OperatingStateMsg,
    RosTypes,
)
from hw_adapters.ros2.ecm import HomingWatch, ServoIntegrator
from hw_adapters.ros2.options import Ros2Options
from hw_adapters.ros2.transport import (
    LATCHED_QOS,
    STREAM_QOS,
    RosNode,
    RosPublisher,
    RosSubscriber,
    TopicLayout,
)
from lapctl.config.models import LapctlConfig, Strict
from lapctl.exceptions import AdapterError
from lapctl.wire.encode import Sequencer, encode_instruments, encode_joint_state

_log = logging.getLogger("lapctl.adapter.ros2")
_POLL_S = 0.005  # waiting step of configure() / activate() (not in the loop)
JOINT_STATE_CH = "in/joint_state"
INSTRUMENTS_CH = "in/instruments"


class _Throttle:
    """One log line per key and second at most (the hardware side may not use the spine's
    rate-limited log: tests/spine/test_layering.py)."""

    def __init__(self, every_s: float = 1.0) -> None:
        self.every_s = every_s
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}

    def log(self, level: int, key: str, msg: str) -> None:
        now = time.monotonic()
        if now - self._last.get(key, -1e9) < self.every_s:
            self._held[key] = self._held.get(key, 0) + 1
            return
        held = self._held.pop(key, 0)
        self._last[key] = now
        _log.log(level, "%s%s", msg, f" ({held} like it in the last {self.every_s:g} s)"
                 if held else "")


@dataclass
class _Tip:
    stamp_ns: int
    p_base: Array
    new: bool


class Ros2Adapter(Adapter):
    """Adapter ``ros2``: CRTK topics of one arm and its instrument arms (docs/ros2.md)."""

    name = "ros2"
    Options = Ros2Options
    # The daemon keeps publishing out/joint_velocity as its record of the command; the arm
    # listens on servo_jp.
    publishes_commands = False
    #: The inputs this adapter provides itself (the daemon does not subscribe them).
    supplies: ClassVar[frozenset[str]] = frozenset({JOINT_STATE_CH, INSTRUMENTS_CH})
    #: Messages per channel :meth:`read` returns per call at most.
    read_ring: ClassVar[int] = 64
    wrench_source = ""

    # ------------------------------------------------------------------ static checks

    @classmethod
    def hardware_limits(cls, cfg: LapctlConfig, options: Strict) -> HardwareLimits:
        """``arm_qd_max_rad_s`` / ``arm_qdd_max_rad_s2``."""
        o: Ros2Options = options  # type: ignore[assignment]
        return HardwareLimits(tuple(o.arm_qd_max_rad_s), tuple(o.arm_qdd_max_rad_s2),
                              "the arm (adapter.options.arm_*)")

    @classmethod
    def wrench_problems(cls, cfg: LapctlConfig) -> list[tuple[str, str]]:
        """``robot.trocar.adapt`` is refused: the CRTK topics carry no flange F/T reading."""
        tr = cfg.robot.trocar
        if tr is None or tr.adapt is None:
            return []
        return [("robot.trocar.adapt", "adapter ros2 reads no flange F/T sensor (the dVRK ECM "
                 "pivots about its mechanical RCM); remove [robot.trocar.adapt]")]

    @classmethod
    def static_problems(cls, cfg: LapctlConfig, options: Strict) -> list[tuple[str, str]]:
        """Per-joint lists against ``robot.n_joints``; the PSMs against the estimator."""
        o: Ros2Options = options  # type: ignore[assignment]
        n = cfg.robot.n_joints
        out = [(f"adapter.options.{k}", f"has {len(v)} entries, robot has {n} joints")
               for k, v in (("joints", o.joints), ("tracking_tolerance", o.tracking_tolerance),
                            ("arm_qd_max_rad_s", o.arm_qd_max_rad_s),
                            ("arm_qdd_max_rad_s2", o.arm_qdd_max_rad_s2)) if len(v) != n]
        if o.profile == "rmw_zenoh" and o.bridge_namespace:
            out.append(("adapter.options.bridge_namespace",
                        "is a zenoh-bridge-ros2dds setting; the rmw_zenoh profile has none "
                        "(use domain_id)"))
        est = cfg.estimator
        if o.psms and not est.use_instruments:
            out.append(("adapter.options.psms", "estimator.use_instruments is false: the "
                        "instrument tips would be ignored"))
        if o.psms and est.tracked == "virtual" and est.tools:
            for i, p in enumerate(o.psms):
                if p.id not in est.tools:
                    out.append((f"adapter.options.psms[{i}].id", f"{p.id!r} is not one of "
                                f"estimator.tools {est.tools}"))
        period = 1.0 / cfg.loop.rate_hz
        if o.measured_js_timeout_s <= period:
            out.append(("adapter.options.measured_js_timeout_s", f"{o.measured_js_timeout_s:g} "
                        f"s is not longer than one loop period ({period:g} s)"))
        return out

    # ------------------------------------------------------------------ construction

    def __init__(self, cfg: LapctlConfig, session: Any = None) -> None:
        super().__init__(cfg, session)
        self.opts: Ros2Options = self.options  # type: ignore[assignment]
        o = self.opts
        self.types = RosTypes(o.distro)
        self.layout = TopicLayout(o.profile, self.types, o.bridge_namespace, o.domain_id)
        self.joints = tuple(o.joints)
        r = cfg.robot
        self.servo = ServoIntegrator(np.asarray(r.q_min_rad), np.asarray(r.q_max_rad),
                                     np.asarray(o.tracking_tolerance), o.tracking_share,
                                     1.0 / cfg.loop.rate_hz)
        self._regs = {p.arm: (p.registration()[:3, :3], p.registration()[:3, 3]) for p in o.psms}
        self._lock = threading.RLock()
        self._ratelog = _Throttle(1.0)
        self.node: RosNode | None = None
        self._subs: dict[str, RosSubscriber] = {}
        self._pubs: dict[str, RosPublisher] = {}
        self._seq_js = Sequencer()
        self._seq_inst = Sequencer()
        # Newest state seen (all on the caller's thread, under _lock).
        self._js_out: list[bytes] = []
        self._q: Array | None = None           # newest measured_js, lapctl order
        self._q_mono = 0.0                     # its receive time (monotonic) [s]
        self._sp: Array | None = None          # newest setpoint_js
        self._sp_mono = 0.0
        self._op: OperatingStateMsg | None = None
        self._op_ready_since: float | None = None
        self._homing = HomingWatch(o.home_settle_s)
        self._tips: dict[str, _Tip] = {}
        self._last_inst_stamp = -1
        self._errors: list[str] = []           # error topic texts (newest last, capped)
        self._last_warning = ""
        self._name_problem = ""
        self._fault: str | None = None
        self._cdr_bad: dict[str, str] = {}
        self.counters.update({
            "measured_js": 0, "setpoint_js": 0, "operating_state": 0, "robot_errors": 0,
            "robot_warnings": 0, "cdr_invalid": 0, "joint_mismatch": 0, "tips": 0,
            "tip_frame_mismatch": 0, "servo_jp": 0, "holds": 0, "servo_clamped": 0,
            "fault_refused": 0, "faults": 0, "unstamped": 0, "dropped_no_attachment": 0,
        })

    # ------------------------------------------------------------------ lifecycle hooks

    def _on_configure(self) -> None:
        if self.session is None:
            raise AdapterError("adapter ros2: needs the daemon's Zenoh session")
        o = self.opts
        node = RosNode(self.session, self.layout, o.node_name)
        self.node = node
        t = o.topic
        subs = {
            "measured_js": node.subscriber(t("measured_js"), JOINT_STATE, STREAM_QOS, 64),
            "setpoint_js": node.subscriber(t("setpoint_js"), JOINT_STATE, STREAM_QOS, 64),
            "operating_state": node.subscriber(t("operating_state"), OPERATING_STATE,
                                               LATCHED_QOS, 64),
            "error": node.subscriber(t("error"), STRING, STREAM_QOS, 64),
            "warning": node.subscriber(t("warning"), STRING, STREAM_QOS, 64),
        }
        for p in o.psms:
            subs[f"psm:{p.arm}"] = node.subscriber(f"/{p.arm}/{p.topic}", POSE_STAMPED,
                                                   STREAM_QOS, 16)
        self._subs = subs
        self._pubs = {
            "servo_jp": node.publisher(t("servo_jp"), JOINT_STATE, STREAM_QOS),
            "state_command": node.publisher(t("state_command"), STRING_STAMPED, STREAM_QOS),
            "hold": node.publisher(t("hold"), EMPTY, STREAM_QOS),
        }
        deadline = time.monotonic() + o.connect_timeout_s

        def missing() -> str:
            if self._op is None:
                return f"operating_state ({subs['operating_state'].key})"
            if self._q is None and not self._name_problem:
                return f"measured_js ({subs['measured_js'].key})"
            return ""

        if not self._wait(lambda: not missing(), deadline):
            raise AdapterError(
                f"adapter ros2: no {missing()} within {o.connect_timeout_s:g} s ({o.profile} "
                f"profile; is the {'bridge' if o.profile == 'bridge' else 'rmw_zenoh router'} "
                f"running and connected to this daemon?){self._drop_note()}")
        if self._name_problem:
            raise AdapterError(f"adapter ros2: {self._name_problem}")
        _log.info("ros2 adapter: %s profile, %s, arm /%s: %s", o.profile, o.distro, o.arm,
                  self._op.describe() if self._op else "?")

    def _on_activate(self) -> None:
        o = self.opts
        with self._lock:
            self._fault = None
            self._errors = []
            self._name_problem = ""
        self._poll()
        if self._name_problem:
            raise AdapterError(f"adapter ros2: {self._name_problem}")
        if self._op_ready_since is not None:
            # Ready, but not for home_settle_s yet (homed by someone just now, or the trap):
            # wait that out; `home` to an arm already homed would do nothing.
            self._wait(lambda: self._op_ready_since is None
                       or self._ready_for(time.monotonic(), o.home_settle_s),
                       time.monotonic() + o.home_settle_s + 1.0)
        if not self._ready_for(time.monotonic(), o.home_settle_s):
            self._command("enable")
            deadline = time.monotonic() + o.enable_timeout_s
            if not self._wait(lambda: self._op is not None and self._op.state == "ENABLED",
                              deadline):
                raise AdapterError(f"adapter ros2: the arm is not ENABLED {o.enable_timeout_s:g}"
                                   f" s after 'enable': {self._report()}")
            self._homing.start()
            self._command("home")
            deadline = time.monotonic() + o.home_timeout_s

            def homed() -> bool:
                if self._errors:
                    raise AdapterError(f"adapter ros2: the arm reported an error while homing: "
                                       f"{self._errors[-1]}")
                return self._homing.ready(time.monotonic())

            if not self._wait(homed, deadline):
                raise AdapterError(f"adapter ros2: homing not done {o.home_timeout_s:g} s after "
                                   f"'home': {self._report()}")
        # Seed from a setpoint_js newer than the ready state.
        t_ready = time.monotonic()
        if not self._wait(lambda: self._sp is not None and self._sp_mono >= t_ready
                          and self._q is not None,
                          time.monotonic() + max(o.enable_timeout_s, 1.0)):
            raise AdapterError(f"adapter ros2: no setpoint_js and measured_js after homing "
                               f"({self._report()})")
        if self._name_problem:
            raise AdapterError(f"adapter ros2: {self._name_problem}")
        with self._lock:
            assert self._sp is not None
            self.servo.seed(self._sp, time.time_ns())
            self._errors = []
        _log.info("ros2 adapter active: arm %s, seeded at %s", self._report(),
                  np.array2string(self.servo.q, precision=4))

    def _on_deactivate(self) -> None:
        self._send_hold()

    def _on_close(self) -> None:
        node, self.node = self.node, None
        self._subs, self._pubs = {}, {}
        if node is not None:
            node.close()

    # ------------------------------------------------------------------ read

    def _on_read(self) -> list[tuple[str, bytes]]:
        self._poll()
        out: list[tuple[str, bytes]] = []
        with self._lock:
            js, self._js_out = self._js_out, []
            out.extend((JOINT_STATE_CH, p) for p in js[-self.read_ring:])
            new = {a: t for a, t in self._tips.items()
                   if t.new and t.stamp_ns > self._last_inst_stamp}
            for t in self._tips.values():
                t.new = False
        if new:
            stamp = min(t.stamp_ns for t in new.values())
            ids = {p.arm: p.id for p in self.opts.psms}
            tips = [(ids[a], t.p_base.tolist()) for a, t in new.items()]
            self._last_inst_stamp = max(t.stamp_ns for t in new.values())
            out.append((INSTRUMENTS_CH, encode_instruments(tips, seq=self._seq_inst(),
                                                           stamp_ns=stamp)))
        return out

    # ------------------------------------------------------------------ write / stop

    def _on_write(self, qd_rad_s: Array, valid_until_ns: int) -> None:
        now_mono = time.monotonic()
        with self._lock:
            if self.stopped_since_write() and bool(np.any(qd_rad_s)):
                self.counters["overtaken"] = self.counters.get("overtaken", 0) + 1
                return
            if self._fault is None:
                problem = self._problem(now_mono)
                if problem is not None:
                    self._latch(problem)
            if self._fault is not None or not self.servo.seeded:
                self._send_servo(self.servo.hold(time.time_ns()))
                if np.any(qd_rad_s != 0.0):
                    self.counters["fault_refused"] += 1
                    raise AdapterError(f"adapter ros2: command refused: "
                                       f"{self._fault or 'not seeded'}")
                return
            fresh = (self._q is not None
                     and now_mono - self._q_mono <= self.opts.measured_js_timeout_s)
            cmd = self.servo.command(qd_rad_s, valid_until_ns, time.time_ns(),
                                     self._q if fresh else None)
            if cmd.clamped.any():
                self.counters["servo_clamped"] += 1
            self._send_servo(cmd)

    def _on_stop(self) -> None:
        with self._lock:
            if self.servo.seeded:
                self._send_servo(self.servo.hold(time.time_ns()))

    def _on_estop(self) -> None:
        self._on_stop()
        self._send_hold()

    def _send_servo(self, cmd: Any) -> None:
        pub = self._pubs.get("servo_jp")
        if pub is None:
            return
        now = time.time_ns()
        pub.put(self.types.joint_state(self.joints, cmd.position, cmd.velocity, stamp_ns=now),
                now)
        self.counters["servo_jp"] += 1

    def _send_hold(self) -> None:
        pub = self._pubs.get("hold")
        if pub is None:
            return
        with self._lock:
            pub.put(self.types.empty(), time.time_ns())
            self.counters["holds"] += 1

    def _command(self, text: str) -> None:
        pub = self._pubs.get("state_command")
        if pub is None:
            raise AdapterError("adapter ros2: not configured")
        now = time.time_ns()
        pub.put(self.types.string_stamped(text, stamp_ns=now), now)
        _log.info("ros2 adapter: state_command %s", text)

    # ------------------------------------------------------------------ health

    def _health(self) -> tuple[bool, str]:
        if self.lifecycle in (Lifecycle.UNCONFIGURED, Lifecycle.FINALIZED):
            return True, ""
        self._poll()
        with self._lock:
            if self._fault is not None:
                return False, self._fault
            problem = self._problem(time.monotonic())
            if problem is not None and self.lifecycle is Lifecycle.ACTIVE:
                self._latch(problem)
        return problem is None, problem or ""

    def _problem(self, now_mono: float) -> str | None:
        """What makes the arm unfit for commands now (under _lock), or None."""
        if self._name_problem:
            return self._name_problem
        if self._errors:
            return f"robot error: {self._errors[-1]}"
        op = self._op
        if op is not None and (op.state != "ENABLED" or not op.is_homed):
            return f"operating_state left ENABLED: {op.describe()}"
        if self._q is None:
            return "no measured_js yet"
        age = now_mono - self._q_mono
        if age > self.opts.measured_js_timeout_s:
            return (f"measured_js stale: none for {age * 1e3:.0f} ms (limit "
                    f"{self.opts.measured_js_timeout_s * 1e3:.0f} ms)")
        return None

    def _latch(self, problem: str) -> None:
        if self._fault is None:
            self._fault = problem
            self.message = problem
            self.counters["faults"] += 1
            _log.error("ros2 adapter fault: %s", problem)

    @property
    def fault(self) -> str | None:
        """The latched fault (None while healthy)."""
        with self._lock:
            return self._fault

    @property
    def operating_state(self) -> OperatingStateMsg | None:
        """The newest ``operating_state``."""
        return self._op

    def summary(self) -> dict[str, Any]:
        """Counters, the profile, the last robot state and fault."""
        o = self.opts
        return {"profile": o.profile, "distro": o.distro, "arm": o.arm,
                "operating_state": None if self._op is None else self._op.describe(),
                "fault": self.fault, "last_warning": self._last_warning,
                "counters": dict(self.counters)}

    # ------------------------------------------------------------------ polling

    def _poll(self) -> None:
        """Drain every ring and apply what arrived (any thread; under _lock)."""
        with self._lock:
            subs = self._subs
            if not subs:
                return
            now_mono = time.monotonic()
            for key, sub in subs.items():
                before = sub.dropped_no_attachment
                payloads = sub.drain(256)
                self.counters["dropped_no_attachment"] += sub.dropped_no_attachment - before
                for raw in payloads:
                    try:
                        self._apply(key, raw, now_mono)
                    except CdrError as e:
                        self.counters["cdr_invalid"] += 1
                        self._cdr_bad[key] = str(e)
                        self._ratelog.log(logging.WARNING, f"cdr/{key}",
                                          f"ros2 adapter: {key}: dropped: {e}")

    def _apply(self, key: str, raw: bytes, now_mono: float) -> None:
        t = self.types
        if key == "measured_js":
            m = t.decode_joint_state(raw)
            q, qd = self._in_lapctl_order(m, "measured_js")
            if q is None or qd is None:
                return
            self._q, self._q_mono = q, now_mono
            self.counters["measured_js"] += 1
            stamp = m.stamp_ns
            if stamp == 0:
                stamp = time.time_ns()
                self.counters["unstamped"] += 1
            self._js_out.append(encode_joint_state(q, qd, seq=self._seq_js(), stamp_ns=stamp))
            del self._js_out[:-self.read_ring]
        elif key == "setpoint_js":
            m = t.decode_joint_state(raw)
            q, _ = self._in_lapctl_order(m, "setpoint_js")
            if q is not None:
                self._sp, self._sp_mono = q, now_mono
                self.counters["setpoint_js"] += 1
        elif key == "operating_state":
            op = t.decode_operating_state(raw)
            self._op = op
            self.counters["operating_state"] += 1
            self._homing.update(op, now_mono)
            ready = op.state == "ENABLED" and op.is_homed and not op.is_busy
            if not ready:
                self._op_ready_since = None
            elif self._op_ready_since is None:
                self._op_ready_since = now_mono
        elif key == "error":
            text = t.decode_string(raw)
            self.counters["robot_errors"] += 1
            self._errors = [*self._errors[-7:], text]
            _log.error("ros2 adapter: the arm reports an error: %s", text)
        elif key == "warning":
            self._last_warning = t.decode_string(raw)
            self.counters["robot_warnings"] += 1
            self._ratelog.log(logging.WARNING, "warning",
                              f"ros2 adapter: the arm warns: {self._last_warning}")
        elif key.startswith("psm:"):
            arm = key[4:]
            pose = t.decode_pose(raw)
            want = next(p.expected_frame for p in self.opts.psms if p.arm == arm)
            if pose.frame_id != want:
                self.counters["tip_frame_mismatch"] += 1
                self._ratelog.log(logging.WARNING, f"frame/{arm}",
                                  f"ros2 adapter: /{arm} pose in frame {pose.frame_id!r}, "
                                  f"expected {want!r}: dropped")
                return
            R, p0 = self._regs[arm]
            prev = self._tips.get(arm)
            if prev is not None and pose.stamp_ns <= prev.stamp_ns:
                return
            self._tips[arm] = _Tip(pose.stamp_ns, R @ pose.p_m + p0, True)
            self.counters["tips"] += 1

    def _in_lapctl_order(self, m: JointStateMsg, what: str) -> tuple[Array | None, Array | None]:
        """``(q, qd)`` in lapctl order, or (None, None) with the mismatch recorded."""
        if m.names != self.joints:
            self.counters["joint_mismatch"] += 1
            self._name_problem = _name_problem(what, m.names, self.joints)
            return None, None
        qd = m.velocity if m.velocity.size else np.zeros_like(m.position)
        return m.position.copy(), qd.copy()

    def _ready_for(self, now_mono: float, settle_s: float) -> bool:
        since = self._op_ready_since
        return since is not None and now_mono - since >= settle_s

    def _report(self) -> str:
        op = self._op
        parts = [f"operating_state {op.describe()}" if op is not None
                 else "no operating_state received"]
        if self._homing.started:
            parts.append("a busy phase was seen after 'home'" if self._homing.busy_seen
                         else "no busy phase since 'home'")
        if self._errors:
            parts.append(f"last error: {self._errors[-1]}")
        if self._last_warning:
            parts.append(f"last warning: {self._last_warning}")
        return "; ".join(parts)

    def _drop_note(self) -> str:
        notes = []
        if self.counters["dropped_no_attachment"]:
            notes.append(f"{self.counters['dropped_no_attachment']} samples without an "
                         "rmw_zenoh attachment were dropped")
        if self._cdr_bad:
            notes.append("undecodable: " + "; ".join(f"{k}: {v}" for k, v in self._cdr_bad.items()))
        return (" (" + "; ".join(notes) + ")") if notes else ""

    def _wait(self, cond: Callable[[], bool], deadline: float) -> bool:
        while True:
            self._poll()
            with self._lock:
                if cond():
                    return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(_POLL_S)


def _name_problem(what: str, got: tuple[str, ...], want: tuple[str, ...]) -> str:
    if sorted(got) == sorted(want):
        return (f"{what} joints {list(got)} are in another order than the configured "
                f"{list(want)} (adapter.options.joints): servo_jp ignores names and takes the "
                "arm's order, so the configured order must be the arm's")
    return (f"{what} joints {list(got)} are not the configured {list(want)} "
            f"(adapter.options.joints)")


__all__ = ["INSTRUMENTS_CH", "JOINT_STATE_CH", "Ros2Adapter"]
