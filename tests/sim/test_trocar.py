"""The simulated trocar: the port on the true shaft, the body wall's push, the reported error."""

from __future__ import annotations

import numpy as np
import pytest

from lapctl.config import LapctlConfig
from lapctl.sim.plant import SimPlant
from lapctl.sim.scenario import BodyWall
from lapctl.sim.trocar import BodyWallModel
from tests.sim.helpers import make_scenario

DT = 0.01
# A sideways swing of the wrist: it levers the shaft about the wrist, not the trocar.
SWING = np.array([0.0, 0.0, 0.0, 0.0, 0.15, 0.0])


def _swing(cfg: LapctlConfig, disturbances: dict, steps: int = 30) -> SimPlant:
    plant = SimPlant(cfg, make_scenario(disturbances), seed=1)
    for _ in range(steps):
        plant.step(SWING, DT)
    return plant


def test_port_starts_on_the_true_shaft_at_the_configured_insertion(cfg: LapctlConfig) -> None:
    plant = SimPlant(cfg, make_scenario({"dh_perturbation": {"rel": 0.1}, "payload": {}}), seed=3)
    o = plant.observe()
    assert o.rcm_error_m < 1e-12
    assert o.rcm_insertion_m == pytest.approx(0.10, abs=1e-9)


def test_lever_without_wall_is_kinematic_and_the_wall_pushes_back(cfg: LapctlConfig) -> None:
    rigid = _swing(cfg, {})
    e_rigid = rigid.observe().rcm_error_m
    # 0.15 rad/s for 0.3 s at the wrist with the trocar 0.45 m from it: about 20 mm of lever.
    assert 0.005 < e_rigid < 0.05
    np.testing.assert_allclose(rigid.q_rad, rigid.q_motor_rad)
    soft = _swing(cfg, {"body_wall": {"stiffness_n_per_m": 500.0, "compliance_rad_per_nm": 0.003}})
    o = soft.observe()
    assert 0.0 < o.rcm_error_m < e_rigid  # the wall pushed the shaft partway back
    deflection = soft.q_rad - soft.q_motor_rad
    assert np.linalg.norm(deflection) > 1e-4
    # Quasi-static balance: the deflection is the joint compliance times the wall's torque.
    wall = BodyWall(stiffness_n_per_m=500.0, compliance_rad_per_nm=0.003)
    model = BodyWallModel(soft.true_rcm, wall)
    np.testing.assert_allclose(model.deflection(soft.q_motor_rad), deflection, atol=1e-12)
    st = soft.true_rcm.state(soft.q_rad)
    _, J_b = soft.true_rcm.arm.fk_and_jacobian(soft.q_rad, soft.true_rcm.T_camera_in_flange)
    r = -st.insertion_m * st.axis
    J_p = J_b[:3] + np.cross(J_b[3:].T, r).T  # J_v - [r]x J_w
    tau = J_p.T @ (wall.stiffness_n_per_m * st.lateral_m)
    # Linearized equilibrium: exact to first order in the deflection.
    assert np.linalg.norm(deflection - wall.compliance_rad_per_nm * tau) < 0.05 * np.linalg.norm(deflection)


def test_a_stiffer_wall_leaves_a_smaller_error(cfg: LapctlConfig) -> None:
    errs = [
        _swing(cfg, {"body_wall": {"stiffness_n_per_m": k}}).observe().rcm_error_m
        for k in (100.0, 500.0, 2000.0)
    ]
    assert errs[0] > errs[1] > errs[2] > 0.0
