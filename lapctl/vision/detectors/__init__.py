"""Detectors: a plugin point like the adapters (entry point group ``lapctl.detectors``).

A detector takes one BGR frame (H, W, 3) uint8 of the **distorted** source image and returns
:class:`Detection` s in that image's pixels; the node undistorts them (``lapctl.vision.lens``).
It raises :class:`DetectorError` when it cannot judge the frame (a model's garbage output):
then the node publishes nothing for that frame, never a keypoint it does not trust.

A plugin is a class with ``name``, ``Options`` (a :class:`lapctl.config.models.Strict` model of
``[detector] options``), ``__init__(options, context)`` and ``detect(image) -> list[Detection]``,
registered in its package's ``pyproject.toml``::

    [project.entry-points."lapctl.detectors"]
    mine = "my_package.detector:MyDetector"
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray
from pydantic import ValidationError

from lapctl.config.models import Strict
from lapctl.exceptions import ConfigError, LapctlError

GROUP = "lapctl.detectors"
Image = NDArray[Any]  # uint8 BGR (H, W, 3); cv2 types its results loosely


class DetectorError(LapctlError):
    """A detector could not judge a frame (or could not start); no keypoint comes of it."""


@dataclass(frozen=True)
class Detection:
    """One tool point in the distorted source image.

    ``u_px``, ``v_px`` [px]; ``conf`` in [0, 1]; ``depth_m`` [m] along the camera's optical axis
    when the detector measures it (fiducials), else None; ``axis_in_camera`` the shaft's unit
    direction (tip -> handle) in ``camera`` when known.
    """

    id: str
    u_px: float
    v_px: float
    conf: float
    depth_m: float | None = None
    axis_in_camera: tuple[float, float, float] | None = None

    def valid(self) -> bool:
        """Finite numbers, ``conf`` in [0, 1], a positive depth when given."""
        vals = [self.u_px, self.v_px, self.conf]
        if self.depth_m is not None:
            vals.append(self.depth_m)
        if not all(isinstance(x, float | int) and math.isfinite(x) for x in vals):
            return False
        if not 0.0 <= self.conf <= 1.0:
            return False
        return self.depth_m is None or self.depth_m > 0.0


@dataclass(frozen=True)
class DetectorContext:
    """What a detector may need besides its options: the lens's intrinsics (distorted image)
    ``K`` (3, 3), ``dist`` (k,), the image size (W, H) and the directory relative paths in the
    options are relative to."""

    K: NDArray[np.float64]
    dist: NDArray[np.float64]
    size: tuple[int, int]
    base_dir: str = "."


class Detector:
    """Base class of the detector plugins."""

    name: ClassVar[str] = ""
    Options: ClassVar[type[Strict]] = Strict

    def __init__(self, options: Strict, context: DetectorContext) -> None:
        self.options = options
        self.context = context

    def detect(self, image: Image) -> list[Detection]:
        """The tool points of ``image`` (BGR, (H, W, 3) uint8)."""
        raise NotImplementedError


def available_detectors() -> dict[str, EntryPoint]:
    """Entry points of the group ``lapctl.detectors`` by name."""
    return {ep.name: ep for ep in entry_points(group=GROUP)}


def load_detector(name: str, options: dict[str, Any], context: DetectorContext) -> Detector:
    """The detector ``name`` with ``options`` (validated against its ``Options``).

    :class:`ConfigError` for an unknown name or bad options (with the TOML path), and
    :class:`DetectorError` when the plugin fails to load or to start (a model file that does
    not load, say).
    """
    eps = available_detectors()
    ep = eps.get(name)
    if ep is None:
        names = ", ".join(sorted(eps)) or "none (is lapctl installed?)"
        raise ConfigError(f"unknown detector {name!r}", [("detector.name", f"available: {names}")])
    try:
        cls = ep.load()
    except Exception as e:
        raise DetectorError(f"detector {name!r} ({ep.value}) cannot be loaded: "
                            f"{type(e).__name__}: {e}") from e
    if not (isinstance(cls, type) and issubclass(cls, Detector)):
        raise DetectorError(f"detector {name!r} ({ep.value}) is not a lapctl.vision.detectors."
                            "Detector")
    try:
        opts = cls.Options.model_validate(options)
    except ValidationError as e:
        from lapctl.config.load import validation_problems

        probs = [(f"detector.options.{p}", m) for p, m in validation_problems(e)]
        raise ConfigError(f"detector {name!r}: invalid options", probs) from e
    try:
        return cls(opts, context)
    except (ConfigError, DetectorError):
        raise
    except Exception as e:
        raise DetectorError(f"detector {name!r} failed to start: {type(e).__name__}: {e}") from e


__all__ = [
    "GROUP",
    "Detection",
    "Detector",
    "DetectorContext",
    "DetectorError",
    "available_detectors",
    "load_detector",
]
