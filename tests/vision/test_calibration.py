"""``lapctl calibrate camera`` / ``hand-eye`` on rendered views with a known truth.

The views are drawn through the simulated endoscope's lens (k1 -0.38, k2 0.16, k3 -0.03, f 1050
px, 1280 x 1024) by :class:`lapctl.vision.calibration_views.ViewRenderer`; the truth is that
lens and ``cv2.projectPoints`` of the board. The recommended sets (15 views, 12 stations) must
give the intrinsics within 0.5% and the hand-eye within 1 mm and 0.2 degrees; the degenerate
sets, which plain OpenCV solves wrongly with a small residual (shown here too), are refused.
"""

from __future__ import annotations

import csv
import json
import math
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from lapctl.cli import main
from lapctl.config import LapctlConfig, RecorderConfig
from lapctl.config.load import config_from_dict, read_toml
from lapctl.kinematics.dh import DHArm
from lapctl.kinematics.transforms import (
    invert_transform,
    make_transform,
    rotation_log,
    rpy_to_matrix,
)
from lapctl.recorder.recorder import Recorder
from lapctl.vision.calibrate import matrix_to_rpy
from lapctl.vision.calibration import (
    Board,
    CalibrationError,
    calibrate_camera,
    calibrate_hand_eye,
    rotation_spread,
)
from lapctl.vision.calibration_views import (
    CAMERA_IN_FLANGE,
    SIM_DIST,
    SIM_K,
    SIM_SIZE,
    ViewRenderer,
    camera_views,
    hand_eye_stations,
    model_error_px,
)
from lapctl.vision.config import VisionConfig, vision_config_from_dict
from lapctl.vision.lens import Lens, check_lens
from lapctl.wire.decode import keypoint_field
from lapctl.wire.limits import WireLimits

K_TRUE, DIST_TRUE, SIZE = SIM_K, SIM_DIST, SIM_SIZE
CHECKER = "checkerboard:10x7:5"
CHARUCO = "charuco:10x7:5:3.5"
X_TRUE = CAMERA_IN_FLANGE


@pytest.fixture(scope="module")
def checker() -> ViewRenderer:
    return ViewRenderer(K_TRUE, DIST_TRUE, SIZE, Board.parse(CHECKER))


@pytest.fixture(scope="module")
def recommended_dir(checker: ViewRenderer, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The docs' recommended camera set: 15 views, tilted 20-40 degrees, across the image."""
    d = tmp_path_factory.mktemp("views")
    for k, T in enumerate(camera_views(checker, 15)):
        cv2.imwrite(str(d / f"view{k:02d}.png"), checker.render(T, seed=k))
    return d


def _within(K: np.ndarray, frac: float = 0.005) -> None:
    for est, true, what in ((K[0, 0], 1050.0, "fx"), (K[1, 1], 1050.0, "fy"),
                            (K[0, 2], 640.0, "u0"), (K[1, 2], 512.0, "v0")):
        assert abs(est - true) <= frac * true, (what, est)


# --------------------------------------------------------------------------- camera


def test_rendered_corners_are_where_projectpoints_puts_them(checker: ViewRenderer) -> None:
    """The renderer and the detector against the independent truth (cv2.projectPoints)."""
    T = camera_views(checker, 3)[2]
    v = checker.target.detect(checker.render(T, seed=1))
    assert v is not None and len(v.ids) == 54
    err = np.hypot(*(v.image_px - checker.corners_px(T)[v.ids]).T)
    assert err.max() < 0.35 and float(np.median(err)) < 0.15


@pytest.mark.parametrize("roll_deg", [0.0, 45.0, 90.0, 135.0, 180.0, 225.0, 270.0, 315.0])
def test_checkerboard_corners_keep_the_board_s_order(checker: ViewRenderer,
                                                     roll_deg: float) -> None:
    """The board turned in its plane: corner k is the board's corner k (not its half-turn or
    mirror image), as a pose for hand-eye needs; a ChArUco board's ids give that by itself."""
    T = camera_views(checker, 1, seed=4, distance_m=(0.10, 0.11))[0]
    c = np.array([0.025, 0.0175, 0.0])
    R = cv2.Rodrigues(T[:3, :3] @ np.array([0.0, 0.0, math.radians(roll_deg)]))[0]
    T2 = T.copy()
    T2[:3, :3] = R @ T[:3, :3]
    T2[:3, 3] = T[:3, 3] + T[:3, :3] @ c - T2[:3, :3] @ c
    assert checker.fits(T2)
    v = checker.target.detect(checker.render(T2, seed=2))
    assert v is not None
    err = np.hypot(*(v.image_px - checker.corners_px(T2)[v.ids]).T)
    assert err.max() < 0.5


def test_camera_from_the_recommended_views(recommended_dir: Path, default_config_path: Path,
                                           tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cam.toml"
    rc = main(["calibrate", "camera", "--images", str(recommended_dir), "--target", CHECKER,
               "--config", str(default_config_path), "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "15 views (810 corners)" in text and "reprojection rms" in text
    frag = tomllib.loads(out.read_text())
    lens = frag["lens"]
    K = np.array([[lens["fx_px"], 0, lens["u0_px"]], [0, lens["fy_px"], lens["v0_px"]], [0, 0, 1]])
    _within(K)
    assert model_error_px(K, np.asarray(lens["distortion"])) < 1.0
    assert (lens["width_px"], lens["height_px"]) == SIZE and len(lens["distortion"]) == 5
    assert out.with_suffix(".png").stat().st_size > 10_000
    # [camera] merges into the daemon config, [lens] into the vision file; the node accepts them.
    data = read_toml(default_config_path)
    data["camera"].update(frag["camera"])
    cfg = config_from_dict(data)
    assert cfg.camera.fx_px == pytest.approx(lens["fx_px"])
    vdata = read_toml(Path(__file__).resolve().parents[2] / "configs" / "vision" / "sim.toml")
    vdata["lens"] = lens
    vcfg: VisionConfig = vision_config_from_dict(vdata)
    check_lens(Lens.from_config(vcfg.lens, cfg.camera, vcfg.undistort),
               keypoint_field(WireLimits.from_config(cfg)))


def test_charuco_views_and_a_video_source(checker: ViewRenderer, tmp_path: Path) -> None:
    """ChArUco from a live source (a raw video, each view held for 2 frames, the board out of
    view between): the distinct views are kept, the intrinsics within 0.5%."""
    r = ViewRenderer(K_TRUE, DIST_TRUE, SIZE, Board.parse(CHARUCO))
    video = tmp_path / "board.avi"
    wr = cv2.VideoWriter(str(video), 0, 30.0, SIZE)  # uncompressed (within 5 levels: YUV)
    assert wr.isOpened()
    blank = np.full((SIZE[1], SIZE[0], 3), 90, np.uint8)
    for k, T in enumerate(camera_views(r, 15, seed=3)):
        img = r.render(T, seed=k)
        wr.write(img)
        wr.write(img)
        wr.write(blank)
    wr.release()
    from lapctl.vision.calibrate import views_from_source

    views, frames, size = views_from_source(f"file:{video}", r.target, 15, 1000)
    assert size == SIZE and len(views) == 15 and frames == 43  # stops at the 15th
    cal = calibrate_camera(views, size)
    _within(cal.K)
    assert model_error_px(cal.K, cal.dist) < 1.0


def test_fronto_parallel_views_are_refused(checker: ViewRenderer, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    views = [checker.target.detect(checker.render(T, seed=k), f"v{k}")
             for k, T in enumerate(camera_views(checker, 12, seed=5, tilt_deg=(0.0, 3.0)))]
    assert all(v is not None for v in views)
    plain = calibrate_camera([v for v in views if v is not None], SIZE, check=False)
    # What the refusal prevents: a focal length far off, at a residual that looks perfect.
    assert abs(plain.K[0, 0] / 1050.0 - 1.0) > 0.05 and plain.rms_px < 0.15
    with pytest.raises(CalibrationError, match=r"fronto-parallel.*Add views: tilt the board"):
        calibrate_camera([v for v in views if v is not None], SIZE)
    d = tmp_path / "fronto"
    d.mkdir()
    for k, T in enumerate(camera_views(checker, 9, seed=5, tilt_deg=(0.0, 3.0))):
        cv2.imwrite(str(d / f"f{k}.png"), checker.render(T, seed=k))
    out = tmp_path / "none.toml"
    assert main(["calibrate", "camera", "--images", str(d), "--target", CHECKER,
                 "--out", str(out)]) == 2
    assert "too close to fronto-parallel" in capsys.readouterr().err and not out.exists()


def test_tilts_about_one_axis_and_a_centred_board_are_refused(checker: ViewRenderer) -> None:
    tg = checker.target
    one_axis = []
    for k, T in enumerate(camera_views(checker, 10, seed=1, tilt_deg=(0.0, 2.0))):
        # Every view turned about the camera's x axis only (top or bottom edge away).
        R = cv2.Rodrigues(np.array([math.radians(30.0 * (-1) ** k), 0.0, 0.0]))[0]
        c = np.array([0.025, 0.0175, 0.0])
        T2 = T.copy()
        T2[:3, :3] = R @ T[:3, :3]
        T2[:3, 3] = T[:3, 3] + T[:3, :3] @ c - T2[:3, :3] @ c
        if checker.fits(T2):
            one_axis.append(tg.detect(checker.render(T2, seed=k), f"v{k}"))
    assert len(one_axis) >= 8
    with pytest.raises(CalibrationError, match="about its vertical axis"):
        calibrate_camera([v for v in one_axis if v is not None], SIZE)
    centred = [tg.detect(checker.render(T, seed=k), f"c{k}")
               for k, T in enumerate(camera_views(checker, 10, seed=2, spread=0.0,
                                                  distance_m=(0.11, 0.12)))]
    with pytest.raises(CalibrationError, match=r"cover \d+% of the image.*board in the .*top-left"):
        calibrate_camera([v for v in centred if v is not None], SIZE)


def test_too_few_views_no_target_and_bad_specs(recommended_dir: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    few = tmp_path / "few"
    few.mkdir()
    for f in sorted(recommended_dir.iterdir())[:5]:
        (few / f.name).write_bytes(f.read_bytes())
    cv2.imwrite(str(few / "blank.png"), np.full((SIZE[1], SIZE[0], 3), 90, np.uint8))
    out = tmp_path / "x.toml"
    base = ["calibrate", "camera", "--out", str(out)]
    assert main([*base, "--images", str(few), "--target", CHECKER]) == 2
    err = capsys.readouterr().err
    assert "target not found in 1 image(s): blank.png" in err
    assert "5 views with the target found: need at least 8" in err
    # The wrong board (inner corners given instead of squares): found nowhere, said so (one
    # image: OpenCV searches a wrong pattern size for about 2 s of CPU per image).
    one = tmp_path / "one"
    one.mkdir()
    f0 = sorted(recommended_dir.iterdir())[0]
    (one / f0.name).write_bytes(f0.read_bytes())
    assert main([*base, "--images", str(one), "--target", "checkerboard:9x6:5"]) == 2
    assert "found in none of the 1 image in" in capsys.readouterr().err
    for spec in ("checkerboard:10x7", "charuco:10x7:5", "dots:10x7:5", "charuco:10x7:5:6",
                 "charuco:10x7:5:3:DICT_NOPE"):
        assert main([*base, "--images", str(few), "--target", spec]) == 2, spec
        assert "target" in capsys.readouterr().err
    assert main([*base, "--images", str(tmp_path / "nowhere"), "--target", CHECKER]) == 2
    assert "not a directory" in capsys.readouterr().err
    assert not out.exists()


# --------------------------------------------------------------------------- hand-eye


def _distance(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    d = invert_transform(A) @ B
    return (float(np.linalg.norm(A[:3, 3] - B[:3, 3])) * 1e3,
            math.degrees(float(np.linalg.norm(rotation_log(d[:3, :3])))))


def _board_in_base(arm: DHArm, q: np.ndarray, r: ViewRenderer) -> np.ndarray:
    """The target fixed 11 cm in front of the camera at ``q``, facing it."""
    tg = r.target
    c = np.array([tg.cols * tg.square_m / 2, tg.rows * tg.square_m / 2, 0.0])
    return arm.fk(q) @ X_TRUE @ make_transform(np.eye(3), np.array([0.0, 0.0, 0.11]) - c)


def _ik(arm: DHArm, F: np.ndarray, q0: np.ndarray) -> np.ndarray:
    """Joint angles whose flange pose is ``F`` (damped, step-limited Newton from ``q0``)."""
    q = q0.copy()
    for _ in range(200):
        T = arm.fk(q)
        e = np.r_[F[:3, 3] - T[:3, 3], rotation_log(F[:3, :3] @ T[:3, :3].T)]
        if np.linalg.norm(e) < 1e-12:
            break
        J = arm.jacobian(q)
        dq = J.T @ np.linalg.solve(J @ J.T + 1e-6 * np.eye(6), e)
        q = q + dq * min(1.0, 0.1 / float(np.linalg.norm(dq)))
    assert np.linalg.norm(e) < 1e-9
    return q


def _write_csv(path: Path, F: np.ndarray, names: list[str]) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["image", "x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad"])
        for n, T in zip(names, F, strict=True):
            w.writerow([n, *T[:3, 3], *matrix_to_rpy(T[:3, :3])])


def test_hand_eye_from_a_poses_file(checker: ViewRenderer, cfg: LapctlConfig,
                                    default_config_path: Path, tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    """12 stations (the docs' count), flange poses in a CSV: within 1 mm and 0.2 degrees; the
    fragment merges into the config; the JSON form of the same poses gives the same answer."""
    arm = DHArm.from_config(cfg.robot)
    Tb = _board_in_base(arm, np.asarray(cfg.robot.q_home_rad), checker)
    F, B = hand_eye_stations(checker, X_TRUE, Tb, 12, seed=1)
    d = tmp_path / "he"
    d.mkdir()
    names = [f"s{k:02d}.png" for k in range(len(F))]
    for k, (n, T) in enumerate(zip(names, B, strict=True)):
        cv2.imwrite(str(d / n), checker.render(T, seed=10 + k))
    _write_csv(d / "poses.csv", F, names)
    lens = tmp_path / "lens.toml"
    lens.write_text("[lens]\nfx_px = 1050.0\nfy_px = 1050.0\nu0_px = 640.0\nv0_px = 512.0\n"
                    "width_px = 1280\nheight_px = 1024\ndistortion = [-0.38, 0.16, 0.0, 0.0, "
                    "-0.03]\n")
    out = tmp_path / "he.toml"
    args = ["calibrate", "hand-eye", "--config", str(default_config_path), "--target", CHECKER,
            "--vision", str(lens), "--out", str(out)]
    assert main([*args, "--poses", str(d / "poses.csv")]) == 0
    text = capsys.readouterr().out
    assert "12 stations" in text and "rotation spread" in text
    cam = tomllib.loads(out.read_text())["camera"]
    X = make_transform(rpy_to_matrix(cam["camera_in_flange_rpy_rad"]), cam["camera_in_flange_xyz_m"])
    mm, deg = _distance(X_TRUE, X)
    assert mm < 1.0 and deg < 0.2, (mm, deg)
    data = read_toml(default_config_path)
    data["camera"].update(cam)
    assert config_from_dict(data).camera.camera_in_flange_xyz_m == pytest.approx(
        cam["camera_in_flange_xyz_m"])
    # The same stations as JSON 4x4 matrices.
    (d / "poses.json").write_text(json.dumps(
        [{"image": n, "T_flange_in_base": T.tolist()} for n, T in zip(names, F, strict=True)]))
    out2 = tmp_path / "he2.toml"
    assert main([*args[:-1], str(out2), "--poses", str(d / "poses.json")]) == 0
    cam2 = tomllib.loads(out2.read_text())["camera"]
    assert cam2["camera_in_flange_xyz_m"] == pytest.approx(cam["camera_in_flange_xyz_m"], abs=1e-6)


def test_hand_eye_from_a_recording(checker: ViewRenderer, cfg: LapctlConfig,
                                   default_config_path: Path, tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    """The arm stops at each station (joint states recorded at 100 Hz); the images are named by
    their capture time; an image taken while the arm moved, and one with no joint state near
    it, are refused by name; the rest gives the hand-eye within 1 mm and 0.2 degrees."""
    arm = DHArm.from_config(cfg.robot)
    q_home = np.asarray(cfg.robot.q_home_rad)
    Tb = _board_in_base(arm, q_home, checker)
    F_des, _ = hand_eye_stations(checker, X_TRUE, Tb, 12, seed=4)
    rec_dir = tmp_path / "rec"
    rec = Recorder(RecorderConfig(enabled=True, directory=rec_dir), metadata={}, fsync=False)
    img_dir = tmp_path / "img"
    img_dir.mkdir()
    t = 1_700_000_000_000_000_000
    q_prev = q_home
    seq = 0
    for k, Fd in enumerate(F_des):
        q = _ik(arm, Fd, q_home)
        for s in range(80):  # 0.3 s moving there, 0.5 s still
            qi = q_prev + (q - q_prev) * min(1.0, s / 30)
            rec.record("in/joint_state", t, {"v": 1, "seq": seq, "q": list(qi), "qd": [0.0] * 6})
            if s == 15 and k == 3:  # a view taken on the way
                cv2.imwrite(str(img_dir / f"{t}.png"), checker.render(
                    invert_transform(arm.fk(qi) @ X_TRUE) @ Tb, seed=99))
            t += 10_000_000
            seq += 1
        T_t_in_c = invert_transform(arm.fk(q) @ X_TRUE) @ Tb
        cv2.imwrite(str(img_dir / f"{t - 250_000_000}.png"), checker.render(T_t_in_c, seed=k))
        q_prev = q
    cv2.imwrite(str(img_dir / f"{t + 5_000_000_000}.png"), checker.render(T_t_in_c, seed=7))
    assert rec.close()
    out = tmp_path / "he.toml"
    rc = main(["calibrate", "hand-eye", "--config", str(default_config_path), "--target", CHECKER,
               "--vision", "lapctl:vision/sim.toml", "--joints", str(rec_dir), "--images",
               str(img_dir), "--out", str(out)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "no still flange pose for 2 image(s)" in cap.err
    assert "the arm moved" in cap.err and "ms away" in cap.err
    assert "12 stations" in cap.out
    cam = tomllib.loads(out.read_text())["camera"]
    X = make_transform(rpy_to_matrix(cam["camera_in_flange_rpy_rad"]), cam["camera_in_flange_xyz_m"])
    mm, deg = _distance(X_TRUE, X)
    assert mm < 1.0 and deg < 0.2, (mm, deg)


def test_rotations_about_one_axis_are_refused(checker: ViewRenderer, cfg: LapctlConfig) -> None:
    arm = DHArm.from_config(cfg.robot)
    Tb = _board_in_base(arm, np.asarray(cfg.robot.q_home_rad), checker)
    F, B = hand_eye_stations(checker, X_TRUE, Tb, 12, seed=2, degenerate=True)
    views = [checker.target.detect(checker.render(T, seed=k), f"s{k}") for k, T in enumerate(B)]
    assert all(v is not None for v in views)
    vv = [v for v in views if v is not None]
    # Plain OpenCV: far off, with residuals that look fine.
    plain = calibrate_hand_eye(F, vv, K_TRUE, DIST_TRUE, method="tsai", check=False)
    mm, _ = _distance(X_TRUE, plain.T_camera_in_flange)
    assert mm > 20.0 and plain.residual_mm[0] < 0.5 and plain.reprojection_rms_px < 1.0
    # The axis named is the camera's optical axis seen in the flange frame.
    axis = X_TRUE[:3, :3] @ np.array([0.0, 0.0, 1.0])
    spread, weak = rotation_spread(F)
    assert spread < 1.0 and abs(float(weak @ axis)) > 0.99
    with pytest.raises(CalibrationError, match=r"rotate about one axis only.*Add stations"):
        calibrate_hand_eye(F, vv, K_TRUE, DIST_TRUE)


def test_hand_eye_refusals(checker: ViewRenderer, cfg: LapctlConfig, tmp_path: Path,
                           capsys: pytest.CaptureFixture[str]) -> None:
    arm = DHArm.from_config(cfg.robot)
    Tb = _board_in_base(arm, np.asarray(cfg.robot.q_home_rad), checker)
    F, B = hand_eye_stations(checker, X_TRUE, Tb, 7, seed=3)
    views = [checker.target.detect(checker.render(T, seed=k), f"s{k}") for k, T in enumerate(B)]
    vv = [v for v in views if v is not None]
    assert len(vv) == 7
    with pytest.raises(CalibrationError, match="4 stations with the target found: need at least"):
        calibrate_hand_eye(F[:4], vv[:4], K_TRUE, DIST_TRUE)
    with pytest.raises(CalibrationError, match="7 target views for 6 flange poses"):
        calibrate_hand_eye(F[:6], vv, K_TRUE, DIST_TRUE)
    bad = F.copy()
    bad[2, :3, :3] *= 1.1
    with pytest.raises(CalibrationError, match="not a rigid transform"):
        calibrate_hand_eye(bad, vv, K_TRUE, DIST_TRUE)
    # A wrong lens (no distortion): the views' own reprojection says so, by name.
    with pytest.raises(CalibrationError, match="the lens does not explain these target views"):
        calibrate_hand_eye(F, vv, K_TRUE, np.zeros(5))
    # 7 stations pass, with the advice to take 12.
    he = calibrate_hand_eye(F, vv, K_TRUE, DIST_TRUE)
    assert any("recommend 12" in w for w in he.warnings)
    # The command line: a symmetric checkerboard, missing inputs, a broken poses file.
    base = ["calibrate", "hand-eye", "--out", str(tmp_path / "x.toml"), "--vision",
            "lapctl:vision/sim.toml"]
    assert main([*base, "--target", "checkerboard:9x7:5", "--poses", "p.csv"]) == 2
    assert "half a turn" in capsys.readouterr().err
    assert main([*base, "--target", CHECKER]) == 2
    assert "--poses FILE or --joints" in capsys.readouterr().err
    p = tmp_path / "p.csv"
    p.write_text("image,x_m,y_m,z_m,roll_rad,pitch_rad,yaw_rad\na.png,0,0,nan_or_text,0,0,0\n")
    assert main([*base, "--target", CHECKER, "--poses", str(p)]) == 2
    assert "line 2" in capsys.readouterr().err
    p.write_text("image,x_m,y_m,z_m\na.png,0,0,0\n")
    assert main([*base, "--target", CHECKER, "--poses", str(p)]) == 2
    assert "no pose" in capsys.readouterr().err
    p.write_text("image,x_m,y_m,z_m,roll_rad,pitch_rad,yaw_rad\na.png,0,0,0,0,0,0\n")
    assert main([*base, "--target", CHECKER, "--poses", str(p)]) == 2
    assert "not found" in capsys.readouterr().err
    assert not (tmp_path / "x.toml").exists()
