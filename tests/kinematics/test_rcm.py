"""RCM model: lateral error and insertion, their Jacobians against central finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from lapctl.config import LapctlConfig
from lapctl.kinematics.dh import DHArm
from lapctl.kinematics.rcm import RcmModel, hand_eye, plane_basis, trocar_at_pose
from lapctl.kinematics.transforms import make_transform, rpy_to_matrix


def _fd(model: RcmModel, q: np.ndarray, h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    n = q.shape[0]
    J = np.zeros((3, n))
    Jd = np.zeros(n)
    for j in range(n):
        dq = np.zeros(n)
        dq[j] = h
        e1, d1 = model.error(q + dq)
        e0, d0 = model.error(q - dq)
        J[:, j] = (e1 - e0) / (2 * h)
        Jd[j] = (d1 - d0) / (2 * h)
    return J, Jd


@pytest.mark.parametrize("seed", range(5))
def test_jacobians_match_finite_differences(cfg: LapctlConfig, seed: int) -> None:
    rng = np.random.default_rng(seed)
    base = RcmModel.from_config(cfg)
    # An angled scope (shaft axis not the optical axis) and a trocar off the shaft.
    axis = rng.normal(0.0, 0.3, 3) + np.array([0.0, 0.0, 1.0])
    model = RcmModel.create(base.arm, base.T_camera_in_flange,
                            base.p_trocar_in_base_m + rng.normal(0.0, 0.01, 3), axis)
    q = np.asarray(cfg.robot.q_home_rad) + rng.uniform(-0.4, 0.4, cfg.robot.n_joints)
    st = model.state(q)
    J, Jd = _fd(model, q)
    assert np.max(np.abs(st.J_lateral - J)) <= 1e-7 * np.max(np.abs(J))
    assert np.max(np.abs(st.J_insertion - Jd)) <= 1e-7 * np.max(np.abs(Jd))
    e, d = model.error(q)
    np.testing.assert_allclose(st.lateral_m, e, atol=1e-15)
    assert st.insertion_m == pytest.approx(d, abs=1e-15)


def test_prismatic_modified_dh_jacobian_matches_finite_differences() -> None:
    # A dVRK-ECM-like chain: modified DH, an insertion joint (the RCM is the base origin).
    h = np.pi / 2
    arm = DHArm(a_m=np.zeros(4), d_m=np.array([0.0, 0.0, -0.3822, 0.3829]),
                alpha_rad=np.array([h, -h, h, 0.0]), theta_offset_rad=np.array([h, -h, 0.0, 0.0]),
                prismatic=np.array([False, False, True, False]), convention="modified")
    T = make_transform(rpy_to_matrix([0.0, 0.0, -h]), [0.0, 0.0, 0.0])
    model = RcmModel.create(arm, T, [0.003, -0.002, 0.001])
    q = np.array([0.2, -0.1, 0.12, 0.3])
    st = model.state(q)
    J, Jd = _fd(model, q)
    np.testing.assert_allclose(st.J_lateral, J, atol=1e-8)
    np.testing.assert_allclose(st.J_insertion, Jd, atol=1e-8)
    # With the trocar at the base origin, the ECM's joints never move the shaft off it.
    at_rcm = model.with_trocar([0.0, 0.0, 0.0])
    for qq in np.random.default_rng(0).uniform([-1, -0.7, 0.02, -1.5], [1, 1.1, 0.25, 1.5], (20, 4)):
        e, d = at_rcm.error(qq)
        assert np.linalg.norm(e) < 1e-12
        assert d == pytest.approx(qq[2] - 0.3822 + 0.3829, abs=1e-12)


def test_error_is_the_distance_to_the_shaft_line(cfg: LapctlConfig) -> None:
    arm = DHArm.from_config(cfg.robot)
    T = hand_eye(cfg)
    q = np.asarray(cfg.robot.q_home_rad)
    p_on = trocar_at_pose(arm, T, q, 0.10)
    model = RcmModel.create(arm, T, p_on)
    e, d = model.error(q)
    assert np.linalg.norm(e) < 1e-12 and d == pytest.approx(0.10, abs=1e-12)
    p_c, z = model.shaft_line(q)
    side = np.cross(z, [1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)
    e2, d2 = model.with_trocar(p_on + 0.002 * side + 0.03 * z).error(q)
    np.testing.assert_allclose(e2, 0.002 * side, atol=1e-12)
    assert d2 == pytest.approx(0.07, abs=1e-12)
    assert p_c == pytest.approx(p_on + 0.10 * z)


def test_plane_basis_is_orthonormal_and_normal_to_the_axis() -> None:
    for a in ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.3, -0.4, 0.2]):
        ax = np.asarray(a) / np.linalg.norm(a)
        B = plane_basis(ax)
        np.testing.assert_allclose(B.T @ B, np.eye(2), atol=1e-12)
        np.testing.assert_allclose(ax @ B, 0.0, atol=1e-12)
    np.testing.assert_allclose(plane_basis(np.array([0.0, 0.0, 1.0])), np.eye(3)[:, :2])


def _ecm_like() -> RcmModel:
    h = np.pi / 2
    arm = DHArm(a_m=np.zeros(4), d_m=np.array([0.0, 0.0, -0.3822, 0.3829]),
                alpha_rad=np.array([h, -h, h, 0.0]), theta_offset_rad=np.array([h, -h, 0.0, 0.0]),
                prismatic=np.array([False, False, True, False]), convention="modified")
    return RcmModel.create(arm, make_transform(rpy_to_matrix([0.0, 0.0, -h]), [0.0, 0.0, 0.0]),
                           [0.003, -0.002, 0.001])


@pytest.mark.parametrize("arm", ["ur5e", "ur5e-angled", "ecm"])
def test_the_remainder_bound_holds_against_the_exact_error(cfg: LapctlConfig, arm: str) -> None:
    """|e(q + dq) - e(q) - J_e dq| <= remainder_bound_m on random poses and steps from tiny to
    0.3 rad (the safety filter skips its forward kinematics on this bound). It is loose (a
    norm bound: about 200x the true remainder on the UR5e) but small where the filter uses it:
    a command of
    0.1 rad/s summed over the joints, held 50 ms (|dq|_1 = 5 mrad), is bounded within 0.2 mm of
    the 2 mm limit."""
    rng = np.random.default_rng(15)
    if arm == "ecm":
        model = _ecm_like()
        lo, hi = np.array([-1.0, -0.7, 0.03, -1.5]), np.array([1.0, 1.1, 0.22, 1.5])
    else:
        base = RcmModel.from_config(cfg)
        axis = np.array([0.0, 0.0, 1.0]) if arm == "ur5e" else np.array([0.0, 0.5, 1.0])
        model = RcmModel.create(base.arm, base.T_camera_in_flange, base.p_trocar_in_base_m, axis)
        lo = np.asarray(cfg.robot.q_min_rad) * 0.5
        hi = np.asarray(cfg.robot.q_max_rad) * 0.5
    for k in range(400):
        q = rng.uniform(lo, hi)
        scale = 10.0 ** rng.uniform(-4.0, np.log10(0.3))
        dq = rng.normal(0.0, 1.0, q.size)
        dq *= scale / np.sum(np.abs(dq))
        st = model.state(q)
        e1, _ = model.error(q + dq)
        rem = float(np.linalg.norm(e1 - st.lateral_m - st.J_lateral @ dq))
        w = float(np.hypot(st.error_m, st.insertion_m))
        bound = model.remainder_bound_m(q, dq, w)
        assert rem <= bound * (1.0 + 1e-9) + 1e-15, (k, q, dq, rem, bound)
    q = 0.5 * (lo + hi)
    dq = np.full(q.size, 0.005 / q.size)
    assert model.remainder_bound_m(q, dq, 0.1) < 2e-4
