"""Kalman filter on the tracked image point with the camera motion as known input.

The state ``[s_x, s_y, v_x, v_y]`` has two axes with the same dynamics, noise and measurement
row, so its covariance stays ``kron(P2, I2)`` (one 2x2 block per axis, no cross terms): the
step is written in closed form on that block (a few dozen float operations instead of a
generic 4x4 filter's algebra and ``inv``). The reference is filterpy's generic
``KalmanFilter`` on the same state (:class:`lapctl.bench.reference.FilterpyPointFilter`;
``tests/estimation/test_kalman.py`` checks that the two agree).
"""

from __future__ import annotations

from collections import deque

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


class ImagePointFilter:
    """Constant-velocity filter, state ``[s; s_dot_inst]`` in f-units (docs/method.md section 5).

    ``s`` is the tracked point relative to the FoV centre divided by the focal length;
    ``s_dot_inst`` its own image velocity (the instrument's motion). Each cycle
    :meth:`predict` adds the camera-induced displacement ``dt J_s u`` (the control input);
    :meth:`update` fuses a frame captured ``latency_s`` ago by comparing it with the state
    rolled back over the displacements applied since capture. ``x`` (4,) the state, ``P``
    (4, 4) its covariance (of the form ``kron(P2, I2)``).
    """

    def __init__(
        self,
        meas_std: float,
        accel_std: float,
        init_vel_std: float,
        history_s: float = 0.5,
    ) -> None:
        self.meas_var = meas_std**2
        self.accel_var = accel_std**2
        self.init_vel_var = init_vel_std**2
        self.history_s = history_s
        self.x: Array = np.zeros(4)
        self.P: Array = np.eye(4)
        # (time_s, camera-induced displacement applied over the step ending at time_s)
        self._applied: deque[tuple[float, Array]] = deque()
        self.initialized = False
        self.t_s = 0.0
        self.last_update_s = -np.inf

    def reset(self) -> None:
        """Forget the track (view lost for long, or strategy reset)."""
        self.initialized = False
        self._applied.clear()

    def initialize(self, s: Array, t_s: float, pos_var: float | None = None) -> None:
        """Start a track at ``s`` (2,) with zero velocity at time ``t_s``, position variance
        ``pos_var`` [f-units^2] per axis (None: the measurement variance)."""
        self.x = np.array([s[0], s[1], 0.0, 0.0])
        pv = self.meas_var if pos_var is None else pos_var
        self.P = np.diag([pv, pv, self.init_vel_var, self.init_vel_var])
        self.initialized = True
        self.t_s = t_s
        self.last_update_s = t_s
        self._applied.clear()

    def predict(self, t_s: float, camera_disp: Array) -> None:
        """Advance to ``t_s`` adding the camera-induced displacement ``camera_disp`` (2,)."""
        if not self.initialized:
            return
        dt = t_s - self.t_s
        if dt <= 0.0:
            return
        self._predict_step(dt, camera_disp)
        self.t_s = t_s
        self._applied.append((t_s, np.asarray(camera_disp, dtype=float).copy()))
        horizon = t_s - self.history_s
        while self._applied and self._applied[0][0] < horizon:
            self._applied.popleft()

    def update(
        self,
        z: Array,
        capture_s: float,
        meas_var: float | None = None,
        camera_compensated: bool = False,
    ) -> None:
        """Fuse a measurement ``z`` (2,) captured at ``capture_s`` (at or before the filter time).

        ``z = s(t_now) - sum(camera displacements since capture) - (t_now - capture) s_dot``.
        ``camera_compensated``: ``z`` is already seen through the current camera pose (a
        kinematic tip projected with ``T_camera_in_base(q_now)``), so only the instrument's own
        motion since capture is rolled back.
        """
        if not self.initialized:
            self.initialize(z, self.t_s if self.t_s > capture_s else capture_s)
            return
        lag = max(self.t_s - capture_s, 0.0)
        disp = np.zeros(2)
        if not camera_compensated:
            for t, d in self._applied:
                if t > capture_s:
                    disp += d
        self._update_step(float(z[0]) + float(disp[0]), float(z[1]) + float(disp[1]), lag,
                          self.meas_var if meas_var is None else meas_var)
        self.last_update_s = self.t_s

    def _predict_step(self, dt: float, camera_disp: Array) -> None:
        """``x <- F x + [u; 0]``, ``P <- F P F^T + Q`` over ``h = dt`` rounded to 1 us (the
        daemon's periods jitter by microseconds), per axis ``F = [[1, h], [0, 1]]`` and the
        white-noise acceleration ``Q = a [[h^4 / 4, h^3 / 2], [h^3 / 2, h^2]]``."""
        x, P = self.x, self.P
        h = round(dt, 6)
        v = self.accel_var
        q11, q12, q22 = (0.25 * h**4) * v, (0.5 * h**3) * v, (h**2) * v
        ux, uy = float(camera_disp[0]), float(camera_disp[1])
        vx, vy = float(x[2]), float(x[3])
        x[0] = x[0] + h * vx + ux
        x[1] = x[1] + h * vy + uy
        a, b, d = float(P[0, 0]), float(P[0, 2]), float(P[2, 2])
        # F P2 F^T + Q2 (filterpy's order of operations).
        self._set_P((a + h * b) + h * (b + h * d) + q11, b + h * d + q12, d + q22)

    def _set_P(self, a: float, b: float, d: float) -> None:
        P = self.P
        P[0, 0] = P[1, 1] = a
        P[0, 2] = P[2, 0] = P[1, 3] = P[3, 1] = b
        P[2, 2] = P[3, 3] = d

    def _update_step(self, zx: float, zy: float, lag: float, r: float) -> None:
        """The measurement ``(zx, zy)`` plus the camera displacements since its capture, ``lag``
        [s] old, variance ``r``. Per axis: ``h = [1, -lag]``, ``S = h P2 h^T + r``,
        ``K = P2 h^T / S``, Joseph form ``P2 = (I - K h) P2 (I - K h)^T + r K K^T``."""
        x, P = self.x, self.P
        a, b, d = float(P[0, 0]), float(P[0, 2]), float(P[2, 2])
        L = lag
        S = a - 2.0 * L * b + L * L * d + r
        k0 = (a - L * b) / S
        k1 = (b - L * d) / S
        yx = zx - (float(x[0]) - L * float(x[2]))
        yy = zy - (float(x[1]) - L * float(x[3]))
        x[0] += k0 * yx
        x[1] += k0 * yy
        x[2] += k1 * yx
        x[3] += k1 * yy
        i00, i01, i10, i11 = 1.0 - k0, k0 * L, -k1, 1.0 + k1 * L
        m00 = i00 * a + i01 * b
        m01 = i00 * b + i01 * d
        m10 = i10 * a + i11 * b
        m11 = i10 * b + i11 * d
        self._set_P(m00 * i00 + m01 * i01 + r * k0 * k0,
                    m00 * i10 + m01 * i11 + r * k0 * k1,
                    m10 * i10 + m11 * i11 + r * k1 * k1)

    @property
    def s(self) -> Array:
        """Position estimate (2,) [f-units]."""
        return self.x[:2]

    @property
    def s_dot(self) -> Array:
        """Own-velocity estimate (2,) [f-units/s]."""
        return self.x[2:]

    def position_at(self, capture_s: float) -> Array:
        """The position estimate (2,) [f-units] rolled back to ``capture_s`` (at or before the
        filter time): ``s - sum(camera displacements since) - (t_now - capture) s_dot``."""
        disp = np.zeros(2)
        for t, d in self._applied:
            if t > capture_s:
                disp += d
        return np.asarray(self.s - disp - max(self.t_s - capture_s, 0.0) * self.s_dot)

    @property
    def position_cov(self) -> Array:
        """Position covariance (2, 2) [f-units^2]: ``Sigma_0`` of EQcov."""
        return self.P[:2, :2]
