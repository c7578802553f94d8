"""Trocar adaptation from the wall force: the integrator's rate, frames, limits and anti-windup."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lapctl.kinematics.transforms import make_transform, rpy_to_matrix
from lapctl.kinematics.trocar_adapt import TrocarAdapter

K = 500.0  # wall stiffness [N/m]
DT = 0.01


def _adapter(tau: float = 0.2, max_offset: float = 0.02, max_rate: float = 0.05,
             max_model: float = 0.001, R_fc: np.ndarray | None = None) -> TrocarAdapter:
    return TrocarAdapter(np.zeros(3), K, tau, max_offset, max_rate, max_model,
                         np.eye(3) if R_fc is None else R_fc)


def _follow(ad: TrocarAdapter, port: np.ndarray, cycles: int, R_fc: np.ndarray,
            R_cam: np.ndarray) -> list[float]:
    """An arm that puts its shaft (along the camera z) through p_hat at once; the wall pushes
    with k (port - shaft) laterally, read in the flange. Returns |port - p_hat| per cycle."""
    z = R_cam[:, 2]
    out = []
    for _ in range(cycles):
        T = make_transform(R_cam, ad.p_hat + 0.1 * z)  # lens 0.1 m past p_hat: on the shaft
        e = port - ad.p_hat
        e_lat = e - (z @ e) * z
        f_base = K * e_lat + 3.0 * z  # plus along-shaft friction, which is no RCM error
        f_flange = R_fc.T @ (R_cam.T @ f_base)  # camera = flange R_fc^T ... see _adapter
        ad.on_force(f_flange)
        ad.step(T, z, DT)
        d = port - ad.p_hat
        out.append(float(np.linalg.norm(d - (z @ d) * z)))
    return out


def test_the_point_converges_on_the_port_with_the_time_constant() -> None:
    R_cam = rpy_to_matrix([0.3, -0.5, 1.0])
    R_cf = rpy_to_matrix([0.0, 0.2, -0.7])  # camera in flange: the sensor is not the camera
    ad = _adapter(tau=0.2, R_fc=R_cf.T)
    port = np.array([0.004, -0.003, 0.002])
    z = R_cam[:, 2]
    e0 = float(np.linalg.norm(port - (z @ port) * z))
    err = _follow(ad, port, 150, R_cf.T, R_cam)
    # Discrete integrator of gain dt / tau: e_k = (1 - dt/tau)^k e_0.
    assert err[19] == pytest.approx(e0 * (1 - DT / 0.2) ** 20, rel=1e-9)
    assert err[19] / e0 == pytest.approx(math.exp(-1.0), abs=0.01)  # one tau
    assert err[-1] < 1e-3 * e0
    # Only the lateral part moves: the along-shaft friction left the insertion alone.
    assert abs(z @ ad.p_hat) < 1e-12


def test_rate_and_offset_limits() -> None:
    R = np.eye(3)
    ad = _adapter(tau=0.01, max_rate=0.005, max_offset=0.003, max_model=1.0)
    port = np.array([0.01, 0.0, 0.0])
    err = _follow(ad, port, 200, R, R)
    # 5 mm/s: 0.05 mm per cycle at most, then the 3 mm offset bound.
    steps = -np.diff(np.r_[0.01, err])
    assert np.max(steps) <= 0.005 * DT + 1e-12
    assert np.linalg.norm(ad.p_hat) == pytest.approx(0.003, rel=1e-12)
    assert ad.clamped > 0 and ad.offset_m() == pytest.approx(0.003, rel=1e-12)


def test_no_windup_when_the_arm_does_not_follow() -> None:
    # The arm is held still (a supervisor hold): the shaft stays where it is, the force stays.
    ad = _adapter(tau=0.05, max_model=0.001)
    T = make_transform(np.eye(3), np.array([0.0, 0.0, 0.1]))
    z = np.array([0.0, 0.0, 1.0])
    for _ in range(500):
        ad.on_force(np.array([K * 0.004, 0.0, 0.0]))  # 4 mm off, constant
        ad.step(T, z, DT)
    assert np.linalg.norm(ad.p_hat) <= 0.001 + 1e-12  # stopped at the model-error bound
    assert ad.windup_stops > 400
    # A force that points back toward the shaft is still followed.
    ad.on_force(np.array([-K * 0.004, 0.0, 0.0]))
    before = ad.p_hat.copy()
    ad.step(T, z, DT)
    assert ad.p_hat[0] < before[0]


def test_bad_force_is_refused_and_no_force_no_motion() -> None:
    ad = _adapter()
    with pytest.raises(ValueError, match="finite"):
        ad.on_force(np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match="3 finite"):
        ad.on_force(np.zeros(2))
    T = np.eye(4)
    p = ad.p_hat
    assert ad.step(T, np.array([0.0, 0.0, 1.0]), DT) is p  # nothing measured: unchanged
    with pytest.raises(ValueError, match="positive"):
        TrocarAdapter(np.zeros(3), 0.0, 0.1, 0.01, 0.01, 0.001, np.eye(3))


def test_hold_drops_the_force_and_keeps_the_point() -> None:
    # At rest the arm does not follow: integrating zero-mean noise would be a random walk.
    ad = _adapter(tau=0.1, max_model=1.0)
    T = make_transform(np.eye(3), np.array([0.0, 0.0, 0.1]))
    z = np.array([0.0, 0.0, 1.0])
    rng = np.random.default_rng(0)
    for _ in range(2000):
        ad.on_force(rng.normal(0.0, 0.05, 3))
        ad.hold()
    assert np.array_equal(ad.p_hat, np.zeros(3)) and ad.holds == 2000
    p = ad.p_hat
    assert ad.step(T, z, DT) is p  # the held force was dropped, not used later
    # The same noise integrated without the arm's feedback walks off (what hold prevents).
    for _ in range(2000):
        ad.on_force(rng.normal(0.0, 0.05, 3))
        ad.step(T, z, DT)
    assert np.linalg.norm(ad.p_hat) > 1e-4


def test_state_says_what_the_adapter_did_and_why() -> None:
    ad = _adapter(tau=0.1, max_model=0.001)
    T = make_transform(np.eye(3), np.array([0.0, 0.0, 0.1]))
    z = np.array([0.0, 0.0, 1.0])
    assert (ad.state, ad.why) == ("held", "no wrench yet")
    ad.on_force(np.array([0.1, 0.0, 0.0]))  # 0.2 mm at 500 N/m
    p = ad.step(T, z, DT)
    assert (ad.state, ad.why) == ("adapting", "") and p[0] > 0
    ad.no_force("wrench stale: 80 ms old (limit 50 ms)")
    assert ad.step(T, z, DT) is p  # held: nothing to integrate
    assert (ad.state, ad.why) == ("held", "wrench stale: 80 ms old (limit 50 ms)")
    assert ad.stale == 1 and ad.holds == 0
    ad.on_force(np.array([0.1, 0.0, 0.0]))
    ad.hold()
    assert ad.why == "arm at rest" and not ad.has_force
    for _ in range(400):  # a push the arm never follows: up to the anti-windup bound
        ad.on_force(np.array([1.0, 0.0, 0.0]))
        ad.step(T, z, DT)
    assert ad.state == "held" and ad.why.startswith("anti-windup: 1.00 mm")
    snap = ad.snapshot()
    assert snap["state"] == "held" and snap["held_stale"] == 1 and snap["windup_stops"] > 0
    assert snap["offset_mm"] == pytest.approx(1e3 * ad.offset_m(), abs=1e-3)


def _moving_port(ad: TrocarAdapter, cycles: int, v_rad_s: float) -> list[float]:
    """The true port read in the model's coordinates moves with the pose: 20 mm/rad along x of
    joint 0, 8 mm/rad along y of joint 1 (a kinematic error). The arm pans both joints at
    ``v_rad_s`` and puts its shaft (along z) through p_hat at once. Returns the true lateral
    error |port(q) - p_hat| per cycle [m]."""
    z = np.array([0.0, 0.0, 1.0])
    out = []
    q = np.zeros(6)
    for _ in range(cycles):
        q = q + v_rad_s * DT * np.array([1.0, 1.0, 0.0, 0.0, 0.0, 0.0])
        port = np.array([0.02 * q[0], 0.008 * q[1], 0.0])
        T = make_transform(np.eye(3), ad.p_hat + 0.1 * z)
        e = port - ad.p_hat
        ad.on_force(K * (e - (z @ e) * z))
        ad.step(T, z, DT, q)
        d = port - ad.p_hat
        out.append(float(np.linalg.norm(d - (z @ d) * z)))
    return out


def test_the_pose_map_follows_a_port_that_moves_with_the_pose() -> None:
    # A pan at 0.2 rad/s for 2 s: the point-only integrator lags the port by about its speed
    # (4.3 mm/s) times tau (0.1 s); the pose map learns how the port moves with the joints.
    plain = _moving_port(_adapter(tau=0.1, max_rate=0.01, max_model=1.0), 200, 0.2)
    mapped = _moving_port(TrocarAdapter(np.zeros(3), K, 0.1, 0.02, 0.01, 1.0, np.eye(3),
                                        pose_scale_rad=0.01), 200, 0.2)
    lag = 0.2 * math.hypot(0.02, 0.008) * 0.1 * (1.0 - DT / 0.1)  # the discrete ramp error
    assert max(plain[100:]) == pytest.approx(lag, rel=0.01)
    assert max(mapped[100:]) < 0.2 * max(plain[100:])
    assert max(mapped) < max(plain)


def test_the_pose_map_at_its_reference_pose_is_the_plain_integrator() -> None:
    a = _adapter(tau=0.1, max_rate=0.01)
    b = TrocarAdapter(np.zeros(3), K, 0.1, 0.02, 0.01, 0.001, np.eye(3), pose_scale_rad=0.01)
    R = rpy_to_matrix([0.1, -0.2, 0.3])
    port = np.array([0.0004, -0.0003, 0.01])
    q = np.full(6, 0.3)
    z = R[:, 2]
    for _ in range(100):
        for ad in (a, b):
            e = port - ad.p_hat
            ad.on_force(R.T @ (K * (e - (z @ e) * z)))
        a.step(make_transform(R, a.p_hat + 0.1 * z), z, DT)
        b.step(make_transform(R, b.p_hat + 0.1 * z), z, DT, q)
        np.testing.assert_allclose(b.p_hat, a.p_hat, rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="pose_scale_rad"):
        TrocarAdapter(np.zeros(3), K, 0.1, 0.02, 0.01, 0.001, np.eye(3), pose_scale_rad=0.0)
