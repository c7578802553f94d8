"""The reference paths: the oracles of the tests and the "before" of the before/after figures.

- :func:`build_qp`: the QP of one cycle (EQfinal) assembled from its cost and constraint pieces
  one by one, as the equations read; :class:`lapctl.vpc.lean.QpBuilder` (what the controller
  runs) gives the same QP to rounding (``tests/vpc/test_lean.py``).
- :class:`FilterpyPointFilter`: filterpy's generic ``KalmanFilter`` algebra on the state of
  :class:`lapctl.estimation.kalman.ImagePointFilter` (whose closed-form step the controller
  runs; ``tests/estimation/test_kalman.py``).
- :func:`use_reference`: a controller that plans with :func:`build_qp` and filters the
  tracked point with filterpy (``lapctl bench``'s ``reference`` variant).
"""

from __future__ import annotations

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from numpy.typing import NDArray

from lapctl.controller import Controller
from lapctl.estimation.kalman import ImagePointFilter
from lapctl.vpc import constraints as cons
from lapctl.vpc.build import structure
from lapctl.vpc.costs import comfort_reference, tracking_cost
from lapctl.vpc.prediction import input_map, predict_free
from lapctl.vpc.problem import QP, VpcInputs, VpcParams
from lapctl.vpc.rcm import rcm_cost, rcm_rows

Array = NDArray[np.float64]


def tracking_terms(p: VpcParams, x: VpcInputs, S0: Array) -> tuple[Array, Array, Array]:
    """``(S0_feature, ref (Np, 2), weight (Np,))`` of the preset's tracking cost.

    ``target`` mode tracks the surgical target (a static point, no drift) to the centre;
    ``center`` tracks the point to the centre; ``comfort`` is the dead band about ``s_bar``.
    """
    Np = p.Np
    mode = p.preset.tracking
    if mode == "target":
        tgt = x.s0 if x.target is None else x.target
        return np.tile(tgt, (Np, 1)), np.zeros((Np, 2)), np.ones(Np)
    if mode == "center":
        return S0, np.zeros((Np, 2)), np.ones(Np)
    ref, w = comfort_reference(x.s_bar[1:], p.r_comfort)
    return S0, ref, w


def build_qp(p: VpcParams, x: VpcInputs, scale: bool = True) -> QP:
    """The dense QP of one cycle over ``[U (n Nc); eps (Np)]`` (docs/method.md section 3).

    Cost: tracking (EQ11) + effort + slack. Rows: joint limits over the horizon, acceleration
    limits, and per preset the CBF (EQ114 / EQcbc_sigma) and state chance rows (EQcc_state);
    with ``p.n_tips`` one barrier row set per instrument tip (:func:`cons.tip_cbf_rows`); with
    ``p.rcm`` the software-RCM rows (:mod:`lapctl.vpc.rcm`) and their slack.
    With ``scale`` the cost is normalized to unit input curvature and every row to unit norm
    (raw P entries are around 1e-2, which costs interior-point and ADMM solvers accuracy).
    """
    st = structure(p)
    nu, Np, n = p.nu, p.Np, p.n
    mu = x.mu if p.preset.gp else np.zeros_like(x.mu)
    S0 = predict_free(x.s0, x.drift, mu, p.dt_s)
    Gamma = input_map(st.C, x.J, p.dt_s)

    S_feat, ref, w = tracking_terms(p, x, S0)
    G_feat = Gamma
    if p.preset.tracking == "target" and x.target is not None and x.J_target is not None:
        G_feat = input_map(st.C, x.J_target, p.dt_s)
    P = st.P_const.copy()
    c = st.c_const.copy()
    Pt, ct = tracking_cost(S_feat, G_feat, ref, w, p.q_weight)
    P[:nu, :nu] += Pt
    c[:nu] += ct
    if p.rcm is not None and (p.rcm.weight > 0.0 or p.rcm.insertion_weight > 0.0):
        Pr, cr = rcm_cost(p, x, st.C)
        P[:nu, :nu] += Pr
        c[:nu] += cr

    # Rows: joint limits and acceleration limits (constant matrices, bounds vary).
    m_joint, m_acc = n * Np, n * p.Nc
    blocks: list[tuple[str, cons.Rows]] = []
    if p.preset.cbf:
        sigma = x.sigma if p.preset.gp else np.zeros_like(x.sigma)
        rho = cons.shrunk_radius(p, sigma) if p.preset.gp else np.full(Np + 1, p.r_fov)
        fn = cons.cbf_rows_polygon if p.cbf_form == "polygon" else cons.cbf_rows_linearized
        blocks.append(("cbf", fn(p, x, S0, Gamma, rho)))
    if p.preset.chance:
        blocks.append(("chance", cons.chance_rows(p, x, S0, Gamma)))
    if p.preset.cbf and p.n_tips:
        blocks.append(("tips", cons.tip_cbf_rows(p, x, st.C)))
    if p.rcm is not None:
        blocks.append(("rcm", rcm_rows(p, x, st.C)))
    m_fixed = m_joint + m_acc
    m = m_fixed + sum(b[1][0].shape[0] for b in blocks)
    A = np.empty((m, p.nx))
    lo = np.empty(m)
    hi = np.empty(m)
    A[:m_fixed] = st.A_fixed
    # Bounds by broadcasting into views (no np.tile): joints over the horizon, then accelerations.
    lo[:m_joint].reshape(Np, n)[:] = p.q_min_rad - x.q0
    hi[:m_joint].reshape(Np, n)[:] = p.q_max_rad - x.q0
    d0 = p.qdd_max_rad_s2 * (p.loop_dt_s if x.loop_dt_s is None else x.loop_dt_s)
    d = p.qdd_max_rad_s2 * p.dt_s
    lo[m_joint : m_joint + n] = x.u_prev - d0
    hi[m_joint : m_joint + n] = x.u_prev + d0
    lo[m_joint + n : m_fixed].reshape(p.Nc - 1, n)[:] = -d
    hi[m_joint + n : m_fixed].reshape(p.Nc - 1, n)[:] = d
    cons.brake_joint_limits(p, x, st.C, st.ub[:n], lo[:m_joint].reshape(Np, n),
                            hi[:m_joint].reshape(Np, n), lo[m_joint : m_joint + n],
                            hi[m_joint : m_joint + n])
    rows = {"joint": slice(0, m_joint), "accel": slice(m_joint, m_fixed)}
    start = m_fixed
    for name, (A_b, lo_b, hi_b) in blocks:
        k = A_b.shape[0]
        A[start : start + k] = A_b
        lo[start : start + k] = lo_b
        hi[start : start + k] = hi_b
        rows[name] = slice(start, start + k)
        start += k

    if scale:
        s_cost = 1.0 / max(float(np.max(np.diag(P)[:nu])), 1e-12)
        P *= s_cost
        c *= s_cost
        norms = np.empty(m)
        norms[:m_fixed] = st.norms_fixed
        if m > m_fixed:
            Ab = A[m_fixed:]
            nb = np.sqrt(np.einsum("ij,ij->i", Ab, Ab))
            nb[nb < 1e-12] = 1.0
            norms[m_fixed:] = nb
        inv = 1.0 / norms
        A *= inv[:, None]
        lo *= inv
        hi *= inv
    return QP(P=P, c=c, A=A, l=lo, u=hi, lb=st.lb, ub=st.ub, S0=S0, Gamma=Gamma, rows=rows)


class ReferenceBuilder:
    """:func:`build_qp` behind the builder interface of :class:`lapctl.vpc.lean.QpBuilder`."""

    def __init__(self, p: VpcParams, scale: bool = True) -> None:
        self.p = p
        self.scale = scale

    def build(self, x: VpcInputs) -> QP:
        return build_qp(self.p, x, self.scale)


class FilterpyPointFilter(ImagePointFilter):
    """:class:`ImagePointFilter` stepped by filterpy's ``KalmanFilter`` (generic 4x4 algebra,
    ``inv``): ``F``, ``Q`` (``Q_discrete_white_noise``) of the step rounded to 1 us, ``H =
    [I, -lag I]`` for a frame ``lag`` old, Joseph-form update. Valid for any covariance."""

    def __init__(self, meas_std: float, accel_std: float, init_vel_std: float,
                 history_s: float = 0.5) -> None:
        super().__init__(meas_std, accel_std, init_vel_std, history_s)
        self._kf = KalmanFilter(dim_x=4, dim_z=2, dim_u=2)
        self._kf.B = np.vstack([np.eye(2), np.zeros((2, 2))])
        self._H = np.hstack([np.eye(2), np.zeros((2, 2))])
        self._F_cache: dict[float, tuple[Array, Array]] = {}

    @classmethod
    def like(cls, kf: ImagePointFilter) -> FilterpyPointFilter:
        """A reference filter with ``kf``'s noise parameters (a fresh track)."""
        ref = cls(1.0, 1.0, 1.0, kf.history_s)
        ref.meas_var, ref.accel_var, ref.init_vel_var = kf.meas_var, kf.accel_var, kf.init_vel_var
        return ref

    def _F_Q(self, dt: float) -> tuple[Array, Array]:
        """``F`` and ``Q`` (4x4) of a step ``dt`` rounded to 1 us (cached by the rounded step)."""
        key = round(dt, 6)
        hit = self._F_cache.get(key)
        if hit is None:
            F = np.eye(4)
            F[0, 2] = F[1, 3] = key
            Q = Q_discrete_white_noise(dim=2, dt=key, var=self.accel_var, block_size=2,
                                       order_by_dim=False)
            if len(self._F_cache) > 64:
                self._F_cache.clear()
            hit = self._F_cache[key] = (F, Q)
        return hit

    def _predict_step(self, dt: float, camera_disp: Array) -> None:
        kf = self._kf
        kf.x, kf.P = self.x, self.P
        F, Q = self._F_Q(dt)
        kf.predict(u=camera_disp, F=F, Q=Q)
        self.x, self.P = kf.x, kf.P

    def _update_step(self, zx: float, zy: float, lag: float, r: float) -> None:
        kf = self._kf
        kf.x, kf.P = self.x, self.P
        H = self._H
        if lag > 0.0:
            H = H.copy()
            H[0, 2] = H[1, 3] = -lag
        kf.update(np.array([zx, zy]), R=np.eye(2) * r, H=H)
        self.x, self.P = kf.x, kf.P


def use_reference(ctl: Controller) -> Controller:
    """``ctl`` planning with :func:`build_qp` and filtering its tracked point with filterpy
    (the tips' filters keep the closed form), from its next cycle on; call before the first
    cycle (the filter starts a fresh track). Returns ``ctl``."""
    ctl.planner.make_builder = ReferenceBuilder
    ctl.planner.builder = ReferenceBuilder(ctl.params)
    ctl.est.kf = FilterpyPointFilter.like(ctl.est.kf)
    return ctl


__all__ = ["FilterpyPointFilter", "ReferenceBuilder", "build_qp", "tracking_terms",
           "use_reference"]
