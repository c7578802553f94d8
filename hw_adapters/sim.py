"""The simulated arm, camera and instruments as a robot and a vision node on Zenoh.

:class:`SimRunner` steps :class:`lapctl.sim.SimPlant` in real time and publishes what a real
robot driver and vision node would: ``in/joint_state`` every step, ``in/keypoints`` (and
``in/instruments``) when a camera frame is delivered, ``in/target`` on change and once a second.
Frames keep their capture stamp (plant latency included) mapped onto the wall clock.
Commands are honoured until their ``valid_until_ns``: when no fresh command arrives the arm
halts by itself, as the robot side must (docs/method.md section 7). The runner also scores the
ground truth (FoVSR, AVSS on the true, noise-free tracked point, by :mod:`lapctl.eval.metrics`)
for the end summary.

:class:`SimAdapter` runs it in-process beside the daemon (commands through :meth:`write`, its own
client session to the daemon's router); ``lapctl sim`` runs it as its own process, with commands
from ``out/joint_velocity`` (:meth:`SimRunner.poll_commands`).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any

import numpy as np
import zenoh

from hw_adapters.base import Adapter, Array
from lapctl.config.models import LapctlConfig, PositiveFloat, Strict
from lapctl.eval.metrics import ViewScore
from lapctl.exceptions import AdapterError, LapctlError
from lapctl.messages import KeypointFrame
from lapctl.net.session import open_session
from lapctl.spine.clock import FixedRateClock
from lapctl.wire.decode import decode_joint_velocity
from lapctl.wire.encode import (
    Sequencer,
    encode_instruments,
    encode_joint_state,
    encode_keypoints,
    encode_target,
    encode_wrench,
)
from lapctl.wire.keys import keys, root_for
from lapctl.wire.limits import WireLimits

_log = logging.getLogger("lapctl.sim")


class SimOptions(Strict):
    """``[adapter.options]`` of the sim adapter (defaults from ``[sim]`` and ``[loop]``)."""

    scenario: str | None = None
    seed: int | None = None
    # Plant step rate [Hz]; at least the loop rate.
    rate_hz: PositiveFloat | None = None
    # Endpoints the simulator's client session connects to; default: the daemon's listen list.
    connect: list[str] | None = None
    nominal: bool = False
    publish_instruments: bool = True
    target_repeat_s: PositiveFloat = 1.0


def connect_endpoints(listen: list[str]) -> list[str]:
    """Client endpoints reaching a router that listens on ``listen`` (0.0.0.0 -> 127.0.0.1)."""
    out = []
    for ep in listen:
        out.append(ep.replace("0.0.0.0", "127.0.0.1").replace("[::]", "[::1]"))
    return out


class SimRunner:
    """The plant in real time, publishing its state on ``session``; thread-safe commands.

    ``rate_hz``: plant steps per second (each step publishes ``in/joint_state``).
    """

    def __init__(
        self,
        cfg: LapctlConfig,
        session: zenoh.Session,
        scenario: str,
        seed: int,
        rate_hz: float,
        nominal: bool = False,
        publish_instruments: bool = True,
        target_repeat_s: float = 1.0,
    ) -> None:
        from lapctl.sim import SimPlant, load_scenario

        self.cfg = cfg
        self.session = session
        self.scenario = load_scenario(scenario)
        tr = self.scenario.tracked
        est = cfg.estimator
        if (tr.mode, tr.tip_id) != (est.tracked, est.tip_id) and tr.mode == "tip":
            _log.warning("scenario %s tracks %s %s, the controller tracks %s %s",
                         self.scenario.name, tr.mode, tr.tip_id, est.tracked, est.tip_id)
        self.plant = SimPlant(cfg, self.scenario, seed, nominal=nominal)
        self.n = self.plant.n
        self.period_s = 1.0 / rate_hz
        self.keys = keys(root_for(cfg.robot.name))
        self.limits = WireLimits.from_config(cfg)
        self.publish_instruments = publish_instruments
        self._target_repeat_ns = int(target_repeat_s * 1e9)
        dp = zenoh.CongestionControl.DROP
        hi = zenoh.Priority.DATA_HIGH
        self._pub_js = session.declare_publisher(self.keys.joint_state, priority=hi,
                                                 congestion_control=dp)
        self._pub_kp = session.declare_publisher(self.keys.keypoints, priority=hi,
                                                 congestion_control=dp)
        self._pub_inst = session.declare_publisher(self.keys.instruments, congestion_control=dp)
        self._pub_tgt = session.declare_publisher(self.keys.target)
        # The flange F/T sensor's reading of the body wall (robot.trocar.adapt reads it).
        self._pub_ft = session.declare_publisher(self.keys.wrench, priority=hi,
                                                 congestion_control=dp)
        self._token = session.liveliness().declare_token(self.keys.alive("sim"))
        self._cmd_sub: Any = None
        self._seq_js, self._seq_kp = Sequencer(), Sequencer()
        self._seq_inst, self._seq_tgt = Sequencer(), Sequencer()
        self._seq_ft = Sequencer()
        # Only for a trocar adaptation (its config's robot.trocar.adapt; a standalone
        # `lapctl sim` needs it in its own config too): nobody else reads in/wrench.
        trocar = cfg.robot.trocar
        self._publish_ft = trocar is not None and trocar.adapt is not None
        self.wrenches_published = 0
        self._zero = np.zeros(self.n)
        # (qd, valid_until_ns) replaced as one tuple: atomic under the GIL, no lock needed.
        self._cmd: tuple[Array, int] = (self._zero, 0)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._wall0_ns = 0
        self._last_target: tuple[str, str] | None = None
        self._last_target_ns = 0
        self.error = ""
        # ground truth (the eval's metrics, step by step) and counters
        self.score = ViewScore(cfg.fov_center_px, cfg.fov.radius_px)
        self.commands = 0
        self.commands_rejected = 0
        self.expired = 0
        self._was_commanded = False
        self.frames_published = 0
        self.max_qd_rad_s = 0.0
        self.rcm_error_max_m = 0.0  # the simulated port's displacement by the true shaft
        self.last_qd_rad_s = np.zeros(self.n)
        self.last_q_rad = np.zeros(self.n)
        # The newest in/joint_state message and its number (one tuple: atomic under the GIL),
        # for the in-process adapter's read().
        self.latest_js: tuple[int, bytes] = (0, b"")

    # ------------------------------------------------------------------ commands

    def set_command(self, qd_rad_s: Array, valid_until_ns: int) -> None:
        """Execute ``qd_rad_s`` [rad/s] (n,) until ``valid_until_ns`` (time.time_ns clock)."""
        self._cmd = (np.array(qd_rad_s, dtype=float), int(valid_until_ns))
        self.commands += 1

    def halt(self) -> None:
        """Zero velocity now."""
        self._cmd = (self._zero, 0)

    def subscribe_commands(self) -> None:
        """Take commands from ``out/joint_velocity`` (standalone mode)."""
        self._cmd_sub = self.session.declare_subscriber(
            self.keys.joint_velocity, zenoh.handlers.RingChannel(1))

    def poll_commands(self) -> None:
        """Adopt the newest valid ``out/joint_velocity`` message, if any."""
        sub = self._cmd_sub
        if sub is None:
            return
        sample = sub.try_recv()
        if sample is None:
            return
        try:
            env = decode_joint_velocity(sample.payload.to_bytes(), self.limits)
        except LapctlError as e:
            self.commands_rejected += 1
            _log.warning("command refused: %s", e)
            return
        self.set_command(env.body.qd_rad_s, env.body.valid_until_ns)

    # ------------------------------------------------------------------ running

    def start(self) -> None:
        """Run the plant on a thread until :meth:`stop`."""
        self._stop.clear()
        self._thread = threading.Thread(target=self.run, name="lapctl-sim", daemon=True)
        self._thread.start()

    @property
    def running(self) -> bool:
        """True while the plant thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def stop(self) -> None:
        """End the plant thread (or :meth:`run` in the caller's thread)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
            self._thread = None

    def run(self, duration_s: float | None = None) -> None:
        """Step in real time until :meth:`stop` (or ``duration_s`` of simulated time)."""
        clock = FixedRateClock(self.period_s)
        clock.start()
        self._wall0_ns = time.time_ns()
        end_t = None if duration_s is None else self.plant.t_s + duration_s
        last_ns: int | None = None
        try:
            self._publish(self.plant.observe(), time.time_ns())
            while not self._stop.is_set():
                tick = clock.wait()
                if last_ns is None:
                    last_ns = tick.start_ns
                    continue
                dt_s = (tick.start_ns - last_ns) * 1e-9
                last_ns = tick.start_ns
                self.poll_commands()
                self.step(dt_s)
                if end_t is not None and self.plant.t_s >= end_t:
                    break
        except Exception as e:  # the robot side: halt and say why
            self.error = f"{type(e).__name__}: {e}"
            _log.exception("simulator stopped")

    def step(self, dt_s: float) -> None:
        """Advance the plant ``dt_s`` [s] with the valid command (else zero) and publish."""
        now_ns = time.time_ns()
        qd, valid_until = self._cmd
        if now_ns > valid_until:
            if self._was_commanded:
                self.expired += 1
                self._was_commanded = False
            qd = self._zero
        else:
            self._was_commanded = True
        self.plant.step(qd, dt_s)
        obs = self.plant.observe()
        self._publish(obs, time.time_ns())
        self._score(obs)

    def _publish(self, obs: Any, now_ns: int) -> None:
        self.last_q_rad = obs.q_rad
        self.last_qd_rad_s = obs.qd_rad_s
        js = encode_joint_state(obs.q_rad, obs.qd_rad_s, seq=self._seq_js(), stamp_ns=now_ns)
        self.latest_js = (self.latest_js[0] + 1, js)
        self._pub_js.put(js)
        if self._publish_ft and obs.wall_force_in_flange_n is not None:
            self._pub_ft.put(encode_wrench(obs.wall_force_in_flange_n, seq=self._seq_ft(),
                                           stamp_ns=now_ns))
            self.wrenches_published += 1
        fr = obs.keypoints
        if fr is not None:
            wall_frame = KeypointFrame(self._wall0_ns + fr.frame_stamp_ns, fr.points)
            self._pub_kp.put(encode_keypoints(wall_frame, seq=self._seq_kp(), stamp_ns=now_ns))
            self.frames_published += 1
            if self.publish_instruments and obs.tips_in_base_m:
                self._pub_inst.put(encode_instruments(obs.tips_in_base_m, seq=self._seq_inst(),
                                                      stamp_ns=now_ns))
        tgt = obs.target
        if tgt is not None:
            key = (tgt.id, tgt.phase)
            if key != self._last_target or now_ns - self._last_target_ns > self._target_repeat_ns:
                self._pub_tgt.put(encode_target(tgt, seq=self._seq_tgt(), stamp_ns=now_ns))
                self._last_target = key
                self._last_target_ns = now_ns

    @property
    def steps(self) -> int:
        """Plant steps scored so far."""
        return self.score.steps

    def _score(self, obs: Any) -> None:
        m = float(np.max(np.abs(obs.qd_rad_s)))
        self.max_qd_rad_s = max(self.max_qd_rad_s, m)
        self.rcm_error_max_m = max(self.rcm_error_max_m, obs.rcm_error_m)
        self.score.add(obs.true_s_px)

    def summary(self) -> dict[str, Any]:
        """Ground-truth figures since the start: FoVSR, AVSS (:mod:`lapctl.eval.metrics`: a step
        without a projection counts as outside in FoVSR and is left out of AVSS), out-of-view
        events, counters. None where a figure has no step to stand on."""
        sc = self.score
        return {
            "fovsr": sc.fovsr if sc.steps else None,
            "avss": sc.avss if math.isfinite(sc.avss) else None,
            "steps": sc.steps,
            "sim_time_s": round(self.plant.t_s, 3),
            "out_of_view_events": sc.out_of_view_events,
            "commands": self.commands,
            "commands_rejected": self.commands_rejected,
            "expired": self.expired,
            "frames_published": self.frames_published,
            "wrenches_published": self.wrenches_published,
            "max_qd_rad_s": self.max_qd_rad_s,
            "rcm_error_max_mm": round(1e3 * self.rcm_error_max_m, 3),
            "scenario": self.scenario.name,
            "error": self.error,
        }

    def close(self) -> None:
        """Stop and undeclare (the session belongs to the caller)."""
        self.stop()
        ents = [self._cmd_sub, self._pub_js, self._pub_kp, self._pub_inst, self._pub_tgt,
                self._pub_ft, self._token]
        for ent in ents:
            if ent is not None:
                try:
                    ent.undeclare()
                except Exception as e:
                    _log.debug("undeclare failed: %s", e)


class SimAdapter(Adapter):
    """The simulator in-process: commands through :meth:`write`, its joint state through
    :meth:`read` (also published on ``in/joint_state`` for observers), keypoints, instruments
    and target over Zenoh as a vision node sends them."""

    name = "sim"
    Options = SimOptions
    supplies = frozenset({"in/joint_state"})  # the newest one (read_ring 0)
    wrench_source = "the simulated flange F/T sensor (the plant's body wall), on in/wrench"

    @classmethod
    def static_problems(cls, cfg: LapctlConfig, options: Strict) -> list[tuple[str, str]]:
        """The scenario must exist and load (``lapctl run`` would fail at configure); with
        ``robot.trocar.adapt`` its plant must have a body wall for the F/T sensor to read."""
        o: SimOptions = options  # type: ignore[assignment]
        name = o.scenario or cfg.sim.scenario
        where = "adapter.options.scenario" if o.scenario else "sim.scenario"
        from lapctl.sim import load_scenario
        from lapctl.sim.plant import effective_disturbances

        try:
            scn = load_scenario(name)
        except Exception as e:
            return [(where, f"{type(e).__name__}: {e}" if not isinstance(e, LapctlError)
                     else str(e))]
        tr = cfg.robot.trocar
        if tr is not None and tr.adapt is not None:
            wall = effective_disturbances(scn.disturbances, o.nominal).body_wall
            if not (wall.enabled and wall.stiffness_n_per_m * wall.compliance_rad_per_nm > 0):
                why = ("adapter.options.nominal switches every disturbance off"
                       if o.nominal else f"scenario {scn.name} has no body wall")
                return [("robot.trocar.adapt", f"{why}: the simulated F/T sensor reads "
                         "nothing, the trocar adaptation would never adapt")]
        return []

    def __init__(self, cfg: LapctlConfig, session: Any = None) -> None:
        super().__init__(cfg, session)
        self.runner: SimRunner | None = None
        self._own_session: zenoh.Session | None = None
        self._js_read = 0

    def _on_configure(self) -> None:
        o: SimOptions = self.options  # type: ignore[assignment]
        cfg = self.cfg
        connect = o.connect if o.connect is not None else connect_endpoints(cfg.zenoh.listen)
        if not connect:
            raise AdapterError("sim adapter: no endpoint to connect to (set adapter.options.connect)")
        try:
            self._own_session = open_session(cfg.zenoh, mode="client", listen=[], connect=connect)
        except Exception as e:
            raise AdapterError(f"sim adapter: cannot connect to {connect}: {e}") from e
        rate = max(o.rate_hz or cfg.loop.rate_hz, cfg.loop.rate_hz)
        try:
            self.runner = SimRunner(
                cfg, self._own_session, o.scenario or cfg.sim.scenario,
                cfg.sim.seed if o.seed is None else o.seed, rate, nominal=o.nominal,
                publish_instruments=o.publish_instruments, target_repeat_s=o.target_repeat_s)
        except Exception:
            self._own_session.close()
            self._own_session = None
            raise
        # A robot reports its state from the moment its link is up, before any command.
        self.runner.start()

    def _on_read(self) -> list[tuple[str, bytes]]:
        r = self.runner
        if r is None:
            return []
        k, js = r.latest_js
        if k == self._js_read:
            return []
        self._js_read = k
        return [("in/joint_state", js)]

    def _on_write(self, qd_rad_s: Array, valid_until_ns: int) -> None:
        assert self.runner is not None
        self.runner.set_command(qd_rad_s, valid_until_ns)

    def _on_stop(self) -> None:
        if self.runner is not None:
            self.runner.halt()

    def _health(self) -> tuple[bool, str]:
        r = self.runner
        if r is None or self.lifecycle.value in ("unconfigured", "finalized"):
            return True, ""
        if not r.running:
            return False, f"simulator thread ended {r.error}".strip()
        return True, ""

    def _on_close(self) -> None:
        if self.runner is not None:
            self.runner.close()
        if self._own_session is not None:
            self._own_session.close()
            self._own_session = None

    def summary(self) -> dict[str, Any]:
        """The simulator's ground-truth figures (FoVSR on the true positions, ...)."""
        return self.runner.summary() if self.runner is not None else {}
