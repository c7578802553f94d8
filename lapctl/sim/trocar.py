"""The simulated trocar: the port's rest point and the body wall's push on the shaft.

The port sits on the TRUE shaft at the start pose (:func:`sim_trocar_point`). While the arm keeps
the shaft through it, nothing happens; when the shaft moves off it by ``e`` (the lateral RCM
error, :mod:`lapctl.kinematics.rcm`), the wall pushes back with ``F = k e`` at the shaft point
nearest the port, and the compliant joints give way: ``dq = c J_p^T F``. Quasi-static equilibrium,
linearized about the undeflected pose ``q``:

    dq = c k J_p^T (e_0 + J_e dq)   =>   (I - c k J_p^T J_e) dq = c k J_p^T e_0

with ``J_p = J_v - [r]x J_w`` the linear Jacobian of the shaft point ``p_c + r``. The shaft then
sits nearer the port, and the port itself (the tissue) has moved by the remaining ``|e|``: that
is the RCM error the evaluation reports.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from lapctl.config.models import LapctlConfig
from lapctl.kinematics.dh import DHArm
from lapctl.kinematics.rcm import RcmModel, skew, trocar_at_pose
from lapctl.sim.scenario import BodyWall, Scenario

Array = NDArray[np.float64]


def sim_trocar(
    cfg: LapctlConfig, scenario: Scenario, true_arm: DHArm, T_camera_in_flange: Array,
    q_start: Array,
) -> RcmModel:
    """The true plant's RCM model: the port's rest point on the true shaft at ``q_start``.

    ``true_arm`` and ``T_camera_in_flange`` are the plant's TRUE arm and hand-eye (the shaft is
    modelled in the true camera frame). The port lies as far behind the lens as the configured
    trocar is in the nominal model at the home pose (``scenario.trocar.insertion_m`` when the
    config names none).
    """
    T = np.asarray(T_camera_in_flange, dtype=float)
    tr = cfg.robot.trocar
    axis = (0.0, 0.0, 1.0) if tr is None else tuple(tr.shaft_axis_in_camera)
    if tr is None:
        depth = scenario.trocar.insertion_m
    else:
        _, depth = RcmModel.from_config(cfg).error(np.asarray(cfg.robot.q_home_rad, dtype=float))
    return RcmModel.create(true_arm, T, trocar_at_pose(true_arm, T, q_start, depth, axis), axis)


class BodyWallModel:
    """Joint deflection [rad] of the true arm under the wall's push (see the module doc)."""

    def __init__(self, rcm: RcmModel | None, wall: BodyWall) -> None:
        self.rcm = rcm
        self.gain = wall.stiffness_n_per_m * wall.compliance_rad_per_nm  # c k [rad / (N m) N/m]
        self.enabled = rcm is not None and wall.enabled and self.gain > 0.0

    def deflection(self, q_link: Array) -> Array:
        """``dq`` (n,) that the wall adds to the link angles ``q_link`` (zeros when off)."""
        n = q_link.shape[0]
        if not self.enabled or self.rcm is None:
            return np.zeros(n)
        T, J_b = self.rcm.arm.fk_and_jacobian(q_link, self.rcm.T_camera_in_flange)
        st = self.rcm.state_from_pose(T, J_b)
        # The shaft point nearest the port: r along the shaft from the lens (-insertion).
        r = -st.insertion_m * st.axis
        J_p = J_b[:3] - skew(r) @ J_b[3:]
        A = np.eye(n) - self.gain * (J_p.T @ st.J_lateral)
        b = self.gain * (J_p.T @ st.lateral_m)
        return np.asarray(np.linalg.solve(A, b), dtype=float)


__all__ = ["BodyWallModel", "sim_trocar"]
