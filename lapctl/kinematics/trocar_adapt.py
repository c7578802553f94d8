"""Online trocar adaptation from the body wall's force on the shaft (docs/method.md section 10).

The controller keeps the shaft on its trocar point ``p_hat`` *in its nominal kinematics*. When
those are off (link lengths, hand-eye), the true shaft pivots about another point and the
abdominal wall pushes back on it: a lateral force ``F = k e_true`` toward the port (``k`` the
wall's lateral stiffness, ``e_true`` the true shaft's lateral error). A force/torque sensor
between the flange and the scope measures ``F`` (in its own frame, the flange's here, gravity of
the scope compensated). Read through the model's rotation, ``F / k`` says where the port is
from the shaft, so moving ``p_hat`` along it moves the model's pivot onto the true one:

    p_hat <- p_hat + (dt / tau) (I - z z^T) R_flange_in_base f / k_hat

an integrator of time constant ``tau`` on the lateral part only (the along-shaft force is
friction in the port, not an RCM error). At rest the force is zero: the true shaft is on the
port whatever the kinematic error. ``p_hat`` stays within ``max_offset_m`` of the configured
point (a larger force is not a calibration error: a hand on the scope, a wrong stiffness) and
moves at most ``max_rate_m_s``. Anti-windup: the adapted point stays within
``max_model_error_m`` of the model's shaft line, so while the arm cannot follow (a supervisor
hold, a saturated joint) the integrator stops instead of running the point away, and the
adaptation alone never takes the model error to the hold limit. ``k_hat`` only scales the gain:
a wall twice as stiff as assumed halves ``tau``.

Pose map (``pose_scale_rad`` set): the true pivot, read in the model's coordinates, moves with
the pose (the kinematic error is a function of the joints), so during a pan the integrator
lags it by about its speed times ``tau``. The map adapts ``p_hat(q) = p_0 + G (q - q_ref) / s``
(``s`` = ``pose_scale_rad``, ``q_ref`` the joints at the first update) by normalized LMS on
the same error: ``p_0 += k e``, ``G += k e ((q - q_ref) / s)^T``, ``k = min(dt / tau, 1) / (1 +
|q - q_ref|^2 / s^2)``: at ``q_ref`` exactly the integrator above, away from it the point follows
the pose with what it learnt. Nothing moves at rest (``q`` constant, the force dropped).

What the adapter did last is in ``state`` (``adapting`` or ``held``) and ``why`` (why it held:
the arm at rest, the wrench stale or never received, the anti-windup bound), for the daemon's
status.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


class TrocarAdapter:
    """The trocar point estimate ``p_hat`` (base) [m] driven by the measured wall force."""

    def __init__(
        self,
        p_config_m: Array,
        stiffness_n_per_m: float,
        time_constant_s: float,
        max_offset_m: float,
        max_rate_m_s: float,
        max_model_error_m: float,
        R_flange_in_camera: Array,
        pose_scale_rad: float | None = None,
    ) -> None:
        if not (stiffness_n_per_m > 0 and time_constant_s > 0 and max_offset_m > 0
                and max_rate_m_s > 0 and max_model_error_m > 0):
            raise ValueError("adapter gains and limits must be positive")
        self.p_config = np.asarray(p_config_m, dtype=float).copy()
        self.p_hat = self.p_config.copy()
        self.k = float(stiffness_n_per_m)
        self.tau = float(time_constant_s)
        self.max_offset = float(max_offset_m)
        self.max_rate = float(max_rate_m_s)
        self.max_model_error = float(max_model_error_m)
        self.R_fc = np.asarray(R_flange_in_camera, dtype=float)  # flange axes in camera
        if pose_scale_rad is not None and not pose_scale_rad > 0:
            raise ValueError("pose_scale_rad must be positive")
        self.pose_scale = pose_scale_rad
        self._p0 = self.p_config.copy()
        self._G: Array | None = None  # (3, n), learnt with the pose map
        self._q_ref: Array | None = None
        self._force: Array | None = None
        self.updates = 0
        self.clamped = 0
        self.windup_stops = 0
        self.holds = 0
        self.stale = 0  # cycles held because the wrench was stale or never received
        self.state = "held"
        self.why = "no wrench yet"

    def reset(self) -> None:
        """Back to the configured point; the last force forgotten."""
        self.p_hat = self.p_config.copy()
        self._force = None
        self._p0 = self.p_config.copy()
        self._G = None
        self._q_ref = None

    def on_force(self, f_in_flange_n: Array) -> None:
        """The latest wall force on the shaft in the sensor (flange) frame [N], (3,)."""
        f = np.asarray(f_in_flange_n, dtype=float)
        if f.shape != (3,) or not np.all(np.isfinite(f)):
            raise ValueError(f"wall force must be 3 finite numbers, got {f!r}")
        self._force = f

    @property
    def has_force(self) -> bool:
        """True when a force waits for the next :meth:`step`."""
        return self._force is not None

    def hold(self, why: str = "arm at rest") -> None:
        """A cycle the arm cannot follow (at rest, held): the force is dropped, ``p_hat`` kept
        (integrating zero-mean sensor noise without the arm's feedback is a random walk)."""
        self._force = None
        self.holds += 1
        self._held(why)

    def no_force(self, why: str) -> None:
        """No fresh force this cycle (``why``: the wrench is stale or never came): ``p_hat``
        kept, the arm pivots about the last adapted point."""
        self._force = None
        self.stale += 1
        self._held(why)

    def _held(self, why: str) -> None:
        self.state = "held"
        self.why = why

    def point_jacobian(self) -> Array | None:
        """``d p_hat / d q`` (3, n) [m/rad] of the pose map (None without one, or before its
        first update)."""
        if self._G is None or self.pose_scale is None:
            return None
        return self._G / self.pose_scale

    def snapshot(self) -> dict[str, object]:
        """The ``trocar`` part of the daemon's status: point [m], offset [mm], state, counters."""
        return {
            "p_in_base_m": [float(v) for v in self.p_hat], "offset_mm": round(1e3 * self.offset_m(), 3),
            "state": self.state, "why": self.why, "updates": self.updates,
            "held_stale": self.stale, "held_at_rest": self.holds, "windup_stops": self.windup_stops,
            "clamped": self.clamped,
        }

    def offset_m(self) -> float:
        """``|p_hat - p_config|`` [m]."""
        d = self.p_hat - self.p_config
        return float(np.sqrt(d @ d))

    def step(self, T_camera_in_base: Array, axis_in_base: Array, dt_s: float,
             q: Array | None = None) -> Array:
        """Advance ``p_hat`` by one cycle of ``dt_s`` with the latest force (consumed); returns it
        (the same object when it did not move).

        ``T_camera_in_base`` the model's camera pose, ``axis_in_base`` the shaft's unit direction
        ``z`` (both at the measured joints ``q``, needed by the pose map).
        """
        f = self._force
        if f is None or not dt_s > 0:
            if (self._G is not None and self._q_ref is not None and q is not None
                    and self.pose_scale is not None):
                # Nothing to learn from: the point still follows the pose by the learnt map.
                p = self._p0 + self._G @ ((q - self._q_ref) / self.pose_scale)
                if not np.array_equal(p, self.p_hat):
                    self.p_hat = p
            return self.p_hat
        self._force = None
        R = T_camera_in_base[:3, :3]
        f_base = R @ (self.R_fc @ f)
        z = axis_in_base
        e = (f_base - (z @ f_base) * z) / self.k        # where the port is from the shaft [m]
        k = min(dt_s / self.tau, 1.0)
        phi: Array | None = None
        if self.pose_scale is not None and q is not None:
            if self._q_ref is None:
                self._q_ref = np.asarray(q, dtype=float).copy()
                self._G = np.zeros((3, self._q_ref.size))
            phi = (q - self._q_ref) / self.pose_scale
            k /= 1.0 + float(phi @ phi)
        step = k * e
        ns = float(np.sqrt(step @ step))
        cap = self.max_rate * dt_s
        if ns > cap:
            step *= cap / ns
        if phi is not None:
            assert self._G is not None
            # The learnt part moves with the pose; the update (p_0 and G together) is capped.
            p0 = self._p0 + step
            G = self._G + np.outer(step, phi)
            p = p0 + G @ phi
        else:
            p = self.p_hat + step
        # Anti-windup: within max_model_error of the model's shaft line.
        w = p - T_camera_in_base[:3, 3]
        e_model = w - (z @ w) * z
        ne = float(np.sqrt(e_model @ e_model))
        if ne > self.max_model_error:
            w_old = self.p_hat - T_camera_in_base[:3, 3]
            e_old = w_old - (z @ w_old) * z
            if ne >= float(np.sqrt(e_old @ e_old)):
                self.windup_stops += 1
                self._held(f"anti-windup: {1e3 * self.max_model_error:.2f} mm off the "
                           "model's shaft, the arm does not follow")
                return self.p_hat  # moving further off the shaft the arm does not follow
        d = p - self.p_config
        nd = float(np.sqrt(d @ d))
        clamped = nd > self.max_offset
        if clamped:
            p = self.p_config + d * (self.max_offset / nd)
            self.clamped += 1
        if phi is not None and not clamped:  # clamped, the map keeps its last in-bound state
            self._p0, self._G = p0, G
        self.p_hat = p
        self.updates += 1
        self.state, self.why = "adapting", ""
        return p


__all__ = ["TrocarAdapter"]
