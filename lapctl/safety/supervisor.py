"""The safety supervisor: the state machine and every watchdog rule of docs/method.md section 7.

One :meth:`Supervisor.evaluate` per loop cycle, after the controller has stepped, decides whether
the controller's command may go (only in ``active``, and never within the minimum number of stop
cycles after a stop). Requests (``enable``, ``disable``, ``estop``, ``reset``) come from ``ctl``.

Rules and their configuration (``[watchdog]``):

=========================================  ==========================================
keypoints older than keypoint_timeout_s    hold until fresh
joint state older than joint_state_timeout_s  hold (zero velocity)
joint state older than joint_state_fault_s fault
solver failure / non-finite / over budget  hold this cycle; solver_fail_limit in a row: fault
  (over budget: the solver's CPU time, not its wall time; a preempted tick is judged by the
  tick at the command's instant and by the late-tick rule below)
exception inside the controller            hold (internal_error, with its text); limit: fault
loop late by more than one period          counted; overrun_fault_limit in a row: hold
                                           until stop_cycles ticks on time (issue 11)
exception in a cycle                       hold; solver_fail_limit in a row: fault
deadman required and not held (fresh)      hold
stall watchdog fired                       hold (the adapter was stopped by the watchdog)
adapter unhealthy                          fault
RCM error beyond trocar.hold_error_m       hold (until it is back below, e.g. by hand)
RCM error beyond trocar.fault_error_m      fault
e-stop request                             estop
=========================================  ==========================================

The RCM rules apply when a ``[robot.trocar]`` is configured (``rcm_limits_m``); the error is the
controller's model error at the measured joints (:attr:`CycleCheck.rcm_error_m`).

A cycle that breaks several hold rules names one: late ticks, a stall, the deadman, no state,
stale joint state, stale keypoints, the RCM error, a lost view, a solve failure, in that order.

Faults are only raised while engaged (``active`` or ``hold``): idle already commands zero.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from lapctl.config.models import WatchdogConfig
from lapctl.messages import CycleStatus
from lapctl.safety.states import Reason, SupervisorState, Transition

_S = SupervisorState
_log = logging.getLogger("lapctl.safety")


@dataclass
class CycleCheck:
    """What the supervisor looks at each cycle; the node fills one instance in place.

    Ages [s] are ``now - stamp_ns`` of the newest accepted message (``inf`` when none yet).
    ``controller`` is the controller's status this cycle, None when it did not step;
    ``controller_error`` its error text (the exception for ``internal_error``).
    ``late`` is True when this tick started more than one period after its deadline.
    """

    now_ns: int = 0
    joint_state_age_s: float = math.inf
    keypoints_age_s: float = math.inf
    deadman_held: bool = False
    deadman_age_s: float = math.inf
    late: bool = False
    controller: CycleStatus | None = None
    controller_error: str = ""
    adapter_ok: bool = True
    adapter_detail: str = ""
    # Distance from the trocar point to the shaft line at the measured joints [m]; NaN: none.
    rcm_error_m: float = math.nan


class Supervisor:
    """State machine ``idle / active / hold / fault / estop`` with the watchdog rules.

    ``on_transition`` is called (and the transition logged) on every state change; it must not
    raise (an exception there is logged and swallowed).
    """

    def __init__(
        self,
        wd: WatchdogConfig,
        on_transition: Callable[[Transition], None] | None = None,
        history: int = 32,
        rcm_limits_m: tuple[float, float] | None = None,
    ) -> None:
        self.wd = wd
        # (hold, fault) limits of the RCM error [m] (robot.trocar), None without a trocar.
        self.rcm_limits_m = rcm_limits_m
        self.on_transition = on_transition
        self.state = _S.IDLE
        self.reason = Reason.STARTUP
        self.detail = ""
        self.transitions: deque[Transition] = deque(maxlen=history)
        self.last_fault: Transition | None = None
        self._zero_streak = wd.stop_cycles  # idle at start: already stopped long enough
        self._late_streak = 0
        self._solve_streak = 0
        self._error_streak = 0
        self._internal_streak = 0
        self._stall_pending = False
        self.counters: dict[str, int] = {
            "cycles": 0, "late": 0, "solve_failed": 0, "internal_errors": 0, "cycle_errors": 0,
            "stalls": 0,
            "transitions": 0, "holds": 0, "faults": 0, "estops": 0,
        }
        self.reason_counts: dict[str, int] = {}

    # ------------------------------------------------------------------ queries

    @property
    def engaged(self) -> bool:
        """True in ``active`` and ``hold``: autonomy is on."""
        return self.state is _S.ACTIVE or self.state is _S.HOLD

    @property
    def latched(self) -> bool:
        """True in ``fault`` and ``estop``: only ``reset`` leaves them."""
        return self.state is _S.FAULT or self.state is _S.ESTOP

    # ------------------------------------------------------------------ requests

    def enable(self, now_ns: int) -> tuple[bool, str]:
        """Start autonomy; refused in ``fault`` / ``estop``. Returns ``(ok, error)``."""
        if self.latched:
            return False, f"{self.state.value} ({self.reason.value}): reset first"
        if self.engaged:
            return True, ""
        if self._zero_streak >= self.wd.stop_cycles:
            self._enter(_S.ACTIVE, Reason.ENABLE, "", now_ns)
        else:
            self._enter(_S.HOLD, Reason.SETTLING, "minimum stop cycles", now_ns)
        return True, ""

    def disable(self, now_ns: int) -> tuple[bool, str]:
        """Stop autonomy (to ``idle``); in ``fault`` / ``estop`` the latch stays."""
        if self.engaged:
            self._enter(_S.IDLE, Reason.DISABLE, "", now_ns)
        return True, ""

    def estop(self, now_ns: int, detail: str = "") -> tuple[bool, str]:
        """Emergency stop from any state (the node also calls ``adapter.estop()``)."""
        if self.state is not _S.ESTOP:
            self._enter(_S.ESTOP, Reason.ESTOP_REQUEST, detail, now_ns)
        return True, ""

    def reset(self, now_ns: int) -> tuple[bool, str]:
        """Clear ``fault`` / ``estop`` to ``idle``; refused while engaged (disable first)."""
        if self.engaged:
            return False, f"{self.state.value}: disable before reset"
        if self.latched:
            self._late_streak = self._solve_streak = self._error_streak = 0
            self._internal_streak = 0
            self._stall_pending = False
            self._enter(_S.IDLE, Reason.RESET, "", now_ns)
        return True, ""

    # ------------------------------------------------------------------ per cycle

    def note_stall(self) -> None:
        """The stall watchdog fired (and stopped the adapter) since the last cycle."""
        self._stall_pending = True
        self.counters["stalls"] += 1

    def note_cycle_done(self) -> None:
        """This cycle ran to its end without an exception (resets the error streak; an
        exception after :meth:`evaluate`, in the adapter write, must still count)."""
        self._error_streak = 0

    def note_cycle_error(self, now_ns: int, detail: str) -> None:
        """An exception ended this cycle; a zero command was sent instead."""
        self.counters["cycles"] += 1
        self.counters["cycle_errors"] += 1
        self._error_streak += 1
        self._zero_streak += 1
        if not self.engaged:
            return
        if self._error_streak >= self.wd.solver_fail_limit:
            self._enter(_S.FAULT, Reason.CYCLE_ERRORS, detail, now_ns)
        else:
            self._hold(Reason.CYCLE_ERROR, detail, now_ns)

    def evaluate(self, c: CycleCheck) -> bool:
        """Apply every rule to this cycle; True when the controller's command may go."""
        wd = self.wd
        cnt = self.counters
        cnt["cycles"] += 1
        if c.late:
            self._late_streak += 1
            cnt["late"] += 1
        else:
            self._late_streak = 0
        if c.controller is CycleStatus.SOLVE_FAILED:
            self._solve_streak += 1
            cnt["solve_failed"] += 1
        else:
            self._solve_streak = 0
        if c.controller is CycleStatus.INTERNAL_ERROR:
            self._internal_streak += 1
            cnt["internal_errors"] += 1
        else:
            self._internal_streak = 0
        stall = self._stall_pending
        self._stall_pending = False

        if not self.engaged:
            self._zero_streak += 1
            return False

        # Latched faults first.
        if c.joint_state_age_s > wd.joint_state_fault_s:
            return self._fault(Reason.JOINT_STATE_LOST, _age_text(c.joint_state_age_s), c.now_ns)
        if self._solve_streak >= wd.solver_fail_limit:
            return self._fault(
                Reason.SOLVER_FAILURES, f"{self._solve_streak} failures in a row", c.now_ns
            )
        if self._internal_streak >= wd.solver_fail_limit:
            return self._fault(Reason.INTERNAL_ERRORS, c.controller_error, c.now_ns)
        if not c.adapter_ok:
            return self._fault(Reason.ADAPTER_FAULT, c.adapter_detail, c.now_ns)
        rcm_over = 0
        if self.rcm_limits_m is not None and math.isfinite(c.rcm_error_m):
            hold_m, fault_m = self.rcm_limits_m
            rcm_over = 2 if c.rcm_error_m > fault_m else 1 if c.rcm_error_m > hold_m else 0
            if rcm_over == 2:
                return self._fault(Reason.RCM_FAULT, _mm_text(c.rcm_error_m, fault_m), c.now_ns)

        # Transient holds.
        cause: Reason | None = None
        detail = ""
        if self._late_streak >= wd.overrun_fault_limit:
            # Late ticks come from load (a flood, a busy machine), not from a broken part: the
            # arm holds still while the loop cannot keep time and resumes once it does. Not
            # latched (issue 11: a flood latched a fault); a hung loop is the stall watchdog's.
            cause, detail = Reason.OVERRUNS, f"{self._late_streak} late ticks in a row"
        elif stall:
            # Before the input ages: a tick after a hung loop finds its inputs old because the
            # loop hung, so the stall is the cause to name.
            cause = Reason.STALL
        elif wd.deadman_required and not (c.deadman_held and c.deadman_age_s <= wd.deadman_timeout_s):
            cause = Reason.DEADMAN
            fresh = c.deadman_age_s <= wd.deadman_timeout_s
            detail = "not held" if fresh else _age_text(c.deadman_age_s)
        elif c.controller is None or c.controller is CycleStatus.NO_STATE:
            cause = Reason.NO_STATE
        elif c.joint_state_age_s > wd.joint_state_timeout_s:
            cause, detail = Reason.JOINT_STATE_STALE, _age_text(c.joint_state_age_s)
        elif c.keypoints_age_s > wd.keypoint_timeout_s:
            cause, detail = Reason.KEYPOINTS_STALE, _age_text(c.keypoints_age_s)
        elif rcm_over:
            assert self.rcm_limits_m is not None
            cause, detail = Reason.RCM_ERROR, _mm_text(c.rcm_error_m, self.rcm_limits_m[0])
        elif c.controller is CycleStatus.VIEW_LOST:
            cause = Reason.VIEW_LOST
        elif c.controller is CycleStatus.SOLVE_FAILED:
            cause, detail = Reason.SOLVE_FAILED, c.controller_error
        elif c.controller is CycleStatus.INTERNAL_ERROR:
            cause, detail = Reason.INTERNAL_ERROR, c.controller_error
        if cause is not None:
            self._hold(cause, detail, c.now_ns)
            self._zero_streak += 1
            return False

        if self.state is _S.HOLD:
            if self._zero_streak < wd.stop_cycles:
                self._zero_streak += 1
                return False
            self._enter(_S.ACTIVE, Reason.CLEARED, f"after {self.reason.value}", c.now_ns)
        self._zero_streak = 0
        return True

    # ------------------------------------------------------------------ internals

    def _fault(self, reason: Reason, detail: str, now_ns: int) -> bool:
        self._enter(_S.FAULT, reason, detail, now_ns)
        self._zero_streak += 1
        return False

    def _hold(self, reason: Reason, detail: str, now_ns: int) -> None:
        if self.state is _S.ACTIVE:
            self._enter(_S.HOLD, reason, detail, now_ns)
            return
        if self.reason is not reason:
            # Still in hold, for another cause: counted, not a state change.
            self.reason_counts[reason.value] = self.reason_counts.get(reason.value, 0) + 1
        self.reason, self.detail = reason, detail

    def _enter(self, new: SupervisorState, reason: Reason, detail: str, now_ns: int) -> None:
        old = self.state
        # The zero streak is not reset here: only a cycle that lets motion through ends it.
        self.state, self.reason, self.detail = new, reason, detail
        t = Transition(now_ns, old, new, reason, detail)
        self.transitions.append(t)
        cnt = self.counters
        cnt["transitions"] += 1
        self.reason_counts[reason.value] = self.reason_counts.get(reason.value, 0) + 1
        if new is _S.HOLD:
            cnt["holds"] += 1
        elif new is _S.FAULT:
            cnt["faults"] += 1
            self.last_fault = t
        elif new is _S.ESTOP:
            cnt["estops"] += 1
            self.last_fault = t
        level = logging.WARNING if new in (_S.FAULT, _S.ESTOP) else logging.INFO
        _log.log(level, "supervisor %s -> %s (%s%s)", old.value, new.value, reason.value,
                 f": {detail}" if detail else "")
        if self.on_transition is not None:
            try:
                self.on_transition(t)
            except Exception:
                _log.exception("transition callback failed")


def _mm_text(error_m: float, limit_m: float) -> str:
    return f"shaft {error_m * 1e3:.2f} mm off the trocar (limit {limit_m * 1e3:.2f} mm)"


def _age_text(age_s: float) -> str:
    return "never received" if math.isinf(age_s) else f"{age_s * 1e3:.0f} ms old"
