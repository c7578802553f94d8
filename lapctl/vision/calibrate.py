"""``lapctl calibrate camera`` and ``lapctl calibrate hand-eye`` (docs/vision.md section 9).

``camera``: target views from ``--images DIR`` or a live ``--source KIND:URI`` (distinct views
kept as they come) -> :func:`lapctl.vision.calibration.calibrate_camera` -> a TOML fragment with
``[lens]`` (the vision file's table: the real, distorted lens) and ``[camera]`` (the daemon's
pinhole camera of the keypoints: the lens's intrinsics, its focal length reduced if the
undistorted field would not fit the wire's keypoint field).

``hand-eye``: flange poses (``--poses`` CSV/JSON, one row per image, or ``--joints`` a recording
with ``--images`` named by capture time) and the target views there, the lens from ``--vision``
-> :func:`lapctl.vision.calibration.calibrate_hand_eye` -> a ``[camera]`` fragment with
``camera_in_flange_xyz_m`` and ``camera_in_flange_rpy_rad``.

Both print the figures and the conditioning, write a PNG to look at beside the fragment, and
refuse (exit 2, nothing written) a set that cannot give a trustworthy answer.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import math
import re
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

# cv2 and the solvers load when a calibration runs, not when ``lapctl``'s parser is built.
if TYPE_CHECKING:
    from lapctl.vision.calibration import (
        Board,
        BoardView,
        CameraCalibration,
        HandEyeCalibration,
    )

Array = NDArray[np.float64]
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
#: A live view is kept when its board outline moved by this share of the image from every
#: view kept before (position, scale and perspective all move the outline).
NEW_VIEW_FRACTION = 0.04
#: hand-eye from a recording: the joint state nearest the image's capture time must be this
#: close [s], and the arm still within this window around it [s] (moved less than STILL_RAD).
MAX_STAMP_GAP_S = 0.05
STILL_WINDOW_S = 0.2
STILL_RAD = 2e-4


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``camera`` and ``hand-eye`` (on ``lapctl calibrate``'s parser)."""
    p.add_argument("--target", help="camera/hand-eye: the board, checkerboard:COLSxROWS:SQUARE_MM "
                   "or charuco:COLSxROWS:SQUARE_MM:MARKER_MM[:DICT] (squares, not corners)")
    p.add_argument("--images", help="camera/hand-eye: a directory of target views (png, jpg...)")
    p.add_argument("--source", help="camera: a live source instead, file:PATH, v4l2:/dev/videoN "
                   "or pipeline:STRING")
    p.add_argument("--views", type=int, default=None,
                   help="camera --source: distinct views to collect (default: the recommended "
                   "count, docs/vision.md)")
    p.add_argument("--max-frames", type=int, default=3000,
                   help="camera --source: give up after this many frames (3000)")
    p.add_argument("--coefficients", type=int, choices=(4, 5, 8), default=5,
                   help="camera: distortion coefficients, k1 k2 p1 p2 [k3 [k4 k5 k6]] (5)")
    p.add_argument("--min-tilt-deg", type=float, default=None,
                   help="camera: smallest accepted tilt spread of the views [deg] (default: "
                   "docs/vision.md)")
    p.add_argument("--vision", help="hand-eye: a TOML file with the [lens] table (the vision "
                   "file, or lapctl calibrate camera's fragment)")
    p.add_argument("--poses", help="hand-eye: flange poses per image, .csv (image, x_m, y_m, "
                   "z_m, roll_rad, pitch_rad, yaw_rad | qx, qy, qz, qw | q0..qN) or .json")
    p.add_argument("--method", choices=("tsai", "park", "horaud", "andreff", "daniilidis"),
                   default="park", help="hand-eye: OpenCV's solver (park)")
    p.add_argument("--min-rotation-deg", type=float, default=None,
                   help="hand-eye: smallest accepted rotation spread of the stations [deg] "
                   "(default: docs/vision.md)")


# --------------------------------------------------------------------------- inputs


def image_files(directory: str | Path) -> list[Path]:
    """The image files of ``directory``, in name order."""
    from lapctl.vision.calibration import CalibrationError

    d = Path(directory)
    if not d.is_dir():
        raise CalibrationError(f"--images {d}: not a directory")
    files = sorted(p for p in d.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise CalibrationError(f"--images {d}: no image files ({', '.join(IMAGE_SUFFIXES)})")
    return files


def read_image(path: Path) -> NDArray[Any]:
    """A BGR image; :class:`CalibrationError` when it does not decode."""
    import cv2

    from lapctl.vision.calibration import CalibrationError

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise CalibrationError(f"{path}: not a readable image")
    return np.asarray(img)


def _target(args: argparse.Namespace) -> Board:
    from lapctl.vision.calibration import Board, CalibrationError

    if not args.target:
        raise CalibrationError("--target is needed: checkerboard:COLSxROWS:SQUARE_MM or "
                               "charuco:COLSxROWS:SQUARE_MM:MARKER_MM[:DICT]")
    return Board.parse(args.target)


def views_from_images(files: list[Path], target: Board,
                      size: tuple[int, int] | None = None) -> tuple[list[BoardView],
                                                                    list[str], tuple[int, int]]:
    """``(views found, names of the images without the target, image size)``; refuses images
    of different sizes."""
    from tqdm import tqdm

    from lapctl.vision.calibration import CalibrationError

    if not files:
        raise CalibrationError("no target views to read")
    views, missing = [], []
    for f in tqdm(files, desc="target views", unit="image", disable=None, file=sys.stderr):
        img = read_image(f)
        s = (img.shape[1], img.shape[0])
        if size is None:
            size = s
        elif s != size:
            raise CalibrationError(f"{f.name} is {s[0]}x{s[1]}, the other views "
                                   f"{size[0]}x{size[1]}: one camera, one image size")
        v = target.detect(img, f.name)
        if v is None:
            missing.append(f.name)
        else:
            views.append(v)
    assert size is not None
    return views, missing, size


def _outline(v: BoardView, size: tuple[int, int]) -> Array:
    """The board's corners' extreme points as a signature of the view [image fractions]."""
    p = v.image_px / np.array(size, float)
    o = v.object_m[:, :2]
    idx = [int(np.argmin(o[:, 0] + o[:, 1])), int(np.argmax(o[:, 0] - o[:, 1])),
           int(np.argmax(o[:, 0] + o[:, 1])), int(np.argmax(o[:, 1] - o[:, 0]))]
    return p[idx].ravel()


def views_from_source(spec: str, target: Board, n_views: int,
                      max_frames: int) -> tuple[list[BoardView], int, tuple[int, int]]:
    """Up to ``n_views`` distinct views from a live source (or a video file): ``(views, frames
    read, size)``; a view is kept when its outline differs from every kept one."""
    from lapctl.vision.calibration import CalibrationError
    from lapctl.vision.config import SourceConfig
    from lapctl.vision.sources import CaptureSource, SourceEnded, SourceError

    kind, sep, uri = spec.partition(":")
    if not sep or kind not in ("file", "v4l2", "pipeline"):
        raise CalibrationError(f"--source {spec!r}: give file:PATH, v4l2:/dev/videoN or "
                               "pipeline:STRING")
    try:
        src = CaptureSource(SourceConfig(kind=kind, uri=uri, realtime=False))
    except SourceError as e:
        raise CalibrationError(f"--source: {e}") from e
    views: list[BoardView] = []
    sigs: list[Array] = []
    size: tuple[int, int] | None = None
    n = 0
    try:
        while n < max_frames and len(views) < n_views:
            try:
                f = src.read()
            except SourceEnded:
                break
            except SourceError as e:
                raise CalibrationError(f"--source: {e}") from e
            n += 1
            img = np.asarray(f.image)
            s = (img.shape[1], img.shape[0])
            if size is None:
                size = s
            elif s != size:
                raise CalibrationError(f"--source: frame {f.index} is {s[0]}x{s[1]}, the first "
                                       f"was {size[0]}x{size[1]}")
            v = target.detect(img, f"frame {f.index}")
            if v is None:
                continue
            sig = _outline(v, s)
            if any(float(np.max(np.abs(sig - o))) < NEW_VIEW_FRACTION for o in sigs):
                continue
            views.append(v)
            sigs.append(sig)
            print(f"view {len(views)}/{n_views} kept ({v.name}, {len(v.ids)} corners)",
                  file=sys.stderr)
    finally:
        src.close()
    if size is None:
        raise CalibrationError(f"--source {spec}: no frame")
    return views, n, size


# --------------------------------------------------------------------------- camera


def pinhole_for(cal: CameraCalibration, limits_cfg: Any) -> tuple[Array, float]:
    """``(P (3, 3), scale)``: the daemon's pinhole camera for the lens: its intrinsics, the
    focal lengths scaled down (about the principal point) until the undistorted image fits the
    wire's keypoint field; refuses a model that is not invertible over the image."""
    from lapctl.exceptions import ConfigError
    from lapctl.vision.calibration import CalibrationError
    from lapctl.vision.lens import Lens, check_lens
    from lapctl.wire.decode import keypoint_field
    from lapctl.wire.limits import WireLimits

    lim = WireLimits.from_config(limits_cfg)
    field = keypoint_field(lim)
    scale = 1.0
    for _ in range(40):
        P = cal.K.copy()
        P[0, 0] *= scale
        P[1, 1] *= scale
        P[0, 1] = 0.0
        lens = Lens(cal.K, cal.dist, P, cal.size)
        try:
            check_lens(lens, field)
            return P, scale
        except ConfigError as e:
            if "not invertible" in str(e):
                raise CalibrationError(
                    "the fitted distortion model folds over inside the image (not invertible): "
                    "use fewer --coefficients, or add views with the board near the image "
                    "corners") from e
        scale *= 0.97
    raise CalibrationError("no pinhole camera fits the undistorted image in the keypoint field")


def camera_fragment(cal: CameraCalibration, P: Array, header: list[str]) -> str:
    """The TOML fragment: ``[lens]`` for the vision file, ``[camera]`` for the daemon config."""
    d = ", ".join(f"{x:.8g}" for x in cal.dist)
    lines = [f"# {h}" for h in header]
    lines += [
        "# [lens] is the vision file's table (lapctl vision --vision FILE): the real lens.",
        "# [camera] merges into the daemon config's [camera]: the pinhole camera the keypoints",
        "# are published in (camera_in_flange_* and the depths stay as they are).",
        "[lens]",
        f"fx_px = {cal.K[0, 0]:.6f}", f"fy_px = {cal.K[1, 1]:.6f}",
        f"u0_px = {cal.K[0, 2]:.6f}", f"v0_px = {cal.K[1, 2]:.6f}",
        f"width_px = {cal.size[0]}", f"height_px = {cal.size[1]}",
        f"distortion = [{d}]",
        "",
        "[camera]",
        f"fx_px = {P[0, 0]:.6f}", f"fy_px = {P[1, 1]:.6f}",
        f"u0_px = {P[0, 2]:.6f}", f"v0_px = {P[1, 2]:.6f}",
        f"width_px = {cal.size[0]}", f"height_px = {cal.size[1]}",
        "",
    ]
    return "\n".join(lines)


def _plot_camera(path: Path, cal: CameraCalibration, views: list[BoardView]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.6), gridspec_kw={"width_ratios": [1.3, 1]})
    w, h = cal.size
    for k, v in enumerate(views):
        a.plot(v.image_px[:, 0], v.image_px[:, 1], ".", ms=2, color=plt.cm.tab20(k % 20))
    a.set_xlim(0, w)
    a.set_ylim(h, 0)
    a.set_aspect("equal")
    a.set_title(f"corners of {len(views)} views: {cal.coverage:.0%} of the image covered")
    names = list(cal.view_rms_px)
    b.bar(range(len(names)), [cal.view_rms_px[n] for n in names], color="tab:blue")
    b.set_xticks(range(len(names)), names, rotation=70, fontsize=7)
    b.set_ylabel("reprojection rms [px]")
    b.set_title(f"rms {cal.rms_px:.3f} px; tilt spread {cal.tilt_spread_deg:.1f} deg")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def run_camera(args: argparse.Namespace) -> int:
    """``lapctl calibrate camera``."""
    from lapctl.daemon.app import load
    from lapctl.vision.calibration import (
        CAMERA_MIN_TILT_SPREAD_DEG,
        CAMERA_RECOMMENDED_VIEWS,
        CalibrationError,
        calibrate_camera,
    )

    target = _target(args)
    if bool(args.images) == bool(args.source):
        raise CalibrationError("calibrate camera needs --images DIR or --source KIND:URI")
    cfg, _, _ = load(args.config)
    missing: list[str] = []
    if args.images:
        views, missing, size = views_from_images(image_files(args.images), target)
        m = len(views) + len(missing)
        what = f"{m} image{'s' if m != 1 else ''} in {args.images}"
    else:
        views, frames, size = views_from_source(args.source, target,
                                                args.views or CAMERA_RECOMMENDED_VIEWS,
                                                args.max_frames)
        what = f"{frames} frames of {args.source}"
    if missing:
        print(f"target not found in {len(missing)} image(s): {', '.join(missing)}",
              file=sys.stderr)
    if not views:
        raise CalibrationError(f"the target {target.spec} was found in none of the {what}: "
                               "check --target (squares, not inner corners) and the focus")
    tilt = CAMERA_MIN_TILT_SPREAD_DEG if args.min_tilt_deg is None else args.min_tilt_deg
    cal = calibrate_camera(views, size, args.coefficients, min_tilt_spread_deg=tilt)
    P, scale = pinhole_for(cal, cfg.model_copy(update={"camera": cfg.camera.model_copy(update={
        "fx_px": float(cal.K[0, 0]), "fy_px": float(cal.K[1, 1]), "u0_px": float(cal.K[0, 2]),
        "v0_px": float(cal.K[1, 2]), "width_px": size[0], "height_px": size[1]})}))
    worst = max(cal.view_rms_px, key=lambda k: cal.view_rms_px[k])
    sd = cal.std_intrinsics_px
    summary = [
        f"{cal.views} views ({cal.corners} corners) of {target.spec} from {what}",
        f"reprojection rms {cal.rms_px:.3f} px (worst view {worst} "
        f"{cal.view_rms_px[worst]:.3f} px)",
        f"tilt spread {cal.tilt_spread_deg:.1f} deg (largest {cal.tilt_max_deg:.1f}); corners "
        f"in {cal.coverage:.0%} of the image; OpenCV's sigma fx {sd[0]:.2f} fy {sd[1]:.2f} "
        f"u0 {sd[2]:.2f} v0 {sd[3]:.2f} px",
    ]
    if scale < 1.0:
        summary.append(f"[camera] focal length {scale:.3f} x the lens's: the undistorted image "
                       "then fits the keypoint field")
    K = cal.K
    print(f"fx {K[0, 0]:.3f} fy {K[1, 1]:.3f} u0 {K[0, 2]:.3f} v0 {K[1, 2]:.3f} px; distortion "
          f"[{', '.join(f'{x:.5g}' for x in cal.dist)}]")
    for s in summary:
        print(s)
    for wn in cal.warnings:
        print(f"lapctl calibrate camera: {wn}", file=sys.stderr)
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    out = Path(args.out)
    out.write_text(camera_fragment(cal, P, [f"lapctl calibrate camera, {stamp}", *summary]),
                   encoding="utf-8")
    png = out.with_suffix(".png")
    _plot_camera(png, cal, views)
    print(f"{out}: written (and {png.name})")
    return 0


# --------------------------------------------------------------------------- hand-eye


def _pose(xyz: Any, rpy: Any = None, quat: Any = None) -> Array:
    from scipy.spatial.transform import Rotation

    from lapctl.kinematics.transforms import make_transform, rpy_to_matrix

    t = np.asarray(xyz, float)
    R = rpy_to_matrix(list(rpy)) if rpy is not None else \
        np.asarray(Rotation.from_quat(np.asarray(quat, float)).as_matrix(), float)
    return make_transform(R, t)


def read_poses(path: str | Path, fk: Any, n_joints: int) -> list[tuple[str, Array]]:
    """``[(image name, T_flange_in_base)]`` of a CSV or JSON poses file (docs/vision.md 9.2);
    joint angles go through ``fk`` (``q -> T_flange_in_base``)."""
    from lapctl.vision.calibration import CalibrationError

    p = Path(path)
    out: list[tuple[str, Array]] = []

    def row(img: Any, where: str, T: Any = None, xyz: Any = None, rpy: Any = None,
            quat: Any = None, q: Any = None) -> None:
        try:
            if T is not None:
                M = np.asarray(T, float)
                if M.shape != (4, 4):
                    raise ValueError("T_flange_in_base must be 4x4")
            elif q is not None:
                qa = np.asarray(q, float)
                if qa.shape != (n_joints,):
                    raise ValueError(f"{qa.size} joint angles, the arm has {n_joints}")
                M = np.asarray(fk(qa), float)
            elif xyz is not None and (rpy is not None or quat is not None):
                M = _pose(xyz, rpy, quat)
            else:
                raise ValueError("no pose: give T_flange_in_base, xyz_m with rpy_rad or "
                                 "quat_xyzw, or q_rad")
        except (TypeError, ValueError) as e:
            raise CalibrationError(f"{p}: {where}: {e}") from e
        if not isinstance(img, str) or not img:
            raise CalibrationError(f"{p}: {where}: no image name")
        if not np.all(np.isfinite(M)):
            raise CalibrationError(f"{p}: {where}: a non-finite pose")
        out.append((img, M))

    if p.suffix == ".json":
        try:
            data = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            raise CalibrationError(f"{p}: cannot read the poses: {e}") from e
        if not isinstance(data, list):
            raise CalibrationError(f"{p}: the poses must be a JSON list of objects")
        for k, d in enumerate(data):
            if not isinstance(d, dict):
                raise CalibrationError(f"{p}: entry {k} is not an object")
            row(d.get("image"), f"entry {k}", d.get("T_flange_in_base"), d.get("xyz_m"),
                d.get("rpy_rad"), d.get("quat_xyzw"), d.get("q_rad"))
    elif p.suffix == ".csv":
        try:
            with p.open(newline="", encoding="utf-8") as f:
                rows = list(csv.DictReader(f))
        except (OSError, csv.Error, UnicodeDecodeError) as e:
            raise CalibrationError(f"{p}: cannot read the poses: {e}") from e
        for k, r in enumerate(rows, start=2):
            def col(*names: str, r: dict[str, str] = r, k: int = k) -> list[float] | None:
                if not all(n in r and r[n] not in (None, "") for n in names):
                    return None
                try:
                    return [float(r[n]) for n in names]
                except ValueError as e:
                    raise CalibrationError(f"{p}: line {k}: {e}") from e

            qn = [f"q{j}" for j in range(n_joints)]
            row(r.get("image"), f"line {k}", xyz=col("x_m", "y_m", "z_m"),
                rpy=col("roll_rad", "pitch_rad", "yaw_rad"), quat=col("qx", "qy", "qz", "qw"),
                q=col(*qn))
    else:
        raise CalibrationError(f"{p}: the poses must be a .csv or .json file")
    if not out:
        raise CalibrationError(f"{p}: no poses")
    return out


_STAMP = re.compile(r"(\d{10,})")


def poses_from_recording(recording: str, files: list[Path], fk: Any,
                         n_joints: int) -> tuple[list[tuple[str, Array]], list[str]]:
    """``([(image, T_flange_in_base)], refused)``: each image's capture time from its name (the
    last run of 10+ digits, ns), the recorded joint state nearest in time; refused when none is
    within 50 ms or the arm moved around it."""
    from lapctl.recorder.reader import read_recordings, recording_files
    from lapctl.vision.calibration import CalibrationError

    rows = [(t, m.get("q")) for _, t, m in read_recordings(recording_files([Path(recording)]),
                                                           channels=["in/joint_state"])]
    ok = [(t, np.asarray(q, float)) for t, q in rows
          if isinstance(q, list) and len(q) == n_joints]
    if not ok:
        raise CalibrationError(f"{recording}: no in/joint_state with {n_joints} joints")
    ts = np.array([t for t, _ in ok], np.int64)
    order = np.argsort(ts)
    ts = ts[order]
    Q = np.array([ok[i][1] for i in order])
    out, refused = [], []
    for f in files:
        m = _STAMP.findall(f.stem)
        if not m:
            raise CalibrationError(f"{f.name}: no capture time in the name (give the images "
                                   "as <capture_ns>.png, or use --poses)")
        t = int(m[-1])
        k = int(np.clip(np.searchsorted(ts, t), 1, len(ts) - 1))
        k = k if abs(int(ts[k]) - t) < abs(int(ts[k - 1]) - t) else k - 1
        gap = abs(int(ts[k]) - t) * 1e-9
        if gap > MAX_STAMP_GAP_S:
            refused.append(f"{f.name} (nearest joint state {gap * 1e3:.0f} ms away)")
            continue
        win = np.abs(ts - t) <= STILL_WINDOW_S * 1e9
        moved = float(np.max(np.ptp(Q[win], axis=0))) if np.any(win) else 0.0
        if moved > STILL_RAD:
            refused.append(f"{f.name} (the arm moved {math.degrees(moved):.3f} deg around it)")
            continue
        if not np.all(np.isfinite(Q[k])):
            refused.append(f"{f.name} (a non-finite joint state)")
            continue
        out.append((f.name, np.asarray(fk(Q[k]), float)))
    return out, refused


def matrix_to_rpy(R: Array) -> Array:
    """Roll-pitch-yaw (fixed X, Y, Z axes: ``R = Rz(yaw) Ry(pitch) Rx(roll)``) [rad]."""
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_matrix(R).as_euler("xyz"), float)


def hand_eye_fragment(he: HandEyeCalibration, header: list[str]) -> str:
    """The ``[camera]`` fragment with ``camera_in_flange_*``."""
    t = he.T_camera_in_flange[:3, 3]
    rpy = matrix_to_rpy(he.T_camera_in_flange[:3, :3])
    lines = [f"# {h}" for h in header]
    lines += ["# Merge into the daemon config's [camera] (the intrinsics stay as they are).",
              "[camera]",
              f"camera_in_flange_xyz_m = [{t[0]:.6f}, {t[1]:.6f}, {t[2]:.6f}]",
              f"camera_in_flange_rpy_rad = [{rpy[0]:.6f}, {rpy[1]:.6f}, {rpy[2]:.6f}]", ""]
    return "\n".join(lines)


def _plot_hand_eye(path: Path, he: HandEyeCalibration) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(he.station_rms_px)
    fig, a = plt.subplots(figsize=(8, 4))
    a.bar(range(len(names)), [he.station_rms_px[n] for n in names], color="tab:orange")
    a.set_xticks(range(len(names)), names, rotation=70, fontsize=7)
    a.set_ylabel("reprojection through the common target pose [px]")
    a.set_title(f"{he.stations} stations: target in base rms {he.residual_mm[0]:.3f} mm, "
                f"{he.residual_deg[0]:.3f} deg; rotation spread {he.rotation_spread_deg:.1f} deg",
                fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _lens_from(path: str) -> Any:
    from pydantic import ValidationError

    from lapctl.config.load import read_toml, validation_problems
    from lapctl.exceptions import ConfigError
    from lapctl.resources import resolve_ref
    from lapctl.vision.config import LensConfig

    p = resolve_ref(path, Path.cwd())
    data = read_toml(p)
    if "lens" not in data:
        raise ConfigError(f"{p}: no [lens] table (lapctl calibrate camera writes one)")
    try:
        return LensConfig.model_validate(data["lens"])
    except ValidationError as e:
        raise ConfigError(f"{p}: [lens]", [(f"lens.{a}", b) for a, b in
                                            validation_problems(e)]) from e


def run_hand_eye(args: argparse.Namespace) -> int:
    """``lapctl calibrate hand-eye``."""
    from lapctl.daemon.app import load
    from lapctl.kinematics.dh import DHArm
    from lapctl.kinematics.rcm import hand_eye
    from lapctl.vision.calibration import (
        HAND_EYE_MIN_ROTATION_SPREAD_DEG,
        CalibrationError,
        calibrate_hand_eye,
        transform_distance,
    )
    from lapctl.vision.lens import camera_matrix

    target = _target(args)
    if target.symmetric:
        raise CalibrationError(
            f"target {target.spec}: a checkerboard with both counts odd or both even looks the "
            "same turned by half a turn, so its pose is ambiguous: use one with an odd and an "
            "even count of squares, or ChArUco")
    if not args.vision:
        raise CalibrationError("calibrate hand-eye needs --vision FILE with the [lens] table "
                               "(lapctl calibrate camera's fragment or the vision file)")
    if bool(args.poses) == bool(args.joints):
        raise CalibrationError("calibrate hand-eye needs --poses FILE or --joints RECORDING "
                               "(with --images)")
    cfg, cpath, _ = load(args.config)
    lc = _lens_from(args.vision)
    K = camera_matrix(lc.fx_px, lc.fy_px, lc.u0_px, lc.v0_px)
    dist = np.asarray(lc.distortion, float)
    arm = DHArm.from_config(cfg.robot)
    n = cfg.robot.n_joints
    refused: list[str] = []
    if args.poses:
        poses = read_poses(args.poses, arm.fk, n)
        base = Path(args.images) if args.images else Path(args.poses).parent
        files = [base / name for name, _ in poses]
        gone = [f.name for f in files if not f.is_file()]
        if gone:
            raise CalibrationError(f"{args.poses}: image(s) not found in {base}: "
                                   f"{', '.join(gone)}")
    else:
        if not args.images:
            raise CalibrationError("--joints needs --images DIR (named by capture time, ns)")
        poses, refused = poses_from_recording(args.joints, image_files(args.images), arm.fk, n)
        files = [Path(args.images) / name for name, _ in poses]
    if refused:
        print(f"no still flange pose for {len(refused)} image(s): {'; '.join(refused)}",
              file=sys.stderr)
    views, missing, size = views_from_images(files, target)
    if size != (lc.width_px, lc.height_px):
        raise CalibrationError(f"the views are {size[0]}x{size[1]}, the lens is calibrated for "
                               f"{lc.width_px}x{lc.height_px}")
    if missing:
        print(f"target not found in {len(missing)} image(s) (station dropped): "
              f"{', '.join(missing)}", file=sys.stderr)
    found = {v.name for v in views}
    F = np.array([T for name, T in poses if Path(name).name in found]).reshape(-1, 4, 4)
    he = calibrate_hand_eye(F, views, K, dist, args.method,
                            min_rotation_spread_deg=HAND_EYE_MIN_ROTATION_SPREAD_DEG
                            if args.min_rotation_deg is None else args.min_rotation_deg)
    X = he.T_camera_in_flange
    rpy = matrix_to_rpy(X[:3, :3])
    mm_old, deg_old = transform_distance(hand_eye(cfg), X)
    summary = [
        f"{he.stations} stations of {target.spec} ({args.method}); lens from {args.vision}",
        f"target in base from each station: rms {he.residual_mm[0]:.3f} mm (max "
        f"{he.residual_mm[1]:.3f}), {he.residual_deg[0]:.3f} deg (max {he.residual_deg[1]:.3f}); "
        f"corners through the common pose {he.reprojection_rms_px:.3f} px rms",
        f"rotation spread {he.rotation_spread_deg:.1f} deg; the other OpenCV methods within "
        f"{he.method_spread_mm:.3f} mm, {he.method_spread_deg:.3f} deg",
    ]
    t = X[:3, 3]
    print(f"camera in flange: xyz [{t[0]:.5f}, {t[1]:.5f}, {t[2]:.5f}] m, rpy "
          f"[{rpy[0]:.5f}, {rpy[1]:.5f}, {rpy[2]:.5f}] rad")
    for s in summary:
        print(s)
    print(f"against {cpath}'s: {mm_old:.2f} mm, {deg_old:.3f} deg")
    for wn in he.warnings:
        print(f"lapctl calibrate hand-eye: {wn}", file=sys.stderr)
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    out = Path(args.out)
    out.write_text(hand_eye_fragment(he, [f"lapctl calibrate hand-eye, {stamp}", *summary]),
                   encoding="utf-8")
    png = out.with_suffix(".png")
    _plot_hand_eye(png, he)
    print(f"{out}: written (and {png.name})")
    return 0


def run(args: argparse.Namespace) -> int:
    """``camera`` or ``hand-eye``."""
    return run_camera(args) if args.what == "camera" else run_hand_eye(args)


__all__ = [
    "add_arguments",
    "camera_fragment",
    "hand_eye_fragment",
    "image_files",
    "matrix_to_rpy",
    "pinhole_for",
    "poses_from_recording",
    "read_poses",
    "run",
    "run_camera",
    "run_hand_eye",
    "views_from_images",
    "views_from_source",
]
