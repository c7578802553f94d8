"""The ECM's two pieces of logic the adapter needs, free of I/O (so tests drive them directly).

:class:`ServoIntegrator`: lapctl commands joint velocities; the dVRK arm takes positions
(``servo_jp``, velocity as feed-forward; it has no ``servo_jv``). Each command is integrated
from the arm's ``setpoint_js`` at activation, only within the command's validity, and each
``servo_jp`` is the position one loop period ahead, clamped to the configured joint limits and
to ``share x tolerance`` around ``measured_js`` (the arm faults when its setpoint runs more than
its tracking tolerance away from the measured position, and has no per-message step limit).

:class:`HomingWatch`: after ``home`` the arm briefly reports ENABLED, homed and not busy before
the homing motion starts (sawIntuitiveResearchKit, state ENCODERS_BIASED). Ready is therefore
the ready state seen after a busy phase that began after ``home``, held for ``settle_s`` with no
busy again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hw_adapters.ros2.cdr import OperatingStateMsg

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ServoCommand:
    """One ``servo_jp``: position (n,) [rad or m] and velocity feed-forward (n,) [/s]; the
    joints whose target was clamped (limits or tracking window)."""

    position: Array
    velocity: Array
    clamped: NDArray[np.bool_]


class ServoIntegrator:
    """``q`` integrated from the commands, per joint (n,) [rad or m]; times in ns."""

    def __init__(self, q_min: Array, q_max: Array, tolerance: Array, share: float,
                 period_s: float) -> None:
        self.q_min = np.asarray(q_min, dtype=float)
        self.q_max = np.asarray(q_max, dtype=float)
        self.window = np.asarray(tolerance, dtype=float) * float(share)
        self.period_ns = int(period_s * 1e9)
        n = self.q_min.shape[0]
        self.q = np.zeros(n)
        self._t_ns = 0
        self._qd = np.zeros(n)
        self._until_ns = 0
        self._target_ns = 0
        self.seeded = False
        self.clamps = 0

    def seed(self, q: Array, now_ns: int) -> None:
        """Start from the arm's setpoint ``q`` at ``now_ns``, no command in force."""
        self.q = np.clip(np.asarray(q, dtype=float), self.q_min, self.q_max)
        self._t_ns = int(now_ns)
        self._qd = np.zeros_like(self.q)
        self._until_ns = 0
        self._target_ns = int(now_ns)
        self.seeded = True

    def _advance(self, now_ns: int) -> None:
        """``q`` along the command in force up to ``now_ns``, within its validity only."""
        end = min(int(now_ns), self._until_ns)
        if end > self._t_ns:
            self.q = self.q + self._qd * ((end - self._t_ns) * 1e-9)
        self._t_ns = max(self._t_ns, int(now_ns))

    def command(self, qd: Array, valid_until_ns: int, now_ns: int,
                q_measured: Array | None) -> ServoCommand:
        """The ``servo_jp`` for velocity ``qd`` (n,) [rad/s] valid until ``valid_until_ns``.

        ``q_measured`` None (no fresh ``measured_js``): no motion, the arm is held at ``q``.
        """
        self._advance(now_ns)
        qd = np.asarray(qd, dtype=float)
        lo, hi = self.q_min, self.q_max
        if q_measured is not None:
            lo = np.maximum(lo, q_measured - self.window)
            hi = np.minimum(hi, q_measured + self.window)
        else:
            qd = np.zeros_like(qd)
        # Never wind up past what the arm may be sent (hi < lo only when measured lies beyond
        # a limit: then the limit wins).
        hi = np.maximum(hi, lo)
        q_now = np.clip(self.q, lo, hi)
        lead_ns = max(0, min(self.period_ns, int(valid_until_ns) - int(now_ns)))
        target = q_now + qd * (lead_ns * 1e-9)
        clamped = (target < lo) | (target > hi) | (q_now != self.q)
        target = np.clip(target, lo, hi)
        qd = np.where(clamped, 0.0, qd)
        self.q = q_now
        self._qd, self._until_ns = qd, int(valid_until_ns)
        self._target_ns = int(now_ns) + lead_ns
        if clamped.any():
            self.clamps += 1
        return ServoCommand(target, qd, clamped)

    def hold(self, now_ns: int) -> ServoCommand:
        """The zero command: where the integration stands now (never past the last target sent),
        zero velocity; nothing more is integrated until the next :meth:`command`."""
        # Not beyond the last target: a position-driven arm went no further than that.
        self._advance(min(int(now_ns), self._target_ns))
        self._t_ns = max(self._t_ns, int(now_ns))
        self._qd = np.zeros_like(self.q)
        self._until_ns = 0
        return ServoCommand(self.q.copy(), np.zeros_like(self.q), np.zeros(self.q.shape, bool))


class HomingWatch:
    """Decides, from the ``operating_state`` messages after ``home``, when the homing has run.

    ``start(now)`` at the ``home`` command; :meth:`update` with each message received after it
    (receive time ``t`` [s], monotonic). ``ready(now)`` once: a busy state was seen, then
    ENABLED / homed / not busy, and ``settle_s`` passed since without a busy one.
    """

    def __init__(self, settle_s: float) -> None:
        self.settle_s = float(settle_s)
        self.busy_seen = False
        self.ready_since: float | None = None
        self.last: OperatingStateMsg | None = None
        self.started = False

    def start(self) -> None:
        self.busy_seen = False
        self.ready_since = None
        self.started = True

    def update(self, st: OperatingStateMsg, t: float) -> None:
        self.last = st
        if not self.started:
            return
        if st.is_busy:
            self.busy_seen = True
            self.ready_since = None
        elif st.state == "ENABLED" and st.is_homed and self.busy_seen:
            if self.ready_since is None:
                self.ready_since = t
        else:
            self.ready_since = None

    def ready(self, now: float) -> bool:
        return self.ready_since is not None and now - self.ready_since >= self.settle_s


__all__ = ["HomingWatch", "ServoCommand", "ServoIntegrator"]
