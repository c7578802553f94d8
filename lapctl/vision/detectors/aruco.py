"""ArUco fiducials on the shaft: the tip point, its depth and the shaft's axis from solvePnP.

Each tool carries one square marker (``marker_id`` of ``dictionary``, side ``marker_length_m``)
on a flat clip on its shaft. ``cv2.aruco.ArucoDetector`` finds its corners (subpixel refined) in
the distorted image; ``cv2.solvePnP`` (``SOLVEPNP_IPPE_SQUARE``) with the lens's model gives the
marker's pose in ``camera``; the tool point is ``tip_in_marker_m`` carried through that pose,
projected with the lens (so the node's undistortion sees a distorted pixel like any other
detector's), with its depth (``z`` in ``camera``) and the shaft's axis (``axis_in_marker``
rotated into ``camera``). The confidence falls with the corners' reprojection error.
"""

from __future__ import annotations

from typing import Annotated

import cv2
import numpy as np
from pydantic import Field

from lapctl.config.models import FiniteFloat, PositiveFloat, Strict
from lapctl.vision.detectors import Detection, DetectorContext, Image
from lapctl.vision.detectors import Detector as _Base

Vec3 = Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)]


class ArucoTool(Strict):
    """One tool's marker and where its tip lies in the marker's frame (x right, y down along the
    marker's image, z out of the marker's back, OpenCV's convention) [m]."""

    id: Annotated[str, Field(min_length=1, max_length=64)]
    marker_id: Annotated[int, Field(ge=0)]
    tip_in_marker_m: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0])
    axis_in_marker: Vec3 = Field(default_factory=lambda: [0.0, 1.0, 0.0])


class ArucoOptions(Strict):
    """``[detector] options`` of the ArUco detector."""

    dictionary: str = "DICT_4X4_50"
    marker_length_m: PositiveFloat
    tools: Annotated[list[ArucoTool], Field(min_length=1)]
    # Reprojection error of the four corners at which the confidence is 0.5 [px].
    half_conf_error_px: PositiveFloat = 1.0


class ArucoDetector(_Base):
    """ArUco detector (see the module docstring)."""

    name = "aruco"
    Options = ArucoOptions

    def __init__(self, options: ArucoOptions, context: DetectorContext) -> None:
        super().__init__(options, context)
        self.opts = options
        if not hasattr(cv2.aruco, options.dictionary):
            from lapctl.exceptions import ConfigError

            raise ConfigError("aruco detector", [("detector.options.dictionary",
                                                  f"{options.dictionary!r} is not an OpenCV "
                                                  "ArUco dictionary (e.g. DICT_4X4_50)")])
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, options.dictionary))
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self._det = cv2.aruco.ArucoDetector(d, params)
        s = options.marker_length_m / 2.0
        # IPPE_SQUARE's corner order: top-left, top-right, bottom-right, bottom-left.
        self._obj = np.array([[-s, s, 0.0], [s, s, 0.0], [s, -s, 0.0], [-s, -s, 0.0]])
        self._by_marker = {t.marker_id: t for t in options.tools}

    def detect(self, image: Image) -> list[Detection]:
        """One detection per tool whose marker is seen."""
        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        corners, ids, _ = self._det.detectMarkers(gray)
        if ids is None:
            return []
        K, dist = self.context.K, self.context.dist
        out: list[Detection] = []
        seen: set[str] = set()
        for c, mid in zip(corners, ids.ravel(), strict=True):
            tool = self._by_marker.get(int(mid))
            if tool is None or tool.id in seen:
                continue
            img = np.asarray(c, dtype=np.float64).reshape(4, 2)
            ok, rvec, tvec = cv2.solvePnP(self._obj, img, K, dist,
                                          flags=cv2.SOLVEPNP_IPPE_SQUARE)
            if not ok:
                continue
            rep, _ = cv2.projectPoints(self._obj, rvec, tvec, K, dist)
            err = float(np.sqrt(np.mean(np.sum((rep.reshape(4, 2) - img) ** 2, axis=1))))
            R, _ = cv2.Rodrigues(rvec)
            tip = R @ np.asarray(tool.tip_in_marker_m) + tvec.ravel()
            if tip[2] <= 1e-4:
                continue
            px, _ = cv2.projectPoints(tip.reshape(1, 3), np.zeros(3), np.zeros(3), K, dist)
            axis = R @ np.asarray(tool.axis_in_marker, dtype=float)
            axis = axis / max(float(np.linalg.norm(axis)), 1e-12)
            conf = 1.0 / (1.0 + (err / self.opts.half_conf_error_px) ** 2)
            u, v = px.ravel()
            seen.add(tool.id)
            out.append(Detection(tool.id, float(u), float(v), float(conf), float(tip[2]),
                                 (float(axis[0]), float(axis[1]), float(axis[2]))))
        return out


__all__ = ["ArucoDetector", "ArucoOptions", "ArucoTool"]
