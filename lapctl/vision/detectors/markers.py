"""Coloured markers near the tip: one HSV range per tool (``[[detector.options.markers]]``).

Per tool: threshold the frame in HSV (OpenCV's ranges: H 0-179, S and V 0-255; a range whose
``hsv_min`` hue exceeds its ``hsv_max`` hue wraps through red), open the mask with a small
kernel, take the largest connected component of at least ``min_area_px``; the point is its
centroid, merged with the components near it (a specular line splits a band in two; the
marker's centre is the tool point the controller tracks), the confidence
``min(1, area / expected_area_px)`` (a half-hidden marker says so). Markers give no depth.
``lapctl vision tune`` picks the ranges on a frame.
"""

from __future__ import annotations

from typing import Annotated

import cv2
import numpy as np
from pydantic import Field

from lapctl.config.models import PositiveFloat, Strict
from lapctl.vision.detectors import Detection, DetectorContext, Image
from lapctl.vision.detectors import Detector as _Base

HsvTriple = Annotated[list[Annotated[int, Field(ge=0, le=255)]], Field(min_length=3, max_length=3)]


class MarkerSpec(Strict):
    """One tool's marker colour."""

    id: Annotated[str, Field(min_length=1, max_length=64)]
    hsv_min: HsvTriple
    hsv_max: HsvTriple
    min_area_px: PositiveFloat = 40.0
    # The marker's area at full view [px]; the confidence is area / this (capped at 1).
    expected_area_px: PositiveFloat = 400.0


class MarkerOptions(Strict):
    """``[detector] options`` of the marker detector."""

    markers: Annotated[list[MarkerSpec], Field(min_length=1)]
    # Odd kernel size of the morphological opening [px] (1: none).
    open_px: Annotated[int, Field(ge=1, le=15)] = 3
    # Detect on a frame downscaled by this integer factor, then refine at full resolution.
    downscale: Annotated[int, Field(ge=1, le=4)] = 2
    # Components within this factor of the marker's size of the largest one are part of it.
    merge_factor: Annotated[float, Field(gt=0.0, le=5.0)] = 1.0
    # Take the blob's centroid in the undistorted image (the lens's model), not the distorted.
    undistorted_centroid: bool = True
    # A marker cut by the image's edge is not reported (its centroid is biased inward, and the
    # tool point may already be outside the image)...
    reject_at_border: bool = True
    # ...unless its visible part still pins the tool point within edge_tolerance_px: given the
    # band's length over its width seen side-on (its true length over the shaft's diameter),
    # the cut part's length lies between 0 and what that length leaves (the band may be
    # foreshortened), and the point is reported at the middle of that interval.
    band_length_over_width: PositiveFloat | None = None
    edge_tolerance_px: PositiveFloat = 2.0


def hsv_mask(hsv: Image, lo: list[int], hi: list[int]) -> Image:
    """The uint8 mask (0/255) of ``hsv`` within ``[lo, hi]`` (hue wraps when lo > hi)."""
    if lo[0] <= hi[0]:
        return np.asarray(cv2.inRange(hsv, np.array(lo, np.uint8), np.array(hi, np.uint8)))
    a = cv2.inRange(hsv, np.array(lo, np.uint8), np.array([179, hi[1], hi[2]], np.uint8))
    b = cv2.inRange(hsv, np.array([0, lo[1], lo[2]], np.uint8), np.array(hi, np.uint8))
    return np.asarray(cv2.bitwise_or(a, b))


class MarkerDetector(_Base):
    """Colour-marker detector (see the module docstring)."""

    name = "markers"
    Options = MarkerOptions

    def __init__(self, options: MarkerOptions, context: DetectorContext) -> None:
        super().__init__(options, context)
        self.opts = options
        k = options.open_px
        self._kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)) if k > 1 else None

    def detect(self, image: Image) -> list[Detection]:
        """One detection per tool whose marker is found."""
        s = self.opts.downscale
        small = cv2.resize(image, None, fx=1.0 / s, fy=1.0 / s, interpolation=cv2.INTER_NEAREST) \
            if s > 1 else image
        hsv_small = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
        out: list[Detection] = []
        h, w = image.shape[:2]
        for m in self.opts.markers:
            mask = hsv_mask(hsv_small, m.hsv_min, m.hsv_max)
            if self._kernel is not None and s == 1:
                mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, self._kernel)
            n, _, stats, cens = cv2.connectedComponentsWithStats(mask, connectivity=8)
            if n <= 1:
                continue
            best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
            if stats[best, cv2.CC_STAT_AREA] * s * s < m.min_area_px:
                continue
            # Refine at full resolution inside the box of the largest component and those near
            # it (plus a margin).
            reach_s = self.opts.merge_factor * float(np.sqrt(max(
                stats[best, cv2.CC_STAT_AREA] * s * s, m.expected_area_px))) / s
            group = [i for i in range(1, n)
                     if float(np.hypot(*(cens[i] - cens[best]))) <= reach_s]
            gx0 = int(min(stats[i, 0] for i in group))
            gy0 = int(min(stats[i, 1] for i in group))
            gx1 = int(max(stats[i, 0] + stats[i, 2] for i in group))
            gy1 = int(max(stats[i, 1] + stats[i, 3] for i in group))
            pad = 2 * s
            x0, y0 = max(0, gx0 * s - pad), max(0, gy0 * s - pad)
            x1, y1 = min(w, gx1 * s + pad), min(h, gy1 * s + pad)
            roi = cv2.cvtColor(image[y0:y1, x0:x1], cv2.COLOR_BGR2HSV)
            fm = hsv_mask(roi, m.hsv_min, m.hsv_max)
            if self._kernel is not None:
                fm = cv2.morphologyEx(fm, cv2.MORPH_OPEN, self._kernel)
            n2, lab, st2, cen2 = cv2.connectedComponentsWithStats(fm, connectivity=8)
            if n2 <= 1:
                continue
            # The largest component and those near it (a specular line splits a band in two).
            b2 = 1 + int(np.argmax(st2[1:, cv2.CC_STAT_AREA]))
            reach = self.opts.merge_factor * float(np.sqrt(max(st2[b2, cv2.CC_STAT_AREA],
                                                                m.expected_area_px)))
            near = [i for i in range(1, n2)
                    if float(np.hypot(*(cen2[i] - cen2[b2]))) <= reach]
            cut = any(st2[i, 0] + x0 <= 0 or st2[i, 1] + y0 <= 0
                      or st2[i, 0] + st2[i, 2] + x0 >= w or st2[i, 1] + st2[i, 3] + y0 >= h
                      for i in near)
            areas = st2[near, cv2.CC_STAT_AREA].astype(float)
            area = float(areas.sum())
            if area < m.min_area_px:
                continue
            if cut and self.opts.reject_at_border:
                # Cut by the image's edge: its centroid is not the marker's centre.
                est = self._cut_estimate(lab, near, (x0, y0), (w, h)) \
                    if self.opts.band_length_over_width is not None else None
                if est is None:
                    continue
                out.append(Detection(m.id, est[0], est[1], min(1.0, area / m.expected_area_px)))
                continue
            cu, cv = (areas[:, None] * cen2[near]).sum(axis=0) / area
            if self.opts.undistorted_centroid:
                c = self._true_centroid(lab, near, (x0, y0))
                if c is not None:
                    cu, cv = c[0] - x0, c[1] - y0
            out.append(Detection(m.id, float(cu + x0), float(cv + y0),
                                 min(1.0, area / m.expected_area_px)))
        return out

    def _cut_estimate(self, lab: np.ndarray, comps: list[int], origin: tuple[int, int],
                      size: tuple[int, int]) -> tuple[float, float] | None:
        """The tool point of a band cut by one edge of the image (distorted px), or None when
        its visible part does not pin it within ``edge_tolerance_px``.

        In the undistorted image (px of the lens's focal length): the visible part's convex hull
        (the specular line's gap included), its axis from the hull's second moments, its width
        ``W`` across the axis, its mean length ``A / W``. The cut must cross the axis (else the
        visible stub may be shorter than wide, and the axis is the width). The full length lies
        between ``A / W`` and ``band_length_over_width * W``: the centre is put half-way,
        ``(band_length_over_width * W - A / W) / 4`` from both ends of what is possible."""
        K, dist = self.context.K, self.context.dist
        w, h = size
        pts = []
        for i in comps:
            cs, _ = cv2.findContours((lab == i).astype(np.uint8), cv2.RETR_EXTERNAL,
                                     cv2.CHAIN_APPROX_NONE)
            pts += [c.reshape(-1, 2) for c in cs]
        if not pts:
            return None
        p = np.concatenate(pts).astype(np.float64) + np.array(origin, float)
        sides = {"l": p[:, 0] <= 0, "t": p[:, 1] <= 0, "r": p[:, 0] >= w - 1,
                 "b": p[:, 1] >= h - 1}
        touched = [k for k, v in sides.items() if np.any(v)]
        if len(touched) != 1:
            return None  # in an image corner, or not at the edge after all
        on_edge = sides[touched[0]]
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-9)
        f = np.array([K[0, 0], K[1, 1]])
        q = cv2.undistortPointsIter(p.reshape(-1, 1, 2), K, dist, np.eye(3), np.eye(3),
                                    crit).reshape(-1, 2) * f
        hull = cv2.convexHull(q.astype(np.float32))
        mo = cv2.moments(hull)
        if mo["m00"] <= 1.0:
            return None
        c = np.array([mo["m10"], mo["m01"]]) / mo["m00"]
        theta = 0.5 * np.arctan2(2.0 * mo["mu11"], mo["mu20"] - mo["mu02"])
        axis = np.array([np.cos(theta), np.sin(theta)])
        across = np.array([-axis[1], axis[0]])
        width = float(np.ptp(q @ across))
        e = q[on_edge]
        if width < 2.0 or len(e) < 2:
            return None
        ev = np.linalg.svd(e - e.mean(axis=0))[2][0]  # the cut's direction
        if abs(float(ev @ axis)) > np.cos(np.radians(45.0)):
            return None
        ratio = float(self.opts.band_length_over_width)  # type: ignore[arg-type]
        slack = max(0.0, ratio * width - mo["m00"] / width)
        if slack / 4.0 > self.opts.edge_tolerance_px:
            return None
        toward = np.sign(float((e.mean(axis=0) - c) @ axis)) or 1.0
        est = (c + toward * axis * slack / 4.0) / f
        uv, _ = cv2.projectPoints(np.array([[est[0], est[1], 1.0]]), np.zeros(3), np.zeros(3),
                                  K, dist)
        u, v = (float(x) for x in uv.ravel())
        if not (0.0 <= u < w and 0.0 <= v < h):
            return None
        return u, v

    def _true_centroid(self, lab: np.ndarray, comps: list[int],
                       origin: tuple[int, int]) -> tuple[float, float] | None:
        """The centroid of the components' area in the undistorted (pinhole) image, carried
        back into the distorted image: a large blob's distorted centroid is not the
        distortion of its centroid (several pixels at an endoscope's periphery)."""
        K, dist = self.context.K, self.context.dist
        if not np.any(dist):
            return None
        m00 = m10 = m01 = 0.0
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-9)
        for i in comps:
            mask = (lab == i).astype(np.uint8)
            cs, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            for c in cs:
                if len(c) < 3:
                    continue
                # Pixel centres are the mask's samples; the contour runs through them.
                pts = c.reshape(-1, 1, 2).astype(np.float64) + np.array(origin, float)
                n = cv2.undistortPointsIter(pts, K, dist, np.eye(3), np.eye(3), crit).reshape(-1, 2)
                mo = cv2.moments(n.astype(np.float32))
                m00 += mo["m00"]
                m10 += mo["m10"]
                m01 += mo["m01"]
        if abs(m00) < 1e-12:
            return None
        x, y = m10 / m00, m01 / m00
        px, _ = cv2.projectPoints(np.array([[x, y, 1.0]]), np.zeros(3), np.zeros(3), K, dist)
        u, v = px.ravel()
        return float(u), float(v)


def suggest_range(image: Image, u: int, v: int, radius_px: int = 6,
                  spread: tuple[int, int, int] = (8, 60, 60)) -> tuple[list[int], list[int]]:
    """An HSV range around the median colour of a ``radius_px`` patch at ``(u, v)``: hue within
    ``spread[0]`` (wrapping through red), saturation and value within ``spread[1:]``."""
    h, w = image.shape[:2]
    patch = image[max(0, v - radius_px):min(h, v + radius_px + 1),
                  max(0, u - radius_px):min(w, u + radius_px + 1)]
    hsv = cv2.cvtColor(patch, cv2.COLOR_BGR2HSV).reshape(-1, 3).astype(int)
    # The hue's circular median: centre the hues on the first sample's, then take the median.
    h0 = int(hsv[0, 0])
    dh = ((hsv[:, 0] - h0 + 90) % 180) - 90
    hue = round(h0 + float(np.median(dh))) % 180
    sat, val = (int(np.median(hsv[:, i])) for i in (1, 2))
    lo = [(hue - spread[0]) % 180, max(0, sat - spread[1]), max(0, val - spread[2])]
    hi = [(hue + spread[0]) % 180, min(255, sat + spread[1]), min(255, val + spread[2])]
    return lo, hi


__all__ = ["MarkerDetector", "MarkerOptions", "MarkerSpec", "hsv_mask", "suggest_range"]
