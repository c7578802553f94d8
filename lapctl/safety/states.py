"""Supervisor states, the reasons for leaving ``active``, and the transition record."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum


class SupervisorState(StrEnum):
    """docs/method.md section 7: only ``active`` lets a nonzero command through."""

    IDLE = "idle"      # no autonomy, zero velocity
    ACTIVE = "active"  # autonomy: the controller's command goes (through the safety filter)
    HOLD = "hold"      # transient stop: returns to active by itself when the cause clears
    FAULT = "fault"    # latched stop: needs ``reset``
    ESTOP = "estop"    # latched emergency stop: needs ``reset``


class Reason(StrEnum):
    """Why the supervisor changed state (hold, fault and estop causes, and requests)."""

    # requests
    STARTUP = "startup"
    ENABLE = "enable"
    DISABLE = "disable"
    RESET = "reset"
    ESTOP_REQUEST = "estop_request"
    CLEARED = "cleared"                    # hold cause gone and the minimum stop cycles done
    SETTLING = "settling"                  # enabled, waiting out the minimum stop cycles
    # hold causes (transient)
    DEADMAN = "deadman"                    # deadman required and not held / not fresh
    JOINT_STATE_STALE = "joint_state_stale"
    KEYPOINTS_STALE = "keypoints_stale"
    NO_STATE = "no_state"                  # no joint state received yet / bad state
    VIEW_LOST = "view_lost"                # no estimate of the tracked point
    SOLVE_FAILED = "solve_failed"          # QP failed, non-finite, or over its time budget
    CYCLE_ERROR = "cycle_error"            # an exception ended the cycle
    INTERNAL_ERROR = "internal_error"      # an exception inside the controller's step
    STALL = "stall"                        # the stall watchdog stopped the adapter
    RCM_ERROR = "rcm_error"                # shaft off the trocar beyond robot.trocar.hold_error_m
    # fault causes (latched)
    JOINT_STATE_LOST = "joint_state_lost"
    SOLVER_FAILURES = "solver_failures"    # solver_fail_limit failures in a row
    OVERRUNS = "overruns"                  # overrun_fault_limit late ticks in a row (a hold)
    CYCLE_ERRORS = "cycle_errors"          # solver_fail_limit cycle exceptions in a row
    INTERNAL_ERRORS = "internal_errors"    # solver_fail_limit controller exceptions in a row
    ADAPTER_FAULT = "adapter_fault"        # the adapter reports itself unhealthy
    RCM_FAULT = "rcm_fault"                # shaft off the trocar beyond robot.trocar.fault_error_m


HOLD_REASONS = frozenset({
    Reason.DEADMAN, Reason.JOINT_STATE_STALE, Reason.KEYPOINTS_STALE, Reason.NO_STATE,
    Reason.VIEW_LOST, Reason.SOLVE_FAILED, Reason.CYCLE_ERROR, Reason.INTERNAL_ERROR,
    Reason.STALL, Reason.SETTLING, Reason.OVERRUNS, Reason.RCM_ERROR,
})
FAULT_REASONS = frozenset({
    Reason.JOINT_STATE_LOST, Reason.SOLVER_FAILURES, Reason.CYCLE_ERRORS,
    Reason.INTERNAL_ERRORS, Reason.ADAPTER_FAULT, Reason.RCM_FAULT,
})


@dataclass(frozen=True, slots=True)
class Transition:
    """One state change, stamped with the daemon's time.time_ns()."""

    stamp_ns: int
    old: SupervisorState
    new: SupervisorState
    reason: Reason
    detail: str = ""

    def as_dict(self) -> dict[str, object]:
        """Plain-data form for status, logs and the recorder."""
        return {
            "stamp_ns": self.stamp_ns, "from": self.old.value, "to": self.new.value,
            "reason": self.reason.value, "detail": self.detail,
        }
