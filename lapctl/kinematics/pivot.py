"""Trocar calibration: the point nearest to every recorded shaft line (docs/method.md section 10).

With the scope pivoted by hand in the port, every shaft line ``p_k + t z_k`` (camera origin and
shaft direction from the joint states through the arm's model) passes near the trocar point.
The least-squares point minimizes ``sum |(I - z_k z_k^T)(p - p_k)|^2``:

    A = sum (I - z_k z_k^T),   p_t = A^-1 sum (I - z_k z_k^T) p_k

``A / m`` has eigenvalues in [0, 1]; its smallest one says whether the pivots spanned enough
directions (it is about ``sin^2`` of the spread half-angle; all lines parallel: 0, and the point
along them is undetermined). The residuals are the distances of the lines to ``p_t``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lapctl.exceptions import LapctlError
from lapctl.kinematics.rcm import RcmModel

Array = NDArray[np.float64]

#: Smallest eigenvalue of ``A / m`` accepted by default: about 3 degrees of spread half-angle.
MIN_EIGENVALUE = 3e-3


class PivotCalibrationError(LapctlError):
    """The recorded pivots cannot determine the trocar point (too few, or too little spread)."""


@dataclass(frozen=True)
class PivotEstimate:
    """The estimated trocar point in ``base`` [m] and how well the lines determine it."""

    p_trocar_in_base_m: Array
    lines: int
    residual_rms_m: float       # RMS distance from the lines to the point
    residual_max_m: float
    min_eigenvalue: float       # of A / m, in [0, 1]
    condition: float            # largest over smallest eigenvalue of A
    spread_deg: float           # largest angle between a shaft direction and their mean
    insertion_min_m: float      # lens ahead of the point along the shaft
    insertion_max_m: float


def intersect_lines(points_m: Array, dirs: Array, min_eigenvalue: float = MIN_EIGENVALUE) -> PivotEstimate:
    """Least-squares intersection of ``m`` lines ``points_m[k] + t dirs[k]`` (both (m, 3)).

    Raises :class:`PivotCalibrationError` when ``m < 2`` or the smallest eigenvalue of ``A / m``
    is below ``min_eigenvalue`` (the lines are too close to parallel).
    """
    P = np.asarray(points_m, dtype=float)
    Z = np.asarray(dirs, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or Z.shape != P.shape:
        raise PivotCalibrationError(f"need (m, 3) points and directions, got {P.shape}, {Z.shape}")
    m = P.shape[0]
    if m < 2:
        raise PivotCalibrationError(f"need at least 2 shaft lines, got {m}")
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(Z))):
        raise PivotCalibrationError("non-finite joint states")
    Z = Z / np.linalg.norm(Z, axis=1, keepdims=True)
    proj = np.eye(3)[None, :, :] - Z[:, :, None] * Z[:, None, :]  # (m, 3, 3)
    A = proj.sum(axis=0)
    b = np.einsum("kij,kj->i", proj, P)
    lam = np.linalg.eigvalsh(A)
    lam_min = float(lam[0] / m)
    mean_dir = Z.mean(axis=0)
    mean_dir /= np.linalg.norm(mean_dir)
    spread = float(np.degrees(np.max(np.arccos(np.clip(Z @ mean_dir, -1.0, 1.0)))))
    if lam_min < min_eigenvalue:
        raise PivotCalibrationError(
            f"the {m} shaft lines are too close to parallel (smallest eigenvalue {lam_min:.2g} "
            f"< {min_eigenvalue:.2g}, spread {spread:.1f} deg): pivot the scope further in the "
            "port, in more than one direction"
        )
    p = np.linalg.solve(A, b)
    r = np.einsum("kij,kj->ki", proj, p[None, :] - P)
    dist = np.linalg.norm(r, axis=1)
    ins = np.einsum("ki,ki->k", Z, P - p[None, :])
    return PivotEstimate(
        p_trocar_in_base_m=p,
        lines=m,
        residual_rms_m=float(np.sqrt(np.mean(dist**2))),
        residual_max_m=float(np.max(dist)),
        min_eigenvalue=lam_min,
        condition=float(lam[-1] / lam[0]) if lam[0] > 0 else float("inf"),
        spread_deg=spread,
        insertion_min_m=float(np.min(ins)),
        insertion_max_m=float(np.max(ins)),
    )


def shaft_lines(model: RcmModel, Q: Array) -> tuple[Array, Array]:
    """``(points (m, 3), dirs (m, 3))``: the shaft lines of joint states ``Q`` (m, n) [rad]."""
    Q = np.asarray(Q, dtype=float)
    if Q.ndim != 2 or Q.shape[1] != model.arm.n:
        raise PivotCalibrationError(f"joint states must be (m, {model.arm.n}), got {Q.shape}")
    lines = [model.shaft_line(q) for q in Q]
    return np.array([p for p, _ in lines]), np.array([z for _, z in lines])


def calibrate_trocar(
    model: RcmModel, Q: Array, min_eigenvalue: float = MIN_EIGENVALUE
) -> PivotEstimate:
    """The trocar point of joint states recorded while the scope pivoted in the port."""
    P, Z = shaft_lines(model, Q)
    return intersect_lines(P, Z, min_eigenvalue)


def simulate_pivots(
    model: RcmModel,
    q0: Sequence[float] | Array,
    count: int,
    rng: np.random.Generator,
    step_rad: float = 0.01,
    noise_rad: float = 0.0,
    pull: float = 3.0,
) -> Array:
    """Joint states (count, n) of a hand pivoting the scope about ``model``'s trocar point.

    A random walk in the null space of the RCM Jacobians (pan, tilt, roll at a fixed insertion),
    pulled back toward ``q0`` (``pull`` per rad) so that it stays a hand's pivot, with a
    Gauss-Newton correction back onto the port each step; ``noise_rad`` adds white encoder
    noise to the recorded states (not to the motion).
    """
    q_start = np.asarray(q0, dtype=float)
    q = q_start.copy()
    n = q.shape[0]
    out = np.empty((count, n))
    direction = rng.normal(size=n)
    for k in range(count):
        st = model.state(q)
        J = np.vstack([st.J_lateral, st.J_insertion])
        _, _, Vt = np.linalg.svd(J)
        null = Vt[3:].T  # (n, n - 3): lateral error (rank 2) and insertion
        direction = 0.9 * direction + 0.45 * rng.normal(size=n)
        dq = null @ (null.T @ (direction - pull * (q - q_start) / step_rad * 0.01))
        dq *= step_rad / max(float(np.max(np.abs(dq))), 1e-12)
        q = q + dq
        for _ in range(2):  # back onto the port
            st = model.state(q)
            q = q - np.linalg.pinv(st.J_lateral, rcond=1e-6) @ st.lateral_m
        out[k] = q + rng.normal(0.0, noise_rad, n)
    return out


__all__ = [
    "MIN_EIGENVALUE",
    "PivotCalibrationError",
    "PivotEstimate",
    "calibrate_trocar",
    "intersect_lines",
    "shaft_lines",
    "simulate_pivots",
]
