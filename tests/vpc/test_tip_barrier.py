"""Per-tip FoV barrier rows (issue 13): exact vs linearized, slack layout, solvers agree."""

from __future__ import annotations

import numpy as np
import pytest

from lapctl.bench.reference import build_qp
from lapctl.config import LapctlConfig
from lapctl.vpc import TipInputs, VpcInputs, make_workspace
from lapctl.vpc.build import structure
from lapctl.vpc.constraints import shrunk_radius, tip_cbf_rows
from lapctl.vpc.prediction import input_map, predict_free, predicted_points
from lapctl.vpc.problem import VpcParams
from tests.vpc.problems import default_cfg, make_inputs, make_params, random_inputs

RNG = np.random.default_rng(5)


def tip_inputs(
    cfg: LapctlConfig, p: VpcParams, x: VpcInputs, s_px: tuple[float, float],
    drift_px_s: tuple[float, float], U_lin: np.ndarray, sigma: float = 0.0,
    depth_m: float = 0.07,
) -> TipInputs:
    """A tip seen at ``s_px`` whose linearization trajectory is its prediction under ``U_lin``."""
    t = make_inputs(cfg, s_px, drift_px_s, q=x.q0, depth_m=depth_m)
    mu = x.mu if p.preset.gp else np.zeros_like(x.mu)
    S0 = predict_free(t.s0, t.drift, mu, p.dt_s)
    S = predicted_points(S0, input_map(structure(p).C, t.J, p.dt_s), U_lin)
    s_bar = np.vstack([t.s0, S])
    return TipInputs(t.s0, t.J, t.drift, s_bar, np.full(p.Np + 1, sigma))


def with_tips(x: VpcInputs, tips: tuple[TipInputs, ...]) -> VpcInputs:
    return VpcInputs(**{**x.__dict__, "tips": tips})


@pytest.mark.parametrize("strategy", ["visionsafe", "visionsafe_enhanced"])
def test_rows_are_the_exact_cbf_at_the_linearization_point(strategy: str) -> None:
    """At ``U = U_lin`` the linearized rows equal ``h_{i+1}(s_{i+1}) - (1 - alpha) h_i(s_i)``
    computed from the predicted points; elsewhere they over-estimate it by ``|s - s_bar|^2``
    terms only (second order)."""
    cfg = default_cfg()
    p = make_params(strategy, cfg, n_tips=2)
    x = random_inputs(cfg, RNG)
    U_lin = RNG.uniform(-0.05, 0.05, p.nu)
    tips = (
        tip_inputs(cfg, p, x, (900.0, 600.0), (120.0, -30.0), U_lin, sigma=0.01),
        tip_inputs(cfg, p, x, (400.0, 300.0), (-50.0, 80.0), U_lin, sigma=0.02),
    )
    x = with_tips(x, tips)
    A, lo, b = tip_cbf_rows(p, x, structure(p).C)
    assert A.shape == (2 * p.Np, p.nx) and np.all(lo == -np.inf)
    k = 1.0 - p.alpha
    C = structure(p).C
    mu = x.mu if p.preset.gp else np.zeros_like(x.mu)
    for slot, t in enumerate(tips):
        rows = slice(slot * p.Np, (slot + 1) * p.Np)
        # Own slack column, nobody else's.
        np.testing.assert_array_equal(A[rows, p.nu + p.Np + slot], -1.0)
        assert not np.any(A[rows, p.nu : p.nu + p.Np])
        assert not np.any(A[rows, p.nu + p.Np + (1 - slot)])
        rho = shrunk_radius(p, t.sigma) if p.preset.gp else np.full(p.Np + 1, p.r_fov)
        rho = np.maximum(rho - p.tip_margin, p.rho_min_fraction * p.r_fov)
        assert p.tip_margin > 0.0
        G = input_map(C, t.J, p.dt_s)
        S0 = predict_free(t.s0, t.drift, mu, p.dt_s)

        def exact(U: np.ndarray) -> np.ndarray:
            S = np.vstack([t.s0, predicted_points(S0, G, U)])  # noqa: B023
            h = rho**2 - np.sum(S * S, axis=1)  # noqa: B023
            return h[1:] - k * h[:-1]

        lin = b[rows] - A[rows, : p.nu] @ U_lin
        np.testing.assert_allclose(lin, exact(U_lin), rtol=1e-9, atol=1e-12)
        # Away from U_lin: gap_i = |dS_{i+1}|^2 - k |dS_i|^2 exactly (second order in dU).
        for scale in (1e-2, 1e-1):
            dU = RNG.normal(0.0, scale, p.nu)
            gap = (b[rows] - A[rows, : p.nu] @ (U_lin + dU)) - exact(U_lin + dU)
            dS = (G @ dU).reshape(-1, 2)
            bound = np.sum(dS * dS, axis=1) + k * np.concatenate([[0.0], np.sum(dS * dS, axis=1)[:-1]])
            assert np.all(np.abs(gap) <= bound + 1e-12)


def test_inactive_slots_are_inert_and_keep_their_place() -> None:
    cfg = default_cfg()
    p = make_params("visionsafe", cfg, n_tips=2)
    x = random_inputs(cfg, RNG)
    t = tip_inputs(cfg, p, x, (900.0, 600.0), (0.0, 0.0), np.zeros(p.nu))
    off = TipInputs(t.s0, t.J, t.drift, t.s_bar, t.sigma, active=False)
    A, _, b = tip_cbf_rows(p, with_tips(x, (off, t)), structure(p).C)
    assert np.all(np.isinf(b[: p.Np])) and not np.any(A[: p.Np, : p.nu])
    assert np.all(np.isfinite(b[p.Np :]))
    qp = build_qp(p, with_tips(x, (off, t)))
    assert qp.rows["tips"].stop - qp.rows["tips"].start == 2 * p.Np
    assert qp.A.shape[1] == p.nx == p.nu + p.Np + 2 + (1 if p.rcm is not None else 0)  # RCM slack last


@pytest.mark.parametrize("strategy", ["visionsafe", "visionsafe_enhanced"])
def test_daqp_and_independent_solvers_agree_with_tip_rows(strategy: str) -> None:
    cfg = default_cfg()
    p = make_params(strategy, cfg, n_tips=2)
    ws = make_workspace("daqp")
    ref = make_workspace("quadprog")
    for _ in range(8):
        x = random_inputs(cfg, RNG)
        U_lin = RNG.uniform(-0.02, 0.02, p.nu)
        ang = RNG.uniform(0, 2 * np.pi, 2)
        c = np.array(cfg.fov_center_px)
        tips = tuple(
            tip_inputs(cfg, p, x, tuple(c + 390.0 * np.array([np.cos(a), np.sin(a)])),  # type: ignore[arg-type]
                       tuple(RNG.normal(0.0, 200.0, 2)), U_lin, sigma=0.01)  # type: ignore[arg-type]
            for a in ang
        )
        qp = build_qp(p, with_tips(x, tips))
        a, r = ws.solve(qp), ref.solve(qp)
        assert a.found and r.found
        assert float(np.max(np.abs(a.x - r.x))) < 2e-5
        Ax = qp.A @ a.x
        assert np.all(Ax <= qp.u + 1e-7)
        assert np.all(a.x[p.nu + p.Np :] >= -1e-9)
