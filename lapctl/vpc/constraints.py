"""Constraint pieces of the VPC QP. Each returns ``(A, l, u)`` rows over ``x = [U; eps]``.

Rows whose bound is infinite are kept (so the row count is the same every cycle and solver
workspaces can be updated in place); solvers ignore them.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from lapctl.vpc.problem import VpcInputs, VpcParams

Array = NDArray[np.float64]
Rows = tuple[Array, Array, Array]
INF = np.inf


def acceleration_rows(p: VpcParams, x: VpcInputs) -> Rows:
    """``|u_0 - u_prev| <= qdd_max loop_dt`` and ``|u_{k+1} - u_k| <= qdd_max dt``.

    :func:`lapctl.vpc.build.structure` caches this matrix (and the joint-limit rows, ``A_q`` of
    :func:`lapctl.vpc.prediction.joint_map`) per parameters and fills only the bounds per cycle.
    """
    n, Nc = p.n, p.Nc
    A = np.zeros((n * Nc, p.nx))
    lo = np.empty(n * Nc)
    hi = np.empty(n * Nc)
    A[:n, :n] = np.eye(n)
    d0 = p.qdd_max_rad_s2 * p.loop_dt_s
    lo[:n], hi[:n] = x.u_prev - d0, x.u_prev + d0
    for k in range(1, Nc):
        A[k * n : (k + 1) * n, k * n : (k + 1) * n] = np.eye(n)
        A[k * n : (k + 1) * n, (k - 1) * n : k * n] = -np.eye(n)
        d = p.qdd_max_rad_s2 * p.dt_s
        lo[k * n : (k + 1) * n], hi[k * n : (k + 1) * n] = -d, d
    return A, lo, hi


#: Share of ``qdd_max`` the first input may count on to brake before a joint limit
#: (:func:`brake_joint_limits`); the rest absorbs the arm's lag behind the command.
BRAKE_SHARE = 0.5


def input_radius(p: VpcParams) -> Array:
    """``r_u`` (n,): the input box's half-width per joint (EQcc_input; ``qd_max`` without the
    chance tightening)."""
    r_u = p.qd_max_rad_s.copy()
    if p.preset.chance:
        r_u = np.maximum(r_u - p.kappa_u * p.sigma_u_rad_s, 0.1 * r_u)
    return r_u


def brake_joint_limits(p: VpcParams, x: VpcInputs, C: Array, r_u: Array, lo_q: Array,
                       hi_q: Array, lo_a: Array, hi_a: Array) -> bool:
    """Near a joint limit, make the joint rows recursively feasible (in place; True if changed).

    The horizon (``Np dt``, 0.1 s by default) is shorter than a slow joint's stopping time
    (the dVRK ECM's insertion: 0.06 m/s at 0.06 m/s^2 stops in 1 s, 30 mm): a plan could reach
    the limit at the horizon's end still moving, and the next cycle's QP had no solution (the
    ECM faulted on 10 solver failures in a row). Two bound changes, only for joints within
    ``r_u^2 / (2 BRAKE_SHARE qdd_max)`` of a limit:

    1. ``u_0`` toward a limit at most ``sqrt(2 BRAKE_SHARE qdd_max d)``, ``d`` the distance to
       it (``lo_a``/``hi_a`` (n,), the bounds of ``u_0``; never emptier than braking at
       ``qdd_max``);
    2. where the joint rows (``lo_q``/``hi_q`` (Np, n), joint displacement bounds) cannot be
       met whatever the inputs (the arm already past the limit with its margin, or too fast),
       they become what braking as hard as the acceleration rows allow reaches: the plan then
       brakes at the limit instead of the QP failing.

    ``C`` (Np, Nc) the move-blocking map (``dq_i = dt C[i] U``); ``r_u`` the input box.
    """
    a = p.qdd_max_rad_s2
    d_lo = x.q0 - p.q_min_rad
    d_hi = p.q_max_rad - x.q0
    zone = r_u * r_u / (2.0 * BRAKE_SHARE * a)
    if not (np.any(d_lo < zone) or np.any(d_hi < zone)):
        return False
    ab2 = 2.0 * BRAKE_SHARE * a
    v_hi = np.sqrt(ab2 * np.maximum(d_hi, 0.0))
    v_lo = -np.sqrt(ab2 * np.maximum(d_lo, 0.0))
    lo0, hi0 = lo_a.copy(), hi_a.copy()
    hi_a[:] = np.maximum(np.minimum(hi0, v_hi), lo0)
    lo_a[:] = np.minimum(np.maximum(lo0, v_lo), hi0)
    # The extreme reachable inputs: from u_0's bound, +-qdd_max dt a step, within the box.
    steps = np.arange(C.shape[1], dtype=float)[:, None] * (a * p.dt_s)[None, :]
    u_max = np.minimum(r_u[None, :], hi_a[None, :] + steps)
    u_min = np.maximum(-r_u[None, :], lo_a[None, :] - steps)
    np.minimum(lo_q, p.dt_s * (C @ u_max), out=lo_q)
    np.maximum(hi_q, p.dt_s * (C @ u_min), out=hi_q)
    return True


def shrunk_radius(p: VpcParams, sigma: Array) -> Array:
    """``rho_i = r - beta sigma_i`` (EQhs), never below ``rho_min_fraction r``; shape (Np + 1,)."""
    return np.maximum(p.r_fov - p.beta * sigma, p.rho_min_fraction * p.r_fov)


def cbf_rows_linearized(p: VpcParams, x: VpcInputs, S0: Array, Gamma: Array, rho: Array) -> Rows:
    """Discrete CBF ``h_{i+1}(s_{i+1}) - (1 - alpha) h_i(s_i) >= -eps_i``, i = 0..Np-1.

    ``h_i(s) = rho_i^2 - |s|^2`` (EQhs; EQ114 when rho = r) with ``|s|^2`` linearized about
    ``s_bar_i`` for i >= 1 (h_0 is exact: s_0 is known). Written as ``a^T x <= b``.
    """
    Np, nu = p.Np, p.nu
    A_u, b = _cbf_linearized_core(p, x.s0, x.s_bar, S0, Gamma, rho)
    A = np.zeros((Np, p.nx))
    A[:, :nu] = A_u
    A[np.arange(Np), nu + np.arange(Np)] = -1.0
    return A, np.full(Np, -INF), b


def _cbf_linearized_core(
    p: VpcParams, s0: Array, s_bar: Array, S0: Array, Gamma: Array, rho: Array
) -> tuple[Array, Array]:
    """Input part ``A_u`` (Np, nu) and bound ``b`` (Np,) of the linearized discrete CBF of one
    point: ``A_u U <= b + eps`` (see :func:`cbf_rows_linearized`)."""
    Np, nu = p.Np, p.nu
    k = 1.0 - p.alpha
    sb = s_bar  # (Np + 1, 2)
    G3 = Gamma.reshape(Np, 2, nu)
    # g_i(s) = 2 sb_i . s - |sb_i|^2 ; its input part for i = 1..Np:
    lin = 2.0 * np.einsum("ij,ijk->ik", sb[1:], G3)  # (Np, nu)
    const = 2.0 * np.einsum("ij,ij->i", sb[1:], S0) - np.einsum("ij,ij->i", sb[1:], sb[1:])
    A_u = lin.copy()
    A_u[1:] -= k * lin[:-1]
    g_prev = np.empty(Np)
    g_prev[0] = float(s0 @ s0)
    g_prev[1:] = const[:-1]
    b = rho[1:] ** 2 - k * rho[:-1] ** 2 - const + k * g_prev
    return A_u, b


def tip_cbf_rows(p: VpcParams, x: VpcInputs, C: Array) -> Rows:
    """Per-tip FoV barriers: for every tip slot, the linearized CBF (EQ114 / EQcbc_sigma with the
    tip's own ``rho_i = r - beta sigma_i``) on the tip's predicted image point,
    ``h_{i+1}(s_{i+1}) - (1 - alpha) h_i(s_i) >= -eps_tip``, i = 0..Np-1.

    Each slot has ONE slack of its own, ``x[nu + Np + slot]`` (weighted by ``tip_rho1``,
    ``tip_rho2``). ``C`` is the move-blocking count matrix. Rows of an inactive slot (no track,
    or given up by the priority rule) keep their place with an infinite bound: ``p.n_tips Np``
    rows every cycle.
    """
    from lapctl.vpc.prediction import input_map, predict_free

    Np, nu = p.Np, p.nu
    m = p.n_tips * Np
    A = np.zeros((m, p.nx))
    b = np.full(m, INF)
    for slot, tip in enumerate(x.tips[: p.n_tips]):
        rows = slice(slot * Np, (slot + 1) * Np)
        A[rows, nu + Np + slot] = -1.0
        if not tip.active:
            continue
        mu = x.mu if p.preset.gp else np.zeros_like(x.mu)
        S0 = predict_free(tip.s0, tip.drift, mu, p.dt_s)
        Gamma = input_map(C, tip.J, p.dt_s)
        rho = shrunk_radius(p, tip.sigma) if p.preset.gp else np.full(Np + 1, p.r_fov)
        rho = np.maximum(rho - p.tip_margin, p.rho_min_fraction * p.r_fov)
        A_u, b_t = _cbf_linearized_core(p, tip.s0, tip.s_bar, S0, Gamma, rho)
        A[rows, :nu] = A_u
        b[rows] = b_t
    return A, np.full(m, -INF), b


def polygon_normals(sides: int) -> Array:
    """Unit outward normals (sides, 2) of a regular polygon inscribed in the unit circle."""
    ang = (np.arange(sides) + 0.5) * 2.0 * np.pi / sides
    return np.stack([np.cos(ang), np.sin(ang)], axis=1)


def cbf_rows_polygon(p: VpcParams, x: VpcInputs, S0: Array, Gamma: Array, rho: Array) -> Rows:
    """CBF on an inscribed polygon: per facet ``h_m(s) = rho cos(pi/M) - n_m . s`` (exact, linear).

    Only the ``polygon_facets_per_step`` facets nearest the direction of ``s_bar_{i+1}`` enter,
    so the row count stays ``F Np``. Conservative: the polygon lies inside the disk.
    """
    Np, nu, F = p.Np, p.nu, p.polygon_facets_per_step
    M = p.polygon_sides
    normals = polygon_normals(M)
    apothem = np.cos(np.pi / M)
    k = 1.0 - p.alpha
    G3 = Gamma.reshape(Np, 2, nu)
    ang = np.arctan2(x.s_bar[1:, 1], x.s_bar[1:, 0])
    centre = np.floor(np.mod(ang, 2.0 * np.pi) / (2.0 * np.pi / M)).astype(int)
    A = np.zeros((F * Np, p.nx))
    b = np.empty(F * Np)
    offsets = np.arange(F) - F // 2
    row = 0
    for i in range(Np):
        for off in offsets:
            nm = normals[(centre[i] + off) % M]
            # h(s_{i+1}) - k h(s_i) >= -eps_i  <=>  n.s_{i+1} - k n.s_i - eps_i <= rho_{i+1} c - k rho_i c
            A[row, :nu] = nm @ G3[i]
            s_i_const = x.s0 if i == 0 else S0[i - 1]
            rhs = apothem * (rho[i + 1] - k * rho[i]) - nm @ S0[i] + k * (nm @ s_i_const)
            if i > 0:
                A[row, :nu] -= k * (nm @ G3[i - 1])
            A[row, nu + i] = -1.0
            b[row] = rhs
            row += 1
    return A, np.full(F * Np, -INF), b


def chance_rows(p: VpcParams, x: VpcInputs, S0: Array, Gamma: Array) -> Rows:
    """State chance constraint ``|s_i| + kappa_s sigma_i <= r + eps_{i-1}`` (EQcc_state), i = 1..Np.

    Linearized as the half-plane along the radial direction of ``s_bar_i``.
    """
    Np, nu = p.Np, p.nu
    sb = x.s_bar[1:]
    norm = np.linalg.norm(sb, axis=1)
    nrm = sb / np.maximum(norm, 1e-12)[:, None]
    G3 = Gamma.reshape(Np, 2, nu)
    A = np.zeros((Np, p.nx))
    A[:, :nu] = np.einsum("ij,ijk->ik", nrm, G3)
    A[np.arange(Np), nu + np.arange(Np)] = -1.0
    b = p.r_fov - p.kappa_s * x.sigma[1:] - np.einsum("ij,ij->i", nrm, S0)
    # Near the centre the direction is undefined and the constraint far from active.
    b = np.where(norm > 1e-6, b, INF)
    return A, np.full(Np, -INF), b


def input_bounds(p: VpcParams) -> tuple[Array, Array]:
    """Box bounds on ``x``: ``|u - u_c| <= r_u - kappa_u sigma_u`` (EQcc_input), ``eps >= 0``.

    ``u_c = 0`` and ``r_u = qd_max`` (symmetric limits); the chance tightening applies only in
    presets with chance constraints. In presets without soft rows no row uses the slacks and
    their positive cost keeps them at zero (equal lower and upper bounds would upset
    interior-point solvers).
    """
    r_u = input_radius(p)
    ub_u = np.tile(r_u, p.Nc)
    n_slack = p.nx - p.nu  # Np FoV slacks, the tip slacks, then the RCM slack when present
    lb = np.concatenate([-ub_u, np.zeros(n_slack)])
    ub = np.concatenate([ub_u, np.full(n_slack, INF)])
    return lb, ub
