"""Pinhole camera: projection and the point-feature interaction matrix (EQ3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lapctl.config.models import CameraConfig

Array = NDArray[np.float64]


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics [px]. Camera optical frame: z along the optical axis, x right, y down."""

    fx_px: float
    fy_px: float
    u0_px: float
    v0_px: float
    width_px: int
    height_px: int

    @classmethod
    def from_config(cls, cfg: CameraConfig) -> PinholeCamera:
        """Camera of a ``[camera]`` config table."""
        return cls(cfg.fx_px, cfg.fy_px, cfg.u0_px, cfg.v0_px, cfg.width_px, cfg.height_px)

    @property
    def f_px(self) -> float:
        """Mean focal length [px]."""
        return 0.5 * (self.fx_px + self.fy_px)

    def project(self, p_in_camera_m: Array) -> Array:
        """Pixel ``(u, v)`` of a point in ``camera`` [m], shape (2,) (or (N, 2) for (N, 3))."""
        p = np.asarray(p_in_camera_m, dtype=float)
        if p.ndim == 1:  # one point: the same numbers without the array machinery of stack
            z = float(p[2])
            return np.array([self.u0_px + self.fx_px * (float(p[0]) / z),
                             self.v0_px + self.fy_px * (float(p[1]) / z)])
        x = p[..., 0] / p[..., 2]
        y = p[..., 1] / p[..., 2]
        return np.stack([self.u0_px + self.fx_px * x, self.v0_px + self.fy_px * y], axis=-1)

    def backproject(self, s_px: Array, depth_m: float | Array) -> Array:
        """Point in ``camera`` [m] at depth ``depth_m`` along the ray of pixel ``s_px``."""
        s = np.asarray(s_px, dtype=float)
        d = np.asarray(depth_m, dtype=float)
        x = (s[..., 0] - self.u0_px) / self.fx_px
        y = (s[..., 1] - self.v0_px) / self.fy_px
        return np.stack([x * d, y * d, d * np.ones_like(x)], axis=-1)

    def interaction_matrix(self, s_px: Array, depth_m: float) -> Array:
        """``L_s`` in R^{2x6} [px per (m/s, rad/s)] of a fixed point seen at ``s_px`` (EQ3).

        Maps the camera twist ``[v; w]`` expressed in ``camera`` to the pixel velocity.
        """
        fx, fy = self.fx_px, self.fy_px
        uh = float(s_px[0]) - self.u0_px
        vh = float(s_px[1]) - self.v0_px
        d = float(depth_m)
        return np.array(
            [
                [-fx / d, 0.0, uh / d, uh * vh / fy, -(uh * uh) / fx - fx, fx * vh / fy],
                [0.0, -fy / d, vh / d, vh * vh / fy + fy, -uh * vh / fx, -fy * uh / fx],
            ]
        )
