"""The shared tick without Zenoh: time base of a command, supervisor rules, requests, errors.

The robot double models what a robot side does with a command (docs/method.md section 7): it runs it
from its arrival (the ``write`` call, on the real clock) until its ``valid_until_ns``, then
halts. Each test checks what the robot would run, not only what the tick returns. The loops are
the in-process driver's (:class:`lapctl.spine.driver.InProcessLoop`) over an arm held still.
"""

from __future__ import annotations

import itertools
import time
from typing import Any

import numpy as np
import pytest

from lapctl.config import LapctlConfig
from lapctl.controller import Controller
from lapctl.messages import CycleStatus, Keypoint, KeypointFrame
from lapctl.safety import SupervisorState
from lapctl.spine import InProcessArm, Tick
from lapctl.spine.driver import InProcessLoop, SimClock
from lapctl.wire.encode import encode_joint_state, encode_keypoints, encode_wrench
from tests.daemon.doubles import ScriptedController

S = SupervisorState
MS = 1_000_000


@pytest.fixture()
def free(cfg: LapctlConfig) -> LapctlConfig:
    """The default config without its trocar: the scripted commands are arbitrary joint motions
    (the safety filter would refuse those that lever the port)."""
    return cfg.model_copy(update={"robot": cfg.robot.model_copy(
        update={"rcm": "none", "trocar": None})})


class Robot(InProcessArm):
    """What a robot runs: the newest command from its arrival (the real clock) until its
    validity ends (:meth:`InProcessArm.command_at`); every write logged."""

    name = "robot"

    def __init__(self, n: int) -> None:
        super().__init__(n)
        self.log: list[tuple[int, np.ndarray, np.ndarray]] = []  # (arrival, running, new)

    def write(self, qd: np.ndarray, valid_until_ns: int) -> None:
        t = time.time_ns()
        self.log.append((t, self.command_at(t).copy(), np.array(qd)))
        super().write(qd, valid_until_ns)

    def violations(self, dqd_max: np.ndarray) -> list[tuple[int, float]]:
        """Commands (not stops) that change what the robot runs by more than ``dqd_max``:
        (index, worst ratio)."""
        out = []
        for i, (_, run, new) in enumerate(self.log):
            if not new.any():
                continue  # a stop is never rate-limited
            ratio = float(np.max(np.abs(new - run) / dqd_max))
            if ratio > 1.0 + 1e-9:
                out.append((i, ratio))
        return out


class SlowController(ScriptedController):
    """A scripted controller whose step takes ``delays_s[k]`` (a slow stage before the write)."""

    def __init__(self, cfg: LapctlConfig, delays_s: list[float]) -> None:
        super().__init__(cfg)
        self.delays_s = delays_s
        self.k = 0

    def step(self, q: np.ndarray, now_ns: int, qd_meas: np.ndarray | None = None) -> Any:
        d = self.delays_s[self.k % len(self.delays_s)]
        self.k += 1
        if d > 0:
            time.sleep(d)
        return super().step(q, now_ns, qd_meas)


class Still:
    """The in-process driver's plant: an arm held at ``q`` (the tests watch the commands, not
    the motion) sending its joint state each tick, a frame of the tip (captured 5 ms before)
    while ``keypoints(k)``, and a wall force of 0.25 N along the flange's x while ``wrench(k)``."""

    def __init__(self, q: np.ndarray, keypoints: Any = lambda k: True,
                 wrench: Any = lambda k: False) -> None:
        self.q = q
        self.keypoints = keypoints
        self.wrench = wrench
        self.k = 0

    def messages(self, now: int) -> list[tuple[str, bytes]]:
        k, q = self.k, self.q
        self.k += 1
        out = [("in/joint_state", encode_joint_state(q, np.zeros(q.size), seq=k, stamp_ns=now))]
        if self.keypoints(k):
            fr = KeypointFrame(now - 5 * MS, (Keypoint("tool1", 900.0, 512.0, 0.08, 1.0),))
            out.append(("in/keypoints", encode_keypoints(fr, seq=k, stamp_ns=now)))
        if self.wrench(k):
            out.append(("in/wrench", encode_wrench([0.25, 0.0, 0.0], seq=k, stamp_ns=now)))
        return out

    def move(self, qd: np.ndarray) -> None:
        return None


def drive(cfg: LapctlConfig, ctrl: Any, clock: Any = time.time_ns,
          plant: Still | None = None) -> tuple[InProcessLoop, Robot]:
    """The tick of ``cfg`` over ``ctrl`` and a :class:`Robot`, driven over ``plant`` (default:
    the home pose, a frame every tick); autonomy enabled at the first step."""
    robot = Robot(cfg.robot.n_joints)
    tick = Tick(cfg, controller=ctrl, adapter=robot, clock=clock)
    q = np.asarray(cfg.robot.q_home_rad, dtype=float)
    return InProcessLoop(tick, plant or Still(q)), robot


def run_delayed(cfg: LapctlConfig, delays_s: list[float], n: int,
                clock_at_tick_start: bool = False) -> tuple[Robot, Tick, list[Any]]:
    # Inputs stay fresh across the slowest stage (100 ms > 60 ms): otherwise a command after a
    # slow stage is a stop for stale inputs (stale_at_send), which is not what is tested here.
    wd = cfg.watchdog.model_copy(update={"joint_state_timeout_s": 0.1})
    cfg = cfg.model_copy(update={"watchdog": wd})
    ctrl = SlowController(cfg, delays_s)
    ctrl.qd = 0.9 * np.asarray(cfg.robot.qd_max_rad_s)  # far beyond one step: always ramping
    # The tick-start clock: the command stamped with the step's time (the old time base).
    loop, robot = drive(cfg, ctrl, SimClock() if clock_at_tick_start else time.time_ns)
    results = [loop.step(time.time_ns()).result for _ in range(n)]
    return robot, loop.tick, results


def dqd(cfg: LapctlConfig) -> np.ndarray:
    return np.asarray(cfg.robot.qdd_max_rad_s2) / cfg.loop.rate_hz


@pytest.mark.parametrize("pattern", ["sweep", "random"])
def test_a_write_delayed_0_to_60_ms_never_breaks_the_acceleration_limit(
    free: LapctlConfig, pattern: str
) -> None:
    if pattern == "sweep":
        delays = [d * 1e-3 for d in (0, 10, 20, 30, 40, 45, 50, 55, 60, 30, 25, 5)]
    else:
        delays = list(np.random.default_rng(3).uniform(0.0, 0.060, 40))
    robot, _, results = run_delayed(free, delays, 50)
    moving = [new for _, _, new in robot.log if new.any()]
    assert len(moving) > 20  # the arm was commanded to move most of the time
    assert robot.violations(dqd(free)) == []
    # Delays beyond the 50 ms validity happened: those commands ramped from rest.
    assert sum(r.from_rest for r in results[1:]) >= 2


def test_the_tick_start_time_base_breaks_it(free: LapctlConfig) -> None:
    """The same run with the command stamped at the tick's start (the old time base): the
    previous command expires on the way and the robot jumps from rest. The check above can fail."""
    robot, _, _ = run_delayed(free, [0.030], 30, clock_at_tick_start=True)
    v = robot.violations(dqd(free))
    assert v and max(r for _, r in v) > 2.0


def test_inputs_stale_at_the_commands_instant_give_no_motion(free: LapctlConfig) -> None:
    """Fresh at the tick's start, older than joint_state_timeout_s (30 ms) when the command
    goes after a 45 ms stage: zero velocity, counted."""
    ctrl = SlowController(free, [0.0, 0.045])
    ctrl.qd = np.full(free.robot.n_joints, 0.01)
    loop, _ = drive(free, ctrl)
    tick = loop.tick
    res = [loop.step(time.time_ns()).result for _ in range(12)]
    slow = [r for r in res[4:] if r.send_ns - r.now_ns > 30 * MS]
    assert slow and all(not r.command.any() for r in slow)
    assert any(r.command.any() for r in res[4:] if r not in slow)
    assert tick.counters["stale_at_send"] >= len(slow)


def test_every_command_is_stamped_when_it_is_sent(free: LapctlConfig) -> None:
    robot, tick, _ = run_delayed(free, [0.0, 0.020], 10)
    r = tick.last
    assert r is not None
    assert r.valid_until_ns - r.send_ns == int(free.watchdog.command_valid_for_s * 1e9)
    assert r.send_ns - r.now_ns >= 20 * MS  # after the slow stage, not at the tick's start
    assert robot.valid_until_ns == r.valid_until_ns


def run_scripted(cfg: LapctlConfig, ctrl: Any, ticks: int, t0: int = 10**18,
                 keypoints: bool = True) -> tuple[list[Any], Tick, Robot]:
    """``ticks`` ticks 10 ms apart in simulated time from ``t0``; without ``keypoints`` the
    frames stop after tick 4."""
    q = np.asarray(cfg.robot.q_home_rad, dtype=float)
    loop, robot = drive(cfg, ctrl, SimClock(), Still(q, lambda k: keypoints or k < 5))
    res = [loop.step(t0 + k * 10 * MS).result for k in range(ticks)]
    return res, loop.tick, robot


def test_supervisor_rules_run_without_a_router(free: LapctlConfig) -> None:
    ctrl = ScriptedController(free)
    ctrl.qd = np.full(free.robot.n_joints, 0.01)
    res, _, _ = run_scripted(free, ctrl, 40, keypoints=False)
    # Keypoints stop after tick 4: held after keypoint_timeout_s (150 ms), zero commanded.
    first_hold = next(r for r in res if r.state is S.HOLD and r.reason.value == "keypoints_stale")
    # The last frame came at tick 4 (40 ms); 150 ms later is tick 19 (the age's float rounding
    # decides between 19 and 20), and not a tick earlier.
    assert first_hold.index in (19, 20) and res[18].state is S.ACTIVE
    assert not first_hold.command.any() and first_hold.transitions
    assert all(not r.command.any() for r in res[first_hold.index:])
    assert res[10].state is S.ACTIVE and res[10].command.any()


def test_requests_are_one_table(free: LapctlConfig) -> None:
    ctrl = ScriptedController(free)
    _, tick, _ = run_scripted(free, ctrl, 3)
    now = 2 * 10**18
    assert not tick.request("fly", None, now).ok
    bad = tick.request("set_strategy", "nonsense", now)
    assert not bad.ok and "nonsense" in bad.error
    assert tick.request("strategy", "classical", now).strategy == "classical"
    assert tick.request("estop", None, now).state == "estop"
    assert not tick.request("enable", None, now).ok  # latched: reset first
    assert tick.request("reset", None, now).state == "idle" and ctrl.resets == 1
    assert tick.counters["ctl_refused"] == 3


def test_an_exception_in_the_controller_is_an_internal_error_not_a_solve_failure(
    cfg: LapctlConfig,
) -> None:
    ctrl = Controller(cfg)

    class Broken:
        name = "broken"

        def solve(self, qp: Any) -> Any:
            raise ValueError("target behind the camera")

        def reset(self) -> None:
            return None

    ctrl.ws = Broken()  # type: ignore[assignment]
    res, tick, _ = run_scripted(cfg, ctrl, 12)
    stepped = [r for r in res if r.output is not None and r.output.status is not CycleStatus.OK]
    errs = [r for r in stepped if r.output is not None
            and r.output.status is CycleStatus.INTERNAL_ERROR]
    assert errs, [r.output.status for r in stepped if r.output is not None]
    r = errs[-1]
    assert r.output is not None and r.output.error == "ValueError: target behind the camera"
    sv = tick.supervisor
    assert sv.counters["solve_failed"] == 0 and sv.counters["internal_errors"] == len(errs)
    assert "internal_error" in sv.reason_counts
    assert sv.detail == "ValueError: target behind the camera" or sv.state is S.FAULT


def test_a_real_cycle_carries_its_plan(cfg: LapctlConfig) -> None:
    ctrl = Controller(cfg, "visionsafe")
    res, _, _ = run_scripted(cfg, ctrl, 12)
    ok = [r for r in res if r.output is not None and r.output.status is CycleStatus.OK]
    assert ok
    out = ok[-1].output
    assert out is not None and out.plan_px is not None and out.plan_qd_rad_s is not None
    assert out.plan_px.shape == (cfg.controller.horizon_np + 1, 2)
    assert out.plan_qd_rad_s.shape[1] == cfg.robot.n_joints
    assert out.s_horizon_px == pytest.approx(tuple(out.plan_px[-1]))
    np.testing.assert_allclose(out.plan_qd_rad_s[0], out.qd, atol=1e-9)
    fov = ok[-1].fov
    assert fov is not None and fov.inside and fov.margin_px == pytest.approx(
        cfg.fov.radius_px - np.hypot(out.s_px[0] - cfg.fov_center_px[0],  # type: ignore[index]
                                     out.s_px[1] - cfg.fov_center_px[1]))  # type: ignore[index]


def run_uneven(cfg: LapctlConfig, gaps_s: list[float], align: str) -> list[Any]:
    """Ticks ``gaps_s`` apart (frame-aligned ticks are 4-16 ms apart) with ``loop.tick_align``."""
    cfg = cfg.model_copy(update={"loop": cfg.loop.model_copy(update={"tick_align": align})})
    ctrl = ScriptedController(cfg)
    ctrl.qd = 0.9 * np.asarray(cfg.robot.qd_max_rad_s)  # always ramping
    loop, _ = drive(cfg, ctrl)
    results = []
    for g in gaps_s:
        time.sleep(g)  # the gap between two ticks is what is tested, not a synchronisation
        results.append(loop.step(time.time_ns()).result)
    return results


def accel_ratios(cfg: LapctlConfig, results: list[Any]) -> list[float]:
    """Per command after the first: the change over ``qdd_max * min(time since the previous
    command's instant, period)`` (worst joint); commands from rest and stops left out."""
    a = np.asarray(cfg.robot.qdd_max_rad_s2)
    period = 1.0 / cfg.loop.rate_hz
    out = []
    for prev, r in itertools.pairwise(results):
        if r.from_rest or not r.command.any():
            continue
        dt = min((r.send_ns - prev.send_ns) * 1e-9, period)
        out.append(float(np.max(np.abs(r.command - prev.command) / (a * dt))))
    return out


def test_frame_aligned_ticks_keep_the_acceleration_limit_over_uneven_gaps(
        free: LapctlConfig) -> None:
    gaps = list(np.random.default_rng(16).uniform(0.004, 0.016, 40))
    ratios = accel_ratios(free, run_uneven(free, gaps, "frame"))
    assert len(ratios) > 30
    assert max(ratios) <= 1.0 + 1e-6
    # The counter-example: the same gaps with the limit per period break it.
    assert max(accel_ratios(free, run_uneven(free, gaps, "deadline"))) > 1.5


# --------------------------------------------------------------------------- in/wrench


def with_adapt(cfg: LapctlConfig, timeout_s: float = 0.05) -> LapctlConfig:
    """``cfg`` with the wall-force trocar adaptation (configs/robots/ur5e-scope-ft.toml's)."""
    from lapctl.config.models import TrocarAdaptConfig

    assert cfg.robot.trocar is not None
    a = TrocarAdaptConfig(wall_stiffness_n_per_m=500.0, time_constant_s=0.1, max_offset_m=0.02,
                          max_rate_m_s=0.01, max_model_error_m=0.001, wrench_timeout_s=timeout_s)
    tr = cfg.robot.trocar.model_copy(update={"adapt": a})
    return cfg.model_copy(update={"robot": cfg.robot.model_copy(update={"trocar": tr})})


def test_the_wrench_reaches_the_adaptation_while_fresh_and_is_held_when_stale(
        cfg: LapctlConfig) -> None:
    acfg = with_adapt(cfg)
    ctrl = ScriptedController(acfg)
    tick = Tick(acfg, controller=ctrl, adapter=Robot(acfg.robot.n_joints), clock=lambda: t[0])
    q = np.asarray(acfg.robot.q_home_rad, dtype=float)
    t = [10**18]

    def at(ms: float) -> int:
        t[0] = 10**18 + int(ms * MS)
        tick.offer("in/joint_state", encode_joint_state(q, np.zeros(q.size), seq=t[0] // MS,
                                                        stamp_ns=t[0]), t[0])
        return t[0]

    tick.run(at(0))
    assert ctrl.forces[-1] == (None, "wrench never received")
    now = at(10)
    assert tick.offer("in/wrench", encode_wrench([0.1, -0.2, 0.3], seq=1, stamp_ns=now),
                      now) is not None
    tick.run(now)
    f, why = ctrl.forces[-1]
    np.testing.assert_array_equal(f, [0.1, -0.2, 0.3])
    assert why == ""
    tick.run(at(60))  # 50 ms old: still fresh, used again (a sensor slower than the loop)
    np.testing.assert_array_equal(ctrl.forces[-1][0], [0.1, -0.2, 0.3])
    tick.run(at(61))
    assert ctrl.forces[-1] == (None, "wrench stale: 51 ms old (limit 50 ms)")
    # Stale on arrival: refused and counted, the adaptation stays held.
    now = at(70)
    assert tick.offer("in/wrench", encode_wrench([1.0, 0.0, 0.0], seq=2, stamp_ns=now - 60 * MS),
                      now) is None
    tick.run(now)
    assert ctrl.forces[-1][0] is None
    snap = tick.inputs.snapshots()["in/wrench"]
    assert snap["accepted"] == 1 and snap["rejected"] == {"stale": 1}
    # A wrench does not hold the arm: the supervisor's state is its own.
    assert tick.supervisor.state is S.IDLE


def test_without_the_adaptation_no_wrench_is_read(cfg: LapctlConfig) -> None:
    ctrl = ScriptedController(cfg)
    tick = Tick(cfg, controller=ctrl, adapter=Robot(cfg.robot.n_joints), clock=lambda: 10**18)
    tick.run(10**18)
    assert ctrl.forces == []
    assert "in/wrench" not in tick.inputs.snapshots()


def test_status_says_why_the_adaptation_holds(cfg: LapctlConfig) -> None:
    """The real controller: a stale wrench holds the adapted point and the status says so;
    fresh again, the point follows the wall's push while the arm moves."""
    from lapctl.eval.runner import lockstep_config
    from lapctl.spine.report import status_line, trocar_snapshot

    acfg = lockstep_config(with_adapt(cfg))
    ctrl = Controller(acfg, "fully_tracking")
    q = np.asarray(acfg.robot.q_home_rad, dtype=float)
    # A wall push of 0.25 N along the flange's x (0.5 mm at 500 N/m) from tick 10 to 29.
    loop, _ = drive(acfg, ctrl, SimClock(), Still(q, wrench=lambda k: 10 <= k < 30))
    tick = loop.tick
    for i in range(30):
        loop.step(10**18 + i * 10 * MS)
    snap = trocar_snapshot(tick)
    assert snap is not None
    assert snap["updates"] > 5 and snap["offset_mm"] > 0.01
    assert snap["why"] in ("",) or snap["why"].startswith("anti-windup")
    held_at: list[float] = []
    for i in range(30, 45):  # the sensor stops: 150 ms without a wrench
        loop.step(10**18 + i * 10 * MS)
        if i == 36:  # the last wrench (at i = 29) is 70 ms old: stale since i = 35
            held_at = list(trocar_snapshot(tick)["p_in_base_m"])  # type: ignore[index]
    p_adapted = held_at
    snap = trocar_snapshot(tick)
    assert snap is not None
    assert snap["state"] == "held" and snap["why"].startswith("wrench stale: ")
    assert snap["p_in_base_m"] == p_adapted  # held where it was
    assert snap["held_stale"] >= 10
    assert tick.supervisor.state is S.ACTIVE
    assert "trocar held (wrench stale" in status_line({"state": "active", "trocar": snap})
