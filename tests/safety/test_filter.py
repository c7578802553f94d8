"""The safety filter: nothing non-finite or beyond the limits leaves it."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lapctl.config import LapctlConfig
from lapctl.safety import SafetyFilter

PERIOD_S = 0.01


@pytest.fixture()
def flt(cfg: LapctlConfig) -> SafetyFilter:
    return SafetyFilter(cfg.robot, PERIOD_S, lookahead_s=cfg.watchdog.command_valid_for_s)


def mid(flt: SafetyFilter) -> np.ndarray:
    return 0.5 * (flt.q_lo_rad + flt.q_hi_rad)


def ramp(flt: SafetyFilter, cmd: np.ndarray, q: np.ndarray, cycles: int = 200) -> np.ndarray:
    out = np.zeros(flt.n)
    for _ in range(cycles):
        out = flt.apply(cmd, q)
    return out


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_command_gives_zero(flt: SafetyFilter, bad: float) -> None:
    cmd = np.full(flt.n, 0.01)
    ramp(flt, cmd, mid(flt), 5)
    cmd[2] = bad
    out = flt.apply(cmd, mid(flt))
    np.testing.assert_array_equal(out, np.zeros(flt.n))
    assert flt.counters["non_finite"] == 1


def test_wrong_shape_or_bad_state_gives_zero(flt: SafetyFilter) -> None:
    np.testing.assert_array_equal(flt.apply(np.zeros(flt.n + 1) + 0.1, mid(flt)), 0.0)
    np.testing.assert_array_equal(flt.apply(np.full(flt.n, 0.01), None), 0.0)
    q = mid(flt)
    q[0] = np.nan
    np.testing.assert_array_equal(flt.apply(np.full(flt.n, 0.01), q), 0.0)
    assert flt.counters["bad_state"] == 2 and flt.counters["non_finite"] == 1


def test_velocity_limit_scales_whole_vector(flt: SafetyFilter) -> None:
    cmd = np.zeros(flt.n)
    cmd[0] = 2.0 * flt.qd_max_rad_s[0]
    cmd[1] = -0.5 * flt.qd_max_rad_s[1]
    out = ramp(flt, cmd, mid(flt))
    np.testing.assert_allclose(out, cmd / 2.0, rtol=1e-12)
    assert "velocity" in flt.last_flags


def test_acceleration_limit_ramps_in_direction_of_change(flt: SafetyFilter) -> None:
    cmd = 0.5 * flt.qd_max_rad_s
    first = flt.apply(cmd, mid(flt))
    step = flt.dqd_max_rad_s
    scale = np.min(step / np.abs(cmd))
    np.testing.assert_allclose(first, cmd * scale, rtol=1e-12)
    assert np.all(np.abs(first) <= step + 1e-15)
    out = ramp(flt, cmd, mid(flt), 100)
    np.testing.assert_allclose(out, cmd, rtol=1e-12)


def test_zero_command_stops_at_once(flt: SafetyFilter) -> None:
    ramp(flt, 0.5 * flt.qd_max_rad_s, mid(flt))
    out = flt.apply(np.zeros(flt.n), mid(flt))
    np.testing.assert_array_equal(out, 0.0)
    np.testing.assert_array_equal(flt.previous, 0.0)


def test_motion_toward_a_limit_stops_at_the_margin(flt: SafetyFilter) -> None:
    q = mid(flt)
    la = flt.lookahead_s
    q[0] = flt.q_hi_rad[0] - 0.005          # 5 mrad before the margin boundary
    cmd = np.zeros(flt.n)
    cmd[0] = flt.qd_max_rad_s[0]
    cmd[1] = 0.1
    out = ramp(flt, cmd, q)
    assert out[0] == pytest.approx(0.005 / la)  # arrives exactly at the boundary
    assert q[0] + out[0] * la <= flt.q_hi_rad[0] + 1e-12
    assert out[1] == pytest.approx(0.1)          # the other joint keeps moving
    assert "joint_limit" in flt.last_flags
    # Beyond the boundary: no motion further out, motion back in is allowed.
    q[0] = flt.q_hi_rad[0] + 0.01
    assert flt.apply(cmd, q)[0] == 0.0
    back = np.zeros(flt.n)
    back[0] = -0.01
    assert ramp(flt, back, q)[0] == pytest.approx(-0.01)


def test_lower_limit(flt: SafetyFilter) -> None:
    q = mid(flt)
    q[3] = flt.q_lo_rad[3]
    cmd = np.zeros(flt.n)
    cmd[3] = -0.2
    assert ramp(flt, cmd, q)[3] == 0.0


# --------------------------------------------------------------------------- property

_cmd_value = st.one_of(
    st.floats(-10.0, 10.0),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, 1e-300, -1e300, 1e308]),
)


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_only_safe_commands_leave(cfg: LapctlConfig, data: st.DataObject) -> None:
    flt = SafetyFilter(cfg.robot, PERIOD_S, lookahead_s=cfg.watchdog.command_valid_for_s)
    n = flt.n
    lo = np.asarray(cfg.robot.q_min_rad)
    hi = np.asarray(cfg.robot.q_max_rad)
    steps = data.draw(st.integers(1, 12))
    prev = np.zeros(n)
    for _ in range(steps):
        cmd = np.array(data.draw(st.lists(_cmd_value, min_size=n, max_size=n)))
        q = np.array([data.draw(st.floats(lo[j] - 0.3, hi[j] + 0.3)) for j in range(n)])
        out = flt.apply(cmd, q)
        assert out.shape == (n,)
        assert np.isfinite(out).all()
        assert np.all(np.abs(out) <= flt.qd_max_rad_s)
        la = flt.lookahead_s
        # Never further toward a limit than the margin boundary within the lookahead.
        up = out > 0
        assert np.all(q[up] + out[up] * la <= np.maximum(flt.q_hi_rad[up], q[up]) + 1e-9)
        dn = out < 0
        assert np.all(q[dn] + out[dn] * la >= np.minimum(flt.q_lo_rad[dn], q[dn]) - 1e-9)
        # Rate limit, unless it was a stop or a joint-limit stop (both only slow joints down).
        if out.any() and "joint_limit" not in flt.last_flags:
            assert np.all(np.abs(out - prev) <= flt.dqd_max_rad_s * (1 + 1e-9) + 1e-15)
        else:
            assert np.all((np.abs(out) <= np.abs(prev) + flt.dqd_max_rad_s + 1e-12) | (out == 0))
        prev = out


def test_rcm_refuses_a_command_that_would_lever_the_port(cfg: LapctlConfig) -> None:
    from lapctl.kinematics.rcm import RcmModel

    tr = cfg.robot.trocar
    assert tr is not None
    flt = SafetyFilter.for_config(cfg, PERIOD_S, lookahead_s=cfg.watchdog.command_valid_for_s)
    model = RcmModel.from_config(cfg)
    q = np.asarray(cfg.robot.q_home_rad, dtype=float)
    assert np.linalg.norm(model.error(q)[0]) < 1e-6
    # The wrist alone swings the lens about the wrist: 0.4 rad/s for 50 ms levers the shaft
    # by about 9 mm at the trocar, beyond the 2 mm limit.
    lever = np.array([0.0, 0.0, 0.0, 0.0, 0.4, 0.0])
    la = flt.lookahead_s
    assert np.linalg.norm(model.error(q + lever * la)[0]) > tr.hold_error_m
    # The rate limit ramps the command up until its lookahead step would pass the limit; that
    # one is refused whole (zero), and the ramp starts again from rest.
    flags = []
    for _ in range(50):
        out = flt.apply(lever, q)
        flags.append(flt.last_flags)
        assert np.linalg.norm(model.error(q + out * la)[0]) <= tr.hold_error_m
        if flt.last_flags == ("rcm",):
            assert not np.any(out)
    assert flt.counters["rcm_refused"] == flags.count(("rcm",)) > 5
    # A command that keeps the shaft in the port passes (a pivot: the error stays 0).
    st = model.state(q)
    J = np.vstack([st.J_lateral, st.J_insertion])
    pivot = np.linalg.svd(J)[2][-1]  # a null-space direction of the RCM Jacobian
    pivot *= 0.01 / np.max(np.abs(pivot))
    out = ramp(flt, pivot, q, 50)
    np.testing.assert_allclose(out, pivot, atol=1e-12)
    # Beyond the limit already: a command that brings the shaft back passes, one that worsens
    # it does not.
    q_off = q + lever * 0.2  # ~9 mm off
    e_off = np.linalg.norm(model.error(q_off)[0])
    assert e_off > tr.hold_error_m
    flt.reset()
    back = ramp(flt, -0.05 * lever / 0.4, q_off, 50)
    assert np.any(back) and np.linalg.norm(model.error(q_off + back * la)[0]) < e_off
    flt.reset()
    assert not np.any(ramp(flt, 0.05 * lever / 0.4, q_off, 50))


def test_a_filter_without_trocar_never_refuses_for_the_rcm(cfg: LapctlConfig) -> None:
    flt = SafetyFilter(cfg.robot, PERIOD_S, lookahead_s=cfg.watchdog.command_valid_for_s)
    q = np.asarray(cfg.robot.q_home_rad, dtype=float)
    lever = np.array([0.0, 0.0, 0.0, 0.0, 0.4, 0.0])
    assert np.any(ramp(flt, lever, q, 50)) and flt.counters["rcm_refused"] == 0
    with pytest.raises(ValueError):
        SafetyFilter(cfg.robot, PERIOD_S, rcm=None, rcm_limit_m=0.002)


def test_the_filter_checks_against_the_adapted_trocar(cfg: LapctlConfig) -> None:
    from lapctl.kinematics.rcm import RcmModel

    flt = SafetyFilter.for_config(cfg, PERIOD_S, lookahead_s=cfg.watchdog.command_valid_for_s)
    model = RcmModel.from_config(cfg)
    q = np.asarray(cfg.robot.q_home_rad, dtype=float)
    lever = np.array([0.0, 0.0, 0.0, 0.0, 0.4, 0.0])
    la = flt.lookahead_s
    # A point where the configured one would be after this small levering step: the step
    # that takes the shaft 3 mm off the configured point lands on the adapted one.
    small = lever * (0.003 / np.linalg.norm(model.error(q + lever * la)[0]))
    p_new = model.p_trocar_in_base_m - model.error(q + small * la)[0]
    assert np.linalg.norm(model.error(q + small * la)[0]) > cfg.robot.trocar.hold_error_m
    assert not np.any(ramp(flt, small, q, 60))  # refused against the configured point
    flt.reset()
    flt.set_trocar(p_new)
    assert flt.rcm is not None and np.array_equal(flt.rcm.p_trocar_in_base_m, p_new)
    out = ramp(flt, small, q, 60)
    np.testing.assert_allclose(out, small, atol=1e-12)  # passes against the adapted one


def test_the_rcm_check_by_bound_gives_the_forward_kinematics_verdict(cfg: LapctlConfig) -> None:
    """The controller's linearization plus the remainder bound: every random command gets the
    same output as with the exact check alone; small commands need no kinematics
    (``rcm_bounded``), large ones and those near the limit fall back to it."""
    from lapctl.kinematics.rcm import RcmModel

    la = cfg.watchdog.command_valid_for_s
    exact = SafetyFilter.for_config(cfg, PERIOD_S, lookahead_s=la)
    fast = SafetyFilter.for_config(cfg, PERIOD_S, lookahead_s=la)
    model = RcmModel.from_config(cfg)
    rng = np.random.default_rng(15)
    q0 = np.asarray(cfg.robot.q_home_rad, dtype=float)
    qd_max = np.asarray(cfg.robot.qd_max_rad_s)
    for k in range(600):
        q = q0 + rng.normal(0.0, 0.003, q0.size)  # up to a few mm off the trocar
        cmd = rng.uniform(-1.0, 1.0, q0.size) * qd_max * 10.0 ** rng.uniform(-2.5, 0.0)
        st = model.state(q)
        fast.set_rcm_linearization(q, st.lateral_m, st.J_lateral,
                                   float(np.hypot(st.error_m, st.insertion_m)))
        a, b = exact.apply(cmd, q), fast.apply(cmd, q)
        np.testing.assert_array_equal(a, b, err_msg=str(k))
        assert exact.last_flags == fast.last_flags
    assert fast.counters["rcm_refused"] == exact.counters["rcm_refused"] > 10
    assert fast.counters["rcm_bounded"] > 200  # most commands needed no kinematics
    assert exact.counters["rcm_bounded"] == 0
    # The linearization of other joints is not used (the next apply's q differs).
    q = q0 + 0.01
    st = model.state(q0)
    fast.set_rcm_linearization(q0, st.lateral_m, st.J_lateral, 0.1)
    n = fast.counters["rcm_bounded"]
    fast.reset()
    fast.apply(np.full(q0.size, 1e-3), q)
    assert fast.counters["rcm_bounded"] == n
