"""Evaluation metrics against hand-computed numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lapctl.eval import metrics as m

NAN = float("nan")
S = np.array([[0, 0], [10, 0], [11, 0], [NAN, NAN], [0, 5]], dtype=float)


def test_fovsr_counts_missing_as_outside() -> None:
    assert m.fovsr(S, (0, 0), 10.0) == pytest.approx(0.6)
    assert m.inside_fov(S, (0, 0), 10.0).tolist() == [True, True, False, False, True]
    assert m.fovsr(S + 100.0, (100, 100), 10.0) == pytest.approx(0.6)


def test_avss() -> None:
    # rho = 0, 1, 1.1, -, 0.5: violations 0, 0, 0.1, 0 over 4 steps.
    assert m.avss(S, (0, 0), 10.0) == pytest.approx(0.025)
    assert m.avss(np.array([[30.0, 40.0]]), (0, 0), 10.0) == pytest.approx(4.0)


def test_avss_leaves_out_steps_without_a_projection() -> None:
    # The missing step of S is neither a violation of 1.0 nor a zero: 0.1 over the 4 steps.
    assert m.violation(S, (0, 0), 10.0)[3] != m.violation(S, (0, 0), 10.0)[3]  # NaN
    assert m.avss(S, (0, 0), 10.0) == pytest.approx(0.1 / 4)
    assert math.isnan(m.avss(np.full((3, 2), NAN), (0, 0), 10.0))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_step_by_step_score_is_the_array_metrics(seed: int) -> None:
    """ViewScore (the simulator's) against fovsr / avss / out_of_view_events on the whole run:
    points in and out of the disk, some without a projection, the run starting outside."""
    rng = np.random.default_rng(seed)
    s = rng.normal(0.0, 12.0, (400, 2))
    s[rng.random(400) < 0.1] = NAN
    s[0] = (30.0, 0.0)
    vs = m.ViewScore((1.0, -2.0), 10.0)
    inside = [vs.add(None if np.isnan(p[0]) else p) for p in s]
    assert inside == m.inside_fov(s, (1.0, -2.0), 10.0).tolist()
    assert vs.steps == 400
    assert vs.fovsr == pytest.approx(m.fovsr(s, (1.0, -2.0), 10.0), abs=1e-15)
    assert vs.avss == pytest.approx(m.avss(s, (1.0, -2.0), 10.0), rel=1e-12)
    assert vs.out_of_view_events == m.out_of_view_events(s, (1.0, -2.0), 10.0) > 5


def test_out_of_view_events() -> None:
    s = np.array([[0, 0], [0, 0], [20, 0], [20, 0], [0, 0], [0, 20], [0, 0]], dtype=float)
    assert m.out_of_view_events(s, (0, 0), 10.0) == 2
    assert m.out_of_view_events(s[2:3], (0, 0), 10.0) == 0


def test_deviation_mae_rmse() -> None:
    s = np.array([[0, 0], [3, 4], [NAN, NAN]])
    ref = np.zeros((3, 2))
    mae, rmse = m.deviation(s, ref, 5.0)
    assert mae == pytest.approx(0.5)
    assert rmse == pytest.approx(math.sqrt(0.5))


def test_mac() -> None:
    qd = np.array([[1.0, 0.0], [0.0, 2.0]])
    np.testing.assert_allclose(m.mac_series(qd, [2.0, 3.0], 0.1), [0.2, 1.4])
    assert m.mac(qd, [2.0, 3.0], 0.1) == pytest.approx(1.4)
    assert m.mac(np.zeros((0, 2)), [1.0, 1.0], 0.1) == 0.0
    with pytest.raises(ValueError, match=r"\(K, 2\)"):
        m.mac(np.zeros((3, 3)), [1.0, 1.0], 0.1)


def test_path_length() -> None:
    assert m.path_length(np.array([[0, 0, 0], [3, 4, 0], [3, 4, 12]])) == pytest.approx(17.0)
    assert m.path_length(np.zeros((1, 3))) == 0.0


def test_pred_rmse_pairs_row_k_with_k_plus_1() -> None:
    pred = np.array([[1, 0], [2, 0], [NAN, NAN]], dtype=float)
    true = np.array([[0, 0], [1, 0], [5, 0]], dtype=float)
    # errors: |(1,0) - (1,0)| = 0, |(2,0) - (5,0)| = 3, the NaN prediction is skipped.
    assert m.pred_rmse(pred, true, 1.0) == pytest.approx(math.sqrt(4.5))
    assert m.pred_rmse(pred, true, 3.0) == pytest.approx(math.sqrt(4.5) / 3)
    # Two steps ahead: row 0 predicts row 2, |(1,0) - (5,0)| = 4.
    assert m.pred_rmse(pred, true, 1.0, steps=2) == pytest.approx(4.0)


def test_mean_std() -> None:
    st = m.mean_std([1.0, 3.0, NAN])
    assert st == {"mean": 2.0, "std": 1.0, "min": 1.0, "max": 3.0}
    assert math.isnan(m.mean_std([NAN])["mean"])


def test_shape_errors() -> None:
    with pytest.raises(ValueError, match=r"\(K, 2\)"):
        m.fovsr(np.zeros((3, 3)), (0, 0), 1.0)


def test_pred_disp_rmse_ignores_the_estimate_offset() -> None:
    true = np.array([[0, 0], [1, 0], [3, 0]], dtype=float)
    est = true + np.array([10.0, 0.0])  # biased estimate
    pred = est + np.array([[1, 0], [1, 0], [0, 0]])  # predicts +1 px per step
    # displacement errors: (1 - 1) = 0, (1 - 2) = -1 -> RMSE sqrt(1 / 2)
    assert m.pred_disp_rmse(pred, est, true, 1.0) == pytest.approx(math.sqrt(0.5))
    assert m.pred_rmse(pred, true, 1.0) == pytest.approx(math.sqrt((10**2 + 9**2) / 2))


def test_est_rmse() -> None:
    true = np.zeros((4, 2))
    est = np.array([[3, 4], [0, 0], [NAN, NAN], [0, 5]], dtype=float)
    assert m.est_rmse(est, true, 5.0) == pytest.approx(math.sqrt(2 / 3))


def test_gp_explained_known_numbers() -> None:
    from lapctl.eval import metrics as mm

    true = np.array([[1.0, 0.0], [0.0, 2.0], [np.nan, 1.0], [-1.0, 1.0]])
    # MSE(true) over the 3 finite rows: (1 + 4 + 2) / 6; half the truth leaves a quarter.
    assert mm.gp_explained(true, 0.5 * true) == pytest.approx(0.75)
    assert mm.gp_explained(true, np.zeros((4, 2))) == pytest.approx(0.0)
    assert mm.gp_explained(true, 2.0 * true) == pytest.approx(0.0)  # error as large as the truth
    assert mm.gp_explained(true, -true) == pytest.approx(-3.0)
    # The mask keeps rows 0 and 1: error (0.5, 0) and (0, 0) over power (1 + 4) / 4.
    mean = np.array([[0.5, 0.0], [0.0, 2.0], [0.0, 0.0], [9.0, 9.0]])
    assert mm.gp_explained(true, mean, [True, True, True, False]) == pytest.approx(
        1 - (0.25 / 4) / (5 / 4)
    )
    assert np.isnan(mm.gp_explained(true, mean, [False] * 4))


def test_gp_coverage_known_numbers() -> None:
    from lapctl.eval import metrics as mm

    true = np.zeros((4, 2))
    mean = np.array([[0.5, 1.5], [2.5, 0.0], [1.0, -1.0], [3.0, 3.0]])
    var = np.array([1.0, 1.0, 1.0, np.nan])  # the last row has no posterior: left out
    assert mm.gp_coverage(true, mean, var, 1.0) == pytest.approx(4 / 6)  # 0.5, 0, 1, -1
    assert mm.gp_coverage(true, mean, var, 2.0) == pytest.approx(5 / 6)
    assert mm.gp_coverage(true, mean, var * 9.0, 1.0) == pytest.approx(1.0)
    out = mm.gp_truth_metrics(true + 1.0, mean, var, [True, False, True, True])
    assert out["gp_in_1sigma_active"] == pytest.approx(mm.gp_coverage(
        true + 1.0, mean, var, 1.0, [True, False, True, True]
    ))
    assert out["true_residual_rms"] == pytest.approx(1.0)
    # Without a GP record only the true residual's size is reported.
    assert mm.gp_truth_metrics(true + 1.0, np.full((4, 2), np.nan), var, [True] * 4) == {
        "true_residual_rms": pytest.approx(1.0)
    }


def test_gap_closed_numbers() -> None:
    from lapctl.eval import metrics as mm

    assert mm.gap_closed(0.08, 0.05, 0.02) == pytest.approx(0.5)
    assert mm.gap_closed(0.08, 0.02, 0.02) == pytest.approx(1.0)
    assert mm.gap_closed(0.08, 0.09, 0.02) == pytest.approx(-1 / 6)
    assert np.isnan(mm.gap_closed(0.08, 0.05, 0.08))  # no gap to close


def test_rcm_error_metrics_known_numbers() -> None:
    e = np.array([0.0, 3e-4, 4e-4, np.nan])
    assert m.rcm_error_max_mm(e) == pytest.approx(0.4)
    assert m.rcm_error_rms_mm(e) == pytest.approx(np.sqrt((0.09 + 0.16) / 3))
    assert np.isnan(m.rcm_error_max_mm(np.full(3, np.nan)))
