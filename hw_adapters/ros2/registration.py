"""The PSM base in the ECM base from paired tip positions (for a ``lapctl calibrate`` step).

Pairs: the same tool tip seen in both frames at the same instants, ``p_psm`` from the PSM's
``measured_cp`` and ``p_base`` from the ECM side (the endoscope's stereo depth or a touched
fiducial, through the ECM's kinematics). The rigid fit (Kabsch / Umeyama without scale, SVD) is
``p_base ~ R p_psm + t``; its residual says how good the registration is (dvrk_camera_registration
reaches about 5-10 mm).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def fit_registration(p_psm: Array, p_base: Array) -> tuple[Array, float]:
    """``(T_psm_base_in_base (4, 4), rms residual [m])`` from points (K, 3), K >= 3, not all on
    one line; :class:`ValueError` otherwise."""
    a = np.asarray(p_psm, dtype=float)
    b = np.asarray(p_base, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape != b.shape or a.shape[0] < 3:
        raise ValueError(f"need two (K, 3) point sets with K >= 3, got {a.shape} and {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("non-finite point")
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    A, B = a - ca, b - cb
    sv = np.linalg.svd(A, compute_uv=False)
    if sv[1] < 1e-9 * max(sv[0], 1e-12):
        raise ValueError("the points lie on one line: the rotation about it is undetermined")
    U, _, Vt = np.linalg.svd(A.T @ B)
    d = 1.0 if np.linalg.det(Vt.T @ U.T) > 0 else -1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    t = cb - R @ ca
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    rms = float(np.sqrt(np.mean(np.sum((a @ R.T + t - b) ** 2, axis=1))))
    return T, rms


def matrix_to_rpy(R: Array) -> tuple[float, float, float]:
    """Roll, pitch, yaw [rad] with ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (lapctl's convention,
    :func:`lapctl.kinematics.transforms.rpy_to_matrix`)."""
    R = np.asarray(R, dtype=float)
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    if abs(R[2, 0]) < 1.0 - 1e-12:
        roll = math.atan2(R[2, 1], R[2, 2])
        yaw = math.atan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: roll folded into yaw
        roll = 0.0
        yaw = math.atan2(-R[0, 1], R[1, 1])
    return roll, pitch, yaw


def registration_toml(T: Array) -> str:
    """The ``registration_*`` lines of a ``[[adapter.options.psms]]`` table for ``T``."""
    xyz = ", ".join(f"{v:.6f}" for v in T[:3, 3])
    rpy = ", ".join(f"{v:.6f}" for v in matrix_to_rpy(T[:3, :3]))
    return f"registration_xyz_m = [{xyz}]\nregistration_rpy_rad = [{rpy}]\n"


__all__ = ["fit_registration", "matrix_to_rpy", "registration_toml"]
