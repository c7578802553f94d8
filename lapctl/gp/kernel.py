"""Squared-exponential kernel of the GP residual model (paper eq. ``kk``)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lapctl.exceptions import LapctlError

Array = NDArray[np.float64]


def se_kernel_scaled(A_scaled: Array, B_scaled: Array, signal_variance: float) -> Array:
    """Kernel matrix (m, k) of inputs already divided by their length-scales; no checks.

    ``k(a, b) = sigma_f^2 exp(-|a - b|^2 / 2)`` for ``A_scaled`` (m, D), ``B_scaled`` (k, D).
    Squared distances come from explicit differences, not ``|a|^2 + |b|^2 - 2 a.b``: that
    expansion cancels badly for inputs far from the origin, and the diagonal of ``k(Z, Z)`` is
    then exactly ``sigma_f^2``. The hot path of ``ResidualGP`` calls this directly.
    """
    d = A_scaled[:, None, :] - B_scaled[None, :, :]
    sq = np.einsum("ijk,ijk->ij", d, d)
    np.multiply(sq, -0.5, out=sq)
    np.exp(sq, out=sq)
    np.multiply(sq, signal_variance, out=sq)
    return sq


def se_kernel(
    A: ArrayLike, B: ArrayLike, signal_variance: float, length_scales: ArrayLike
) -> Array:
    """Kernel matrix ``K`` (m, k), ``K_ij = sigma_f^2 exp(-(a_i - b_j)^T L^-1 (a_i - b_j) / 2)``.

    Paper eq. ``kk`` with ``L = diag(l_1^2, ..., l_D^2)`` (docs/method.md section 6): ``A`` (m, D),
    ``B`` (k, D), ``signal_variance`` = ``sigma_f^2`` in the output's units squared,
    ``length_scales`` (D,) (or a scalar for all inputs) in the inputs' units. The same
    convention as scikit-learn's ``ConstantKernel(sigma_f^2) * RBF(l)``.
    """
    a = np.asarray(A, dtype=float)
    b = np.asarray(B, dtype=float)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise LapctlError(
            f"se_kernel needs A (m, D) and B (k, D) with the same D, got {a.shape} and {b.shape}"
        )
    n_inputs = a.shape[1]
    ls = np.broadcast_to(np.asarray(length_scales, dtype=float), (n_inputs,))
    if not (np.all(np.isfinite(ls)) and np.all(ls > 0.0)):
        raise LapctlError(f"length_scales must be finite and positive, got {ls}")
    sf2 = float(signal_variance)
    if not (np.isfinite(sf2) and sf2 > 0.0):
        raise LapctlError(f"signal_variance must be finite and positive, got {signal_variance}")
    inv_ls = 1.0 / ls
    return se_kernel_scaled(a * inv_ls, b * inv_ls, sf2)
