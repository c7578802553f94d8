"""Fixtures of the vision tests: the simulated endoscope's strong barrel lens and its detector."""

from __future__ import annotations

import numpy as np
import pytest

from lapctl.config import LapctlConfig
from lapctl.vision.config import VisionConfig, load_vision_config
from lapctl.vision.detectors import Detector, DetectorContext, load_detector
from lapctl.vision.lens import Lens, camera_matrix


@pytest.fixture(scope="session")
def vcfg() -> VisionConfig:
    """The packaged lapctl:vision/sim.toml."""
    return load_vision_config("lapctl:vision/sim.toml")[0]


@pytest.fixture(scope="session")
def lens(vcfg: VisionConfig, cfg: LapctlConfig) -> Lens:
    """k1 -0.38, k2 0.16, k3 -0.03 behind the default [camera] (f 1050 px, 1280 x 1024)."""
    return Lens.from_config(vcfg.lens, cfg.camera, vcfg.undistort)


@pytest.fixture(scope="session")
def marker_detector(vcfg: VisionConfig, lens: Lens) -> Detector:
    return load_detector("markers", vcfg.detector.options,
                         DetectorContext(lens.K, lens.dist, lens.size))


def pinhole_lens(dist: list[float]) -> Lens:
    K = camera_matrix(1050.0, 1050.0, 640.0, 512.0)
    return Lens(K, np.asarray(dist, dtype=float), K, (1280, 1024))
