"""The in-process driver (:class:`lapctl.spine.driver.InProcessLoop`): order of one step, enable
at the first, recovery from a latched fault only when asked, the plant moved with what the arm
runs, and the tick's lockstep clock set to the step's time."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from lapctl.config import LapctlConfig
from lapctl.messages import CycleStatus
from lapctl.safety import SupervisorState
from lapctl.spine import InProcessArm, Tick
from lapctl.spine.driver import InProcessLoop, SimClock
from lapctl.wire.encode import encode_joint_state, encode_keypoints
from tests.daemon.doubles import ScriptedController
from tests.spine.test_tick import Robot

S = SupervisorState
MS = 1_000_000
T0 = 10**18  # the tests' epoch [ns]


@pytest.fixture()
def free(cfg: LapctlConfig) -> LapctlConfig:
    return cfg.model_copy(update={"robot": cfg.robot.model_copy(
        update={"rcm": "none", "trocar": None})})


class Integrator:
    """A kinematic arm (``q += qd dt``) that logs what it was told, and a frame every step."""

    def __init__(self, cfg: LapctlConfig, tick: list[Tick]) -> None:
        from lapctl.messages import Keypoint, KeypointFrame

        self.q = np.asarray(cfg.robot.q_home_rad, dtype=float).copy()
        self.dt = 1.0 / cfg.loop.rate_hz
        self.moves: list[np.ndarray] = []
        self.seen_state: list[Any] = []  # the supervisor's state when messages were asked for
        self._tick = tick
        self._frame = lambda now: KeypointFrame(now - 5 * MS, (Keypoint("tool1", 900.0, 512.0,
                                                                        0.08, 1.0),))
        self.k = 0

    def messages(self, now: int) -> list[tuple[str, bytes]]:
        self.seen_state.append(self._tick[0].supervisor.state)
        k, self.k = self.k, self.k + 1
        return [("in/joint_state", encode_joint_state(self.q, np.zeros(self.q.size), seq=k,
                                                      stamp_ns=now)),
                ("in/keypoints", encode_keypoints(self._frame(now), seq=k, stamp_ns=now))]

    def move(self, qd: np.ndarray) -> None:
        self.moves.append(np.array(qd))
        self.q = self.q + qd * self.dt


def loop_of(cfg: LapctlConfig, recover: bool = False) -> tuple[InProcessLoop, Integrator,
                                                                ScriptedController]:
    ctrl = ScriptedController(cfg)
    ctrl.qd = np.full(cfg.robot.n_joints, 0.01)
    holder: list[Tick] = []
    plant = Integrator(cfg, holder)
    tick = Tick(cfg, controller=ctrl, adapter=InProcessArm(cfg.robot.n_joints), clock=SimClock())
    holder.append(tick)
    return InProcessLoop(tick, plant, recover=recover), plant, ctrl


def test_one_step_offers_then_enables_then_ticks_then_moves_the_plant(
        free: LapctlConfig) -> None:
    loop, plant, ctrl = loop_of(free)
    q0 = plant.q.copy()
    steps = [loop.step(T0 + k * 10 * MS) for k in range(20)]
    # The messages were offered before the enable of the first step (the tick saw IDLE) and
    # each was accepted by its mailbox.
    assert plant.seen_state[0] is S.IDLE
    assert all(env is not None for st in steps for _, env in st.offered)
    assert [ch for ch, _ in steps[0].offered] == ["in/joint_state", "in/keypoints"]
    assert steps[0].result.state is S.ACTIVE and loop.k == 20
    # What the arm ran is what the tick sent (valid at its instant), and the plant moved by it.
    for st, mv in zip(steps, plant.moves, strict=True):
        np.testing.assert_array_equal(st.qd_rad_s, st.result.command)
        np.testing.assert_array_equal(mv, st.result.command)
    assert any(st.result.command.any() for st in steps)
    np.testing.assert_allclose(plant.q, q0 + sum(plant.moves) * plant.dt, atol=1e-12)
    # The lockstep clock: each command is stamped at its step's time.
    assert [st.result.send_ns for st in steps] == [T0 + k * 10 * MS for k in range(20)]
    assert ctrl.steps and len(ctrl.frames) == 20


def latch_a_fault(loop: InProcessLoop, ctrl: ScriptedController, cfg: LapctlConfig) -> int:
    """Solver failures until the supervisor latches FAULT; returns the next step's time."""
    for k in range(5):
        loop.step(T0 + k * 10 * MS)
    ctrl.status = CycleStatus.SOLVE_FAILED
    k = 5
    while not loop.tick.supervisor.latched:
        assert k < 5 + 2 * cfg.watchdog.solver_fail_limit, "no fault"
        loop.step(T0 + k * 10 * MS)
        k += 1
    assert loop.tick.supervisor.state is S.FAULT and loop.recoveries == 0
    ctrl.status = CycleStatus.OK
    return T0 + k * 10 * MS


def test_a_latched_fault_is_reset_and_enabled_again_only_with_recover(
        free: LapctlConfig) -> None:
    loop, _, ctrl = loop_of(free, recover=True)
    now = latch_a_fault(loop, ctrl, free)
    st = loop.step(now)
    assert st.result.state is S.ACTIVE and loop.recoveries == 1 and ctrl.resets == 1
    assert st.result.command.any()

    kept, plant2, ctrl2 = loop_of(free)
    now = latch_a_fault(kept, ctrl2, free)
    for i in range(5):
        st = kept.step(now + i * 10 * MS)
        assert st.result.state is S.FAULT and not st.qd_rad_s.any()
    assert kept.recoveries == 0 and ctrl2.resets == 0
    assert not plant2.moves[-1].any()


def test_an_arm_that_was_stopped_moves_the_plant_with_zero(free: LapctlConfig) -> None:
    loop, plant, _ = loop_of(free)
    for k in range(10):
        loop.step(T0 + k * 10 * MS)
    assert plant.moves[-1].any()
    loop.tick.request("estop", None, T0 + 10 * 10 * MS)  # the arm leaves active: nothing written
    st = loop.step(T0 + 11 * 10 * MS)
    assert not st.result.wrote and not st.qd_rad_s.any() and not plant.moves[-1].any()


def test_the_driver_needs_an_arm_in_its_process(free: LapctlConfig) -> None:
    from tests.daemon.doubles import RecordingAdapter

    tick = Tick(free, controller=ScriptedController(free), adapter=RecordingAdapter(free))
    with pytest.raises(TypeError, match="InProcessArm"):
        InProcessLoop(tick, Integrator(free, [tick]))
    # The test robot of test_tick.py is one (it logs each write's arrival).
    assert isinstance(Robot(6), InProcessArm)
