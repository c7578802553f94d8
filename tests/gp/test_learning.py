"""Issue 14's learning pieces: marginal-likelihood fit, informative window, bounded mean."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel

from lapctl.config.models import GPConfig
from lapctl.gp import ResidualGP
from lapctl.gp.fallback import bounded_mean
from lapctl.gp.fit import fit_hyperparameters, log_marginal_likelihood
from tests.gp.test_linear_kernel import reference, samples

D = 8


def _se_samples(rng: np.random.Generator, m: int) -> tuple[np.ndarray, np.ndarray]:
    Z = rng.normal(size=(m, D)) * 0.4
    Y = np.stack([np.sin(2.0 * Z[:, 0]) + Z[:, 3], np.cos(Z[:, 1]) * Z[:, 2]], axis=1) * 0.1
    return Z, Y + rng.normal(size=(m, 2)) * 0.01


def test_log_marginal_likelihood_matches_sklearn() -> None:
    Z, Y = _se_samples(np.random.default_rng(1), 40)
    cfg = GPConfig(signal_variance=0.05, length_scale=0.7, noise_variance=2e-3)
    kernel = ConstantKernel(cfg.signal_variance, "fixed") * RBF(cfg.length_scale, "fixed")
    total = 0.0
    for j in range(2):  # one output at a time: sklearn sums the columns' LML the same way
        g = GaussianProcessRegressor(kernel=kernel, alpha=cfg.noise_variance, optimizer=None)
        total += g.fit(Z, Y[:, j]).log_marginal_likelihood_value_
    assert log_marginal_likelihood(cfg, Z, Y) == pytest.approx(total, rel=1e-9)


def test_fit_recovers_the_generating_noise_and_beats_the_start() -> None:
    # Data drawn from a GP prior with known values: the fit lands near them.
    rng = np.random.default_rng(3)
    true = GPConfig(signal_variance=0.04, length_scale=0.6, noise_variance=1e-3)
    Z = rng.normal(size=(150, D)) * 0.5
    from lapctl.gp.fit import _gram

    gp = ResidualGP(true.model_copy(update={"window": 1, "offline_max": 0}), D)
    K = _gram(gp, Z) + true.noise_variance * np.eye(150)
    Y = np.linalg.cholesky(K) @ rng.normal(size=(150, 2))
    start = GPConfig(signal_variance=1.0, length_scale=0.1, noise_variance=0.1)
    res = fit_hyperparameters(start, Z, Y)
    assert res.lml_after > res.lml_before
    # At least as likely as the generating values, and of their size.
    assert res.lml_after >= log_marginal_likelihood(true, Z, Y) - 1e-6
    assert res.lml_after == pytest.approx(log_marginal_likelihood(res.config(start), Z, Y))
    assert 0.2 < res.length_scale / 0.6 < 5 and 0.1 < res.signal_variance / 0.04 < 10
    assert res.noise_variance < 0.1 * start.noise_variance
    assert res.config(start).noise_variance == res.noise_variance


def test_informative_window_matches_the_equations_and_keeps_the_rare_sample() -> None:
    rng = np.random.default_rng(5)
    cfg = GPConfig(kernel="se_linear_u", signal_variance=0.0225, length_scale=0.3,
                   linear_scale_rad_s=0.1, noise_variance=1e-4, offline_max=0, window=10,
                   window_policy="informative")
    gp = ResidualGP(cfg, D)
    Z, Y = samples(rng, 40)
    rare = np.zeros(D)
    rare[2 + 5] = 0.3  # the only sample moving joint 5 alone
    Z[0], Y[0] = rare, np.array([0.05, -0.02])
    Z[1:, 2 + 5] = 0.0
    for z, y in zip(Z, Y, strict=True):
        gp.add_sample(z, y)
    Zw, Yw = gp.data()
    assert gp.n_window == 10
    assert any(np.array_equal(z, rare) for z in Zw)  # a newest-only window would have lost it
    Zs = np.vstack([Z[:5], rare[None, :]])
    mean, var = gp.predict(Zs)
    m_ref, v_ref = reference(Zw, Yw, Zs, cfg)
    np.testing.assert_allclose(mean, m_ref, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(var, v_ref, rtol=1e-6, atol=1e-12)
    newest = ResidualGP(cfg.model_copy(update={"window_policy": "newest"}), D)
    for z, y in zip(Z, Y, strict=True):
        newest.add_sample(z, y)
    assert not any(np.array_equal(z, rare) for z in newest.data()[0])


def test_bounded_mean_numbers() -> None:
    mu = np.array([[3.0, 4.0], [0.3, 0.4], [1.0, 0.0], [1.0, 1.0]])
    var = np.array([0.0, 0.0, 0.95, 0.0])
    prior = np.array([1.0, 1.0, 1.0, 0.0])
    vel = np.array([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
    out = bounded_mean(mu, var, prior, vel, max_ratio=0.5, min_confidence=0.1)
    np.testing.assert_allclose(out[0], [0.3, 0.4])      # |mu| 5 capped at 0.5 |J u|
    np.testing.assert_allclose(out[1], [0.3, 0.4])      # within the cap: unchanged
    np.testing.assert_allclose(out[2], [0.0, 0.0])      # confidence 0.05 < 0.1: VisionSafe
    np.testing.assert_allclose(out[3], [0.0, 0.0])      # camera at rest: no correction
    same = bounded_mean(mu, var, prior, 100 * vel, max_ratio=1.0, min_confidence=0.0)
    np.testing.assert_allclose(same[:3], mu[:3])


def test_controller_uses_at_most_the_bounded_mean(kernel_path: str) -> None:
    # A GP taught nonsense (residuals of 50 f-units/s): the controller's prediction departs from
    # VisionSafe's by at most mean_max_ratio |J u| per step, and it stays in its limits.
    from lapctl.bench.reference import use_reference
    from lapctl.controller import Controller, CycleStatus, Keypoint, KeypointFrame
    from lapctl.eval.runner import lockstep_config
    from tests.vpc.problems import default_cfg

    cfg = lockstep_config(default_cfg())  # no wall-clock solve budget: load must not matter
    cfg = cfg.model_copy(update={"gp": cfg.gp.model_copy(update={"mean_max_ratio": 0.25})})
    names = 2 + cfg.robot.n_joints
    rng = np.random.default_rng(0)
    Zo = np.hstack([rng.uniform(-0.3, 0.3, (40, 2)), rng.uniform(-0.05, 0.05, (40, 6))])
    ctl = Controller(cfg, strategy="visionsafe_enhanced", gp_offline=(Zo, np.full((40, 2), 50.0)))
    # The spy sits on the bounded_mean the GP step calls on the numpy path (in place); the
    # lean path (lean QP build and filter, and the compiled GP kernel when kernel_path is
    # "compiled") must give the same cycle, checked at the end.
    use_reference(ctl)  # build_qp and filterpy (lapctl.bench.reference)
    lean = Controller(cfg, strategy="visionsafe_enhanced", gp_offline=(Zo, np.full((40, 2), 50.0)))
    assert ctl.gp.n_inputs == names
    import lapctl.gp.horizon as gh

    seen: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def spy(mu, var, prior, vel, ratio, conf, **kw):  # type: ignore[no-untyped-def]
        raw = mu.copy()
        out = bounded_mean(mu, var, prior, vel, ratio, conf, **kw)
        seen.append((raw, vel, out))
        return out

    q = np.array(cfg.robot.q_home_rad)
    ctl.on_keypoints(KeypointFrame(0, (Keypoint("tool1", 1000.0, 512.0, 0.08),)), 0)
    mp = pytest.MonkeyPatch()
    mp.setattr(gh, "bounded_mean", spy)
    from lapctl import accel

    was = accel.set_enabled(False)
    try:
        ctl.step(q, 0)
        p = ctl.params
        U_shift = np.concatenate([ctl.planner.U[p.n :], ctl.planner.U[-p.n :]]).reshape(p.Nc, p.n)
        steps = U_shift[np.minimum(np.arange(p.Np), p.Nc - 1)]
        out = ctl.step(q, 10_000_000)  # the second cycle linearizes about a non-zero plan
    finally:
        accel.set_enabled(was)
        mp.undo()
    assert out.status == CycleStatus.OK
    mu_raw, vel, used = seen[-1]
    np.testing.assert_allclose(vel, steps @ ctl.est.J_last.T, rtol=1e-9, atol=1e-15)
    np.testing.assert_array_equal(ctl.planner.mu_prev, used)  # what the QP got
    assert np.max(np.linalg.norm(mu_raw, axis=1)) > 10 * np.max(np.linalg.norm(used, axis=1))
    assert np.all(np.linalg.norm(used, axis=1) <= 0.25 * np.linalg.norm(vel, axis=1) + 1e-12)
    assert np.all(np.abs(out.qd) <= np.array(cfg.robot.qd_max_rad_s) + 1e-12)
    lean.on_keypoints(KeypointFrame(0, (Keypoint("tool1", 1000.0, 512.0, 0.08),)), 0)
    lean.step(q, 0)
    out_lean = lean.step(q, 10_000_000)
    if kernel_path == "numpy":
        np.testing.assert_array_equal(lean.planner.mu_prev, used)
    else:  # the compiled posterior sums in another order: equal to rounding
        np.testing.assert_allclose(lean.planner.mu_prev, used, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(out_lean.qd, out.qd, rtol=0.0, atol=1e-12)
