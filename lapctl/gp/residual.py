"""GP model of the prediction residual (paper eqs. ``EQy``, ``EQgp``; docs/method.md section 6).

Input ``z`` (D,) as listed by ``GPConfig.features`` (``s~`` [f-units], ``u`` joint velocities,
``q`` joint positions, ``lag`` the joint velocities the arm withholds from the command,
``u - qd`` [rad/s], ``lag_image`` the image velocity they would have caused, ``J_s (u - qd)``
[f-units/s]); output ``y`` (2,), the residual image velocity [1/s] in f-units. Both
outputs share the kernel, so one Cholesky factor of ``Lambda = K_ZZ + sigma_n^2 I`` serves both.

Factorization choice (measured on this 2-core machine, N = 80, D = 8, m = 10 query points,
medians over 4000 runs): a full cycle (replace one sample, refactor, predict) took 64-69 us
with a fresh LAPACK Cholesky (``dpotrf`` 16 us, then ``dpotrs`` / ``dtrtrs``) and 69-70 us with the
inverse kept up to date by a rank-1 downdate plus a rank-1 update (O(N^2) numpy). They tie.
The Cholesky is kept: its error does not build up over updates, and a matrix that is not
positive definite shows up as ``info != 0`` rather than as a silently wrong inverse.
``numpy.linalg.cholesky`` (24 us) alone is no option: numpy has no triangular solve, and
``numpy.linalg.solve`` on the factor costs 52 us per prediction. ``numpy.linalg.inv``: 130 us.
"""

from __future__ import annotations

import os
import re
import zipfile
import zlib
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import lapack

from lapctl import accel
from lapctl.config.models import GPConfig, LapctlConfig
from lapctl.exceptions import LapctlError
from lapctl.gp.kernel import se_kernel_scaled

Array = NDArray[np.float64]

N_OUTPUTS = 2
_NO_ROWS = np.zeros((0, N_OUTPUTS))
OFFLINE_FORMAT = "lapctl-gp-offline"
OFFLINE_FORMAT_VERSION = 1
_OFFLINE_KEYS = ("Z", "Y", "format", "version", "feature_names", "n_inputs")
# What np.load raises on a missing, truncated, bit-flipped or non-numpy file.
_READ_ERRORS = (OSError, EOFError, ValueError, TypeError, KeyError, zipfile.BadZipFile, zlib.error)


def input_names(features: Sequence[str], n_joints: int) -> list[str]:
    """Column names of ``z`` for ``GPConfig.features`` and an ``n_joints`` arm, in order.

    ``s`` gives ``s_u_f, s_v_f`` (image point / f), ``u`` gives ``u0..`` (joint velocity
    commands [rad/s or m/s]), ``q`` gives ``q0..`` (joint positions [rad or m]), ``lag`` gives
    ``e0..`` (command minus measured joint velocity [rad/s or m/s]), ``lag_image`` gives
    ``e_u_f, e_v_f`` (that deficit through the image Jacobian [f-units/s]).
    """
    names: list[str] = []
    for feature in features:
        if feature == "s":
            names += ["s_u_f", "s_v_f"]
        elif feature == "u":
            names += [f"u{j}" for j in range(n_joints)]
        elif feature == "q":
            names += [f"q{j}" for j in range(n_joints)]
        elif feature == "lag":
            names += [f"e{j}" for j in range(n_joints)]
        elif feature == "lag_image":
            names += ["e_u_f", "e_v_f"]
        else:
            raise LapctlError(
                f"unknown GP feature {feature!r}; known: 's', 'u', 'q', 'lag', 'lag_image'"
            )
    return names


def linear_scale_of(cfg: GPConfig, name: str) -> float | None:
    """Scale of input ``name`` in the linear factor of ``se_linear_u`` (None: in the squared
    exponential): ``linear_scale_rad_s`` for ``u*``, ``lag_scale_rad_s`` for ``e<j>``,
    ``lag_image_scale`` for ``e_u_f``/``e_v_f``."""
    if re.fullmatch(r"u\d+", name):
        return float(cfg.linear_scale_rad_s)
    if re.fullmatch(r"e\d+", name):
        return float(cfg.lag_scale_rad_s)
    if name in ("e_u_f", "e_v_f"):
        return float(cfg.lag_image_scale)
    return None


def _names_for_width(features: Sequence[str], n_inputs: int) -> list[str]:
    """``input_names`` for the arm size implied by ``n_inputs``; error if none fits."""
    n_image = 2 * sum(f in ("s", "lag_image") for f in features)
    n_joint_groups = sum(f in ("u", "q", "lag") for f in features)
    rest = n_inputs - n_image
    if n_joint_groups == 0:
        n_joints = 0 if rest == 0 else -1
    else:
        n_joints = rest // n_joint_groups if rest > 0 and rest % n_joint_groups == 0 else -1
    if n_joints < 0:
        raise LapctlError(
            f"n_inputs={n_inputs} does not fit GP features {list(features)} "
            "(s adds 2, u and q add one per joint); pass feature_names explicitly"
        )
    return input_names(features, n_joints)


def _check_samples(Z: ArrayLike, Y: ArrayLike, n_inputs: int, what: str) -> tuple[Array, Array]:
    """``(Z (m, D), Y (m, 2))`` as float arrays; LapctlError on bad shape or non-finite value."""
    try:
        z = np.array(Z, dtype=float)
        y = np.array(Y, dtype=float)
    except (TypeError, ValueError) as e:
        raise LapctlError(f"{what}: Z and Y must be numeric arrays: {e}") from e
    if z.ndim == 1 and z.size == 0:
        z = z.reshape(0, n_inputs)
    if y.ndim == 1 and y.size == 0:
        y = y.reshape(0, N_OUTPUTS)
    if z.ndim != 2 or z.shape[1] != n_inputs:
        raise LapctlError(f"{what}: Z must have shape (m, {n_inputs}), got {z.shape}")
    if y.shape != (z.shape[0], N_OUTPUTS):
        raise LapctlError(f"{what}: Y must have shape ({z.shape[0]}, {N_OUTPUTS}), got {y.shape}")
    bad = ~(np.isfinite(z).all(axis=1) & np.isfinite(y).all(axis=1))
    if bad.any():
        rows = np.flatnonzero(bad)[:5].tolist()
        raise LapctlError(f"{what}: {int(bad.sum())} non-finite sample(s), first rows {rows}")
    return z, y


def save_offline_samples(
    path: str | os.PathLike[str], Z: ArrayLike, Y: ArrayLike, feature_names: Sequence[str]
) -> None:
    """Write offline samples ``Z`` (m, D), ``Y`` (m, 2) and their metadata to an ``.npz`` file.

    Keys: ``Z``, ``Y``, ``format``, ``version``, ``feature_names`` (D,), ``n_inputs``. Written to
    a temporary file beside ``path`` and renamed, so a crash never leaves a half file.
    """
    names = [str(n) for n in feature_names]
    z, y = _check_samples(Z, Y, len(names), "save_offline_samples")
    target = Path(path)
    tmp = target.with_name(target.name + ".tmp")
    try:
        with open(tmp, "wb") as fh:
            np.savez(
                fh,
                Z=z,
                Y=y,
                format=np.array(OFFLINE_FORMAT),
                version=np.array(OFFLINE_FORMAT_VERSION),
                feature_names=np.array(names, dtype=str),
                n_inputs=np.array(len(names)),
            )
        os.replace(tmp, target)
    except OSError as e:
        raise LapctlError(f"cannot write GP offline samples to {target}: {e}") from e


def load_offline_for(cfg: LapctlConfig) -> tuple[Array, Array] | None:
    """The offline samples named by ``cfg.gp.offline_samples_path`` (None when unset), read for
    ``cfg``'s GP input features; what the daemon, eval and replay seed their GP with."""
    if cfg.gp.offline_samples_path is None:
        return None
    return read_offline_samples(cfg.gp.offline_samples_path,
                                input_names(cfg.gp.features, cfg.robot.n_joints))


def read_offline_samples(
    path: str | os.PathLike[str], feature_names: Sequence[str]
) -> tuple[Array, Array]:
    """Offline samples ``(Z (m, D), Y (m, 2))`` of an ``.npz`` file made for ``feature_names``.

    Raises LapctlError if the file is unreadable, not a lapctl GP file, of another version, made
    for other input features, or holds samples of the wrong shape or non-finite values.
    """
    expected = [str(n) for n in feature_names]
    where = f"GP offline samples {os.fspath(path)}"
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in _OFFLINE_KEYS if k not in data.files]
            if missing:
                raise LapctlError(f"{where}: not a lapctl GP offline file, missing keys {missing}")
            fmt = str(data["format"])
            version = int(data["version"])
            names = [str(n) for n in np.atleast_1d(data["feature_names"]).tolist()]
            n_inputs = int(data["n_inputs"])
            z_raw = np.asarray(data["Z"])
            y_raw = np.asarray(data["Y"])
    except LapctlError:
        raise
    except _READ_ERRORS as e:
        raise LapctlError(f"{where}: unreadable or corrupted: {e}") from e
    if fmt != OFFLINE_FORMAT:
        raise LapctlError(f"{where}: format {fmt!r}, expected {OFFLINE_FORMAT!r}")
    if version != OFFLINE_FORMAT_VERSION:
        raise LapctlError(f"{where}: version {version}, this lapctl reads {OFFLINE_FORMAT_VERSION}")
    if n_inputs != len(expected) or names != expected:
        raise LapctlError(
            f"{where}: recorded for inputs {names} (n_inputs={n_inputs}), "
            f"this GP uses {expected} (n_inputs={len(expected)})"
        )
    if not (np.issubdtype(z_raw.dtype, np.number) and np.issubdtype(y_raw.dtype, np.number)):
        raise LapctlError(f"{where}: Z and Y must be numeric, got {z_raw.dtype} and {y_raw.dtype}")
    return _check_samples(z_raw, y_raw, len(expected), where)


class ResidualGP:
    """Residual GP (EQgp) on a fixed offline set plus a ring buffer of recent online samples.

    Slots ``[0, n_offline)`` hold the offline samples, ``[n_offline, n_offline + window)`` the
    online ones; a new online sample replaces the oldest once the window is full. The matrix
    ``Lambda = K_ZZ + sigma_n^2 I`` is kept over the active slots and only the replaced
    row/column is recomputed per sample (O(N D)); the Cholesky factor is recomputed lazily, with
    one LAPACK call, on the first prediction after the data changed.
    """

    def __init__(
        self,
        cfg: GPConfig,
        n_inputs: int,
        *,
        feature_names: Sequence[str] | None = None,
        length_scales: ArrayLike | None = None,
    ) -> None:
        """GP of a ``[gp]`` config table for inputs ``z`` in R^{n_inputs}.

        ``feature_names`` (D,) defaults to ``input_names(cfg.features, n_joints)`` with the arm
        size implied by ``n_inputs``; ``length_scales`` (D,) defaults to ``cfg.length_scale`` for
        every input.
        """
        if int(n_inputs) != n_inputs or n_inputs < 1:
            raise LapctlError(f"n_inputs must be a positive integer, got {n_inputs}")
        n_inputs = int(n_inputs)
        if cfg.kernel not in ("squared_exponential", "se_linear_u"):
            raise LapctlError(f"unsupported GP kernel {cfg.kernel!r}")
        if feature_names is None:
            names = _names_for_width(cfg.features, n_inputs)
        else:
            names = [str(n) for n in feature_names]
            if len(names) != n_inputs or len(set(names)) != n_inputs:
                raise LapctlError(f"feature_names must be {n_inputs} distinct names, got {names}")
        if length_scales is None:
            ls = np.full(n_inputs, float(cfg.length_scale))
        else:
            ls = np.array(length_scales, dtype=float)
            if ls.shape != (n_inputs,) or not (np.isfinite(ls).all() and (ls > 0.0).all()):
                raise LapctlError(
                    f"length_scales must be {n_inputs} finite positive values, got {ls}"
                )
        ls.setflags(write=False)

        self.cfg = cfg
        self.n_inputs = n_inputs
        self.feature_names: tuple[str, ...] = tuple(names)
        self.signal_variance = float(cfg.signal_variance)
        self.noise_variance = float(cfg.noise_variance)
        self.length_scales: Array = ls
        self.offline_max = int(cfg.offline_max)
        self.window = int(cfg.window)
        self.informative = cfg.window_policy == "informative"
        #: Online samples refused by ``add_sample`` because they were not finite.
        self.n_rejected = 0
        #: Called after every :meth:`add_sample` with ``(z (D,), y (2,), accepted)`` (read
        #: only; e.g. the calibration collects every sample the controller forms).
        self.on_sample: list[Callable[[Array, Array, bool], None]] = []
        # Prior mean m(z): zero, or "lag": minus the withheld image velocity -J_s (u - qd) read
        # from the inputs e_u_f, e_v_f (what a lag does to the image motion to first order, from
        # the encoders); the GP learns y - m(z).
        self._mean_cols: NDArray[np.intp] | None = None
        if cfg.prior_mean == "lag":
            if "e_u_f" not in names or "e_v_f" not in names:
                raise LapctlError("gp.prior_mean = 'lag' needs 'lag_image' among gp.features")
            self._mean_cols = np.array([names.index("e_u_f"), names.index("e_v_f")])
        self._mean_idx = (np.zeros(0, dtype=np.int64) if self._mean_cols is None
                          else self._mean_cols.astype(np.int64))

        n_max = self.offline_max + self.window
        self._inv_ls = 1.0 / ls
        # "se_linear_u": k = sigma_f^2 exp(-|s - s'|^2 / 2 l^2) (x . x') with x the joint
        # velocities u / u0 (and the lag inputs e / e0, when used). They enter linearly, not
        # through the squared exponential: a camera standing still (u = 0, nothing withheld)
        # has no model residual, so samples taken at rest cannot teach the GP the
        # instrument's own motion, and the residual of a Jacobian error or of a lag is linear.
        self.linear_u = cfg.kernel == "se_linear_u"
        scales = {i: sc for i, nm in enumerate(names) if (sc := linear_scale_of(cfg, nm))}
        lin = sorted(scales)
        if self.linear_u and not any(re.fullmatch(r"u\d+", names[i]) for i in lin):
            raise LapctlError("kernel se_linear_u needs the joint velocities 'u' among gp.features")
        self._lin = np.array(lin if self.linear_u else [], dtype=int)
        # Per linear input: 1 / its scale (u0, e0 or the image lag's scale).
        self._inv_u0: Array = np.array(
            [1.0 / scales[i] for i in lin] if self.linear_u else [], dtype=float
        )
        if self.linear_u:
            self._inv_ls = self._inv_ls.copy()
            self._inv_ls[self._lin] = 0.0
        self._Zlin = np.zeros((n_max, len(self._lin)))  # linear inputs / u0
        self._Z = np.zeros((n_max, n_inputs))  # raw inputs
        self._Zsc = np.zeros((n_max, n_inputs))  # inputs / length-scales
        self._Y = np.zeros((n_max, N_OUTPUTS))
        self._lam = np.zeros((n_max, n_max))  # Lambda over the active slots
        self._n_off = 0
        self._n_win = 0
        self._head = 0  # next window slot to write, relative to n_off
        self._chol = np.empty((0, 0), order="F")  # lower Cholesky factor of Lambda
        self._alpha = np.empty((0, N_OUTPUTS), order="F")  # Lambda^-1 Y
        self._chol_c = self._chol
        self._alpha_c = self._alpha
        self._dirty = True

    # ------------------------------------------------------------------ data

    @property
    def n_samples(self) -> int:
        """Samples the prediction uses now (offline + window)."""
        return self._n_off + self._n_win

    @property
    def n_offline(self) -> int:
        return self._n_off

    @property
    def n_window(self) -> int:
        return self._n_win

    def data(self) -> tuple[Array, Array]:
        """Copies of the active samples ``(Z (N, D), Y (N, 2))``: offline, then the window slots."""
        n = self.n_samples
        return self._Z[:n].copy(), self._Y[:n].copy()

    def set_offline(self, Z: ArrayLike, Y: ArrayLike) -> int:
        """Replace the offline set by the first ``offline_max`` rows of ``Z`` (m, D), ``Y`` (m, 2).

        Returns the number of samples kept. The online window is kept. LapctlError on a bad shape
        or any non-finite value (nothing changes then). Rebuilds ``Lambda``: O(N^2 D).
        """
        z, y = _check_samples(Z, Y, self.n_inputs, "set_offline")
        m = min(z.shape[0], self.offline_max)
        old, n_win = self._n_off, self._n_win
        win_Z = self._Z[old : old + n_win].copy()
        win_Y = self._Y[old : old + n_win].copy()
        self._Z[:m] = z[:m]
        self._Y[:m] = y[:m]
        self._Z[m : m + n_win] = win_Z
        self._Y[m : m + n_win] = win_Y
        self._n_off = m
        self._rebuild()
        return m

    def add_sample(self, z: ArrayLike, y: ArrayLike) -> bool:
        """Put one online sample ``z`` (D,), ``y`` (2,) in the window; False if not finite.

        Replaces the oldest window sample once the window is full. O(N D): only the slot's row
        and column of ``Lambda`` are recomputed. LapctlError on a wrong shape. Then the
        :attr:`on_sample` hooks, with the outcome.
        """
        zv = np.asarray(z, dtype=float)
        yv = np.asarray(y, dtype=float)
        if zv.shape != (self.n_inputs,) or yv.shape != (N_OUTPUTS,):
            raise LapctlError(
                f"add_sample needs z ({self.n_inputs},) and y ({N_OUTPUTS},), "
                f"got {zv.shape} and {yv.shape}"
            )
        if not (np.isfinite(zv).all() and np.isfinite(yv).all()):
            self.n_rejected += 1
            for hook in self.on_sample:
                hook(zv, yv, False)
            return False
        if self.informative and self._n_win == self.window:
            slot = self._most_alike_slot(zv)
        else:
            slot = self._n_off + self._head
            self._head = (self._head + 1) % self.window
        if self._n_win < self.window:
            self._n_win += 1
        n = self._n_off + self._n_win
        self._Z[slot] = zv
        self._Y[slot] = yv
        zsc = self._Zsc[slot]
        np.multiply(zv, self._inv_ls, out=zsc)
        if self.linear_u:
            self._Zlin[slot] = zv[self._lin] * self._inv_u0
        row = self._kernel(zsc[None, :], self._Zlin[slot][None, :], n)[0]
        lam = self._lam
        lam[slot, :n] = row
        lam[:n, slot] = row
        lam[slot, slot] += self.noise_variance
        self._dirty = True
        for hook in self.on_sample:
            hook(zv, yv, True)
        return True

    def _most_alike_slot(self, zv: Array) -> int:
        """The full window's slot whose input is most like ``zv`` (largest kernel correlation
        ``k(z, z_j) / sqrt(k(z, z) k(z_j, z_j))``): the sample the new one makes redundant."""
        a, n = self._n_off, self._n_off + self._n_win
        zsc = (zv * self._inv_ls)[None, :]
        zl = (zv[self._lin] * self._inv_u0)[None, :]
        k = self._kernel(zsc, zl, n)[0, a:n]
        diag = np.diag(self._lam)[a:n] - self.noise_variance
        k_self = self.signal_variance * (float(np.sum(zl * zl)) if self.linear_u else 1.0)
        corr = k / np.sqrt(np.maximum(diag * k_self, 1e-300))
        return a + int(np.argmax(corr))

    def prior_variance(self, Zs: ArrayLike) -> Array:
        """The kernel's prior variance ``k(z, z)`` (m,) at ``Zs`` (m, D)."""
        zs = np.asarray(Zs, dtype=float)
        if not self.linear_u:
            return np.full(zs.shape[0], self.signal_variance)
        zlin = zs[:, self._lin] * self._inv_u0
        return np.asarray(self.signal_variance * np.einsum("ij,ij->i", zlin, zlin))

    def clear_window(self) -> None:
        """Forget every online sample; the offline set stays."""
        self._n_win = 0
        self._head = 0
        self._dirty = True

    def prior_mean(self, Zs: ArrayLike) -> Array:
        """The prior mean ``m(z)`` (m, 2) [f-units/s] at ``Zs`` (m, D): zero, or with
        ``prior_mean = "lag"`` minus the inputs ``e_u_f, e_v_f``."""
        zs = np.asarray(Zs, dtype=float)
        if self._mean_cols is None:
            return np.zeros((zs.shape[0], N_OUTPUTS))
        return np.asarray(-zs[:, self._mean_cols])

    # ------------------------------------------------------------------ prediction

    def predict(self, Zs: ArrayLike) -> tuple[Array, Array]:
        """Posterior ``(mean (m, 2), var (m,))`` at ``Zs`` (m, D) (EQgp).

        ``mean = m(z) + k(z, Z) Lambda^-1 (Y - m(Z))`` [1/s, f-units] (``m``: :meth:`prior_mean`);
        ``var = k(z, z) - k(z, Z) Lambda^-1 k(Z, z)``, the latent variance without the observation
        noise, clipped at >= 0, shared by both outputs. With no data: mean ``m(z)`` and
        var = the prior variance. LapctlError on a bad shape or a non-finite query.
        """
        zs = np.asarray(Zs, dtype=float)
        if zs.ndim != 2 or zs.shape[1] != self.n_inputs:
            raise LapctlError(f"predict needs Zs (m, {self.n_inputs}), got {zs.shape}")
        if not np.isfinite(zs).all():
            raise LapctlError("predict: Zs holds non-finite values")
        m = zs.shape[0]
        n = self.n_samples
        zlin = zs[:, self._lin] * self._inv_u0
        prior = (
            self.signal_variance * np.einsum("ij,ij->i", zlin, zlin)
            if self.linear_u
            else np.full(m, self.signal_variance)
        )
        if n == 0 or m == 0:
            return self.prior_mean(zs), prior
        if self._dirty:
            self._factorize()
        if accel.enabled():
            mean_c = np.empty((m, N_OUTPUTS))
            var_c = np.empty(m)
            accel.gp_predict(accel.carr(zs), self._inv_ls, self._lin, self._inv_u0,
                             self._Zsc[:n], self._Zlin[:n], self.signal_variance,
                             self._alpha_c, self._chol_c, self._mean_idx, mean_c, var_c)
            return mean_c, var_c
        ks = self._kernel(zs * self._inv_ls, zlin, n)
        mean = ks @ self._alpha
        if self._mean_cols is not None:
            mean -= zs[:, self._mean_cols]
        # ks.T is Fortran-ordered, so dtrtrs solves L v = k(Z, z) in place without a copy.
        v, info = lapack.dtrtrs(self._chol, ks.T, lower=1, overwrite_b=1)
        if info != 0:
            raise LapctlError(f"GP predict: triangular solve failed (LAPACK info {info})")
        var = np.einsum("ij,ij->j", v, v)
        np.subtract(prior, var, out=var)
        np.maximum(var, 0.0, out=var)
        return mean, var

    def horizon_compiled(
        self, Zs: Array, nominal_vel: Array, realized_vel: Array | None, Sigma0: Array,
        dt_s: float, max_ratio: float, min_confidence: float, process_noise_variance: float,
    ) -> tuple[Array, Array, Array]:
        """:func:`lapctl.gp.horizon.gp_horizon` in one compiled kernel (:mod:`lapctl.accel`,
        numba installed and the GP has data): ``(mu (m, 2), var (m,), sigma (m + 1,))``."""
        zs = accel.carr(Zs)
        if zs.ndim != 2 or zs.shape[1] != self.n_inputs:
            raise LapctlError(f"predict needs Zs (m, {self.n_inputs}), got {zs.shape}")
        if not np.isfinite(zs).all():
            raise LapctlError("predict: Zs holds non-finite values")
        n, m = self.n_samples, zs.shape[0]
        if self._dirty:
            self._factorize()
        mean = np.empty((m, N_OUTPUTS))
        var = np.empty(m)
        sigma = np.empty(m + 1)
        real = _NO_ROWS if realized_vel is None else accel.carr(realized_vel)
        accel.gp_horizon(zs, self._inv_ls, self._lin, self._inv_u0, self._Zsc[:n],
                         self._Zlin[:n], self.signal_variance, self._alpha_c, self._chol_c,
                         self._mean_idx, accel.carr(nominal_vel), real,
                         max_ratio, min_confidence, accel.carr(Sigma0),
                         dt_s, process_noise_variance, mean, var, sigma)
        return mean, var, sigma

    # ------------------------------------------------------------------ files

    def save_offline(self, path: str | os.PathLike[str]) -> None:
        """Write the current offline set and this GP's input names to ``path`` (.npz)."""
        n = self._n_off
        save_offline_samples(path, self._Z[:n], self._Y[:n], self.feature_names)

    def load_offline(self, path: str | os.PathLike[str]) -> tuple[Array, Array]:
        """Read ``path`` (.npz), check it was made for this GP's inputs, install it; return (Z, Y).

        The returned arrays are the whole file; ``set_offline`` keeps its first ``offline_max``.
        """
        z, y = read_offline_samples(path, self.feature_names)
        self.set_offline(z, y)
        return z, y

    # ------------------------------------------------------------------ internals

    def _kernel(self, a_sc: Array, a_lin: Array, n: int) -> Array:
        """``k(a, Z[:n])`` (m, n) from scaled inputs ``a_sc`` (m, D) and linear ones ``a_lin``."""
        k = se_kernel_scaled(a_sc, self._Zsc[:n], self.signal_variance)
        if self.linear_u:
            k *= a_lin @ self._Zlin[:n].T
        return k

    def _rebuild(self) -> None:
        """Recompute scaled inputs and ``Lambda`` over every active slot."""
        n = self.n_samples
        np.multiply(self._Z[:n], self._inv_ls, out=self._Zsc[:n])
        if self.linear_u:
            self._Zlin[:n] = self._Z[:n][:, self._lin] * self._inv_u0
        block = self._kernel(self._Zsc[:n], self._Zlin[:n], n)
        block[np.diag_indices(n)] += self.noise_variance
        self._lam[:n, :n] = block
        self._dirty = True

    def _factorize(self) -> None:
        """Cholesky factor of ``Lambda`` and ``alpha = Lambda^-1 Y`` over the active slots."""
        n = self.n_samples
        if self._chol.shape[0] != n:
            self._chol = np.empty((n, n), order="F")
            self._alpha = np.empty((n, N_OUTPUTS), order="F")
        # Lambda is symmetric: writing it into the C-ordered transpose is a plain copy.
        np.copyto(self._chol.T, self._lam[:n, :n])
        chol, info = lapack.dpotrf(self._chol, lower=1, clean=0, overwrite_a=1)
        if info != 0:
            raise LapctlError(
                f"GP: Lambda = K + sigma_n^2 I is not numerically positive definite (LAPACK info "
                f"{info}); noise_variance {self.noise_variance:g} is too small against "
                f"signal_variance {self.signal_variance:g}"
            )
        np.copyto(self._alpha, self._Y[:n])
        if self._mean_cols is not None:
            self._alpha += self._Z[:n][:, self._mean_cols]  # Y - m(Z)
        alpha, info = lapack.dpotrs(chol, self._alpha, lower=1, overwrite_b=1)
        if info != 0:
            raise LapctlError(f"GP: Cholesky solve failed (LAPACK info {info})")
        self._chol = chol
        self._alpha = alpha
        # C-ordered copies for the compiled kernels (one layout: one compile, at warm-up).
        self._chol_c = np.ascontiguousarray(chol)
        self._alpha_c = np.ascontiguousarray(alpha)
        self._dirty = False
