"""The arm's actuator learned from its joint state (issue 27): what each joint does with a command.

Structure, per joint, at the loop period ``dt`` (the simulator's actuator, ``lapctl/sim/plant.py``,
has exactly this form; a real arm's residual goes to the GP)::

    f(u)    = g sign(u) max(|u| - c, 0)              static map: dead band c, gain g
    x_k+1   = a x_k + (1 - a) f(u_k)                 first-order lag, a = exp(-dt / tau)
    m_k     = w x_k + (1 - w) f(u_k)                 mean velocity over the step, w = (1 - a) / -ln a

``x`` is the joint velocity ``in/joint_state.qd`` measures (with noise), ``m`` the executed
velocity the camera's displacement comes from, ``(q_k+1 - q_k) / dt`` [rad/s]. The identity
(``c = 0``, ``g = 1``, ``a = 0``) is where the model starts and what it gives while not confident.

Identification, online at the loop rate from the command that ran, ``qd`` and ``q`` (no image),
by output error: the model's state ``x`` simulated from the commands alone, against the measured
``qd``, whose residual is then the measurement noise alone (white), so least squares is the
efficient fit. (A one-step regression on the measured ``qd`` would shrink ``a``, errors in
variables: 0.45 instead of 0.82 with 5 mrad/s of velocity noise against 8 mrad/s of motion; an
instrumental-variable one is consistent but came out 0.6-0.7 on the smooth commands of a closed
loop, where state and command are nearly collinear.)

- For a pole ``a`` and a dead band ``c`` the simulated state is linear in ``(g, -g c)``:
  ``x_k = g (L u')_k - g c (L s')_k`` with ``L`` the lag filter, ``u' = u 1[|u| > c]``,
  ``s' = sign(u) 1[|u| > c]``.
- **Dead band and gain**, at the current pole: the filter is linear, so the filtered features of
  every candidate ``c`` (the edges of bins of ``|u|``, ``dead_band_resolution_rad_s`` wide up to
  ``dead_band_max_rad_s``) are suffix sums of per-bin filtered commands, and each candidate keeps
  its own sums: every candidate's fit is exact. The best split's ``-(-g c) / g`` gives ``c``,
  refitted at the first edge at or above it (a split below the dead band counts in-band
  samples as moving; one above loses nothing but samples).
- **The pole**, at the current dead band: the same fit for each of a grid of time constants
  (0 to ``lag_max_s``), each with its own filter and sums; the least residual, refined by the
  parabola through its neighbours, whose curvature also gives the pole's standard error.
- Statistics forget exponentially (``memory_s``); a ridge of ``prior_samples`` pulls toward the
  identity. Confidence per joint from the samples outside the dead band and the gain's standard
  error; the parameters' covariance is propagated into the prediction's variance.
- The lag state now (the horizon's start) is a scalar Kalman filter per joint on the model.
- A GP (:mod:`lapctl.gp.actuator_gp`) on the residual of the executed velocity, per joint, with
  its own window; kernel and values by marginal likelihood on a calibration run.

Used twice (the controller's side is issue 27's second phase): :meth:`ActuatorModel.predict`
gives the executed joint velocity along a planned command sequence and its variance (for the QP's
prediction and, through ``J_s``, the barrier margin: :func:`image_variance`);
:meth:`ActuatorModel.compensate` the command that makes the executed velocity follow a plan (the
exact inverse of the model: a dead band lifted, the lag's next state hit), bounded, within the
velocity and acceleration limits, and the plan itself where the model is not confident.

The numpy code here is the reference; with numba the same steps run as the compiled kernels of
:mod:`lapctl.accel` (``actuator_*``: statistics, lag state, refit and commands bit-equal, the
prediction equal to rounding; ``LAPCTL_NUMBA=0`` keeps the numpy path).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lapctl import accel
from lapctl.config.models import ActuatorConfig, LapctlConfig, RobotConfig
from lapctl.exceptions import LapctlError
from lapctl.gp.actuator_gp import JointResidualGP

Array = NDArray[np.float64]

#: The compiled path's maps of a prediction step (:meth:`_DeadBandLag._kmaps_for`) and its GP
#: (:meth:`_DeadBandLag._gp_factor`).
KernelMaps = tuple[Array, Array, Array, Array, bool, Array, Array, Array, Array, Array, Array,
                   Array, Array]
KernelGP = tuple[Array, Array, Array, Array, float, float]

#: Largest discrete lag pole the fit accepts (tau = 200 dt).
A_MAX = 0.995
#: Typical velocity of the ridge's pseudo-samples, as a share of ``dead_band_max_rad_s``.
_RIDGE_V_SHARE = 1.0 / 3.0
# Parameter steps of the central differences behind the prediction's parameter variance.
_REL_STEP = 1e-4
_ABS_STEP = 1e-6


def lag_mean_weight(a: Array) -> Array:
    """``w = (1 - a) / (-ln a)`` (n,): the share of the start state in the mean of a first-order
    lag over one step (0 at ``a = 0``: no lag; 1 at ``a = 1``)."""
    a = np.asarray(a, dtype=float)
    out = np.zeros_like(a)
    mid = (a > 1e-12) & (a < 1.0 - 1e-9)
    out[mid] = (1.0 - a[mid]) / -np.log(a[mid])
    out[a >= 1.0 - 1e-9] = 1.0
    return out


@dataclass(frozen=True)
class ActuatorParams:
    """Per joint (n,): discrete lag pole ``a`` at ``dt_s``, gain ``g`` [-], dead band ``c`` [rad/s]."""

    a: Array
    gain: Array
    dead_band_rad_s: Array
    dt_s: float

    @property
    def tau_s(self) -> Array:
        """Lag time constants [s] (0 where there is no lag)."""
        a = np.asarray(self.a, dtype=float)
        out = np.zeros_like(a)
        pos = a > 1e-12
        out[pos] = -self.dt_s / np.log(np.minimum(a[pos], 1.0 - 1e-12))
        return out

    @classmethod
    def identity(cls, n: int, dt_s: float) -> ActuatorParams:
        """No dead band, gain 1, no lag."""
        return cls(np.zeros(n), np.ones(n), np.zeros(n), float(dt_s))

    @classmethod
    def from_physical(cls, tau_s: ArrayLike, gain: ArrayLike, dead_band_rad_s: ArrayLike,
                      dt_s: float) -> ActuatorParams:
        """From time constants [s] (0: no lag), gains and dead bands [rad/s], each (n,)."""
        tau = np.asarray(tau_s, dtype=float)
        a = np.where(tau > 0.0, np.exp(-dt_s / np.maximum(tau, 1e-300)), 0.0)
        return cls(a, np.asarray(gain, dtype=float).copy(),
                   np.asarray(dead_band_rad_s, dtype=float).copy(), float(dt_s))


def static_map(U: Array, gain: Array, dead_band: Array) -> Array:
    """``f(u) = g sign(u) max(|u| - c, 0)`` elementwise (..., n) [rad/s]."""
    return np.asarray(gain * np.sign(U) * np.maximum(np.abs(U) - dead_band, 0.0))


def static_inverse(F: Array, gain: Array, dead_band: Array, min_rad_s: float) -> Array:
    """The command whose static response is ``F`` (..., n): ``sign(f) (c + |f| / g)``, exact for
    ``|f| >= min_rad_s``; below, a straight line through zero to that point (a tiny planned
    velocity is not lifted over the whole dead band). ``gain`` must be > 0."""
    absf = np.abs(F)
    lifted = np.sign(F) * (dead_band + absf / gain)
    if min_rad_s <= 0.0:
        return np.asarray(lifted)
    ramp = F * ((dead_band + min_rad_s / gain) / min_rad_s)
    return np.asarray(np.where(absf >= min_rad_s, lifted, ramp))


def forward(params: ActuatorParams, x0: Array, U: Array) -> tuple[Array, Array]:
    """Reference roll of the model (a plain loop): executed mean velocities ``M`` (m, n) and lag
    states ``X`` (m + 1, n) for the commands ``U`` (m, n) from the state ``x0`` (n,) [rad/s]."""
    a = params.a
    w = lag_mean_weight(a)
    X = np.empty((U.shape[0] + 1, U.shape[1]))
    M = np.empty_like(U, dtype=float)
    X[0] = x0
    for i, u in enumerate(U):
        f = static_map(u, params.gain, params.dead_band_rad_s)
        M[i] = w * X[i] + (1.0 - w) * f
        X[i + 1] = a * X[i] + (1.0 - a) * f
    return M, X


def lag_maps(a: Array, Np: int) -> tuple[Array, Array]:
    """``(h (n, Np), H (n, Np, Np))`` with the lag states ``X_i = h_i x0 + (H f)_i`` of the roll
    (:func:`forward`): ``h_i = a^i``, ``H_ik = (1 - a) a^(i - 1 - k)`` for ``k < i``."""
    i = np.arange(Np)
    h = a[:, None] ** i[None, :]
    p = i[:, None] - 1 - i[None, :]
    H = np.where(p[None] >= 0, (1.0 - a)[:, None, None] * a[:, None, None] ** np.maximum(p, 0)[None],
                 0.0)
    return h, H


def image_variance(J: Array, var: Array) -> Array:
    """``lambda_max(J diag(var_i) J^T)`` (m,) [f-units^2/s^2]: the image velocity's variance
    along a horizon from the executed joint velocity's ``var`` (m, n), with the image Jacobian
    ``J`` (2, n) [f-units/rad] (what widens the barrier margin, EQcov with ``B_d = dt``)."""
    a = var @ (J[0] * J[0])
    d = var @ (J[1] * J[1])
    b = var @ (J[0] * J[1])
    return np.asarray(0.5 * (a + d) + np.hypot(0.5 * (a - d), b))


class Actuator(Protocol):
    """What the controller uses of an actuator model (learned or the simulator's oracle)."""

    n: int

    def update(self, q: Array, qd: Array | None, u_applied: Array, dt_s: float) -> None: ...

    def predict(self, U: Array, dt_s: float | None = None) -> tuple[Array, Array]: ...

    def plan_commands(self, V: Array, u_prev: Array,
                      dt_s: float | None = None) -> tuple[Array, Array, Array]: ...

    def compensate(self, V: Array, u_prev: Array) -> Array: ...


class _DeadBandLag:
    """Prediction and inverse of the structure for given per-joint parameters, confidences and
    state; shared by :class:`ActuatorModel` and the simulator's oracle."""

    n: int
    loop_dt_s: float
    qd_max: Array
    dqd_max: Array
    cfg: ActuatorConfig

    def _init_limits(self, cfg: ActuatorConfig, robot: RobotConfig, loop_dt_s: float) -> None:
        self.cfg = cfg
        self.n = robot.n_joints
        self.loop_dt_s = float(loop_dt_s)
        if not (math.isfinite(self.loop_dt_s) and self.loop_dt_s > 0.0):
            raise LapctlError(f"loop_dt_s must be positive, got {loop_dt_s}")
        self.qd_max = accel.carr(np.asarray(robot.qd_max_rad_s, dtype=float))
        self.dqd_max = accel.carr(np.asarray(robot.qdd_max_rad_s2, dtype=float) * self.loop_dt_s)
        self._maps: dict[tuple[int, float], tuple[Array, ...]] = {}
        # The compiled path (lapctl.accel): the maps and the parameters as the kernels take
        # them (per parameter set); no parameter covariance; no GP.
        self._kmaps: dict[tuple[int, float], KernelMaps] = {}
        self._kp_src: ActuatorParams | None = None
        self._kp: tuple[Array, Array, Array] = (np.zeros(0), np.zeros(0), np.zeros(0))
        self._no_cov = np.zeros((self.n, 3, 3))
        self._no_gp: KernelGP = (
            np.zeros((self.n, 0, 2)), np.zeros((self.n, 0)), np.zeros((self.n, 0, 0)),
            np.ones(2), 0.0, 0.0)

    # The subclasses provide these.
    def _params(self) -> ActuatorParams:
        raise NotImplementedError

    def _state(self) -> tuple[Array, Array]:
        """``(x (n,), var (n,))``: the lag state now and its variance (the variance, as
        :meth:`_conf`, a C-ordered writeable float64 array: the kernels take it as it is)."""
        raise NotImplementedError

    def _conf(self) -> Array:
        """The confidence per joint (n,) in [0, 1]."""
        raise NotImplementedError

    def _active(self) -> bool:
        """Some joint is confident (``_conf().any()``)."""
        return bool(self._conf().any())

    def _param_cov(self) -> Array | None:
        """Covariance (n, 3, 3) of ``(a, g, c)``, or None (exact parameters)."""
        return None

    def _gp_at(self, Zq: Array) -> tuple[Array, Array] | None:
        return None

    def _gp_factor(self) -> KernelGP:
        """The GP as the kernels take it: scaled data (n, N, 2), ``alpha`` (n, N), ``Lambda^-1``
        (n, N, N), inverse length scales (2,), signal variance, the variance above which its
        mean is dropped; N = 0: no GP."""
        return self._no_gp

    def _kparams(self) -> tuple[Array, Array, Array]:
        """``(a, gain, dead band)`` (n,) of the current parameters, C-ordered for the kernels."""
        p = self._params()
        if p is not self._kp_src:
            self._kp = (accel.carr(p.a), accel.carr(p.gain), accel.carr(p.dead_band_rad_s))
            self._kp_src = p
        return self._kp

    # ------------------------------------------------------------------ prediction

    def _step_params(self, dt_s: float | None) -> tuple[Array, float]:
        """``(a at dt_s, dt_s)``: the pole of a prediction step of ``dt_s`` (the model's is at the
        loop period; a first-order lag scales as ``a^(dt_s / dt)``)."""
        p = self._params()
        h = self.loop_dt_s if dt_s is None else float(dt_s)
        if abs(h - self.loop_dt_s) <= 1e-12 * self.loop_dt_s:
            return p.a, h
        return np.asarray(p.a ** (h / self.loop_dt_s)), h

    def _clear_maps(self) -> None:
        """Forget the maps of the parameters (they changed)."""
        self._maps = {}
        self._kmaps = {}

    def _maps_for(self, Np: int, dt_s: float | None) -> tuple[Array, ...]:
        """Cached ``(a, w, h, H)`` and, for the parameter variance, ``h, H, w`` at ``a -/+ da``."""
        key = (Np, self.loop_dt_s if dt_s is None else float(dt_s))
        got = self._maps.get(key)
        if got is not None:
            return got
        a, hstep = self._step_params(dt_s)
        r = hstep / self.loop_dt_s
        w = lag_mean_weight(a)
        h, H = lag_maps(a, Np)
        p = self._params()
        da = _ABS_STEP + _REL_STEP * p.a
        a_lo = np.maximum(p.a - da, 0.0) ** r
        a_hi = np.minimum(p.a + da, A_MAX) ** r
        h_lo, H_lo = lag_maps(a_lo, Np)
        h_hi, H_hi = lag_maps(a_hi, Np)
        span = np.minimum(p.a + da, A_MAX) - np.maximum(p.a - da, 0.0)
        out = (a, w, h, H, h_lo, H_lo, lag_mean_weight(a_lo), h_hi, H_hi,
               lag_mean_weight(a_hi), span)
        self._maps[key] = out
        return out

    def _kmaps_for(self, Np: int, dt_s: float | None) -> KernelMaps:
        """:meth:`_maps_for` as the kernels take it, cached (built by
        :func:`lapctl.accel.actuator_maps`): ``a`` at the step, then ``w, h, H, has_cov, cov``
        (the parameters' covariance, zeros when exact), ``w, h, H`` at ``a - da`` and at
        ``a + da``, and the span ``2 da``."""
        key = (Np, self.loop_dt_s if dt_s is None else float(dt_s))
        got = self._kmaps.get(key)
        if got is not None:
            return got
        a, hstep = self._step_params(dt_s)
        n = self.n
        w, h = np.empty((3, n)), np.empty((3, n, Np))
        H, span = np.empty((3, n, Np, Np)), np.empty(n)
        a = accel.carr(a)
        accel.actuator_maps(self._kparams()[0], a, hstep / self.loop_dt_s, A_MAX, _ABS_STEP,
                            _REL_STEP, w, h, H, span)
        cov = self._param_cov()
        out: KernelMaps = (a, w[0], h[0], H[0], cov is not None,
                           self._no_cov if cov is None else accel.carr(cov), w[1], h[1], H[1],
                           w[2], h[2], H[2], span)
        self._kmaps[key] = out
        return out

    def _roll(self, U: Array, x0: Array, maps: tuple[Array, ...]) -> tuple[Array, Array, Array]:
        """``(M (n, Np), X (n, Np), f (n, Np))`` of the commands ``U`` (Np, n), closed form."""
        p = self._params()
        _, w, h, H = maps[:4]
        f = static_map(U.T, p.gain[:, None], p.dead_band_rad_s[:, None])
        X = h * x0[:, None] + (H @ f[:, :, None])[:, :, 0]
        M = w[:, None] * X + (1.0 - w)[:, None] * f
        return M, X, f

    def predict(self, U: Array, dt_s: float | None = None) -> tuple[Array, Array]:
        """Executed joint velocity (Np, n) [rad/s], the mean over each prediction step of
        ``dt_s`` (default the loop period), for the commands ``U`` (Np, n) from the state now,
        and its variance (Np, n) [(rad/s)^2]: parameters, lag state and GP (the latent part; no
        execution noise). Where a joint is not confident the command itself and zero variance
        (the model contributes nothing); between, blended by the confidence."""
        U = np.asarray(U, dtype=float)
        if U.ndim != 2 or U.shape[1] != self.n:
            raise LapctlError(f"predict needs U (Np, {self.n}), got {U.shape}")
        if not self._active():
            return U.copy(), np.zeros_like(U)
        conf = self._conf()
        if accel.enabled():
            return self._predict_compiled(U, conf, dt_s)
        maps = self._maps_for(U.shape[0], dt_s)
        x0, px = self._state()
        M, X, _f = self._roll(U, x0, maps)
        w, h = maps[1], maps[2]
        var = (w[:, None] * h) ** 2 * px[:, None]
        cov = self._param_cov()
        if cov is not None:
            var += self._param_var(U, x0, maps, cov)
        gp = self._gp_at(np.stack([U.T, X], axis=-1))
        if gp is not None:
            M += gp[0]
            var += gp[1]
        M = U.T + conf[:, None] * (M - U.T)
        var *= conf[:, None]
        return np.ascontiguousarray(M.T), np.ascontiguousarray(var.T)

    def _predict_compiled(self, U: Array, conf: Array, dt_s: float | None) -> tuple[Array, Array]:
        """:meth:`predict` through :func:`lapctl.accel.actuator_roll`."""
        x0, px = self._state()
        _, gain, c = self._kparams()
        _, w, h, H, has_cov, cov, w_lo, h_lo, H_lo, w_hi, h_hi, H_hi, span = self._kmaps_for(
            U.shape[0], dt_s)
        Zs, alpha, Kinv, inv_ls, sf2, gp_low = self._gp_factor()
        M, var = np.empty(U.shape), np.empty(U.shape)
        accel.actuator_roll(accel.carr(U), accel.carr(x0), px, conf, gain, c, w, h, H, has_cov,
                            cov, w_lo, h_lo, H_lo, w_hi, h_hi, H_hi, span, Zs, alpha, Kinv,
                            inv_ls, sf2, gp_low, self.cfg.max_correction_rad_s, M, var)
        return M, var

    def _param_var(self, U: Array, x0: Array, maps: tuple[Array, ...], cov: Array) -> Array:
        """``diag(D Cov D^T)`` (n, Np): the parameters' covariance through the sensitivities
        ``D = dM / d(a, g, c)`` (central differences of the closed-form roll)."""
        p = self._params()
        Ut = U.T
        _, w, _h, H, h_lo, H_lo, w_lo, h_hi, H_hi, w_hi, span = maps
        sgn = np.sign(Ut)
        au = np.abs(Ut)
        c = p.dead_band_rad_s[:, None]
        g = p.gain[:, None]
        dz = sgn * np.maximum(au - c, 0.0)
        f = g * dz
        # d/dg and d/dc act on f only: M = w (h x0 + H f) + (1 - w) f is linear in f (exact);
        # d/da by central differences of the roll.
        df_g = dz
        df_c = -g * sgn * (au > c)

        def lin(df: Array) -> Array:
            return np.asarray(w[:, None] * (H @ df[:, :, None])[:, :, 0] + (1.0 - w)[:, None] * df)
        D_g = lin(df_g)
        D_c = lin(df_c)
        M_lo = w_lo[:, None] * (h_lo * x0[:, None] + (H_lo @ f[:, :, None])[:, :, 0]) + (
            1.0 - w_lo)[:, None] * f
        M_hi = w_hi[:, None] * (h_hi * x0[:, None] + (H_hi @ f[:, :, None])[:, :, 0]) + (
            1.0 - w_hi)[:, None] * f
        D_a = (M_hi - M_lo) / span[:, None]
        D = np.stack([D_a, D_g, D_c], axis=-1)  # (n, Np, 3)
        return np.asarray(np.einsum("jik,jkl,jil->ji", D, cov, D))

    # ------------------------------------------------------------------ inverse

    def plan_commands(self, V: Array, u_prev: Array,
                      dt_s: float | None = None) -> tuple[Array, Array, Array]:
        """Feed-forward compensation along a plan: ``(U_cmd (Np, n), M (Np, n), var (Np, n))``.

        ``V`` (Np, n): the planned executed velocities [rad/s] (the QP's steps); ``u_prev`` (n,)
        the command sent last cycle. Step i's command makes the lag's next state the plan's next
        velocity, ``x_i+1 = V_i+1`` (``V_Np-1`` held at the end): ``f_i = (V_i+1 - a x_i) / (1 - a)``
        with ``x_0`` the state now, then the dead band's inverse (:func:`static_inverse`). It
        departs from the plan by at most ``max_correction_rad_s`` and stays within the velocity
        limits and, step to step from ``u_prev``, the acceleration limits (``qdd_max dt``); where
        a joint is not confident it is the plan itself (blended in between). ``M`` and ``var``
        are :meth:`predict` of ``U_cmd``: what the arm will execute."""
        V = np.asarray(V, dtype=float)
        u_prev = np.asarray(u_prev, dtype=float)
        if V.ndim != 2 or V.shape[1] != self.n or u_prev.shape != (self.n,):
            raise LapctlError(f"plan_commands needs V (Np, {self.n}) and u_prev ({self.n},), "
                              f"got {V.shape}, {u_prev.shape}")
        if not self._active():
            return V.copy(), V.copy(), np.zeros_like(V)
        conf = self._conf()
        if accel.enabled():
            return self._plan_compiled(V, u_prev, conf, dt_s)
        U = self._commands(V, u_prev, conf, dt_s)
        M, var = self.predict(U, dt_s)
        return U, M, var

    def _plan_compiled(self, V: Array, u_prev: Array, conf: Array,
                       dt_s: float | None) -> tuple[Array, Array, Array]:
        """:meth:`plan_commands` through :func:`lapctl.accel.actuator_plan` (the commands and
        their prediction in one call)."""
        a, w, h, H, has_cov, cov, w_lo, h_lo, H_lo, w_hi, h_hi, H_hi, span = self._kmaps_for(
            V.shape[0], dt_s)
        Zs, alpha, Kinv, inv_ls, sf2, gp_low = self._gp_factor()
        x0, px = self._state()
        _, gain, c = self._kparams()
        cfg = self.cfg
        U, M, var = np.empty(V.shape), np.empty(V.shape), np.empty(V.shape)
        accel.actuator_plan(accel.carr(V), accel.carr(u_prev), conf, a, cfg.inverse_min_rad_s,
                            cfg.max_correction_rad_s, self.qd_max, self.dqd_max, accel.carr(x0),
                            px, gain, c, w, h, H, has_cov, cov, w_lo, h_lo, H_lo, w_hi, h_hi,
                            H_hi, span, Zs, alpha, Kinv, inv_ls, sf2, gp_low, U, M, var)
        return U, M, var

    def compensate(self, V: Array, u_prev: Array) -> Array:
        """This cycle's command (n,) [rad/s] for the plan ``V`` (Np, n): the first row of
        :meth:`plan_commands`' ``U_cmd`` (the plan's first step where not confident)."""
        V = np.asarray(V, dtype=float)
        u_prev = np.asarray(u_prev, dtype=float)
        if V.ndim != 2 or V.shape[1] != self.n or u_prev.shape != (self.n,):
            raise LapctlError(f"compensate needs V (Np, {self.n}) and u_prev ({self.n},), "
                              f"got {V.shape}, {u_prev.shape}")
        if not self._active():
            return V[0].copy()
        conf = self._conf()
        V2 = V[: min(2, V.shape[0])]
        if accel.enabled():
            a, gain, c = self._kparams()
            x0, _ = self._state()
            U = np.empty(V2.shape)
            accel.actuator_commands(accel.carr(V2), accel.carr(u_prev), conf, a, gain,
                                    c, self.cfg.inverse_min_rad_s, self.cfg.max_correction_rad_s,
                                    self.qd_max, self.dqd_max, accel.carr(x0), U)
            return U[0]
        return self._commands(V2, u_prev, conf, None)[0]

    def _commands(self, V: Array, u_prev: Array, conf: Array, dt_s: float | None) -> Array:
        p = self._params()
        a, _ = self._step_params(dt_s)
        x0, _ = self._state()
        Np = V.shape[0]
        T = V[np.minimum(np.arange(1, Np + 1), Np - 1)]  # next-state targets (Np, n)
        X = np.empty_like(V)
        X[0] = x0
        X[1:] = T[:-1]
        F = (T - a * X) / (1.0 - a)
        gain = np.maximum(p.gain, 1e-6)
        U = static_inverse(F, gain, p.dead_band_rad_s, self.cfg.inverse_min_rad_s)
        U = V + conf * (U - V)
        mc = self.cfg.max_correction_rad_s
        np.clip(U, V - mc, V + mc, out=U)
        np.clip(U, -self.qd_max, self.qd_max, out=U)
        # Step-to-step acceleration limit from u_prev (sequential only where it binds).
        prev = np.concatenate([u_prev[None, :], U[:-1]])
        if np.any(np.abs(U - prev) > self.dqd_max):
            last = u_prev
            for i in range(Np):
                U[i] = np.clip(U[i], last - self.dqd_max, last + self.dqd_max)
                last = U[i]
        # A joint without confidence gets its plan as it is (no clamp of its own).
        off = conf <= 0.0
        if off.any():
            U[:, off] = V[:, off]
        return np.asarray(U)


class KnownActuator(_DeadBandLag):
    """An actuator of known parameters whose lag state ``state()`` (n,) [rad/s] comes from
    elsewhere (the simulator's oracle: :func:`lapctl.eval.actuator_oracle.oracle_actuator`); full
    confidence, exact parameters (no parameter variance), learns nothing."""

    def __init__(self, params: ActuatorParams, cfg: ActuatorConfig, robot: RobotConfig,
                 state: Callable[[], Array]) -> None:
        self._init_limits(cfg, robot, params.dt_s)
        if params.a.shape != (self.n,):
            raise LapctlError(f"params for {params.a.shape[0]} joints, the arm has {self.n}")
        self._p = params
        self._state_fn = state
        self._ones = np.ones(self.n)
        self._zeros = np.zeros(self.n)

    @property
    def params(self) -> ActuatorParams:
        return self._p

    def update(self, q: Array, qd: Array | None, u_applied: Array, dt_s: float) -> None:
        """Nothing to learn."""
        return None

    def _params(self) -> ActuatorParams:
        return self._p

    def _state(self) -> tuple[Array, Array]:
        return np.asarray(self._state_fn(), dtype=float), self._zeros

    def _conf(self) -> Array:
        return self._ones

    def _active(self) -> bool:
        return True


class ActuatorModel(_DeadBandLag):
    """The actuator learned online (module docstring): :meth:`update` once per loop cycle."""

    def __init__(self, cfg: ActuatorConfig, robot: RobotConfig, loop_dt_s: float) -> None:
        self._init_limits(cfg, robot, loop_dt_s)
        n = self.n
        self.res = float(cfg.dead_band_resolution_rad_s)
        self.n_fine = round(cfg.dead_band_max_rad_s / self.res)
        self.n_bins = self.n_fine + 1  # the last: every |u| >= dead_band_max
        self._decay = math.exp(-self.loop_dt_s / cfg.memory_s)
        self._counts = np.zeros((n, self.n_bins))  # samples per |u| bin
        # Dead band: per-bin lag-filtered commands (u, sign u) and, per candidate split, the
        # sums of psi psi^T with psi = [L u', L s', qd].
        self._zf = np.zeros((n, self.n_bins, 2))
        self._oe = np.zeros((n, self.n_bins, 3, 3))
        # Pole: the same per candidate time constant, at the current dead band.
        taus = np.concatenate([[0.0], np.geomspace(0.2 * self.loop_dt_s, cfg.lag_max_s, 15)])
        self.tau_grid_s = taus
        self._a_grid = np.where(taus > 0.0, np.exp(-self.loop_dt_s / np.maximum(taus, 1e-300)),
                                0.0)
        self._zt = np.zeros((n, taus.size, 2))
        self._oet = np.zeros((n, taus.size, 3, 3))
        v0 = _RIDGE_V_SHARE * cfg.dead_band_max_rad_s
        self._ridge = cfg.prior_samples * np.array([v0 * v0, 1.0])  # on (g, -g c), toward (1, 0)
        self._rows = np.arange(n)
        # The compiled path's own lag state, its variance and a stand-in for a missing qd.
        self._xw = np.zeros(n)
        self._Pw = np.zeros(n)
        self._no_qd = np.zeros(n)
        self.gp: JointResidualGP | None = None
        if cfg.gp_kernel == "squared_exponential":
            self.gp = JointResidualGP(n, cfg.gp_window, cfg.gp_signal_variance,
                                      cfg.gp_length_scales_rad_s, cfg.gp_noise_variance)
        self.reset()

    @classmethod
    def from_config(cls, cfg: LapctlConfig) -> ActuatorModel:
        """The model of a config: its ``[actuator]`` table, arm and loop period."""
        return cls(cfg.actuator, cfg.robot, 1.0 / cfg.loop.rate_hz)

    def reset(self) -> None:
        """Forget everything learnt: identity, no confidence, no state."""
        n = self.n
        self._counts[:] = 0.0
        self._zf[:] = 0.0
        self._oe[:] = 0.0
        self._zt[:] = 0.0
        self._oet[:] = 0.0
        self._p = ActuatorParams.identity(n, self.loop_dt_s)
        self._cov = np.zeros((n, 3, 3))
        self._confidence = np.zeros(n)
        self._x = np.zeros(n)
        self._P = np.zeros(n)
        self._R = np.full(n, (5.0 * self.cfg.state_noise_std_rad_s) ** 2)
        self._noise_var = np.zeros(n)
        self._q_prev: Array | None = None
        self._x_prev = np.zeros(n)
        self._cycles = 0
        self._gp_stale = False
        self.n_updates = 0
        self.n_rejected = 0
        self._any_conf = False
        self._clear_maps()
        if self.gp is not None:
            self.gp.clear()

    # ------------------------------------------------------------------ calibration

    _SNAPSHOT_KEYS = ("counts", "oe", "oet", "a", "gain", "dead_band_rad_s", "cov", "confidence",
                      "R", "noise_var")

    def snapshot(self) -> dict[str, Array]:
        """What the model has learnt (statistics, parameters, confidences) as arrays: a
        calibration run's result, to start another run from (:meth:`restore`; ``np.savez``-able)."""
        p = self._p
        vals = (self._counts, self._oe, self._oet, p.a, p.gain, p.dead_band_rad_s, self._cov,
                self._confidence, self._R, self._noise_var)
        return {k: np.array(v, dtype=float) for k, v in zip(self._SNAPSHOT_KEYS, vals, strict=True)}

    def restore(self, snap: dict[str, Array]) -> None:
        """Start from a :meth:`snapshot` (of a model of the same arm and configuration): its
        statistics and parameters, a fresh lag state and filters (the arm at rest), no GP data.
        LapctlError if the shapes do not fit."""
        want = {"counts": self._counts.shape, "oe": self._oe.shape, "oet": self._oet.shape,
                "a": (self.n,), "gain": (self.n,), "dead_band_rad_s": (self.n,),
                "cov": (self.n, 3, 3), "confidence": (self.n,), "R": (self.n,),
                "noise_var": (self.n,)}
        for k, shape in want.items():
            if k not in snap or np.shape(snap[k]) != shape or not np.isfinite(snap[k]).all():
                raise LapctlError(f"actuator snapshot: {k!r} missing, not finite or not {shape}")
        self.reset()
        self._counts[:] = snap["counts"]
        self._oe[:] = snap["oe"]
        self._oet[:] = snap["oet"]
        self._p = ActuatorParams(np.array(snap["a"], dtype=float), np.array(snap["gain"], dtype=float),
                                 np.array(snap["dead_band_rad_s"], dtype=float), self.loop_dt_s)
        self._cov = np.array(snap["cov"], dtype=float)
        self._confidence = np.clip(np.array(snap["confidence"], dtype=float), 0.0, 1.0)
        self._any_conf = bool(self._confidence.any())
        self._R = np.array(snap["R"], dtype=float)
        self._noise_var = np.array(snap["noise_var"], dtype=float)

    # ------------------------------------------------------------------ what it holds

    @property
    def params(self) -> ActuatorParams:
        """The identified parameters now (the identity before any fit)."""
        return self._p

    @property
    def confidence(self) -> Array:
        """Per joint in [0, 1] (n,): 0 = not confident (identity), 1 = the model in full."""
        return self._confidence.copy()

    @property
    def state(self) -> Array:
        """The filtered lag state (the joint velocity now) (n,) [rad/s]."""
        return self._x.copy()

    @property
    def noise_variance(self) -> Array:
        """Variance of the one-step velocity residual the model cannot predict (n,) [(rad/s)^2]."""
        return self._noise_var.copy()

    @property
    def parameter_std(self) -> Array:
        """Standard errors (n, 3) of ``(a, g, c)`` from the last fit."""
        return np.sqrt(np.maximum(np.diagonal(self._cov, axis1=1, axis2=2), 0.0))

    def _params(self) -> ActuatorParams:
        return self._p

    def _state(self) -> tuple[Array, Array]:
        return self._x, self._P

    def _conf(self) -> Array:
        return self._confidence

    def _active(self) -> bool:
        return self._any_conf

    def _param_cov(self) -> Array | None:
        return self._cov

    def _gp_factor(self) -> KernelGP:
        gp = self.gp
        if gp is None or gp.n_factored == 0:
            return self._no_gp
        Zs, alpha, Kinv = gp.factor()
        sf2 = gp.signal_variance
        return (accel.carr(Zs), accel.carr(alpha), accel.carr(Kinv),
                accel.carr(gp.inverse_length_scales), sf2,
                (1.0 - self.cfg.gp_min_confidence) * sf2)

    def _gp_at(self, Zq: Array) -> tuple[Array, Array] | None:
        gp = self.gp
        if gp is None or gp.n_factored == 0:
            return None
        mean, var = gp.predict(Zq)
        # Bounded: no mean where the GP is not confident, and never beyond max_correction.
        low = var > (1.0 - self.cfg.gp_min_confidence) * gp.signal_variance
        mean[low] = 0.0
        mc = self.cfg.max_correction_rad_s
        np.clip(mean, -mc, mc, out=mean)
        return mean, var

    # ------------------------------------------------------------------ learning

    def update(self, q: Array, qd: Array | None, u_applied: Array, dt_s: float) -> None:
        """One loop cycle: the joint state measured now (``q`` (n,) [rad], ``qd`` (n,) [rad/s];
        None: no velocity reported, the state is then rolled by the model) and the command that
        ran since the previous update ``u_applied`` (n,) [rad/s], ``dt_s`` [s] ago.

        Learns only from intervals within 20% of the loop period, with finite values; anything
        else is counted in ``n_rejected`` and resets the interval (the state follows the model)."""
        q = np.asarray(q, dtype=float)
        u = np.asarray(u_applied, dtype=float)
        qd_arr = None if qd is None else np.asarray(qd, dtype=float)
        if accel.enabled():
            self._update_compiled(q, qd_arr, u, dt_s)
            return
        ok = (q.shape == (self.n,) and u.shape == (self.n,) and math.isfinite(dt_s)
              and dt_s > 0.0 and bool(np.isfinite(q).all()) and bool(np.isfinite(u).all())
              and (qd_arr is None or (qd_arr.shape == (self.n,)
                                      and bool(np.isfinite(qd_arr).all()))))
        if not ok:
            self.n_rejected += 1
            self._q_prev = None
            return
        self._cycles += 1
        first = self._q_prev is None
        regular = abs(dt_s - self.loop_dt_s) <= 0.2 * self.loop_dt_s
        if not first and regular and qd_arr is not None:
            self._learn(u, qd_arr, q, dt_s)
        self._filter(u, qd_arr, first)
        self._q_prev = q.copy()
        self._x_prev = self._x.copy()
        self._scheduled()

    def _scheduled(self) -> None:
        """The refit every ``refit_every`` cycles, the GP's refactor half-way between."""
        k = self._cycles % self.cfg.refit_every
        if k == 0:
            self.refit()
        elif (k == self.cfg.refit_every // 2 and self.gp is not None
              and (self.gp.dirty or self._gp_stale)):
            self.gp.refactor(self._phys_mean_at)
            self._gp_stale = False

    def _update_compiled(self, q: Array, qd: Array | None, u: Array, dt_s: float) -> None:
        """:meth:`update` through :func:`lapctl.accel.actuator_update` (the statistics and the
        filter in one kernel, which also checks the values are finite)."""
        n = self.n
        if not (q.shape == (n,) and u.shape == (n,) and math.isfinite(dt_s) and dt_s > 0.0
                and (qd is None or qd.shape == (n,))):
            self.n_rejected += 1
            self._q_prev = None
            return
        first = self._q_prev is None
        learn = (not first and qd is not None
                 and abs(dt_s - self.loop_dt_s) <= 0.2 * self.loop_dt_s)
        x, P = self._xw, self._Pw
        if self._x is not x:
            x[:] = self._x
        if self._P is not P:
            P[:] = self._P
        a, gain, c = self._kparams()
        uc = accel.carr(u)
        if not accel.actuator_update(
                accel.carr(q), self._no_qd if qd is None else accel.carr(qd), qd is not None, uc,
                learn, first, a, gain, c, self._confidence, self._R,
                self.cfg.state_noise_std_rad_s ** 2, self._counts, self._zf, self._oe,
                self._a_grid, self._zt, self._oet, self._decay, self.res, self.n_fine, x, P):
            self.n_rejected += 1
            self._q_prev = None
            return
        self._x, self._P = x, P
        self._cycles += 1
        if learn:
            self.n_updates += 1
            self._gp_sample(uc, q, dt_s)
        if self._q_prev is None:
            self._q_prev = q.copy()
        else:
            np.copyto(self._q_prev, q)
        np.copyto(self._x_prev, x)
        self._scheduled()

    def _gp_sample(self, u: Array, q: Array, dt_s: float) -> None:
        """The GP's sample of this cycle, every ``gp_sample_every`` learning cycles."""
        gp = self.gp
        if gp is not None and self.n_updates % self.cfg.gp_sample_every == 0:
            assert self._q_prev is not None
            x = self._x_prev
            if np.any(np.abs(u) > 0.0) or np.any(np.abs(x) > self.res):
                gp.add(np.stack([u, x], axis=1), (q - self._q_prev) / dt_s)

    def _learn(self, u: Array, qd: Array, q: Array, dt_s: float) -> None:
        """One sample per joint: the command ``u`` ran, ``qd`` is measured now. The output-error
        sums of every candidate dead band (at the current pole) and of every candidate pole (at
        the current dead band); and the GP's sample."""
        assert self._q_prev is not None
        p = self._p
        s = np.sign(u)
        rows = self._rows
        b = np.minimum((np.abs(u) / self.res).astype(np.int64), self.n_fine)
        dec = self._decay
        self._counts *= dec
        self._counts[rows, b] += 1.0
        # Dead band: the lag filter over each bin's commands; the suffix sums are the filtered
        # u' and s' of each split (the split at edge e: bins >= e are outside the band).
        zf = self._zf
        zf *= p.a[:, None, None]
        zf[rows, b, 0] += (1.0 - p.a) * u
        zf[rows, b, 1] += (1.0 - p.a) * s
        psi = np.empty((self.n, self.n_bins, 3))
        psi[:, :, :2] = np.cumsum(zf[:, ::-1], axis=1)[:, ::-1]
        psi[:, :, 2] = qd[:, None]
        self._oe *= dec
        self._oe += psi[:, :, :, None] * psi[:, :, None, :]
        # Pole: u' and s' at the current dead band through each candidate lag.
        out = np.abs(u) > p.dead_band_rad_s
        feat = np.stack([u * out, s * out], axis=1)  # (n, 2)
        ag = self._a_grid
        zt = self._zt
        zt *= ag[None, :, None]
        zt += (1.0 - ag)[None, :, None] * feat[:, None, :]
        pt = np.empty((self.n, ag.size, 3))
        pt[:, :, :2] = zt
        pt[:, :, 2] = qd[:, None]
        self._oet *= dec
        self._oet += pt[:, :, :, None] * pt[:, :, None, :]
        self.n_updates += 1
        self._gp_sample(u, q, dt_s)

    def _filter(self, u: Array, qd: Array | None, first: bool) -> None:
        """The lag state: a Kalman step on the current model (the raw ``qd`` where the model
        is not confident)."""
        if first:
            self._x = np.zeros(self.n) if qd is None else qd.copy()
            self._P = self._R.copy()
            return
        p = self._p
        f = static_map(u, p.gain, p.dead_band_rad_s)
        xp = p.a * self._x + (1.0 - p.a) * f
        Pp = p.a * p.a * self._P + self.cfg.state_noise_std_rad_s ** 2
        if qd is None:
            self._x, self._P = xp, Pp
            return
        K = Pp / (Pp + self._R)
        K = 1.0 - self._confidence * (1.0 - K)  # not confident: the measurement
        self._x = xp + K * (qd - xp)
        self._P = (1.0 - K) * Pp

    def _phys_mean_at(self, Z: Array) -> Array:
        """The physical model's mean velocity (n, N) at GP inputs ``Z`` (n, N, 2) (command, state)."""
        p = self._p
        w = lag_mean_weight(p.a)[:, None]
        f = static_map(Z[:, :, 0], p.gain[:, None], p.dead_band_rad_s[:, None])
        return np.asarray(w * Z[:, :, 1] + (1.0 - w) * f)

    def refit(self) -> None:
        """Fit ``(a, g, c)`` of every joint from the statistics (every ``refit_every`` cycles;
        callable any time): the instrumental-variable estimate for every candidate dead band on
        a bin edge, with the ridge toward the identity; the least residual wins."""
        if accel.enabled():
            self._refit_compiled()
            return
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            self._refit()

    def _refit_compiled(self) -> None:
        """:meth:`refit` through :func:`lapctl.accel.actuator_refit` (bit-equal to ``_refit``)."""
        n = self.n
        a, gain, c, conf, R, s2 = (np.empty(n) for _ in range(6))
        cov = np.empty((n, 3, 3))
        accel.actuator_refit(self._oe, self._oet, self._counts, self._a_grid,
                             float(self._ridge[0]), float(self._ridge[1]), self.res, self.n_fine,
                             self.cfg.dead_band_max_rad_s, A_MAX, 0.5 * self.cfg.confident_samples,
                             self.cfg.max_gain_rel_std, a, gain, c, cov, conf, R, s2)
        self._p = ActuatorParams(a, gain, c, self.loop_dt_s)
        self._cov = cov
        self._confidence = conf
        self._any_conf = bool(conf.any())
        self._R = R
        self._noise_var = s2
        self._clear_maps()
        self._gp_stale = True

    def _fit2(self, O: Array) -> tuple[Array, Array, Array, Array, Array, Array]:
        """Ridge least squares ``qd = beta1 psi1 + beta2 psi2`` from sums ``O`` (..., 3, 3) of
        ``[psi1, psi2, qd]`` outer products, toward ``(1, 0)``: ``(beta1, beta2, rss, i11, i12,
        i22)`` with ``rss`` the data residual and ``i..`` the regularized 2x2 inverse."""
        dg, dc = self._ridge
        g11 = O[..., 0, 0] + dg
        g12 = O[..., 0, 1]
        g22 = O[..., 1, 1] + dc
        r1 = O[..., 0, 2] + dg
        r2 = O[..., 1, 2]
        det = g11 * g22 - g12 * g12
        det = np.where(np.abs(det) > 1e-300, det, 1e-300)
        be1 = (g22 * r1 - g12 * r2) / det
        be2 = (g11 * r2 - g12 * r1) / det
        rss = (O[..., 2, 2] - 2.0 * (be1 * O[..., 0, 2] + be2 * O[..., 1, 2])
               + be1 * be1 * O[..., 0, 0] + be2 * be2 * O[..., 1, 1]
               + 2.0 * be1 * be2 * O[..., 0, 1])
        rss = np.where(np.isfinite(rss) & np.isfinite(be1) & np.isfinite(be2), rss, np.inf)
        return be1, be2, rss, g22 / det, -g12 / det, g11 / det

    def _refit(self) -> None:
        n, j = self.n, self._rows
        # Dead band and gain at the current pole, per (joint, split).
        be1, be2, rss, i11, i12, i22 = self._fit2(self._oe)
        e = np.argmin(rss, axis=1)  # (n,)
        # The residual is flat where no command fell (and noisy between), while the fitted
        # dead band -beta2 / beta1 is unbiased from every split at or above the true one: the
        # split moves to the first edge at or above the best fit's dead band, and c is that
        # split's fit.
        with np.errstate(divide="ignore", invalid="ignore"):
            c1 = -be2[j, e] / be1[j, e]
        c1 = np.where(np.isfinite(c1), c1, 0.0)
        e = np.clip(np.ceil(c1 / self.res - 1e-9), 0, self.n_fine).astype(np.int64)
        b1, b2 = be1[j, e], be2[j, e]
        n_all = self._counts.sum(axis=1)
        s2 = np.maximum(rss[j, e], 0.0) / np.maximum(n_all - 3.0, 1.0)  # qd's noise variance
        good = np.isfinite(b1) & np.isfinite(b2) & (b1 > 1e-6) & (n_all > 3.0)
        b1s = np.where(good, b1, 1.0)
        gain = b1s
        c = np.where(good, np.clip(-b2 / b1s, 0.0, self.cfg.dead_band_max_rad_s), 0.0)
        cov_b = s2[:, None, None] * np.stack([np.stack([i11[j, e], i12[j, e]], 1),
                                              np.stack([i12[j, e], i22[j, e]], 1)], 1)
        # The pole at the current dead band: the least residual over the grid, refined by the
        # parabola through the neighbours (in a); its curvature gives the standard error.
        _, _, rt, _, _, _ = self._fit2(self._oet)
        m = np.argmin(rt, axis=1)
        ag = self._a_grid
        A = ag.size
        lo, hi = np.clip(m - 1, 0, A - 1), np.clip(m + 1, 0, A - 1)
        x0, x1, x2 = ag[lo], ag[m], ag[hi]
        y0, y1, y2 = rt[j, lo], rt[j, m], rt[j, hi]
        interior = (m > 0) & (m < A - 1) & np.isfinite(y0) & np.isfinite(y2)
        with np.errstate(divide="ignore", invalid="ignore"):
            # y = P x^2 + Q x + R through the three points: vertex -Q / 2P, RSS'' = 2P.
            s01 = (y1 - y0) / (x1 - x0)
            P = ((y2 - y1) / (x2 - x1) - s01) / (x2 - x0)
            Q = s01 - P * (x0 + x1)
            vert = -Q / (2.0 * P)
            curv = 2.0 * P
        ok_v = interior & np.isfinite(vert) & (curv > 0.0)
        a = np.where(ok_v, np.clip(vert, x0, x2), x1)
        a = np.clip(a, 0.0, A_MAX)
        var_a = np.where(ok_v, 2.0 * s2 / np.where(curv > 0.0, curv, np.inf), (x2 - x0) ** 2)
        a = np.where(good, a, 0.0)
        # (a, g, c) covariance: a's own, (g, c) from (beta1, beta2) by the delta method.
        Jd = np.zeros((n, 2, 2))
        Jd[:, 0, 0] = 1.0
        Jd[:, 1, 0] = b2 / (b1s * b1s)
        Jd[:, 1, 1] = -1.0 / b1s
        cov = np.zeros((n, 3, 3))
        cov[:, 0, 0] = var_a
        cov[:, 1:, 1:] = Jd @ cov_b @ np.transpose(Jd, (0, 2, 1))
        # Confidence: samples outside the dead band (above the first bin), the gain's error.
        act = self._counts[:, ::-1].cumsum(axis=1)[:, ::-1][j, np.maximum(e, 1)]
        half = 0.5 * self.cfg.confident_samples
        ramp = np.clip((act - half) / half, 0.0, 1.0)
        g_rel = np.sqrt(np.maximum(cov[:, 1, 1], 0.0)) / np.maximum(gain, 1e-9)
        conf = np.where(good & (g_rel <= self.cfg.max_gain_rel_std), ramp, 0.0)
        self._p = ActuatorParams(a, np.where(good, gain, 1.0), c, self.loop_dt_s)
        self._cov = np.where(good[:, None, None], cov, 0.0)
        self._confidence = conf
        self._any_conf = bool(conf.any())
        self._R = np.maximum(s2, 1e-12)
        self._noise_var = s2
        self._clear_maps()
        # The GP's targets are against the model: rebuilt in another cycle (update), so one
        # cycle never pays for both.
        self._gp_stale = True


def excitation(n: int, duration_s: float, dt_s: float, amplitude_rad_s: ArrayLike,
               rng: np.random.Generator, *, hold_s: tuple[float, float] = (0.05, 0.6),
               rest_share: float = 0.2) -> Array:
    """A calibration command sequence (K, n) [rad/s]: per joint, random levels held for
    ``hold_s`` (uniform), each followed by its negative for as long (the arm comes back), with
    magnitudes log-uniform from 2% to 100% of ``amplitude_rad_s`` (n,) (inside and beyond a dead
    band) and ``rest_share`` of the holds at zero; every joint on its own schedule."""
    K = math.ceil(duration_s / dt_s)
    amp = np.broadcast_to(np.asarray(amplitude_rad_s, dtype=float), (n,))
    out = np.zeros((K, n))
    for j in range(n):
        k = 0
        while k < K:
            m = max(1, int(rng.uniform(*hold_s) / dt_s))
            if rng.random() < rest_share:
                level = 0.0
            else:
                level = float(amp[j] * np.exp(rng.uniform(np.log(0.02), 0.0)) * rng.choice([-1, 1]))
            out[k : k + m, j] = level
            out[k + m : k + 2 * m, j] = -level
            k += 2 * m
    return out


__all__ = [
    "A_MAX",
    "Actuator",
    "ActuatorModel",
    "ActuatorParams",
    "KnownActuator",
    "excitation",
    "forward",
    "image_variance",
    "lag_maps",
    "lag_mean_weight",
    "static_inverse",
    "static_map",
]
