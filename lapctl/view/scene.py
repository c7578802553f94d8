"""Foxglove messages of the live view, built from a :class:`ViewSnapshot` (pure: no I/O).

Topics (each a Foxglove well-known schema where one fits, protobuf-encoded as the SDK does):

- ``/lapctl/image`` ``foxglove.CompressedImage``: a plain grey PNG of the camera's size, the
  canvas the Image panel draws the annotations on (the daemon receives keypoints, not pixels).
- ``/lapctl/image/annotations`` ``foxglove.ImageAnnotations``, in image pixels: the FoV disk
  (green; orange while a CBF row is active at the solution, red while the estimate is outside),
  the comfort disk (blue), every instrument point of the latest frame with its measurement
  uncertainty circle (``kappa_s`` standard deviations, grey when below ``min_confidence``), the
  tracked or virtual point estimate with ``kappa_s * sigma_s`` (magenta), the executed image path
  of the last ``trail_s`` (white), the planned path over the horizon with its uncertainty tube
  (cyan circles of radius ``kappa_s * sigma_k``, EQcov) and a status line.
- ``/lapctl/plots`` JSON: h, sigma_s, slack, barrier state, |qd| per joint and its limit, the
  cycle time, the period error, the state (fields named in :data:`PLOTS_SCHEMA`).
- ``/lapctl/log`` ``foxglove.Log``: supervisor transitions and the view's start and stop.
"""

from __future__ import annotations

import json
import math
import struct
import time
import zlib
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

import foxglove.messages as fm

from lapctl.config.models import LapctlConfig
from lapctl.recorder.recorder import ChannelSpec
from lapctl.spine.fov import fov_margin_px
from lapctl.view.feed import LogEvent, ViewSnapshot

TOPIC_IMAGE = "/lapctl/image"
TOPIC_ANNOTATIONS = "/lapctl/image/annotations"
TOPIC_PLOTS = "/lapctl/plots"
TOPIC_LOG = "/lapctl/log"
TOPICS = (TOPIC_IMAGE, TOPIC_ANNOTATIONS, TOPIC_PLOTS, TOPIC_LOG)
TRAIL_POINTS = 120  # the executed path is decimated to at most this many points (newest kept)

_NUM: dict[str, Any] = {"type": ["number", "null"]}
_NUMS: dict[str, Any] = {"type": "array", "items": _NUM}
PLOTS_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "lapctl.view.plots",
    "type": "object",
    "properties": {
        "cycle": {"type": "integer"},
        "state": {"type": "string"},
        "strategy": {"type": "string"},
        "status": {"type": "string"},
        "h_px2": _NUM,           # CBF value at the estimate (EQ13) [px^2]; null without one
        "h_norm": _NUM,          # h / R^2: 1 at the centre, 0 on the FoV boundary
        "margin_px": _NUM,       # R minus the estimate's distance from the centre [px]
        "sigma_s_px": _NUM,      # image std one prediction step ahead (EQcov) [px]
        "slack": _NUM,           # the CBF slack of the solution (f-units^2)
        "barrier_active": {"type": "integer"},   # 1 while a CBF row is active, else 0
        "controller_active": {"type": "integer"},  # 1 when the QP ran (not in the comfort disk)
        "qd_abs_rad_s": _NUMS,   # |commanded joint velocity| after the safety filter
        "qd_max_rad_s": _NUMS,   # its limit per joint
        "qd_ratio": _NUMS,       # |qd| / limit per joint (1 = at the limit)
        "qd_ratio_max": _NUM,
        "limit": _NUM,           # 1.0: the line the ratios must stay under
        "cycle_us": _NUM,        # the cycle's compute time
        "period_error_us": _NUM,  # tick start minus its deadline
        "solve_us": _NUM,
        "tip_slack": _NUM,       # the tips' FoV barrier slack (several instruments)
        "tips": {"type": "integer"},        # tips with an estimate
        "tips_fresh": {"type": "integer"},  # of which measured within estimator.fresh_s
        "vp_fresh": {"type": "integer"},    # 1 when the virtual point rests on fresh tips only
        "tip_priority": {"type": "string"},  # the tip whose barrier alone is kept, else ""
    },
    "additionalProperties": True,
}

_GREEN = fm.Color(r=0.2, g=0.85, b=0.3, a=1.0)
_ORANGE = fm.Color(r=1.0, g=0.55, b=0.0, a=1.0)
_RED = fm.Color(r=0.95, g=0.1, b=0.1, a=1.0)
_BLUE = fm.Color(r=0.3, g=0.6, b=1.0, a=1.0)
_WHITE = fm.Color(r=1.0, g=1.0, b=1.0, a=0.9)
_CYAN = fm.Color(r=0.0, g=0.9, b=0.9, a=1.0)
_CYAN_T = fm.Color(r=0.0, g=0.9, b=0.9, a=0.35)
_MAGENTA = fm.Color(r=1.0, g=0.2, b=0.9, a=1.0)
_MAGENTA_T = fm.Color(r=1.0, g=0.2, b=0.9, a=0.25)
_GREY = fm.Color(r=0.6, g=0.6, b=0.6, a=0.8)
_CLEAR = fm.Color(r=0.0, g=0.0, b=0.0, a=0.0)
_TEXT_BG = fm.Color(r=0.0, g=0.0, b=0.0, a=0.6)
_RGB = ((1.0, 0.85, 0.1), (0.55, 1.0, 0.35), (1.0, 0.5, 0.5), (0.7, 0.6, 1.0), (0.4, 0.9, 1.0),
        (1.0, 0.7, 0.3))
_PALETTE = tuple(fm.Color(r=r, g=g, b=b, a=1.0) for r, g, b in _RGB)
_PALETTE_FAINT = tuple(fm.Color(r=r, g=g, b=b, a=0.45) for r, g, b in _RGB)
_LEVELS = {"debug": fm.LogLevel.Debug, "info": fm.LogLevel.Info,
           "warning": fm.LogLevel.Warning, "error": fm.LogLevel.Error}


@dataclass(frozen=True)
class ViewGeometry:
    """What the scene needs of the configuration (pixels, rad/s)."""

    width_px: int
    height_px: int
    center_px: tuple[float, float]
    radius_px: float
    comfort_px: float
    kappa_s: float                # the chance constraint's quantile (p_s)
    measurement_std_px: float     # the Kalman filter's measurement noise
    min_confidence: float
    tracked: str                  # "tip" or "virtual"
    tip_id: str
    qd_max_rad_s: tuple[float, ...]

    @classmethod
    def from_config(cls, cfg: LapctlConfig) -> ViewGeometry:
        c = cfg.fov_center_px
        return cls(
            width_px=int(cfg.camera.width_px), height_px=int(cfg.camera.height_px),
            center_px=(float(c[0]), float(c[1])), radius_px=float(cfg.fov.radius_px),
            comfort_px=float(cfg.fov.comfort_radius_px),
            kappa_s=float(NormalDist().inv_cdf(cfg.controller.p_s)),
            measurement_std_px=float(cfg.estimator.measurement_std_px),
            min_confidence=float(cfg.estimator.min_confidence),
            tracked=str(cfg.estimator.tracked), tip_id=str(cfg.estimator.tip_id),
            qd_max_rad_s=tuple(float(v) for v in cfg.robot.qd_max_rad_s),
        )


def _ts(ns: int) -> fm.Timestamp:
    return fm.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _pt(x: float, y: float) -> fm.Point2:
    return fm.Point2(x=float(x), y=float(y))


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def grey_png(width: int, height: int, level: int = 40) -> bytes:
    """A uniform 8-bit grey PNG of ``width`` x ``height`` (a few kB for a full-HD image)."""
    row = b"\x00" + bytes([level]) * width
    raw = zlib.compress(row * height, 9)

    def chunk(tag: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + tag + data
                + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", raw) + chunk(b"IEND", b"")


def channel_specs() -> list[ChannelSpec]:
    """The view's channels with their schemas (the same in the server and the recordings)."""
    specs = []
    for topic, typ in ((TOPIC_IMAGE, fm.CompressedImage), (TOPIC_ANNOTATIONS, fm.ImageAnnotations),
                       (TOPIC_LOG, fm.Log)):
        s = typ.get_schema()
        specs.append(ChannelSpec(topic, s.name, s.encoding, bytes(s.data), "protobuf"))
    specs.append(ChannelSpec(TOPIC_PLOTS, str(PLOTS_SCHEMA["title"]), "jsonschema",
                             json.dumps(PLOTS_SCHEMA).encode("utf-8"), "json"))
    return specs


class ViewScene:
    """Builds the view's messages; keeps the executed path of the last ``trail_s`` seconds."""

    def __init__(self, geom: ViewGeometry, trail_s: float = 3.0) -> None:
        self.geom = geom
        self.trail_ns = int(trail_s * 1e9)
        self.trail: deque[tuple[int, float, float]] = deque()
        self._png = grey_png(geom.width_px, geom.height_px)
        self._colors: dict[str, int] = {}

    # ------------------------------------------------------------------ messages

    def messages(self, snap: ViewSnapshot) -> list[tuple[str, bytes]]:
        """``(topic, encoded message)`` for one snapshot: annotations and plots."""
        self._extend_trail(snap)
        return [
            (TOPIC_ANNOTATIONS, self.annotations(snap).encode()),
            (TOPIC_PLOTS, json.dumps(self.plots(snap), allow_nan=False).encode("utf-8")),
        ]

    def background(self, stamp_ns: int) -> bytes:
        """The grey canvas as an encoded ``foxglove.CompressedImage``."""
        return fm.CompressedImage(timestamp=_ts(stamp_ns), frame_id="camera", data=self._png,
                                  format="png").encode()

    def log(self, ev: LogEvent) -> bytes:
        """One :class:`LogEvent` as an encoded ``foxglove.Log``."""
        return fm.Log(timestamp=_ts(ev.stamp_ns), level=_LEVELS.get(ev.level, fm.LogLevel.Info),
                      message=ev.text, name="lapctl").encode()

    def _extend_trail(self, snap: ViewSnapshot) -> None:
        s = snap.out.s_px
        tr = self.trail
        if tr and snap.now_ns < tr[-1][0]:
            tr.clear()  # time went back (a new eval run): a new path
        if s is not None and math.isfinite(s[0]) and math.isfinite(s[1]):
            tr.append((snap.now_ns, s[0], s[1]))
        while tr and tr[0][0] < snap.now_ns - self.trail_ns:
            tr.popleft()

    def barrier_active(self, snap: ViewSnapshot) -> bool:
        """A CBF row (of the tracked point or of a tip) active at the solution, or a slack in
        use."""
        o = snap.out
        return bool(o.cbf_active or o.slack_used or o.tip_slack > 1e-6)

    def color_of(self, tip_id: str, faint: bool = False) -> fm.Color:
        """One colour per instrument id, kept for the whole run (``faint``: translucent)."""
        i = self._colors.get(tip_id)
        if i is None:
            i = self._colors[tip_id] = len(self._colors) % len(_RGB)
        return _PALETTE_FAINT[i] if faint else _PALETTE[i]

    def annotations(self, snap: ViewSnapshot) -> fm.ImageAnnotations:
        """The image-plane scene (see the module docstring)."""
        g, out = self.geom, snap.out
        cx, cy = g.center_px
        circles: list[fm.CircleAnnotation] = []
        points: list[fm.PointsAnnotation] = []
        texts: list[fm.TextAnnotation] = []
        barrier = self.barrier_active(snap)
        outside = out.s_px is not None and math.isfinite(out.h_px2) and out.h_px2 < 0.0
        fov_color = _RED if outside else (_ORANGE if barrier else _GREEN)
        circles.append(fm.CircleAnnotation(position=_pt(cx, cy), diameter=2 * g.radius_px,
                                           thickness=4.0 if barrier else 2.0,
                                           fill_color=_CLEAR, outline_color=fov_color))
        circles.append(fm.CircleAnnotation(position=_pt(cx, cy), diameter=2 * g.comfort_px,
                                           thickness=1.5, fill_color=_CLEAR, outline_color=_BLUE))

        # Every instrument point of the latest frame, with its measurement uncertainty.
        r_meas = g.kappa_s * g.measurement_std_px
        frame = snap.keypoints
        if frame is not None:
            for k in frame.points:
                if not (math.isfinite(k.u_px) and math.isfinite(k.v_px)):
                    continue
                col = self.color_of(k.id) if k.conf >= g.min_confidence else _GREY
                circles.append(fm.CircleAnnotation(position=_pt(k.u_px, k.v_px),
                                                   diameter=max(2 * r_meas, 4.0), thickness=1.5,
                                                   fill_color=_CLEAR, outline_color=col))
                points.append(fm.PointsAnnotation(type=fm.PointsAnnotationType.Points,
                                                  points=[_pt(k.u_px, k.v_px)], outline_color=col,
                                                  fill_color=col, thickness=8.0))
                texts.append(fm.TextAnnotation(position=_pt(k.u_px + 10, k.v_px - 10),
                                               text=f"{k.id} {k.conf:.2f}", font_size=18.0,
                                               text_color=col, background_color=_TEXT_BG))

        time.sleep(0)  # the publisher thread: let the control loop take the GIL between parts
        # Each tip's own estimate (several instruments, issue 13): a cross with its filter's
        # kappa_s-sigma circle; solid when measured within estimator.fresh_s, faint when only
        # predicted (occluded, or from the instrument arm's kinematics).
        for tid, (tx, ty) in out.tips_px.items():
            if not (math.isfinite(tx) and math.isfinite(ty)):
                continue
            fresh = out.tips_fresh.get(tid, False)
            c = self.color_of(tid, faint=not fresh)
            a = 9.0
            points.append(fm.PointsAnnotation(
                type=fm.PointsAnnotationType.LineList,
                points=[_pt(tx - a, ty - a), _pt(tx + a, ty + a), _pt(tx - a, ty + a),
                        _pt(tx + a, ty - a)], outline_color=c, thickness=2.0))
            sd = out.tips_sigma_px.get(tid, 0.0)
            if math.isfinite(sd) and sd > 0.0:
                circles.append(fm.CircleAnnotation(position=_pt(tx, ty),
                                                   diameter=max(2.0 * g.kappa_s * sd, 4.0),
                                                   thickness=1.0, fill_color=_CLEAR,
                                                   outline_color=c))
            pri = "  priority" if out.tip_priority == tid else ""
            texts.append(fm.TextAnnotation(
                position=_pt(tx + 10, ty + 24),
                text=f"{tid} est{'' if fresh else ' (predicted)'}{pri}", font_size=16.0,
                text_color=c, background_color=_TEXT_BG))

        # The executed path (the estimate over the last trail_s, at most TRAIL_POINTS drawn).
        tr = self.trail
        if len(tr) >= 2:
            step = -(-len(tr) // TRAIL_POINTS)
            pts = [_pt(x, y) for _, x, y in list(tr)[::-1][::step][::-1]]
            points.append(fm.PointsAnnotation(type=fm.PointsAnnotationType.LineStrip, points=pts,
                                              outline_color=_WHITE, thickness=2.0))
        time.sleep(0)

        # The planned path over the horizon and its uncertainty tube (EQpred, EQcov).
        plan, sig = out.plan_px, out.plan_sigma_px
        if plan is not None and len(plan) >= 2:
            pts = [_pt(p[0], p[1]) for p in plan]
            points.append(fm.PointsAnnotation(type=fm.PointsAnnotationType.LineStrip, points=pts,
                                              outline_color=_CYAN, thickness=2.5))
            if sig is not None:
                for p, s in zip(plan[1:], sig[1:], strict=False):
                    d = 2.0 * g.kappa_s * float(s)
                    if d > 1.0 and math.isfinite(d):
                        circles.append(fm.CircleAnnotation(position=_pt(p[0], p[1]), diameter=d,
                                                           thickness=1.0, fill_color=_CLEAR,
                                                           outline_color=_CYAN_T))

        # The tracked (or virtual) point estimate with kappa_s * sigma_s.
        if out.s_px is not None:
            sx, sy = out.s_px
            d = max(2.0 * g.kappa_s * out.sigma_s_px, 6.0)
            circles.append(fm.CircleAnnotation(position=_pt(sx, sy), diameter=d, thickness=2.0,
                                               fill_color=_MAGENTA_T, outline_color=_MAGENTA))
            label = "virtual point" if g.tracked == "virtual" else f"tracked {g.tip_id}"
            texts.append(fm.TextAnnotation(position=_pt(sx + 12, sy + 28), text=label,
                                           font_size=18.0, text_color=_MAGENTA,
                                           background_color=_TEXT_BG))
        if out.s_next_px is not None:
            points.append(fm.PointsAnnotation(type=fm.PointsAnnotationType.Points,
                                              points=[_pt(*out.s_next_px)], outline_color=_CYAN,
                                              fill_color=_CYAN, thickness=6.0))

        h = "-" if not math.isfinite(out.h_px2) else f"{out.h_px2:.0f}"
        line = (f"{snap.state}  {snap.strategy}  {out.status.value}  "
                f"barrier {'ACTIVE' if barrier else 'inactive'}  h {h} px^2  "
                f"sigma_s {out.sigma_s_px:.1f} px")
        texts.append(fm.TextAnnotation(position=_pt(20, 40), text=line, font_size=24.0,
                                       text_color=fov_color, background_color=_TEXT_BG))
        return fm.ImageAnnotations(timestamp=_ts(snap.now_ns), circles=circles, points=points,
                                   texts=texts)

    def plots(self, snap: ViewSnapshot) -> dict[str, Any]:
        """The ``/lapctl/plots`` message (see :data:`PLOTS_SCHEMA`)."""
        g, out = self.geom, snap.out
        qd = [abs(float(v)) for v in snap.qd_cmd]
        lim = list(g.qd_max_rad_s)
        ratio = [q / m if m > 0 else 0.0 for q, m in zip(qd, lim, strict=False)]
        h = _finite(out.h_px2)
        margin = None
        if out.s_px is not None:
            margin = fov_margin_px(out.s_px, g.center_px, g.radius_px)
        return {
            "cycle": int(snap.cycle),
            "state": snap.state,
            "strategy": snap.strategy,
            "status": out.status.value,
            "h_px2": h,
            "h_norm": None if h is None else h / g.radius_px**2,
            "margin_px": _finite(margin) if margin is not None else None,
            "sigma_s_px": _finite(out.sigma_s_px),
            "slack": _finite(out.slack),
            "barrier_active": int(self.barrier_active(snap)),
            "controller_active": int(out.active),
            "qd_abs_rad_s": _finite_list(qd),
            "qd_max_rad_s": lim,
            "qd_ratio": _finite_list(ratio),
            "qd_ratio_max": _finite(max(ratio, default=0.0)),
            "limit": 1.0,
            "cycle_us": _finite(snap.cycle_us),
            "period_error_us": _finite(snap.period_error_us),
            "solve_us": _finite(out.solve_us),
            "tip_slack": _finite(out.tip_slack),
            "tips": len(out.tips_px),
            "tips_fresh": sum(1 for v in out.tips_fresh.values() if v),
            "vp_fresh": int(out.vp_fresh),
            "tip_priority": out.tip_priority,
        }


def _finite_list(xs: Sequence[float]) -> list[float | None]:
    return [_finite(x) for x in xs]


__all__ = [
    "PLOTS_SCHEMA",
    "TOPICS",
    "TOPIC_ANNOTATIONS",
    "TOPIC_IMAGE",
    "TOPIC_LOG",
    "TOPIC_PLOTS",
    "ViewGeometry",
    "ViewScene",
    "channel_specs",
    "grey_png",
]
