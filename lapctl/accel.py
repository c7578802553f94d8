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


# ----------------------------------------------------------------------------- actuator model
# The learned actuator of lapctl.gp.actuator (issue 27): the per-cycle statistics and the lag
# state's filter, the refit, and the prediction / inverse along a horizon. Each is the numpy
# code of ActuatorModel / _DeadBandLag in loops, in the same order of operations where numpy's
# is defined (elementwise, cumsum, sum): the statistics, the refit and the commands are
# bit-equal, the prediction equal to rounding (numpy's matmul and einsum sum in orders of their
# own; tests/accel/test_actuator_kernels.py).


@_jit
def _sign(x: float) -> float:
    """``np.sign`` of a float."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0 if x == 0.0 else x


@_jit
def _npmax(a: float, b: float) -> float:
    """``np.maximum`` of two floats (NaN propagates)."""
    return a if (a >= b or a != a) else b


@_jit
def _npmin(a: float, b: float) -> float:
    """``np.minimum`` of two floats (NaN propagates)."""
    return a if (a <= b or a != a) else b


@_jit
def _pairwise_block(x: Array, lo: int, n: int) -> float:
    """numpy's pairwise summation of ``x[lo:lo + n]`` for ``n <= 128`` (one block: sequential
    below 8, else 8 accumulators)."""
    if n < 8:
        s = 0.0
        for i in range(lo, lo + n):
            s += x[i]
        return s
    r0, r1, r2, r3 = x[lo], x[lo + 1], x[lo + 2], x[lo + 3]
    r4, r5, r6, r7 = x[lo + 4], x[lo + 5], x[lo + 6], x[lo + 7]
    i = 8
    while i < n - (n % 8):
        k = lo + i
        r0 += x[k]
        r1 += x[k + 1]
        r2 += x[k + 2]
        r3 += x[k + 3]
        r4 += x[k + 4]
        r5 += x[k + 5]
        r6 += x[k + 6]
        r7 += x[k + 7]
        i += 8
    s = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        s += x[lo + i]
        i += 1
    return s


@_jit
def _pairwise_0(x: Array, lo: int, n: int) -> float:
    """One block of :func:`_pairwise_sum`; above 128 (beyond its depth) a sequential sum."""
    if n <= 128:
        return _pairwise_block(x, lo, n)
    s = 0.0
    for i in range(lo, lo + n):
        s += x[i]
    return s


@_jit
def _pairwise_1(x: Array, lo: int, n: int) -> float:
    """A level of :func:`_pairwise_sum`."""
    if n <= 128:
        return _pairwise_block(x, lo, n)
    h = n // 2
    h -= h % 8
    return _pairwise_0(x, lo, h) + _pairwise_0(x, lo + h, n - h)


@_jit
def _pairwise_2(x: Array, lo: int, n: int) -> float:
    """A level of :func:`_pairwise_sum`."""
    if n <= 128:
        return _pairwise_block(x, lo, n)
    h = n // 2
    h -= h % 8
    return _pairwise_1(x, lo, h) + _pairwise_1(x, lo + h, n - h)


@_jit
def _pairwise_3(x: Array, lo: int, n: int) -> float:
    """A level of :func:`_pairwise_sum`."""
    if n <= 128:
        return _pairwise_block(x, lo, n)
    h = n // 2
    h -= h % 8
    return _pairwise_2(x, lo, h) + _pairwise_2(x, lo + h, n - h)


@_jit
def _pairwise_sum(x: Array, lo: int, n: int) -> float:
    """``np.sum`` of ``x[lo:lo + n]`` (1-D, contiguous) in numpy's own order, bit-equal up to
    ``n`` of about 2000 (blocks of up to 128, halves at a multiple of 8 above; the levels are
    written out: numba's disk cache does not hold a recursive kernel)."""
    if n <= 128:
        return _pairwise_block(x, lo, n)
    h = n // 2
    h -= h % 8
    return _pairwise_3(x, lo, h) + _pairwise_3(x, lo + h, n - h)


@_jit
def _decay_outer3(O: Array, j: int, k: int, p0: float, p1: float, p2: float,
                  decay: float) -> None:
    """``O[j, k] = O[j, k] * decay + p p^T`` for ``p = (p0, p1, p2)``."""
    O[j, k, 0, 0] = O[j, k, 0, 0] * decay + p0 * p0
    O[j, k, 0, 1] = O[j, k, 0, 1] * decay + p0 * p1
    O[j, k, 0, 2] = O[j, k, 0, 2] * decay + p0 * p2
    O[j, k, 1, 0] = O[j, k, 1, 0] * decay + p1 * p0
    O[j, k, 1, 1] = O[j, k, 1, 1] * decay + p1 * p1
    O[j, k, 1, 2] = O[j, k, 1, 2] * decay + p1 * p2
    O[j, k, 2, 0] = O[j, k, 2, 0] * decay + p2 * p0
    O[j, k, 2, 1] = O[j, k, 2, 1] * decay + p2 * p1
    O[j, k, 2, 2] = O[j, k, 2, 2] * decay + p2 * p2


@_jit
def actuator_update(q: Array, qd: Array, has_qd: bool, u: Array, learn: bool, first: bool,
                    a: Array, gain: Array, c: Array, conf: Array, R: Array, w_var: float,
                    counts: Array, zf: Array, oe: Array, a_grid: Array, zt: Array, oet: Array,
                    decay: float, res: float, n_fine: int, x: Array, P: Array) -> bool:
    """``ActuatorModel._learn``'s statistics (when ``learn``) and ``_filter`` (the lag state
    ``x``, ``P`` (n,) in place; ``first``: from the measurement), bit-equal. False, and
    nothing changed, when ``q``, ``u`` or (``has_qd``) ``qd`` (n,) holds a non-finite value.
    ``counts`` (n, B), ``zf`` (n, B, 2), ``oe`` (n, B, 3, 3), ``zt`` (n, A, 2), ``oet``
    (n, A, 3, 3) for the B bins and the A poles ``a_grid``; ``w_var`` the process noise."""
    n = u.shape[0]
    for j in range(n):
        if not (math.isfinite(q[j]) and math.isfinite(u[j])):
            return False
        if has_qd and not math.isfinite(qd[j]):
            return False
    if learn:
        nb = counts.shape[1]
        na = a_grid.shape[0]
        for j in range(n):
            uj = u[j]
            s = _sign(uj)
            v = abs(uj) / res
            b = n_fine if v >= n_fine else int(v)
            for k in range(nb):
                counts[j, k] *= decay
            counts[j, b] += 1.0
            # Dead band: each bin's lag-filtered commands; their suffix sums are each split's.
            aj = a[j]
            for k in range(nb):
                zf[j, k, 0] *= aj
                zf[j, k, 1] *= aj
            zf[j, b, 0] += (1.0 - aj) * uj
            zf[j, b, 1] += (1.0 - aj) * s
            y = qd[j]
            p0 = 0.0
            p1 = 0.0
            for k in range(nb - 1, -1, -1):
                p0 += zf[j, k, 0]
                p1 += zf[j, k, 1]
                _decay_outer3(oe, j, k, p0, p1, y, decay)
            # Pole: u' and s' at the current dead band through each candidate lag.
            out = 1.0 if abs(uj) > c[j] else 0.0
            f0 = uj * out
            f1 = s * out
            for t in range(na):
                at = a_grid[t]
                zt[j, t, 0] = zt[j, t, 0] * at + (1.0 - at) * f0
                zt[j, t, 1] = zt[j, t, 1] * at + (1.0 - at) * f1
                _decay_outer3(oet, j, t, zt[j, t, 0], zt[j, t, 1], y, decay)
    for j in range(n):
        if first:
            x[j] = qd[j] if has_qd else 0.0
            P[j] = R[j]
            continue
        uj = u[j]
        f = gain[j] * _sign(uj) * _npmax(abs(uj) - c[j], 0.0)
        aj = a[j]
        xp = aj * x[j] + (1.0 - aj) * f
        Pp = aj * aj * P[j] + w_var
        if not has_qd:
            x[j] = xp
            P[j] = Pp
            continue
        K = Pp / (Pp + R[j])
        K = 1.0 - conf[j] * (1.0 - K)
        x[j] = xp + K * (qd[j] - xp)
        P[j] = (1.0 - K) * Pp
    return True


@_jit
def _fit2_row(O: Array, j: int, dg: float, dc: float, out: Array) -> None:
    """``ActuatorModel._fit2`` of every ``O[j, k]`` (K, 3, 3) into ``out[k]`` (6,):
    ``(beta1, beta2, rss, i11, i12, i22)``."""
    for k in range(O.shape[1]):
        o00, o01, o02 = O[j, k, 0, 0], O[j, k, 0, 1], O[j, k, 0, 2]
        o11, o12, o22 = O[j, k, 1, 1], O[j, k, 1, 2], O[j, k, 2, 2]
        g11 = o00 + dg
        g12 = o01
        g22 = o11 + dc
        r1 = o02 + dg
        r2 = o12
        det = g11 * g22 - g12 * g12
        if not abs(det) > 1e-300:
            det = 1e-300
        be1 = (g22 * r1 - g12 * r2) / det
        be2 = (g11 * r2 - g12 * r1) / det
        rss = (o22 - 2.0 * (be1 * o02 + be2 * o12) + be1 * be1 * o00 + be2 * be2 * o11
               + 2.0 * be1 * be2 * o01)
        if not (math.isfinite(rss) and math.isfinite(be1) and math.isfinite(be2)):
            rss = math.inf
        out[k, 0] = be1
        out[k, 1] = be2
        out[k, 2] = rss
        out[k, 3] = g22 / det
        out[k, 4] = -g12 / det
        out[k, 5] = g11 / det


@_jit
def _argmin_col(a: Array, m: int, col: int) -> int:
    """``np.argmin(a[:m, col])``: the first least (no NaN in ``a``)."""
    best = a[0, col]
    k = 0
    for i in range(1, m):
        if a[i, col] < best:
            best = a[i, col]
            k = i
    return k


@_jit
def actuator_refit(oe: Array, oet: Array, counts: Array, a_grid: Array, dg: float, dc: float,
                   res: float, n_fine: int, dead_band_max: float, a_max: float, half: float,
                   max_gain_rel_std: float, a_out: Array, gain_out: Array, c_out: Array,
                   cov_out: Array, conf_out: Array, R_out: Array, noise_out: Array) -> None:
    """``ActuatorModel._refit``, bit-equal: per joint the dead band and gain (best split, then
    the first edge at or above its dead band), the pole (least residual over ``a_grid``,
    refined by the parabola), the (a, g, c) covariance (n, 3, 3), the confidence (``half``:
    half of ``confident_samples``), the filter's ``R`` and the noise variance (n,)."""
    n, nb = counts.shape
    na = a_grid.shape[0]
    fit = np.empty((max(nb, na), 6))
    for j in range(n):
        _fit2_row(oe, j, dg, dc, fit)
        e = _argmin_col(fit, nb, 2)
        c1 = -fit[e, 1] / fit[e, 0]
        if not math.isfinite(c1):
            c1 = 0.0
        v = np.ceil(c1 / res - 1e-9)
        if v < 0.0:
            e = 0
        elif v > n_fine:
            e = n_fine
        else:
            e = int(v)
        b1, b2, rss, i11, i12, i22 = fit[e, 0], fit[e, 1], fit[e, 2], fit[e, 3], fit[e, 4], fit[e, 5]
        n_all = _pairwise_sum(counts[j], 0, nb)
        s2 = _npmax(rss, 0.0) / _npmax(n_all - 3.0, 1.0)
        good = math.isfinite(b1) and math.isfinite(b2) and b1 > 1e-6 and n_all > 3.0
        b1s = b1 if good else 1.0
        gain = b1s
        cc = _npmin(_npmax(-b2 / b1s, 0.0), dead_band_max) if good else 0.0
        cb00, cb01, cb10, cb11 = s2 * i11, s2 * i12, s2 * i12, s2 * i22
        # The pole: the least residual, refined by the parabola through its neighbours.
        _fit2_row(oet, j, dg, dc, fit)
        m = _argmin_col(fit, na, 2)
        lo = max(m - 1, 0)
        hi = min(m + 1, na - 1)
        x0, x1, x2 = a_grid[lo], a_grid[m], a_grid[hi]
        y0, y1, y2 = fit[lo, 2], fit[m, 2], fit[hi, 2]
        interior = m > 0 and m < na - 1 and math.isfinite(y0) and math.isfinite(y2)
        s01 = (y1 - y0) / (x1 - x0)
        Pc = ((y2 - y1) / (x2 - x1) - s01) / (x2 - x0)
        Qc = s01 - Pc * (x0 + x1)
        vert = -Qc / (2.0 * Pc)
        curv = 2.0 * Pc
        ok_v = interior and math.isfinite(vert) and curv > 0.0
        av = _npmin(_npmax(vert, x0), x2) if ok_v else x1
        av = _npmin(_npmax(av, 0.0), a_max)
        var_a = 2.0 * s2 / curv if ok_v else (x2 - x0) * (x2 - x0)
        if not good:
            av = 0.0
        # (g, c) from (beta1, beta2) by the delta method: Jd cov_b Jd^T, Jd = [[1, 0], [j10, j11]].
        j10 = b2 / (b1s * b1s)
        j11 = -1.0 / b1s
        t00 = 1.0 * cb00 + 0.0 * cb10
        t01 = 1.0 * cb01 + 0.0 * cb11
        t10 = j10 * cb00 + j11 * cb10
        t11 = j10 * cb01 + j11 * cb11
        c11 = t10 * j10 + t11 * j11
        if good:
            cov_out[j, 0, 0] = var_a
            cov_out[j, 0, 1] = 0.0
            cov_out[j, 0, 2] = 0.0
            cov_out[j, 1, 0] = 0.0
            cov_out[j, 1, 1] = t00 * 1.0 + t01 * 0.0
            cov_out[j, 1, 2] = t00 * j10 + t01 * j11
            cov_out[j, 2, 0] = 0.0
            cov_out[j, 2, 1] = t10 * 1.0 + t11 * 0.0
            cov_out[j, 2, 2] = c11
        else:
            for r in range(3):
                for s in range(3):
                    cov_out[j, r, s] = 0.0
        # Confidence: samples outside the dead band (above the first bin), the gain's error.
        act = 0.0
        for k in range(nb - 1, max(e, 1) - 1, -1):
            act += counts[j, k]
        ramp = _npmin(_npmax((act - half) / half, 0.0), 1.0)
        g11 = t00 * 1.0 + t01 * 0.0
        g_rel = math.sqrt(_npmax(g11, 0.0)) / _npmax(gain, 1e-9)
        a_out[j] = av
        gain_out[j] = gain if good else 1.0
        c_out[j] = cc
        conf_out[j] = ramp if (good and g_rel <= max_gain_rel_std) else 0.0
        R_out[j] = _npmax(s2, 1e-12)
        noise_out[j] = s2


@_jit
def _lag_map_row(aj: float, s: int, j: int, w: Array, h: Array, H: Array) -> None:
    """``lapctl.gp.actuator.lag_mean_weight`` into ``w[s, j]`` and ``lag_maps`` into
    ``h[s, j]`` (Np,), ``H[s, j]`` (Np, Np) for the pole ``aj``, with libm's ``pow`` and ``log``
    (numpy's own where it has no SIMD versions of them: bit-equal there, else to rounding)."""
    Np = h.shape[2]
    if aj > 1e-12 and aj < 1.0 - 1e-9:
        w[s, j] = (1.0 - aj) / -math.log(aj)
    elif aj >= 1.0 - 1e-9:
        w[s, j] = 1.0
    else:
        w[s, j] = 0.0
    for i in range(Np):  # a^i, each once
        h[s, j, i] = math.pow(aj, float(i))
    for i in range(Np):
        for k in range(Np):
            p = i - 1 - k
            H[s, j, i, k] = (1.0 - aj) * h[s, j, p] if p >= 0 else 0.0


@_jit
def actuator_maps(pa: Array, a: Array, r: float, a_max: float, abs_step: float, rel_step: float,
                  w: Array, h: Array, H: Array, span: Array) -> None:
    """``_DeadBandLag._maps_for``: the lag maps ``w`` (3, n), ``h`` (3, n, Np), ``H``
    (3, n, Np, Np) of a prediction step at its poles ``a`` (n,) (``[0]``) and, for the pole's
    central difference, at ``(pa -/+ da)^r`` (``[1]``, ``[2]``) with ``da = abs_step +
    rel_step pa`` from the model's poles ``pa`` (n,) (``r``: the step in loop periods); the
    difference's ``span`` (n,)."""
    for j in range(pa.shape[0]):
        da = abs_step + rel_step * pa[j]
        lo = _npmax(pa[j] - da, 0.0)
        hi = _npmin(pa[j] + da, a_max)
        span[j] = hi - lo
        _lag_map_row(a[j], 0, j, w, h, H)
        _lag_map_row(math.pow(lo, r), 1, j, w, h, H)
        _lag_map_row(math.pow(hi, r), 2, j, w, h, H)


@_jit
def actuator_commands(V: Array, u_prev: Array, conf: Array, a: Array, gain: Array, c: Array,
                      inverse_min: float, max_correction: float, qd_max: Array, dqd_max: Array,
                      x0: Array, U: Array) -> None:
    """``_DeadBandLag._commands``: ``U`` (Np, n) for the plan ``V`` (Np, n) from the state
    ``x0`` and the last command ``u_prev`` (n,), ``a`` the pole at the plan's step. Bit-equal."""
    Np, n = V.shape
    for j in range(n):
        aj = a[j]
        g = _npmax(gain[j], 1e-6)
        cj = c[j]
        for i in range(Np):
            t = V[min(i + 1, Np - 1), j]
            xs = x0[j] if i == 0 else V[min(i, Np - 1), j]
            F = (t - aj * xs) / (1.0 - aj)
            absf = abs(F)
            u = _sign(F) * (cj + absf / g)
            if inverse_min > 0.0 and not absf >= inverse_min:
                u = F * ((cj + inverse_min / g) / inverse_min)
            vij = V[i, j]
            u = vij + conf[j] * (u - vij)
            u = _npmin(_npmax(u, vij - max_correction), vij + max_correction)
            U[i, j] = _npmin(_npmax(u, -qd_max[j]), qd_max[j])
    bind = False
    for i in range(Np):
        for j in range(n):
            prev = u_prev[j] if i == 0 else U[i - 1, j]
            if abs(U[i, j] - prev) > dqd_max[j]:
                bind = True
    if bind:  # sequential only where it binds (as numpy: then on every joint)
        for j in range(n):
            last = u_prev[j]
            for i in range(Np):
                U[i, j] = _npmin(_npmax(U[i, j], last - dqd_max[j]), last + dqd_max[j])
                last = U[i, j]
    for j in range(n):
        if conf[j] <= 0.0:
            for i in range(Np):
                U[i, j] = V[i, j]


@_jit
def actuator_roll(U: Array, x0: Array, px: Array, conf: Array, gain: Array, c: Array,
                  w: Array, h: Array, H: Array, has_cov: bool, cov: Array, w_lo: Array,
                  h_lo: Array, H_lo: Array, w_hi: Array, h_hi: Array, H_hi: Array, span: Array,
                  Zs: Array, alpha: Array, Kinv: Array, inv_ls: Array, sf2: float,
                  gp_low: float, max_correction: float, M: Array, var: Array) -> None:
    """``_DeadBandLag.predict`` with its maps (``w`` (n,), ``h`` (n, Np), ``H`` (n, Np, Np) and
    the same at ``a -/+ da``, ``span`` (n,)): the executed velocity ``M`` and its variance
    ``var`` (Np, n) of the commands ``U`` (Np, n): the lag state's (``px``), the parameters'
    (``has_cov``: ``cov`` (n, 3, 3)) and the bounded GP's (``alpha`` (n, N) empty: none; its
    scaled data ``Zs`` (n, N, 2), ``Kinv`` (n, N, N)), blended by ``conf``. Equal to rounding."""
    Np, n = U.shape
    N = alpha.shape[1]
    f = np.empty(Np)
    dz = np.empty(Np)
    f2 = np.empty(Np)
    dfc = np.empty(Np)
    ks = np.empty(N)
    kv = np.empty(N)
    for j in range(n):
        g = gain[j]
        cj = c[j]
        wj = w[j]
        for i in range(Np):
            uij = U[i, j]
            s = _sign(uij)
            au = abs(uij)
            f[i] = g * s * _npmax(au - cj, 0.0)
            dz[i] = s * _npmax(au - cj, 0.0)
            f2[i] = g * dz[i]
            dfc[i] = -g * s * (1.0 if au > cj else 0.0)
        for i in range(Np):
            acc = 0.0
            for k in range(Np):
                acc += H[j, i, k] * f[k]
            xi = h[j, i] * x0[j] + acc
            m = wj * xi + (1.0 - wj) * f[i]
            wh = wj * h[j, i]
            v = wh * wh * px[j]
            if has_cov:
                s_g = 0.0
                s_c = 0.0
                s_lo = 0.0
                s_hi = 0.0
                for k in range(Np):
                    s_g += H[j, i, k] * dz[k]
                    s_c += H[j, i, k] * dfc[k]
                    s_lo += H_lo[j, i, k] * f2[k]
                    s_hi += H_hi[j, i, k] * f2[k]
                d_g = wj * s_g + (1.0 - wj) * dz[i]
                d_c = wj * s_c + (1.0 - wj) * dfc[i]
                m_lo = w_lo[j] * (h_lo[j, i] * x0[j] + s_lo) + (1.0 - w_lo[j]) * f2[i]
                m_hi = w_hi[j] * (h_hi[j, i] * x0[j] + s_hi) + (1.0 - w_hi[j]) * f2[i]
                d_a = (m_hi - m_lo) / span[j]
                pv = 0.0
                for r in range(3):
                    dr = d_a if r == 0 else (d_g if r == 1 else d_c)
                    for s2 in range(3):
                        ds = d_a if s2 == 0 else (d_g if s2 == 1 else d_c)
                        pv += dr * cov[j, r, s2] * ds
                v += pv
            if N > 0:
                z0 = U[i, j] * inv_ls[0]
                z1 = xi * inv_ls[1]
                mean = 0.0
                for b in range(N):
                    d0 = z0 - Zs[j, b, 0]
                    d1 = z1 - Zs[j, b, 1]
                    ks[b] = sf2 * math.exp(-0.5 * (d0 * d0 + d1 * d1))
                    mean += ks[b] * alpha[j, b]
                # k^T Lambda^-1 k as numpy's (ks @ Kinv) . ks, by rows of Kinv (contiguous).
                for a2 in range(N):
                    kv[a2] = 0.0
                for b in range(N):
                    kb = ks[b]
                    for a2 in range(N):
                        kv[a2] += kb * Kinv[j, b, a2]
                quad = 0.0
                for a2 in range(N):
                    quad += kv[a2] * ks[a2]
                gv = _npmax(sf2 - quad, 0.0)
                if gv > gp_low:
                    mean = 0.0
                mean = _npmin(_npmax(mean, -max_correction), max_correction)
                m += mean
                v += gv
            M[i, j] = U[i, j] + conf[j] * (m - U[i, j])
            var[i, j] = v * conf[j]


@_jit
def actuator_plan(V: Array, u_prev: Array, conf: Array, a: Array, inverse_min: float,
                  max_correction: float, qd_max: Array, dqd_max: Array, x0: Array, px: Array,
                  gain: Array, c: Array, w: Array, h: Array, H: Array, has_cov: bool,
                  cov: Array, w_lo: Array, h_lo: Array, H_lo: Array, w_hi: Array, h_hi: Array,
                  H_hi: Array, span: Array, Zs: Array, alpha: Array, Kinv: Array, inv_ls: Array,
                  sf2: float, gp_low: float, U: Array, M: Array, var: Array) -> None:
    """``_DeadBandLag.plan_commands``: :func:`actuator_commands` into ``U``, then
    :func:`actuator_roll` of ``U`` into ``M`` and ``var`` (Np, n)."""
    actuator_commands(V, u_prev, conf, a, gain, c, inverse_min, max_correction, qd_max, dqd_max,
                      x0, U)
    actuator_roll(U, x0, px, conf, gain, c, w, h, H, has_cov, cov, w_lo, h_lo, H_lo, w_hi, h_hi,
                  H_hi, span, Zs, alpha, Kinv, inv_ls, sf2, gp_low, max_correction, M, var)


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
    # The actuator model's kernels on one joint, two bins, one pole, a two-step horizon; the
    # GP's arrays with one sample (with none they have the same types).
    o = np.ones
    actuator_update(z(1), z(1), True, z(1), True, False, z(1), o(1), z(1), z(1), o(1), 1e-6,
                    z((1, 2)), z((1, 2, 2)), z((1, 2, 3, 3)), z(1), z((1, 1, 2)),
                    z((1, 1, 3, 3)), 0.99, 0.01, 1, z(1), z(1))
    actuator_refit(z((1, 2, 3, 3)), z((1, 1, 3, 3)), z((1, 2)), z(1), 1.0, 1.0, 0.01, 1, 0.03,
                   0.995, 100.0, 0.1, z(1), z(1), z(1), z((1, 3, 3)), z(1), z(1), z(1))
    z1, o1, z21, z12, z122 = z(1), o(1), z((2, 1)), z((1, 2)), z((1, 2, 2))
    actuator_maps(z1, z1, 1.0, 0.995, 1e-6, 1e-4, z((3, 1)), z((3, 1, 2)), z((3, 1, 2, 2)), z(1))
    actuator_commands(z21, z1, o1, z1, o1, z1, 0.0005, 0.1, o1, o1, z1, z((2, 1)))
    gp = (z((1, 1, 2)), z((1, 1)), z((1, 1, 1)), o(2))
    actuator_roll(z21, z1, z1, o1, o1, z1, o1, z12, z122, True, z((1, 3, 3)), o1, z12, z122, o1,
                  z12, z122, o1, *gp, 1.0, 0.5, 0.1, z((2, 1)), z((2, 1)))
    actuator_plan(z21, z1, o1, z1, 0.0005, 0.1, o1, o1, z1, z1, o1, z1, o1, z12, z122, True,
                  z((1, 3, 3)), o1, z12, z122, o1, z12, z122, o1, *gp, 1.0, 0.5, z((2, 1)),
                  z((2, 1)), z((2, 1)))


def carr(a: Any) -> Array:
    """``a`` as a writeable C-ordered float64 array (itself when it is one): the one layout the
    kernels are compiled for."""
    if (type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous
            and a.flags.writeable):
        return a
    return np.array(a, dtype=np.float64, order="C")


__all__ = ["AVAILABLE", "actuator_commands", "actuator_maps", "actuator_plan", "actuator_refit", "actuator_roll",
           "actuator_update", "carr", "dh_frames", "dh_jacobian", "enabled", "gp_horizon",
           "gp_predict", "qp_build", "set_enabled", "warm"]
