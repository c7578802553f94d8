"""The GP's part of one cycle: posterior along the horizon, the bounded mean the QP uses and the
propagated image std (EQgp, :func:`lapctl.gp.fallback.bounded_mean`, EQcov)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from lapctl import accel
from lapctl.gp.fallback import bounded_mean
from lapctl.gp.propagate import propagate_sigma_s
from lapctl.gp.residual import ResidualGP

Array = NDArray[np.float64]


def gp_horizon(
    gp: ResidualGP, Z: Array, nominal_vel: Array, realized_vel: Array | None, Sigma0: Array,
    dt_s: float, max_ratio: float, min_confidence: float, process_noise_variance: float,
) -> tuple[Array, Array, Array]:
    """``(mu (Np, 2), var (Np,), sigma (Np + 1,))`` at the horizon's inputs ``Z`` (Np, D):
    the bounded mean [f-units/s], the GP's posterior variance and the image std [f-units].
    With the compiled kernels (:mod:`lapctl.accel`) and data, the three in one kernel."""
    if accel.enabled() and gp.n_samples:
        return gp.horizon_compiled(Z, nominal_vel, realized_vel, Sigma0, dt_s, max_ratio,
                                   min_confidence, process_noise_variance)
    mu, var = gp.predict(Z)
    bounded_mean(mu, var, gp.prior_variance(Z), nominal_vel, max_ratio, min_confidence,
                 fallback=lambda: gp.prior_mean(Z), realized_vel=realized_vel, out=mu)
    return mu, var, propagate_sigma_s(Sigma0, var, dt_s, process_noise_variance)


__all__ = ["gp_horizon"]
