"""EyeInHand: camera pose, the camera-frame Jacobian ``J_r`` (docs/method.md section 2) and the image
Jacobian ``J_s = L_s J_r`` (EQ4) against finite differences of projecting a fixed 3-D point."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from lapctl.camera import EyeInHand
from lapctl.config import LapctlConfig
from lapctl.kinematics import DHArm, make_transform, rot_x, rot_y, rotation_log

H_FD = 1e-6  # joint step [rad]


def _poses(cfg: LapctlConfig, q_home: np.ndarray, k: int, seed: int) -> list[np.ndarray]:
    """The home pose and ``k`` random poses within 0.4 rad of it (the scope stays useful)."""
    rng = np.random.default_rng(seed)
    return [q_home] + [q_home + rng.uniform(-0.4, 0.4, q_home.shape) for _ in range(k)]


def _camera_twist_fd(eye: EyeInHand, q: np.ndarray) -> np.ndarray:
    """Central differences of the camera twist, expressed in ``camera``, (6, n)."""
    R = eye.camera_pose(q)[:3, :3]
    n = q.shape[0]
    J = np.zeros((6, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = H_FD
        Tp, Tm = eye.camera_pose(q + e), eye.camera_pose(q - e)
        v_base = (Tp[:3, 3] - Tm[:3, 3]) / (2 * H_FD)
        w_base = rotation_log(Tp[:3, :3] @ Tm[:3, :3].T) / (2 * H_FD)
        J[:3, j] = R.T @ v_base
        J[3:, j] = R.T @ w_base
    return J


def test_camera_pose_is_flange_times_hand_eye(eye: EyeInHand, q_home: np.ndarray) -> None:
    T_flange = eye.arm.fk(q_home)
    T_cam = eye.camera_pose(q_home)
    # Default hand-eye: 0.35 m along the flange z, no rotation.
    np.testing.assert_allclose(T_cam[:3, 3], T_flange[:3, 3] + 0.35 * T_flange[:3, 2], atol=1e-14)
    np.testing.assert_allclose(T_cam[:3, :3], T_flange[:3, :3], atol=1e-15)
    # At home the scope looks straight down (optical axis = base -z).
    np.testing.assert_allclose(T_cam[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)
    T, _ = eye.camera_jacobian(q_home)
    np.testing.assert_allclose(T, T_cam, atol=1e-15)


def test_from_config_with_rotated_hand_eye_and_arm_override(cfg: LapctlConfig) -> None:
    cam_cfg = cfg.camera.model_copy(update={"camera_in_flange_rpy_rad": [0.1, -0.2, 0.3],
                                            "camera_in_flange_xyz_m": [0.01, 0.02, 0.3]})
    c2 = cfg.model_copy(update={"camera": cam_cfg})
    twin = DHArm.from_config(cfg.robot).perturbed(0.02, np.random.default_rng(0))
    eye = EyeInHand.from_config(c2, arm=twin)
    assert eye.arm is twin
    R = Rotation.from_euler("xyz", [0.1, -0.2, 0.3]).as_matrix()
    np.testing.assert_allclose(eye.T_camera_in_flange[:3, :3], R, atol=1e-14)
    np.testing.assert_allclose(eye.T_camera_in_flange[:3, 3], [0.01, 0.02, 0.3], atol=0)


def test_camera_jacobian_matches_finite_differences_of_camera_twist(
    cfg: LapctlConfig, eye: EyeInHand, q_home: np.ndarray
) -> None:
    # Also with a rotated hand-eye transform, where R_camera != R_flange.
    T_he = make_transform(rot_x(0.4) @ rot_y(-0.3), [0.02, -0.01, 0.35])
    rotated = EyeInHand(eye.arm, T_he, eye.camera)
    for model in (eye, rotated):
        for q in _poses(cfg, q_home, 5, seed=20):
            T, J_r = model.camera_jacobian(q)
            assert J_r.shape == (6, 6)
            np.testing.assert_allclose(J_r, _camera_twist_fd(model, q), atol=1e-6, rtol=0)
            # J_r = blockdiag(R^T, R^T) J_b with J_b the base-frame Jacobian of the camera origin.
            J_b = model.arm.jacobian(q, model.T_camera_in_flange)
            R = T[:3, :3]
            np.testing.assert_allclose(J_r[:3], R.T @ J_b[:3], atol=1e-14)
            np.testing.assert_allclose(J_r[3:], R.T @ J_b[3:], atol=1e-14)


def test_image_jacobian_matches_projection_of_fixed_point(
    cfg: LapctlConfig, eye: EyeInHand, q_home: np.ndarray
) -> None:
    # The classic frame-bug test (docs/method.md section 2): fix 3-D points in view, move one joint by
    # +-h, re-project, compare with J_s = L_s(s, d) J_r(q).
    T_he = make_transform(rot_x(0.25), [0.0, 0.01, 0.35])
    rotated = EyeInHand(eye.arm, T_he, eye.camera)
    cam = eye.camera
    pixels = [(640.0, 512.0), (200.0, 150.0), (1100.0, 300.0), (400.0, 900.0), (1000.0, 800.0)]
    depths = [0.08, 0.05, 0.12, 0.03, 0.1]
    worst_rel = 0.0
    for model in (eye, rotated):
        for q in _poses(cfg, q_home, 4, seed=21):
            T, J_r = model.camera_jacobian(q)
            for s_px, d in zip(pixels, depths, strict=True):
                p_base = T[:3, :3] @ cam.backproject(np.array(s_px), d) + T[:3, 3]
                s0, d0 = model.project_base_point(q, p_base)
                np.testing.assert_allclose(s0, s_px, atol=1e-9)
                assert abs(d0 - d) < 1e-12
                J_s = model.image_jacobian(s0, d0, J_r)
                assert J_s.shape == (2, 6)
                J_fd = np.zeros((2, 6))
                for j in range(6):
                    e = np.zeros(6)
                    e[j] = H_FD
                    sp, _ = model.project_base_point(q + e, p_base)
                    sm, _ = model.project_base_point(q - e, p_base)
                    J_fd[:, j] = (sp - sm) / (2 * H_FD)
                scale = np.abs(J_fd).max()
                rel = np.abs(J_s - J_fd).max() / scale
                worst_rel = max(worst_rel, rel)
                assert rel < 1e-6, (J_s, J_fd)
                # The wrong frame (the base-frame twist fed to L_s) is far off: the test bites.
                J_b = model.arm.jacobian(q, model.T_camera_in_flange)
                wrong = model.camera.interaction_matrix(s0, d0) @ J_b
                assert np.abs(wrong - J_fd).max() > 0.1 * scale
    assert worst_rel < 1e-6


def test_project_base_point_depth_and_behind_camera(eye: EyeInHand, q_home: np.ndarray) -> None:
    T = eye.camera_pose(q_home)
    # A point 0.1 m in front of the lens on the optical axis lands on the principal point.
    p = T[:3, 3] + 0.1 * T[:3, 2]
    s, d = eye.project_base_point(q_home, p)
    np.testing.assert_allclose(s, [640.0, 512.0], atol=1e-9)
    assert abs(d - 0.1) < 1e-12
    # Behind the camera the depth is negative (callers must reject it).
    _, d_back = eye.project_base_point(q_home, T[:3, 3] - 0.1 * T[:3, 2])
    assert abs(d_back + 0.1) < 1e-12
