"""The QP pieces: prediction, exact zero motion, CBF linearization order, slack, limits."""

from __future__ import annotations

import numpy as np
import pytest

from lapctl.bench.reference import build_qp
from lapctl.vpc import VpcInputs, make_workspace
from lapctl.vpc.constraints import polygon_normals
from lapctl.vpc.prediction import blocking_counts, predict_free, predicted_points
from tests.vpc.problems import default_cfg, make_inputs, make_params, random_inputs


def test_blocking_counts_hold_last_input() -> None:
    C = blocking_counts(5, 2)
    # step j applies block min(j, 1): after i steps, block 0 applied once, block 1 i-1 times.
    np.testing.assert_array_equal(C, [[1, 0], [1, 1], [1, 2], [1, 3], [1, 4]])


def test_prediction_matches_step_by_step_rollout() -> None:
    cfg = default_cfg()
    p = make_params("visionsafe_enhanced", cfg)
    rng = np.random.default_rng(1)
    x = random_inputs(cfg, rng)
    qp = build_qp(p, x)
    U = rng.uniform(-0.2, 0.2, p.nu)
    S = predicted_points(qp.S0, qp.Gamma, U)
    s = x.s0.copy()
    for i in range(p.Np):
        u = U.reshape(p.Nc, p.n)[min(i, p.Nc - 1)]
        s = s + p.dt_s * (x.J @ u + x.drift + x.mu[i])
        np.testing.assert_allclose(S[i], s, atol=1e-14)
    np.testing.assert_allclose(predict_free(x.s0, x.drift, x.mu, p.dt_s), qp.S0)


def _cbf_row_value(strategy: str, dt: float, U: np.ndarray) -> tuple[float, float, float]:
    """(linearized CBC, exact CBC, |s_1 - s_bar_1|^2) of the first step for inputs ``U``."""
    cfg = default_cfg()
    p = make_params(strategy, cfg, dt_s=dt)
    x = make_inputs(cfg, (640 + 380.0, 512 + 60.0), drift_px_s=(250.0, 40.0))
    # Linearize about the current point (the first cycle): s_bar = s0 everywhere.
    x = VpcInputs(**{**x.__dict__, "s_bar": np.tile(x.s0, (p.Np + 1, 1))})
    qp = build_qp(p, x, scale=False)
    row = qp.rows["cbf"].start
    xx = np.concatenate([U, np.zeros(p.nx - p.nu)])
    lin = float(qp.u[row] - qp.A[row] @ xx)  # = h1_lin - (1 - alpha) h0 (>= 0 means satisfied)
    s1 = x.s0 + dt * (x.J @ U[: p.n] + x.drift)
    r = p.r_fov
    exact = (r**2 - s1 @ s1) - (1 - p.alpha) * (r**2 - x.s0 @ x.s0)
    d = s1 - x.s0
    return lin, float(exact), float(d @ d)


def test_linearized_cbf_gap_is_second_order() -> None:
    U = np.tile(np.array([0.1, -0.2, 0.15, 0.05, -0.1, 0.2]), 5)
    gaps = []
    for dt in [0.04, 0.02, 0.01, 0.005]:
        lin, exact, d2 = _cbf_row_value("visionsafe", dt, U)
        # The disk is convex: the linearization over-estimates h by exactly |s1 - s_bar1|^2.
        assert lin >= exact
        np.testing.assert_allclose(lin - exact, d2, rtol=1e-9, atol=1e-15)
        gaps.append(lin - exact)
    ratios = np.array(gaps[:-1]) / np.array(gaps[1:])
    np.testing.assert_allclose(ratios, 4.0, rtol=1e-6)


def test_no_cbf_rows_without_barrier() -> None:
    cfg = default_cfg()
    x = make_inputs(cfg, (700.0, 500.0))
    assert "cbf" not in build_qp(make_params("classical", cfg), x).rows
    assert "cbf" not in build_qp(make_params("fully_tracking", cfg), x).rows
    qp = build_qp(make_params("visionsafe_enhanced", cfg), x)
    assert {"cbf", "chance", "joint", "accel"} <= set(qp.rows)


@pytest.mark.parametrize("form", ["linearized", "polygon"])
def test_cbf_turns_the_camera_toward_an_escaping_point(form: str) -> None:
    cfg = default_cfg()
    p = make_params("visionsafe", cfg, cbf_form=form)
    # Close to the edge and moving outward along +u.
    x = make_inputs(cfg, (640 + 400.0, 512.0), drift_px_s=(300.0, 0.0))
    sol = make_workspace("daqp").solve(build_qp(p, x))
    assert sol.found
    u0 = sol.x[: p.n]
    s_dot = x.J @ u0 * cfg.camera.f_px
    # The camera motion moves the point back toward the centre (negative u velocity).
    assert s_dot[0] < -50.0


def test_polygon_is_conservative() -> None:
    cfg = default_cfg()
    p = make_params("visionsafe", cfg, cbf_form="polygon")
    x = make_inputs(cfg, (640 + 395.0, 512.0 + 20.0), drift_px_s=(200.0, 0.0))
    qp = build_qp(p, x)
    sol = make_workspace("daqp").solve(qp)
    assert sol.found and float(np.max(sol.x[p.nu :])) < 1e-9
    S = predicted_points(qp.S0, qp.Gamma, sol.x[: p.nu])
    n = polygon_normals(p.polygon_sides)
    apothem = p.r_fov * np.cos(np.pi / p.polygon_sides)
    # Every predicted point inside the FoV disk, with h contracting no faster than (1 - alpha).
    assert np.all(np.linalg.norm(S, axis=1) <= p.r_fov + 1e-9)
    assert np.max(S @ n.T) <= apothem + 1e-6 or np.linalg.norm(x.s0) > apothem


def test_infeasible_motion_uses_the_slack_and_reports_it() -> None:
    cfg = default_cfg()
    p = make_params("visionsafe_enhanced", cfg)
    # At the edge, leaving at 3000 px/s: far faster than the arm may follow.
    x = make_inputs(cfg, (640 + 419.0, 512.0), drift_px_s=(3000.0, 0.0), sigma=0.005)
    qp = build_qp(p, x)
    sol = make_workspace("daqp").solve(qp)
    assert sol.found
    eps = sol.x[p.nu :]
    assert float(np.max(eps)) > 1e-4
    u = sol.x[: p.nu].reshape(p.Nc, p.n)
    assert np.all(np.abs(u) <= p.qd_max_rad_s + 1e-9)


def test_commands_within_velocity_and_joint_limits() -> None:
    cfg = default_cfg()
    rng = np.random.default_rng(5)
    for strategy in ["classical", "fully_tracking", "visionsafe", "visionsafe_enhanced"]:
        p = make_params(strategy, cfg)
        ws = make_workspace("daqp")
        for _ in range(25):
            x = random_inputs(cfg, rng)
            # Put one joint right at its (margin-reduced) limit.
            j = int(rng.integers(p.n))
            q0 = x.q0.copy()
            q0[j] = p.q_max_rad[j]
            x = VpcInputs(**{**x.__dict__, "q0": q0})
            sol = ws.solve(build_qp(p, x))
            assert sol.found, strategy
            U = sol.x[: p.nu].reshape(p.Nc, p.n)
            assert np.all(np.abs(U) <= p.qd_max_rad_s + 1e-9)
            q1 = q0 + p.dt_s * U[0]
            # 1e-7 rad: DAQP's tolerance on the scaled rows (the RCM rows and cost made it show)
            assert np.all(q1 <= p.q_max_rad + 1e-7) and np.all(q1 >= p.q_min_rad - 1e-7)
            assert np.all(np.abs(U[0] - x.u_prev) <= p.qdd_max_rad_s2 * p.loop_dt_s + 1e-9)
