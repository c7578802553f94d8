"""Kalman filter on the tracked image point with the camera motion as known input (filterpy)."""

from __future__ import annotations

from collections import deque

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from numpy.typing import NDArray

Array = NDArray[np.float64]


class ImagePointFilter:
    """Constant-velocity filter, state ``[s; s_dot_inst]`` in f-units (docs/method.md section 5).

    ``s`` is the tracked point relative to the FoV centre divided by the focal length;
    ``s_dot_inst`` its own image velocity (the instrument's motion). Each cycle
    :meth:`predict` adds the camera-induced displacement ``dt J_s u`` (the control input);
    :meth:`update` fuses a frame captured ``latency_s`` ago by comparing it with the state
    rolled back over the displacements applied since capture.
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
        self.kf = KalmanFilter(dim_x=4, dim_z=2, dim_u=2)
        self.kf.B = np.vstack([np.eye(2), np.zeros((2, 2))])
        self.kf.R = np.eye(2) * self.meas_var
        self._H = np.hstack([np.eye(2), np.zeros((2, 2))])
        self._F_cache: dict[float, tuple[Array, Array]] = {}
        # (time_s, camera-induced displacement applied over the step ending at time_s)
        self._applied: deque[tuple[float, Array]] = deque()
        self.initialized = False
        self.t_s = 0.0
        self.last_update_s = -np.inf

    def _F_Q(self, dt: float) -> tuple[Array, Array]:
        key = round(dt, 6)
        hit = self._F_cache.get(key)
        if hit is None:
            F = np.eye(4)
            F[0, 2] = F[1, 3] = dt
            Q = Q_discrete_white_noise(dim=2, dt=dt, var=self.accel_var, block_size=2,
                                       order_by_dim=False)
            if len(self._F_cache) > 64:
                self._F_cache.clear()
            hit = self._F_cache[key] = (F, Q)
        return hit

    def reset(self) -> None:
        """Forget the track (view lost for long, or strategy reset)."""
        self.initialized = False
        self._applied.clear()

    def initialize(self, s: Array, t_s: float) -> None:
        """Start a track at ``s`` (2,) with zero velocity at time ``t_s``."""
        self.kf.x = np.array([s[0], s[1], 0.0, 0.0])
        self.kf.P = np.diag([self.meas_var, self.meas_var, self.init_vel_var, self.init_vel_var])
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
        F, Q = self._F_Q(dt)
        self.kf.predict(u=camera_disp, F=F, Q=Q)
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
        H = self._H
        if lag > 0.0:
            H = H.copy()
            H[0, 2] = H[1, 3] = -lag
        R = None if meas_var is None else np.eye(2) * meas_var
        self.kf.update(np.asarray(z, dtype=float) + disp, R=R, H=H)
        self.last_update_s = self.t_s

    @property
    def s(self) -> Array:
        """Position estimate (2,) [f-units]."""
        return self.kf.x[:2]

    @property
    def s_dot(self) -> Array:
        """Own-velocity estimate (2,) [f-units/s]."""
        return self.kf.x[2:]

    @property
    def position_cov(self) -> Array:
        """Position covariance (2, 2) [f-units^2]: ``Sigma_0`` of EQcov."""
        return self.kf.P[:2, :2]
