"""The GP's residual samples and inputs, formed from the controller's frames and commands
(EQy, docs/method.md section 6).

A sample spans from an anchor frame to the first frame at least ``gp.min_sample_interval_s``
later (several camera frames: per-frame differences of noisy detections would teach the GP the
noise). With the cycles between the two captures (not up to now: a frame is a latency old)::

    y = (z_b - z_a - sum_k dt_k J_s u_k - T s_dot_inst) / T        [f-units/s]      (EQy)
    z = [s_a; mean u; q; mean lag]                                  (``gp.features``)

``T`` the interval [s], ``s_dot_inst`` the filter's own-velocity estimate at the anchor, the
lag ``e = u - qd_measured`` [rad/s] and ``J_s e`` [f-units/s]. The same :meth:`features` and
:meth:`lag_along` give the GP's inputs along the horizon (EQpred).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from numpy.typing import NDArray

from lapctl.config.models import LapctlConfig
from lapctl.estimation.kalman import ImagePointFilter
from lapctl.gp.residual import ResidualGP

Array = NDArray[np.float64]

#: How long the per-cycle command record is kept [s] (longer than any sample interval).
_WINDOW_S = 1.0


class ResidualSampler:
    """Forms the GP's online samples and inputs (see the module doc).

    ``counters`` (shared with the controller) gets ``gp_samples`` / ``gp_rejected``.
    """

    def __init__(self, cfg: LapctlConfig, gp: ResidualGP, counters: dict[str, int]) -> None:
        self.cfg = cfg.gp
        self.gp = gp
        self.n = cfg.robot.n_joints
        self.feature_names = list(cfg.gp.features)
        self.counters = counters
        self.reset()

    @staticmethod
    def n_inputs(cfg: LapctlConfig) -> int:
        """The width D of ``z`` for ``gp.features`` and the arm."""
        n = cfg.robot.n_joints
        dims = {"s": 2, "u": n, "q": n, "lag": n, "lag_image": 2}
        return sum(dims[k] for k in cfg.gp.features)

    def reset(self) -> None:
        """Forget the anchor, the command record and the measured joint velocity."""
        self._anchor: tuple[float, Array] | None = None  # (capture [s], z [f-units])
        self._anchor_v = np.zeros(2)
        self._anchor_s = np.zeros(2)
        self._interval_ok = True
        # Per cycle (end time [s], model camera displacement dt J_s u [f-units], applied u,
        # lag e = u - measured qd, J_s e): what a sample between two frames is formed from.
        self._cmd_disp: deque[tuple[float, Array, Array, Array, Array]] = deque()
        #: The latest measured joint velocity (n,) [rad/s] (lag inputs), None when not reported.
        self.qd_now: Array | None = None

    def on_cycle(self, t_s: float, dt_s: float, J: Array, u: Array, v: Array) -> None:
        """Record the cycle ending at ``t_s``: the command ``u`` (n,) applied over ``dt_s``
        through ``J`` (2, n), and the realized joint velocity ``v`` (n,) [rad/s]. EQy's model
        displacement uses the command: friction and cable lag stay in what the GP learns."""
        e = u - v
        self._cmd_disp.append((t_s, dt_s * (J @ u), u, e, J @ e))
        while self._cmd_disp and self._cmd_disp[0][0] < t_s - _WINDOW_S:
            self._cmd_disp.popleft()

    def invalidate(self) -> None:
        """The arm did not get the command this cycle (the safety filter changed it): the
        interval in progress gives no sample."""
        self._interval_ok = False

    def on_frame(self, capture_s: float, z: Array, kf: ImagePointFilter, q: Array) -> None:
        """A frame of the tracked point ``z`` (2,) [f-units] captured at ``capture_s``, just fused
        into ``kf``, at the joints ``q`` (n,): maybe a sample (EQy), then maybe the next anchor."""
        anchor = self._anchor
        if anchor is None:
            self._set_anchor(capture_s, z, kf)
            return
        cap_a, z_a = anchor
        T_iv = capture_s - cap_a
        gpc = self.cfg
        if T_iv < gpc.min_sample_interval_s:
            return
        window = [c for c in self._cmd_disp if cap_a < c[0] <= capture_s]
        if T_iv <= gpc.max_sample_interval_s and self._interval_ok and window:
            # The model's camera displacement between the two captures (not up to now: the
            # frame is a latency old), and the commands and lag over the same cycles.
            disp = np.sum([c[1] for c in window], axis=0)
            u_mean = np.mean([c[2] for c in window], axis=0)
            lag = (np.mean([c[3] for c in window], axis=0)[None, :],
                   np.mean([c[4] for c in window], axis=0)[None, :])
            if gpc.target_source == "filtered":
                za, zb = self._anchor_s, kf.position_at(capture_s)
            else:
                za, zb = z_a, z
            y = (zb - za - disp - T_iv * self._anchor_v) / T_iv
            zz = self.features(za[None, :], u_mean[None, :], q, lag)[0]
            if self.gp.add_sample(zz, y):
                self.counters["gp_samples"] += 1
            else:
                self.counters["gp_rejected"] += 1
        else:
            self.counters["gp_rejected"] += 1
        self._set_anchor(capture_s, z, kf)

    def _set_anchor(self, capture_s: float, z: Array, kf: ImagePointFilter) -> None:
        # The instrument's own velocity over the coming interval: the filter's estimate now.
        self._anchor = (capture_s, z)
        self._anchor_v = kf.s_dot.copy()
        self._anchor_s = kf.position_at(capture_s)  # the filter's, for "filtered" targets
        self._interval_ok = True

    def features(
        self, S: Array, U: Array, q: Array, lag: tuple[Array, Array] | None = None
    ) -> Array:
        """GP inputs ``z`` (m, D) from points S (m, 2), inputs U (m, n), the joints q (n,) and
        the lag inputs ``(E (m, n) [rad/s], J_s E (m, 2) [f-units/s])`` (None: zero)."""
        cols: list[Array] = []
        m = S.shape[0]
        for k in self.feature_names:
            if k == "s":
                cols.append(S)
            elif k == "u":
                cols.append(U)
            elif k == "q":
                cols.append(np.broadcast_to(q, (m, self.n)))
            elif k == "lag":
                cols.append(lag[0] if lag is not None else np.zeros((m, self.n)))
            else:
                cols.append(lag[1] if lag is not None else np.zeros((m, 2)))
        return np.hstack(cols)

    def lag_along(self, steps: Array, dt_s: float, J: Array) -> tuple[Array, Array] | None:
        """Lag inputs along a plan ``steps`` (m, n) of ``dt_s`` each: the mean over each step of
        ``e = u_i - qd``, with ``qd`` starting at the measured joint velocity and following
        the command through a first-order lag of ``gp.lag_time_constant_s`` (the response the
        GP's lag inputs describe), and ``J_s e`` (m, 2) with ``J`` (2, n). None without lag
        features; zero lag without a measured joint velocity."""
        if "lag" not in self.feature_names and "lag_image" not in self.feature_names:
            return None
        E = np.zeros_like(steps)
        if self.qd_now is not None:
            tau = self.cfg.lag_time_constant_s
            a = math.exp(-dt_s / tau)
            mean_share = tau / dt_s * (1.0 - a)  # mean of exp(-t / tau) over one step
            v = self.qd_now.copy()
            for i, w in enumerate(steps):
                E[i] = (w - v) * mean_share  # u - mean qd = (w - v0) x mean of the decay
                v = w + (v - w) * a
        return E, E @ J.T

    def posterior_at(
        self, s: Array, u: Array, q: Array, J: Array, dt_s: float
    ) -> tuple[Array, float]:
        """The GP's posterior ``(mean (2,) [f-units/s], variance [(f-units/s)^2])`` at the point
        ``s`` (2,), the command ``u`` (n,) over ``dt_s``, the joints ``q`` and ``J`` (2, n)."""
        uu = np.asarray(u, dtype=float)[None, :]
        lag = self.lag_along(uu, dt_s, J)
        z = self.features(s[None, :], uu, q, lag)
        mean, var = self.gp.predict(z)
        return mean[0].copy(), float(var[0])


__all__ = ["ResidualSampler"]
