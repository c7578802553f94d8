"""Rendered calibration views with a known truth: a target seen through a known lens.

:class:`ViewRenderer` draws the board's image where each pixel's ray meets the board plane: the
pixel is undistorted (``cv2.undistortPointsIter`` to 1e-12 on a 4 px grid, a bicubic spline between:
within 1e-3 px of the exact inverse), intersected with the plane, and the board's texture sampled
there at about one texel per pixel (bilinear: an antialiased edge), then a little optical blur
and seeded sensor noise. The truth is ``cv2.projectPoints`` of the board's corners through the same
``K`` and ``dist`` (:meth:`ViewRenderer.corners_px`). Deterministic per seed.

:func:`camera_views` and :func:`hand_eye_stations` give the view sets the docs recommend (and the
degenerate ones the commands refuse); the tests and ``scripts/bench_calibration.py`` use them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import RectBivariateSpline

from lapctl.kinematics.transforms import invert_transform, make_transform, rpy_to_matrix
from lapctl.vision.calibration import Board

Array = NDArray[np.float64]
Image = NDArray[Any]
_STEP_PX = 4

#: The truth of the rendered views: the simulated endoscope's lens (``lapctl:vision/sim.toml``'s
#: ``[lens]``: f 1050 px, 1280 x 1024, k1 -0.38, k2 0.16, k3 -0.03) and a generic
#: ``camera_in_flange`` (not a config's round one).
SIM_K = np.array([[1050.0, 0.0, 640.0], [0.0, 1050.0, 512.0], [0.0, 0.0, 1.0]])
SIM_DIST = np.array([-0.38, 0.16, 0.0, 0.0, -0.03])
SIM_SIZE = (1280, 1024)
CAMERA_IN_FLANGE = make_transform(rpy_to_matrix([0.05, -0.03, 1.2]), [0.012, -0.008, 0.35])


def model_error_px(K: Array, dist: Array, radius_px: float = 680.0) -> float:
    """Largest distance between the estimated (``K``, ``dist``) and the true lens's
    (:data:`SIM_K`, :data:`SIM_DIST`) images of the same rays, over the rays the true lens puts
    within ``radius_px`` of the image centre (where the views' corners reach: beyond, the
    model extrapolates) [px]. The principal point's error is in it."""
    w, h = SIM_SIZE
    ys, xs = np.mgrid[0 : h + 1 : 16, 0 : w + 1 : 16]
    px = np.c_[xs.ravel(), ys.ravel()].astype(float)
    px = px[np.hypot(px[:, 0] - SIM_K[0, 2], px[:, 1] - SIM_K[1, 2]) <= radius_px]
    rays = cv2.undistortPointsIter(px.reshape(-1, 1, 2), SIM_K, SIM_DIST, np.eye(3), np.eye(3),
                                   (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12))
    est, _ = cv2.projectPoints(np.c_[rays.reshape(-1, 2), np.ones(len(px))], np.zeros(3),
                               np.zeros(3), K, dist)
    return float(np.max(np.hypot(*(est.reshape(-1, 2) - px).T)))


def rotation_about(axis: Array, angle_rad: float) -> Array:
    """3x3 rotation by ``angle_rad`` about ``axis``."""
    a = np.asarray(axis, float)
    R, _ = cv2.Rodrigues(a / np.linalg.norm(a) * angle_rad)
    return np.asarray(R, float)


@dataclass
class ViewRenderer:
    """A ``target`` seen through ``K`` (3, 3), ``dist`` (k,) at image ``size`` (W, H): gray
    ``background`` level, Gaussian ``blur_px`` (sigma), sensor ``noise`` (sigma, gray levels)."""

    K: Array
    dist: Array
    size: tuple[int, int]
    target: Board
    background: float = 90.0
    blur_px: float = 0.7
    noise: float = 2.0

    def __post_init__(self) -> None:
        w, h = self.size
        xs = np.arange(0, w + 2 * _STEP_PX, _STEP_PX, dtype=float)
        ys = np.arange(0, h + 2 * _STEP_PX, _STEP_PX, dtype=float)
        gx, gy = np.meshgrid(xs, ys)
        p = np.c_[gx.ravel(), gy.ravel()].reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
        n = cv2.undistortPointsIter(p, self.K, self.dist, np.eye(3), np.eye(3), crit)
        n = np.asarray(n, float).reshape(len(ys), len(xs), 2)
        # A bicubic spline in float64 (cv2.remap would quantize the position to 1/32 of a grid
        # cell: 0.12 px here).
        qx, qy = np.arange(w, dtype=float), np.arange(h, dtype=float)
        self._x = RectBivariateSpline(ys, xs, n[..., 0])(qy, qx).astype(np.float32)
        self._y = RectBivariateSpline(ys, xs, n[..., 1])(qy, qx).astype(np.float32)

    def render(self, T_target_in_camera: Array, seed: int = 0) -> Image:
        """The distorted BGR image (H, W, 3) uint8 of the board at ``T_target_in_camera``."""
        T = np.asarray(T_target_in_camera, float)
        R, t = T[:3, :3], T[:3, 3]
        nrm = R[:, 2]
        den = nrm[0] * self._x + nrm[1] * self._y + nrm[2]
        s = np.where(np.abs(den) > 1e-9, float(nrm @ t) / den, -1.0).astype(np.float32)
        # Board coordinates of the ray's hit: R^T (s d - t).
        px = s * self._x - t[0]
        py = s * self._y - t[1]
        pz = s - t[2]
        bx = R[0, 0] * px + R[1, 0] * py + R[2, 0] * pz
        by = R[0, 1] * px + R[1, 1] * py + R[2, 1] * pz
        # About one texel per pixel at the board's centre: bilinear sampling is then an
        # antialiasing filter, not a point sample of a far finer pattern.
        scale = float(self.K[0, 0]) * self.target.square_m / max(float(t[2]), 1e-3)
        pps = int(np.clip(round(scale), 8, 400))
        tex, margin = self.target.texture(pps)
        u = (bx * (pps / self.target.square_m) + (margin - 0.5)).astype(np.float32)
        v = (by * (pps / self.target.square_m) + (margin - 0.5)).astype(np.float32)
        behind = s <= 0
        u[behind] = -1e6
        img = cv2.remap(tex.astype(np.float32) * 0.8 + 30.0, u, v, cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=self.background)
        w, h = self.size
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / float((w / 2) ** 2 + (h / 2) ** 2)
        img = img * (1.0 - 0.35 * r2)  # vignette: an endoscope's light falls off
        if self.blur_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.blur_px)
        rng = np.random.default_rng(seed)
        img = img + rng.normal(0.0, self.noise, img.shape).astype(np.float32)
        g = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        return np.asarray(cv2.cvtColor(g, cv2.COLOR_GRAY2BGR))

    def corners_px(self, T_target_in_camera: Array) -> Array:
        """(N, 2) the truth: the board's corners through ``K``, ``dist``."""
        T = np.asarray(T_target_in_camera, float)
        out, _ = cv2.projectPoints(self.target.corners_m(), cv2.Rodrigues(T[:3, :3])[0],
                                   T[:3, 3], self.K, self.dist)
        return np.asarray(out, float).reshape(-1, 2)

    def fits(self, T_target_in_camera: Array, margin_px: float = 12.0) -> bool:
        """Whether the whole board (its outer edge) is in front of the camera and inside the
        image by ``margin_px``, and seen from its front."""
        T = np.asarray(T_target_in_camera, float)
        tg = self.target
        c = np.array([[x, y, 0.0] for x in np.linspace(0, tg.cols * tg.square_m, 9)
                      for y in np.linspace(0, tg.rows * tg.square_m, 9)])
        pc = c @ T[:3, :3].T + T[:3, 3]
        if np.any(pc[:, 2] < 0.01) or float(T[:3, 2] @ T[:3, 3]) <= 0.0:
            return False
        xy = pc[:, :2] / pc[:, 2:3]
        if np.max(np.hypot(xy[:, 0], xy[:, 1])) > 1.2:  # beyond where the lens model is fitted
            return False
        out, _ = cv2.projectPoints(pc, np.zeros(3), np.zeros(3), self.K, self.dist)
        p = out.reshape(-1, 2)
        w, h = self.size
        return bool(np.all((p[:, 0] > margin_px) & (p[:, 0] < w - margin_px)
                           & (p[:, 1] > margin_px) & (p[:, 1] < h - margin_px)))


def _facing(target: Board, R: Array, aim_px: tuple[float, float], distance_m: float,
            K: Array, dist: Array) -> Array:
    """The board's pose with its centre on the ray through ``aim_px`` at ``distance_m``."""
    n = cv2.undistortPointsIter(np.array([[aim_px]], float), K, dist, np.eye(3), np.eye(3),
                                (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12))
    ray = np.r_[np.asarray(n, float).ravel(), 1.0]
    ray /= np.linalg.norm(ray)
    centre = np.array([target.cols * target.square_m / 2, target.rows * target.square_m / 2, 0.0])
    return make_transform(R, distance_m * ray - R @ centre)


def camera_views(r: ViewRenderer, n: int = 15, seed: int = 0,
                 tilt_deg: tuple[float, float] = (20.0, 40.0),
                 distance_m: tuple[float, float] = (0.07, 0.11),
                 spread: float = 1.0) -> list[Array]:
    """``n`` board poses (4, 4) as the docs recommend: tilted ``tilt_deg`` in directions turning
    by the golden angle, rolled up to 30 degrees in the plane, their centres across the image
    (centre, edges and corners; ``spread`` 0 keeps them all at the centre) and the whole board in
    view. ``tilt_deg=(0, 3)``: the fronto-parallel set plain OpenCV calibrates wrongly without
    complaint."""
    rng = np.random.default_rng(seed)
    w, h = r.size
    spots = [(0.5 + spread * (u - 0.5), 0.5 + spread * (v - 0.5)) for u, v in [
        (0.5, 0.5), (0.22, 0.22), (0.78, 0.22), (0.22, 0.78), (0.78, 0.78),
        (0.5, 0.2), (0.5, 0.8), (0.2, 0.5), (0.8, 0.5)]]
    out: list[Array] = []
    k = 0
    while len(out) < n and k < 50 * n:
        az = math.radians(137.508 * len(out))
        tilt = math.radians(rng.uniform(*tilt_deg))
        roll = math.radians(rng.uniform(-30.0, 30.0))
        R = rotation_about(np.array([math.cos(az), math.sin(az), 0.0]), tilt) @ \
            rotation_about(np.array([0.0, 0.0, 1.0]), roll)
        fu, fv = spots[len(out) % len(spots)]
        d = rng.uniform(*distance_m)
        for _ in range(12):
            T = _facing(r.target, R, (fu * w, fv * h), d, r.K, r.dist)
            if r.fits(T):
                out.append(T)
                break
            fu, fv, d = 0.5 + 0.9 * (fu - 0.5), 0.5 + 0.9 * (fv - 0.5), d * 1.06
        k += 1
    if len(out) < n:
        raise ValueError(f"could not place {n} views of the board in the image")
    return out


def _look_at(eye: Array, centre: Array, up_hint: Array) -> Array:
    """``T_camera_in_base`` at ``eye`` looking at ``centre`` (z forward, y towards ``-up``)."""
    z = centre - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up_hint)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, np.array([1.0, 0.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_transform(np.c_[x, y, z], eye)


def hand_eye_stations(r: ViewRenderer, T_camera_in_flange: Array, T_target_in_base: Array,
                      n: int = 12, seed: int = 0, degenerate: bool = False,
                      distance_m: tuple[float, float] = (0.09, 0.13),
                      tilt_deg: tuple[float, float] = (12.0, 30.0),
                      wobble_deg: float = 0.0) -> tuple[Array, Array]:
    """``(T_flange_in_base (n, 4, 4), T_target_in_camera (n, 4, 4))`` of ``n`` stations as the
    docs recommend: the camera looking at the fixed target from directions ``tilt_deg`` off its
    normal turning by the golden angle, rolled up to 45 degrees about its axis, the whole board
    in view. ``degenerate``: every station rolls about one line (the scope turned about its
    shaft over the board), the motion plain OpenCV solves wrongly without complaint; with
    ``wobble_deg`` its view direction also tilts by up to that much (a nearly degenerate set)."""
    rng = np.random.default_rng(seed)
    tg = r.target
    Tb = np.asarray(T_target_in_base, float)
    centre = Tb[:3, :3] @ np.array([tg.cols * tg.square_m / 2, tg.rows * tg.square_m / 2, 0.0]) \
        + Tb[:3, 3]
    normal = -Tb[:3, 2]  # the board's front faces -z
    e1 = Tb[:3, 0]
    e2 = np.cross(normal, e1)
    Xinv = invert_transform(np.asarray(T_camera_in_flange, float))
    F: list[Array] = []
    B: list[Array] = []
    k = 0
    while len(F) < n and k < 50 * n:
        k += 1
        if degenerate:
            d = rng.uniform(*distance_m)
            az = rng.uniform(0.0, 2.0 * math.pi)
            wob = math.radians(rng.uniform(-wobble_deg, wobble_deg))
            eye = centre + d * (math.cos(wob) * normal + math.sin(wob) * (
                math.cos(az) * e1 + math.sin(az) * e2))
            C = _look_at(eye, centre, e2)
            roll = math.radians(-60.0 + 120.0 * len(F) / max(n - 1, 1))
            C[:3, :3] = C[:3, :3] @ rotation_about(np.array([0.0, 0.0, 1.0]), roll)
        else:
            az = math.radians(137.508 * len(F))
            tilt = math.radians(rng.uniform(*tilt_deg))
            dirn = math.cos(tilt) * normal + math.sin(tilt) * (math.cos(az) * e1
                                                               + math.sin(az) * e2)
            eye = centre + rng.uniform(*distance_m) * dirn
            aim = centre + rng.uniform(-0.004, 0.004, 3)
            C = _look_at(eye, aim, e2)
            roll = math.radians(rng.uniform(-45.0, 45.0))
            C[:3, :3] = C[:3, :3] @ rotation_about(np.array([0.0, 0.0, 1.0]), roll)
        T_t_in_c = invert_transform(C) @ Tb
        if not r.fits(T_t_in_c):
            continue
        F.append(C @ Xinv)
        B.append(T_t_in_c)
    if len(F) < n:
        raise ValueError(f"could not place {n} stations with the board in view")
    return np.array(F), np.array(B)


__all__ = ["CAMERA_IN_FLANGE", "SIM_DIST", "SIM_K", "SIM_SIZE", "ViewRenderer", "camera_views",
           "hand_eye_stations", "model_error_px", "rotation_about"]
