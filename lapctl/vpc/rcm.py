"""Software-RCM rows of the VPC QP (docs/method.md section 10, "Trocar").

Per prediction step i = 1..Np the RCM error is linearized at ``q0``:
``e_i = e_0 + J_e dq_i``, ``d_i = d_0 + J_d dq_i`` with ``dq_i = A_q[i] U`` (the joint map of
:func:`lapctl.vpc.prediction.joint_map`). Rows over ``x = [U; eps; eps_rcm]``:

- lateral: ``n_m . e_i - eps_rcm <= tol cos(pi / M)`` for the M outward normals of a regular
  polygon inscribed in the tolerance disk, so ``|e_i| <= tol`` (conservative, exact polygon);
- insertion: ``d_min - eps_rcm <= d_i <= d_max + eps_rcm`` (two one-sided rows).

Move blocking holds the last input from step Nc on, so ``dq_i`` is affine in i for i >= Nc and
a convex set holds it at every step once it holds it at steps Nc and Np: rows are written for
steps 1..Nc and Np only (the same feasible set as all Np steps, fewer rows).
Units are mm so that the rows and the slack are of order one.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lapctl.vpc.problem import RcmLinearization, RcmParams, VpcInputs, VpcParams

Array = NDArray[np.float64]
Rows = tuple[Array, Array, Array]

#: Sides of the polygon inscribed in the lateral tolerance disk. A square: the pivot itself
#: keeps the error at zero to first order, the tolerance only absorbs linearization and
#: execution error, so the smaller square (|e| <= tol cos 45 deg) costs no camera motion, and
#: it halves the rows of an octagon (measured: the rows are most of the RCM's cycle cost).
RCM_SIDES = 4
_ANG = (np.arange(RCM_SIDES) + 0.5) * 2.0 * np.pi / RCM_SIDES
RCM_NORMALS = np.stack([np.cos(_ANG), np.sin(_ANG)], axis=1)  # (M, 2)
RCM_APOTHEM = float(np.cos(np.pi / RCM_SIDES))


def rcm_steps(Np: int, Nc: int) -> NDArray[np.intp]:
    """Prediction steps (1-based) that carry RCM rows: 1..Nc and Np (see the module doc)."""
    return np.unique(np.r_[np.arange(1, min(Nc, Np) + 1), Np])


@dataclass(frozen=True)
class _RcmStructure:
    steps: NDArray[np.intp]  # (S,) 1-based prediction steps with rows
    Ci: Array             # (S, Nc) dt * move-blocking counts of those steps
    A_tmpl: Array         # (S (M + 2), nx): zeros, -1 in the RCM slack's column
    lo: Array             # (S (M + 2),) all -inf
    b_const: Array        # (M + 2,) tol cos(pi / M), then d_max, -d_min
    CtC: Array            # (Nc, Nc) Ci^T Ci: the error cost's curvature is kron(CtC, J^T J)
    c_sum: Array          # (Nc,) column sums of Ci: its linear term is kron(c_sum, J^T e_0)


_STRUCTURES: weakref.WeakKeyDictionary[VpcParams, _RcmStructure] = weakref.WeakKeyDictionary()
# Row directions over [e_x, e_y, d] (M + 2, 3): the polygon's normals, then +d and -d.
_N_EXT = np.zeros((RCM_SIDES + 2, 3))
_N_EXT[:RCM_SIDES, :2] = RCM_NORMALS
_N_EXT[RCM_SIDES, 2] = 1.0
_N_EXT[RCM_SIDES + 1, 2] = -1.0


def _structure(p: VpcParams, C: Array) -> _RcmStructure:
    st = _STRUCTURES.get(p)
    if st is None:
        assert p.rcm is not None
        steps = rcm_steps(p.Np, p.Nc)
        rows = steps.shape[0] * (RCM_SIDES + 2)
        A = np.zeros((rows, p.nx))
        A[:, -1] = -1.0
        b = np.empty(RCM_SIDES + 2)
        b[:RCM_SIDES] = p.rcm.tolerance_mm * RCM_APOTHEM
        b[RCM_SIDES] = p.rcm.insertion_max_mm
        b[RCM_SIDES + 1] = -p.rcm.insertion_min_mm
        Ci = p.dt_s * C[steps - 1]
        st = _RcmStructure(steps, Ci, A, np.full(rows, -np.inf), b, Ci.T @ Ci, Ci.sum(axis=0))
        _STRUCTURES[p] = st
    return st


def rcm_rows(p: VpcParams, x: VpcInputs, C: Array) -> Rows:
    """RCM rows ``(A, l, u)`` over ``x``; ``C`` the move-blocking counts (Np, Nc)."""
    rp, lin = p.rcm, x.rcm
    if rp is None or lin is None:
        raise ValueError("rcm_rows needs VpcParams.rcm and VpcInputs.rcm")
    st = _structure(p, C)
    # Per joint displacement (M + 2, n): normals . J_e, then +J_d and -J_d.
    G = _N_EXT @ np.vstack([lin.J_mm, lin.Jd_mm[None, :]])
    b0 = st.b_const - _N_EXT @ np.append(lin.e0_mm, lin.d0_mm)
    S, per = st.Ci.shape[0], RCM_SIDES + 2
    A = st.A_tmpl.copy()
    A[:, : p.nu] = (st.Ci[:, None, :, None] * G[None, :, None, :]).reshape(S * per, p.nu)
    return A, st.lo, np.tile(b0, S)


def rcm_cost_factors(rp: RcmParams, lin: RcmLinearization) -> tuple[Array, Array]:
    """``(H (n, n), g (n,))`` of the RCM costs per joint displacement: the cost over ``U`` is
    ``P = 2 kron(Ci^T Ci, H)``, ``c = 2 kron(sum_i Ci[i], g)`` (:func:`rcm_cost`).

    ``H = w J^T J + w_d Jd Jd^T``, ``g = w J^T e0 + w_d (d0 - d_ref) Jd``.
    """
    J = lin.J_mm
    H = rp.weight * (J.T @ J)
    g = rp.weight * (J.T @ lin.e0_mm)
    if rp.insertion_weight > 0.0:
        # w_d sum_i (d_i - d_ref)^2 with d_i = d0 + Jd dq_i: the same structure with J = Jd.
        if not np.isfinite(lin.d_ref_mm):
            raise ValueError("insertion_weight needs RcmLinearization.d_ref_mm")
        Jd = lin.Jd_mm
        H += rp.insertion_weight * np.outer(Jd, Jd)
        g += rp.insertion_weight * (lin.d0_mm - lin.d_ref_mm) * Jd
    return H, g


def rcm_cost(p: VpcParams, x: VpcInputs, C: Array) -> tuple[Array, Array]:
    """``(P, c)`` over ``U`` of ``w sum_i |e_i|^2 + w_d sum_i (d_i - d_ref)^2`` at the rows'
    steps [w, w_d in 1/mm^2].

    Without it the lateral error drifts to the tolerance and stays there (the rows are inactive
    inside): execution error then pushes it past. The cost pulls the plan back to the port.
    """
    rp, lin = p.rcm, x.rcm
    assert rp is not None and lin is not None
    st = _structure(p, C)
    # E_i = e0 + M_i U with M = kron(Ci, J) stacked over the rows' steps: M^T M = kron(Ci^T Ci,
    # J^T J) and M^T [e0; ...; e0] = kron(sum_i Ci[i], J^T e0), without forming M (2 S x nu).
    JtJ, Je = rcm_cost_factors(rp, lin)
    P = (st.CtC[:, None, :, None] * JtJ[None, :, None, :]).reshape(p.nu, p.nu)
    c = (st.c_sum[:, None] * Je[None, :]).reshape(p.nu)
    return 2.0 * P, 2.0 * c


def rcm_predicted(lin_e0: Array, lin_J: Array, dq: Array) -> Array:
    """Linearized lateral error ``e_0 + J dq`` (2,) [mm] of a joint displacement ``dq`` (n,)."""
    return np.asarray(lin_e0 + lin_J @ dq, dtype=float)


__all__ = ["RCM_NORMALS", "RCM_SIDES", "rcm_cost", "rcm_cost_factors", "rcm_predicted", "rcm_rows", "rcm_steps"]
