"""What widens the uncertainty-adaptive barrier (EQhs, EQcov): ``controller.margin_source``.

"gp": only the GP's posterior variance and the process noise along the horizon (Sigma_0 = 0);
"estimate_and_gp": the filter's covariance at the start as well. The numbers are checked against
the closed form of EQcov with isotropic increments, and the barrier rows are checked never to be
looser than VisionSafe's (conservative wherever the margin is positive, exact where it is zero).
"""

from __future__ import annotations

import numpy as np
import pytest

from lapctl.bench.reference import build_qp
from lapctl.config import LapctlConfig
from lapctl.controller import Controller, CycleStatus, Keypoint, KeypointFrame
from lapctl.gp.propagate import lambda_max_2x2
from lapctl.vpc import get_preset
from lapctl.vpc.params import params_for
from lapctl.vpc.problem import VpcInputs
from tests.controller.test_two_tips import two_tip_cfg
from tests.vpc.problems import default_cfg, no_trocar_cfg


def with_margin(cfg: LapctlConfig, source: str, kernel: str = "squared_exponential") -> LapctlConfig:
    """``cfg`` with ``controller.margin_source`` and the GP kernel set (the paper's kernel has
    the prior variance sigma_f^2 at every input, so an empty GP gives a known variance)."""
    ctl = cfg.controller.model_copy(update={"margin_source": source})
    gp = cfg.gp.model_copy(update={"kernel": kernel})
    return cfg.model_copy(update={"controller": ctl, "gp": gp})


def first_cycle(cfg: LapctlConfig, tips: dict[str, tuple[float, float]]) -> Controller:
    ctl = Controller(cfg, strategy="visionsafe_enhanced")
    q = np.array(cfg.robot.q_home_rad)
    frame = KeypointFrame(0, tuple(Keypoint(k, u, v, 0.08) for k, (u, v) in tips.items()))
    ctl.on_keypoints(frame, 0)
    out = ctl.step(q, 0)
    assert out.status == CycleStatus.OK
    ctl.last_out = out  # type: ignore[attr-defined]
    return ctl


def test_gp_margin_is_the_propagated_gp_variance_alone() -> None:
    base = default_cfg()
    gp = base.gp
    # An empty GP with the squared exponential: posterior variance = sigma_f^2 at every input.
    tube = np.sqrt(np.arange(base.controller.horizon_np + 1)
                   * (gp.signal_variance + gp.process_noise_variance))
    dt, f = base.controller.prediction_step_s, base.camera.f_px

    ctl = first_cycle(with_margin(base, "gp"), {"tool1": (1250.0, 760.0)})
    out = ctl.last_out  # type: ignore[attr-defined]
    assert out.plan_sigma_px[0] == 0.0  # no estimate covariance: h_0 keeps the full radius
    np.testing.assert_allclose(out.plan_sigma_px, f * dt * tube, rtol=1e-12)
    assert out.sigma_s_px == pytest.approx(f * dt * tube[1], rel=1e-12)  # 3.3 px

    ctl2 = first_cycle(with_margin(base, "estimate_and_gp"), {"tool1": (1250.0, 760.0)})
    out2 = ctl2.last_out  # type: ignore[attr-defined]
    lam0 = float(lambda_max_2x2(ctl2.est.kf.position_cov))
    assert lam0 > 0.0
    np.testing.assert_allclose(out2.plan_sigma_px ** 2, f * f * (lam0 + (dt * tube) ** 2),
                               rtol=1e-10)
    assert out2.plan_sigma_px[0] > 3.0  # the filter's std on the first frame, pixels
    # The shipped kernel at rest: the GP's prior variance is zero at u = 0, only the process
    # noise widens the tube (0.1 px per step) - no pixel of margin from the estimate.
    ctl3 = first_cycle(with_margin(base, "gp", kernel="se_linear_u"), {"tool1": (1250.0, 760.0)})
    assert ctl3.last_out.plan_sigma_px[-1] < 1.0  # type: ignore[attr-defined]


def test_tip_barriers_take_the_same_margin_source() -> None:
    base = two_tip_cfg()
    tips = {"tool1": (1000.0, 700.0), "tool2": (330.0, 420.0)}
    dt, f = base.controller.prediction_step_s, base.camera.f_px
    gp = base.gp
    tube = dt * np.sqrt(np.arange(base.controller.horizon_np + 1)
                        * (gp.signal_variance + gp.process_noise_variance))
    ctl = first_cycle(with_margin(base, "gp"), tips)
    x_tips = ctl.planner.tip_inputs(ctl.tracker.states(), ctl.est.tip_J, np.zeros((ctl.params.Np, ctl.n)),
                             np.full(ctl.params.Np, gp.signal_variance))
    assert len(x_tips) == 2 and all(t.active for t in x_tips)
    for t in x_tips:
        np.testing.assert_allclose(t.sigma, tube, rtol=1e-12)
    ctl2 = first_cycle(with_margin(base, "estimate_and_gp"), tips)
    states = ctl2.tracker.states()
    x2 = ctl2.planner.tip_inputs(states, ctl2.est.tip_J, np.zeros((ctl2.params.Np, ctl2.n)),
                          np.full(ctl2.params.Np, gp.signal_variance))
    for t, st in zip(x2, states, strict=True):
        assert st is not None
        lam = float(lambda_max_2x2(st.cov))
        np.testing.assert_allclose(t.sigma ** 2, lam + tube ** 2, rtol=1e-10)
        assert f * t.sigma[0] > 1.0


def _cbf_bounds(cfg: LapctlConfig, strategy: str, x: VpcInputs) -> np.ndarray:
    qp = build_qp(params_for(cfg, get_preset(strategy)), x, scale=False)
    return np.asarray(qp.u[qp.rows["cbf"]])


def test_the_gp_margin_is_never_looser_than_visionsafe_and_exact_without_variance() -> None:
    cfg = with_margin(no_trocar_cfg(), "gp")  # the barrier alone (no RCM rows in x)
    ctl = first_cycle(cfg, {"tool1": (1250.0, 760.0)})
    p = ctl.params
    s0 = (np.array(ctl.last_out.s_px) - ctl.c_px) / ctl.f  # type: ignore[attr-defined]
    sigma = np.asarray(ctl.last_out.plan_sigma_px) / ctl.f  # type: ignore[attr-defined]
    x = VpcInputs(
        s0=s0, J=ctl.est.J_last, drift=ctl.est.kf.s_dot.copy(), mu=np.zeros((p.Np, 2)), sigma=sigma,
        q0=np.array(cfg.robot.q_home_rad), u_prev=np.zeros(ctl.n),
        s_bar=np.repeat(s0[None, :], p.Np + 1, axis=0),
    )
    b_vs = _cbf_bounds(cfg, "visionsafe", x)
    b_gp = _cbf_bounds(cfg, "visionsafe_enhanced", x)
    # rho_i = r - beta sigma_i <= r and shrinking along the horizon: every row is tighter.
    assert np.all(b_gp < b_vs)
    r, k, beta = p.r_fov, 1.0 - p.alpha, p.beta
    rho = r - beta * sigma
    np.testing.assert_allclose(b_vs - b_gp, (r * r - rho[1:] ** 2) - k * (r * r - rho[:-1] ** 2),
                               rtol=1e-9, atol=1e-15)
    # No variance anywhere: the enhanced barrier is VisionSafe's exactly.
    x0 = VpcInputs(**{**x.__dict__, "sigma": np.zeros(p.Np + 1)})
    np.testing.assert_array_equal(_cbf_bounds(cfg, "visionsafe_enhanced", x0), b_vs)
