"""The parts of the VPC QP (EQfinal) that depend on the parameters only: the move-blocking
counts, the effort and slack curvature, the constant joint-limit and acceleration rows, the
input bounds (cached per :class:`~lapctl.vpc.problem.VpcParams`).

The one-pass builder :class:`lapctl.vpc.lean.QpBuilder` builds each cycle's QP on them; the
reference builder that assembles the same QP from the cost and constraint pieces one by one
is :func:`lapctl.bench.reference.build_qp` (the oracle of the tests and the before/after
benchmark).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lapctl.vpc import constraints as cons
from lapctl.vpc.costs import effort_cost, slack_cost
from lapctl.vpc.prediction import blocking_counts, joint_map
from lapctl.vpc.problem import VpcInputs, VpcParams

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
