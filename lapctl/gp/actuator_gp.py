"""GP on the actuator model's residual, one per joint (issue 27; :mod:`lapctl.gp.actuator`).

Per joint j: inputs ``z = (u, x)``, the command and the filtered lag state [rad/s]; output the
residual of the executed (mean) joint velocity over a step, ``(q_{k+1} - q_k) / dt - m_k``
[rad/s], against the physical model's ``m_k``. The joints share the kernel and its values:

    k(z, z') = sigma_f^2 exp(-(u - u')^2 / (2 l_u^2) - (x - x')^2 / (2 l_x^2))       (paper kk)

with ``Lambda = K + sigma_n^2 I`` (EQgp), mean ``k(z, Z) Lambda^-1 y`` and latent variance
``k(z, z) - k(z, Z) Lambda^-1 k(Z, z)``. Its own sliding window of the latest ``window`` samples
(every joint gets one per sample); the targets are recomputed against the current physical model
whenever the factor is rebuilt, so a refit of the physical part never leaves stale residuals.
The kernel ("none" or "squared_exponential") and its values are chosen by marginal likelihood on
a calibration run (:func:`fit_actuator_gp`); checked against scikit-learn (tests/gp).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import minimize

from lapctl.exceptions import LapctlError

Array = NDArray[np.float64]

KERNELS = ("none", "squared_exponential")


class JointResidualGP:
    """``n`` per-joint GPs with a shared kernel and a shared sliding window of ``window`` slots.

    :meth:`add` stores one sample per joint (inputs ``(n, 2)``, measured mean velocity ``(n,)``);
    :meth:`refactor` recomputes the targets against a physical model and the inverse of
    ``Lambda`` (O(n N^3), called at a slow rate); :meth:`predict` is O(n m N^2).
    """

    def __init__(self, n: int, window: int, signal_variance: float,
                 length_scales_rad_s: ArrayLike, noise_variance: float) -> None:
        ls = np.asarray(length_scales_rad_s, dtype=float)
        if ls.shape != (2,) or not (np.isfinite(ls).all() and (ls > 0).all()):
            raise LapctlError(f"length_scales_rad_s must be 2 positive values, got {ls}")
        if not (signal_variance > 0 and noise_variance > 0 and window >= 1 and n >= 1):
            raise LapctlError("signal_variance, noise_variance > 0, window, n >= 1 needed")
        self.n = int(n)
        self.window = int(window)
        self.signal_variance = float(signal_variance)
        self.noise_variance = float(noise_variance)
        self.length_scales = ls
        self._inv_ls = 1.0 / ls
        self._Z = np.zeros((n, window, 2))
        self._v = np.zeros((n, window))
        self._count = 0
        self._head = 0
        self._dirty = False
        self._Zs = np.zeros((n, 0, 2))  # scaled inputs of the factor
        self._Kinv = np.zeros((n, 0, 0))
        self._alpha = np.zeros((n, 0))

    @property
    def n_samples(self) -> int:
        """Samples per joint in the window now."""
        return self._count

    @property
    def n_factored(self) -> int:
        """Samples per joint the prediction uses (those at the last :meth:`refactor`)."""
        return self._alpha.shape[1]

    @property
    def inverse_length_scales(self) -> Array:
        """``1 / (l_u, l_x)`` (2,) [s/rad]."""
        return self._inv_ls

    def factor(self) -> tuple[Array, Array, Array]:
        """What :meth:`predict` uses, as stored (C-ordered, not copies: read only): the scaled
        inputs ``Zs`` (n, N, 2), ``alpha = Lambda^-1 y`` (n, N) and ``Lambda^-1`` (n, N, N)."""
        return self._Zs, self._alpha, self._Kinv

    @property
    def dirty(self) -> bool:
        """True when samples came in since the last :meth:`refactor`."""
        return self._dirty

    def clear(self) -> None:
        """Forget every sample (the prediction then gives the prior)."""
        self._count = 0
        self._head = 0
        self._dirty = False
        self._Zs = np.zeros((self.n, 0, 2))
        self._Kinv = np.zeros((self.n, 0, 0))
        self._alpha = np.zeros((self.n, 0))

    def add(self, Z: Array, v: Array) -> None:
        """One sample per joint: inputs ``Z`` (n, 2) (command, lag state) [rad/s] and the
        measured mean velocity over the step ``v`` (n,) [rad/s]; replaces the oldest when full."""
        self._Z[:, self._head] = Z
        self._v[:, self._head] = v
        self._head = (self._head + 1) % self.window
        self._count = min(self._count + 1, self.window)
        self._dirty = True

    def data(self) -> tuple[Array, Array]:
        """Copies of the window ``(Z (n, N, 2), v (n, N))``."""
        N = self._count
        return self._Z[:, :N].copy(), self._v[:, :N].copy()

    def refactor(self, model_mean: Callable[[Array], Array]) -> None:
        """Targets ``y = v - model_mean(Z)`` (``model_mean``: (n, N, 2) -> (n, N), the physical
        model's mean velocity at the samples) and ``Lambda^-1`` over the window."""
        N = self._count
        self._dirty = False
        if N == 0:
            self.clear()
            return
        Z = self._Z[:, :N]
        y = self._v[:, :N] - model_mean(Z)
        Zs = Z * self._inv_ls
        K = self._gram(Zs, Zs)
        idx = np.arange(N)
        K[:, idx, idx] += self.noise_variance
        self._Kinv = np.ascontiguousarray(np.linalg.inv(K), dtype=np.float64)
        self._alpha = np.ascontiguousarray(np.einsum("jab,jb->ja", self._Kinv, y))
        self._Zs = np.ascontiguousarray(Zs)

    def _gram(self, A: Array, B: Array) -> Array:
        """``k(A, B)`` (n, m, N) of scaled inputs ``A`` (n, m, 2), ``B`` (n, N, 2)."""
        d0 = A[:, :, None, 0] - B[:, None, :, 0]
        d1 = A[:, :, None, 1] - B[:, None, :, 1]
        return np.asarray(self.signal_variance * np.exp(-0.5 * (d0 * d0 + d1 * d1)))

    def predict(self, Zq: Array) -> tuple[Array, Array]:
        """Posterior ``(mean (n, m), var (n, m))`` [rad/s, (rad/s)^2] at ``Zq`` (n, m, 2):
        the latent variance (no observation noise); the prior with no data."""
        n, m = Zq.shape[0], Zq.shape[1]
        if self._alpha.shape[1] == 0:
            return np.zeros((n, m)), np.full((n, m), self.signal_variance)
        ks = self._gram(Zq * self._inv_ls, self._Zs)
        mean = np.einsum("jmb,jb->jm", ks, self._alpha)
        var = self.signal_variance - np.einsum("jmb,jmb->jm", ks @ self._Kinv, ks)
        np.maximum(var, 0.0, out=var)
        return mean, var


# --------------------------------------------------------------------------- marginal likelihood


def joint_lml(Z: Array, y: Array, signal_variance: float, length_scales: ArrayLike,
              noise_variance: float) -> float:
    """Log marginal likelihood ``-1/2 y^T Lambda^-1 y - 1/2 log|Lambda| - N/2 log 2 pi`` of one
    joint's residuals ``y`` (N,) at inputs ``Z`` (N, 2) under the squared exponential."""
    z = np.asarray(Z, dtype=float) / np.asarray(length_scales, dtype=float)
    d = z[:, None, :] - z[None, :, :]
    K = signal_variance * np.exp(-0.5 * np.einsum("abk,abk->ab", d, d))
    K[np.diag_indices_from(K)] += noise_variance
    try:
        c, low = cho_factor(K, lower=True, check_finite=False)
    except np.linalg.LinAlgError:
        return -np.inf
    alpha = cho_solve((c, low), y, check_finite=False)
    n = y.shape[0]
    return float(-0.5 * y @ alpha - np.sum(np.log(np.diag(c))) - 0.5 * n * np.log(2 * np.pi))


def noise_only_lml(ys: Sequence[Array]) -> tuple[float, float]:
    """``(lml, noise_variance)`` of the kernel "none" (white noise only, its ML variance) over
    every joint's residuals ``ys``."""
    n = sum(int(y.shape[0]) for y in ys)
    s2 = max(float(sum(float(y @ y) for y in ys)) / max(n, 1), 1e-300)
    return float(-0.5 * n * (1.0 + np.log(2 * np.pi * s2))), s2


@dataclass(frozen=True)
class ActuatorGPFit:
    """The calibration's choice: ``kernel`` and its values, and each candidate's maximized log
    marginal likelihood (summed over the joints)."""

    kernel: str
    signal_variance: float
    length_scales_rad_s: tuple[float, float]
    noise_variance: float
    lml: dict[str, float]

    def config_update(self) -> dict[str, object]:
        """The ``[actuator]`` keys that hold this choice."""
        return {"gp_kernel": self.kernel, "gp_signal_variance": self.signal_variance,
                "gp_length_scales_rad_s": list(self.length_scales_rad_s),
                "gp_noise_variance": self.noise_variance}


def fit_actuator_gp(Zs: Sequence[ArrayLike], ys: Sequence[ArrayLike], *,
                    min_evidence_nats: float = 3.0,
                    starts: Sequence[tuple[float, float, float, float]] | None = None,
                    ) -> ActuatorGPFit:
    """Kernel and values by marginal likelihood on a calibration run's residual samples:
    ``Zs[j]`` (N_j, 2) the inputs (command, lag state) and ``ys[j]`` (N_j,) the residuals of
    joint j [rad/s].

    The squared exponential's ``(sigma_f^2, l_u, l_x, sigma_n^2)`` maximize the summed log
    marginal likelihood (L-BFGS-B in log space, bounded, from several starts; the best wins).
    It nests "none" (sigma_f^2 -> 0), so it is chosen only when it beats the white-noise model
    by more than ``min_evidence_nats`` (3: a Bayes factor of 20); else "none" (the GP is off)
    with the noise's ML variance. LapctlError with fewer than 5 samples in all."""
    Z = [np.asarray(z, dtype=float) for z in Zs]
    Y = [np.asarray(y, dtype=float) for y in ys]
    if len(Z) != len(Y) or not Z:
        raise LapctlError("fit_actuator_gp: one (Z, y) pair per joint")
    for z, y in zip(Z, Y, strict=True):
        if z.ndim != 2 or z.shape[1] != 2 or y.shape != (z.shape[0],):
            raise LapctlError(f"fit_actuator_gp: Z (N, 2) and y (N,), got {z.shape}, {y.shape}")
        if not (np.isfinite(z).all() and np.isfinite(y).all()):
            raise LapctlError("fit_actuator_gp: non-finite samples")
    if sum(y.shape[0] for y in Y) < 5:
        raise LapctlError("fit_actuator_gp needs at least 5 samples")
    lml_none, s2 = noise_only_lml(Y)

    def total(x: Array) -> float:
        sf2, lu, lx, sn2 = np.exp(x)
        return sum(joint_lml(z, y, sf2, (lu, lx), sn2) for z, y in zip(Z, Y, strict=True)
                   if y.shape[0])

    def obj(x: Array) -> float:
        v = total(x)
        return 1e12 if not np.isfinite(v) else -v

    spread = np.concatenate([np.abs(z).ravel() for z in Z])
    scale = float(np.percentile(spread, 90)) or 0.01
    if starts is None:
        starts = [(s2, scale * f, scale * f, 0.5 * s2) for f in (0.1, 0.5, 2.0)]
        starts += [(0.1 * s2, scale, scale, 0.9 * s2)]
    bounds = [(np.log(1e-12), np.log(1.0)), (np.log(1e-4), np.log(10.0)),
              (np.log(1e-4), np.log(10.0)), (np.log(1e-12), np.log(1.0))]
    runs = [minimize(obj, np.log(np.asarray(x0, dtype=float)), method="L-BFGS-B", bounds=bounds)
            for x0 in starts]
    best = min(runs, key=lambda r: float(r.fun))
    sf2, lu, lx, sn2 = (float(v) for v in np.exp(best.x))
    lml_se = -float(best.fun)
    lml = {"none": lml_none, "squared_exponential": lml_se}
    if lml_se - lml_none > min_evidence_nats:
        return ActuatorGPFit("squared_exponential", sf2, (lu, lx), sn2, lml)
    # "none": the values stay those of the fit (they are unused while the kernel is off).
    return ActuatorGPFit("none", sf2, (lu, lx), s2, lml)


__all__ = ["KERNELS", "ActuatorGPFit", "JointResidualGP", "fit_actuator_gp", "joint_lml",
           "noise_only_lml"]
