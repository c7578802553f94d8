"""Config -> the QP's static parameters (:class:`~lapctl.vpc.problem.VpcParams`) of a preset.

Radii and margins are converted to f-units (pixels over the focal length ``camera.f_px``),
the chance levels ``p_s``, ``p_u`` to their normal quantiles ``kappa_s``, ``kappa_u``
(EQcc_state, EQcc_input), the joint limits shrunk by ``robot.joint_limit_margin_rad``, the
trocar's limits to mm (docs/method.md sections 3 and 10).
"""

from __future__ import annotations

from statistics import NormalDist

import numpy as np

from lapctl.config.models import LapctlConfig
from lapctl.vpc.presets import Preset
from lapctl.vpc.problem import RcmParams, VpcParams


def n_tip_slots(cfg: LapctlConfig) -> int:
    """Tip slots of the per-tip barrier (0 unless the virtual point of several tips is tracked)."""
    est = cfg.estimator
    if est.tracked != "virtual" or not est.tip_barriers:
        return 0
    return len(est.tools) or est.max_tips


def params_for(cfg: LapctlConfig, preset: Preset) -> VpcParams:
    """Static QP parameters of ``preset`` under ``cfg`` (radii in f-units)."""
    r, c = cfg.robot, cfg.controller
    f = cfg.camera.f_px
    margin = r.joint_limit_margin_rad
    nd = NormalDist()
    rcm = None
    if r.rcm == "software":
        assert r.trocar is not None  # the config model requires it
        tr = r.trocar
        rcm = RcmParams(
            tolerance_mm=tr.lateral_tolerance_m * 1e3,
            insertion_min_mm=tr.insertion_min_m * 1e3,
            insertion_max_mm=tr.insertion_max_m * 1e3,
            rho1=tr.slack_linear_weight,
            rho2=tr.slack_quadratic_weight,
            weight=tr.error_weight,
            # Only where the objective leaves the insertion free (the tracking presets): the
            # comfort presets zoom out to keep the view, within the insertion limits.
            insertion_weight=tr.insertion_weight if preset.tracking != "comfort" else 0.0,
        )
    return VpcParams(
        preset=preset,
        n=r.n_joints,
        Np=c.horizon_np,
        Nc=c.horizon_nc,
        dt_s=c.prediction_step_s,
        loop_dt_s=1.0 / cfg.loop.rate_hz,
        q_weight=c.q_weight,
        r_weight=c.r_weight,
        alpha=c.alpha,
        beta=c.beta,
        kappa_s=nd.inv_cdf(c.p_s),
        kappa_u=nd.inv_cdf(c.p_u),
        sigma_u_rad_s=c.sigma_u_rad_s,
        rho1=c.slack_linear_weight,
        rho2=c.slack_quadratic_weight,
        r_fov=cfg.fov.radius_px / f,
        r_comfort=cfg.fov.comfort_radius_px / f,
        q_min_rad=np.asarray(r.q_min_rad) + margin,
        q_max_rad=np.asarray(r.q_max_rad) - margin,
        qd_max_rad_s=np.asarray(r.qd_max_rad_s, dtype=float),
        qdd_max_rad_s2=np.asarray(r.qdd_max_rad_s2, dtype=float),
        cbf_form=c.cbf_form,
        polygon_sides=c.cbf_polygon_sides,
        rcm=rcm,
        n_tips=n_tip_slots(cfg),
        tip_rho1=c.tip_slack_linear_weight,
        tip_rho2=c.tip_slack_quadratic_weight,
        tip_margin=c.tip_margin_px / f,
    )


__all__ = ["n_tip_slots", "params_for"]
