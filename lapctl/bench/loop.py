"""The loop figures: period error at 100 Hz, the highest sustained rate, e2e latency over Zenoh.

An in-bench node runs the daemon's tick (:class:`lapctl.spine.Tick`: the daemon's mailboxes and
decoders, controller, supervisor, safety filter) on :class:`lapctl.spine.clock.FixedRateClock`,
with ``out/joint_velocity`` encoded and put on a REAL_TIME / DROP publisher by the node's arm.
It is not :class:`lapctl.daemon.node.Daemon` (no status, ctl or liveliness; the joint state is
the node's own kinematic plant, offered as ``in/joint_state`` in process): docs/performance.md
says so.

Overrun: a tick whose work ends after the next deadline (the next ``wait`` finds negative slack).
A VM pause is a tick that starts more than ``pause_ms`` late: counted apart, not an overrun.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from lapctl.bench.scene import CircleScene, SceneArm
from lapctl.bench.stats import summary_us
from lapctl.config.models import LapctlConfig
from lapctl.controller.controller import Controller
from lapctl.spine import Tick
from lapctl.spine.clock import FixedRateClock
from lapctl.spine.driver import InProcessLoop
from lapctl.wire.decode import parse_joint_velocity, unpack
from lapctl.wire.encode import encode_joint_state, encode_joint_velocity, encode_keypoints
from lapctl.wire.keys import keys, root_for
from lapctl.wire.limits import WireLimits

PAUSE_MS = 5.0


def free_port() -> int:
    """A free TCP port on 127.0.0.1 (chosen now; the caller binds it right away)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _session(mode: str, endpoint: str) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", f'"{mode}"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    side = "listen" if mode == "router" else "connect"
    conf.insert_json5(f"{side}/endpoints", f'["{endpoint}"]')
    return zenoh.open(conf)


@contextlib.contextmanager
def loopback_pair() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """A router session on a free loopback port and a client connected to it (both closed)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = _session("router", ep)
    try:
        client = _session("client", ep)
        try:
            time.sleep(0.3)  # let the client's link come up
            yield router, client
        finally:
            client.close()
    finally:
        router.close()


def command_publisher(session: zenoh.Session, key: str) -> Any:
    """The daemon's command publisher settings: REAL_TIME, congestion DROP, no express."""
    return session.declare_publisher(
        key, priority=zenoh.Priority.REAL_TIME,
        congestion_control=zenoh.CongestionControl.DROP, express=False)


@dataclass
class TickRecord:
    """What the node keeps per consumed keypoint (for the e2e latency)."""

    kp_seq: int
    tick_start_wall_ns: int
    cmd_seq: int


class BenchNode:
    """The daemon's tick (:class:`lapctl.spine.Tick`) on the bench: clock, keypoints through the
    tick's mailboxes, controller, supervisor, filter, and the command encoded and put on
    ``out/joint_velocity`` by the node's arm (a kinematic plant: ``q += qd dt``, its joint state
    offered each tick as ``in/joint_state``).

    ``keypoint_source`` None: keypoints come over Zenoh (``session`` must be given); else a
    callable ``now_ns -> frames`` (the scene, in process). ``trigger`` "clock" runs at
    ``cfg.loop.rate_hz``; "keypoint" runs a tick on each keypoint arrival (no tick wait);
    "frame" runs at ``cfg.loop.rate_hz`` with frame-aligned ticks (``loop.frame_wait_share``, a
    callback on ``in/keypoints`` wakes the clock, as in the daemon).
    """

    def __init__(
        self,
        cfg: LapctlConfig,
        controller: Controller,
        session: zenoh.Session | None,
        keypoint_source: Callable[[int], list[Any]] | None = None,
        trigger: str = "clock",
    ) -> None:
        self.cfg = cfg
        self.ctl = controller
        self.k = keys(root_for(cfg.robot.name))
        self.period_s = 1.0 / cfg.loop.rate_hz
        self.clock = FixedRateClock(
            self.period_s, frame_wait_s=cfg.loop.frame_wait_s if trigger == "frame" else 0.0)
        self._frame_event: threading.Event | None = (
            threading.Event() if trigger == "frame" else None)
        self._frame_sub: Any = None
        self.q = np.array(cfg.robot.q_home_rad, dtype=float)
        self.source = keypoint_source
        self.trigger = trigger
        self.sub: Any = None
        self.pub: Any = None
        if session is not None:
            handler: Any = (zenoh.handlers.FifoChannel(64) if trigger == "keypoint"
                       else zenoh.handlers.RingChannel(8))
            if keypoint_source is None:
                self.sub = session.declare_subscriber(self.k.keypoints, handler)
                if self._frame_event is not None:
                    ev = self._frame_event
                    self._frame_sub = session.declare_subscriber(
                        self.k.keypoints, lambda _sample: ev.set())
            self.pub = command_publisher(session, self.k.joint_velocity)
        self.arm = SceneArm(cfg.robot.n_joints, None if self.pub is None else self.pub.put,
                            clock=time.time_ns)
        self.tick = Tick(cfg, controller=controller, adapter=self.arm, clock=time.time_ns)
        # A latched fault is reset and autonomy enabled again, as SceneLoop does: counted.
        self.driver = InProcessLoop(self.tick, self, recover=True)
        self.records: list[TickRecord] = []
        self.late_ns: list[int] = []
        self.period_error_ns: list[int] = []
        self.slack_ns: list[int] = []
        self.work_ns: list[int] = []
        self.active = 0
        self._seq_js = 0
        self._seq_kp = 0
        self._qd = np.zeros(cfg.robot.n_joints)
        self._samples: list[Any] = []  # this tick's keypoint payloads from Zenoh
        self._stop = threading.Event()

    @property
    def ticks(self) -> int:
        """Ticks run so far."""
        return self.driver.k

    @property
    def recoveries(self) -> int:
        """Latched faults reset so far."""
        return self.driver.recoveries

    def messages(self, now_ns: int) -> list[tuple[str, bytes]]:
        """The node's plant (:class:`lapctl.spine.driver.Plant`): its joint state, then the
        keypoints received over Zenoh this tick or the source's frames due."""
        out = [("in/joint_state", encode_joint_state(self.q, self._qd, seq=self._seq_js,
                                                     stamp_ns=now_ns))]
        self._seq_js += 1
        out.extend(("in/keypoints", raw) for raw in self._samples)
        if self.source is not None:
            for fr in self.source(now_ns):
                out.append(("in/keypoints", encode_keypoints(fr, seq=self._seq_kp,
                                                             stamp_ns=now_ns)))
                self._seq_kp += 1
        return out

    def move(self, qd_rad_s: Any) -> None:
        """The kinematic plant: ``q += qd dt`` over one period."""
        self._qd = qd_rad_s
        self.q = self.q + qd_rad_s * self.period_s

    def stop(self) -> None:
        """End :meth:`run` after the current tick."""
        self._stop.set()

    def _tick(self, start_wall_ns: int, samples: list[Any]) -> None:
        t0 = time.perf_counter_ns()
        self._samples = samples
        seq = self.arm.seq
        step = self.driver.step(time.time_ns())
        res = step.result
        self.active += int(res.output is not None and res.output.active and res.allowed)
        if samples:  # the keypoints from Zenoh that the tick accepted (e2e latency)
            for ch, env in step.offered:
                if ch == "in/keypoints" and env is not None:
                    self.records.append(TickRecord(env.seq, start_wall_ns, seq))
        self.work_ns.append(time.perf_counter_ns() - t0)

    def run(self, duration_s: float) -> None:
        """Tick until ``duration_s`` has passed or :meth:`stop` is called."""
        end = time.monotonic_ns() + int(duration_s * 1e9)
        if self.trigger == "keypoint":
            while not self._stop.is_set() and time.monotonic_ns() < end:
                try:
                    raw = self.sub.recv()  # blocks until a keypoint arrives
                except Exception:
                    return  # the subscriber was undeclared
                self._tick(time.time_ns(), [raw.payload.to_bytes()])
            return
        clock = self.clock
        clock.start()
        while not self._stop.is_set():
            tick = clock.wait(self._frame_event)
            if tick.start_ns >= end:
                break
            if tick.index > 0:
                self.slack_ns.append(tick.slack_ns)
                self.period_error_ns.append(tick.period_error_ns)
            self.late_ns.append(tick.late_ns)
            start_wall = time.time_ns()
            samples: list[Any] = []
            if self.sub is not None:
                while (s := self.sub.try_recv()) is not None:
                    samples.append(s.payload.to_bytes())
            self._tick(start_wall, samples)

    def loop_figures(self) -> dict[str, Any]:
        """Period error, wake-up lateness, overruns and pauses of the last :meth:`run`."""
        pe = np.abs(np.asarray(self.period_error_ns, dtype=float)) / 1e3
        late = np.asarray(self.late_ns, dtype=float)
        slack = np.asarray(self.slack_ns, dtype=float)
        pause = late[1:] > PAUSE_MS * 1e6 if late.size > 1 else np.zeros(0, dtype=bool)
        over = slack < 0
        over_np = over & ~pause if pause.size == over.size else over  # pauses apart
        n = max(int(slack.size), 1)
        return {
            "rate_hz": self.cfg.loop.rate_hz,
            "ticks": self.ticks,
            "period_error_us": summary_us(pe),
            "wakeup_late_us": summary_us(late / 1e3),
            "work_us": summary_us(np.asarray(self.work_ns, dtype=float) / 1e3),
            "overruns": int(over_np.sum()),
            "overrun_share": float(over_np.sum()) / n,
            "pauses_over_5ms": int(pause.sum()),
            "skipped_deadlines": self.clock.skipped,
            "active_share": round(self.active / max(self.ticks, 1), 4),
            "fault_recoveries": self.recoveries,
        }


def with_rate(cfg: LapctlConfig, rate_hz: float) -> LapctlConfig:
    """A copy of ``cfg`` with ``loop.rate_hz = rate_hz`` (the models are frozen)."""
    return cfg.model_copy(update={"loop": cfg.loop.model_copy(update={"rate_hz": rate_hz})})


def run_loop(cfg: LapctlConfig, rate_hz: float, duration_s: float,
             gp_offline: tuple[Any, Any] | None, session: zenoh.Session | None) -> dict[str, Any]:
    """The full method (config preset and solver) at ``rate_hz`` for ``duration_s``, keypoints
    from the scene in process, commands published on ``session``."""
    c = with_rate(cfg, rate_hz)
    ctl = Controller(c, gp_offline=gp_offline)
    scene = CircleScene(c, seed=3)
    t_origin = time.time_ns()
    node = BenchNode(c, ctl, session,
                     keypoint_source=lambda now: _scene_frames(scene, node.q, now, t_origin))
    node.run(duration_s)
    return node.loop_figures()


def _scene_frames(scene: CircleScene, q: Any, now_ns: int, origin_ns: int) -> list[Any]:
    """The scene's frames due by wall time ``now_ns`` (scene time from ``origin_ns``), with the
    frame stamps moved back to wall time."""
    scene.q = q
    out = []
    for fr in scene.frames_due(now_ns - origin_ns):
        out.append(type(fr)(fr.frame_stamp_ns + origin_ns, fr.points))
    return out


def max_sustained_rate(
    cfg: LapctlConfig, rates_hz: list[float], duration_s: float,
    gp_offline: tuple[Any, Any] | None, session: zenoh.Session | None,
    max_overrun_share: float = 0.001, progress: Callable[[int], None] | None = None,
) -> tuple[float, dict[str, Any]]:
    """The highest of ``rates_hz`` (ascending; stops at the first failure) run for
    ``duration_s`` with an overrun share under ``max_overrun_share`` (pauses apart)."""
    best = 0.0
    per_rate: dict[str, Any] = {}
    for r in rates_hz:
        fig = run_loop(cfg, r, duration_s, gp_offline, session)
        per_rate[f"{r:g}"] = fig
        if progress is not None:
            progress(1)
        if fig["overrun_share"] < max_overrun_share:
            best = r
        else:
            break
    return best, per_rate


def e2e_latency(
    cfg: LapctlConfig, gp_offline: tuple[Any, Any] | None, n_frames: int, trigger: str,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Keypoint publish (client session) to the resulting ``out/joint_velocity`` received back
    (client session), through a router session holding the node, on loopback.

    ``trigger`` "clock": the node ticks at ``loop.rate_hz``; ``tick_wait`` = the consuming tick's
    start minus the publish. "keypoint": each arrival runs a tick at once (no tick wait), so the
    figure is inbound transport + decode + cycle + filter + publish + outbound transport.
    """
    align = "frame" if trigger == "frame" else "deadline"
    cfg = cfg.model_copy(update={"loop": cfg.loop.model_copy(update={"tick_align": align})})
    with loopback_pair() as (router, client):
        ctl = Controller(cfg, gp_offline=gp_offline)
        node = BenchNode(cfg, ctl, router, trigger=trigger)
        k = node.k
        pub = client.declare_publisher(k.keypoints)
        sub = client.declare_subscriber(k.joint_velocity, zenoh.handlers.FifoChannel(4096))
        scene = CircleScene(cfg, seed=5, latency_s=0.0)
        th = threading.Thread(target=node.run, args=(3600.0,), daemon=True)
        recv_list: list[tuple[int, bytes]] = []
        stop_rx = threading.Event()
        rx = threading.Thread(target=_receive, args=(sub, recv_list, stop_rx), daemon=True)
        th.start()
        rx.start()
        limits = WireLimits.from_config(cfg)
        recv: dict[int, int] = {}
        t_pub: dict[int, int] = {}
        frame_period_s = 1.0 / cfg.camera.frame_rate_hz
        rng = np.random.default_rng(7)
        t_origin = time.time_ns()
        try:
            for i in range(n_frames):
                # Random phase against the node's ticks, about the camera rate on average.
                time.sleep(frame_period_s * rng.uniform(0.5, 1.5))
                if progress is not None:
                    progress(1)
                scene.q = node.q
                now = time.time_ns()
                frames = scene.frames_due(now - t_origin) or []
                fr = frames[-1] if frames else None
                if fr is None:
                    continue
                fr = type(fr)(now, fr.points)
                t = time.time_ns()
                pub.put(encode_keypoints(fr, seq=i, stamp_ns=t))
                t_pub[i] = t
            time.sleep(0.05)
        finally:
            node.stop()
            if trigger == "keypoint":  # wake the node's blocking receive
                pub.put(encode_keypoints(scene_frame_now(scene, node.q), seq=n_frames + 1,
                                         stamp_ns=time.time_ns()))
            th.join(5.0)
            stop_rx.set()
            node.pub.put(encode_joint_velocity(np.zeros(cfg.robot.n_joints), 0, seq=_SENTINEL,
                                               stamp_ns=time.time_ns()))  # wake the receiver
            rx.join(5.0)
            pub.undeclare()
            sub.undeclare()
            if node.sub is not None:
                node.sub.undeclare()
            if node._frame_sub is not None:
                node._frame_sub.undeclare()
            node.pub.undeclare()
        for t, raw in recv_list:
            recv[parse_joint_velocity(unpack(raw), limits).seq] = t
        total, wait, after = [], [], []
        for rec in node.records:
            tp = t_pub.get(rec.kp_seq)
            tr = recv.get(rec.cmd_seq)
            if tp is None or tr is None:
                continue
            total.append((tr - tp) / 1e3)
            wait.append((rec.tick_start_wall_ns - tp) / 1e3)
            after.append((tr - rec.tick_start_wall_ns) / 1e3)
        return {
            "trigger": trigger,
            "frame_wait_s": cfg.loop.frame_wait_s if trigger == "frame" else 0.0,
            "ticks": node.ticks,
            "frame_started_share": round(node.clock.by_frame / max(node.ticks, 1), 4),
            "accel_limited_share": round(
                node.tick.filter.counters.get("accel_limited", 0) / max(node.ticks, 1), 4),
            "samples": len(total),
            "published": len(t_pub),
            "total_us": summary_us(total),
            "tick_wait_us": summary_us(wait),
            "after_tick_start_us": summary_us(after),
        }


_SENTINEL = 2**40


def scene_frame_now(scene: CircleScene, q: Any) -> Any:
    """One keypoint frame of the scene at the tip's current position, stamped now."""
    from lapctl.messages import Keypoint, KeypointFrame

    now = time.time_ns()
    s_px, d = scene.eye.project_base_point(q, scene.tip_in_base_m(0.0))
    return KeypointFrame(now, (Keypoint(scene.tip_id, float(s_px[0]), float(s_px[1]), float(d)),))


def _receive(sub: Any, out: list[tuple[int, bytes]], stop: threading.Event) -> None:
    """Blocking receive of every command; the time is taken at once, decoding comes later."""
    while not stop.is_set():
        try:
            s = sub.recv()
        except Exception:
            return  # undeclared
        out.append((time.time_ns(), s.payload.to_bytes()))
