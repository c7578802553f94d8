"""The servo integration and the homing watch, driven directly (no I/O)."""

from __future__ import annotations

import numpy as np

from hw_adapters.ros2.cdr import OperatingStateMsg
from hw_adapters.ros2.ecm import HomingWatch, ServoIntegrator

MS = 1_000_000
LO = np.array([-1.5708, -0.76794, 0.0, -1.552])
HI = np.array([1.5708, 1.1344, 0.255, 1.552])
TOL = np.array([0.6, 0.6, 0.03, 0.25])


def _servo() -> ServoIntegrator:
    s = ServoIntegrator(LO, HI, TOL, 0.5, 0.01)
    s.seed(np.array([0.0, 0.0, 0.12, 0.0]), 0)
    return s


def test_integrates_one_period_ahead_with_feed_forward() -> None:
    s = _servo()
    qd = np.array([0.2, -0.1, 0.01, 0.0])
    q_meas = np.array([0.0, 0.0, 0.12, 0.0])
    c0 = s.command(qd, 50 * MS, 0, q_meas)
    np.testing.assert_allclose(c0.position, [0.002, -0.001, 0.1201, 0.0])
    np.testing.assert_allclose(c0.velocity, qd)
    # 10 ms later: q advanced along the command, the next target another period ahead.
    c1 = s.command(qd, 60 * MS, 10 * MS, q_meas)
    np.testing.assert_allclose(s.q, [0.002, -0.001, 0.1201, 0.0])
    np.testing.assert_allclose(c1.position, [0.004, -0.002, 0.1202, 0.0])
    # 100 steps: exactly qd * t.
    for k in range(2, 101):
        s.command(qd, k * 10 * MS + 50 * MS, k * 10 * MS, s.q)
    np.testing.assert_allclose(s.q, np.array([0.0, 0.0, 0.12, 0.0]) + qd * 1.0, atol=1e-12)


def test_validity_is_honoured() -> None:
    s = _servo()
    qd = np.array([0.5, 0.0, 0.0, 0.0])
    s.command(qd, 20 * MS, 0, s.q)            # valid 20 ms only
    # The next command comes 200 ms later: only the valid 20 ms were integrated.
    c = s.command(np.zeros(4), 250 * MS, 200 * MS, s.q)
    np.testing.assert_allclose(s.q[0], 0.5 * 0.020)
    np.testing.assert_allclose(c.position[0], 0.01)
    # A command already expired moves nothing (lead 0).
    c2 = s.command(qd, 190 * MS, 300 * MS, s.q)
    np.testing.assert_allclose(c2.position[0], 0.01)
    # A command valid 3 ms: the target leads by 3 ms, not a full period.
    c3 = s.command(qd, 303 * MS, 300 * MS, s.q)
    np.testing.assert_allclose(c3.position[0], 0.01 + 0.5 * 0.003)


def test_clamped_to_limits_and_to_the_tracking_window() -> None:
    s = ServoIntegrator(LO, HI, TOL, 0.5, 0.01)
    s.seed(np.array([1.5700, 0.0, 0.2548, 0.0]), 0)
    qd = np.array([0.5, 0.0, 0.06, 0.0])
    c = s.command(qd, 50 * MS, 0, s.q.copy())
    assert c.position[0] == HI[0] and c.position[2] == HI[2]
    assert c.clamped[0] and c.clamped[2] and not c.clamped[1]
    assert c.velocity[0] == 0.0 and c.velocity[2] == 0.0   # no feed-forward into a limit
    # The arm does not follow (measured stays): the target never gets more than half the
    # tolerance ahead, however long the command runs, and q does not wind up.
    s2 = _servo()
    q_meas = np.array([0.0, 0.0, 0.12, 0.0])
    qd2 = np.array([0.5, 0.5, 0.06, 0.5])
    for k in range(300):
        c = s2.command(qd2, k * 10 * MS + 50 * MS, k * 10 * MS, q_meas)
        assert np.all(np.abs(c.position - q_meas) <= TOL * 0.5 + 1e-12)
    np.testing.assert_allclose(c.position - q_meas, TOL * 0.5)
    assert np.all(s2.q - q_meas <= TOL * 0.5 + 1e-12)   # no wind-up beyond the window
    assert s2.clamps > 0


def test_no_measured_state_no_motion_and_hold() -> None:
    s = _servo()
    qd = np.array([0.3, 0.0, 0.0, 0.0])
    c = s.command(qd, 50 * MS, 0, None)
    np.testing.assert_allclose(c.position, [0.0, 0.0, 0.12, 0.0])
    assert not c.velocity.any()
    s.command(qd, 100 * MS, 10 * MS, s.q)
    h = s.hold(15 * MS)                       # 5 ms of the running command, then nothing
    np.testing.assert_allclose(h.position[0], 0.3 * 0.005)
    assert not h.velocity.any()
    c2 = s.command(np.zeros(4), 500 * MS, 400 * MS, s.q)
    np.testing.assert_allclose(c2.position[0], 0.3 * 0.005)


def _op(state: str, homed: bool, busy: bool) -> OperatingStateMsg:
    return OperatingStateMsg(0, state, homed, busy)


def test_homing_watch_is_not_fooled_by_the_trap() -> None:
    w = HomingWatch(settle_s=0.3)
    # Before `home`: the arm was ENABLED, homed and idle already: not counted.
    w.update(_op("ENABLED", True, False), 0.0)
    w.start()
    assert not w.ready(10.0)
    seq = [(0.1, _op("ENABLED", False, True)),     # calibrating encoders
           (0.3, _op("ENABLED", True, False)),     # ENCODERS_BIASED: the trap
           (0.35, _op("ENABLED", True, True)),     # HOMING
           (1.5, _op("ENABLED", True, False))]     # HOMED
    for t, st in seq[:2]:
        w.update(st, t)
    assert not w.ready(0.4)                         # ready state too young
    w.update(seq[2][1], seq[2][0])
    assert not w.ready(1.0)                         # busy again: the trap did not count
    w.update(seq[3][1], seq[3][0])
    assert not w.ready(1.7)
    assert w.ready(1.8)
    # A fault resets it.
    w.update(_op("FAULT", True, False), 1.9)
    assert not w.ready(5.0)


def test_homing_watch_without_busy_never_ready() -> None:
    w = HomingWatch(settle_s=0.1)
    w.start()
    w.update(_op("ENABLED", True, False), 0.0)
    assert not w.ready(100.0)
