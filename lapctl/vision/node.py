"""``lapctl vision``'s node: frames -> detector -> undistortion -> ``in/keypoints``, and a status.

Per frame (:meth:`VisionNode.process`, pure): the frame's size and format are checked against
the lens (a wrong one is refused with the reason); the detector runs on the distorted image; a
detector error or any invalid detection (non-finite, confidence outside [0, 1], a duplicate id)
refuses the frame (the detector is broken, not the scene: nothing is published for it); the
points are undistorted into ``[camera]`` (:class:`lapctl.vision.lens.Lens`) and those outside
the keypoint field or the depth range are dropped and counted. The frame is stamped with its
capture time. A frame with no detection is published with an empty ``points`` list ("nothing
detected"); a fault (no frame, a source error, a refused frame) publishes nothing, so the
daemon's keypoints go stale and it holds, as docs/wire.md says.

The status (``lapctl/<robot>/vision/status``, msgpack, ``[status] rate_hz``): ``state``
(``starting``, ``ok``, ``fault``, ``ended``), ``reason``, the source and where its capture times
come from, counters, and the per-frame latency capture -> publish and read -> publish [ms]
(p50, p99, max over the last 1000 frames).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lapctl.config.models import LapctlConfig
from lapctl.messages import Keypoint, KeypointFrame
from lapctl.spine.ratelog import RateLimitedLog
from lapctl.vision.config import VisionConfig
from lapctl.vision.detectors import Detection, Detector, DetectorError
from lapctl.vision.lens import Lens
from lapctl.vision.sources import Frame, Source, SourceEnded, SourceError, ThreadedSource
from lapctl.wire.decode import keypoint_field
from lapctl.wire.limits import MAX_POINTS, WireLimits

_log = logging.getLogger("lapctl.vision")
LATENCY_WINDOW = 1000


def status_key(root: str) -> str:
    """The vision node's status key under ``lapctl/<robot>``."""
    return f"{root}/vision/status"


@dataclass
class FrameResult:
    """What became of one frame: ``keypoints`` to publish, or None with ``refused`` saying why;
    ``detections`` as the detector gave them (distorted pixels), ``points_px`` undistorted."""

    keypoints: KeypointFrame | None
    refused: str = ""
    detections: list[Detection] = field(default_factory=list)
    points_px: dict[str, tuple[float, float]] = field(default_factory=dict)
    dropped: list[tuple[str, str]] = field(default_factory=list)


def _pct(xs: deque[float]) -> dict[str, float | None]:
    if not xs:
        return {"p50": None, "p99": None, "max": None}
    a = np.fromiter(xs, float)
    return {"p50": round(float(np.percentile(a, 50)), 3),
            "p99": round(float(np.percentile(a, 99)), 3), "max": round(float(a.max()), 3)}


class VisionNode:
    """The node's per-frame work and its counters; :meth:`run` drives it from a source."""

    def __init__(self, cfg: LapctlConfig, vcfg: VisionConfig, lens: Lens,
                 detector: Detector) -> None:
        self.cfg = cfg
        self.vcfg = vcfg
        self.lens = lens
        self.detector = detector
        self.limits = WireLimits.from_config(cfg)
        self.field = keypoint_field(self.limits)
        self.counters: Counter[str] = Counter()
        self.detections: Counter[str] = Counter()
        self.latency_ms: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self.processing_ms: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self.state = "starting"
        self.reason = ""
        self.last_refusal = ""
        self.stamp_source = ""
        self.source_info: dict[str, Any] = {}
        self._stop = threading.Event()
        # A frame refused, the next one published, and so on: one line a second, not 30.
        self._ratelog = RateLimitedLog(_log, 1.0)
        self.on_result: Any = None  # optional callback(frame, result): the view, benchmarks

    # ------------------------------------------------------------------ one frame

    def process(self, frame: Frame) -> FrameResult:
        """Judge one frame (see the module docstring); updates the counters."""
        self.counters["frames"] += 1
        img = frame.image
        w, h = self.lens.size
        if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim != 3 \
                or img.shape[2] != 3:
            what = (f"{type(img).__name__}" if not isinstance(img, np.ndarray)
                    else f"{img.dtype} array of shape {img.shape}")
            return self._refuse("format", f"frame is a {what}, not an 8-bit BGR image")
        if img.shape[:2] != (h, w):
            return self._refuse("size", f"frame is {img.shape[1]}x{img.shape[0]}, the lens is "
                                f"calibrated for {w}x{h}")
        try:
            dets = self.detector.detect(img)
        except DetectorError as e:
            return self._refuse("detector", str(e))
        except Exception as e:
            return self._refuse("detector", f"detector raised {type(e).__name__}: {e}")
        if not isinstance(dets, list) or len(dets) > MAX_POINTS:
            return self._refuse("detector", f"detector returned {type(dets).__name__} of "
                                f"{len(dets) if hasattr(dets, '__len__') else '?'} entries")
        ids = [getattr(d, "id", None) for d in dets]
        if len(set(ids)) != len(ids):
            return self._refuse("detector", f"detector returned a tool twice: {ids}")
        for d in dets:
            if not isinstance(d, Detection) or not d.valid() or not isinstance(d.id, str) \
                    or not 0 < len(d.id) <= 64:
                return self._refuse("detector", f"detector returned an invalid detection {d!r}")
        res = FrameResult(None, detections=dets)
        if dets:
            und = self.lens.undistort(np.array([[d.u_px, d.v_px] for d in dets]))
        else:
            und = np.zeros((0, 2))
        u_lo, v_lo, u_hi, v_hi = self.field
        pts = []
        for d, (u, v) in zip(dets, und, strict=True):
            if not (np.isfinite(u) and np.isfinite(v) and u_lo <= u <= u_hi and v_lo <= v <= v_hi):
                res.dropped.append((d.id, "outside_field"))
                self.counters["dropped_outside_field"] += 1
                continue
            if d.depth_m is not None and not (self.limits.min_depth_m <= d.depth_m
                                              <= self.limits.max_depth_m):
                res.dropped.append((d.id, "depth_range"))
                self.counters["dropped_depth_range"] += 1
                continue
            res.points_px[d.id] = (float(u), float(v))
            pts.append(Keypoint(id=d.id, u_px=float(u), v_px=float(v), depth_m=d.depth_m,
                                conf=float(d.conf)))
            self.detections[d.id] += 1
        res.keypoints = KeypointFrame(frame_stamp_ns=int(frame.capture_ns), points=tuple(pts))
        self.counters["accepted"] += 1
        return res

    def _refuse(self, reason: str, text: str) -> FrameResult:
        self.counters[f"refused_{reason}"] += 1
        self.last_refusal = text
        return FrameResult(None, refused=f"{reason}: {text}")

    # ------------------------------------------------------------------ status

    def status(self) -> dict[str, Any]:
        """The status map (see the module docstring), without the envelope."""
        return {
            "state": self.state, "reason": self.reason,
            "source": self.source_info, "stamp_source": self.stamp_source,
            "detector": self.detector.name,
            "counters": dict(self.counters), "detections": dict(self.detections),
            "last_refusal": self.last_refusal,
            "latency_ms": {"capture_to_publish": _pct(self.latency_ms),
                           "read_to_publish": _pct(self.processing_ms)},
        }

    # ------------------------------------------------------------------ running

    def stop(self) -> None:
        """End :meth:`run`."""
        self._stop.set()

    def run(self, make_source: Any, session: Any, root: str,
            duration_s: float | None = None) -> None:
        """Read frames from ``make_source()`` (reopened after a :class:`SourceError`, every
        ``source.reopen_s``) and publish until :meth:`stop`, the end of a file, or
        ``duration_s``."""
        import zenoh

        from lapctl.wire.encode import Sequencer, encode_keypoints, pack

        dp = zenoh.CongestionControl.DROP
        pub_kp = session.declare_publisher(f"{root}/in/keypoints",
                                           priority=zenoh.Priority.DATA_HIGH,
                                           congestion_control=dp)
        pub_st = session.declare_publisher(status_key(root), congestion_control=dp)
        token = session.liveliness().declare_token(f"{root}/alive/vision")
        seq_kp, seq_st = Sequencer(), Sequencer()
        period_ns = round(1e9 / self.vcfg.status.rate_hz)
        next_status = 0
        sc = self.vcfg.source
        end = None if duration_s is None else time.monotonic() + duration_s
        src: ThreadedSource | None = None
        last_frame = time.monotonic()
        next_open = 0.0

        def publish_status(force: bool = False) -> None:
            nonlocal next_status
            now = time.time_ns()
            if force or now >= next_status:
                next_status = now + period_ns
                if src is not None:
                    self.source_info = src.source.describe()
                    self.source_info["superseded"] = src.superseded
                pub_st.put(pack(self.status(), seq=seq_st(), stamp_ns=now))
                self._ratelog.flush()

        try:
            while not self._stop.is_set() and (end is None or time.monotonic() < end):
                if src is None:
                    if time.monotonic() < next_open:
                        publish_status()
                        self._stop.wait(0.05)
                        continue
                    try:
                        s: Source = make_source()
                    except SourceError as e:
                        self._fault(str(e))
                        next_open = time.monotonic() + sc.reopen_s
                        publish_status(force=True)
                        continue
                    src = ThreadedSource(s)
                    self.stamp_source = s.stamp_source
                    self.source_info = s.describe()
                    last_frame = time.monotonic()
                try:
                    frame = src.get(min(0.05, sc.stall_timeout_s))
                except SourceEnded as e:
                    self.state, self.reason = "ended", str(e)
                    _log.info("vision: %s", e)
                    break
                except SourceError as e:
                    self._fault(str(e))
                    src.close()
                    src = None
                    next_open = time.monotonic() + sc.reopen_s
                    publish_status(force=True)
                    continue
                if frame is None:
                    stalled = time.monotonic() - last_frame
                    if stalled > sc.stall_timeout_s and self.state != "fault":
                        self._fault(f"source stalled: no frame for {stalled:.2f} s "
                                    f"(source.stall_timeout_s {sc.stall_timeout_s:g} s)")
                        publish_status(force=True)
                    publish_status()
                    continue
                last_frame = time.monotonic()
                self.stamp_source = frame.stamp_source
                res = self.process(frame)
                if res.keypoints is not None:
                    now = time.time_ns()
                    pub_kp.put(encode_keypoints(res.keypoints, seq=seq_kp(), stamp_ns=now))
                    self.counters["published"] += 1
                    self.latency_ms.append((now - frame.capture_ns) * 1e-6)
                    if frame.read_ns:
                        self.processing_ms.append((now - frame.read_ns) * 1e-6)
                    if self.state != "ok":
                        self._ratelog.log(logging.INFO, "publishing",
                                          f"vision: publishing ({self.stamp_source})")
                    self.state, self.reason = "ok", ""
                else:
                    if self.state == "ok":
                        self._ratelog.log(logging.WARNING, "refused",
                                          f"vision: frame refused: {res.refused}")
                    self.state, self.reason = "fault", res.refused
                if self.on_result is not None:
                    self.on_result(frame, res)
                publish_status()
        finally:
            if src is not None:
                src.close()
            if self.state not in ("ended", "fault"):
                self.state = "stopped"
            try:
                publish_status(force=True)
            except Exception as e:
                _log.debug("final status: %s", e)
            for ent in (pub_kp, pub_st, token):
                try:
                    ent.undeclare()
                except Exception as e:
                    _log.debug("undeclare: %s", e)

    def _fault(self, why: str) -> None:
        if self.reason != why:
            _log.error("vision: %s", why)
        self.state, self.reason = "fault", why
        self.counters["faults"] += 1


__all__ = ["FrameResult", "VisionNode", "status_key"]
