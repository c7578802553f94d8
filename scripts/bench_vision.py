"""Benchmark of lapctl vision on rendered 1280x1024 frames (docs/vision.md section 8).

Detection: tips at random poses across the image (periphery included), moving, per condition;
error against the renderer's truth in [camera] pixels (p50/p95) and the detection rate of tips
in the image; frames with the tip outside the image must give no detection (exit).
Latency: pre-rendered frames offered at 30 and 60 fps to the node's per-frame work (detector,
undistortion, encoding), capture stamp = the offer time: capture -> encoded (p50/p99).
Usage: python scripts/bench_vision.py [--frames N] [--conditions exit,...] [--no-cut-rule]
[--no-latency]
"""

from __future__ import annotations

import argparse
import os
import time

import cv2
import numpy as np

from lapctl.config.load import load_config
from lapctl.resources import packaged_file
from lapctl.vision.config import load_vision_config
from lapctl.vision.detectors import DetectorContext, load_detector
from lapctl.vision.lens import Lens
from lapctl.vision.node import VisionNode
from lapctl.vision.render import Conditions, Renderer, ToolPose
from lapctl.vision.sources import Frame
from lapctl.wire.encode import encode_keypoints

AX = tuple(np.array([-0.7, -0.3, -0.5]) / np.linalg.norm([-0.7, -0.3, -0.5]))
AX2 = tuple(np.array([0.6, -0.75, -0.2]) / np.linalg.norm([0.6, -0.75, -0.2]))


def lens_figures(lens: Lens) -> None:
    """docs/vision.md section 3: how much of the image undistorts outside [0, W] x [0, H], the
    undistorted field, and OpenCV's default undistortPoints against the iterated one."""
    w, h = lens.size
    ys, xs = np.mgrid[0:h:4, 0:w:4]  # every 4th pixel of the image
    px = np.c_[xs.ravel(), ys.ravel()].astype(float)
    und = lens.undistort(px)
    out = ~((und[:, 0] >= 0) & (und[:, 0] <= w) & (und[:, 1] >= 0) & (und[:, 1] <= h))
    u0, v0, u1, v1 = lens.field_bounds()
    default = cv2.undistortPoints(px.reshape(-1, 1, 2), lens.K, lens.dist, None,
                                  lens.P).reshape(-1, 2)
    print(f"lens: {100 * out.mean():.1f}% of the image undistorts outside [0, W] x [0, H]; field "
          f"u {u0:.0f}..{u1:.0f}, v {v0:.0f}..{v1:.0f} px; cv2.undistortPoints off by up to "
          f"{np.max(np.hypot(*(default - und).T)):.1f} px")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--no-latency", action="store_true", help="skip the latency part")
    ap.add_argument("--conditions", default="clean,specular,blur,smoke,occlusion,exit",
                    help="comma-separated conditions to run")
    ap.add_argument("--no-cut-rule", action="store_true",
                    help="never report a marker cut by the image's edge (the rule before)")
    a = ap.parse_args()
    vcfg, _ = load_vision_config("lapctl:vision/sim.toml")
    cfg = load_config(packaged_file("sim-node.toml"))
    lens = Lens.from_config(vcfg.lens, cfg.camera, vcfg.undistort)
    opts = dict(vcfg.detector.options)
    if a.no_cut_rule:
        opts["band_length_over_width"] = None
    det = load_detector("markers", opts, DetectorContext(lens.K, lens.dist, lens.size))
    print(f"load {os.getloadavg()[0]:.1f}")
    lens_figures(lens)
    rng = np.random.default_rng(0)
    for cond in a.conditions.split(","):
        r = Renderer(lens, Conditions.named("specular" if cond in ("occlusion", "exit")
                                            else cond), seed=1)
        errs, found, inimg, false_pos, occluded = [], 0, 0, 0, 0
        occ_errs: list[float] = []
        render_ms: list[float] = []
        occ_found = 0
        for k in range(a.frames):
            if cond == "exit":
                p = np.array([rng.choice([-1, 1]) * rng.uniform(0.045, 0.09),
                              rng.uniform(-0.04, 0.04), rng.uniform(0.06, 0.1)])
            else:
                p = np.array([rng.uniform(-0.045, 0.045), rng.uniform(-0.035, 0.035),
                              rng.uniform(0.06, 0.1)])
            vel = rng.normal(0.0, 0.03, 3)
            tools_fixed = []
            if cond == "occlusion":   # a nearer shaft across the tip's neighbourhood
                q = p + np.array([rng.uniform(-0.012, 0.012), rng.uniform(-0.012, 0.012),
                                  -0.025])
                tools_fixed = [ToolPose("tool2", tuple(q), AX2, 1)]

            def tools(t: float, p: np.ndarray = p, vel: np.ndarray = vel,
                      extra: list[ToolPose] = tools_fixed) -> list[ToolPose]:
                x = p + vel * t
                return [ToolPose("tool1", (float(x[0]), float(x[1]), float(x[2])), AX, 0),
                        *extra]

            t_r = time.perf_counter()
            out = r.render(tools, 0.0, k)
            render_ms.append((time.perf_counter() - t_r) * 1e3)
            tr = out.truth["tool1"]
            ds = [d for d in det.detect(out.image) if d.id == "tool1"]
            if not tr.in_image:
                false_pos += bool(ds)
                continue
            if tr.visible < 0.999:
                occluded += 1
                if cond == "occlusion":
                    if ds:   # a partly hidden marker: its error is reported apart
                        occ_found += 1
                        u = lens.undistort(np.array([[ds[0].u_px, ds[0].v_px]]))[0]
                        occ_errs.append(float(np.hypot(*(u - np.array(tr.px)))))
                    continue
            inimg += 1
            if ds:
                found += 1
                u = lens.undistort(np.array([[ds[0].u_px, ds[0].v_px]]))[0]
                errs.append(float(np.hypot(*(u - np.array(tr.px)))))
        e = np.array(errs) if errs else np.array([np.nan])
        rate = found / inimg if inimg else float("nan")
        print(f"{cond:10s} unoccluded in image {inimg:4d}  rate {100 * rate:6.2f}%  "
              f"err p50 {np.percentile(e, 50):5.2f} p95 {np.percentile(e, 95):5.2f} "
              f"max {e.max():6.2f} px  occluded {occluded}  out-of-image detections "
              f"{false_pos}")
        rm = np.array(render_ms)
        print(f"{'':10s} render p50 {np.percentile(rm, 50):.1f} ms, p99 "
              f"{np.percentile(rm, 99):.1f} ms, load {os.getloadavg()[0]:.1f}")
        if occ_errs:
            o = np.array(occ_errs)
            print(f"{'':10s} partly occluded: detected {occ_found}/{occluded}, err p50 "
                  f"{np.percentile(o, 50):5.2f} p95 {np.percentile(o, 95):5.2f} px")
    if a.no_latency:
        return
    # Latency of the node's per-frame work at 30 and 60 fps.
    r = Renderer(lens, Conditions.named("specular"), seed=2)
    imgs = [r.render(lambda t, k=k: [ToolPose("tool1", (0.001 * k, 0.0, 0.08), AX, 0),
                                     ToolPose("tool2", (-0.03, 0.01, 0.07), AX2, 1)],
                     0.0, k).image for k in range(20)]
    node = VisionNode(cfg, vcfg, lens, det)
    for fps in (30.0, 60.0):
        lat = []
        period = 1.0 / fps
        t_next = time.perf_counter()
        for k in range(a.frames * 3):
            t_next += period
            cap = time.time_ns()
            res = node.process(Frame(imgs[k % len(imgs)], cap, "bench", k))
            if res.keypoints is not None:
                encode_keypoints(res.keypoints, seq=k, stamp_ns=time.time_ns())
            lat.append((time.time_ns() - cap) * 1e-6)
            time.sleep(max(0.0, t_next - time.perf_counter()))
        a_ = np.array(lat)
        print(f"{fps:.0f} fps: capture->publish p50 {np.percentile(a_, 50):.2f} ms, "
              f"p99 {np.percentile(a_, 99):.2f} ms ({len(a_)} frames), load "
              f"{os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
