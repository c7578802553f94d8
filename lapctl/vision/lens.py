"""The calibrated lens: distorted source pixels -> pixels of the controller's pinhole camera.

The daemon's ``[camera]`` is an ideal pinhole camera (``lapctl.camera.pinhole``); the real lens
distorts (an endoscope's barrel distortion is strong). :meth:`Lens.undistort` maps detections
from the distorted image into ``[camera]``'s pixels with ``cv2.undistortPointsIter`` run to
convergence: plain ``cv2.undistortPoints`` stops after 5 fixed-point iterations, which under a
strong barrel lens leaves several pixels of error at the periphery (measured in
tests/vision/test_lens.py against the exact forward model).

The undistorted field extends beyond ``[0, W] x [0, H]`` (a barrel lens squeezes a wider view
into the sensor): :meth:`Lens.field_bounds` gives its extent, which docs/wire.md's field must
contain (:func:`check_lens`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from lapctl.camera.pinhole import PinholeCamera
from lapctl.config.models import CameraConfig
from lapctl.exceptions import ConfigError
from lapctl.vision.config import LensConfig, UndistortConfig

Array = NDArray[np.float64]


def camera_matrix(fx: float, fy: float, u0: float, v0: float) -> Array:
    """The 3x3 intrinsic matrix [px]."""
    return np.array([[fx, 0.0, u0], [0.0, fy, v0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Lens:
    """``K`` (3, 3) and ``dist`` (k,) of the distorted source image; ``P`` (3, 3) the target
    pinhole camera (``[camera]``); ``size`` (W, H) of the source image [px]."""

    K: Array
    dist: Array
    P: Array
    size: tuple[int, int]
    max_iterations: int = 100
    epsilon: float = 1e-9

    @classmethod
    def from_config(cls, lens: LensConfig, camera: CameraConfig,
                    und: UndistortConfig | None = None) -> Lens:
        """The lens of the vision file, publishing into the daemon's ``[camera]``."""
        u = und or UndistortConfig()
        return cls(camera_matrix(lens.fx_px, lens.fy_px, lens.u0_px, lens.v0_px),
                   np.asarray(lens.distortion, dtype=float),
                   camera_matrix(camera.fx_px, camera.fy_px, camera.u0_px, camera.v0_px),
                   (lens.width_px, lens.height_px), u.max_iterations, u.epsilon)

    @property
    def pinhole(self) -> PinholeCamera:
        """``P`` as the controller's camera model (:mod:`lapctl.camera.pinhole`)."""
        P = self.P
        return PinholeCamera(float(P[0, 0]), float(P[1, 1]), float(P[0, 2]), float(P[1, 2]),
                             *self.size)

    @property
    def criteria(self) -> tuple[int, int, float]:
        """``cv2.TermCriteria`` of the iteration."""
        return (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, self.max_iterations,
                self.epsilon)

    def undistort(self, pts_px: Array) -> Array:
        """(N, 2) distorted source pixels -> (N, 2) pixels of the pinhole camera ``P``."""
        p = np.asarray(pts_px, dtype=np.float64).reshape(-1, 1, 2)
        if p.shape[0] == 0:
            return np.zeros((0, 2))
        out = cv2.undistortPointsIter(p, self.K, self.dist, np.eye(3), self.P, self.criteria)
        return np.asarray(out, dtype=float).reshape(-1, 2)

    def distort(self, pts_px: Array) -> Array:
        """The exact forward model: (N, 2) pinhole pixels of ``P`` -> distorted source pixels."""
        p = np.asarray(pts_px, dtype=np.float64).reshape(-1, 2)
        if p.shape[0] == 0:
            return np.zeros((0, 2))
        xy1 = self.pinhole.backproject(p, 1.0)
        out, _ = cv2.projectPoints(xy1, np.zeros(3), np.zeros(3), self.K, self.dist)
        return np.asarray(out, dtype=float).reshape(-1, 2)

    def project(self, p_in_camera_m: Array) -> Array:
        """(N, 3) points in ``camera`` [m] -> (N, 2) distorted source pixels."""
        p = np.asarray(p_in_camera_m, dtype=np.float64).reshape(-1, 3)
        out, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), self.K, self.dist)
        return np.asarray(out, dtype=float).reshape(-1, 2)

    def border(self, step_px: int = 8) -> Array:
        """(M, 2) pixels along the source image's border."""
        w, h = self.size
        xs = np.arange(0, w + 1, step_px, dtype=float)
        ys = np.arange(0, h + 1, step_px, dtype=float)
        return np.concatenate([
            np.c_[xs, np.zeros_like(xs)], np.c_[xs, np.full_like(xs, h)],
            np.c_[np.zeros_like(ys), ys], np.c_[np.full_like(ys, w), ys]])

    def field_bounds(self) -> tuple[float, float, float, float]:
        """``(u_min, v_min, u_max, v_max)`` of the undistorted image [px of ``P``]."""
        b = self.undistort(self.border())
        return (float(b[:, 0].min()), float(b[:, 1].min()), float(b[:, 0].max()),
                float(b[:, 1].max()))

    def inversion_error_px(self, step_px: int = 16) -> float:
        """Largest ``|distort(undistort(p)) - p|`` over a grid of the source image [px]: how far
        the iteration is from the exact inverse (large when the model folds over)."""
        w, h = self.size
        ys, xs = np.mgrid[0 : h + 1 : step_px, 0 : w + 1 : step_px]
        p = np.c_[xs.ravel(), ys.ravel()].astype(float)
        return float(np.max(np.abs(self.distort(self.undistort(p)) - p)))

    def undistort_maps(self) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """``cv2.remap`` maps that make the distorted source image from a pinhole image of ``P``
        of the same size: for each source pixel, where it lies in the pinhole image."""
        w, h = self.size
        ys, xs = np.mgrid[0:h, 0:w]
        p = np.c_[xs.ravel(), ys.ravel()].astype(np.float64)
        q = self.undistort(p).astype(np.float32)
        return q[:, 0].reshape(h, w), q[:, 1].reshape(h, w)


def check_lens(lens: Lens, field: tuple[float, float, float, float],
               tolerance_px: float = 0.01) -> None:
    """Refuse a lens the node cannot use: one whose model is not invertible over the image
    (the iteration misses the exact inverse by more than ``tolerance_px``), or whose undistorted
    field leaves ``field`` (``(u_min, v_min, u_max, v_max)``, what the daemon accepts)."""
    err = lens.inversion_error_px()
    if not err <= tolerance_px:
        raise ConfigError("lens: the distortion model is not invertible over the image",
                          [("lens.distortion", f"undistortion misses the exact inverse by "
                            f"{err:.3g} px (the radial model folds over inside the image): "
                            "recalibrate, or use fewer coefficients")])
    b = lens.field_bounds()
    if b[0] < field[0] or b[1] < field[1] or b[2] > field[2] or b[3] > field[3]:
        raise ConfigError("lens: the undistorted image does not fit the keypoint field",
                          [("lens", f"undistorted field u {b[0]:.0f}..{b[2]:.0f}, v {b[1]:.0f}.."
                            f"{b[3]:.0f} px exceeds the accepted u {field[0]:.0f}..{field[2]:.0f},"
                            f" v {field[1]:.0f}..{field[3]:.0f} px (docs/wire.md): give [camera] "
                            "a smaller focal length (a wider virtual camera)")])


__all__ = ["Lens", "camera_matrix", "check_lens"]
