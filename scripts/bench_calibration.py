"""Calibration accuracy on rendered views with a known truth (docs/vision.md section 9).

The simulated endoscope's lens (f 1050 px, 1280 x 1024, k1 -0.38, k2 0.16, k3 -0.03) sees a
board (:mod:`lapctl.vision.calibration_views`). Camera: per target and seed, the first N views
of a recommended set (tilted 20-40 degrees, across the image) -> the largest relative error of
fx, fy, u0, v0 and the lens model's error over the field the corners reach; the detected corners
against the truth; 5 against 8 coefficients out to the image's corner; the fronto-parallel set
with plain OpenCV. Hand-eye: the first N stations of a recommended set, with exact flange
poses and with a robot's pose noise (0.1 mm, 0.02 degrees per axis, 1 sigma) -> the error of
camera_in_flange; each OpenCV method; the one-axis set with plain OpenCV.
Usage: python scripts/bench_calibration.py [--seeds 5] [--only camera|hand-eye|threshold]
"""

from __future__ import annotations

import argparse
import math
import os
import time

import cv2
import numpy as np

from lapctl.kinematics.transforms import make_transform, rpy_to_matrix
from lapctl.vision.calibration import (
    HAND_EYE_METHODS,
    Board,
    CalibrationError,
    calibrate_camera,
    calibrate_hand_eye,
    transform_distance,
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

K, DIST, SIZE, X = SIM_K, SIM_DIST, SIM_SIZE, CAMERA_IN_FLANGE
TB = make_transform(rpy_to_matrix([math.pi, 0.0, 0.3]), [0.45, 0.05, -0.10])


def rel_error(Ke: np.ndarray) -> float:
    e = [abs(Ke[0, 0] / K[0, 0] - 1), abs(Ke[1, 1] / K[1, 1] - 1), abs(Ke[0, 2] / K[0, 2] - 1),
         abs(Ke[1, 2] / K[1, 2] - 1)]
    return 100.0 * max(e)


def camera(seeds: int) -> None:
    print("\n## Camera: largest error of fx, fy, u0, v0 [%]; lens model error within r 680 px [px]")
    print("| target | views | intrinsics error median | max | within 0.5% | model error max "
          "| rms [px] |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for spec in ("checkerboard:10x7:5", "charuco:10x7:5:3.5"):
        r = ViewRenderer(K, DIST, SIZE, Board.parse(spec))
        per_n: dict[int, list[tuple[float, float, float]]] = {n: [] for n in (8, 10, 15, 20)}
        t_det: list[float] = []
        corner_err: list[np.ndarray] = []
        corner_px = float(np.hypot(K[0, 2], K[1, 2]))  # the image corner's distance from u0, v0
        coeffs: dict[int, list[float]] = {5: [], 8: []}
        for s in range(seeds):
            views = []
            for k, T in enumerate(camera_views(r, 20, seed=s)):
                img = r.render(T, seed=100 * s + k)
                t0 = time.perf_counter()
                v = r.target.detect(img, f"v{k}")
                t_det.append(time.perf_counter() - t0)
                if v is not None:
                    views.append(v)
                    corner_err.append(np.hypot(*(v.image_px - r.corners_px(T)[v.ids]).T))
            for n in per_n:
                cal = calibrate_camera(views[:n], SIZE, check=False)
                per_n[n].append((rel_error(cal.K), model_error_px(cal.K, cal.dist), cal.rms_px))
            for nc in coeffs:
                cal = calibrate_camera(views[:15], SIZE, n_coeffs=nc, check=False)
                coeffs[nc].append(model_error_px(cal.K, cal.dist, corner_px))
        for n, rows in per_n.items():
            e = np.array(rows)
            print(f"| {spec} | {n} | {np.median(e[:, 0]):.3f} | {e[:, 0].max():.3f} | "
                  f"{np.mean(e[:, 0] <= 0.5):.0%} | {e[:, 1].max():.2f} | "
                  f"{np.median(e[:, 2]):.3f} |")
        print(f"detection {spec}: median {1e3 * np.median(t_det):.0f} ms per 1280x1024 view")
        ce = np.concatenate(corner_err)
        print(f"corners {spec}: against cv2.projectPoints' truth median {np.median(ce):.3f} px, "
              f"p95 {np.percentile(ce, 95):.3f}, max {ce.max():.3f}")
        print(f"coefficients {spec}, 15 views: model error out to the image's corner, max "
              f"{max(coeffs[5]):.2f} px with 5, {max(coeffs[8]):.2f} px with 8")
    r = ViewRenderer(K, DIST, SIZE, Board.parse("charuco:10x7:5:3.5"))
    print("\nFronto-parallel (tilts 0-3 degrees), 15 views, plain OpenCV:")
    for s in range(seeds):
        views = [r.target.detect(r.render(T, seed=k), f"v{k}")
                 for k, T in enumerate(camera_views(r, 15, seed=s, tilt_deg=(0.0, 3.0)))]
        vv = [v for v in views if v is not None]
        cal = calibrate_camera(vv, SIZE, check=False)
        try:
            calibrate_camera(vv, SIZE)
            verdict = "ACCEPTED"
        except CalibrationError:
            verdict = "refused"
        print(f"  seed {s}: f {cal.K[0, 0]:.1f} px ({100 * (cal.K[0, 0] / 1050 - 1):+.1f}%), rms "
              f"{cal.rms_px:.3f} px, OpenCV's sigma f {cal.std_intrinsics_px[0]:.3f} px; "
              f"lapctl: {verdict} (tilt spread {cal.tilt_spread_deg:.1f} deg)")


def hand_eye(seeds: int) -> None:
    print("\n## Hand-eye (park): error of camera_in_flange [mm, deg]")
    print("| flange pose noise | stations | mm median | mm max | deg median | deg max | "
          "within 1 mm and 0.2 deg |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    tg = Board.parse("checkerboard:10x7:5")
    r = ViewRenderer(K, DIST, SIZE, tg)
    sets = []
    for s in range(seeds):
        F, B = hand_eye_stations(r, X, TB, 16, seed=s)
        views = [tg.detect(r.render(T, seed=50 * s + k), f"s{k}") for k, T in enumerate(B)]
        sets.append((F, views))
    for noise in (False, True):
        for n in (6, 8, 12, 16):
            rows = []
            for s, (F, views) in enumerate(sets):
                Fn = F[:n].copy()
                if noise:
                    rng = np.random.default_rng(1000 + s)
                    for k in range(n):
                        dR = cv2.Rodrigues(rng.normal(0.0, math.radians(0.02), 3))[0]
                        Fn[k, :3, :3] = Fn[k, :3, :3] @ dR
                        Fn[k, :3, 3] += rng.normal(0.0, 1e-4, 3)
                he = calibrate_hand_eye(Fn, [v for v in views[:n] if v is not None], K, DIST,
                                        check=False)
                rows.append(transform_distance(X, he.T_camera_in_flange))
            e = np.array(rows)
            ok = np.mean((e[:, 0] < 1.0) & (e[:, 1] < 0.2))
            print(f"| {'0.1 mm, 0.02 deg' if noise else 'exact'} | {n} | {np.median(e[:, 0]):.3f} "
                  f"| {e[:, 0].max():.3f} | {np.median(e[:, 1]):.4f} | {e[:, 1].max():.4f} | "
                  f"{ok:.0%} |")
    print("\nEach OpenCV method, 12 stations, exact flange poses: error of camera_in_flange "
          "median / max [mm]")
    for method in HAND_EYE_METHODS:
        e = np.array([transform_distance(X, calibrate_hand_eye(
            F[:12], [v for v in views[:12] if v is not None], K, DIST, method=method,
            check=False).T_camera_in_flange)[0] for F, views in sets])
        print(f"  {method}: {np.median(e):.3f} / {e.max():.3f}")
    print("\nRotations about one axis (the scope turned about its shaft), 12 stations, plain "
          "OpenCV:")
    for s in range(seeds):
        F, B = hand_eye_stations(r, X, TB, 12, seed=s, degenerate=True)
        views = [tg.detect(r.render(T, seed=k), f"s{k}") for k, T in enumerate(B)]
        vv = [v for v in views if v is not None]
        he = calibrate_hand_eye(F, vv, K, DIST, method="tsai", check=False)
        mm, deg = transform_distance(X, he.T_camera_in_flange)
        try:
            calibrate_hand_eye(F, vv, K, DIST)
            verdict = "ACCEPTED"
        except CalibrationError:
            verdict = "refused"
        print(f"  seed {s}: tsai {mm:.0f} mm / {deg:.1f} deg off, target-in-base residual "
              f"{he.residual_mm[0]:.3f} mm, reprojection {he.reprojection_rms_px:.2f} px; lapctl: "
              f"{verdict} (rotation spread {he.rotation_spread_deg:.2f} deg)")


def threshold(seeds: int) -> None:
    """Nearly degenerate sets (rolls about the optical axis, the view direction wobbling by up
    to W degrees): the error against the rotation spread lapctl measures, with pose noise."""
    print("\n## Nearly fronto-parallel sets: intrinsics error against the tilt spread (15 "
          "views, checkerboard)")
    print("| tilts [deg] | spread median [deg] | intrinsics error median [%] | max | refused |")
    print("| --- | --- | --- | --- | --- |")
    rc = ViewRenderer(K, DIST, SIZE, Board.parse("checkerboard:10x7:5"))
    for lo, hi in ((0.0, 3.0), (3.0, 6.0), (5.0, 10.0), (8.0, 15.0), (12.0, 20.0), (20.0, 40.0)):
        crow = []
        refused = 0
        for s in range(seeds):
            cv = [rc.target.detect(rc.render(T, seed=k), f"v{k}")
                  for k, T in enumerate(camera_views(rc, 15, seed=s, tilt_deg=(lo, hi)))]
            cvv = [v for v in cv if v is not None]
            cal = calibrate_camera(cvv, SIZE, check=False)
            try:
                calibrate_camera(cvv, SIZE)
            except CalibrationError:
                refused += 1
            crow.append((cal.tilt_spread_deg, rel_error(cal.K)))
        c = np.array(crow)
        print(f"| {lo:g}-{hi:g} | {np.median(c[:, 0]):.1f} | {np.median(c[:, 1]):.2f} | "
              f"{c[:, 1].max():.2f} | {refused}/{seeds} |")
    print("\n## Nearly one-axis sets: error against the rotation spread (12 stations, park, "
          "pose noise 0.1 mm, 0.02 deg)")
    print("| wobble [deg] | spread median [deg] | mm median | mm max | deg max | refused |")
    print("| --- | --- | --- | --- | --- | --- |")
    tg = Board.parse("checkerboard:10x7:5")
    r = ViewRenderer(K, DIST, SIZE, tg)
    for wob in (0.5, 1.0, 2.0, 4.0, 8.0, 15.0):
        rows = []
        refused = 0
        for s in range(seeds):
            F, B = hand_eye_stations(r, X, TB, 12, seed=s, degenerate=True, wobble_deg=wob)
            rng = np.random.default_rng(2000 + s)
            for k in range(len(F)):
                F[k, :3, :3] = F[k, :3, :3] @ cv2.Rodrigues(rng.normal(0.0, math.radians(0.02),
                                                                       3))[0]
                F[k, :3, 3] += rng.normal(0.0, 1e-4, 3)
            views = [tg.detect(r.render(T, seed=k), f"s{k}") for k, T in enumerate(B)]
            vv = [v for v in views if v is not None]
            try:
                he = calibrate_hand_eye(F, vv, K, DIST, check=False)
            except CalibrationError:
                rows.append((math.nan, math.inf, math.inf))
                refused += 1
                continue
            try:
                calibrate_hand_eye(F, vv, K, DIST)
            except CalibrationError:
                refused += 1
            rows.append((he.rotation_spread_deg, *transform_distance(X, he.T_camera_in_flange)))
        e = np.array(rows)
        print(f"| {wob:g} | {np.nanmedian(e[:, 0]):.2f} | {np.median(e[:, 1]):.2f} | "
              f"{e[:, 1].max():.2f} | {e[:, 2].max():.3f} | {refused}/{seeds} |")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--only", choices=("camera", "hand-eye", "threshold"))
    a = ap.parse_args()
    print(f"load {os.getloadavg()[0]:.1f}")
    t0 = time.perf_counter()
    ap_only = a.only
    if ap_only in (None, "camera"):
        camera(a.seeds)
    if ap_only in (None, "hand-eye"):
        hand_eye(a.seeds)
    if ap_only in (None, "threshold"):
        threshold(a.seeds)
    print(f"\n{time.perf_counter() - t0:.0f} s, load {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
