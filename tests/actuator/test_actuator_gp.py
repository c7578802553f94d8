"""The actuator's residual GP against scikit-learn's GP with the same kernel (issue 27)."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

from lapctl.gp.actuator import ActuatorModel, ActuatorParams, static_map
from lapctl.gp.actuator_gp import JointResidualGP, fit_actuator_gp, joint_lml
from lapctl.sim.scenario import load_scenario, load_scenario_config

SF2, LS, SN2 = 4e-6, (0.03, 0.05), 2.5e-5


def _residual(Z: np.ndarray) -> np.ndarray:
    """A smooth residual of the executed velocity [rad/s]: an asymmetric gain and a bump."""
    u, x = Z[..., 0], Z[..., 1]
    return 0.08 * np.maximum(-u, 0.0) + 0.002 * np.exp(-((u - 0.02) / 0.01) ** 2) - 0.01 * x


def _data(rng: np.random.Generator, n: int, N: int, noise: float) -> tuple[np.ndarray, np.ndarray]:
    Z = rng.uniform(-0.06, 0.06, (n, N, 2))
    return Z, _residual(Z) + rng.normal(0.0, noise, (n, N))


def _sk(kernel_values: tuple[float, tuple[float, float], float], Z: np.ndarray,
        y: np.ndarray) -> GaussianProcessRegressor:
    sf2, ls, sn2 = kernel_values
    k = ConstantKernel(sf2, "fixed") * RBF(np.array(ls), "fixed")
    return GaussianProcessRegressor(k, alpha=sn2, optimizer=None).fit(Z, y)


def test_posterior_equals_scikit_learn() -> None:
    rng = np.random.default_rng(0)
    Z, y = _data(rng, 6, 30, 0.005)
    gp = JointResidualGP(6, 30, SF2, LS, SN2)
    for k in range(30):
        gp.add(Z[:, k], y[:, k])
    gp.refactor(lambda Zs: np.zeros(Zs.shape[:2]))  # the targets as they are
    Zq = rng.uniform(-0.08, 0.08, (6, 10, 2))
    mean, var = gp.predict(Zq)
    for j in range(6):
        m_sk, s_sk = _sk((SF2, LS, SN2), Z[j], y[j]).predict(Zq[j], return_std=True)
        assert np.allclose(mean[j], m_sk, rtol=0, atol=1e-9 * max(1.0, np.abs(m_sk).max()))
        assert np.allclose(var[j], s_sk**2, rtol=1e-9, atol=1e-15)


def test_the_window_slides_and_targets_follow_the_model() -> None:
    rng = np.random.default_rng(1)
    Z, y = _data(rng, 2, 50, 0.005)
    gp = JointResidualGP(2, 20, SF2, LS, SN2)
    for k in range(50):
        gp.add(Z[:, k], y[:, k])
    offset = 0.003
    gp.refactor(lambda Zs: np.full(Zs.shape[:2], offset))
    Zq = rng.uniform(-0.05, 0.05, (2, 5, 2))
    mean, _ = gp.predict(Zq)
    keep = np.r_[40:50, 30:40]  # the ring's last 20, in slot order
    for j in range(2):
        m_sk = _sk((SF2, LS, SN2), Z[j, keep], y[j, keep] - offset).predict(Zq[j])
        assert np.allclose(mean[j], m_sk, atol=1e-12)


def test_log_marginal_likelihood_equals_scikit_learn() -> None:
    rng = np.random.default_rng(2)
    Z, y = _data(rng, 1, 80, 0.005)
    k = ConstantKernel(SF2) * RBF(np.array(LS)) + WhiteKernel(SN2)
    sk = GaussianProcessRegressor(k, alpha=0.0, optimizer=None).fit(Z[0], y[0])
    assert joint_lml(Z[0], y[0], SF2, LS, SN2) == pytest.approx(
        sk.log_marginal_likelihood(sk.kernel_.theta), rel=1e-10)


def test_marginal_likelihood_choice_equals_scikit_learns_optimum() -> None:
    """The fit's values reach scikit-learn's maximum of the same likelihood (its optimizer,
    restarts) and its kernel choice is the squared exponential on structured residuals."""
    rng = np.random.default_rng(3)
    Z, y = _data(rng, 1, 120, 0.003)
    fit = fit_actuator_gp([Z[0]], [y[0]])
    assert fit.kernel == "squared_exponential"
    k = (ConstantKernel(1e-5, (1e-12, 1.0)) * RBF(np.array([0.02, 0.02]), (1e-4, 10.0))
         + WhiteKernel(1e-5, (1e-12, 1.0)))
    sk = GaussianProcessRegressor(k, n_restarts_optimizer=5, random_state=0).fit(Z[0], y[0])
    lml_sk = sk.log_marginal_likelihood_value_
    lml_ours = joint_lml(Z[0], y[0], fit.signal_variance, fit.length_scales_rad_s,
                         fit.noise_variance)
    assert lml_ours == pytest.approx(fit.lml["squared_exponential"], rel=1e-12)
    assert lml_ours >= lml_sk - 1e-3 * abs(lml_sk)
    assert lml_ours <= lml_sk + 1e-3 * abs(lml_sk)  # the same optimum, not a better objective
    params = sk.kernel_.get_params()
    assert fit.noise_variance == pytest.approx(params["k2__noise_level"], rel=0.1)
    assert fit.signal_variance == pytest.approx(params["k1__k1__constant_value"], rel=0.3)


def test_noise_alone_chooses_no_gp() -> None:
    rng = np.random.default_rng(4)
    Z = rng.uniform(-0.06, 0.06, (3, 100, 2))
    y = rng.normal(0.0, 0.005, (3, 100))
    fit = fit_actuator_gp(list(Z), list(y))
    assert fit.kernel == "none"
    assert fit.noise_variance == pytest.approx(np.mean(y**2), rel=1e-12)


def test_gp_learns_what_the_physical_model_cannot() -> None:
    """A synthetic joint whose gain differs by direction (0.9 forward, 0.7 back): the structure's
    single gain leaves a residual, which the GP (values fitted on a calibration run) takes up."""
    scn = load_scenario("paper-sim")
    cfg = load_scenario_config(scn)
    dt, n = 0.01, cfg.robot.n_joints
    true = ActuatorParams.from_physical(np.full(n, 0.05), np.full(n, 0.9), np.full(n, 0.005), dt)
    rng = np.random.default_rng(5)

    def plant_run(model: ActuatorModel, U: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = np.zeros(n)
        q = np.zeros(n)
        prev = np.zeros(n)
        pred, truth, state = np.zeros_like(U), np.zeros_like(U), np.zeros_like(U)
        w = (1 - true.a) / -np.log(true.a)
        for k, u in enumerate(U):
            qd = x + rng.normal(0.0, 0.002, n)
            model.update(q, qd, prev, dt)
            f = static_map(u, true.gain, true.dead_band_rad_s)
            f = np.where(u < 0.0, f * (0.7 / 0.9), f)
            m = w * x + (1 - w) * f
            pred[k], truth[k] = model.predict(u[None, :])[0][0], m
            state[k] = model.state
            q = q + m * dt
            x = true.a * x + (1 - true.a) * f
            prev = u
        return pred, truth, state

    K = 3000
    U = np.zeros((K, n))
    for j in range(n):
        U[:, j] = 0.05 * np.sin(2 * np.pi * (0.3 + 0.1 * j) * np.arange(K) * dt + j)
    # Calibration: the physical model alone, then the residual samples' likelihood.
    cal = ActuatorModel(cfg.actuator.model_copy(update={"gp_kernel": "none"}), cfg.robot, dt)
    pred, truth, state = plant_run(cal, U)
    Zs = [np.stack([U[1500:, j], state[1500:, j]], 1)[::30] for j in range(n)]
    ys = [(truth[1500:, j] - pred[1500:, j])[::30] for j in range(n)]
    fit = fit_actuator_gp(Zs, ys)
    assert fit.kernel == "squared_exponential"
    shares = {}
    for kernel in ("none", "squared_exponential"):
        acfg = cfg.actuator.model_copy(update={**fit.config_update(), "gp_kernel": kernel})
        model = ActuatorModel(acfg, cfg.robot, dt)
        pred, truth, _ = plant_run(model, U)
        r, rh = truth[1500:] - U[1500:], pred[1500:] - U[1500:]
        shares[kernel] = 1.0 - float(np.sum((r - rh) ** 2) / np.sum(r**2))
    assert shares["squared_exponential"] > shares["none"] + 0.02, shares
