"""Frame sources: a video file, a V4L2 device, an OpenCV capture string, frames on a Zenoh key.

Every source yields :class:`Frame` s (BGR uint8, a capture time on the ``time.time_ns`` clock,
and **where that time came from**, ``stamp_source``):

- ``file``: the file's presentation times (``CAP_PROP_POS_MSEC``) laid onto the wall clock at
  the first frame (``"file-pts"``), paced to real time unless ``realtime = false``;
- ``v4l2``: the driver's buffer time stamp (``CLOCK_MONOTONIC``, OpenCV's ``CAP_PROP_POS_MSEC``
  of the V4L2 backend) mapped onto the wall clock (``"v4l2-buffer"``); a driver that gives none:
  the time the frame was read (``"read-time"``);
- ``pipeline``: the time the frame was read (``"read-time"``: an FFmpeg/GStreamer stream's times
  are relative to the stream, not to a clock the daemon shares);
- ``zenoh``: the grabber's capture time in the message (``"grabber"``).

A capture that cannot continue raises :class:`SourceError` (device unplugged, file unreadable,
truncated or corrupt, a pipeline OpenCV cannot open); the end of a file is :class:`SourceEnded`.
Blocking reads run on a reader thread (:class:`ThreadedSource`), so a stalled pipeline is seen
as a stall by the node instead of blocking it.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import cv2
import msgpack
import numpy as np
from numpy.typing import NDArray

from lapctl.exceptions import LapctlError
from lapctl.messages import SCHEMA_VERSION
from lapctl.vision.config import SourceConfig
from lapctl.wire.encode import pack

_log = logging.getLogger("lapctl.vision")
Image = NDArray[Any]  # uint8 BGR (H, W, 3); cv2 types its results loosely
FRAME_SCHEMA = SCHEMA_VERSION  # the wire's envelope: v, seq, stamp_ns (lapctl.wire.encode.pack)
ENCODINGS = ("bgr8", "rgb8", "mono8", "jpeg", "png")


class SourceError(LapctlError):
    """The source cannot deliver frames (what, and why)."""


class SourceEnded(SourceError):  # noqa: N818 - an end, not an error
    """A file source reached its end."""


@dataclass
class Frame:
    """One frame: ``image`` (H, W, 3) uint8 BGR (or whatever the source delivered: the node
    checks), ``capture_ns`` (``time.time_ns`` clock), ``stamp_source``, ``index`` (per source),
    ``read_ns`` when the node got it, ``truth`` (rendered frames only)."""

    image: Any
    capture_ns: int
    stamp_source: str
    index: int
    read_ns: int = 0
    truth: Any = None


class Source:
    """Base: ``read()`` blocks until a frame, raises :class:`SourceError`; ``close()``."""

    kind = ""
    stamp_source = "read-time"

    def read(self) -> Frame:
        raise NotImplementedError

    def close(self) -> None:
        """Release the device or file."""

    def describe(self) -> dict[str, Any]:
        """What the status reports about the source."""
        return {"kind": self.kind, "stamp_source": self.stamp_source}


_BACKENDS = {"any": cv2.CAP_ANY, "ffmpeg": cv2.CAP_FFMPEG, "gstreamer": cv2.CAP_GSTREAMER,
             "v4l2": cv2.CAP_V4L2}


def _has_backend(api: int) -> bool:
    try:
        return bool(cv2.videoio_registry.hasBackend(api))
    except Exception:
        return False


class CaptureSource(Source):
    """``cv2.VideoCapture`` on a file, a device or a capture string."""

    def __init__(self, cfg: SourceConfig) -> None:
        self.cfg = cfg
        self.kind = cfg.kind
        if not cfg.uri:
            raise SourceError(f"source.uri is empty: give the {cfg.kind}'s path or string")
        backend = cfg.backend
        if cfg.kind == "v4l2" and backend == "any":
            backend = "v4l2"
        api = _BACKENDS[backend]
        if api != cv2.CAP_ANY and not _has_backend(api):
            raise SourceError(f"this OpenCV build has no {backend} backend (cv2.videoio_registry"
                              f" lists {', '.join(self.backends())}); use another backend")
        target: str | int = cfg.uri
        if cfg.kind == "v4l2" and cfg.uri.isdigit():
            target = int(cfg.uri)
        if cfg.kind == "file":
            import os

            if not os.path.isfile(cfg.uri):
                raise SourceError(f"video file {cfg.uri} does not exist")
        self.cap = cv2.VideoCapture(target, api)
        if not self.cap.isOpened():
            raise SourceError(f"cannot open {cfg.kind} {cfg.uri!r} with OpenCV ({backend}): "
                              "not a readable video, device or pipeline")
        self.index = 0
        self.frame_count = int(self.cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        self._t0_wall: int | None = None
        self._pts0_ms = 0.0
        self._mono_ok: bool | None = None
        self.stamp_source = {"file": "file-pts", "v4l2": "v4l2-buffer"}.get(cfg.kind, "read-time")

    @staticmethod
    def backends() -> list[str]:
        """The capture backends of this OpenCV build."""
        try:
            return [cv2.videoio_registry.getBackendName(b)
                    for b in cv2.videoio_registry.getStreamBackends()]
        except Exception:
            return []

    def read(self) -> Frame:
        ok = self.cap.grab()
        # Both clocks at one instant: the buffer's CLOCK_MONOTONIC stamp is mapped onto the
        # wall clock through this pair (taken after retrieve(), the decode time would count
        # as age: the stamps came out 3-9 ms early).
        now = time.time_ns()
        now_mono = time.monotonic_ns()
        if not ok:
            if self.cfg.kind == "file":
                if self.frame_count and self.index < self.frame_count - 1:
                    raise SourceError(f"video file {self.cfg.uri} ends at frame {self.index} of "
                                      f"{self.frame_count}: truncated or corrupt")
                if self.index == 0:
                    raise SourceError(f"video file {self.cfg.uri} has no decodable frame")
                raise SourceEnded(f"end of {self.cfg.uri} after {self.index} frames")
            raise SourceError(f"{self.cfg.kind} {self.cfg.uri}: no frame (device unplugged or "
                              "stream lost)")
        ok, img = self.cap.retrieve()
        if not ok or img is None:
            raise SourceError(f"{self.cfg.kind} {self.cfg.uri}: frame {self.index} does not "
                              "decode")
        cap_ns = now
        if self.cfg.kind == "file":
            pts = float(self.cap.get(cv2.CAP_PROP_POS_MSEC))
            if self._t0_wall is None:
                self._t0_wall, self._pts0_ms = now, pts
            cap_ns = self._t0_wall + round((pts - self._pts0_ms) * 1e6)
            if self.cfg.realtime and cap_ns > now:
                time.sleep((cap_ns - now) * 1e-9)
            elif not self.cfg.realtime:
                cap_ns = now
        elif self.cfg.kind == "v4l2":
            ts_ms = float(self.cap.get(cv2.CAP_PROP_POS_MSEC))
            age = now_mono - round(ts_ms * 1e6)
            if 0 <= age < 1_000_000_000:
                cap_ns = now - age
                self.stamp_source = "v4l2-buffer"
            else:
                self.stamp_source = "read-time"
        self.index += 1
        return Frame(img, cap_ns, self.stamp_source, self.index - 1)

    def close(self) -> None:
        self.cap.release()

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "uri": self.cfg.uri, "stamp_source": self.stamp_source,
                "frame_count": self.frame_count}


# --------------------------------------------------------------------------- Zenoh frames


def encode_frame(image: Image, capture_ns: int, seq: int, encoding: str = "jpeg",
                 stamp_ns: int | None = None, quality: int = 90) -> bytes:
    """A frame message (docs/vision.md section 4): msgpack ``{v, seq, stamp_ns, capture_ns,
    width, height, encoding, data}``; ``data`` raw pixels (``bgr8``, ``rgb8``, ``mono8``) or an
    encoded image (``jpeg``, ``png``)."""
    h, w = image.shape[:2]
    if encoding in ("jpeg", "png"):
        ext = ".jpg" if encoding == "jpeg" else ".png"
        params = [cv2.IMWRITE_JPEG_QUALITY, quality] if encoding == "jpeg" else []
        ok, buf = cv2.imencode(ext, image, params)
        if not ok:
            raise ValueError(f"cannot encode the frame as {encoding}")
        data = buf.tobytes()
    elif encoding in ("bgr8", "rgb8", "mono8"):
        img = cv2.cvtColor(image, cv2.COLOR_BGR2RGB) if encoding == "rgb8" else image
        data = np.ascontiguousarray(img).tobytes()
    else:
        raise ValueError(f"encoding {encoding!r} is not one of {ENCODINGS}")
    return pack({"capture_ns": int(capture_ns), "width": int(w), "height": int(h),
                 "encoding": encoding, "data": data}, seq=seq,
                stamp_ns=time.time_ns() if stamp_ns is None else stamp_ns)


class FrameRejected(LapctlError):  # noqa: N818
    """A frame message that is not a frame; ``reason`` is its counter name."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


def decode_frame(payload: bytes, max_bytes: int, now_ns: int | None = None,
                 max_age_s: float = 1.0, future_s: float = 0.05) -> tuple[Image, int, int]:
    """``(image BGR, capture_ns, seq)`` of a frame message; :class:`FrameRejected` otherwise."""
    if len(payload) > max_bytes:
        raise FrameRejected("too_large", f"frame message of {len(payload)} bytes exceeds "
                            f"{max_bytes}")
    try:
        m = msgpack.unpackb(payload, raw=False, strict_map_key=True, max_bin_len=max_bytes,
                            max_str_len=256, max_array_len=16, max_map_len=16, max_ext_len=0)
    except Exception as e:
        raise FrameRejected("malformed", f"not a msgpack frame ({type(e).__name__}: {e})") from e
    if not isinstance(m, dict):
        raise FrameRejected("malformed", "top level is not a map")
    if m.get("v") != FRAME_SCHEMA or type(m.get("v")) is not int:
        raise FrameRejected("schema", f"frame schema {m.get('v')!r} is not {FRAME_SCHEMA}")
    for k in ("seq", "capture_ns", "width", "height"):
        x = m.get(k)
        if type(x) is not int or x < 0 or x > 2**63 - 1:
            raise FrameRejected("type", f"'{k}' must be a non-negative integer, got {x!r}")
    w, h, enc, data = m["width"], m["height"], m.get("encoding"), m.get("data")
    if not (0 < w <= 8192 and 0 < h <= 8192):
        raise FrameRejected("range", f"frame size {w}x{h} is outside 1..8192")
    if enc not in ENCODINGS:
        raise FrameRejected("type", f"encoding {enc!r} is not one of {ENCODINGS}")
    if type(data) is not bytes:
        raise FrameRejected("type", "'data' must be binary")
    now = time.time_ns() if now_ns is None else now_ns
    cap = m["capture_ns"]
    if cap > now + future_s * 1e9:
        raise FrameRejected("future", f"capture time {(cap - now) * 1e-6:.0f} ms in the future")
    if now - cap > max_age_s * 1e9:
        raise FrameRejected("stale", f"capture time {(now - cap) * 1e-6:.0f} ms old")
    if enc in ("jpeg", "png"):
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise FrameRejected("corrupt", f"{enc} data does not decode")
        if img.shape[:2] != (h, w):
            raise FrameRejected("range", f"{enc} image is {img.shape[1]}x{img.shape[0]}, the "
                                f"message says {w}x{h}")
    else:
        ch = 1 if enc == "mono8" else 3
        if len(data) != w * h * ch:
            raise FrameRejected("range", f"{enc} data has {len(data)} bytes, {w}x{h} needs "
                                f"{w * h * ch}")
        img = np.frombuffer(data, np.uint8).reshape(h, w, ch) if ch == 3 else \
            np.frombuffer(data, np.uint8).reshape(h, w)
        if enc == "rgb8":
            img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
        elif enc == "mono8":
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    return np.asarray(img), cap, m["seq"]


class ZenohFrameSource(Source):
    """Frames published on a Zenoh key by a grabber, on the node's own frame session (never
    through the daemon's router: its links refuse messages over 72 KiB)."""

    kind = "zenoh"
    stamp_source = "grabber"

    def __init__(self, cfg: SourceConfig, zcfg: Any) -> None:
        import json

        import zenoh

        from lapctl.net.session import check_link_security, zenoh_config_dict

        if not cfg.uri:
            raise SourceError("source.uri must name the Zenoh key of the frames")
        if not (cfg.listen or cfg.connect):
            raise SourceError("source.listen or source.connect must name the frame session's "
                              "endpoints")
        self.cfg = cfg
        mode = "peer" if cfg.listen else "client"
        check_link_security(zcfg, mode, cfg.listen, cfg.connect)
        conf = zenoh_config_dict(zcfg, mode, cfg.listen, cfg.connect)
        conf["transport"]["link"]["rx"]["max_message_size"] = cfg.max_frame_bytes + 8192
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
        self.sub = self.session.declare_subscriber(cfg.uri, zenoh.handlers.RingChannel(2))
        self.rejected: Counter[str] = Counter()
        self.received = 0
        self.last_rejection = ""
        self.index = 0
        self._closed = threading.Event()

    def read(self) -> Frame:
        while not self._closed.is_set():
            try:
                sample = self.sub.recv_timeout(0.1) if hasattr(self.sub, "recv_timeout") \
                    else self.sub.try_recv()
            except Exception as e:
                if self._closed.is_set():
                    break
                raise SourceError(f"zenoh frames: {type(e).__name__}: {e}") from e
            if sample is None:
                if not hasattr(self.sub, "recv_timeout"):
                    time.sleep(0.002)
                continue
            self.received += 1
            try:
                img, cap, _ = decode_frame(sample.payload.to_bytes(), self.cfg.max_frame_bytes)
            except FrameRejected as e:
                self.rejected[e.reason] += 1
                self.last_rejection = str(e)
                continue
            self.index += 1
            return Frame(img, cap, "grabber", self.index - 1)
        raise SourceEnded("frame session closed")

    def close(self) -> None:
        self._closed.set()
        for ent in (self.sub,):
            with contextlib.suppress(Exception):
                ent.undeclare()
        self.session.close()

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "key": self.cfg.uri, "stamp_source": self.stamp_source,
                "received": self.received, "rejected": dict(self.rejected),
                "last_rejection": self.last_rejection}


# --------------------------------------------------------------------------- reader thread


@dataclass
class _Slot:
    frame: Frame | None = None
    error: SourceError | None = None
    frames: int = 0
    superseded: int = 0
    cond: threading.Condition = field(default_factory=threading.Condition)


class ThreadedSource:
    """Reads ``source`` on its own thread; :meth:`get` returns the newest frame (older unread
    ones are superseded: a late frame is worth nothing) or None after ``timeout_s``."""

    def __init__(self, source: Source) -> None:
        self.source = source
        self._slot = _Slot()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lapctl-vision-source",
                                        daemon=True)
        self._thread.start()

    def _run(self) -> None:
        s = self._slot
        while not self._stop.is_set():
            try:
                f = self.source.read()
            except SourceError as e:
                with s.cond:
                    s.error = e
                    s.cond.notify_all()
                return
            except Exception as e:  # a backend's own exception: a source error all the same
                with s.cond:
                    s.error = SourceError(f"{self.source.kind}: {type(e).__name__}: {e}")
                    s.cond.notify_all()
                return
            f.read_ns = time.time_ns()
            with s.cond:
                if s.frame is not None:
                    s.superseded += 1
                s.frame = f
                s.frames += 1
                s.cond.notify_all()

    def get(self, timeout_s: float) -> Frame | None:
        """The newest unread frame, waiting up to ``timeout_s``; raises the source's error."""
        s = self._slot
        with s.cond:
            if s.frame is None and s.error is None:
                s.cond.wait(timeout_s)
            f, s.frame = s.frame, None
            if f is None and s.error is not None:
                raise s.error
            return f

    @property
    def superseded(self) -> int:
        return self._slot.superseded

    def close(self) -> None:
        self._stop.set()
        try:
            self.source.close()
        except Exception as e:
            _log.debug("source close: %s", e)
        self._thread.join(timeout=1.0)


def open_source(cfg: SourceConfig, zcfg: Any = None) -> Source:
    """The source ``cfg`` names (``sim`` is built by :mod:`lapctl.vision.sim`)."""
    if cfg.kind in ("file", "v4l2", "pipeline"):
        return CaptureSource(cfg)
    if cfg.kind == "zenoh":
        return ZenohFrameSource(cfg, zcfg)
    raise SourceError(f"source kind {cfg.kind!r} is built by the sim runner, not open_source")


__all__ = [
    "ENCODINGS",
    "CaptureSource",
    "Frame",
    "FrameRejected",
    "Source",
    "SourceEnded",
    "SourceError",
    "ThreadedSource",
    "ZenohFrameSource",
    "decode_frame",
    "encode_frame",
    "open_source",
]
