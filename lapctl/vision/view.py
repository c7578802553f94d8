"""The vision node's own Foxglove view: the frame (JPEG) with its detections drawn over it.

Topics on a read-only Foxglove WebSocket server at ``[view] listen`` of the vision file
(loopback only: the frames are the patient's images):

- ``/lapctl/vision/image`` ``foxglove.CompressedImage``: the frame as the source gave it
  (distorted), at most ``[view] rate_hz``;
- ``/lapctl/vision/annotations`` ``foxglove.ImageAnnotations``: each detection (a circle whose
  radius grows with the confidence, and its id and confidence), and the ground truth of
  rendered frames (a small white cross).

The node hands frames over with :meth:`VisionView.offer` (a reference assignment); the view's
thread encodes and sends them, so the node never waits on it.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import cv2
import foxglove
import foxglove.messages as fm

from lapctl.exceptions import ConfigError
from lapctl.vision.config import ViewConfig

_log = logging.getLogger("lapctl.vision")
TOPIC_IMAGE = "/lapctl/vision/image"
TOPIC_ANNOTATIONS = "/lapctl/vision/annotations"
_GREEN = fm.Color(r=0.2, g=1.0, b=0.3, a=1.0)
_WHITE = fm.Color(r=1.0, g=1.0, b=1.0, a=0.9)
_CLEAR = fm.Color(r=0.0, g=0.0, b=0.0, a=0.0)
_BG = fm.Color(r=0.0, g=0.0, b=0.0, a=0.6)


def _ts(ns: int) -> fm.Timestamp:
    return fm.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def frame_annotations(frame: Any, result: Any) -> fm.ImageAnnotations:
    """The detections of ``result`` (and the truth of a rendered ``frame``) in its pixels."""
    pts, texts = [], []
    for d in result.detections:
        r = 6.0 + 14.0 * float(d.conf)
        circle = [fm.Point2(x=d.u_px + r * c, y=d.v_px + r * s)
                  for c, s in ((1, 0), (0.7, 0.7), (0, 1), (-0.7, 0.7), (-1, 0), (-0.7, -0.7),
                               (0, -1), (0.7, -0.7), (1, 0))]
        pts.append(fm.PointsAnnotation(timestamp=_ts(frame.capture_ns),
                                       type=fm.PointsAnnotationType.LineStrip, points=circle,
                                       outline_color=_GREEN, thickness=2.0))
        depth = "" if d.depth_m is None else f" {d.depth_m * 100:.1f} cm"
        texts.append(fm.TextAnnotation(timestamp=_ts(frame.capture_ns),
                                       position=fm.Point2(x=d.u_px + r + 4, y=d.v_px),
                                       text=f"{d.id} {d.conf:.2f}{depth}", font_size=16.0,
                                       text_color=_GREEN, background_color=_BG))
    for _tid, t in (frame.truth or {}).items():
        if getattr(t, "px_distorted", None) is None or not t.in_image:
            continue
        u, v = t.px_distorted
        for a, b in (((u - 5, v), (u + 5, v)), ((u, v - 5), (u, v + 5))):
            pts.append(fm.PointsAnnotation(
                timestamp=_ts(frame.capture_ns), type=fm.PointsAnnotationType.LineList,
                points=[fm.Point2(x=a[0], y=a[1]), fm.Point2(x=b[0], y=b[1])],
                outline_color=_WHITE, thickness=1.5))
    if result.refused:
        texts.append(fm.TextAnnotation(timestamp=_ts(frame.capture_ns),
                                       position=fm.Point2(x=10, y=30), text=result.refused,
                                       font_size=18.0, text_color=_WHITE, background_color=_BG))
    return fm.ImageAnnotations(points=pts, texts=texts)


class VisionView:
    """The server and its sender thread (see the module docstring)."""

    def __init__(self, cfg: ViewConfig, robot: str) -> None:
        host, _, port = cfg.listen.rpartition(":")
        if host not in ("127.0.0.1", "localhost", "::1", "[::1]"):
            raise ConfigError("vision view", [("view.listen", f"{cfg.listen!r} is not loopback:"
                                               " the frames are the patient's images")])
        self.cfg = cfg
        self.ctx = foxglove.Context()
        self.ch_img = foxglove.Channel(TOPIC_IMAGE, schema=_schema(fm.CompressedImage),
                                       message_encoding="protobuf", context=self.ctx)
        self.ch_ann = foxglove.Channel(TOPIC_ANNOTATIONS, schema=_schema(fm.ImageAnnotations),
                                       message_encoding="protobuf", context=self.ctx)
        self.server = foxglove.start_server(name=f"lapctl vision {robot}", host=host,
                                            port=int(port), capabilities=[], context=self.ctx)
        _log.info("vision view: Foxglove at ws://%s:%d (topics %s, %s)", host,
                  self.server.port, TOPIC_IMAGE, TOPIC_ANNOTATIONS)
        self._latest: tuple[Any, Any] | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.sent = 0

    def offer(self, frame: Any, result: Any) -> None:
        """Hand a frame and its result over (never blocks)."""
        self._latest = (frame, result)
        self._wake.set()

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="lapctl-vision-view", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        period = 1.0 / self.cfg.rate_hz
        while not self._stop.is_set():
            self._wake.wait(0.5)
            self._wake.clear()
            item, self._latest = self._latest, None
            if item is None:
                continue
            t0 = time.monotonic()
            frame, result = item
            try:
                ok, buf = cv2.imencode(".jpg", frame.image,
                                       [cv2.IMWRITE_JPEG_QUALITY, self.cfg.jpeg_quality])
                if ok:
                    msg = fm.CompressedImage(timestamp=_ts(frame.capture_ns), frame_id="camera",
                                             data=buf.tobytes(), format="jpeg")
                    self.ch_img.log(msg.encode(), log_time=frame.capture_ns)
                self.ch_ann.log(frame_annotations(frame, result).encode(), log_time=frame.capture_ns)
                self.sent += 1
            except Exception as e:  # the view is a diagnostic: say so, never stop the node
                _log.warning("vision view: %s: %s", type(e).__name__, e)
            self._stop.wait(max(0.0, period - (time.monotonic() - t0)))

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        try:
            self.server.stop()
        except Exception as e:
            _log.debug("vision view stop: %s", e)


def _schema(typ: Any) -> foxglove.Schema:
    s = typ.get_schema()
    return foxglove.Schema(name=s.name, encoding=s.encoding, data=bytes(s.data))


__all__ = ["TOPIC_ANNOTATIONS", "TOPIC_IMAGE", "VisionView", "frame_annotations"]
