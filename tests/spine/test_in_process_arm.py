"""The in-process arm (eval, replay, bench, tests) follows the real adapter's lifecycle and runs a
command only while it is valid."""

from __future__ import annotations

import numpy as np

from lapctl.spine import InProcessArm


def test_command_runs_until_its_validity_then_zero() -> None:
    arm = InProcessArm(3)
    assert np.array_equal(arm.command_at(0), np.zeros(3))
    qd = np.array([0.1, -0.2, 0.3])
    arm.write(qd, valid_until_ns=1_000)
    qd[0] = 9.0  # the arm keeps its own copy
    assert np.array_equal(arm.command_at(1_000), [0.1, -0.2, 0.3])
    assert np.array_equal(arm.command_at(1_001), np.zeros(3))
    arm.stop()
    assert np.array_equal(arm.command_at(0), np.zeros(3))


def test_lifecycle_as_the_adapter_base() -> None:
    arm = InProcessArm(2)
    assert arm.active and arm.lifecycle == "active"
    arm.write(np.ones(2), valid_until_ns=10)
    arm.estop()
    assert not arm.active and arm.lifecycle == "inactive"
    assert np.array_equal(arm.command_at(5), np.zeros(2))  # estop stops
    arm.activate()
    assert arm.active
    arm.write(np.ones(2), valid_until_ns=10)
    arm.deactivate()
    assert not arm.active
    assert np.array_equal(arm.command_at(5), np.zeros(2))  # deactivate stops


def test_health_reports_what_it_is_told() -> None:
    arm = InProcessArm(1)
    assert arm.health() == (True, "")
    arm.healthy = (False, "arm reports a fault")
    assert arm.health() == (False, "arm reports a fault")
