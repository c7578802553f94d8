"""The MicroPort Toumai laparoscope arm, through a robot-side bridge over Zenoh.

The contract is docs/toumai-bridge.md. ``configure()`` waits for the bridge's liveliness, checks
its ``info`` (joint names, units, limits) against the config and waits for a state;
``activate()`` runs the enable handshake; ``write()`` maps a lapctl command [rad/s] to bridge
order and units and publishes it on ``bridge/cmd`` (non-blocking); ``read()`` hands the newest
bridge state to the tick as an ``in/joint_state`` message (lapctl order, rad, the bridge's
stamp), and with ``republish_joint_state`` also puts it on ``in/joint_state`` for observers
(from the loop's thread: the Zenoh callbacks only store it under the lock, they never put).

Faults the daemon sees through :meth:`health`: bridge liveliness lost, state stale or invalid,
enable lost, a bridge-reported fault, tracking error. While active they latch until the next
``activate()``; a latched adapter refuses non-zero commands and sends zero instead.
"""

from __future__ import annotations

import contextlib
import logging
import secrets
import threading
import time
from typing import Any

import numpy as np
import zenoh

from hw_adapters.base import Adapter, Array, HardwareLimits, Lifecycle
from hw_adapters.toumai.options import JointMap, ToumaiOptions
from hw_adapters.toumai.protocol import (
    BridgeInfo,
    BridgeState,
    CtlReply,
    Mode,
    bridge_keys,
    decode_ctl_reply,
    decode_state,
    encode_command,
    encode_ctl_request,
    encode_estop,
)
from hw_adapters.toumai.tracking import TrackingMonitor
from lapctl.config.models import LapctlConfig, Strict
from lapctl.exceptions import AdapterError, DecodeError
from lapctl.wire.encode import Sequencer, encode_joint_state
from lapctl.wire.keys import keys, root_for
from lapctl.wire.limits import INT63_MAX

_log = logging.getLogger("lapctl.adapter.toumai")
_REL = 1e-9          # relative slack of the limit comparisons
_POLL_S = 0.005      # waiting step of configure() / activate() (not real-time)
_REVOLUTE_UNITS = ("deg", "rad")


class ToumaiAdapter(Adapter):
    """Adapter ``toumai``: commands on ``bridge/cmd``, state from ``bridge/state``."""

    name = "toumai"
    Options = ToumaiOptions
    # The daemon keeps publishing out/joint_velocity as its record of the command; the arm
    # listens on bridge/cmd only, with the enable's session and nonce.
    publishes_commands = False
    # The bridge's newest state, as in/joint_state (read_ring 0: only the newest is kept).
    supplies = frozenset({"in/joint_state"})
    # No wrench: the Toumai camera arm pivots about its mechanical RCM (wrench_problems).
    wrench_source = ""

    @classmethod
    def wrench_problems(cls, cfg: LapctlConfig) -> list[tuple[str, str]]:
        """``robot.trocar.adapt`` is refused: nothing to adapt on a mechanical RCM."""
        tr = cfg.robot.trocar
        if tr is None or tr.adapt is None:
            return []
        return [("robot.trocar.adapt", "the Toumai camera arm has a mechanical remote centre "
                 "of motion: its joints pivot about the port by construction, so there is no "
                 "trocar point to adapt, and its bridge carries no F/T reading; remove "
                 "[robot.trocar.adapt] (robot.rcm = \"mechanical\" describes this arm)")]

    def __init__(self, cfg: LapctlConfig, session: Any = None) -> None:
        super().__init__(cfg, session)
        self.opts: ToumaiOptions = self.options  # type: ignore[assignment]
        root = root_for(cfg.robot.name)
        self.keys = keys(root)
        self.bkeys = bridge_keys(root)
        self.alive_key = self.bkeys.alive(self.opts.bridge_node)
        self.session_id = self.opts.session_id or f"lapctl-{secrets.token_hex(6)}"
        self.valid_for_ns = int(cfg.watchdog.command_valid_for_s * 1e9)
        self._lock = threading.Lock()
        self._seq_cmd = Sequencer()
        self._seq_ctl = Sequencer()
        self._seq_js = Sequencer()
        self._seq_estop = Sequencer()
        self._pub_cmd: Any = None
        self._pub_estop: Any = None
        self._pub_js: Any = None
        self._sub_state: Any = None
        self._sub_alive: Any = None
        self.info: BridgeInfo | None = None
        self.map: JointMap | None = None
        self.tracking = TrackingMonitor(
            np.array([j.tracking_tolerance_rad for j in self.opts.joints]), self.opts.tracking_leak_s)
        # Shared with the Zenoh callback threads (under _lock).
        self._alive = False
        self._state: BridgeState | None = None
        self._state_mono: float | None = None
        self._q_rad: Array | None = None
        self._new_js: tuple[Array, Array, int] | None = None  # (q, qd, stamp) not yet read
        self._invalid_streak = 0
        self._last_invalid = ""
        self._nonce: int | None = None
        self._confirmed = False
        self._fault: str | None = None
        self.counters.update({
            "cmd_sent": 0, "state_rx": 0, "state_invalid": 0, "state_out_of_order": 0,
            "joint_state_republished": 0, "faults": 0, "fault_refused": 0, "bridge_rejected": 0,
        })

    # ------------------------------------------------------------------ static checks

    @classmethod
    def hardware_limits(cls, cfg: LapctlConfig, options: Strict) -> HardwareLimits:
        """The arm's limits as written per joint in ``adapter.options.joints``."""
        o: ToumaiOptions = options  # type: ignore[assignment]
        return HardwareLimits(tuple(j.qd_max_rad_s for j in o.joints),
                              tuple(j.qdd_max_rad_s2 for j in o.joints),
                              "the arm (adapter.options.joints)")

    @classmethod
    def static_problems(cls, cfg: LapctlConfig, options: Strict) -> list[tuple[str, str]]:
        """The options against ``robot.*``: joint count, unit kinds, position limits."""
        r = cfg.robot
        o: ToumaiOptions = options  # type: ignore[assignment]
        problems: list[tuple[str, str]] = []
        if len(o.joints) != r.n_joints:
            problems.append(("adapter.options.joints",
                             f"lists {len(o.joints)} joints, robot has {r.n_joints}"))
        for j, (jo, kind) in enumerate(zip(o.joints, r.joint_types, strict=False)):
            w = f"adapter.options.joints[{j}]"
            if (jo.unit in _REVOLUTE_UNITS) != (kind == "revolute"):
                problems.append((w + ".unit", f"({jo.name}) {jo.unit!r} does not fit a {kind} joint"))
            if jo.q_min_rad is not None and r.q_min_rad[j] < jo.q_min_rad:
                problems.append((w + ".q_min_rad", f"({jo.name}) robot.q_min_rad "
                                 f"{r.q_min_rad[j]:g} is below {jo.q_min_rad:g}"))
            if jo.q_max_rad is not None and r.q_max_rad[j] > jo.q_max_rad:
                problems.append((w + ".q_max_rad", f"({jo.name}) robot.q_max_rad "
                                 f"{r.q_max_rad[j]:g} is above {jo.q_max_rad:g}"))
        return problems

    def _check_info(self, info: BridgeInfo) -> JointMap:
        """The joint map, or AdapterError listing every way ``info`` disagrees with the config."""
        r, o = self.cfg.robot, self.opts
        problems: list[str] = []
        bridge_names = [b.name for b in info.joints]
        mine = [j.name for j in o.joints]
        if sorted(bridge_names) != sorted(mine):
            problems.append(f"bridge joints {bridge_names} are not the configured {mine}")
            raise AdapterError("adapter toumai: bridge does not match the config\n  " + problems[0])
        jmap = JointMap.build(list(o.joints), info.joints)
        for j, jo in enumerate(o.joints):
            b = info.joints[int(jmap.index[j])]
            w = f"joint {jo.name}"
            if b.unit != jo.unit:
                problems.append(f"{w}: the bridge uses {b.unit!r}, the config says {jo.unit!r}")
                continue
            lo, hi = jmap.interval_to_lapctl(j, b.q_min, b.q_max)
            if r.q_min_rad[j] < lo - abs(lo) * _REL or r.q_max_rad[j] > hi + abs(hi) * _REL:
                problems.append(f"{w}: robot limits [{r.q_min_rad[j]:g}, {r.q_max_rad[j]:g}] "
                                f"exceed the bridge's [{lo:g}, {hi:g}]")
            s = jmap.scale[j]
            if r.qd_max_rad_s[j] > s * b.qd_max * (1 + _REL):
                problems.append(f"{w}: robot.qd_max_rad_s {r.qd_max_rad_s[j]:g} exceeds the "
                                f"bridge's {s * b.qd_max:g}")
            if r.qdd_max_rad_s2[j] > s * b.qdd_max * (1 + _REL):
                problems.append(f"{w}: robot.qdd_max_rad_s2 {r.qdd_max_rad_s2[j]:g} exceeds the "
                                f"bridge's {s * b.qdd_max:g}")
        valid_ms = self.cfg.watchdog.command_valid_for_s * 1e3
        if valid_ms > info.max_validity_ms:
            problems.append(f"watchdog.command_valid_for_s = {valid_ms:g} ms exceeds the bridge's "
                            f"max_validity_ms {info.max_validity_ms:g}")
        if info.state_rate_hz * o.state_timeout_s < 2.0:
            problems.append(f"state_timeout_s {o.state_timeout_s:g} s is under two periods of the "
                            f"bridge's {info.state_rate_hz:g} Hz state")
        if problems:
            raise AdapterError("adapter toumai: bridge does not match the config\n"
                               + "\n".join(f"  {p}" for p in problems))
        return jmap

    # ------------------------------------------------------------------ lifecycle hooks

    def _on_configure(self) -> None:
        if self.session is None:
            raise AdapterError("adapter toumai: needs the daemon's Zenoh session")
        try:
            self._configure()
        except BaseException:
            self._undeclare()
            raise

    def _configure(self) -> None:
        s, o = self.session, self.opts
        deadline = time.monotonic() + o.connect_timeout_s
        rt, drop = zenoh.Priority.REAL_TIME, zenoh.CongestionControl.DROP
        self._pub_cmd = s.declare_publisher(self.bkeys.cmd, priority=rt, congestion_control=drop,
                                            express=False)
        self._pub_estop = s.declare_publisher(self.bkeys.estop, priority=rt,
                                              congestion_control=drop, express=False)
        if o.republish_joint_state:
            self._pub_js = s.declare_publisher(self.keys.joint_state, priority=rt,
                                               congestion_control=drop, express=False)
        self._sub_alive = s.liveliness().declare_subscriber(
            self.alive_key, self._on_alive, history=True)
        if not self._wait(lambda: self._alive, deadline):
            raise AdapterError(f"adapter toumai: no bridge liveliness token {self.alive_key} within "
                               f"{o.connect_timeout_s:g} s (is the bridge running and connected?)")
        reply = self._query("info", None, max(deadline - time.monotonic(), 0.05))
        if reply is None:
            raise AdapterError(f"adapter toumai: the bridge did not answer 'info' on "
                               f"{self.bkeys.ctl} within {o.connect_timeout_s:g} s")
        if not reply.ok or reply.info is None:
            raise AdapterError(f"adapter toumai: the bridge refused 'info': {reply.reason} "
                               f"(code {reply.code})")
        self.map = self._check_info(reply.info)
        self.info = reply.info
        self._sub_state = s.declare_subscriber(self.bkeys.state, self._on_state)
        if not self._wait(lambda: self._state is not None, deadline):
            with self._lock:
                why = self._last_invalid or "none received"
            raise AdapterError(f"adapter toumai: no valid bridge state on {self.bkeys.state} "
                               f"within {o.connect_timeout_s:g} s ({why})")
        _log.info("toumai bridge %s %s: %d joints, state %.0f Hz, session %s", reply.info.model,
                  reply.info.version, len(reply.info.joints), reply.info.state_rate_hz,
                  self.session_id)

    def _on_activate(self) -> None:
        o = self.opts
        with self._lock:
            self._fault = None
            self._confirmed = False
            self._nonce = None
            link = self._link_problem(time.monotonic())
        if link is not None:
            raise AdapterError(f"adapter toumai: cannot enable: {link}")
        nonce = secrets.randbelow(INT63_MAX) + 1
        deadline = time.monotonic() + o.enable_timeout_s
        reply = self._query("enable", nonce, o.enable_timeout_s)
        if reply is None:
            self._release(nonce)
            raise AdapterError(f"adapter toumai: the bridge did not answer the enable request on "
                               f"{self.bkeys.ctl} within {o.enable_timeout_s:g} s")
        if not reply.ok:
            raise AdapterError(f"adapter toumai: the bridge refused enable: {reply.reason or '?'} "
                               f"(code {reply.code})")
        if reply.nonce != nonce:
            self._release(nonce)
            raise AdapterError(f"adapter toumai: enable reply carries nonce {reply.nonce}, "
                               f"sent {nonce}")

        def confirmed() -> bool:
            st = self._state
            return (st is not None and st.mode is Mode.ENABLED and st.nonce == nonce
                    and st.session == self.session_id)

        if not self._wait(confirmed, deadline):
            self._release(nonce)
            raise AdapterError(f"adapter toumai: the bridge accepted the enable but no state "
                               f"confirmed it within {o.enable_timeout_s:g} s")
        with self._lock:
            st, q = self._state, self._q_rad
            assert st is not None and q is not None
            self.tracking.reset(q, st.stamp_ns)
            self._nonce = nonce
            self._confirmed = True

    def _on_deactivate(self) -> None:
        with self._lock:
            nonce, self._nonce, self._confirmed = self._nonce, None, False
        if nonce is not None:
            self._release(nonce, timeout_s=min(self.opts.enable_timeout_s, 0.5))

    def _on_close(self) -> None:
        self._undeclare()

    # ------------------------------------------------------------------ commands

    def _on_write(self, qd_rad_s: Array, valid_until_ns: int) -> None:
        now = time.monotonic()
        with self._lock:
            if self._fault is None:
                problem = self._link_problem(now) or self._bridge_problem()
                if problem is not None:
                    self._latch(problem)
            fault = self._fault
            nonce = self._nonce
        if fault is not None or nonce is None or self.map is None:
            self._send(self._zero_bridge_m(), valid_until_ns, nonce)
            if np.any(qd_rad_s != 0.0):
                self.counters["fault_refused"] += 1
                raise AdapterError(f"adapter toumai: command refused: {fault or 'not enabled'}")
            return
        self._send(self.map.qd_to_bridge(qd_rad_s), valid_until_ns, nonce, qd_rad_s)

    def _send(self, qd_bridge: Array, valid_until_ns: int, nonce: int | None,
              qd_rad_s: Array | None = None) -> None:
        """Publish one command (no-op before configure / without an enable); never blocks."""
        pub = self._pub_cmd
        if pub is None or nonce is None:
            return
        with self._lock:
            seq, stamp_ns = self._seq_cmd(), time.time_ns()
            pub.put(encode_command(qd_bridge, valid_until_ns, session=self.session_id,
                                   nonce=nonce, seq=seq, stamp_ns=stamp_ns))
            self.counters["cmd_sent"] += 1
            if self._confirmed:
                self.tracking.command(np.zeros(self.n) if qd_rad_s is None else qd_rad_s,
                                      stamp_ns, valid_until_ns)

    def _on_read(self) -> list[tuple[str, bytes]]:
        with self._lock:
            new, self._new_js = self._new_js, None
        if new is None:
            return []
        q, qd, stamp = new
        payload = encode_joint_state(q, qd, seq=self._seq_js(), stamp_ns=stamp)
        pub = self._pub_js
        if pub is not None:  # for observers; no lock held here
            pub.put(payload)
            self.counters["joint_state_republished"] += 1
        return [("in/joint_state", payload)]

    def _on_stop(self) -> None:
        with self._lock:
            nonce = self._nonce
        self._send(self._zero_bridge_m(), time.time_ns() + self.valid_for_ns, nonce)

    def _on_estop(self) -> None:
        pub = self._pub_estop
        if pub is not None:
            for _ in range(3):
                with self._lock:
                    seq = self._seq_estop()
                pub.put(encode_estop(session=self.session_id, reason="lapctl estop", seq=seq,
                                     stamp_ns=time.time_ns()))
        self._on_stop()
        with self._lock:
            self._nonce = None
            self._confirmed = False

    def _zero_bridge_m(self) -> Array:
        return np.zeros(self.map.m if self.map is not None else self.n)

    # ------------------------------------------------------------------ health

    def _health(self) -> tuple[bool, str]:
        if self.lifecycle in (Lifecycle.UNCONFIGURED, Lifecycle.FINALIZED):
            return True, ""
        now = time.monotonic()
        with self._lock:
            if self._fault is not None:
                return False, self._fault
            problem = self._link_problem(now) or self._bridge_problem()
            if problem is not None and self._confirmed:
                self._latch(problem)
            st = self._state
            if st is not None:
                self.counters["bridge_rejected"] = st.rejected
        return (problem is None), problem or ""

    @property
    def fault(self) -> str | None:
        """The latched fault (None while healthy)."""
        with self._lock:
            return self._fault

    @property
    def bridge_state(self) -> BridgeState | None:
        """The newest valid bridge state (bridge units)."""
        with self._lock:
            return self._state

    @property
    def q_rad(self) -> Array | None:
        """The newest measured joint positions, lapctl order [rad or m]."""
        with self._lock:
            return None if self._q_rad is None else self._q_rad.copy()

    def summary(self) -> dict[str, Any]:
        """Counters, the bridge model and the last fault."""
        return {"bridge": None if self.info is None else f"{self.info.model} {self.info.version}",
                "session": self.session_id, "fault": self.fault, "counters": dict(self.counters)}

    # ------------------------------------------------------------------ internals (under _lock)

    def _link_problem(self, now: float) -> str | None:
        if not self._alive:
            return f"bridge_lost: liveliness token {self.alive_key} is gone"
        if self._invalid_streak >= self.opts.invalid_state_limit:
            return f"state_invalid: {self._invalid_streak} bad states in a row ({self._last_invalid})"
        if self._state_mono is None:
            return "state_stale: no bridge state yet"
        age = now - self._state_mono
        if age > self.opts.state_timeout_s:
            return f"state_stale: no bridge state for {age * 1e3:.0f} ms"
        return None

    def _bridge_problem(self) -> str | None:
        st = self._state
        if st is None:
            return None
        if st.faults:
            return "bridge_fault: " + "; ".join(f.describe() for f in st.faults)
        if self._confirmed and (st.mode is not Mode.ENABLED or st.nonce != self._nonce
                                or st.session != self.session_id):
            return (f"enable_lost: bridge is {st.mode.value}, held by "
                    f"{st.session or 'nobody'}")
        return None

    def _latch(self, problem: str) -> None:
        if self._fault is None:
            self._fault = problem
            self.counters["faults"] += 1
            self.message = problem
            _log.error("toumai adapter fault: %s", problem)

    # ------------------------------------------------------------------ callbacks (Zenoh threads)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        try:
            self._handle_alive(sample)
        except Exception as e:  # a callback must not raise into Zenoh
            self._callback_failed("liveliness", e)

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            self._handle_state(sample)
        except Exception as e:  # a callback must not raise into Zenoh
            self._callback_failed("state", e)

    def _callback_failed(self, what: str, e: Exception) -> None:
        with self._lock:
            self.counters["errors"] += 1
            first = self.counters["errors"] == 1
        if first:
            _log.error("toumai %s callback failed: %s: %s", what, type(e).__name__, e)

    def _handle_alive(self, sample: zenoh.Sample) -> None:
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            self._alive = alive
            if not alive and self._confirmed:
                self._latch(f"bridge_lost: liveliness token {self.alive_key} is gone")

    def _handle_state(self, sample: zenoh.Sample) -> None:
        now = time.monotonic()
        jmap = self.map
        if jmap is None:
            return
        try:
            st = decode_state(sample.payload.to_bytes(), jmap.m)
        except DecodeError as e:
            with self._lock:
                self._invalid_streak += 1
                self._last_invalid = str(e)
                self.counters["state_invalid"] += 1
            return
        q = jmap.q_to_lapctl(st.q)
        qd = jmap.qd_to_lapctl(st.qd)
        with self._lock:
            prev = self._state
            if prev is not None and st.stamp_ns < prev.stamp_ns:
                self.counters["state_out_of_order"] += 1
                return
            self._invalid_streak = 0
            self._state, self._state_mono, self._q_rad = st, now, q
            self.counters["state_rx"] += 1
            if self._confirmed and self._fault is None:
                problem = self._bridge_problem()
                if problem is None:
                    over = self.tracking.update(q, st.stamp_ns)
                    if over is not None:
                        j, err = over
                        problem = (f"tracking: joint {j} ({self.opts.joints[j].name}) is "
                                   f"{err:.3f} from the commanded motion (tolerance "
                                   f"{self.tracking.tolerance[j]:g})")
                if problem is not None:
                    self._latch(problem)
            self._new_js = (q, qd, st.stamp_ns)

    # ------------------------------------------------------------------ internals (no lock held)

    def _wait(self, cond: Any, deadline: float) -> bool:
        while True:
            with self._lock:
                if cond():
                    return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(_POLL_S)

    def _query(self, op: str, nonce: int | None, timeout_s: float) -> CtlReply | None:
        """The bridge's reply to ``op`` within ``timeout_s``; None when nothing answered."""
        with self._lock:
            seq = self._seq_ctl()
        payload = encode_ctl_request(op, session=self.session_id, nonce=nonce, seq=seq,
                                     stamp_ns=time.time_ns())
        try:
            replies = self.session.get(self.bkeys.ctl, payload=payload, timeout=timeout_s)
        except Exception as e:
            raise AdapterError(f"adapter toumai: query {op} failed: {type(e).__name__}: {e}") from e
        for r in replies:
            if r.ok is None:
                continue
            try:
                rep = decode_ctl_reply(r.ok.payload.to_bytes())
            except DecodeError as e:
                raise AdapterError(f"adapter toumai: invalid '{op}' reply from the bridge: {e}") from e
            if rep.op == op:
                return rep
        return None

    def _release(self, nonce: int, timeout_s: float = 0.2) -> None:
        """Best-effort ``disable`` for ``nonce`` (the bridge also brakes by itself)."""
        try:
            rep = self._query("disable", nonce, timeout_s)
        except AdapterError as e:
            rep = None
            self.message = str(e)
        if rep is None or not rep.ok:
            why = "no answer" if rep is None else f"{rep.reason} (code {rep.code})"
            _log.warning("toumai: disable not confirmed by the bridge: %s", why)

    def _undeclare(self) -> None:
        ents = (self._sub_state, self._sub_alive, self._pub_js, self._pub_estop, self._pub_cmd)
        self._sub_state = self._sub_alive = self._pub_js = self._pub_estop = self._pub_cmd = None
        for ent in ents:
            if ent is not None:
                with contextlib.suppress(Exception):
                    ent.undeclare()
