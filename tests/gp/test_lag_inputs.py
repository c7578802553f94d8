"""The GP's lag inputs (issue 14): the kernel against scikit-learn's GP, the horizon lag roll
against a fine integration of the first-order lag, and the samples' time window."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import Hyperparameter, Kernel

from lapctl.config.models import GPConfig
from lapctl.exceptions import LapctlError
from lapctl.gp import ResidualGP, input_names

N = 6
FEATURES = ["s", "u", "lag", "lag_image"]
D = 2 + N + N + 2


class SeLinear(Kernel):  # type: ignore[misc]
    """``sf2 exp(-|s - s'|^2 / 2 l^2) (x . x')`` with ``x`` the linear columns divided by their
    scales: written here from the definition, for scikit-learn's GP to use."""

    def __init__(self, sf2: float, ls: float, scales: Any) -> None:
        self.sf2 = sf2
        self.ls = ls
        self.scales = scales

    @property
    def hyperparameter_sf2(self) -> Hyperparameter:
        return Hyperparameter("sf2", "numeric", "fixed")

    def __call__(self, X: Any, Y: Any = None, eval_gradient: bool = False) -> Any:
        assert not eval_gradient
        Y = X if Y is None else Y
        ds = X[:, None, :2] - Y[None, :, :2]
        se = np.exp(-0.5 * np.sum(ds**2, axis=2) / self.ls**2)
        xl, yl = X[:, 2:] / self.scales, Y[:, 2:] / self.scales
        return self.sf2 * se * (xl @ yl.T)

    def diag(self, X: Any) -> Any:
        xl = X[:, 2:] / self.scales
        return self.sf2 * np.sum(xl * xl, axis=1)

    def is_stationary(self) -> bool:
        return False


def _cfg(**kw: Any) -> GPConfig:
    base = dict(kernel="se_linear_u", signal_variance=2.0, length_scale=0.4, noise_variance=1e-3,
                linear_scale_rad_s=0.5, lag_scale_rad_s=0.2, lag_image_scale=0.3,
                features=FEATURES, offline_max=20, window=25)
    base.update(kw)
    return GPConfig(**base)


_MAPS = np.random.default_rng(99)
J_NOM = _MAPS.normal(0.0, 2.0, (2, N))  # an image Jacobian [f-units/s per rad/s]
W_DH = _MAPS.normal(0.0, 0.1, (N, 2))  # a small Jacobian error


def _samples(rng: np.random.Generator, m: int) -> tuple[np.ndarray, np.ndarray]:
    s = rng.uniform(-0.4, 0.4, (m, 2))
    u = rng.uniform(-0.1, 0.1, (m, N))
    e = rng.uniform(-0.05, 0.05, (m, N))
    ei = e @ J_NOM.T
    # A lag residual: the withheld image velocity, and a small Jacobian error on u.
    y = -ei + u @ W_DH + rng.normal(0.0, 0.005, (m, 2))
    return np.hstack([s, u, e, ei]), y


def test_names_and_width() -> None:
    names = input_names(FEATURES, N)
    assert names[:2] == ["s_u_f", "s_v_f"] and names[8:14] == [f"e{j}" for j in range(N)]
    assert names[14:] == ["e_u_f", "e_v_f"] and len(names) == D
    gp = ResidualGP(_cfg(), D)  # the arm size is found from the width
    assert gp.feature_names == tuple(names)
    with pytest.raises(LapctlError, match="does not fit"):
        ResidualGP(_cfg(), D + 1)


def test_lag_inputs_match_sklearn_through_window_wraps() -> None:
    cfg = _cfg()
    rng = np.random.default_rng(11)
    gp = ResidualGP(cfg, D)
    Zo, Yo = _samples(rng, 20)
    gp.set_offline(Zo, Yo)
    Zw, Yw = _samples(rng, 60)
    for z, y in zip(Zw, Yw, strict=True):
        assert gp.add_sample(z, y)
    Zs, _ = _samples(rng, 12)
    Zs[0, 2:] = 0.0  # at rest with nothing withheld: no residual, no variance
    Zs[1, 2:8] = 0.0  # commanded to rest while the arm still moves: the lag alone
    mean, var = gp.predict(Zs)
    Z, Y = gp.data()
    scales = np.array([0.5] * N + [0.2] * N + [0.3] * 2)
    ref = GaussianProcessRegressor(kernel=SeLinear(cfg.signal_variance, cfg.length_scale, scales),
                                   alpha=cfg.noise_variance, optimizer=None).fit(Z, Y)
    m_ref, s_ref = ref.predict(Zs, return_std=True)
    np.testing.assert_allclose(mean, m_ref, rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(var, s_ref[:, 0] ** 2, rtol=1e-6, atol=1e-10)
    assert var[0] == 0.0 and np.all(mean[0] == 0.0)
    assert var[1] > 0.0 and np.linalg.norm(mean[1]) > 0.0


def test_lag_inputs_learn_what_u_alone_cannot() -> None:
    # The same residual learnt with and without the lag inputs: only with them does the mean
    # follow it (a command-only GP sees a residual that changes at equal u).
    rng = np.random.default_rng(3)
    Z, Y = _samples(rng, 45)
    Zt, Yt = _samples(rng, 200)
    with_lag = ResidualGP(_cfg(offline_max=45), D)
    with_lag.set_offline(Z, Y)
    u_only = ResidualGP(_cfg(features=["s", "u"], offline_max=45), 2 + N)
    u_only.set_offline(Z[:, : 2 + N], Y)
    e_lag = np.mean((with_lag.predict(Zt)[0] - Yt) ** 2) / np.mean(Yt**2)
    e_u = np.mean((u_only.predict(Zt[:, : 2 + N])[0] - Yt) ** 2) / np.mean(Yt**2)
    assert e_lag < 0.15 < 0.7 < e_u


def test_horizon_lag_roll_matches_a_fine_integration() -> None:
    from lapctl.controller import Controller
    from lapctl.eval.runner import lockstep_config
    from tests.vpc.problems import default_cfg

    cfg = lockstep_config(default_cfg())
    tau = 0.05
    cfg = cfg.model_copy(update={"gp": cfg.gp.model_copy(update={
        "features": ["s", "u", "lag", "lag_image"], "lag_time_constant_s": tau})})
    ctl = Controller(cfg, strategy="visionsafe_enhanced")
    rng = np.random.default_rng(2)
    qd0 = rng.uniform(-0.05, 0.05, N)
    steps = rng.uniform(-0.1, 0.1, (8, N))
    J = rng.normal(size=(2, N))
    dt = 0.02
    assert ctl.sampler.lag_along(steps, dt, J) is not None
    E0, _ = ctl.sampler.lag_along(steps, dt, J)  # type: ignore[misc]
    np.testing.assert_array_equal(E0, 0.0)  # no measured joint velocity yet: no lag known
    ctl.sampler.qd_now = qd0
    E, EI = ctl.sampler.lag_along(steps, dt, J)  # type: ignore[misc]
    # Reference: explicit Euler of qd' = (u - qd) / tau with 20000 substeps per step, mean of
    # u - qd over each step.
    qd = qd0.copy()
    ref = np.empty_like(steps)
    h = dt / 20000
    for i, w in enumerate(steps):
        acc = np.zeros(N)
        for _ in range(20000):
            acc += (w - qd) * h
            qd = qd + h * (w - qd) / tau
        ref[i] = acc / dt
    np.testing.assert_allclose(E, ref, rtol=0, atol=2e-6)
    np.testing.assert_allclose(EI, E @ J.T, rtol=1e-12)


def test_lag_prior_mean_matches_sklearn_on_the_remainder() -> None:
    # prior_mean = "lag": m(z) = -(e_u_f, e_v_f); the GP is sklearn's fitted to Y - m(Z), plus m.
    from lapctl.gp.fit import log_marginal_likelihood

    cfg = _cfg(prior_mean="lag")
    rng = np.random.default_rng(7)
    gp = ResidualGP(cfg, D)
    Zs, _ = _samples(rng, 9)
    mean0, _ = gp.predict(Zs)
    np.testing.assert_array_equal(mean0, -Zs[:, -2:])  # no data: the prior mean
    Zo, Yo = _samples(rng, 20)
    gp.set_offline(Zo, Yo)
    for z, y in zip(*_samples(rng, 40), strict=True):
        gp.add_sample(z, y)
    mean, var = gp.predict(Zs)
    Z, Y = gp.data()
    scales = np.array([0.5] * N + [0.2] * N + [0.3] * 2)
    kern = SeLinear(cfg.signal_variance, cfg.length_scale, scales)
    ref = GaussianProcessRegressor(kernel=kern, alpha=cfg.noise_variance, optimizer=None)
    ref.fit(Z, Y + Z[:, -2:])
    m_ref, s_ref = ref.predict(Zs, return_std=True)
    np.testing.assert_allclose(mean, m_ref - Zs[:, -2:], rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(var, s_ref[:, 0] ** 2, rtol=1e-6, atol=1e-10)
    lml = sum(GaussianProcessRegressor(kernel=kern, alpha=cfg.noise_variance, optimizer=None)
              .fit(Z, (Y + Z[:, -2:])[:, j]).log_marginal_likelihood_value_ for j in range(2))
    assert log_marginal_likelihood(cfg, Z, Y) == pytest.approx(lml, rel=1e-9)
    with pytest.raises(LapctlError, match="lag_image"):
        ResidualGP(_cfg(prior_mean="lag", features=["s", "u", "lag"]), 2 + 2 * N)


def test_bounded_mean_falls_back_to_the_prior_mean_and_caps_by_the_realized_motion() -> None:
    from lapctl.gp.fallback import bounded_mean

    mu = np.array([[0.3, 0.0], [0.0, 0.2], [1.0, 0.0]])
    var = np.array([0.9, 0.0, 0.0])
    prior = np.ones(3)
    fb = np.array([[-0.1, 0.0], [9.0, 9.0], [9.0, 9.0]])
    vel = np.array([[1.0, 0.0], [0.0, 0.0], [0.2, 0.0]])  # step 1 commanded to rest
    real = np.array([[0.0, 0.0], [0.0, 0.5], [0.0, 1.0]])  # ... while the arm still moves
    out = bounded_mean(mu, var, prior, vel, 0.5, 0.5, fallback=fb, realized_vel=real)
    np.testing.assert_allclose(out[0], [-0.1, 0.0])  # not confident: the prior mean
    np.testing.assert_allclose(out[1], [0.0, 0.2])  # |J u| = 0 but the arm moves: kept
    np.testing.assert_allclose(out[2], [0.5, 0.0])  # capped at 0.5 max(|J u|, |J qd|)
    no_real = bounded_mean(mu, var, prior, vel, 0.5, 0.5, fallback=fb)
    np.testing.assert_allclose(no_real[1], [0.0, 0.0])  # the old cap: nothing at rest


def test_a_sample_spans_the_cycles_between_its_two_captures() -> None:
    # Frames arrive a latency after their capture: the sample's model displacement, mean
    # command and mean lag are those of the cycles between the two captures, not up to now.
    from collections import deque

    from lapctl.controller import Controller
    from lapctl.controller.estimate import Frame
    from lapctl.eval.runner import lockstep_config
    from tests.vpc.problems import default_cfg

    cfg = lockstep_config(default_cfg())
    cfg = cfg.model_copy(update={"gp": cfg.gp.model_copy(update={
        "features": ["s", "u", "lag_image"], "min_sample_interval_s": 0.05})})
    ctl = Controller(cfg, strategy="visionsafe_enhanced")
    ctl.est.q = np.array(cfg.robot.q_home_rad)
    seen: list[tuple[np.ndarray, np.ndarray]] = []
    ctl.gp.add_sample = lambda z, y: seen.append((np.array(z), np.array(y))) or True  # type: ignore[method-assign]
    za, zb = np.array([0.10, -0.02]), np.array([0.13, 0.01])
    ctl.est.fuse_frame(Frame(1.0, za, 0.08))  # the anchor
    ctl.sampler._anchor_v = np.array([0.01, 0.0])  # the instrument's own velocity over the interval
    rng = np.random.default_rng(0)
    ctl.sampler._cmd_disp = deque()
    for k in range(15):  # cycles ending 1.00 .. 1.14; captures at 1.00 and 1.10
        u, e = rng.normal(0, 0.05, N), rng.normal(0, 0.01, N)
        ctl.sampler._cmd_disp.append((1.0 + 0.01 * k, rng.normal(0, 1e-3, 2), u, e, rng.normal(0, 0.02, 2)))
    ctl.est.fuse_frame(Frame(1.10, zb, 0.08))
    assert len(seen) == 1
    z, y = seen[0]
    inside = [c for c in ctl.sampler._cmd_disp if 1.0 < c[0] <= 1.10 + 1e-12]
    assert len(inside) == 10
    disp = np.sum([c[1] for c in inside], axis=0)
    np.testing.assert_allclose(y, (zb - za - disp) / 0.1 - [0.01, 0.0], rtol=1e-9)
    np.testing.assert_allclose(z[:2], za)
    np.testing.assert_allclose(z[2:8], np.mean([c[2] for c in inside], axis=0), rtol=1e-12)
    np.testing.assert_allclose(z[8:], np.mean([c[4] for c in inside], axis=0), rtol=1e-12)
