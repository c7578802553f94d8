"""Ground truth of the residual learning: the plant's true residual and the oracle's prediction."""

from __future__ import annotations

import numpy as np
import pytest

from lapctl.config import LapctlConfig
from lapctl.sim.plant import SimPlant
from lapctl.sim.scenario import load_scenario_config
from tests.sim.helpers import make_scenario, still_tool

DT = 0.01
U = np.array([0.05, -0.04, 0.03, 0.05, -0.05, 0.04])


@pytest.fixture(scope="module")
def cfg() -> LapctlConfig:
    return load_scenario_config(make_scenario())


def _nominal_image_velocity(plant: SimPlant, u: np.ndarray) -> np.ndarray:
    """``J_s^nom u / f`` at the plant's reported joints and true tracked point [f-units/s]."""
    obs = plant.observe()
    assert obs.true_s_px is not None and obs.true_depth_m is not None
    _, J_r = plant.nominal_model.camera_jacobian(obs.q_rad)
    J = plant.nominal_model.image_jacobian(np.array(obs.true_s_px), obs.true_depth_m, J_r)
    return np.asarray(J @ u / plant.cfg.camera.f_px)


def test_no_disturbance_no_residual(cfg: LapctlConfig) -> None:
    plant = SimPlant(cfg, make_scenario(), seed=0)
    v = _nominal_image_velocity(plant, U)
    plant.step(U, DT)
    r = plant.last_true_residual
    # Only the linearization error of one 10 ms step is left: second order, < 1% of J u.
    assert np.linalg.norm(r) < 0.01 * np.linalg.norm(v)
    assert np.linalg.norm(v) > 0.05  # the command moves the image (f-units/s)


def test_friction_residual_numbers(cfg: LapctlConfig) -> None:
    # Every |u_j| is 0.03-0.05 rad/s. Coulomb 0 and viscous 0.2: the camera moves at 0.8 u, so
    # the residual is -0.2 J u.
    scn = make_scenario({"friction": {"coulomb_rad_s": 0.0, "viscous_ratio": 0.2}})
    plant = SimPlant(cfg, scn, seed=0)
    v = _nominal_image_velocity(plant, U)
    plant.step(U, DT)
    np.testing.assert_allclose(plant.last_true_residual, -0.2 * v, atol=0.01 * np.linalg.norm(v))


def test_dead_band_residual_numbers(cfg: LapctlConfig) -> None:
    # A dead band larger than every command: the camera stays, the residual is -J u exactly.
    scn = make_scenario({"friction": {"coulomb_rad_s": 0.06, "viscous_ratio": 0.0}})
    plant = SimPlant(cfg, scn, seed=0)
    v = _nominal_image_velocity(plant, U)
    plant.step(U, DT)
    np.testing.assert_allclose(plant.last_true_residual, -v, rtol=1e-9, atol=1e-12)


def test_cable_lag_residual_numbers(cfg: LapctlConfig) -> None:
    # First-order lag tau from rest: the mean velocity over dt is u (1 - tau/dt (1 - e^(-dt/tau))).
    tau = 0.05
    scn = make_scenario({"cable_elasticity": {"time_constant_s": tau}})
    plant = SimPlant(cfg, scn, seed=0)
    v = _nominal_image_velocity(plant, U)
    plant.step(U, DT)
    share = 1.0 - tau / DT * (1.0 - np.exp(-DT / tau))
    np.testing.assert_allclose(
        plant.last_true_residual, (share - 1.0) * v, atol=0.01 * np.linalg.norm(v)
    )


def test_instrument_motion_is_not_a_residual(cfg: LapctlConfig) -> None:
    # A tool moving at 20 mm/s and a camera at rest: the true residual is zero.
    tool = {
        "kind": "scripted", "id": "tool1", "speed_m_s": 0.02,
        "waypoints": [{"p_m": [0.0, 0.0, 0.08]}, {"p_m": [0.03, 0.0, 0.08]}],
    }
    plant = SimPlant(cfg, make_scenario(instruments=[tool]), seed=0)
    plant.step(np.zeros(6), DT)
    plant.step(np.zeros(6), DT)
    np.testing.assert_allclose(plant.last_true_residual, 0.0, atol=1e-12)


def test_oracle_matches_the_plant_step_by_step(cfg: LapctlConfig) -> None:
    # Every deterministic disturbance on, no noise: the oracle's prediction of three steps is
    # what the plant then does, with the lag state carried across steps.
    scn = make_scenario({
        "dh_perturbation": {"rel": 0.1}, "friction": {}, "cable_elasticity": {}, "payload": {},
    }, instruments=[still_tool()])
    plant = SimPlant(cfg, scn, seed=3)
    plant.step(0.5 * U, DT)  # a non-zero lag state to start from
    J_f = np.zeros((2, 6))
    cmds = np.array([U, 0.5 * U, -U])
    mu = plant.oracle_residual(J_f, cmds, DT)
    obs0 = plant.observe()
    s_prev = np.array(obs0.true_s_px)
    for i, u in enumerate(cmds):
        plant.step(u, DT)
        s = np.array(plant.observe().true_s_px)
        # With J_f = 0 the oracle's mu is the whole true image velocity [f-units/s].
        np.testing.assert_allclose(mu[i], (s - s_prev) / (cfg.camera.f_px * DT), atol=1e-9)
        s_prev = s


def test_oracle_residual_is_true_motion_minus_the_given_jacobian(cfg: LapctlConfig) -> None:
    scn = make_scenario({"friction": {"coulomb_rad_s": 0.0, "viscous_ratio": 0.2}})
    plant = SimPlant(cfg, scn, seed=0)
    J_f = np.arange(12, dtype=float).reshape(2, 6) * 1e-2
    a = plant.oracle_residual(J_f, U[None, :], DT)
    b = plant.oracle_residual(np.zeros((2, 6)), U[None, :], DT)
    np.testing.assert_allclose(a[0], b[0] - J_f @ U, atol=1e-15)


def test_hand_eye_error_and_depth_bias_sizes(cfg: LapctlConfig) -> None:
    scn = make_scenario({
        "hand_eye": {"rotation_deg": 3.0, "translation_m": 0.004}, "depth_bias": {"rel": 0.15},
    })
    plant = SimPlant(cfg, scn, seed=2)
    T_nom = plant.nominal_model.T_camera_in_flange
    T_true = plant.true_model.T_camera_in_flange
    E = np.linalg.inv(T_nom) @ T_true
    angle = np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)))
    assert angle == pytest.approx(3.0, abs=1e-9)
    assert np.linalg.norm(E[:3, 3]) == pytest.approx(0.004, abs=1e-12)
    obs = plant.observe()
    assert obs.keypoints is not None and obs.true_depth_m is not None
    assert obs.keypoints.points[0].depth_m == pytest.approx(1.15 * obs.true_depth_m)
    # Off by default: the shipped scenarios keep the calibrated camera and true depths.
    plain = SimPlant(cfg, make_scenario(), seed=2)
    np.testing.assert_array_equal(plain.true_model.T_camera_in_flange, T_nom)
