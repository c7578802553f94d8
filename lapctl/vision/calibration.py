"""Camera and hand-eye calibration from views of a planar target (docs/vision.md section 9).

Targets (:class:`Board`): a checkerboard (``cv2.findChessboardCorners`` and ``cornerSubPix``,
the whole board must be in view) or a ChArUco board (``cv2.aruco.CharucoDetector``, partial views count). Board frame:
``x`` along the board's columns, ``y`` along its rows (as the board's image is drawn), ``z`` into
the board; the front faces ``-z``. Square ``(i, j)`` (column, row) of a checkerboard is black when
``i + j`` is even.

- :func:`calibrate_camera`: intrinsics and distortion (``cv2.calibrateCameraExtended``), the
  reprojection error per view, and the conditioning of the view set: the spread of the board
  normals' tilt (fronto-parallel views leave the focal length and the distances interchangeable)
  and the image coverage (corners near the periphery fix the distortion).
- :func:`calibrate_hand_eye`: ``T_camera_in_flange`` from flange poses and target views
  (``cv2.calibrateHandEye``: ``A X = X B`` over the stations' relative motions), the residuals
  (the target's pose in ``base`` seen from each station, and the reprojection of the corners
  through the common target pose) and the conditioning: the rotation-axis spread of the relative
  motions (rotations about one axis leave the translation along it and the rotation about it
  undetermined).

Both refuse (:class:`CalibrationError`) too few views, targets not found and degenerate sets, with
the reason and the views to add; plain OpenCV returns a wrong answer with a small residual instead.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from lapctl.exceptions import LapctlError
from lapctl.kinematics.transforms import invert_transform, make_transform, rotation_log

Array = NDArray[np.float64]
Image = NDArray[Any]

#: Views below which :func:`calibrate_camera` refuses, and the number the docs recommend.
CAMERA_MIN_VIEWS = 8
CAMERA_RECOMMENDED_VIEWS = 15
#: Smallest accepted tilt spread of the board normals about the image's weakest axis [deg].
CAMERA_MIN_TILT_SPREAD_DEG = 10.0
#: Smallest accepted share of the image's cells (6 x 6 grid) with a corner in some view.
CAMERA_MIN_COVERAGE = 0.5
COVERAGE_CELLS = 6
#: Stations below which :func:`calibrate_hand_eye` refuses, and the number the docs recommend.
HAND_EYE_MIN_STATIONS = 6
HAND_EYE_RECOMMENDED_STATIONS = 12
#: Smallest accepted rotation spread of the relative motions about their weakest axis [deg].
HAND_EYE_MIN_ROTATION_SPREAD_DEG = 8.0
#: A target view whose corners reproject worse than this through its own pose is refused [px].
MAX_VIEW_RMS_PX = 1.0

HAND_EYE_METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}


class CalibrationError(LapctlError):
    """The views cannot give a trustworthy calibration: why, and what to add."""


# --------------------------------------------------------------------------- targets


@dataclass(frozen=True)
class BoardView:
    """One view's detected corners: ``ids`` (N,) corner indices of the board, ``image_px``
    (N, 2) in the distorted image, ``object_m`` (N, 3) on the board."""

    name: str
    ids: NDArray[np.int64]
    image_px: Array
    object_m: Array


@dataclass(frozen=True)
class Board:
    """A planar calibration target: ``cols`` x ``rows`` squares of ``square_m``; ChArUco also
    ``marker_m`` and ``dictionary`` (a ``cv2.aruco`` predefined dictionary name)."""

    kind: str
    cols: int
    rows: int
    square_m: float
    marker_m: float = 0.0
    dictionary: str = "DICT_4X4_50"

    @classmethod
    def parse(cls, spec: str) -> Board:
        """``checkerboard:COLSxROWS:SQUARE_MM`` or ``charuco:COLSxROWS:SQUARE_MM:MARKER_MM[:DICT]``
        (squares, not inner corners)."""
        parts = spec.split(":")
        usage = ("give checkerboard:COLSxROWS:SQUARE_MM or "
                 "charuco:COLSxROWS:SQUARE_MM:MARKER_MM[:DICT_4X4_50] (counts of squares)")
        kind = parts[0].lower()
        if kind not in ("checkerboard", "charuco") or len(parts) < 3:
            raise CalibrationError(f"target {spec!r}: {usage}")
        try:
            c, r = (int(x) for x in parts[1].lower().split("x"))
            sq = float(parts[2].removesuffix("mm")) * 1e-3
            mk = float(parts[3].removesuffix("mm")) * 1e-3 if kind == "charuco" and \
                len(parts) > 3 else 0.0
        except ValueError as e:
            raise CalibrationError(f"target {spec!r}: {usage}") from e
        if kind == "checkerboard" and len(parts) != 3:
            raise CalibrationError(f"target {spec!r}: {usage}")
        if kind == "charuco" and len(parts) not in (4, 5):
            raise CalibrationError(f"target {spec!r}: {usage}")
        dic = parts[4] if len(parts) == 5 else "DICT_4X4_50"
        t = cls(kind, c, r, sq, mk, dic)
        t.check()
        return t

    def check(self) -> None:
        """Refuse an impossible board."""
        if self.cols < 3 or self.rows < 3 or self.cols > 60 or self.rows > 60:
            raise CalibrationError(f"target: {self.cols}x{self.rows} squares: need 3..60 each")
        if not (0.0 < self.square_m < 1.0 and math.isfinite(self.square_m)):
            raise CalibrationError(f"target: square of {self.square_m * 1e3:g} mm")
        if self.kind == "charuco":
            if not 0.0 < self.marker_m < self.square_m:
                raise CalibrationError("target: a ChArUco marker must be smaller than its square")
            if not hasattr(cv2.aruco, self.dictionary):
                raise CalibrationError(f"target: unknown ArUco dictionary {self.dictionary!r}")

    @property
    def spec(self) -> str:
        """The spec string :meth:`parse` reads."""
        s = f"{self.kind}:{self.cols}x{self.rows}:{self.square_m * 1e3:g}"
        return s + (f":{self.marker_m * 1e3:g}:{self.dictionary}" if self.kind == "charuco" else "")

    @property
    def inner(self) -> tuple[int, int]:
        """Inner corners per row and rows of inner corners."""
        return self.cols - 1, self.rows - 1

    @property
    def n_corners(self) -> int:
        return (self.cols - 1) * (self.rows - 1)

    @property
    def symmetric(self) -> bool:
        """A checkerboard whose half-turn looks the same (both counts odd or both even): its
        corner order is ambiguous, so it cannot give a pose for hand-eye calibration."""
        return self.kind == "checkerboard" and (self.cols + self.rows) % 2 == 0

    def corners_m(self) -> Array:
        """(N, 3) inner corners on the board, corner ``k`` at column ``k % (cols - 1)``."""
        w, h = self.inner
        j, i = np.mgrid[0:h, 0:w]
        return np.c_[(i.ravel() + 1) * self.square_m, (j.ravel() + 1) * self.square_m,
                     np.zeros(w * h)]

    def _charuco(self) -> Any:
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_m, self.marker_m, d)

    def texture(self, px_per_square: int, margin_squares: float = 1.0) -> tuple[Image, float]:
        """The board's image (uint8 gray) with a white margin, and its margin [px]; board point
        ``(x, y)`` [m] lies at pixel ``margin + (x, y) / square_m * px_per_square`` (pixel edges,
        subtract 0.5 for the centre convention)."""
        m = round(margin_squares * px_per_square)
        size = (self.cols * px_per_square + 2 * m, self.rows * px_per_square + 2 * m)
        if self.kind == "charuco":
            img = self._charuco().generateImage(size, marginSize=m, borderBits=1)
            return np.asarray(img, np.uint8), float(m)
        j, i = np.mgrid[0 : self.rows, 0 : self.cols]
        sq = np.where((i + j) % 2 == 0, 0, 255).astype(np.uint8)
        board = np.kron(sq, np.ones((px_per_square, px_per_square), np.uint8))
        img = np.full((size[1], size[0]), 255, np.uint8)
        img[m : m + board.shape[0], m : m + board.shape[1]] = board
        return img, float(m)

    def detect(self, image: Image, name: str = "") -> BoardView | None:
        """The target's corners in ``image`` (BGR or gray, distorted), or None when not found."""
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        if self.kind == "charuco":
            det = cv2.aruco.CharucoDetector(self._charuco())
            corners, ids, _, _ = det.detectBoard(gray)
            if ids is None or len(ids) < 6:
                return None
            ids = np.asarray(ids, np.int64).ravel()
            img = np.asarray(corners, float).reshape(-1, 2)
            obj = self.corners_m()[ids]
            if _rank_of_points(obj) < 2:  # one row of corners: no plane
                return None
            return BoardView(name, ids, img, obj)
        # The classic detector refined by cornerSubPix: tens of ms, within 0.1-0.3 px on
        # rendered views (the sector-based findChessboardCornersSB takes seconds per frame at
        # 1280 x 1024 on two shared cores, and as long again on a frame without the board).
        found, corners = cv2.findChessboardCorners(
            gray, self.inner, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
            | cv2.CALIB_CB_FAST_CHECK)
        if not found or corners is None:
            return None
        c = np.asarray(corners, np.float32).reshape(-1, 1, 2)
        g = c.reshape(self.inner[1], self.inner[0], 2)
        step = min(float(np.min(np.hypot(*np.diff(g, axis=1).reshape(-1, 2).T))),
                   float(np.min(np.hypot(*np.diff(g, axis=0).reshape(-1, 2).T))))
        win = int(np.clip(round(0.3 * step), 2, 8))
        corners = cv2.cornerSubPix(gray, c, (win, win), (-1, -1),
                                   (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-4))
        # OpenCV orders the corners of a board with an odd and an even count as the board's,
        # whatever its turn in the image (tests/vision/test_calibration.py); a symmetric board
        # has no such order, and hand-eye refuses it (Board.symmetric).
        img = np.asarray(corners, float).reshape(-1, 2)
        return BoardView(name, np.arange(self.n_corners), img, self.corners_m())


def _rank_of_points(p: Array) -> int:
    q = p - p.mean(axis=0)
    s = np.linalg.svd(q, compute_uv=False)
    return int(np.sum(s > 1e-6 * max(s[0], 1e-12)))


# --------------------------------------------------------------------------- camera


@dataclass(frozen=True)
class CameraCalibration:
    """The calibrated lens: ``K`` (3, 3) [px], ``dist`` (k,) OpenCV coefficients, image ``size``
    (W, H); the reprojection error (rms over all corners, per view) [px]; the intrinsics' standard
    deviations (fx, fy, u0, v0) [px]; the board poses ``T_target_in_camera`` (m, 4, 4); the
    conditioning: ``tilt_spread_deg`` (about the weakest image axis), ``tilt_max_deg``,
    ``coverage`` (share of the 6 x 6 image cells with a corner); ``warnings``."""

    K: Array
    dist: Array
    size: tuple[int, int]
    rms_px: float
    view_rms_px: dict[str, float]
    std_intrinsics_px: Array
    T_target_in_camera: Array
    tilt_spread_deg: float
    tilt_max_deg: float
    coverage: float
    views: int
    corners: int
    warnings: list[str] = field(default_factory=list)


def tilt_spread(R_target_in_camera: Array) -> tuple[float, float, float, Array]:
    """``(spread_deg, strong_deg, max_deg, weak)`` of board orientations (m, 3, 3): the board
    normals' tilt away from the optical axis; ``spread_deg = asin(sqrt(lambda_min))`` of the
    mean of ``n_xy n_xy^T`` (towards the image direction ``weak`` (2,) the views tilt least),
    ``strong_deg`` the same of ``lambda_max``, ``max_deg`` the largest tilt."""
    n = np.asarray(R_target_in_camera, float)[:, :, 2]
    n = n * np.sign(n[:, 2:3] + 1e-300)
    nxy = n[:, :2]
    S = nxy.T @ nxy / len(n)
    lam, vec = np.linalg.eigh(S)

    def deg(x: float) -> float:
        return math.degrees(math.asin(min(1.0, math.sqrt(max(x, 0.0)))))

    tilt = np.degrees(np.arccos(np.clip(n[:, 2], -1.0, 1.0)))
    return deg(float(lam[0])), deg(float(lam[1])), float(tilt.max()), vec[:, 0]


def coverage(points_px: Sequence[Array], size: tuple[int, int],
             cells: int = COVERAGE_CELLS) -> tuple[float, list[str]]:
    """Share of the image's ``cells`` x ``cells`` grid holding a corner of some view, and the
    names of the empty regions (``top-left``, ``left``, ``centre``...)."""
    w, h = size
    hit = np.zeros((cells, cells), bool)
    for p in points_px:
        ix = np.clip((p[:, 0] / w * cells).astype(int), 0, cells - 1)
        iy = np.clip((p[:, 1] / h * cells).astype(int), 0, cells - 1)
        hit[iy, ix] = True

    def region(i: int, j: int) -> str:
        def third(k: int) -> int:
            return 0 if k < cells / 3 else (2 if k >= 2 * cells / 3 else 1)

        v = ("top", "", "bottom")[third(i)]
        u = ("left", "", "right")[third(j)]
        return "-".join(x for x in (v, u) if x) or "centre"

    empty = sorted({region(i, j) for i, j in zip(*np.nonzero(~hit), strict=True)})
    return float(hit.mean()), empty


def _tilt_advice(weak: Array, both: bool) -> str:
    if both:
        return ("tilt the board 20-40 degrees, about its horizontal axis (top or bottom edge "
                "away) in some views and about its vertical axis (left or right edge away) in "
                "others")
    ux, uy = abs(float(weak[0])), abs(float(weak[1]))
    if ux >= 2 * uy:
        return "turn the board 20-40 degrees about its vertical axis (left or right edge away)"
    if uy >= 2 * ux:
        return "tilt the board 20-40 degrees about its horizontal axis (top or bottom edge away)"
    return ("tilt the board 20-40 degrees towards the image direction "
            f"({float(weak[0]):+.2f}, {float(weak[1]):+.2f})")


def calibrate_camera(views: Sequence[BoardView], size: tuple[int, int], n_coeffs: int = 5,
                     min_views: int = CAMERA_MIN_VIEWS,
                     min_tilt_spread_deg: float = CAMERA_MIN_TILT_SPREAD_DEG,
                     min_coverage: float = CAMERA_MIN_COVERAGE,
                     check: bool = True) -> CameraCalibration:
    """Intrinsics and distortion (4, 5 or 8 coefficients) of the distorted image ``size`` (W, H)
    from target views; :class:`CalibrationError` when the set is too small or degenerate
    (``check=False`` returns plain OpenCV's answer regardless, for comparison)."""
    if n_coeffs not in (4, 5, 8):
        raise CalibrationError("the distortion model has 4, 5 or 8 coefficients")
    views = [v for v in views if v is not None]
    if check and len(views) < min_views:
        raise CalibrationError(
            f"{len(views)} views with the target found: need at least {min_views} "
            f"(the docs recommend {CAMERA_RECOMMENDED_VIEWS}, tilted 20-40 degrees in varied "
            "directions and placed across the image, its corners included)")
    if not views:
        raise CalibrationError("no view with the target found")
    flags = {4: cv2.CALIB_FIX_K3, 5: 0, 8: cv2.CALIB_RATIONAL_MODEL}[n_coeffs]
    obj = [v.object_m.astype(np.float32) for v in views]
    img = [v.image_px.astype(np.float32).reshape(-1, 1, 2) for v in views]
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    try:
        rms, K, d_out, rvecs, tvecs, std_in, _, per_view = cv2.calibrateCameraExtended(
            obj, img, size, np.eye(3), np.zeros(8), flags=flags, criteria=crit)
    except cv2.error as e:
        raise CalibrationError(f"cv2.calibrateCamera failed: {e.err}") from e
    dist: Array = np.asarray(d_out, float).ravel()[:n_coeffs]
    R: Array = np.array([cv2.Rodrigues(r)[0] for r in rvecs], float)
    T = np.tile(np.eye(4), (len(views), 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = np.asarray(tvecs, float).reshape(-1, 3)
    spread, strong, tmax, weak = tilt_spread(R)
    cov, empty = coverage([v.image_px for v in views], size)
    view_rms = {v.name: float(e) for v, e in zip(views, np.asarray(per_view).ravel(), strict=True)}
    cal = CameraCalibration(np.asarray(K, float), dist, size, float(rms), view_rms,
                            np.asarray(std_in, float).ravel()[:4], T, spread, tmax, cov,
                            len(views), sum(len(v.ids) for v in views))
    if not check:
        return cal
    if spread < min_tilt_spread_deg:
        raise CalibrationError(
            f"the views are too close to fronto-parallel: tilt spread {spread:.1f} degrees about "
            f"the weakest axis (largest tilt {tmax:.1f}), need {min_tilt_spread_deg:g}: the focal "
            f"length is then confused with the distance (reprojection rms {rms:.3f} px says "
            f"nothing about it). Add views: {_tilt_advice(weak, strong < min_tilt_spread_deg)}")
    if cov < min_coverage:
        raise CalibrationError(
            f"the corners cover {cov:.0%} of the image (need {min_coverage:.0%}): the distortion "
            f"is not seen where it is strongest. Add views with the board in the "
            f"{', '.join(empty)} of the image")
    med = float(np.median(list(view_rms.values())))
    bad = [f"{k} ({e:.2f} px)" for k, e in view_rms.items() if e > max(3 * med, 0.5)]
    if bad:
        cal.warnings.append(f"views reprojecting far worse than the others (blur, a wrong "
                            f"corner?): {', '.join(bad)}")
    if len(views) < CAMERA_RECOMMENDED_VIEWS:
        cal.warnings.append(f"{len(views)} views: the docs recommend {CAMERA_RECOMMENDED_VIEWS}")
    if empty:
        cal.warnings.append(f"no corner in the {', '.join(empty)} of the image")
    return cal


# --------------------------------------------------------------------------- hand-eye


def target_pose(view: BoardView, K: Array, dist: Array) -> tuple[Array, float]:
    """``(T_target_in_camera (4, 4), rms_px)`` of one view through the calibrated lens
    (``SOLVEPNP_IPPE`` then Levenberg-Marquardt)."""
    obj = view.object_m.astype(np.float64)
    img = view.image_px.astype(np.float64).reshape(-1, 1, 2)
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise CalibrationError(f"{view.name}: solvePnP found no pose of the target")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - view.image_px) ** 2, axis=1))))
    R = np.asarray(cv2.Rodrigues(rvec)[0], float)
    return make_transform(R, np.asarray(tvec, float).ravel()), rms


def rotation_spread(T_flange_in_base: Array) -> tuple[float, Array]:
    """``(spread_deg, axis)``: how well the stations' relative rotations ``R_ij`` (all pairs)
    pin ``A X = X B`` down. ``spread_deg = 2 asin(sqrt(lambda_min) / 2)`` of the mean of
    ``(R_ij - I)^T (R_ij - I)`` (a rotation by ``theta`` about ``a`` adds ``4 sin^2(theta / 2)
    (I - a a^T)``); ``axis`` (3,) its eigenvector in the flange frame: the axis the motions
    rotate about the most and around which nothing else turns."""
    F = np.asarray(T_flange_in_base, float)
    m = len(F)
    M = np.zeros((3, 3))
    pairs = 0
    for i in range(m):
        for j in range(i + 1, m):
            R = F[i, :3, :3].T @ F[j, :3, :3]
            D = R - np.eye(3)
            M += D.T @ D
            pairs += 1
    if pairs == 0:
        return 0.0, np.array([0.0, 0.0, 1.0])
    lam, vec = np.linalg.eigh(M / pairs)
    s = min(1.0, math.sqrt(max(float(lam[0]), 0.0)) / 2.0)
    return math.degrees(2.0 * math.asin(s)), vec[:, 0]


@dataclass(frozen=True)
class HandEyeCalibration:
    """``T_camera_in_flange`` (4, 4) and its check: the target's pose in ``base`` seen from each
    station against their mean (``residual_mm`` / ``residual_deg``: rms and max), the corners'
    reprojection through that common pose (``reprojection_rms_px``, per station), the other
    OpenCV methods' answers' largest distance from it (``method_spread_mm`` / ``_deg``), the
    conditioning (``rotation_spread_deg``, ``weak_axis_in_flange``) and ``warnings``."""

    T_camera_in_flange: Array
    method: str
    stations: int
    residual_mm: tuple[float, float]
    residual_deg: tuple[float, float]
    reprojection_rms_px: float
    station_rms_px: dict[str, float]
    method_spread_mm: float
    method_spread_deg: float
    rotation_spread_deg: float
    weak_axis_in_flange: Array
    T_target_in_base: Array
    warnings: list[str] = field(default_factory=list)


def _axis_words(a: Array) -> str:
    return f"[{a[0]:+.2f}, {a[1]:+.2f}, {a[2]:+.2f}]"


def _mean_transform(Ts: Array) -> Array:
    """The chordal mean of rigid transforms (m, 4, 4)."""
    U, _, Vt = np.linalg.svd(Ts[:, :3, :3].sum(axis=0))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    out = np.eye(4)
    out[:3, :3] = R
    out[:3, 3] = Ts[:, :3, 3].mean(axis=0)
    return out


def _solve(F: Array, B: Array, method: int) -> Array:
    R, t = cv2.calibrateHandEye([f[:3, :3] for f in F], [f[:3, 3] for f in F],
                                [b[:3, :3] for b in B], [b[:3, 3] for b in B], method=method)
    return make_transform(R, np.asarray(t, float).ravel())


def transform_distance(A: Array, B: Array) -> tuple[float, float]:
    """``(mm, deg)`` between two rigid transforms (4, 4): the translations' distance and the
    angle of the relative rotation."""
    d = invert_transform(A) @ B
    return (float(np.linalg.norm(A[:3, 3] - B[:3, 3])) * 1e3,
            math.degrees(float(np.linalg.norm(rotation_log(d[:3, :3])))))


def calibrate_hand_eye(T_flange_in_base: Array, views: Sequence[BoardView], K: Array,
                       dist: Array, method: str = "park",
                       min_stations: int = HAND_EYE_MIN_STATIONS,
                       min_rotation_spread_deg: float = HAND_EYE_MIN_ROTATION_SPREAD_DEG,
                       check: bool = True) -> HandEyeCalibration:
    """``T_camera_in_flange`` from ``m`` stations: flange poses (m, 4, 4) in ``base`` and the
    target views seen there (the target fixed in ``base``; the lens ``K``, ``dist`` calibrated);
    :class:`CalibrationError` for too few stations, a view the lens cannot explain, or motions
    that do not pin the transform down (``check=False``: plain OpenCV's answer regardless)."""
    F = np.asarray(T_flange_in_base, float)
    if method not in HAND_EYE_METHODS:
        raise CalibrationError(f"hand-eye method {method!r} is not one of "
                               f"{', '.join(HAND_EYE_METHODS)}")
    if F.ndim != 3 or F.shape[1:] != (4, 4) or len(F) != len(views):
        raise CalibrationError(f"{len(views)} target views for {len(F)} flange poses")
    if not np.all(np.isfinite(F)) or not np.allclose(
            F[:, :3, :3] @ F[:, :3, :3].transpose(0, 2, 1), np.eye(3), atol=1e-6):
        raise CalibrationError("a flange pose is not a rigid transform (non-finite or its "
                               "rotation not orthonormal)")
    if check and len(F) < min_stations:
        raise CalibrationError(
            f"{len(F)} stations with the target found: need at least {min_stations} (the docs "
            f"recommend {HAND_EYE_RECOMMENDED_STATIONS}, rotated 15-30 degrees about varied axes)")
    B = np.zeros((len(views), 4, 4))
    rms_pnp = {}
    for k, v in enumerate(views):
        B[k], rms_pnp[v.name] = target_pose(v, K, dist)
    bad = [f"{n} ({e:.2f} px)" for n, e in rms_pnp.items() if e > MAX_VIEW_RMS_PX]
    if check and bad:
        raise CalibrationError(
            f"the lens does not explain these target views (corners reproject worse than "
            f"{MAX_VIEW_RMS_PX:g} px through their own pose): {', '.join(bad)}: a wrong [lens], "
            "a blurred view or a misdetected corner; remove them or recalibrate the camera")
    spread, axis = rotation_spread(F)
    if check and spread < min_rotation_spread_deg:
        raise CalibrationError(
            f"the stations rotate about one axis only: rotation spread {spread:.1f} degrees "
            f"about the weakest direction (need {min_rotation_spread_deg:g}); the motions turn "
            f"about {_axis_words(axis)} (flange frame), so the translation along it and the "
            "rotation about it are undetermined. Add stations rotated 15-30 degrees about axes "
            "perpendicular to it")
    if len(F) < 3:
        raise CalibrationError(f"{len(F)} stations: the hand-eye solvers need at least 3")
    try:
        X = _solve(F, B, HAND_EYE_METHODS[method])
    except cv2.error as e:
        raise CalibrationError(f"cv2.calibrateHandEye ({method}) failed: {e.err}") from e
    if not np.all(np.isfinite(X)):
        raise CalibrationError(f"cv2.calibrateHandEye ({method}) returned a non-finite result")
    others = []
    # The cross-check: the other closed forms (Andreff's linear one is the least accurate on
    # rendered views, scripts/bench_calibration.py --only hand-eye, so it checks only itself).
    for n, m in HAND_EYE_METHODS.items():
        if n != method and n != "andreff":
            try:
                others.append(_solve(F, B, m))
            except cv2.error:
                others.append(np.full((4, 4), np.nan))
    d_other = [transform_distance(X, Y) if np.all(np.isfinite(Y)) else (math.inf, math.inf)
               for Y in others]
    Tt = np.array([F[k] @ X @ B[k] for k in range(len(F))])
    Tm = _mean_transform(Tt)
    res = np.array([transform_distance(Tm, T) for T in Tt])
    st_rms: dict[str, float] = {}
    all_sq = []
    for k, v in enumerate(views):
        T_t_in_c = invert_transform(F[k] @ X) @ Tm
        proj, _ = cv2.projectPoints(v.object_m.astype(np.float64), cv2.Rodrigues(T_t_in_c[:3, :3])[0],
                                    T_t_in_c[:3, 3], K, dist)
        sq = np.sum((proj.reshape(-1, 2) - v.image_px) ** 2, axis=1)
        st_rms[v.name] = float(np.sqrt(sq.mean()))
        all_sq.append(sq)
    he = HandEyeCalibration(
        X, method, len(F),
        (float(np.sqrt(np.mean(res[:, 0] ** 2))), float(res[:, 0].max())),
        (float(np.sqrt(np.mean(res[:, 1] ** 2))), float(res[:, 1].max())),
        float(np.sqrt(np.concatenate(all_sq).mean())), st_rms,
        max((d[0] for d in d_other), default=0.0), max((d[1] for d in d_other), default=0.0),
        spread, axis, Tm)
    if not check:
        return he
    if len(F) < HAND_EYE_RECOMMENDED_STATIONS:
        he.warnings.append(f"{len(F)} stations: the docs recommend "
                           f"{HAND_EYE_RECOMMENDED_STATIONS}")
    med = float(np.median(list(st_rms.values())))
    worst = [f"{n} ({e:.2f} px)" for n, e in st_rms.items() if e > max(3 * med, 1.0)]
    if worst:
        he.warnings.append(f"stations inconsistent with the others (a flange pose not at the "
                           f"view's time, or the target moved?): {', '.join(worst)}")
    if he.method_spread_mm > 2.0 or he.method_spread_deg > 0.5:
        he.warnings.append(f"OpenCV's hand-eye methods disagree by up to "
                           f"{he.method_spread_mm:.1f} mm / {he.method_spread_deg:.2f} degrees: "
                           "the poses or the views are inconsistent")
    return he


__all__ = [
    "CAMERA_MIN_VIEWS",
    "CAMERA_RECOMMENDED_VIEWS",
    "HAND_EYE_METHODS",
    "HAND_EYE_MIN_STATIONS",
    "HAND_EYE_RECOMMENDED_STATIONS",
    "Board",
    "BoardView",
    "CalibrationError",
    "CameraCalibration",
    "HandEyeCalibration",
    "calibrate_camera",
    "calibrate_hand_eye",
    "coverage",
    "rotation_spread",
    "target_pose",
    "tilt_spread",
    "transform_distance",
]
