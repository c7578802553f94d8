"""Every watchdog rule of docs/method.md section 7 at the supervisor: feed the condition, check the
decision (command allowed or zero) and the state."""

from __future__ import annotations

import math

import pytest

from lapctl.config import LapctlConfig, WatchdogConfig
from lapctl.messages import CycleStatus
from lapctl.safety import CycleCheck, Reason, Supervisor, SupervisorState, Transition

S = SupervisorState
NOW = 1_700_000_000_000_000_000


@pytest.fixture()
def wd(cfg: LapctlConfig) -> WatchdogConfig:
    return cfg.watchdog


def healthy(now_ns: int = NOW) -> CycleCheck:
    return CycleCheck(now_ns=now_ns, joint_state_age_s=0.005, keypoints_age_s=0.02,
                      deadman_held=True, deadman_age_s=0.01, late=False,
                      controller=CycleStatus.OK, adapter_ok=True)


def active(wd: WatchdogConfig, log: list[Transition] | None = None) -> Supervisor:
    sv = Supervisor(wd, on_transition=None if log is None else log.append)
    assert sv.enable(NOW) == (True, "")
    assert sv.state is S.ACTIVE
    assert sv.evaluate(healthy()) is True
    return sv


def run_healthy_until_active(sv: Supervisor, max_cycles: int = 50) -> int:
    """Healthy cycles until motion is allowed again; how many zero cycles that took."""
    for i in range(max_cycles):
        if sv.evaluate(healthy()):
            return i
    raise AssertionError("never left hold")


def test_starts_idle_with_zero_command(wd: WatchdogConfig) -> None:
    sv = Supervisor(wd)
    assert sv.state is S.IDLE
    for _ in range(5):
        assert sv.evaluate(healthy()) is False
    assert sv.state is S.IDLE
    assert sv.counters["transitions"] == 0


def test_explicit_enable_starts_autonomy(wd: WatchdogConfig) -> None:
    log: list[Transition] = []
    sv = active(wd, log)
    assert [(t.old, t.new, t.reason) for t in log] == [(S.IDLE, S.ACTIVE, Reason.ENABLE)]
    assert sv.disable(NOW) == (True, "")
    assert sv.state is S.IDLE
    assert sv.evaluate(healthy()) is False


def test_stale_keypoints_hold_until_fresh_and_minimum_stop_cycles(wd: WatchdogConfig) -> None:
    sv = active(wd)
    c = healthy()
    c.keypoints_age_s = wd.keypoint_timeout_s + 0.001
    assert sv.evaluate(c) is False
    assert (sv.state, sv.reason) == (S.HOLD, Reason.KEYPOINTS_STALE)
    for _ in range(3):
        assert sv.evaluate(c) is False
    assert sv.state is S.HOLD
    # Fresh again: back to active only after stop_cycles zero cycles in total.
    zeros = run_healthy_until_active(sv)
    assert sv.state is S.ACTIVE
    assert zeros == max(0, wd.stop_cycles - 4)


def test_one_cycle_hold_still_gives_the_minimum_stop_cycles(wd: WatchdogConfig) -> None:
    sv = active(wd)
    c = healthy()
    c.controller = CycleStatus.VIEW_LOST
    assert sv.evaluate(c) is False
    assert (sv.state, sv.reason) == (S.HOLD, Reason.VIEW_LOST)
    zeros = run_healthy_until_active(sv)
    assert 1 + zeros == wd.stop_cycles


def test_stale_joint_state_holds_then_faults(wd: WatchdogConfig) -> None:
    sv = active(wd)
    c = healthy()
    c.joint_state_age_s = wd.joint_state_timeout_s + 0.001
    assert sv.evaluate(c) is False
    assert (sv.state, sv.reason) == (S.HOLD, Reason.JOINT_STATE_STALE)
    c.joint_state_age_s = wd.joint_state_fault_s + 0.001
    assert sv.evaluate(c) is False
    assert (sv.state, sv.reason) == (S.FAULT, Reason.JOINT_STATE_LOST)
    # Latched: healthy input does not clear it, enable is refused, reset is needed.
    assert sv.evaluate(healthy()) is False
    assert sv.state is S.FAULT
    ok, err = sv.enable(NOW)
    assert not ok and "reset" in err
    assert sv.reset(NOW) == (True, "")
    assert sv.state is S.IDLE
    # Hold, fault and one more cycle were stops already: enable goes straight to active.
    assert sv.enable(NOW)[0]
    assert sv.state is S.ACTIVE
    assert sv.evaluate(healthy()) is True


def test_never_received_joint_state_faults_once_enabled(wd: WatchdogConfig) -> None:
    sv = Supervisor(wd)
    c = healthy()
    c.joint_state_age_s = math.inf
    c.controller = None
    assert sv.evaluate(c) is False and sv.state is S.IDLE  # idle: nothing to fault
    sv.enable(NOW)
    assert sv.evaluate(c) is False
    assert (sv.state, sv.reason) == (S.FAULT, Reason.JOINT_STATE_LOST)
    assert "never received" in sv.detail


def test_no_state_holds(wd: WatchdogConfig) -> None:
    sv = active(wd)
    c = healthy()
    c.controller = CycleStatus.NO_STATE
    assert sv.evaluate(c) is False
    assert (sv.state, sv.reason) == (S.HOLD, Reason.NO_STATE)


def test_solver_failures_hold_then_fault_after_the_limit(wd: WatchdogConfig) -> None:
    sv = active(wd)
    c = healthy()
    c.controller = CycleStatus.SOLVE_FAILED
    for i in range(wd.solver_fail_limit - 1):
        assert sv.evaluate(c) is False
        assert (sv.state, sv.reason) == (S.HOLD, Reason.SOLVE_FAILED), i
    assert sv.evaluate(c) is False
    assert (sv.state, sv.reason) == (S.FAULT, Reason.SOLVER_FAILURES)
    assert sv.counters["solve_failed"] == wd.solver_fail_limit


def test_solver_failures_must_be_in_a_row(wd: WatchdogConfig) -> None:
    sv = active(wd)
    bad = healthy()
    bad.controller = CycleStatus.SOLVE_FAILED
    for _ in range(3):
        for _ in range(wd.solver_fail_limit - 1):
            assert sv.evaluate(bad) is False
        assert sv.evaluate(healthy()) is True  # hold lasted longer than the stop cycles
    assert sv.state is S.ACTIVE
    assert sv.counters["faults"] == 0


def test_late_ticks_count_then_hold_until_on_time(wd: WatchdogConfig) -> None:
    """A streak of late ticks holds the arm still; it resumes once ticks are on time again
    (issue 11: under a flood this latched a fault that only an operator could clear)."""
    sv = active(wd)
    c = healthy()
    c.late = True
    for _ in range(wd.overrun_fault_limit - 1):
        assert sv.evaluate(c) is True  # counted, the command still goes
        assert sv.state is S.ACTIVE
    assert sv.evaluate(c) is False
    assert (sv.state, sv.reason) == (S.HOLD, Reason.OVERRUNS)
    assert sv.counters["late"] == wd.overrun_fault_limit
    for _ in range(50):  # still late: still holding, nothing latched
        assert sv.evaluate(c) is False
    assert sv.state is S.HOLD and sv.counters["faults"] == 0 and not sv.latched
    # On time again: the arm has been still for more than stop_cycles, so it moves at once.
    assert sv.evaluate(healthy()) is True
    assert sv.state is S.ACTIVE


def test_late_ticks_must_be_in_a_row(wd: WatchdogConfig) -> None:
    sv = active(wd)
    late = healthy()
    late.late = True
    for _ in range(4):
        for _ in range(wd.overrun_fault_limit - 1):
            sv.evaluate(late)
        sv.evaluate(healthy())
    assert sv.state is S.ACTIVE


def test_deadman(cfg: LapctlConfig) -> None:
    wd = cfg.watchdog.model_copy(update={"deadman_required": True})
    sv = active(wd)
    c = healthy()
    c.deadman_held = False
    assert sv.evaluate(c) is False
    assert (sv.state, sv.reason, sv.detail) == (S.HOLD, Reason.DEADMAN, "not held")
    c.deadman_held, c.deadman_age_s = True, wd.deadman_timeout_s + 0.01
    assert sv.evaluate(c) is False
    assert sv.reason is Reason.DEADMAN and "ms old" in sv.detail
    assert run_healthy_until_active(sv) >= 0
    assert sv.state is S.ACTIVE


def test_deadman_not_required_ignores_it(wd: WatchdogConfig) -> None:
    assert wd.deadman_required is False
    sv = active(wd)
    c = healthy()
    c.deadman_held, c.deadman_age_s = False, math.inf
    assert sv.evaluate(c) is True


def test_estop_latches_and_needs_reset(wd: WatchdogConfig) -> None:
    log: list[Transition] = []
    sv = active(wd, log)
    assert sv.estop(NOW, "pedal") == (True, "")
    assert sv.state is S.ESTOP
    assert sv.evaluate(healthy()) is False
    assert sv.enable(NOW)[0] is False
    assert sv.disable(NOW) == (True, "") and sv.state is S.ESTOP
    assert sv.reset(NOW) == (True, "") and sv.state is S.IDLE
    assert [t.new for t in log] == [S.ACTIVE, S.ESTOP, S.IDLE]
    assert log[1].reason is Reason.ESTOP_REQUEST and log[1].detail == "pedal"


def test_estop_from_every_state(wd: WatchdogConfig) -> None:
    for setup in ("idle", "hold", "fault"):
        sv = active(wd)
        if setup == "idle":
            sv.disable(NOW)
        elif setup == "hold":
            c = healthy()
            c.controller = CycleStatus.VIEW_LOST
            sv.evaluate(c)
        else:
            c = healthy()
            c.adapter_ok, c.adapter_detail = False, "bridge gone"
            sv.evaluate(c)
        sv.estop(NOW)
        assert sv.state is S.ESTOP, setup


def test_reset_refused_while_engaged(wd: WatchdogConfig) -> None:
    sv = active(wd)
    ok, err = sv.reset(NOW)
    assert not ok and "disable" in err
    assert sv.state is S.ACTIVE


def test_adapter_unhealthy_faults(wd: WatchdogConfig) -> None:
    sv = active(wd)
    c = healthy()
    c.adapter_ok, c.adapter_detail = False, "robot driver 'robot' not alive"
    assert sv.evaluate(c) is False
    assert (sv.state, sv.reason, sv.detail) == (S.FAULT, Reason.ADAPTER_FAULT, c.adapter_detail)


def test_stall_holds_for_the_stop_cycles(wd: WatchdogConfig) -> None:
    sv = active(wd)
    sv.note_stall()
    assert sv.evaluate(healthy()) is False
    assert (sv.state, sv.reason) == (S.HOLD, Reason.STALL)
    assert 1 + run_healthy_until_active(sv) == wd.stop_cycles


def test_a_stall_is_named_before_the_input_ages_it_caused(wd: WatchdogConfig) -> None:
    sv = active(wd)
    sv.note_stall()
    c = healthy()
    c.keypoints_age_s = wd.keypoint_timeout_s + 0.06  # the loop hung: the inputs look old
    c.joint_state_age_s = wd.joint_state_timeout_s + 0.01
    assert sv.evaluate(c) is False
    assert (sv.state, sv.reason) == (S.HOLD, Reason.STALL)
    # The stall is one event: if the inputs stay old, the next cycle names them.
    assert sv.evaluate(c) is False
    assert sv.reason is Reason.JOINT_STATE_STALE


def test_cycle_errors_hold_then_fault(wd: WatchdogConfig) -> None:
    sv = active(wd)
    for _ in range(wd.solver_fail_limit - 1):
        sv.note_cycle_error(NOW, "boom")
        assert (sv.state, sv.reason) == (S.HOLD, Reason.CYCLE_ERROR)
    sv.note_cycle_error(NOW, "boom")
    assert (sv.state, sv.reason) == (S.FAULT, Reason.CYCLE_ERRORS)


def test_cycle_errors_in_idle_change_nothing(wd: WatchdogConfig) -> None:
    sv = Supervisor(wd)
    for _ in range(3 * wd.solver_fail_limit):
        sv.note_cycle_error(NOW, "boom")
    assert sv.state is S.IDLE
    assert sv.counters["cycle_errors"] == 3 * wd.solver_fail_limit


def test_enable_right_after_a_stop_settles_first(wd: WatchdogConfig) -> None:
    sv = active(wd)
    sv.disable(NOW)
    sv.enable(NOW)
    assert (sv.state, sv.reason) == (S.HOLD, Reason.SETTLING)
    assert run_healthy_until_active(sv) == wd.stop_cycles


def test_transition_callback_errors_are_contained(wd: WatchdogConfig) -> None:
    def boom(t: Transition) -> None:
        raise RuntimeError("subscriber bug")

    sv = Supervisor(wd, on_transition=boom)
    assert sv.enable(NOW) == (True, "")
    assert sv.state is S.ACTIVE
    assert sv.transitions[-1].as_dict()["to"] == "active"


def test_rcm_error_holds_beyond_the_first_limit_and_faults_beyond_the_second(
    cfg: LapctlConfig, wd: WatchdogConfig
) -> None:
    tr = cfg.robot.trocar
    assert tr is not None
    log: list[Transition] = []
    sv = Supervisor(wd, on_transition=log.append, rcm_limits_m=(tr.hold_error_m, tr.fault_error_m))
    assert sv.enable(NOW) == (True, "")
    c = healthy()
    c.rcm_error_m = 0.5 * tr.hold_error_m
    assert sv.evaluate(c) is True and sv.state is S.ACTIVE
    c.rcm_error_m = 1.01 * tr.hold_error_m
    assert sv.evaluate(c) is False
    assert (sv.state, sv.reason) == (S.HOLD, Reason.RCM_ERROR)
    assert f"limit {tr.hold_error_m * 1e3:.2f} mm" in sv.detail
    # Stays held while the shaft is off; back to active once it is within the limit again.
    assert sv.evaluate(c) is False
    c.rcm_error_m = 0.9 * tr.hold_error_m
    # (the two held cycles count toward the minimum stop cycles)
    assert run_healthy_until_rcm(sv, c) == wd.stop_cycles - 2
    assert sv.state is S.ACTIVE
    c.rcm_error_m = 1.01 * tr.fault_error_m
    assert sv.evaluate(c) is False
    assert (sv.state, sv.reason) == (S.FAULT, Reason.RCM_FAULT)
    c.rcm_error_m = 0.0
    assert sv.evaluate(c) is False and sv.state is S.FAULT  # latched: reset needed
    assert [t.reason for t in log] == [Reason.ENABLE, Reason.RCM_ERROR, Reason.CLEARED,
                                       Reason.RCM_FAULT]


def run_healthy_until_rcm(sv: Supervisor, c: CycleCheck, max_cycles: int = 50) -> int:
    for i in range(max_cycles):
        if sv.evaluate(c):
            return i
    raise AssertionError("never left hold")


def test_rcm_rules_need_a_trocar(wd: WatchdogConfig) -> None:
    sv = active(wd)
    c = healthy()
    c.rcm_error_m = 1.0  # a metre off: no limits configured, so no RCM rule applies
    assert sv.evaluate(c) is True
    sv2 = Supervisor(wd, rcm_limits_m=(0.002, 0.005))
    assert sv2.enable(NOW) == (True, "")
    c.rcm_error_m = math.nan  # no estimate this cycle (no joint state): the NO_STATE rule's job
    assert sv2.evaluate(c) is True
