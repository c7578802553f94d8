"""The renderer draws straight into the distorted image: against the slow reference (draw on a
pinhole canvas over the whole undistorted field, then ``cv2.remap`` through the exact inverse
maps), and its motion blur against the average of sharp frames."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from lapctl.vision.lens import Lens
from lapctl.vision.render import BAND_HALF_M, SHAFT_RADIUS_M, Conditions, Renderer, ToolPose

AX = (-0.7 / 0.9110, -0.3 / 0.9110, -0.5 / 0.9110)


@pytest.fixture(scope="module")
def reference_maps(lens: Lens) -> tuple[np.ndarray, np.ndarray]:
    return lens.undistort_maps()


def _band_masks(r: Renderer, tool: ToolPose, maps: tuple[np.ndarray, np.ndarray]
                ) -> tuple[np.ndarray, np.ndarray]:
    p, ax = np.asarray(tool.point_m), np.asarray(tool.axis)
    a, b = p - ax * BAND_HALF_M, p + ax * BAND_HALF_M
    w, h = r.lens.size
    new = np.zeros((h, w), np.uint8)
    for q, _ in r._to_image([(a, b, SHAFT_RADIUS_M, -1.0, 1.0, (255.0,))]):
        cv2.fillPoly(new, [q], 255, cv2.LINE_AA, 4)
    cw, ch = r.canvas_size
    canvas = np.zeros((ch, cw), np.uint8)
    quad = r._quad(a, b, SHAFT_RADIUS_M)
    assert quad is not None
    cv2.fillConvexPoly(canvas, quad, 255, cv2.LINE_AA, 4)
    ref = cv2.remap(canvas, maps[0] + r.off[0], maps[1] + r.off[1], cv2.INTER_LINEAR)
    return new, ref


def _exact(r: Renderer, tool: ToolPose, box: tuple[int, int, int, int], ss: int = 8
           ) -> tuple[np.ndarray, float]:
    """The band's centroid and area in the distorted image by supersampling: every subpixel
    undistorted (the lens's exact inverse) and tested against the band's pinhole outline."""
    p, ax = np.asarray(tool.point_m), np.asarray(tool.axis)
    quad = r._quad_pts(p - ax * BAND_HALF_M, p + ax * BAND_HALF_M, SHAFT_RADIUS_M)
    assert quad is not None
    x0, y0, x1, y1 = box
    gx, gy = np.meshgrid(np.arange(x0 * ss, x1 * ss) / ss + (0.5 / ss - 0.5),
                         np.arange(y0 * ss, y1 * ss) / ss + (0.5 / ss - 0.5))
    u = r.lens.undistort(np.c_[gx.ravel(), gy.ravel()]) + np.asarray(r.off, float)
    sides = []
    for k in range(4):
        p0, p1 = quad[k], quad[(k + 1) % 4]
        sides.append((p1[0] - p0[0]) * (u[:, 1] - p0[1]) - (p1[1] - p0[1]) * (u[:, 0] - p0[0]))
    s = np.array(sides)
    inside = np.all(s >= 0, axis=0) | np.all(s <= 0, axis=0)
    return (np.array([gx.ravel()[inside].mean(), gy.ravel()[inside].mean()]),
            float(inside.sum()) / ss**2)


@pytest.mark.parametrize("point", [(0.0, 0.0, 0.08), (0.045, 0.033, 0.075),
                                   (-0.045, 0.03, 0.08), (0.052, -0.04, 0.08)])
def test_direct_drawing_matches_the_exact_blob(lens: Lens, point: tuple[float, ...],
                                               reference_maps: tuple[np.ndarray, ...]) -> None:
    """The marker band at the centre and in the strongly distorted corners, against the exact
    blob (supersampled through the lens's inverse) and the slow reference: centroid within
    0.15 px of both (the reference is within 0.1 px of the exact one), area within 8% (cv2's
    anti-aliased fill adds 4-7% on a blob this size, the reference's too)."""
    r = Renderer(lens, Conditions(noise_std=0.0), seed=1)
    tool = ToolPose("t", point, AX, 0)  # type: ignore[arg-type]
    new, ref = _band_masks(r, tool, reference_maps)
    ys, xs = np.nonzero(ref)
    w, h = lens.size
    box = (int(xs.min()) - 3, int(ys.min()) - 3, int(xs.max()) + 4, int(ys.max()) + 4)
    assert box[0] > 0 and box[1] > 0 and box[2] < w and box[3] < h  # wholly in the image
    c_exact, area = _exact(r, tool, box)

    def centroid(m: np.ndarray) -> np.ndarray:
        mo = cv2.moments(m.astype(np.float32))
        return np.array([mo["m10"] / mo["m00"], mo["m01"] / mo["m00"]])

    assert np.linalg.norm(centroid(ref) - c_exact) < 0.1
    assert np.linalg.norm(centroid(new) - c_exact) < 0.15
    assert np.linalg.norm(centroid(new) - centroid(ref)) < 0.15
    assert abs(float(new.sum()) / 255.0 / area - 1.0) < 0.08
    a, b = new > 127, ref > 127
    assert (a & b).sum() / (a | b).sum() > 0.97


def test_tissue_matches_the_remapped_canvas(lens: Lens,
                                            reference_maps: tuple[np.ndarray, ...]) -> None:
    r = Renderer(lens, Conditions(noise_std=0.0, specular=False), seed=2)
    new = r._tissue(None).astype(float)
    cw, ch = r.canvas_size
    m, c = r.tex_m_per_px, r.texture.shape[0] / 2.0
    S = np.array([[m, 0.0, -c * m], [0.0, m, -c * m], [0.0, 0.0, 1.0]])
    Hp = r.Pc @ np.column_stack([[1.0, 0, 0], [0, 1.0, 0], [0, 0, r.cond.tissue_depth_m]])
    canvas = cv2.warpPerspective(r.texture, Hp @ S, (cw, ch), flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_REFLECT)
    ref = cv2.remap(canvas, reference_maps[0] + r.off[0], reference_maps[1] + r.off[1],
                    cv2.INTER_LINEAR).astype(float) * r._light(r.cond.tissue_depth_m)
    assert float(np.mean(np.abs(new - np.clip(ref, 0, 255)))) < 2.0


def test_motion_blur_is_the_average_of_sharp_instants(lens: Lens) -> None:
    cond = Conditions(exposure_s=0.04, blur_samples=5, noise_std=0.0, vignette=0.0)
    vel = np.array([0.3, -0.2, 0.05])

    def tools(t: float) -> list[ToolPose]:
        q = np.array([0.01, 0.005, 0.08]) + vel * t
        return [ToolPose("tool1", (float(q[0]), float(q[1]), float(q[2])), AX, 0),
                ToolPose("tool2", (-0.02, 0.01, 0.07), (0.6 / 0.98, -0.75 / 0.98, -0.2 / 0.98), 1)]

    blurred = Renderer(lens, cond, seed=3).render(tools, 0.0, 0).image.astype(float)
    sharp = Renderer(lens, dataclasses.replace(cond, exposure_s=0.0), seed=3)
    times = 0.04 * (np.arange(5) / 4 - 0.5)
    mean = np.mean([sharp.render(tools, float(t), 0).image.astype(float) for t in times], axis=0)
    assert float(np.max(np.abs(blurred - mean))) <= 1.0
    # It did blur: the moving band's frame differs from the sharp one at the capture instant.
    assert float(np.mean(np.abs(blurred - sharp.render(tools, 0.0, 0).image))) > 0.05
