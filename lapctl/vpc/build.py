"""Pure construction of the VPC QP (EQfinal) from its cost and constraint pieces."""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lapctl.vpc import constraints as cons
from lapctl.vpc.costs import comfort_reference, effort_cost, slack_cost, tracking_cost
from lapctl.vpc.prediction import blocking_counts, input_map, joint_map, predict_free
from lapctl.vpc.problem import QP, VpcInputs, VpcParams
from lapctl.vpc.rcm import rcm_cost, rcm_rows

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Structure:
    """The parts of the QP that depend on the parameters only (computed once per params)."""

    C: Array            # move-blocking counts (Np, Nc)
    P_const: Array      # effort + slack curvature (nx, nx)
    c_const: Array      # slack linear cost (nx,)
    A_fixed: Array      # joint-limit then acceleration rows over x (constant matrices)
    norms_fixed: Array  # their row norms
    lb: Array
    ub: Array


_STRUCTURES: weakref.WeakKeyDictionary[VpcParams, Structure] = weakref.WeakKeyDictionary()


def structure(p: VpcParams) -> Structure:
    """The cached :class:`Structure` of ``p``."""
    st = _STRUCTURES.get(p)
    if st is None:
        nu, Np = p.nu, p.Np
        C = blocking_counts(Np, p.Nc)
        P = np.zeros((p.nx, p.nx))
        c = np.zeros(p.nx)
        Pe, ce = effort_cost(nu, p.r_weight)
        Ps, cs = slack_cost(Np, p.rho1, p.rho2)
        P[:nu, :nu] = Pe
        c[:nu] = ce
        P[nu : nu + Np, nu : nu + Np] = Ps
        c[nu : nu + Np] = cs
        if p.n_tips:
            Pt, ct = slack_cost(p.n_tips, p.tip_rho1, p.tip_rho2)
            P[nu + Np : nu + Np + p.n_tips, nu + Np : nu + Np + p.n_tips] = Pt
            c[nu + Np : nu + Np + p.n_tips] = ct
        if p.rcm is not None:  # the RCM rows' own slack, the last variable
            P[-1, -1] = 2.0 * p.rcm.rho2
            c[-1] = p.rcm.rho1
        zero_x = VpcInputs(
            s0=np.zeros(2), J=np.zeros((2, p.n)), drift=np.zeros(2), mu=np.zeros((Np, 2)),
            sigma=np.zeros(Np + 1), q0=np.zeros(p.n), u_prev=np.zeros(p.n),
            s_bar=np.zeros((Np + 1, 2)),
        )
        A_acc, _, _ = cons.acceleration_rows(p, zero_x)
        A_joint = np.zeros((p.n * Np, p.nx))
        A_joint[:, :nu] = joint_map(C, p.n, p.dt_s)
        A_fixed = np.vstack([A_joint, A_acc])
        norms = np.linalg.norm(A_fixed, axis=1)
        norms[norms < 1e-12] = 1.0
        lb, ub = cons.input_bounds(p)
        st = Structure(C, P, c, A_fixed, norms, lb, ub)
        _STRUCTURES[p] = st
    return st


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
