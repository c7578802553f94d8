"""The GP horizon step (lapctl.gp.horizon.gp_horizon) and the in-place bounded mean
(lapctl.gp.fallback.bounded_mean) give, to the bit, the numbers of a plain composition written
here independently: predict, the confidence gate with the prior-mean fallback and the cap by
``np.linalg.norm`` / ``np.where`` (the formulation bounded_mean had before it was made lean), and
the propagated image std."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from lapctl.gp import ResidualGP, propagate_sigma_s
from lapctl.gp.fallback import bounded_mean
from lapctl.gp.horizon import gp_horizon
from tests.gp.test_lag_inputs import D, _cfg, _samples

NP = 10


def _bounded_reference(mu: np.ndarray, var: np.ndarray, prior: np.ndarray, nom: np.ndarray,
                       ratio: float, conf: float, fallback: np.ndarray,
                       real: np.ndarray | None) -> np.ndarray:
    out = np.array(mu, dtype=float)
    low = 1.0 - var / np.maximum(prior, 1e-300) < conf
    out[low] = fallback[low]
    ref = np.linalg.norm(nom, axis=1)
    if real is not None:
        ref = np.maximum(ref, np.linalg.norm(real, axis=1))
    cap = ratio * ref
    norm = np.linalg.norm(out, axis=1)
    scale = np.where(norm > cap, cap / np.maximum(norm, 1e-300), 1.0)
    return np.asarray(out * scale[:, None])


def _reference(gp: ResidualGP, Z: np.ndarray, nom: np.ndarray, real: np.ndarray | None,
               S0: np.ndarray, dt: float, ratio: float, conf: float, w2: float) -> Any:
    mu, var = gp.predict(Z)
    mu = _bounded_reference(mu, var, gp.prior_variance(Z), nom, ratio, conf, gp.prior_mean(Z),
                            real)
    return mu, var, propagate_sigma_s(S0, var, dt, w2)


@pytest.mark.parametrize("prior_mean", ["zero", "lag"])
@pytest.mark.parametrize("n_data", [0, 5, 40])
def test_fused_horizon_equals_the_reference(prior_mean: str, n_data: int) -> None:
    rng = np.random.default_rng(16 + n_data)
    gp = ResidualGP(_cfg(prior_mean=prior_mean), n_inputs=D)
    if n_data:
        Zd, Yd = _samples(rng, n_data)
        gp.set_offline(Zd[:20], Yd[:20])
        for z, y in zip(Zd[20:], Yd[20:], strict=True):
            gp.add_sample(z, y)
    gated = capped = 0
    for k in range(30):
        Z, _ = _samples(rng, NP)
        Z[: k % 4] *= 8.0  # far from the data: not confident there
        nom = rng.normal(0.0, 0.02 * (k % 3), (NP, 2))
        real = None if k % 2 else rng.normal(0.0, 0.02, (NP, 2))
        S0 = np.diag(rng.uniform(1e-6, 1e-4, 2))
        args = (Z, nom, real, S0, 0.01, 0.5, 0.5, 1e-4)
        ref = _reference(gp, *args)
        got = gp_horizon(gp, *args[:5], 0.5, 0.5, 1e-4)
        for a, b in zip(ref, got, strict=True):
            np.testing.assert_array_equal(a, b)
        mu_raw, var = gp.predict(Z)
        # bounded_mean on its own: a new array (mu untouched), in place, a callable fallback.
        kept = mu_raw.copy()
        new = bounded_mean(mu_raw, var, gp.prior_variance(Z), nom, 0.5, 0.5,
                           fallback=gp.prior_mean(Z), realized_vel=real)
        np.testing.assert_array_equal(mu_raw, kept)
        np.testing.assert_array_equal(new, ref[0])
        calls: list[int] = []

        def fb(Z: np.ndarray = Z, calls: list[int] = calls) -> np.ndarray:
            calls.append(1)
            return gp.prior_mean(Z)

        inplace = bounded_mean(kept, var, gp.prior_variance(Z), nom, 0.5, 0.5, fallback=fb,
                               realized_vel=real, out=kept)
        assert inplace is kept
        np.testing.assert_array_equal(kept, ref[0])
        conf = 1.0 - var / np.maximum(gp.prior_variance(Z), 1e-300)
        gated += int(np.any(conf < 0.5))
        assert len(calls) == int(np.any(conf < 0.5))  # the fallback only where it is needed
        capped += int(np.any(np.linalg.norm(got[0], axis=1) < np.linalg.norm(mu_raw, axis=1)))
    # Both branches were exercised.
    assert gated > 0
    if n_data:
        assert capped > 0
