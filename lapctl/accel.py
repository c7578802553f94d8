"""Compiled kernels of the cycle (numba).

Each kernel here is a loop version of a numpy expression elsewhere (named in its docstring);
the numpy code stays the reference and the path taken without numba, and the tests compare the
two (``tests/accel``). Kept only where it was measured to pay (docs/performance.md).

Nothing is compiled, and numba is not imported, until :func:`warm` or the first
:func:`enabled` (the controller calls :func:`warm` at construction, never inside the loop): a
process that never reaches a kernel (``lapctl ctl``, ``config check``) pays neither numba's
import nor its memory. :func:`warm` compiles each kernel, or loads it from numba's disk cache
(``cache=True``: ``NUMBA_CACHE_DIR`` when set, as the systemd unit does, else ``__pycache__``
beside this file, else numba's per-user cache directory; with none writable they are compiled
in memory, with a warning), and from then on the callers take the kernels.

``LAPCTL_NUMBA=0`` in the environment, or :func:`set_enabled` (False), selects the numpy path.
"""

from __future__ import annotations

import importlib.util
import logging
import math
import os
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
F = TypeVar("F", bound=Callable[..., Any])

_OFF = os.environ.get("LAPCTL_NUMBA", "1").strip().lower() in ("0", "false", "no")
#: numba is installed and not switched off by ``LAPCTL_NUMBA=0``.
AVAILABLE = not _OFF and importlib.util.find_spec("numba") is not None

_KERNELS: list[str] = []  # in definition order: a kernel that calls another comes after it
_compiled = False
_log = logging.getLogger("lapctl.accel")
#: The kernels compiled without the disk cache (no writable cache directory).
_uncached: list[str] = []
_want = True  # set_enabled's choice
_enabled = False  # _want and _compiled (a plain global: read every call)


def enabled() -> bool:
    """True when the compiled kernels are in use: numba installed and not switched off. The
    first call compiles them (:func:`warm`), so every kernel-eligible call of a process takes
    the same path whatever ran before (the evaluation's results do not depend on the order)."""
    if _enabled:
        return True
    if _want and AVAILABLE and not _compiled:
        warm()
    return _enabled


def set_enabled(flag: bool) -> bool:
    """Use the compiled kernels (True: compiles them now where numba is installed) or the
    numpy path; returns the previous choice. For measurements and tests that compare both."""
    global _want, _enabled
    old = _want
    _want = bool(flag)
    if _want and AVAILABLE and not _compiled:
        _compile_and_warm()
    _enabled = _want and _compiled
    return old


def _jit(fn: F) -> F:
    """Register ``fn`` as a kernel (compiled by :func:`_compile`)."""
    _KERNELS.append(fn.__name__)
    return fn


def _compile() -> None:
    global _compiled
    import numba

    opts: dict[str, Any] = {"nogil": True, "fastmath": False, "error_model": "numpy"}
    g = globals()
    for name in _KERNELS:
        try:
            g[name] = numba.njit(cache=True, **opts)(g[name])
        except RuntimeError as e:
            # No writable cache directory (site-packages read-only and no writable home, as
            # under the unit's ProtectSystem=strict without NUMBA_CACHE_DIR): compile in
            # memory, in every process, rather than not start.
            if "cannot cache" not in str(e):
                raise
            if not _uncached:
                _log.warning("numba has no writable cache directory (%s): the kernels are "
                             "compiled at every start; set NUMBA_CACHE_DIR", e)
            _uncached.append(name)
            g[name] = numba.njit(cache=False, **opts)(g[name])
    _compiled = True


@_jit
def dh_frames(a: Array, d0: Array, alpha: Array, theta0: Array, prismatic: NDArray[np.bool_],
              standard: bool, q: Array, out: Array) -> None:
    """``DHArm.frames``: ``out`` (n + 1, 4, 4) = base identity, then each link frame in base."""
    n = a.shape[0]
    for r in range(4):
        for c in range(4):
            out[0, r, c] = 1.0 if r == c else 0.0
    T = np.empty((4, 4))
    for i in range(n):
        th = theta0[i] + (0.0 if prismatic[i] else q[i])
        d = d0[i] + (q[i] if prismatic[i] else 0.0)
        ct, st = math.cos(th), math.sin(th)
        ca, sa = math.cos(alpha[i]), math.sin(alpha[i])
        if standard:
            T[0, 0], T[0, 1], T[0, 2], T[0, 3] = ct, -st * ca, st * sa, a[i] * ct
            T[1, 0], T[1, 1], T[1, 2], T[1, 3] = st, ct * ca, -ct * sa, a[i] * st
            T[2, 0], T[2, 1], T[2, 2], T[2, 3] = 0.0, sa, ca, d
        else:
            T[0, 0], T[0, 1], T[0, 2], T[0, 3] = ct, -st, 0.0, a[i]
            T[1, 0], T[1, 1], T[1, 2], T[1, 3] = st * ca, ct * ca, -sa, -sa * d
            T[2, 0], T[2, 1], T[2, 2], T[2, 3] = st * sa, ct * sa, ca, ca * d
        for c in range(4):  # rows 0-2 of F_i @ T; row 3 stays [0 0 0 1]
            for r in range(3):
                out[i + 1, r, c] = (out[i, r, 0] * T[0, c] + out[i, r, 1] * T[1, c]
                                    + out[i, r, 2] * T[2, c]
                                    + (out[i, r, 3] if c == 3 else 0.0))
        out[i + 1, 3, 0] = 0.0
        out[i + 1, 3, 1] = 0.0
        out[i + 1, 3, 2] = 0.0
        out[i + 1, 3, 3] = 1.0


@_jit
def dh_jacobian(frames: Array, p: Array, prismatic: NDArray[np.bool_], standard: bool,
                out: Array) -> None:
    """``DHArm._jacobian_from_frames``: ``out`` (6, n), twist ``[v; w]`` of point ``p`` (3,)."""
    n = prismatic.shape[0]
    for i in range(n):
        k = i if standard else i + 1
        z0, z1, z2 = frames[k, 0, 2], frames[k, 1, 2], frames[k, 2, 2]
        if prismatic[i]:
            out[0, i], out[1, i], out[2, i] = z0, z1, z2
            out[3, i] = out[4, i] = out[5, i] = 0.0
        else:
            r0 = p[0] - frames[k, 0, 3]
            r1 = p[1] - frames[k, 1, 3]
            r2 = p[2] - frames[k, 2, 3]
            out[0, i] = z1 * r2 - z2 * r1
            out[1, i] = z2 * r0 - z0 * r2
            out[2, i] = z0 * r1 - z1 * r0
            out[3, i], out[4, i], out[5, i] = z0, z1, z2


@_jit
def _gp_point(zs: Array, j: int, inv_ls: Array, lin: NDArray[np.int64], inv_u0: Array,
              Zsc: Array, Zlin: Array, sf2: float, alpha: Array, chol: Array,
              mean_cols: NDArray[np.int64], a: Array, al: Array, k: Array,
              mean: Array, var: Array) -> float:
    """Posterior at row ``j`` of ``zs`` into ``mean[j]``, ``var[j]``; returns the prior
    variance there. ``a``, ``al``, ``k``: scratch (D,), (L,), (n,)."""
    D = zs.shape[1]
    n = Zsc.shape[0]
    L = lin.shape[0]
    for c in range(D):
        a[c] = zs[j, c] * inv_ls[c]
    prior = sf2
    if L:
        s = 0.0
        for c in range(L):
            al[c] = zs[j, lin[c]] * inv_u0[c]
            s += al[c] * al[c]
        prior = sf2 * s
    m0 = 0.0
    m1 = 0.0
    for i in range(n):
        sq = 0.0
        for c in range(D):
            dd = a[c] - Zsc[i, c]
            sq += dd * dd
        ki = sf2 * math.exp(-0.5 * sq)
        if L:
            dot = 0.0
            for c in range(L):
                dot += al[c] * Zlin[i, c]
            ki *= dot
        k[i] = ki
        m0 += ki * alpha[i, 0]
        m1 += ki * alpha[i, 1]
    if mean_cols.shape[0]:
        m0 -= zs[j, mean_cols[0]]
        m1 -= zs[j, mean_cols[1]]
    mean[j, 0] = m0
    mean[j, 1] = m1
    # v = L^-1 k by forward substitution; var = prior - |v|^2, clipped at 0.
    vv = 0.0
    for i in range(n):
        s = k[i]
        for c in range(i):
            s -= chol[i, c] * k[c]
        k[i] = s / chol[i, i]
        vv += k[i] * k[i]
    var[j] = max(prior - vv, 0.0)
    return prior


@_jit
def gp_predict(zs: Array, inv_ls: Array, lin: NDArray[np.int64], inv_u0: Array,
               Zsc: Array, Zlin: Array, sf2: float, alpha: Array, chol: Array,
               mean_cols: NDArray[np.int64], mean: Array, var: Array) -> None:
    """``ResidualGP.predict`` with data (EQgp): ``mean`` (m, 2) and ``var`` (m,) at ``zs``
    (m, D) from the scaled data ``Zsc`` (n, D), ``Zlin`` (n, L), ``alpha`` (n, 2) and the
    lower Cholesky factor ``chol`` (n, n) of Lambda (its upper triangle is not read).
    ``lin`` empty: the plain SE kernel; ``mean_cols`` empty: zero prior mean."""
    a = np.empty(zs.shape[1])
    al = np.empty(lin.shape[0])
    k = np.empty(Zsc.shape[0])
    for j in range(zs.shape[0]):
        _gp_point(zs, j, inv_ls, lin, inv_u0, Zsc, Zlin, sf2, alpha, chol, mean_cols, a, al, k,
                  mean, var)


@_jit
def gp_horizon(zs: Array, inv_ls: Array, lin: NDArray[np.int64], inv_u0: Array,
               Zsc: Array, Zlin: Array, sf2: float, alpha: Array, chol: Array,
               mean_cols: NDArray[np.int64], nominal: Array, realized: Array, max_ratio: float,
               min_confidence: float, Sigma0: Array, dt_s: float, sigma_w2: float,
               mean: Array, var: Array, sigma: Array) -> None:
    """``lapctl.gp.horizon.gp_horizon`` with data in one pass: the posterior (``gp_predict``),
    ``bounded_mean`` (gate on ``1 - var / prior < min_confidence`` to the prior mean, cap at
    ``max_ratio`` times the larger of ``|nominal|`` and ``|realized|``; ``realized`` (0, 2)
    when there is none) into ``mean``, and ``propagate_sigma_s`` into ``sigma`` (m + 1,)."""
    m = zs.shape[0]
    a = np.empty(zs.shape[1])
    al = np.empty(lin.shape[0])
    k = np.empty(Zsc.shape[0])
    use_real = realized.shape[0] > 0
    for j in range(m):
        prior = _gp_point(zs, j, inv_ls, lin, inv_u0, Zsc, Zlin, sf2, alpha, chol, mean_cols,
                          a, al, k, mean, var)
        if (1.0 - var[j] / max(prior, 1e-300)) < min_confidence:
            if mean_cols.shape[0]:
                mean[j, 0] = -zs[j, mean_cols[0]]
                mean[j, 1] = -zs[j, mean_cols[1]]
            else:
                mean[j, 0] = 0.0
                mean[j, 1] = 0.0
        ref = math.sqrt(nominal[j, 0] * nominal[j, 0] + nominal[j, 1] * nominal[j, 1])
        if use_real:
            rr = math.sqrt(realized[j, 0] * realized[j, 0] + realized[j, 1] * realized[j, 1])
            ref = max(ref, rr)
        ref *= max_ratio
        norm = math.sqrt(mean[j, 0] * mean[j, 0] + mean[j, 1] * mean[j, 1])
        if norm > ref:
            f = ref / max(norm, 1e-300)
            mean[j, 0] *= f
            mean[j, 1] *= f
    a0, d0, b0 = Sigma0[0, 0], Sigma0[1, 1], Sigma0[0, 1]
    lmax0 = 0.5 * (a0 + d0) + math.hypot(0.5 * (a0 - d0), b0)
    base = max(lmax0, 0.0)
    b2 = dt_s * dt_s
    sigma[0] = math.sqrt(0.0 * b2 + base)
    acc = 0.0
    for j in range(m):
        acc += var[j] + sigma_w2
        sigma[j + 1] = math.sqrt(acc * b2 + base)


@_jit
def qp_build(
    # layout and parameters
    n: int, mj: int, mf: int, cbf0: int, ch0: int, rcm0: int, center: bool, use_gp: bool,
    scale: bool, dt_s: float, q_weight: float, r_comfort: float, k_cbf: float, beta: float,
    rho_min: float, r_fov: float, kappa_s: float, dtC: Array, P_const: Array, c_const: Array,
    q_min: Array, q_max: Array, d_acc: Array, inv_fixed: Array, tmpl: Array,
    # inputs of the cycle
    s0: Array, J: Array, drift: Array, mu: Array, sigma: Array, s_bar: Array, q0: Array,
    u_prev: Array, d0: Array,
    # RCM (rcm0 < 0: none): H (n, n), g (n,) of the cost (empty: none), Ci (S, Nc), CtC,
    # c_sum, b_const (M + 2,), N_ext (M + 2, 3), J_mm (2, n), Jd_mm (n,), e0_mm (2,), d0_mm
    H: Array, g: Array, Ci: Array, CtC: Array, c_sum: Array, b_const: Array, N_ext: Array,
    J_mm: Array, Jd_mm: Array, e0_mm: Array, d0_mm: float,
    # outputs
    P: Array, c: Array, A: Array, lo: Array, hi: Array, S0: Array, Gamma: Array, norms: Array,
) -> None:
    """``lapctl.vpc.lean.QpBuilder.build`` for comfort / center tracking with the linearized
    circle CBF (``cbf0 < 0``: none), the chance rows (``ch0 < 0``: none) and the RCM rows
    (``rcm0 < 0``: none), in loops: the same QP to rounding (``tests/vpc/test_lean.py``). No
    joint-limit braking (the builder takes its numpy path inside that zone)."""
    Np, Nc = dtC.shape
    nu = Nc * n
    nx = P.shape[0]
    m = A.shape[0]
    # S0 = s0 + dt (i drift + cumsum mu) (predict_free).
    a0 = 0.0
    a1 = 0.0
    for i in range(Np):
        if use_gp:
            a0 += mu[i, 0]
            a1 += mu[i, 1]
        S0[i, 0] = (a0 + (i + 1.0) * drift[0]) * dt_s + s0[0]
        S0[i, 1] = (a1 + (i + 1.0) * drift[1]) * dt_s + s0[1]
    # Gamma[2 i + r, j n + k] = dt C[i, j] J[r, k] (EQpred).
    for i in range(Np):
        for r in range(2):
            for j in range(Nc):
                cij = dtC[i, j]
                for kk in range(n):
                    Gamma[2 * i + r, j * n + kk] = cij * J[r, kk]
    # Cost: constant part, the tracking term (comfort disk or centre), the RCM error.
    for a in range(nx):
        c[a] = c_const[a]
        for b in range(nx):
            P[a, b] = P_const[a, b]
    w2 = np.empty(2 * Np)
    e0 = np.empty(2 * Np)
    for i in range(Np):
        sb0, sb1 = s_bar[i + 1, 0], s_bar[i + 1, 1]
        if center:
            w = 1.0
            e0[2 * i], e0[2 * i + 1] = S0[i, 0], S0[i, 1]
        else:
            nrm = math.sqrt(sb0 * sb0 + sb1 * sb1)
            w = 1.0 if nrm > r_comfort else 0.0
            sc = r_comfort / max(nrm, 1e-12) if w > 0.0 else 1.0
            e0[2 * i] = S0[i, 0] - sb0 * sc
            e0[2 * i + 1] = S0[i, 1] - sb1 * sc
        w2[2 * i] = w * q_weight
        w2[2 * i + 1] = w * q_weight
    for a in range(nu):
        acc_c = 0.0
        for r in range(2 * Np):
            acc_c += Gamma[r, a] * w2[r] * e0[r]
        c[a] += 2.0 * acc_c
        for b in range(a, nu):
            acc = 0.0
            for r in range(2 * Np):
                acc += Gamma[r, a] * (Gamma[r, b] * w2[r])
            P[a, b] += 2.0 * acc
            if b != a:
                P[b, a] += 2.0 * acc
    if rcm0 >= 0 and H.shape[0] > 0:
        for j in range(Nc):
            for a in range(n):
                c[j * n + a] += c_sum[j] * (2.0 * g[a])
                for l in range(Nc):
                    cjl = CtC[j, l]
                    for b in range(n):
                        P[j * n + a, l * n + b] += cjl * (2.0 * H[a, b])
    # Rows: bounds of the constant rows, then the variable blocks from the template.
    for i in range(Np):
        for kk in range(n):
            lo[i * n + kk] = q_min[kk] - q0[kk]
            hi[i * n + kk] = q_max[kk] - q0[kk]
    for kk in range(n):
        lo[mj + kk] = u_prev[kk] - d0[kk]
        hi[mj + kk] = u_prev[kk] + d0[kk]
    for i in range(Nc - 1):
        for kk in range(n):
            lo[mj + n + i * n + kk] = -d_acc[kk]
            hi[mj + n + i * n + kk] = d_acc[kk]
    for r in range(mf, m):
        lo[r] = -np.inf
        for a in range(nx):
            A[r, a] = tmpl[r - mf, a]
    if cbf0 >= 0:
        g_prev = s0[0] * s0[0] + s0[1] * s0[1]
        r_prev = r_fov
        if use_gp:
            r_prev = max(r_fov - beta * sigma[0], rho_min * r_fov)
        for i in range(Np):
            sb0, sb1 = s_bar[i + 1, 0], s_bar[i + 1, 1]
            row = cbf0 + i
            for j in range(Nc):
                c2 = 2.0 * dtC[i, j]
                cp = 2.0 * dtC[i - 1, j] if i > 0 else 0.0
                for kk in range(n):
                    lin_i = c2 * (sb0 * J[0, kk] + sb1 * J[1, kk])
                    if i > 0:
                        sp0, sp1 = s_bar[i, 0], s_bar[i, 1]
                        lin_p = cp * (sp0 * J[0, kk] + sp1 * J[1, kk])
                        A[row, j * n + kk] = lin_i - k_cbf * lin_p
                    else:
                        A[row, j * n + kk] = lin_i
            const = 2.0 * (sb0 * S0[i, 0] + sb1 * S0[i, 1]) - (sb0 * sb0 + sb1 * sb1)
            rho = r_fov
            if use_gp:
                rho = max(r_fov - beta * sigma[i + 1], rho_min * r_fov)
            hi[row] = rho * rho - k_cbf * (r_prev * r_prev) - const + k_cbf * g_prev
            g_prev = const
            r_prev = rho
    if ch0 >= 0:
        for i in range(Np):
            sb0, sb1 = s_bar[i + 1, 0], s_bar[i + 1, 1]
            nrm = math.sqrt(sb0 * sb0 + sb1 * sb1)
            den = max(nrm, 1e-12)
            n0, n1 = sb0 / den, sb1 / den
            row = ch0 + i
            for j in range(Nc):
                cij = dtC[i, j]
                for kk in range(n):
                    A[row, j * n + kk] = cij * (n0 * J[0, kk] + n1 * J[1, kk])
            b = r_fov - kappa_s * sigma[i + 1] - (n0 * S0[i, 0] + n1 * S0[i, 1])
            hi[row] = b if nrm > 1e-6 else np.inf
    if rcm0 >= 0:
        per = N_ext.shape[0]
        G = np.empty((per, n))
        b0 = np.empty(per)
        for r in range(per):
            for kk in range(n):
                G[r, kk] = (N_ext[r, 0] * J_mm[0, kk] + N_ext[r, 1] * J_mm[1, kk]
                            + N_ext[r, 2] * Jd_mm[kk])
            b0[r] = b_const[r] - (N_ext[r, 0] * e0_mm[0] + N_ext[r, 1] * e0_mm[1]
                                  + N_ext[r, 2] * d0_mm)
        for sidx in range(Ci.shape[0]):
            for r in range(per):
                row = rcm0 + sidx * per + r
                for j in range(Nc):
                    cij = Ci[sidx, j]
                    for kk in range(n):
                        A[row, j * n + kk] = cij * G[r, kk]
                hi[row] = b0[r]
    if scale:
        dmax = P[0, 0]
        for a in range(1, nu):
            dmax = max(dmax, P[a, a])
        s_cost = 1.0 / max(dmax, 1e-12)
        for a in range(nx):
            c[a] *= s_cost
            for b in range(nx):
                P[a, b] *= s_cost
        for r in range(mf, m):
            ss = 0.0
            for a in range(nx):
                ss += A[r, a] * A[r, a]
            nb = math.sqrt(ss)
            if nb < 1e-12:
                nb = 1.0
            norms[r] = nb
            inv = 1.0 / nb
            for a in range(nx):
                A[r, a] *= inv
            lo[r] *= inv
            hi[r] *= inv
        for r in range(mf):
            lo[r] *= inv_fixed[r]
            hi[r] *= inv_fixed[r]


def warm() -> None:
    """Compile (or load from the disk cache) every kernel, once per process, unless switched
    off; then :func:`enabled` is True. A no-op without numba or with ``LAPCTL_NUMBA=0``."""
    global _enabled
    if _want and AVAILABLE and not _compiled:
        _compile_and_warm()
    _enabled = _want and _compiled


def _compile_and_warm() -> None:
    """Compile every kernel and call it once with the argument types of the cycle (C-ordered
    writeable float64 arrays, Python ints, bools and floats; a call with other types would
    compile again, which tests/accel guards against)."""
    _compile()
    F4 = np.empty((3, 4, 4))
    pr = np.zeros(2, dtype=np.bool_)
    z2 = np.zeros(2)
    dh_frames(z2, z2, z2, z2, pr, True, z2, F4)
    dh_jacobian(F4, np.zeros(3), pr, True, np.empty((6, 2)))
    idx = np.zeros(1, dtype=np.int64)
    none = np.zeros(0, dtype=np.int64)
    chol = np.eye(2)
    alpha = np.zeros((2, 2))
    for lin in (idx, none):
        args = (np.zeros((1, 2)), np.ones(2), lin, np.ones(lin.shape[0]), np.zeros((2, 2)),
                np.zeros((2, lin.shape[0])), 1.0, alpha, chol, none)
        gp_predict(*args, np.empty((1, 2)), np.empty(1))
        for real in (np.zeros((1, 2)), np.zeros((0, 2))):
            gp_horizon(*args, np.zeros((1, 2)), real, 0.5, 0.5, np.eye(2), 0.01, 1e-4,
                       np.empty((1, 2)), np.empty(1), np.empty(2))
    # qp_build on a one-joint, one-step problem with only the constant rows (every array
    # C-ordered and writeable: the callers pass them so, lapctl.vpc.lean).
    z = np.zeros
    qp_build(1, 1, 2, -1, -1, -1, False, True, True, 0.01, 1.0, 0.1, 0.9, 1.0, 0.5, 0.3, 1.0,
             z((1, 1)), z((1, 1)), z(1), z(1), z(1), z(1), np.ones(2), z((0, 1)),
             z(2), z((2, 1)), z(2), z((1, 2)), z(2), z((2, 2)), z(1), z(1), z(1),
             z((0, 0)), z(0), z((0, 0)), z((0, 0)), z(0), z(0), z((0, 3)), z((0, 0)), z(0), z(0),
             0.0, z((1, 1)), z(1), z((2, 1)), z(2), z(2), z((1, 2)), z((2, 1)), z(2))


def carr(a: Any) -> Array:
    """``a`` as a writeable C-ordered float64 array (itself when it is one): the one layout the
    kernels are compiled for."""
    if (type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous
            and a.flags.writeable):
        return a
    return np.array(a, dtype=np.float64, order="C")


__all__ = ["AVAILABLE", "carr", "dh_frames", "dh_jacobian", "enabled", "gp_horizon", "gp_predict",
           "qp_build", "set_enabled", "warm"]
