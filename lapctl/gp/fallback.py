"""Fallback to VisionSafe where the GP is not to be trusted: a bounded mean (issue 14).

The residual mean the QP uses at horizon step i is the GP's mean, zero where the GP is not
confident (posterior variance above ``1 - min_confidence`` of the prior: little data near the
query), and never longer than ``mean_max_ratio`` times the nominal camera-induced image velocity
``|J_s u_i|`` of that step: a model error is caused by the camera's motion, so at rest there is
no correction, and the prediction never departs from VisionSafe's by more than that share.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def _norm2(v: Array) -> Array:
    """Row norms of ``v`` (m, 2), written out (``np.linalg.norm(v, axis=1)``'s numbers)."""
    return np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1])


def bounded_mean(
    mu: Array, var: Array, prior: Array, nominal_vel: Array, max_ratio: float, min_confidence: float,
    *, fallback: Array | Callable[[], Array] | None = None, realized_vel: Array | None = None,
    out: Array | None = None,
) -> Array:
    """The mean to use (Np, 2) [f-units/s] from the GP's ``mu`` (Np, 2), posterior ``var`` and
    prior variance ``prior`` (Np,), and the nominal image velocity ``J_s u_i`` (Np, 2).

    ``fallback`` (Np, 2), or a function giving it (called only when some step is not
    confident): the mean where the GP is not confident (default zero: VisionSafe; the GP's
    prior mean when it has one). ``realized_vel`` (Np, 2): the image velocity of the joint
    motion expected from the measured one (lag inputs); the cap is then ``max_ratio`` times the
    larger of the two, since a lagging arm moves the camera after its command went to zero.
    ``out``: where to write the result (may be ``mu`` itself: in place); default a new array."""
    if out is None:
        out = np.array(mu, dtype=float)
    elif out is not mu:
        out[:] = mu
    var = np.asarray(var, dtype=float)
    prior = np.asarray(prior, dtype=float)
    low = (1.0 - var / np.maximum(prior, 1e-300)) < min_confidence
    if low.any():
        if fallback is None:
            out[low] = 0.0
        else:
            fb = fallback() if callable(fallback) else fallback
            out[low] = np.asarray(fb, dtype=float)[low]
    ref = _norm2(np.asarray(nominal_vel, dtype=float))
    if realized_vel is not None:
        np.maximum(ref, _norm2(np.asarray(realized_vel, dtype=float)), out=ref)
    ref *= max_ratio
    norm = _norm2(out)
    over = norm > ref
    if over.any():
        out[over] *= (ref[over] / np.maximum(norm[over], 1e-300))[:, None]
    return out


__all__ = ["bounded_mean"]
