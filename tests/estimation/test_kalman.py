"""ImagePointFilter (docs/method.md section 5): constant-velocity Kalman filter on the tracked image point
with the camera displacement as control input, latency-compensated updates, coasting."""

from __future__ import annotations

import itertools

import numpy as np

from lapctl.bench.reference import FilterpyPointFilter
from lapctl.estimation import ImagePointFilter

F_PX = 1050.0  # focal length of the default camera [px]; the filter works in f-units
DT_S = 0.01  # loop period [s]
FRAME_EVERY = 3  # keypoint frame every 3 cycles (33 Hz camera, 100 Hz loop)
MEAS_STD_PX = 3.0


def _filter() -> ImagePointFilter:
    # The controller's construction from the default [estimator] table.
    return ImagePointFilter(MEAS_STD_PX / F_PX, 400.0 / F_PX, 100.0 / F_PX)


def _rms(x: list[float]) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def _camera_induced(t_s: float) -> np.ndarray:
    """Image position [f-units] of a static world point while the camera sways."""
    return np.array([-100.0 + 120.0 * np.sin(2.0 * t_s), 60.0 * np.cos(1.5 * t_s) - 60.0]) / F_PX


def test_converges_on_constant_velocity_point_with_noise() -> None:
    rng = np.random.default_rng(0)
    v = np.array([150.0, -80.0]) / F_PX  # own image velocity of the instrument [f-units/s]
    s0 = np.array([-100.0, 50.0]) / F_PX
    kf = _filter()
    pos_err, vel_err, meas_err = [], [], []
    for k in range(300):
        t = k * DT_S
        kf.predict(t, np.zeros(2))
        truth = s0 + v * t
        if k % FRAME_EVERY == 0:
            z = truth + rng.normal(0.0, MEAS_STD_PX / F_PX, 2)
            kf.update(z, t)
            if t >= 1.5:
                meas_err.append(float(np.linalg.norm(z - truth)) * F_PX)
        if t >= 1.5:
            pos_err.append(float(np.linalg.norm(kf.s - truth)) * F_PX)
            vel_err.append(float(np.linalg.norm(kf.s_dot - v)) * F_PX)
    # Raw keypoints are 3 px per axis (4.2 px RMS in 2-D); the filter roughly halves that
    # (measured 2.3 px), and learns the 170 px/s velocity to ~12 px/s RMS.
    assert _rms(meas_err) > 3.5
    assert _rms(pos_err) < 0.7 * _rms(meas_err)
    assert _rms(vel_err) < 20.0
    assert max(vel_err) < 40.0


def test_camera_displacement_input_is_honoured() -> None:
    # A static world point seen from a moving camera: fed the true camera-induced displacement,
    # the filter stays on the truth and estimates (near) zero own velocity. Fed nothing, it must
    # explain the motion as own velocity and lags behind.
    rng_seed = 1
    results = {}
    for mode in ("true_disp", "no_disp"):
        rng = np.random.default_rng(rng_seed)
        kf = _filter()
        kf.initialize(_camera_induced(0.0), 0.0)
        pos_err, speed = [], []
        for k in range(1, 300):
            t = k * DT_S
            disp = _camera_induced(t) - _camera_induced(t - DT_S)
            kf.predict(t, disp if mode == "true_disp" else np.zeros(2))
            if k % FRAME_EVERY == 0:
                kf.update(_camera_induced(t) + rng.normal(0.0, MEAS_STD_PX / F_PX, 2), t)
            if t >= 1.0:
                pos_err.append(float(np.linalg.norm(kf.s - _camera_induced(t))) * F_PX)
                speed.append(float(np.linalg.norm(kf.s_dot)) * F_PX)
        results[mode] = (_rms(pos_err), _rms(speed))
    (err_true, speed_true), (err_none, speed_none) = results["true_disp"], results["no_disp"]
    # Measured: 1.6 px / 9 px/s with the input, 5.0 px / 173 px/s without.
    assert err_true < 2.5
    assert speed_true < 20.0  # camera-induced image speed is up to ~270 px/s
    assert err_none > 2.0 * err_true
    assert speed_none > 100.0


def test_noise_free_static_point_is_tracked_exactly_through_camera_motion() -> None:
    kf = _filter()
    kf.initialize(_camera_induced(0.0), 0.0)
    for k in range(1, 200):
        t = k * DT_S
        kf.predict(t, _camera_induced(t) - _camera_induced(t - DT_S))
        if k % FRAME_EVERY == 0:
            kf.update(_camera_induced(t), t)
    np.testing.assert_allclose(kf.s, _camera_induced(199 * DT_S), atol=1e-12)
    np.testing.assert_allclose(kf.s_dot, 0.0, atol=1e-10)


def _run_latency(compensate: bool, noise: bool, latency_s: float = 0.05) -> list[float]:
    """Position error [px] after 1 s; frames captured ``latency_s`` before they arrive."""
    rng = np.random.default_rng(2)
    kf = _filter()
    kf.initialize(_camera_induced(0.0), 0.0)
    pending: list[tuple[float, np.ndarray]] = []
    err = []
    for k in range(1, 300):
        t = k * DT_S
        kf.predict(t, _camera_induced(t) - _camera_induced(t - DT_S))
        if k % FRAME_EVERY == 0:
            z = _camera_induced(t) + (rng.normal(0.0, MEAS_STD_PX / F_PX, 2) if noise else 0.0)
            pending.append((t, z))
        while pending and pending[0][0] + latency_s <= t + 1e-9:
            capture_s, z = pending.pop(0)
            # The uncompensated baseline treats the frame as captured now.
            kf.update(z, capture_s if compensate else t)
        if t >= 1.0:
            err.append(float(np.linalg.norm(kf.s - _camera_induced(t))) * F_PX)
    return err


def test_latency_compensation_beats_ignoring_the_latency() -> None:
    comp, ignore = _rms(_run_latency(True, True)), _rms(_run_latency(False, True))
    # Measured: 2.5 px compensated against 9.8 px when the 50 ms are ignored.
    assert ignore > 6.0
    assert comp < 0.4 * ignore
    # Without noise the compensated filter is exact; the baseline keeps a lag of ~5 cycles.
    exact = _run_latency(True, False)
    lagged = _run_latency(False, False)
    assert max(exact) < 1e-9
    assert _rms(lagged) > 5.0


def test_latency_update_equals_rolled_back_measurement_model() -> None:
    # One update written out: z + sum(disp since capture) = [I, -lag I] x + noise.
    kf = _filter()
    kf.initialize(np.array([0.01, -0.02]), 0.0)
    kf.x = np.array([0.01, -0.02, 0.05, -0.03])
    disps = [np.array([0.001, 0.0005]), np.array([0.002, -0.001]), np.array([-0.0005, 0.0])]
    for i, d in enumerate(disps, start=1):
        kf.predict(i * DT_S, d)
    x, P = kf.x.copy(), kf.P.copy()
    capture_s = 1 * DT_S  # the 2nd and 3rd displacements happened after capture
    lag = 2 * DT_S
    z = np.array([0.013, -0.021])
    H = np.hstack([np.eye(2), -lag * np.eye(2)])
    R = np.eye(2) * (MEAS_STD_PX / F_PX) ** 2
    y = z + disps[1] + disps[2] - H @ x
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    x_expected = x + K @ y
    kf.update(z, capture_s)
    np.testing.assert_allclose(kf.x, x_expected, rtol=1e-12, atol=1e-15)
    assert kf.last_update_s == 3 * DT_S
    # A larger per-frame variance gives a smaller correction.
    kf2 = _filter()
    kf2.initialize(np.array([0.01, -0.02]), 0.0)
    kf2.x = np.array([0.01, -0.02, 0.05, -0.03])
    for i, d in enumerate(disps, start=1):
        kf2.predict(i * DT_S, d)
    kf2.update(z, capture_s, meas_var=100.0 * R[0, 0])
    assert np.linalg.norm(kf2.x - x) < 0.5 * np.linalg.norm(kf.x - x)


def test_missing_frames_coast_and_covariance_grows() -> None:
    rng = np.random.default_rng(3)
    v = np.array([100.0, 40.0]) / F_PX
    kf = _filter()
    for k in range(150):
        t = k * DT_S
        kf.predict(t, np.zeros(2))
        if k % FRAME_EVERY == 0:
            kf.update(v * t + rng.normal(0.0, MEAS_STD_PX / F_PX, 2), t)
    s_last, v_last = kf.s.copy(), kf.s_dot.copy()
    t_last, last_update_s = kf.t_s, kf.last_update_s
    traces = [float(np.trace(kf.position_cov))]
    disp_sum = np.zeros(2)
    for i in range(1, 21):  # 200 ms without a frame, camera moving
        d = np.array([0.5, -0.25]) / F_PX
        disp_sum += d
        kf.predict(t_last + i * DT_S, d)
        traces.append(float(np.trace(kf.position_cov)))
        # Pure prediction: constant velocity plus the known camera displacement.
        np.testing.assert_allclose(kf.s, s_last + i * DT_S * v_last + disp_sum, atol=1e-13)
        np.testing.assert_allclose(kf.s_dot, v_last, atol=0)
    assert all(b > a for a, b in itertools.pairwise(traces))
    assert traces[-1] > 3.0 * traces[0]
    assert kf.last_update_s == last_update_s  # coasting is not an update
    # The coasted track still points at the instrument (ignoring the camera push we added).
    t_now = t_last + 20 * DT_S
    assert np.linalg.norm(kf.s - disp_sum - v * t_now) * F_PX < 10.0
    # A frame brings the covariance back down.
    kf.update(v * t_now + disp_sum, t_now)
    assert np.trace(kf.position_cov) < 0.5 * traces[-1]


def test_reset_and_reinitialize() -> None:
    kf = _filter()
    assert not kf.initialized
    kf.predict(0.1, np.ones(2))  # ignored before the first frame
    assert not kf.initialized
    z = np.array([0.02, -0.01])
    kf.update(z, 0.1)
    assert kf.initialized
    np.testing.assert_array_equal(kf.s, z)
    np.testing.assert_array_equal(kf.s_dot, [0.0, 0.0])
    mv, vv = (MEAS_STD_PX / F_PX) ** 2, (100.0 / F_PX) ** 2
    np.testing.assert_allclose(np.diag(kf.P), [mv, mv, vv, vv], rtol=1e-15)
    np.testing.assert_allclose(kf.position_cov, np.diag([mv, mv]), rtol=1e-15)
    kf.predict(0.2, np.array([0.001, 0.0]))
    kf.reset()
    assert not kf.initialized
    z2 = np.array([-0.03, 0.04])
    kf.update(z2, 0.5)
    np.testing.assert_array_equal(kf.s, z2)
    np.testing.assert_array_equal(kf.s_dot, [0.0, 0.0])
    assert kf.t_s == 0.5


def test_closed_form_step_equals_filterpy() -> None:
    """The closed-form step (kron(P2, I2) covariance) against filterpy's generic algebra, with
    jittered periods, latency-compensated updates and a per-update measurement variance."""
    rng = np.random.default_rng(16)
    lean, ref = _filter(), FilterpyPointFilter(MEAS_STD_PX / F_PX, 400.0 / F_PX, 100.0 / F_PX)
    for k in range(600):
        t = k * DT_S + rng.uniform(0.0, 0.002)
        u = rng.normal(0.0, 1e-3, 2)
        lean.predict(t, u)
        ref.predict(t, u)
        if k % FRAME_EVERY == 0:
            z, cap = rng.normal(0.0, 0.1, 2), t - rng.uniform(0.0, 0.05)
            mv = None if k % 2 else 1e-5
            lean.update(z, cap, mv)
            ref.update(z, cap, mv)
        np.testing.assert_allclose(lean.x, ref.x, rtol=1e-11, atol=1e-15)
        np.testing.assert_allclose(lean.P, ref.P, rtol=1e-11, atol=1e-18)
    _assert_kron(lean.P)
    _assert_kron(ref.P, exact=False)


def _assert_kron(P: np.ndarray, exact: bool = True) -> None:
    """``P`` (4, 4) is ``kron(P2, I2)``: both axes the same 2x2 block, no cross terms."""
    K = np.kron(P[np.ix_([0, 2], [0, 2])], np.eye(2))  # state [s_x, s_y, v_x, v_y]
    if exact:
        np.testing.assert_array_equal(P, K)
    else:
        np.testing.assert_allclose(P, K, rtol=1e-11, atol=1e-18)


def test_the_covariance_keeps_the_kron_form_the_closed_form_assumes() -> None:
    """Every step the controller runs (predict with jittered periods, camera updates with a
    latency, kinematic updates with their own variance and no camera roll-back, a track started
    at a given variance) keeps ``P = kron(P2, I2)`` exactly: the closed form needs no generic
    path. The same steps by filterpy's generic algebra agree."""
    rng = np.random.default_rng(5)
    for ref in (False, True):
        make = FilterpyPointFilter if ref else ImagePointFilter
        f = make(MEAS_STD_PX / F_PX, 400.0 / F_PX, 100.0 / F_PX)
        f.initialize(np.array([0.02, -0.01]), 0.0, pos_var=3e-6)
        _assert_kron(f.P)
        for k in range(1, 300):
            t = k * DT_S + rng.uniform(0.0, 0.003)
            f.predict(t, rng.normal(0.0, 1e-3, 2))
            if k % 3 == 0:
                f.update(rng.normal(0.0, 0.1, 2), t - rng.uniform(0.0, 0.06))
            if k % 7 == 0:
                f.update(rng.normal(0.0, 0.1, 2), t - 0.02, 2e-6, camera_compensated=True)
            _assert_kron(f.P, exact=not ref)
        assert np.all(np.linalg.eigvalsh(f.P) > 0.0)


def test_position_at_rolls_back_the_camera_and_the_instrument() -> None:
    # A track moving on its own at v, with camera displacements applied each 10 ms: the position
    # at an earlier capture is the estimate minus the displacements since and v times the time.
    kf = _filter()
    kf.initialize(np.array([0.1, -0.05]), 1.0)
    kf.x[2:] = [0.02, -0.01]  # own velocity [f-units/s]
    d = np.array([0.001, 0.0005])
    for k in range(1, 9):
        kf.predict(1.0 + 0.01 * k, d)
    s_now = kf.s.copy()
    back = kf.position_at(1.05)  # 3 steps (1.06, 1.07, 1.08) after the capture
    np.testing.assert_allclose(back, s_now - 3 * d - 0.03 * np.array([0.02, -0.01]), rtol=1e-9)
    np.testing.assert_allclose(kf.position_at(kf.t_s), s_now, rtol=0, atol=0)
    # Forward prediction of the own motion is the filter's: from 1.0 to 1.08 with v constant.
    np.testing.assert_allclose(s_now, [0.1, -0.05] + 8 * d + 0.08 * np.array([0.02, -0.01]),
                               rtol=1e-9)
