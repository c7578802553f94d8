"""The controller cycle's result. The message types it consumes live in :mod:`lapctl.messages`
(the one home of message types); they are re-exported here for existing imports."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from lapctl.messages import CycleStatus, Keypoint, KeypointFrame, Target

Array = NDArray[np.float64]


@dataclass
class CycleOutput:
    """Result of :meth:`lapctl.controller.Controller.step`.

    ``qd`` [rad/s], shape (n,), always finite; zero unless ``status`` is OK.
    Image quantities in px; ``h`` is the CBF value (EQ13) in px^2 at the current estimate.
    """

    qd: Array
    status: CycleStatus
    s_px: tuple[float, float] | None = None
    s_next_px: tuple[float, float] | None = None  # EQpred one loop period ahead with qd
    # EQpred at the end of the horizon (Np prediction steps ahead) with the planned inputs:
    # the "replanned" trajectory's end that the executed one is compared with.
    s_horizon_px: tuple[float, float] | None = None
    # The whole predicted path (EQpred, Np + 1 points from the current estimate) [px], (Np + 1, 2),
    # and its image standard deviation per step (EQcov) [px], (Np + 1,): the planned path and
    # its uncertainty tube that the live view draws. None when nothing was predicted.
    plan_px: Array | None = None
    plan_sigma_px: Array | None = None
    # A CBF row of the QP (EQ114 / EQcbc_sigma) is active at the solution (within 1e-6).
    cbf_active: bool = False
    # The planned joint velocities (Nc, n) [rad/s] of an OK cycle (row 0 is ``qd`` before
    # clipping); None otherwise.
    plan_qd_rad_s: Array | None = None
    h_px2: float = float("nan")
    sigma_s_px: float = 0.0
    slack: float = 0.0
    slack_used: bool = False
    cbf_gap: float = 0.0
    # Trocar (NaN when none is configured): the model's lateral RCM error at this cycle's joint
    # state [m], the exact-minus-linearized error over the step taken since the last cycle [m]
    # (the RCM rows' exactness check) and the RCM slack [mm].
    rcm_error_m: float = float("nan")
    rcm_gap_m: float = 0.0
    rcm_slack_mm: float = 0.0
    # The trocar point the cycle used when it adapts to the wall force (robot.trocar.adapt),
    # base [m] (3,); None when the configured point is fixed.
    trocar_in_base_m: Array | None = None
    # The RCM error at this cycle's joints about that point, for the safety filter's check:
    # (lateral e (3,) [m], its Jacobian (3, n) [m/rad], |p_t - p_c| [m]); None without a trocar.
    rcm_linearization: tuple[Array, Array, float] | None = None
    # The QP solve's wall time [us] (the solver's native call) and the CPU time this thread
    # spent in it [us] (what the solve budget judges, controller.max_solve_time_s).
    solve_us: float = 0.0
    solve_cpu_us: float = 0.0
    active: bool = False
    stage_us: dict[str, float] = field(default_factory=dict)
    error: str = ""
    # Virtual point of several tips: each live tip's estimate [px], whether a camera frame
    # measured it within estimator.fresh_s (else it is predicted / from kinematics), whether
    # the tracked point rests on fresh measurements only, the tip slack used, and the tip whose
    # barrier alone is kept when the tips cannot all fit ("" when the rule is not in force).
    tips_px: dict[str, tuple[float, float]] = field(default_factory=dict)
    tips_fresh: dict[str, bool] = field(default_factory=dict)
    # Each tip estimate's position standard deviation [px] (its filter's covariance, largest axis).
    tips_sigma_px: dict[str, float] = field(default_factory=dict)
    vp_fresh: bool = False
    tip_slack: float = 0.0
    tip_priority: str = ""


__all__ = ["CycleOutput", "CycleStatus", "Keypoint", "KeypointFrame", "Target"]
