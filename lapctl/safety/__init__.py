"""Safety: the supervisor state machine with the watchdog rules, and the final command filter.

The names below are imported lazily (PEP 562): ``lapctl status`` reads the states
(:mod:`lapctl.safety.states`, a leaf) without loading the filter and its kinematics.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from lapctl.lazy import lazy_attributes

if TYPE_CHECKING:
    from lapctl.safety.filter import SafetyFilter
    from lapctl.safety.states import (
        FAULT_REASONS,
        HOLD_REASONS,
        Reason,
        SupervisorState,
        Transition,
    )
    from lapctl.safety.supervisor import CycleCheck, Supervisor

_LAZY = {
    "SafetyFilter": "lapctl.safety.filter",
    "FAULT_REASONS": "lapctl.safety.states",
    "HOLD_REASONS": "lapctl.safety.states",
    "Reason": "lapctl.safety.states",
    "SupervisorState": "lapctl.safety.states",
    "Transition": "lapctl.safety.states",
    "CycleCheck": "lapctl.safety.supervisor",
    "Supervisor": "lapctl.safety.supervisor",
}


__getattr__ = lazy_attributes(__name__, _LAZY, globals())


__all__ = [
    "FAULT_REASONS",
    "HOLD_REASONS",
    "CycleCheck",
    "Reason",
    "SafetyFilter",
    "Supervisor",
    "SupervisorState",
    "Transition",
]
