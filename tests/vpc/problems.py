"""Shared VPC test problems built from the default configuration."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lapctl.camera import EyeInHand
from lapctl.config import LapctlConfig, load_config
from lapctl.kinematics.rcm import RcmModel, trocar_at_pose
from lapctl.vpc import VpcInputs, VpcParams, get_preset
from lapctl.vpc.params import params_for
from lapctl.vpc.problem import RcmLinearization

ROOT = Path(__file__).resolve().parents[2]


def default_cfg() -> LapctlConfig:
    """configs/default.toml without the wall-clock solve budget: these tests check numbers and
    behaviour, and a 4 ms budget failed first solves when the shared machine was busy (the
    budget is the daemon's rule, tested there)."""
    from lapctl.eval.runner import lockstep_config

    return lockstep_config(load_config(ROOT / "configs" / "default.toml"))


def no_trocar_cfg() -> LapctlConfig:
    """The default config without a port (``robot.rcm = "none"``)."""
    cfg = default_cfg()
    robot = cfg.robot.model_copy(update={"rcm": "none", "trocar": None})
    return cfg.model_copy(update={"robot": robot})


def make_params(strategy: str, cfg: LapctlConfig | None = None, **over: object) -> VpcParams:
    cfg = cfg or default_cfg()
    p = params_for(cfg, get_preset(strategy))
    if over:
        p = VpcParams(**{**p.__dict__, **over})
    return p


def make_inputs(
    cfg: LapctlConfig,
    s_px: tuple[float, float],
    drift_px_s: tuple[float, float] = (0.0, 0.0),
    q: np.ndarray | None = None,
    Np: int = 10,
    sigma: float = 0.0,
    u_prev: np.ndarray | None = None,
    depth_m: float = 0.08,
    trocar_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> VpcInputs:
    """Inputs of one cycle for a point seen at ``s_px`` moving at ``drift_px_s``.

    With a software RCM the trocar sits 0.10 m behind the lens at ``q`` plus ``trocar_offset_m``.
    """
    eye = EyeInHand.from_config(cfg)
    q = np.array(cfg.robot.q_home_rad) if q is None else q
    _, J_r = eye.camera_jacobian(q)
    f = cfg.camera.f_px
    c = np.array(cfg.fov_center_px)
    s = np.asarray(s_px, dtype=float)
    J = eye.image_jacobian(s, depth_m, J_r) / f
    s0 = (s - c) / f
    drift = np.asarray(drift_px_s, dtype=float) / f
    n = cfg.robot.n_joints
    rcm = None
    if cfg.robot.rcm == "software":
        rcm = rcm_linearization(cfg, q, trocar_offset_m)
    return VpcInputs(
        s0=s0,
        J=J,
        drift=drift,
        mu=np.zeros((Np, 2)),
        sigma=np.full(Np + 1, sigma),
        q0=q,
        u_prev=np.zeros(n) if u_prev is None else u_prev,
        s_bar=s0 + np.arange(Np + 1)[:, None] * 0.01 * drift[None, :],
        rcm=rcm,
    )


def rcm_model_at(
    cfg: LapctlConfig, q: np.ndarray, offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
) -> RcmModel:
    """The config's RCM model with its trocar 0.10 m behind the lens at ``q`` (+ offset)."""
    m = RcmModel.from_config(cfg)
    p_t = trocar_at_pose(m.arm, m.T_camera_in_flange, q, 0.10) + np.asarray(offset_m)
    return m.with_trocar(p_t)


def rcm_linearization(
    cfg: LapctlConfig, q: np.ndarray, offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
) -> RcmLinearization:
    """What the controller passes the QP: the RCM error at ``q`` in the shaft basis [mm]."""
    st = rcm_model_at(cfg, q, offset_m).state(q)
    B = st.basis
    return RcmLinearization(1e3 * (B.T @ st.lateral_m), 1e3 * (B.T @ st.J_lateral),
                            1e3 * st.insertion_m, 1e3 * st.J_insertion,
                            d_ref_mm=1e3 * st.insertion_m)  # held where it is


def random_inputs(cfg: LapctlConfig, rng: np.random.Generator, Np: int = 10) -> VpcInputs:
    """A random but plausible cycle: point anywhere in the FoV, drifting, arm near home."""
    r = cfg.fov.radius_px
    ang = rng.uniform(0, 2 * np.pi)
    rad = rng.uniform(0.0, 1.05) * r
    c = np.array(cfg.fov_center_px)
    s = c + rad * np.array([np.cos(ang), np.sin(ang)])
    drift = rng.normal(0.0, 150.0, 2)
    q = np.array(cfg.robot.q_home_rad) + rng.uniform(-0.3, 0.3, cfg.robot.n_joints)
    u_prev = rng.uniform(-0.01, 0.01, cfg.robot.n_joints)
    x = make_inputs(cfg, (s[0], s[1]), (drift[0], drift[1]), q=q, Np=Np,
                    sigma=rng.uniform(0.0, 0.02), u_prev=u_prev)
    mu = rng.normal(0.0, 0.05, (Np, 2))
    return VpcInputs(**{**x.__dict__, "mu": mu})
