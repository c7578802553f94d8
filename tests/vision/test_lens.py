"""Undistortion against the exact forward model, and the whole undistorted field on the wire."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from lapctl.config import LapctlConfig
from lapctl.exceptions import ConfigError
from lapctl.messages import Keypoint, KeypointFrame
from lapctl.vision.lens import Lens, check_lens
from lapctl.wire import decode_keypoints, encode_keypoints
from lapctl.wire.decode import keypoint_field
from lapctl.wire.limits import WireLimits

from .conftest import pinhole_lens


def _grid(lens: Lens, step: int = 16) -> np.ndarray:
    w, h = lens.size
    ys, xs = np.mgrid[0 : h + 1 : step, 0 : w + 1 : step]
    return np.c_[xs.ravel(), ys.ravel()].astype(float)


def test_iterated_undistortion_is_the_exact_inverse(lens: Lens) -> None:
    """Undistorted grid points, distorted again by cv2.projectPoints (the model itself), land
    on the pixels they came from to 1e-6 px; OpenCV's default undistortPoints misses by px."""
    p = _grid(lens)
    und = lens.undistort(p)
    assert np.max(np.abs(lens.distort(und) - p)) < 1e-6
    default = cv2.undistortPoints(p.reshape(-1, 1, 2), lens.K, lens.dist, None, lens.P)
    err_default = np.max(np.hypot(*(default.reshape(-1, 2) - und).T))
    assert err_default > 3.0  # 3.7 px at the periphery on this lens (docs/vision.md section 3)


def test_exact_inverse_from_known_points(lens: Lens) -> None:
    """Points placed in the pinhole camera, distorted by the model, come back exactly."""
    rng = np.random.default_rng(3)
    truth = np.c_[rng.uniform(-200, 1480, 500), rng.uniform(-150, 1170, 500)]
    d = lens.distort(truth)
    inside = (d[:, 0] >= 0) & (d[:, 0] <= 1280) & (d[:, 1] >= 0) & (d[:, 1] <= 1024)
    assert inside.sum() > 300
    back = lens.undistort(d[inside])
    assert np.max(np.hypot(*(back - truth[inside]).T)) < 1e-6


def test_the_whole_undistorted_field_reaches_the_controller(lens: Lens,
                                                            cfg: LapctlConfig) -> None:
    """Under this strong barrel lens about a quarter of the image undistorts outside
    [0, W] x [0, H]; every border pixel's point is still accepted by the daemon's decoder."""
    p = _grid(lens, 8)
    und = lens.undistort(p)
    outside = ~((und[:, 0] >= 0) & (und[:, 0] <= 1280) & (und[:, 1] >= 0) & (und[:, 1] <= 1024))
    assert 0.18 < outside.mean() < 0.30
    limits = WireLimits.from_config(cfg)
    check_lens(lens, keypoint_field(limits))
    border = lens.undistort(lens.border(16))
    pts = tuple(Keypoint(f"p{i}", float(u), float(v), None, 1.0)
                for i, (u, v) in enumerate(border[:64]))
    fr = decode_keypoints(encode_keypoints(KeypointFrame(1, pts), seq=0, stamp_ns=1), limits).body
    assert len(fr.points) == len(pts) and fr.dropped == ()
    far = (KeypointFrame(1, (Keypoint("x", -0.6 * 1280, 500.0, None, 1.0),)))
    fr = decode_keypoints(encode_keypoints(far, seq=1, stamp_ns=1), limits).body
    assert fr.points == () and fr.dropped == (("x", "outside_image"),)


def test_a_folding_lens_is_refused(cfg: LapctlConfig) -> None:
    """A radial model that folds over inside the image cannot be inverted: refused, named."""
    bad = pinhole_lens([-0.45, 0.25, 0.0, 0.0, -0.08])
    with pytest.raises(ConfigError, match="not invertible"):
        check_lens(bad, keypoint_field(WireLimits.from_config(cfg)))


def test_a_field_wider_than_the_wire_is_refused(cfg: LapctlConfig) -> None:
    wide = pinhole_lens([-0.38, 0.16, 0.0, 0.0, -0.03])
    small_field = (-100.0, -100.0, 1380.0, 1124.0)
    with pytest.raises(ConfigError, match="does not fit"):
        check_lens(wide, small_field)
