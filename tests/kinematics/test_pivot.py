"""Trocar calibration: least-squares intersection of shaft lines, on simulated noisy pivots."""

from __future__ import annotations

import numpy as np
import pytest

from lapctl.config import LapctlConfig
from lapctl.kinematics.pivot import (
    PivotCalibrationError,
    calibrate_trocar,
    intersect_lines,
    simulate_pivots,
)
from lapctl.kinematics.rcm import RcmModel


def test_exact_lines_through_a_point_give_it_back() -> None:
    rng = np.random.default_rng(0)
    p_t = np.array([0.1, -0.2, 0.3])
    Z = rng.normal(size=(20, 3)) * [0.3, 0.3, 1.0]
    Z /= np.linalg.norm(Z, axis=1, keepdims=True)
    P = p_t + Z * rng.uniform(0.05, 0.2, (20, 1))
    est = intersect_lines(P, Z)
    np.testing.assert_allclose(est.p_trocar_in_base_m, p_t, atol=1e-12)
    assert est.residual_max_m < 1e-12
    assert est.insertion_min_m == pytest.approx(0.05, abs=0.02)
    # The normalized line matrix: eigenvalues in [0, 1], summing to 2 (trace of I - z z^T).
    assert 0.0 < est.min_eigenvalue <= 2.0 / 3.0
    assert est.condition >= 1.0


def test_parallel_lines_are_refused_with_the_reason() -> None:
    Z = np.tile([0.0, 0.0, 1.0], (10, 1))
    P = np.random.default_rng(1).normal(0.0, 0.01, (10, 3))
    with pytest.raises(PivotCalibrationError, match="too close to parallel"):
        intersect_lines(P, Z)
    with pytest.raises(PivotCalibrationError, match="at least 2"):
        intersect_lines(P[:1], Z[:1])


@pytest.mark.parametrize("seed", range(3))
def test_noisy_simulated_pivots_recover_the_trocar(cfg: LapctlConfig, seed: int) -> None:
    rng = np.random.default_rng(seed)
    truth = RcmModel.from_config(cfg)
    # The trocar elsewhere than the config says (the config's model must not leak in).
    p_t = truth.p_trocar_in_base_m + rng.normal(0.0, 0.01, 3)
    model = truth.with_trocar(p_t)
    q0 = np.asarray(cfg.robot.q_home_rad, dtype=float)
    for _ in range(5):  # onto the port first
        st = model.state(q0)
        q0 = q0 - np.linalg.pinv(st.J_lateral) @ st.lateral_m
    Q_clean = simulate_pivots(model, q0, 300, np.random.default_rng(seed + 10))
    assert max(np.linalg.norm(model.error(q)[0]) for q in Q_clean) < 1e-9  # a true pivot
    # Encoder noise of 0.1 mrad per joint: a few tenths of a millimetre on the shaft lines.
    Q = Q_clean + rng.normal(0.0, 1e-4, Q_clean.shape)
    est = calibrate_trocar(model.with_trocar([0.0, 0.0, 0.0]), Q)
    err = np.linalg.norm(est.p_trocar_in_base_m - p_t)
    assert err < 1e-4
    assert 2e-5 < est.residual_rms_m < 5e-4  # the noise shows in the residual
    assert est.spread_deg > 5.0
    assert est.insertion_min_m == pytest.approx(0.10, abs=0.01)
    # Less noise, smaller residual and error (the estimate is consistent).
    est_clean = calibrate_trocar(model, Q_clean)
    assert np.linalg.norm(est_clean.p_trocar_in_base_m - p_t) < 1e-9
    assert est_clean.residual_max_m < 1e-9
