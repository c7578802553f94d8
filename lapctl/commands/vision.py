"""``lapctl vision``: the camera end, a node that publishes ``in/keypoints`` (docs/vision.md).

``lapctl vision --vision FILE [--source KIND:URI]`` reads frames (a video file, a V4L2 device,
an OpenCV capture string, frames on a Zenoh key), runs the configured detector, undistorts the
points with the calibrated lens and publishes them to the daemon, with a status on
``lapctl/<robot>/vision/status``. ``lapctl vision tune --frame IMG --at U,V`` suggests a marker
colour's HSV range from a picked pixel and writes the mask it gives as a PNG to look at.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from lapctl.commands import CONFIG_HELP, add_log_level

NAME = "vision"
HELP = "the camera end: frames -> detector -> undistorted in/keypoints (docs/vision.md)"
EPILOG = """exit codes: 0 the source ended or the node was stopped (--duration, SIGTERM, Ctrl-C)
with no fault; 1 the node ended in a fault (its status says why: source lost, detector
failure, ...); 2 a config or input problem (the vision file, the daemon config, tune's --frame
or --at), with the reason; 130 interrupted before the node started."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", nargs="?", choices=("run", "tune"), default="run",
                   help="run (default): the node; tune: pick a marker's HSV range on a frame")
    p.add_argument("--vision", default="lapctl:vision/sim.toml",
                   help="the vision file (lens, source, detector; default lapctl:vision/sim.toml)")
    p.add_argument("--config", help=CONFIG_HELP + "; the daemon's (default: the vision file's "
                   "'config')")
    p.add_argument("--source", help="override the source: file:PATH, v4l2:/dev/videoN, "
                   "pipeline:STRING, zenoh:KEY")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="router endpoint(s) of the daemon (default: the config's listen list)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--frame", help="tune: the frame (an image file)")
    p.add_argument("--at", help="tune: the marker's pixel U,V in the frame")
    p.add_argument("--out", help="tune: the mask PNG to write (default: FRAME-mask.png)")
    add_log_level(p)


def _source_override(spec: str) -> dict[str, str]:
    from lapctl.exceptions import ConfigError

    kind, sep, uri = spec.partition(":")
    if not sep or kind not in ("file", "v4l2", "pipeline", "zenoh", "sim"):
        raise ConfigError(f"--source {spec!r}: give KIND:URI with KIND file, v4l2, pipeline or "
                          "zenoh (or 'sim:')")
    return {"kind": kind, "uri": uri}


def run(args: argparse.Namespace) -> int:
    if args.action == "tune":
        return run_tune(args)
    from lapctl.config.load import load_config
    from lapctl.daemon.app import client_endpoints, open_client, setup_logging, stop_on_signals
    from lapctl.exceptions import ConfigError
    from lapctl.resources import resolve_ref
    from lapctl.vision.config import load_vision_config
    from lapctl.vision.detectors import DetectorContext, load_detector
    from lapctl.vision.lens import Lens, check_lens
    from lapctl.vision.node import VisionNode
    from lapctl.vision.sources import open_source
    from lapctl.wire.decode import keypoint_field
    from lapctl.wire.keys import root_for
    from lapctl.wire.limits import WireLimits

    setup_logging(args.log_level)
    log = logging.getLogger("lapctl.vision")
    vcfg, vpath = load_vision_config(args.vision)
    if args.source:
        vcfg = vcfg.model_copy(update={"source": vcfg.source.model_copy(
            update=_source_override(args.source))})
    ref = args.config or vcfg.config
    if ref is None:
        raise ConfigError(f"{vpath}: no daemon config: set 'config' in the file or --config")
    cfg = load_config(resolve_ref(ref, vpath.parent if not args.config else Path.cwd()))
    lens = Lens.from_config(vcfg.lens, cfg.camera, vcfg.undistort)
    check_lens(lens, keypoint_field(WireLimits.from_config(cfg)))
    det = load_detector(vcfg.detector.name, vcfg.detector.options,
                        DetectorContext(lens.K, lens.dist, lens.size, str(vpath.parent)))
    node = VisionNode(cfg, vcfg, lens, det)
    root = root_for(cfg.robot.name)
    session = open_client(cfg, args.connect)
    try:
        if vcfg.source.kind == "sim":
            from lapctl.vision.sim import run_sim

            with stop_on_signals(node.stop):
                log.info("vision: rendered frames of the simulator, %s, connected to %s", root,
                         ", ".join(client_endpoints(cfg, args.connect)))
                summary = run_sim(node, cfg, vcfg, session, root, args.duration)
            print(summary)
            return 0 if node.state != "fault" else 1
        with stop_on_signals(node.stop):
            log.info("vision: %s %s, detector %s, publishing on %s/in/keypoints",
                     vcfg.source.kind, vcfg.source.uri, det.name, root)
            node.run(lambda: open_source(vcfg.source, cfg.zenoh), session, root, args.duration)
    finally:
        session.close()
    st = node.status()
    print(f"lapctl vision: {st['state']} {st['reason']}".rstrip())
    print(f"  frames {st['counters'].get('frames', 0)}, published "
          f"{st['counters'].get('published', 0)}, detections {st['detections']}, "
          f"capture->publish {st['latency_ms']['capture_to_publish']} ms")
    return 0 if node.state in ("ended", "stopped", "ok") else 1


def run_tune(args: argparse.Namespace) -> int:
    """Suggest an HSV range from the pixel ``--at`` of ``--frame`` and write its mask."""
    import cv2

    from lapctl.exceptions import ConfigError
    from lapctl.vision.detectors.markers import hsv_mask, suggest_range

    if not args.frame or not args.at:
        raise ConfigError("vision tune needs --frame IMAGE and --at U,V (the marker's pixel)")
    img = cv2.imread(args.frame, cv2.IMREAD_COLOR)
    if img is None:
        raise ConfigError(f"{args.frame}: not a readable image")
    try:
        u, v = (round(float(x)) for x in args.at.split(","))
    except ValueError as e:
        raise ConfigError(f"--at {args.at!r}: give U,V in pixels") from e
    h, w = img.shape[:2]
    if not (0 <= u < w and 0 <= v < h):
        raise ConfigError(f"--at {u},{v} lies outside the {w}x{h} frame")
    lo, hi = suggest_range(img, u, v)
    mask = hsv_mask(cv2.cvtColor(img, cv2.COLOR_BGR2HSV), lo, hi)
    out = args.out or str(Path(args.frame).with_suffix("")) + "-mask.png"
    overlay = img.copy()
    overlay[mask > 0] = (255, 0, 255)
    cv2.imwrite(out, cv2.addWeighted(img, 0.5, overlay, 0.5, 0.0))
    frac = float((mask > 0).mean())
    print(f"hsv_min = {lo}\nhsv_max = {hi}\n# {frac * 100:.2f}% of the frame passes; mask "
          f"overlay (magenta) in {out}. Widen or narrow the ranges and look again.")
    if frac > 0.05:
        print("lapctl vision tune: more than 5% of the frame passes: the range also takes "
              "background; pick a more saturated pixel of the marker", file=sys.stderr)
    return 0
