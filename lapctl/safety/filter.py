"""The last stage before the adapter: nothing non-finite or out of limits leaves it.

Order (docs/method.md section 7): finite check, scale the whole vector to the velocity limits (keeps the
direction), limit the change from the previous command to ``qdd_max * period`` (keeps the
direction of the change), then stop motion toward any joint limit that the command would cross
(also applied before the rate limit, so that it ramps toward a reachable command).

The joint-limit stage looks ``lookahead_s`` ahead, by default the command's validity
(``watchdog.command_valid_for_s``): the robot side may execute one command that long if no
newer one arrives, so even then no joint passes ``q_max - margin`` (``q_min + margin``).
A zero command (a stop) always passes as is: stopping is never rate-limited.

With a trocar (``rcm``, :mod:`lapctl.kinematics.rcm`), last: a command that would take the
shaft further than ``rcm_limit_m`` off the trocar point within the lookahead, and further off
than it is now, is refused whole (zero velocity, counted as ``rcm_refused``). The error at the
command's end is the exact forward kinematics, unless the controller's linearization at the
same joints (:meth:`SafetyFilter.set_rcm_linearization`) plus a bound on its remainder
(:meth:`lapctl.kinematics.rcm.RcmModel.remainder_bound_m`) already proves it within the limit
(counted as ``rcm_bounded``): the same verdict without the kinematics in nearly every cycle.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from lapctl.config.models import LapctlConfig, RobotConfig
from lapctl.kinematics.rcm import RcmModel

Array = NDArray[np.float64]

#: Commands beyond this [rad/s] are refused whole rather than scaled (and cannot overflow).
ABSURD_RAD_S = 1.0e6


class SafetyFilter:
    """Final command filter for ``n`` joints [rad/s]; keeps the previous output for the rate limit.

    Counters (cumulative): ``non_finite``, ``absurd`` (beyond :data:`ABSURD_RAD_S`), ``bad_state``,
    ``velocity_scaled``, ``accel_limited``, ``joint_limit_stops``. ``last_flags`` holds the stages that acted on the last command.
    """

    def __init__(
        self,
        robot: RobotConfig,
        period_s: float,
        lookahead_s: float | None = None,
        rcm: RcmModel | None = None,
        rcm_limit_m: float | None = None,
    ):
        n = robot.n_joints
        self.n = n
        margin = robot.joint_limit_margin_rad
        self.q_lo_rad = np.asarray(robot.q_min_rad, dtype=float) + margin
        self.q_hi_rad = np.asarray(robot.q_max_rad, dtype=float) - margin
        self.qd_max_rad_s = np.asarray(robot.qd_max_rad_s, dtype=float)
        self.period_s = float(period_s)
        self._qdd_max = np.asarray(robot.qdd_max_rad_s2, dtype=float)
        self.dqd_max_rad_s = self._qdd_max * self.period_s
        self.lookahead_s = float(lookahead_s if lookahead_s is not None else period_s)
        if not (self.period_s > 0 and self.lookahead_s > 0):
            raise ValueError("period_s and lookahead_s must be positive")
        self._inv_qd_max = 1.0 / self.qd_max_rad_s
        self._inv_dqd_max = 1.0 / self.dqd_max_rad_s
        self._prev = np.zeros(n)
        self._tmp = np.zeros(n)
        self.last_flags: tuple[str, ...] = ()
        self.counters = {
            "non_finite": 0, "absurd": 0, "bad_state": 0, "velocity_scaled": 0,
            "accel_limited": 0, "joint_limit_stops": 0, "rcm_refused": 0, "rcm_bounded": 0,
        }
        if (rcm is None) != (rcm_limit_m is None):
            raise ValueError("rcm and rcm_limit_m go together")
        self.rcm = rcm
        self.rcm_limit_m = rcm_limit_m
        # The controller's RCM error and its Jacobian at this cycle's joints: (q, e, J_e, |w|).
        self._rcm_lin: tuple[Array, Array, Array, float] | None = None

    @classmethod
    def for_config(
        cls, cfg: LapctlConfig, period_s: float, lookahead_s: float | None = None
    ) -> SafetyFilter:
        """The filter of a config: its joint limits, and its trocar when one is configured
        (refusing beyond ``robot.trocar.hold_error_m``)."""
        tr = cfg.robot.trocar
        if tr is None:
            return cls(cfg.robot, period_s, lookahead_s)
        return cls(cfg.robot, period_s, lookahead_s, RcmModel.from_config(cfg), tr.hold_error_m)

    @property
    def previous(self) -> Array:
        """The last command that left the filter [rad/s] (a copy)."""
        return self._prev.copy()

    def reset(self) -> None:
        """Forget the previous command (after a stop the arm is at rest)."""
        self._prev[:] = 0.0

    def stop(self) -> Array:
        """The zero command (a new array); the rate limit restarts from rest."""
        self._prev[:] = 0.0
        self.last_flags = ()
        return np.zeros(self.n)

    def _toward_limit_max(self, dist_rad: Array) -> Array:
        """Fastest speed toward a limit ``dist_rad`` away (n,) [rad/s], >= 0.

        Two bounds: no joint passes its margin within the lookahead (``d / lookahead``), and
        braking at ``qdd_max`` from that speed still stops at the margin:
        ``sqrt(2 a d - (a la)^2) - a period`` beyond ``d = a la^2`` (a braking curve sampled
        at the loop period, so the cap never falls faster than the acceleration limit).
        """
        d = np.maximum(dist_rad, 0.0)
        a = self._qdd_max
        la = self.lookahead_s
        lin = d / la
        brake = np.sqrt(np.maximum(2.0 * a * d - (a * la) ** 2, 0.0)) - a * self.period_s
        return np.maximum(np.where(d <= a * la * la, lin, np.minimum(lin, brake)), 0.0)

    def set_trocar(self, p_in_base_m: Array) -> None:
        """Check against this trocar point from now on (the controller's adapted one, base [m])."""
        if self.rcm is not None and self.rcm.p_trocar_in_base_m is not p_in_base_m:
            self.rcm = self.rcm.with_trocar(p_in_base_m)

    def set_rcm_linearization(self, q: Array, lateral_m: Array, J_lateral: Array,
                              w_norm_m: float) -> None:
        """The RCM error ``e`` (3,) [m], its Jacobian (3, n) and ``|p_t - p_c|`` [m] at the
        joints ``q`` of the next :meth:`apply` (the controller's, about the same trocar point);
        used by that call only, when its ``q`` is this one."""
        self._rcm_lin = (q, lateral_m, J_lateral, w_norm_m)

    def _rcm_refuses(self, cmd: Array, q: Array) -> bool:
        """True when ``cmd`` held for the lookahead ends beyond the RCM limit, further off the
        trocar than now (one forward kinematics, none when the linearization's bound suffices;
        a second only near the limit)."""
        assert self.rcm is not None and self.rcm_limit_m is not None
        dq = cmd * self.lookahead_s
        lin, self._rcm_lin = self._rcm_lin, None
        if lin is not None and (lin[0] is q or np.array_equal(lin[0], q)):
            e_lin = lin[1] + lin[2] @ dq
            bound = self.rcm.remainder_bound_m(q, dq, lin[3])
            if math.sqrt(float(e_lin @ e_lin)) + bound <= self.rcm_limit_m:
                self.counters["rcm_bounded"] += 1
                return False  # |e(q + dq)| <= |e_lin| + remainder <= the limit: proven
        e_next, _ = self.rcm.error(q + dq)
        err_next = math.sqrt(float(e_next @ e_next))
        if not err_next > self.rcm_limit_m:
            return False
        e_now, _ = self.rcm.error(q)
        return err_next > math.sqrt(float(e_now @ e_now))

    def apply(self, qd_cmd: Array, q_rad: Array | None, dt_s: float | None = None) -> Array:
        """The safe version of ``qd_cmd`` [rad/s] at joint position ``q_rad`` [rad]; a new array.

        ``dt_s``: the time since the previous command when the ticks are not evenly spaced
        (frame-aligned ticks): the change is then limited to ``qdd_max * min(dt_s, period)``.

        A wrong shape, any non-finite entry in ``qd_cmd`` or ``q_rad``, or an absurd command
        (beyond :data:`ABSURD_RAD_S`) gives zero velocity.
        """
        n = self.n
        try:
            cmd = np.array(qd_cmd, dtype=float, copy=True)
            q = None if q_rad is None else np.asarray(q_rad, dtype=float)
        except (TypeError, ValueError, OverflowError):
            self.counters["non_finite"] += 1
            return self.stop()
        if cmd.shape != (n,):
            self.counters["non_finite"] += 1
            return self.stop()
        # One reduction checks both: max(|cmd|) is NaN or inf when any entry is.
        peak = float(np.abs(cmd).max())
        if not peak <= ABSURD_RAD_S:
            # Non-finite, or not a command a controller means (a bug upstream): trust none of it.
            self.counters["non_finite" if not math.isfinite(peak) else "absurd"] += 1
            return self.stop()
        if q is None or q.shape != (n,) or not math.isfinite(float(q.sum())):
            self.counters["bad_state"] += 1
            return self.stop()
        if peak == 0.0:
            self._prev[:] = 0.0
            self.last_flags = ()
            return cmd
        flags = []
        tmp = self._tmp

        # Velocity limits: one scale factor for the whole vector (keeps the direction).
        np.multiply(np.abs(cmd, out=tmp), self._inv_qd_max, out=tmp)
        k = float(tmp.max())
        if k > 1.0:
            cmd /= k
            flags.append("velocity")
            self.counters["velocity_scaled"] += 1

        # Joint limits: no joint may pass its margin within the lookahead. Capped here already,
        # so that the rate limit below ramps toward what is reachable (a joint held at its
        # limit must not slow the others' acceleration), and again after it (the guarantee).
        up = self._toward_limit_max(self.q_hi_rad - q)      # fastest allowed toward q_max
        down = -self._toward_limit_max(q - self.q_lo_rad)   # fastest allowed toward q_min
        capped = np.minimum(np.maximum(cmd, down), up)
        limited = bool((capped != cmd).any())
        cmd = capped

        # Acceleration: scale the change from the previous command (keeps its direction).
        delta = cmd - self._prev
        np.multiply(np.abs(delta, out=tmp), self._inv_dqd_max, out=tmp)
        a = float(tmp.max())
        if dt_s is not None and dt_s < self.period_s * (1.0 - 1e-6):
            a *= self.period_s / max(dt_s, 1e-6)
        if a > 1.0:
            cmd = self._prev + delta / a
            flags.append("accel")
            self.counters["accel_limited"] += 1

        capped = np.minimum(np.maximum(cmd, down), up)
        if limited or bool((capped != cmd).any()):
            cmd = capped
            flags.append("joint_limit")
            self.counters["joint_limit_stops"] += 1

        # Belt and braces: the stages above cannot produce these, a bug must not either.
        if not math.isfinite(float(cmd.sum())):
            self.counters["non_finite"] += 1
            return self.stop()
        np.minimum(cmd, self.qd_max_rad_s, out=cmd)
        np.maximum(cmd, -self.qd_max_rad_s, out=cmd)
        if self.rcm is not None and self._rcm_refuses(cmd, q):
            self.counters["rcm_refused"] += 1
            out = self.stop()
            self.last_flags = ("rcm",)
            return out
        self._prev[:] = cmd
        self.last_flags = tuple(flags)
        return cmd
