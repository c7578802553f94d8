"""The camera on the arm: ``T_camera_in_base(q)``, ``J_r`` and the image Jacobian ``J_s``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lapctl.camera.pinhole import PinholeCamera
from lapctl.config.models import LapctlConfig
from lapctl.kinematics.dh import DHArm
from lapctl.kinematics.transforms import make_transform, rpy_to_matrix

Array = NDArray[np.float64]


@dataclass(frozen=True)
class EyeInHand:
    """Arm, hand-eye transform ``T_camera_in_flange`` and pinhole camera together."""

    arm: DHArm
    T_camera_in_flange: Array
    camera: PinholeCamera

    @classmethod
    def from_config(cls, cfg: LapctlConfig, arm: DHArm | None = None) -> EyeInHand:
        """Model of a config; ``arm`` overrides the config's DH table (e.g. a perturbed twin)."""
        T = make_transform(
            rpy_to_matrix(cfg.camera.camera_in_flange_rpy_rad), cfg.camera.camera_in_flange_xyz_m
        )
        return cls(arm or DHArm.from_config(cfg.robot), T, PinholeCamera.from_config(cfg.camera))

    def camera_pose(self, q: Array) -> Array:
        """``T_camera_in_base(q)``, 4x4."""
        return self.arm.fk(q) @ self.T_camera_in_flange

    def camera_jacobian(self, q: Array) -> tuple[Array, Array]:
        """``(T_camera_in_base, J_r)``; ``J_r`` in R^{6xn} maps qd to the camera twist in ``camera``.

        ``J_r = blockdiag(R^T, R^T) J_b`` with ``J_b`` the geometric Jacobian in ``base`` (EQ1).
        """
        T, J_b = self.arm.fk_and_jacobian(q, self.T_camera_in_flange)
        Rt = T[:3, :3].T
        J_r = np.empty_like(J_b)
        J_r[:3] = Rt @ J_b[:3]
        J_r[3:] = Rt @ J_b[3:]
        return T, J_r

    def camera_jacobians(self, q: Array) -> tuple[Array, Array, Array]:
        """``(T_camera_in_base, J_b, J_r)``: :meth:`camera_jacobian` and the base-frame ``J_b``."""
        T, J_b = self.arm.fk_and_jacobian(q, self.T_camera_in_flange)
        Rt = T[:3, :3].T
        J_r = np.empty_like(J_b)
        J_r[:3] = Rt @ J_b[:3]
        J_r[3:] = Rt @ J_b[3:]
        return T, J_b, J_r

    def image_jacobian(self, s_px: Array, depth_m: float, J_r: Array) -> Array:
        """``J_s = L_s J_r`` in R^{2xn} [px/rad] of a fixed point seen at ``s_px`` (EQ4)."""
        return self.camera.interaction_matrix(s_px, depth_m) @ J_r

    def project_base_point(self, q: Array, p_in_base_m: Array) -> tuple[Array, float]:
        """Pixel of a point given in ``base`` and its depth in ``camera`` [m]."""
        T = self.camera_pose(q)
        p_cam = T[:3, :3].T @ (np.asarray(p_in_base_m, dtype=float) - T[:3, 3])
        return self.camera.project(p_cam), float(p_cam[2])
