"""The vision node's own TOML file (docs/vision.md): lens, undistortion, source, detector, status.

It is separate from the daemon's config (which is strict and describes the controller): the node
reads the daemon's config too, for ``[camera]`` (the pinhole camera the keypoints are published
in), ``[robot] name`` (the key root) and ``[zenoh]``. Every model forbids unknown keys; errors
name the TOML path (:class:`lapctl.exceptions.ConfigError`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, ValidationError, model_validator

from lapctl.config.models import FiniteFloat, PositiveFloat, Strict

SourceKind = Literal["file", "v4l2", "pipeline", "zenoh", "sim"]


class LensConfig(Strict):
    """The real camera's calibrated model (OpenCV's radial-tangential model), of the distorted
    image as the source delivers it [px]. ``lapctl calibrate camera`` writes this table."""

    fx_px: PositiveFloat
    fy_px: PositiveFloat
    u0_px: FiniteFloat
    v0_px: FiniteFloat
    width_px: Annotated[int, Field(gt=0)]
    height_px: Annotated[int, Field(gt=0)]
    # k1, k2, p1, p2[, k3[, k4, k5, k6]]: 4, 5 or 8 coefficients.
    distortion: list[FiniteFloat] = Field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0, 0.0])

    @model_validator(mode="after")
    def _check(self) -> LensConfig:
        if len(self.distortion) not in (4, 5, 8):
            raise ValueError("distortion needs 4, 5 or 8 coefficients (k1 k2 p1 p2 [k3 [k4 k5 k6]])")
        return self


class UndistortConfig(Strict):
    """``cv2.undistortPointsIter``'s stopping rule: at most ``max_iterations``, or when the
    reprojection of the estimate moves less than ``epsilon`` (normalized image units)."""

    max_iterations: Annotated[int, Field(ge=5, le=1000)] = 100
    epsilon: Annotated[float, Field(gt=0.0, le=1e-3)] = 1e-9


class SourceConfig(Strict):
    """Where frames come from.

    ``uri``: file path (``file``), device path or index (``v4l2``), an OpenCV capture string
    (``pipeline``: an FFmpeg URL such as ``rtsp://...`` or a GStreamer pipeline ending in
    ``appsink``, when OpenCV is built with GStreamer), or the Zenoh key (``zenoh``).
    """

    kind: SourceKind = "sim"
    uri: str = ""
    backend: Literal["any", "ffmpeg", "gstreamer", "v4l2"] = "any"
    # Replay a file at its own frame rate (True) or as fast as the node can (False).
    realtime: bool = True
    # No frame for this long: the source is stalled (status fault, no keypoints) [s].
    stall_timeout_s: PositiveFloat = 0.5
    # Wait between reopen attempts of a lost device or pipeline [s].
    reopen_s: PositiveFloat = 1.0
    # zenoh: the frame session's own endpoints (frames never pass the daemon's router, whose
    # links refuse messages over 72 KiB), and the largest frame message accepted [bytes].
    listen: list[str] = Field(default_factory=list)
    connect: list[str] = Field(default_factory=list)
    max_frame_bytes: Annotated[int, Field(gt=1024, le=64 * 1024 * 1024)] = 8 * 1024 * 1024
    # sim: the scenario and seed of the rendered scene (default: the daemon config's [sim]).
    scenario: str | None = None
    seed: int | None = None
    # sim: render conditions (lapctl.vision.render.Conditions field names).
    conditions: dict[str, Any] = Field(default_factory=dict)
    # sim: render in a process of its own, the frame handed back through shared memory (the
    # plant's 100 Hz thread then never waits for the renderer's Python parts). No gain measured
    # on 2 shared cores (docs/vision.md section 8), so off by default.
    render_process: bool = False


class DetectorConfig(Strict):
    """The detector plugin (entry point group ``lapctl.detectors``) and its own options."""

    name: str = "markers"
    options: dict[str, Any] = Field(default_factory=dict)


class StatusConfig(Strict):
    """The node's status message (``vision/status``)."""

    rate_hz: Annotated[float, Field(gt=0.0, le=50.0)] = 2.0


class ViewConfig(Strict):
    """The node's own Foxglove view: the frame with its detections drawn over it."""

    enabled: bool = False
    listen: str = "127.0.0.1:8766"
    rate_hz: Annotated[float, Field(gt=0.0, le=60.0)] = 10.0
    jpeg_quality: Annotated[int, Field(ge=10, le=100)] = 70


class VisionConfig(Strict):
    """The whole vision file."""

    # The daemon config (``lapctl:NAME`` or a path relative to this file); --config overrides.
    config: str | None = None
    lens: LensConfig
    undistort: UndistortConfig = UndistortConfig()
    source: SourceConfig = SourceConfig()
    detector: DetectorConfig = DetectorConfig()
    status: StatusConfig = StatusConfig()
    view: ViewConfig = ViewConfig()


def vision_config_from_dict(data: dict[str, Any], source: str = "<dict>") -> VisionConfig:
    """Validate ``data``; :class:`ConfigError` listing every problem with its TOML path."""
    from lapctl.config.load import validation_problems
    from lapctl.exceptions import ConfigError

    try:
        return VisionConfig.model_validate(data)
    except ValidationError as e:
        problems = validation_problems(e)
        raise ConfigError(f"{source}: {len(problems)} problem(s)", problems) from e


def load_vision_config(path: str | Path) -> tuple[VisionConfig, Path]:
    """The vision file at ``path`` (``lapctl:NAME`` for a packaged one) and its resolved path."""
    from lapctl.config.load import read_toml
    from lapctl.resources import resolve_ref

    p = resolve_ref(str(path), Path.cwd())
    return vision_config_from_dict(read_toml(p), str(p)), p


__all__ = [
    "DetectorConfig",
    "LensConfig",
    "SourceConfig",
    "StatusConfig",
    "UndistortConfig",
    "ViewConfig",
    "VisionConfig",
    "load_vision_config",
    "vision_config_from_dict",
]
