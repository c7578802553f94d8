"""A closed-loop scene that keeps the controller active: a tip circling near the FoV edge.

The nominal arm is the plant (joint positions integrate the applied command). The tip moves on
a circle of ``radius_m`` about the optical axis of the start pose at ``depth_m`` (0.03 m at
0.08 m depth is about 390 px from the centre: beyond the 250 px comfort radius, inside the 420 px
FoV), once every ``period_s``, with a small 1.5 Hz jitter as in suturing. The camera follows, so the
dead-band presets are active most of the time (the share is reported). Keypoint frames come at the
camera rate, ``latency_s`` after capture, with Gaussian pixel noise.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from lapctl.camera.eye_in_hand import EyeInHand
from lapctl.config.models import LapctlConfig
from lapctl.messages import Keypoint, KeypointFrame
from lapctl.spine import ControllerPort, InProcessArm, Tick, TickResult
from lapctl.spine.driver import InProcessLoop, SimClock
from lapctl.wire.encode import encode_joint_state, encode_joint_velocity, encode_keypoints

Array = NDArray[np.float64]


class CircleScene:
    """Tip path, camera frames and the kinematic plant of one closed loop (sim time in ns)."""

    def __init__(
        self,
        cfg: LapctlConfig,
        seed: int = 0,
        radius_m: float = 0.03,
        depth_m: float = 0.08,
        period_s: float = 5.0,
        jitter_m: float = 0.002,
        latency_s: float = 0.03,
        noise_px: float = 1.0,
    ) -> None:
        self.cfg = cfg
        self.eye = EyeInHand.from_config(cfg)
        self.q = np.array(cfg.robot.q_home_rad, dtype=float)
        T = self.eye.camera_pose(self.q)
        self._R = T[:3, :3].copy()
        self._o = T[:3, 3] + self._R @ np.array([0.0, 0.0, depth_m])
        self.radius_m = radius_m
        self.period_s = period_s
        self.jitter_m = jitter_m
        self.latency_ns = round(latency_s * 1e9)
        self.frame_period_ns = round(1e9 / cfg.camera.frame_rate_hz)
        self.noise_px = noise_px
        self._rng = np.random.default_rng(seed)
        self._next_capture_ns = 0
        self._in_flight: list[tuple[int, KeypointFrame]] = []
        self.tip_id = cfg.estimator.tip_id

    def tip_in_base_m(self, t_s: float) -> Array:
        """The tip position in ``base`` [m] at sim time ``t_s``."""
        w = 2.0 * math.pi * t_s / self.period_s
        wj = 2.0 * math.pi * 1.5 * t_s
        x = self.radius_m * math.cos(w) + self.jitter_m * math.cos(wj)
        y = self.radius_m * math.sin(w) + self.jitter_m * math.sin(wj)
        return np.asarray(self._o + self._R @ np.array([x, y, 0.0]), dtype=float)

    def frames_due(self, now_ns: int) -> list[KeypointFrame]:
        """Frames captured so far whose latency has elapsed by ``now_ns`` (oldest first)."""
        while self._next_capture_ns <= now_ns:
            cap = self._next_capture_ns
            s_px, d = self.eye.project_base_point(self.q, self.tip_in_base_m(cap * 1e-9))
            s_px = s_px + self._rng.normal(0.0, self.noise_px, 2)
            kp = Keypoint(self.tip_id, float(s_px[0]), float(s_px[1]), float(d), 0.95)
            self._in_flight.append((cap + self.latency_ns, KeypointFrame(cap, (kp,))))
            self._next_capture_ns += self.frame_period_ns
        due = [f for t, f in self._in_flight if t <= now_ns]
        self._in_flight = [(t, f) for t, f in self._in_flight if t > now_ns]
        return due

    def apply(self, qd_rad_s: Array, dt_s: float) -> None:
        """Move the nominal arm by ``qd_rad_s`` for ``dt_s``."""
        self.q = self.q + np.asarray(qd_rad_s, dtype=float) * dt_s


class SceneArm(InProcessArm):
    """The scene's arm behind the tick (the hardware boundary of the bench): takes each command,
    hands it to ``publish`` (encoded as ``out/joint_velocity``, as the zenoh adapter sends it,
    stamped by ``clock``) and runs it until its validity."""

    name = "scene"

    def __init__(self, n: int, publish: Callable[[bytes], None] | None = None,
                 clock: Callable[[], int] = lambda: 0) -> None:
        super().__init__(n)
        self.publish = publish
        self.clock = clock
        self.seq = 0

    def write(self, qd_rad_s: Array, valid_until_ns: int) -> None:
        super().write(qd_rad_s, valid_until_ns)
        if self.publish is not None:
            self.publish(encode_joint_velocity(self.qd, valid_until_ns, seq=self.seq,
                                               stamp_ns=self.clock()))
        self.seq += 1


class ScenePlant:
    """The scene as the in-process driver's plant (:class:`lapctl.spine.driver.Plant`): its
    messages are the arm's joint state (the velocity it ran last as ``qd``) and the frames due,
    stamped at ``now_ns``; :meth:`move` moves the arm one period of ``dt_s``."""

    def __init__(self, scene: CircleScene, dt_s: float) -> None:
        self.scene = scene
        self.dt_s = dt_s
        self._qd = np.zeros(scene.q.size)
        self._seq_js = 0
        self._seq_kp = 0

    def messages(self, now_ns: int) -> list[tuple[str, bytes]]:
        out = [("in/joint_state", encode_joint_state(self.scene.q, self._qd, seq=self._seq_js,
                                                     stamp_ns=now_ns))]
        self._seq_js += 1
        for fr in self.scene.frames_due(now_ns):
            out.append(("in/keypoints", encode_keypoints(fr, seq=self._seq_kp, stamp_ns=now_ns)))
            self._seq_kp += 1
        return out

    def move(self, qd_rad_s: Array) -> None:
        self._qd = qd_rad_s
        self.scene.apply(qd_rad_s, self.dt_s)


class SceneLoop:
    """The shared tick (:class:`lapctl.spine.Tick`) closed over a :class:`CircleScene`, in sim
    time, by the in-process driver (:class:`lapctl.spine.driver.InProcessLoop`): each
    :meth:`step` offers the joint state and the due frames as wire messages, runs the tick
    (autonomy enabled at the first step) and moves the arm one period with what it runs.

    A latched fault (e.g. solves over the wall-clock budget on a loaded machine, ten in a row)
    is reset and autonomy enabled again at the next step, as an operator would, so a benchmark
    keeps measuring; counted in ``recoveries``."""

    def __init__(self, cfg: LapctlConfig, controller: ControllerPort, scene: CircleScene,
                 publish: Callable[[bytes], None] | None = None) -> None:
        self.cfg = cfg
        self.scene = scene
        self.dt_ns = round(1e9 / cfg.loop.rate_hz)
        self.clock = SimClock()
        self.arm = SceneArm(cfg.robot.n_joints, publish, clock=self.clock)
        self.tick = Tick(cfg, controller=controller, adapter=self.arm, clock=self.clock)
        self.driver = InProcessLoop(self.tick, ScenePlant(scene, self.dt_ns * 1e-9),
                                    recover=True)

    @property
    def k(self) -> int:
        """Steps so far."""
        return self.driver.k

    @property
    def now_ns(self) -> int:
        """The sim time of the last step [ns]."""
        return self.clock.now_ns

    @property
    def recoveries(self) -> int:
        """Latched faults reset so far."""
        return self.driver.recoveries

    def step(self) -> TickResult:
        """One tick at sim time ``k / rate_hz``, then the arm moves for one period."""
        return self.driver.step(self.driver.k * self.dt_ns).result
