"""The PSM registration fit against scipy's independent rotation alignment and known truth."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hw_adapters.ros2.options import PsmOptions
from hw_adapters.ros2.registration import fit_registration, matrix_to_rpy, registration_toml
from lapctl.kinematics.transforms import rpy_to_matrix


def test_recovers_a_known_registration_within_the_noise() -> None:
    rng = np.random.default_rng(3)
    R_true = rpy_to_matrix([0.3, -0.4, 1.1])
    t_true = np.array([0.12, -0.05, 0.02])
    p_psm = rng.uniform(-0.05, 0.05, (40, 3)) + np.array([0.0, 0.0, 0.15])
    noise = rng.normal(0.0, 0.001, (40, 3))
    p_base = p_psm @ R_true.T + t_true + noise
    T, rms = fit_registration(p_psm, p_base)
    # scipy's SVD-free alignment of the centred sets, an independent solution.
    ref, _ = Rotation.align_vectors(p_base - p_base.mean(0), p_psm - p_psm.mean(0))
    np.testing.assert_allclose(T[:3, :3], ref.as_matrix(), atol=1e-9)
    # Expected angle error: sigma / (sqrt(K) r_perp) ~ 0.001 / (6.3 x 0.04) = 0.23 deg per axis.
    assert np.degrees(Rotation.from_matrix(T[:3, :3] @ R_true.T).magnitude()) < 1.5
    assert np.linalg.norm(T[:3, 3] - t_true) < 0.002
    assert 0.0012 < rms < 0.0022   # sqrt(3) x 1 mm per axis, less the fitted dof


def test_exact_points_and_the_toml_round_trip() -> None:
    R = rpy_to_matrix([0.0, 0.0, 0.5])
    t = np.array([0.12, -0.05, 0.02])
    pts = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]], dtype=float)
    T, rms = fit_registration(pts, pts @ R.T + t)
    assert rms < 1e-12
    frag = tomllib.loads(registration_toml(T))
    psm = PsmOptions(id="tool1", arm="PSM1", **frag)
    np.testing.assert_allclose(psm.registration(), T, atol=1e-6)
    for rpy in ([0.3, -0.4, 1.1], [-2.0, 0.2, -3.0], [0.1, 1.2, 0.0]):
        np.testing.assert_allclose(rpy_to_matrix(list(matrix_to_rpy(rpy_to_matrix(rpy)))),
                                   rpy_to_matrix(rpy), atol=1e-12)


def test_degenerate_input_is_refused() -> None:
    line = np.array([[0, 0, 0], [0.1, 0, 0], [0.2, 0, 0]], dtype=float)
    with pytest.raises(ValueError, match="one line"):
        fit_registration(line, line)
    with pytest.raises(ValueError, match="K >= 3"):
        fit_registration(line[:2], line[:2])
    with pytest.raises(ValueError, match="non-finite"):
        fit_registration(np.full((3, 3), np.nan), line)
