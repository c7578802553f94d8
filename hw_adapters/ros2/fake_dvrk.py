"""A fake dVRK in pure Zenoh: an ECM and its PSMs as the ROS 2 side shows them, in both profiles.

It behaves as sawIntuitiveResearchKit's arm and the cisst-ros CRTK bridge do (docs/ros2.md
section 6 lists what only the real arm can show):

- topics of ``/ECM`` (``measured_js``, ``setpoint_js``, ``measured_cp``, ``operating_state``,
  ``error``, ``warning``; it takes ``servo_jp``, ``state_command``, ``hold``) and
  ``/PSM<k>/measured_cp``, CDR through rosbags, keys and attachments of the configured profile;
- a non-latched topic is published only while a subscriber is matched (``bridge``: a Zenoh
  subscriber matches the key, which makes zenoh-bridge-ros2dds create the DDS reader;
  ``rmw_zenoh``: an ``MS`` liveliness token of that topic, type and hash exists); in rmw_zenoh a
  command without an attachment is dropped, as rmw_zenoh's subscribers do;
- ``operating_state`` is latched (an AdvancedPublisher with a cache) and published on change;
- the state machine DISABLED -> POWERING -> ENABLED -> CALIBRATING_ENCODERS ->
  ENCODERS_BIASED (the homing trap: ENABLED, homed, not busy for ``trap_s``) -> HOMING (busy;
  a trajectory to the home goal, (0, 0, 0.12 m, 0) as the kinematic simulation) -> HOMED;
- commands are ignored unless ENABLED and homed (a warning ``servo_jp, arm not ready``, at most
  every 2 s); ``servo_jp`` ignores the names (the arm's order), clips to the joint limits and
  sets the setpoint; the measured position follows it with lag ``lag_s`` and the velocity
  feed-forward; a setpoint further than the tracking tolerance from the measured position
  faults the arm (``error``: PID tracking error); ``hold`` holds the current setpoint;
- the PSM tips move along the two-tool EndoVis'15 tracks (the scenario
  ``endovis-two-tools-kinematics``), placed in front of the camera at the home pose, reported
  in each PSM's base frame (``PSM<k>_base``) through the configured registration;
- optionally (on by default) an endoscope tool detector: ``in/keypoints`` of lapctl's wire
  contract at 30 Hz, the true tips projected through the ECM's camera, with pixel noise.

Run beside the daemon::

    lapctl-fake-dvrk --config lapctl:dvrk-ros2.toml
    lapctl run --config lapctl:dvrk-ros2.toml --enable
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hw_adapters.ros2.cdr import (
    EMPTY,
    JOINT_STATE,
    OPERATING_STATE,
    POSE_STAMPED,
    STRING,
    STRING_STAMPED,
    CdrError,
    RosTypes,
)
from hw_adapters.ros2.options import Ros2Options
from hw_adapters.ros2.transport import (
    LATCHED_QOS,
    STREAM_QOS,
    Graph,
    RosNode,
    RosPublisher,
    RosSubscriber,
    TopicLayout,
)
from lapctl.camera.eye_in_hand import EyeInHand
from lapctl.config.models import LapctlConfig
from lapctl.eval.metrics import inside_fov
from lapctl.kinematics.transforms import invert_transform
from lapctl.messages import Keypoint, KeypointFrame
from lapctl.sim.paths import SampledPath
from lapctl.sim.replay import endovis_path
from lapctl.sim.scenario import EndoVisInstrument, load_scenario
from lapctl.wire.encode import Sequencer, encode_keypoints
from lapctl.wire.keys import keys, root_for

Array = NDArray[np.float64]
#: The kinematic simulation's ECM homing goal (mtsIntuitiveResearchKitECM::SetGoalHomingArm).
ECM_HOME_GOAL = (0.0, 0.0, 0.12, 0.0)
#: The tracks the PSMs follow (the scenario's two EndoVis instruments).
TRACKS_SCENARIO = "endovis-two-tools-kinematics"
_WARN_EVERY_S = 2.0
_log = logging.getLogger("lapctl.fake_dvrk")


@dataclass(frozen=True)
class FakeTiming:
    """How long each phase of the fake arm takes [s]."""

    powering_s: float = 0.1
    calibrating_s: float = 0.2
    trap_s: float = 0.05
    homing_speed: float = 0.5     # [rad/s or m/s] along the homing trajectory
    min_homing_s: float = 0.5


@dataclass
class Snapshot:
    """The fake's ground truth (tests)."""

    state: str
    arm_state: str
    homed: bool
    busy: bool
    q_measured: Array
    q_setpoint: Array
    accepted: int
    ignored: int
    holds: int


@dataclass
class _Servo:
    mono: float        # receive time (monotonic) [s]
    stamp_ns: int      # the sender's header stamp [ns]
    target: Array
    moved: bool


@dataclass
class TipScore:
    """Per tip: ticks scored, inside the FoV disk, inside the image."""

    n: int = 0
    in_fov: int = 0
    in_image: int = 0

    def as_dict(self) -> dict[str, float | int]:
        return {"n": self.n, "in_fov": self.in_fov / self.n if self.n else 0.0,
                "in_image": self.in_image / self.n if self.n else 0.0}


@dataclass
class _Psm:
    arm: str
    tool_id: str
    frame_id: str
    path: SampledPath
    T_cam_home: Array
    T_base_in_psm: Array
    pub: RosPublisher | None = None
    p_base: Array = field(default_factory=lambda: np.zeros(3))
    last_stamp_ns: int = 0


class FakeDvrk:
    """The fake arms on ``session`` (configured by ``cfg``'s ros2 adapter options)."""

    def __init__(self, session: Any, cfg: LapctlConfig, *, rate_hz: float = 100.0,
                 timing: FakeTiming | None = None, lag_s: float = 0.01,
                 home_goal: tuple[float, ...] = ECM_HOME_GOAL, camera: bool = True,
                 camera_rate_hz: float = 30.0, camera_noise_px: float = 1.0,
                 loop_tracks: bool = False, seed: int = 0, own_session: bool = False,
                 start_q: tuple[float, ...] | None = None) -> None:
        if cfg.adapter is None or cfg.adapter.name != "ros2":
            raise ValueError("the fake dVRK needs a config with [adapter] name = \"ros2\"")
        self.session = session
        self.cfg = cfg
        self.opts = Ros2Options.model_validate(dict(cfg.adapter.options))
        o = self.opts
        self.types = RosTypes(o.distro)
        self.layout = TopicLayout(o.profile, self.types, o.bridge_namespace, o.domain_id)
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / self.rate_hz
        self.timing = timing or FakeTiming()
        self.lag_s = float(lag_s)
        self.own_session = own_session
        self.loop_tracks = loop_tracks
        self.rng = np.random.default_rng(seed)
        r = cfg.robot
        self.joints = tuple(o.joints)
        self.n = len(self.joints)
        self.q_min = np.asarray(r.q_min_rad, dtype=float)
        self.q_max = np.asarray(r.q_max_rad, dtype=float)
        self.tolerance = np.asarray(o.tracking_tolerance, dtype=float)
        self.home_goal = np.asarray(home_goal, dtype=float)
        self.model = EyeInHand.from_config(cfg)
        self.center = np.asarray(cfg.fov.center_px if cfg.fov.center_px is not None
                                 else (cfg.camera.u0_px, cfg.camera.v0_px), dtype=float)
        self.radius = float(cfg.fov.radius_px)
        q0 = np.asarray(start_q if start_q is not None else (0.0, 0.0, 0.05, 0.0), dtype=float)
        self.q_m = np.clip(q0[: self.n], self.q_min, self.q_max)
        self.q_sp = self.q_m.copy()
        self.v_ff = np.zeros(self.n)
        self.v_m = np.zeros(self.n)
        self.goal = self.q_sp.copy()
        # Arm state (sawIntuitiveResearchKit's names).
        self.arm_state = "DISABLED"
        self.powered = False
        self.biased = False
        self._desired = "DISABLED"
        self._phase_t = 0.0
        self._homing: tuple[Array, Array, float] | None = None  # (from, to, duration)
        self._paused_from: str | None = None
        self._last_op: tuple[str, bool, bool] | None = None
        self._last_warn = -math.inf
        self.t = 0.0
        self._dt_step = 0.0
        self._track_t0: float | None = None
        self._scoring = False
        self.scores: dict[str, TipScore] = {}
        self.accepted = 0
        self.crashed = ""
        self.homings = 0
        self.ignored = 0
        self.holds = 0
        self.undecodable = 0
        self.errors_sent: list[str] = []
        self.servo_log: list[_Servo] = []
        self.hold_log: list[float] = []
        self._pause_measured_until = -math.inf
        #: Samples published per topic (tests: nothing while no subscriber is matched).
        self.published: dict[str, int] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        # Camera (the endoscope's tool detector, lapctl wire contract).
        self.camera_on = camera
        self.camera_every = max(1, round(self.rate_hz / camera_rate_hz))
        self.camera_noise_px = float(camera_noise_px)
        self._seq_kp = Sequencer()
        self._kp_pub: Any = None
        # ROS side.
        self.node = RosNode(session, self.layout, "dvrk_ecm", node_id=0)
        self.graph = Graph(session, o.domain_id) if o.profile == "rmw_zenoh" else None
        t = o.topic
        n = self.node
        self.pubs: dict[str, RosPublisher] = {
            "measured_js": n.publisher(t("measured_js"), JOINT_STATE, STREAM_QOS),
            "setpoint_js": n.publisher(t("setpoint_js"), JOINT_STATE, STREAM_QOS),
            "measured_cp": n.publisher(f"/{o.arm}/measured_cp", POSE_STAMPED, STREAM_QOS),
            "operating_state": n.publisher(t("operating_state"), OPERATING_STATE, LATCHED_QOS),
            "error": n.publisher(t("error"), STRING, STREAM_QOS),
            "warning": n.publisher(t("warning"), STRING, STREAM_QOS),
        }
        self.subs: dict[str, RosSubscriber] = {
            "servo_jp": n.subscriber(t("servo_jp"), JOINT_STATE, STREAM_QOS, 64),
            "state_command": n.subscriber(t("state_command"), STRING_STAMPED, STREAM_QOS, 64),
            "hold": n.subscriber(t("hold"), EMPTY, STREAM_QOS, 64),
        }
        self.psms = self._make_psms()
        if camera:
            self._kp_pub = session.declare_publisher(keys(root_for(cfg.robot.name)).keypoints)
        self._publish_operating_state(force=True)

    # ------------------------------------------------------------------ set-up

    def _make_psms(self) -> list[_Psm]:
        scn = load_scenario(TRACKS_SCENARIO)
        tracks = [i for i in scn.instruments if isinstance(i, EndoVisInstrument)]
        T_cam_home = self.model.camera_pose(self.home_goal)
        out = []
        for k, p in enumerate(self.opts.psms):
            spec = tracks[k % len(tracks)]
            path = endovis_path(spec, self.model.camera)
            T_psm = p.registration()
            pub = self.node.publisher(f"/{p.arm}/{p.topic}", POSE_STAMPED, STREAM_QOS)
            out.append(_Psm(p.arm, p.id, p.expected_frame, path, T_cam_home,
                            invert_transform(T_psm), pub))
            self.scores[p.id] = TipScore()
        return out

    # ------------------------------------------------------------------ running

    def start(self) -> FakeDvrk:
        """Run the arm loop on its own thread."""
        self._thread = threading.Thread(target=self._run, name="fake-dvrk", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the loop, undeclare everything (closes the session when it owns it)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        if self.graph is not None:
            self.graph.undeclare()
        self.node.close()
        if self._kp_pub is not None:
            with contextlib.suppress(Exception):
                self._kp_pub.undeclare()
        if self.own_session:
            with contextlib.suppress(Exception):
                self.session.close()

    def _run(self) -> None:
        self.run_for(None)

    def run_for(self, duration_s: float | None) -> None:
        """Run until :meth:`stop_running` or ``duration_s``. The arm's time is the wall clock
        (a step that comes late integrates the time that passed)."""
        t0 = time.monotonic() - self.t
        end = None if duration_s is None else time.monotonic() + duration_s
        t_next = time.monotonic()
        k = 0
        while not self._stop.is_set() and (end is None or time.monotonic() < end):
            with self._lock:
                try:
                    self._step(k, time.monotonic() - t0)
                except Exception as e:  # a bug of the fake: say it loudly, stop the arm
                    self.crashed = f"{type(e).__name__}: {e}"
                    _log.exception("fake dVRK: step %d failed; the fake stops", k)
                    return
            k += 1
            t_next += self.dt
            delay = t_next - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                t_next = time.monotonic()  # behind: do not run a burst of catch-up steps

    def stop_running(self) -> None:
        self._stop.set()

    # ------------------------------------------------------------------ test hooks

    def inject_error(self, text: str = "ECM: PID tracking error (injected)",
                     fault: bool = True) -> None:
        """Publish ``text`` on ``error`` (and go to FAULT, as the arm does on its errors)."""
        with self._lock:
            self._error(text, fault)

    def command(self, text: str) -> None:
        """A ``state_command`` as if it came over ROS (the console's ``disable``, ...)."""
        with self._lock:
            self._state_command(text)

    def pause_measured(self, duration_s: float) -> None:
        """Publish no ``measured_js`` for ``duration_s``."""
        with self._lock:
            self._pause_measured_until = time.monotonic() + duration_s

    def snapshot(self) -> Snapshot:
        with self._lock:
            st, homed, busy = self._operating_state()
            return Snapshot(st, self.arm_state, homed, busy, self.q_m.copy(), self.q_sp.copy(),
                            self.accepted, self.ignored, self.holds)

    def moves_after(self, mono: float) -> int:
        """``servo_jp`` commands accepted after ``mono`` (monotonic [s]) that moved the setpoint."""
        with self._lock:
            return sum(1 for s in self.servo_log if s.mono > mono and s.moved)

    def summary(self) -> dict[str, Any]:
        """Ground truth of the run: per tip in-view fractions, commands, faults."""
        with self._lock:
            st, homed, _ = self._operating_state()
            return {"profile": self.opts.profile, "state": st, "arm_state": self.arm_state,
                    "homed": homed, "tips": {k: v.as_dict() for k, v in self.scores.items()},
                    "servo_jp_accepted": self.accepted, "servo_jp_ignored": self.ignored,
                    "holds": self.holds, "undecodable": self.undecodable,
                    "dropped_no_attachment": sum(s.dropped_no_attachment
                                                 for s in self.subs.values()),
                    "errors": list(self.errors_sent), "track_s": self._track_time(),
                    "crashed": self.crashed,
                    "q_measured": self.q_m.tolist()}

    # ------------------------------------------------------------------ the arm

    def _operating_state(self) -> tuple[str, bool, bool]:
        """(state, is_homed, is_busy) as the arm reports it."""
        homed = self.powered and self.biased  # the ECM's is_homed()
        s = self.arm_state
        if s == "DISABLED":
            return "DISABLED", homed, False
        if s == "POWERING":
            return "DISABLED", homed, True
        if s == "FAULT":
            return "FAULT", homed, False
        if s == "PAUSED":
            return "PAUSED", homed, False
        busy = s in ("CALIBRATING_ENCODERS", "HOMING")
        return "ENABLED", homed, busy

    def _ready(self) -> bool:
        st, homed, _ = self._operating_state()
        return st == "ENABLED" and homed

    def _enter(self, state: str) -> None:
        self.arm_state = state
        self._phase_t = self.t
        if state == "HOMING":
            self.homings += 1
            dist = float(np.max(np.abs(self.home_goal - self.q_sp)))
            dur = max(self.timing.min_homing_s, dist / self.timing.homing_speed)
            self._homing = (self.q_sp.copy(), self.home_goal.copy(), dur)
        if state == "HOMED" and self._track_t0 is None:
            self._track_t0 = self.t
        self._publish_operating_state()

    def _error(self, text: str, fault: bool) -> None:
        self.errors_sent.append(text)
        self._put("error", self.types.string(text))
        if fault:
            self.goal = self.q_sp.copy()
            self.v_ff = np.zeros(self.n)
            self._enter("FAULT")

    def _warn(self, text: str) -> None:
        if self.t - self._last_warn >= _WARN_EVERY_S:
            self._last_warn = self.t
            self._put("warning", self.types.string(text))

    def _state_command(self, cmd: str) -> None:
        s = self.arm_state
        if cmd == "enable":
            if s in ("DISABLED", "FAULT"):
                self._desired = "ENABLED"
                self._enter("POWERING")
        elif cmd == "home":
            self._desired = "HOMED"
            if s in ("DISABLED", "FAULT"):
                self._enter("POWERING")
            elif s == "ENABLED":
                self._enter("CALIBRATING_ENCODERS")
        elif cmd == "disable":
            self.powered = False
            self._desired = "DISABLED"
            self._enter("DISABLED")
        elif cmd == "pause":
            if s not in ("DISABLED", "FAULT", "PAUSED"):
                self._paused_from = s
                self._enter("PAUSED")
        elif cmd == "resume":
            if s == "PAUSED" and self._paused_from is not None:
                self._enter(self._paused_from)
        else:
            self._warn(f"ECM: {cmd} doesn't seem to be a valid state_command")

    def _advance_state(self) -> None:
        s, dt_phase, tm = self.arm_state, self.t - self._phase_t, self.timing
        if s == "POWERING" and dt_phase >= tm.powering_s:
            self.powered = True
            self._enter("ENABLED")
        elif s == "ENABLED" and self._desired == "HOMED":
            self._enter("CALIBRATING_ENCODERS")
        elif s == "CALIBRATING_ENCODERS" and dt_phase >= tm.calibrating_s:
            self.biased = True
            self._enter("ENCODERS_BIASED")      # the trap: ENABLED, homed, not busy
        elif s == "ENCODERS_BIASED" and dt_phase >= tm.trap_s:
            self._enter("HOMING")
        elif s == "HOMING" and self._homing is not None:
            q0, q1, dur = self._homing
            x = min(dt_phase / dur, 1.0)
            sm = x * x * x * (10 - 15 * x + 6 * x * x)   # min-jerk
            self.goal = q0 + (q1 - q0) * sm
            self.v_ff = np.zeros(self.n)
            if x >= 1.0 and np.all(np.abs(self.q_m - q1) < 1e-3):
                self._homing = None
                self._enter("HOMED")

    def _apply_commands(self) -> None:
        for raw in self.subs["state_command"].drain(64):
            try:
                _, cmd = self.types.decode_string_stamped(raw)
            except CdrError:
                self.undecodable += 1
                continue
            self._state_command(cmd)
        for raw in self.subs["hold"].drain(64):
            try:
                self.types.decode_empty(raw)
            except CdrError:
                self.undecodable += 1
                continue
            self.holds += 1
            self.hold_log.append(time.monotonic())
            if self._ready():
                self.goal = self.q_sp.copy()
                self.v_ff = np.zeros(self.n)
        for raw in self.subs["servo_jp"].drain(64):
            try:
                m = self.types.decode_joint_state(raw)
            except CdrError:
                self.undecodable += 1
                continue
            if not self._ready():
                self.ignored += 1
                self._warn("ECM: servo_jp, arm not ready")
                continue
            if m.position.shape != (self.n,):
                self.ignored += 1
                self._warn(f"ECM: servo_jp, {m.position.shape[0]} positions for {self.n} joints")
                continue
            # The names are ignored: the order is the arm's.
            target = np.clip(m.position, self.q_min, self.q_max)
            moved = bool(np.any(np.abs(target - self.goal) > 1e-9))
            self.servo_log.append(_Servo(time.monotonic(), m.stamp_ns, target.copy(), moved))
            del self.servo_log[:-20000]
            if self.arm_state == "HOMING":
                continue   # the homing trajectory owns the setpoint
            self.goal = target
            self.v_ff = (m.velocity.copy() if m.velocity.shape == (self.n,)
                         else np.zeros(self.n))
            self.accepted += 1
            if not self._scoring:
                self._scoring = True

    def _physics(self) -> None:
        """Setpoint = goal; measured follows with lag ``lag_s`` and the feed-forward."""
        pid_on = self.arm_state in ("ENCODERS_BIASED", "HOMING", "HOMED")
        if not self.powered or self.arm_state in ("DISABLED", "POWERING"):
            self.v_m = np.zeros(self.n)
            return
        self.q_sp = self.goal.copy()
        dt = self._dt_step
        if dt <= 0.0:
            return
        a = 1.0 - math.exp(-dt / self.lag_s)
        q_prev = self.q_m.copy()
        self.q_m = self.q_m + self.v_ff * dt * (1.0 - a) + (self.q_sp - self.q_m) * a
        self.v_m = (self.q_m - q_prev) / dt
        if pid_on:
            err = np.abs(self.q_sp - self.q_m)
            over = err - self.tolerance
            j = int(np.argmax(over))
            if over[j] > 0:
                self._error(f"ECM: PID tracking error on joint {j} ({self.joints[j]}): "
                            f"{err[j]:.3f} > {self.tolerance[j]:g}", True)

    def _step(self, k: int, t: float) -> None:
        """One step at arm time ``t`` [s] (``k``: the step's index)."""
        self._dt_step = min(max(t - self.t, 0.0), 0.1)
        self.t = t
        if self.graph is not None:
            self.graph.poll()
        self._apply_commands()
        self._advance_state()
        self._physics()
        self._update_tips()
        now = time.time_ns()
        if time.monotonic() >= self._pause_measured_until:
            self._put("measured_js", self.types.joint_state(self.joints, self.q_m, self.v_m,
                                                             stamp_ns=now))
        self._put("setpoint_js", self.types.joint_state(self.joints, self.q_sp, self.v_ff,
                                                         stamp_ns=now))
        T = self.model.arm.fk(self.q_m)
        self._put("measured_cp", self.types.pose_stamped(
            T[:3, 3], _quat(T[:3, :3]), stamp_ns=now, frame_id=f"{self.opts.arm}_base"))
        for p in self.psms:
            assert p.pub is not None
            if self._matched(p.pub):
                pp = p.T_base_in_psm[:3, :3] @ p.p_base + p.T_base_in_psm[:3, 3]
                p.pub.put(self.types.pose_stamped(pp, (0.0, 0.0, 0.0, 1.0), stamp_ns=now,
                                                  frame_id=p.frame_id), now)
                p.last_stamp_ns = now
                self.published[p.arm] = self.published.get(p.arm, 0) + 1
        if self._scoring:
            self._score()
        if self.camera_on and k % self.camera_every == 0:
            self._camera(now)

    def _track_time(self) -> float:
        if self._track_t0 is None:
            return 0.0
        t = self.t - self._track_t0
        if not self.loop_tracks or not self.psms:
            return t
        end = max(p.path.end_s for p in self.psms)
        if end <= 0:
            return 0.0
        k, r = divmod(t, end)
        return r if int(k) % 2 == 0 else end - r   # back and forth: no jump at the ends

    def _update_tips(self) -> None:
        t = self._track_time()
        for p in self.psms:
            T = p.T_cam_home
            pc = p.path.position(t)
            p.p_base = T[:3, :3] @ pc + T[:3, 3]

    def _score(self) -> None:
        T = self.model.camera_pose(self.q_m)
        cam = self.model.camera
        for p in self.psms:
            pc = T[:3, :3].T @ (p.p_base - T[:3, 3])
            sc = self.scores[p.tool_id]
            sc.n += 1
            if pc[2] <= 1e-6:
                continue
            s = cam.project(pc)
            if bool(inside_fov(s[None, :], self.center, self.radius)[0]):
                sc.in_fov += 1
            if 0 <= s[0] <= cam.width_px and 0 <= s[1] <= cam.height_px:
                sc.in_image += 1

    def _camera(self, now: int) -> None:
        if self._kp_pub is None or not self.psms:
            return
        T = self.model.camera_pose(self.q_m)
        cam = self.model.camera
        pts = []
        for p in self.psms:
            pc = T[:3, :3].T @ (p.p_base - T[:3, 3])
            if pc[2] <= self.cfg.camera.min_depth_m or pc[2] >= self.cfg.camera.max_depth_m:
                continue
            s = cam.project(pc) + self.rng.normal(0.0, self.camera_noise_px, 2)
            if 0 <= s[0] <= cam.width_px and 0 <= s[1] <= cam.height_px:
                pts.append(Keypoint(p.tool_id, float(s[0]), float(s[1]), float(pc[2]), 0.9))
        self._kp_pub.put(encode_keypoints(KeypointFrame(now, tuple(pts)), seq=self._seq_kp(),
                                          stamp_ns=now))

    # ------------------------------------------------------------------ publishing

    def _matched(self, pub: RosPublisher) -> bool:
        """Whether the arm's bridge counts a subscriber of ``pub``'s topic."""
        if self.graph is None:
            return pub.matched()
        return self.graph.count("MS", pub.topic, pub.typename, self.types) > 0

    def _put(self, name: str, cdr: bytes) -> None:
        pub = self.pubs[name]
        if name == "operating_state" or self._matched(pub):
            pub.put(cdr, time.time_ns())
            self.published[name] = self.published.get(name, 0) + 1

    def _publish_operating_state(self, force: bool = False) -> None:
        st = self._operating_state()
        if st == self._last_op and not force:
            return
        self._last_op = st
        self._put("operating_state", self.types.operating_state(*st, stamp_ns=time.time_ns()))


def _quat(R: Array) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of a rotation matrix."""
    tr = float(np.trace(R))
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        return ((R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s,
                0.25 * s)
    i = int(np.argmax(np.diag(R)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = math.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k]) * 2
    q = [0.0, 0.0, 0.0, 0.0]
    q[i] = 0.25 * s
    q[j] = (R[j, i] + R[i, j]) / s
    q[k] = (R[k, i] + R[i, k]) / s
    q[3] = (R[k, j] - R[j, k]) / s
    return (q[0], q[1], q[2], q[3])


# --------------------------------------------------------------------------- command line


def open_fake_session(cfg: LapctlConfig, endpoint: str) -> Any:
    """A client session to ``endpoint`` with timestamping on (the AdvancedPublisher of the
    latched topic needs it; the robot-side bridge and rmw_zenoh run with it too)."""
    import zenoh

    from lapctl.net.session import zenoh_config_dict

    conf = zenoh_config_dict(cfg.zenoh, "client", [], [endpoint])
    conf["timestamping"] = {"enabled": True}
    return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))


def main(argv: list[str] | None = None) -> int:
    """``lapctl-fake-dvrk``: run the fake dVRK beside a daemon."""
    from lapctl.config import load_config
    from lapctl.resources import resolve_ref

    ap = argparse.ArgumentParser(prog="lapctl-fake-dvrk", description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="lapctl:dvrk-ros2.toml",
                    help="the daemon's config (its [adapter] options: profile, topics, PSMs)")
    ap.add_argument("--connect", default=None,
                    help="the daemon's router endpoint (default: its first [zenoh] listen)")
    ap.add_argument("--profile", choices=("bridge", "rmw_zenoh"), default=None,
                    help="override the config's profile")
    ap.add_argument("--duration", type=float, default=None, help="stop after this many s")
    ap.add_argument("--no-camera", action="store_true",
                    help="publish no in/keypoints (another vision node does)")
    ap.add_argument("--camera-noise-px", type=float, default=1.0)
    ap.add_argument("--no-loop", action="store_true",
                    help="play the tracks once (default: back and forth)")
    ap.add_argument("--summary-json", type=Path, default=None,
                    help="write the ground truth (per tip in-view fractions) here at the end")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--connect-timeout", type=float, default=120.0,
                    help="wait this long for the daemon's router [s]")
    args = ap.parse_args(argv)

    cfg = load_config(resolve_ref(args.config, None))
    if args.profile is not None and cfg.adapter is not None:
        options = dict(cfg.adapter.options)
        options["profile"] = args.profile
        cfg = cfg.model_copy(update={"adapter": cfg.adapter.model_copy(
            update={"options": options})})
    endpoint = args.connect or cfg.zenoh.listen[0]
    deadline = time.monotonic() + args.connect_timeout
    while True:
        try:
            session = open_fake_session(cfg, endpoint)
            break
        except Exception as e:
            if time.monotonic() > deadline:
                print(f"fake dVRK: no Zenoh router at {endpoint}: {e}", file=sys.stderr)
                return 1
            time.sleep(0.5)
    fake = FakeDvrk(session, cfg, camera=not args.no_camera,
                    camera_noise_px=args.camera_noise_px, loop_tracks=not args.no_loop,
                    seed=args.seed, own_session=True)

    def _term(_sig: int, _frame: Any) -> None:
        fake.stop_running()

    signal.signal(signal.SIGTERM, _term)
    signal.signal(signal.SIGINT, _term)
    print(f"fake dVRK ({fake.opts.profile}, {fake.opts.distro}) on {endpoint}: /{fake.opts.arm} "
          f"and {', '.join('/' + p.arm for p in fake.opts.psms) or 'no PSM'}", file=sys.stderr)
    try:
        fake.run_for(args.duration)
    finally:
        summary = fake.summary()
        fake.close()
    if args.summary_json is not None:
        args.summary_json.write_text(json.dumps(summary, indent=2), encoding="utf-8")
    tips = ", ".join(f"{k} in view {v['in_fov'] * 100:.2f}%" for k, v in summary["tips"].items())
    print(f"fake dVRK: {summary['arm_state']}, {summary['servo_jp_accepted']} servo_jp "
          f"accepted; {tips}", file=sys.stderr)
    if summary["crashed"]:
        print(f"fake dVRK: crashed: {summary['crashed']}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
