"""The controller's trocar: the RCM model at this cycle's joints, the adapted trocar point, the
exactness check of the RCM rows and their linearization for the QP (docs/method.md section 10).

Frames: ``base`` for the trocar point, the shaft and the lateral error; the QP's RCM rows in the
plane basis of the shaft (mm). The camera pose is computed here too, since the trocar's
Jacobians come with it (one forward-kinematics pass per cycle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lapctl.camera.eye_in_hand import EyeInHand
from lapctl.config.models import LapctlConfig
from lapctl.kinematics.rcm import RcmModel, RcmState
from lapctl.kinematics.trocar_adapt import TrocarAdapter
from lapctl.vpc.problem import RcmLinearization

Array = NDArray[np.float64]


@dataclass(frozen=True)
class RcmCycle:
    """One cycle's camera pose and trocar state.

    ``T`` (4, 4) ``T_camera_in_base``; ``J_r`` (6, n) the camera twist in ``camera`` per joint
    rate (EQ1); ``state`` the RCM error and its Jacobians at ``q`` (None without a trocar);
    ``error_m`` ``|e|`` [m] (NaN without a trocar); ``gap_m`` exact minus linearized lateral
    error over the step taken since the last cycle [m].
    """

    T: Array
    J_r: Array
    state: RcmState | None
    error_m: float
    gap_m: float


class RcmTrack:
    """The trocar of the controller (``robot.trocar``; None: no port modelled).

    ``rcm``: the model about the current trocar point (replaced when the adapter moves it);
    ``adapter``: the online adaptation from the wall force (``robot.trocar.adapt``), kept over
    :meth:`reset` (the port does not move when the controller restarts).
    """

    def __init__(self, cfg: LapctlConfig, model: EyeInHand) -> None:
        self.model = model
        self.rcm: RcmModel | None = (
            RcmModel.from_config(cfg, model.arm) if cfg.robot.trocar is not None else None
        )
        #: Software RCM: the QP gets the RCM rows (mechanical: monitored only).
        self.rows = cfg.robot.rcm == "software"
        self.adapter: TrocarAdapter | None = None
        tr = cfg.robot.trocar
        if self.rcm is not None and tr is not None and tr.adapt is not None:
            a = tr.adapt
            self.adapter = TrocarAdapter(
                self.rcm.p_trocar_in_base_m, a.wall_stiffness_n_per_m, a.time_constant_s,
                a.max_offset_m, a.max_rate_m_s, a.max_model_error_m,
                model.T_camera_in_flange[:3, :3].T, a.pose_scale_rad,
            )
        self._loop_dt_s = 1.0 / cfg.loop.rate_hz
        self.reset()

    def reset(self) -> None:
        """Forget the last cycle's linearization and the held insertion."""
        self._prev: tuple[Array, Array, Array, Array] | None = None
        #: The insertion [mm] the autonomy started at, held by the RCM cost (latched once).
        self.d_ref_mm: float | None = None

    def on_wall_force(self, f_in_flange_n: Array | None, why: str = "") -> None:
        """The wall's force on the shaft [N] (3,) in ``flange`` for the adapter (ignored without
        one); None: no fresh force this cycle, ``why`` says why (the adapted point is held)."""
        ad = self.adapter
        if ad is None:
            return
        if f_in_flange_n is None:
            ad.no_force(why or "no wrench")
        else:
            ad.on_force(f_in_flange_n)

    def step(self, q: Array, u_applied: Array) -> RcmCycle:
        """The camera pose at ``q`` (n,) [rad]; with a trocar the adapter's step (when the arm
        moved with ``u_applied`` (n,) [rad/s] last cycle), the RCM state and its gap."""
        if self.rcm is None:
            T, J_r = self.model.camera_jacobian(q)
            return RcmCycle(T, J_r, None, float("nan"), 0.0)
        T, J_b, J_r = self.model.camera_jacobians(q)
        ad = self.adapter
        if ad is not None:
            if not np.any(u_applied):
                if ad.has_force:  # (a stale wrench keeps its own reason)
                    ad.hold()  # the arm at rest (or held) does not follow the point
            else:
                p_old = ad.p_hat
                p_new = ad.step(T, T[:3, :3] @ self.rcm.axis_in_camera, self._loop_dt_s, q)
                if p_new is not p_old:
                    self.rcm = self.rcm.with_trocar(p_new)
        st = self.rcm.state_from_pose(T, J_b)
        return RcmCycle(T, J_r, st, st.error_m, self._gap(q, st))

    def _gap(self, q: Array, st: RcmState) -> float:
        """Exact minus linearized lateral RCM error over the step actually taken since the last
        cycle: ``|e(q) - (e(q_prev) + J_e(q_prev) (q - q_prev))|`` [m] (the rows' exactness
        check, second order in the step; free: ``e(q)`` is needed anyway). 0 on the first cycle.
        """
        prev = self._prev
        assert self.rcm is not None
        p_t = self.rcm.p_trocar_in_base_m
        self._prev = (q.copy(), st.lateral_m, st.J_lateral, p_t)
        if prev is None:
            return 0.0
        q_p, e_p, J_p, p_p = prev
        d = st.lateral_m - (e_p + J_p @ (q - q_p))
        if p_p is not p_t:  # an adapted trocar point: e is affine in it, (I - z z^T) dp
            dp = p_t - p_p
            d -= dp - (st.axis @ dp) * st.axis
        return float(np.sqrt(d @ d))

    def outputs(self, rc: RcmCycle) -> dict[str, Any]:
        """The cycle output's trocar fields: the adapted point (base [m], (3,)) and the
        linearization the safety filter checks (``e`` (3,) [m], ``J_e`` (3, n), ``|p_t - p_c|``)."""
        out: dict[str, Any] = {}
        if self.adapter is not None:
            out["trocar_in_base_m"] = self.adapter.p_hat
        st = rc.state
        if st is not None:
            out["rcm_linearization"] = (
                st.lateral_m, st.J_lateral,
                math.sqrt(rc.error_m * rc.error_m + st.insertion_m * st.insertion_m))
        return out

    def linearization(self, st: RcmState | None) -> RcmLinearization | None:
        """The QP's RCM rows' data (software RCM): ``e``, ``d`` and their Jacobians in the
        shaft's plane basis [mm, mm/rad], and the held insertion ``d_ref`` (latched here the
        first time). With the adapter's pose map the point moves with the joints:
        ``e = (I - z z^T)(p_t - p_c)`` and ``d = -z^T (p_t - p_c)`` gain ``dp_t/dq``."""
        if not self.rows or st is None:
            return None
        B = st.basis
        if self.d_ref_mm is None:  # the insertion autonomy starts at is the one held
            self.d_ref_mm = 1e3 * st.insertion_m
        J_lat, J_ins = st.J_lateral, st.J_insertion
        J_pt = None if self.adapter is None else self.adapter.point_jacobian()
        if J_pt is not None:
            z = st.axis
            zJ = z @ J_pt
            J_lat = J_lat + (J_pt - z[:, None] * zJ[None, :])
            J_ins = J_ins - zJ
        return RcmLinearization(
            e0_mm=1e3 * (B.T @ st.lateral_m), J_mm=1e3 * (B.T @ J_lat),
            d0_mm=1e3 * st.insertion_m, Jd_mm=1e3 * J_ins, d_ref_mm=self.d_ref_mm,
        )


__all__ = ["RcmCycle", "RcmTrack"]
