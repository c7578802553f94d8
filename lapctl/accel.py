"""Optional compiled kernels of the cycle (numba, ``pip install '.[fast]'``).

Each kernel here is a loop version of a numpy expression elsewhere (named in its docstring);
the numpy code stays the reference and the path taken without numba, and the tests compare the
two (``tests/test_accel.py``). Kept only where it was measured to pay (docs/performance.md).

numba compiles a kernel on its first call and caches the machine code on disk (``cache=True``:
``__pycache__`` beside this file, or numba's per-user cache directory when that is not
writable), so a later process loads it in milliseconds. :func:`warm` calls every kernel once,
which the controller does at construction, never inside the loop.

``LAPCTL_NUMBA=0`` in the environment, or :func:`set_enabled` (False), selects the numpy path.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
F = TypeVar("F", bound=Callable[..., Any])

numba: Any
try:  # pragma: no cover - which branch runs depends on the install
    import numba

    AVAILABLE = True
except ImportError:  # pragma: no cover
    numba = None
    AVAILABLE = False

_warmed = False
_enabled = AVAILABLE and os.environ.get("LAPCTL_NUMBA", "1").strip() not in ("0", "false", "no")


def enabled() -> bool:
    """True when the compiled kernels are used (numba installed and not switched off)."""
    return _enabled


def set_enabled(flag: bool) -> bool:
    """Use the compiled kernels (True, where numba is installed) or the numpy path; returns the
    previous setting. For measurements and tests that compare both in one process."""
    global _enabled
    old = _enabled
    _enabled = bool(flag) and AVAILABLE
    return old


def _jit(fn: F) -> F:
    if numba is None:  # pragma: no cover
        return fn
    jit: Any = numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")
    return jit(fn)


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


def warm() -> None:
    """Compile (or load from the disk cache) every kernel, with the argument types of the
    cycle; a no-op without numba."""
    global _warmed
    if not _enabled or _warmed:
        return
    _warmed = True
    F4 = np.empty((3, 4, 4))
    pr = np.zeros(2, dtype=np.bool_)
    z2 = np.zeros(2)
    dh_frames(z2, z2, z2, z2, pr, True, z2, F4)
    dh_jacobian(F4, np.zeros(3), pr, True, np.empty((6, 2)))
    idx = np.zeros(1, dtype=np.int64)
    none = np.zeros(0, dtype=np.int64)
    chol = np.asfortranarray(np.eye(2))
    alpha = np.asfortranarray(np.zeros((2, 2)))
    for lin in (idx, none):
        args = (np.zeros((1, 2)), np.ones(2), lin, np.ones(lin.shape[0]), np.zeros((2, 2)),
                np.zeros((2, lin.shape[0])), 1.0, alpha, chol, none)
        gp_predict(*args, np.empty((1, 2)), np.empty(1))
        for real in (np.zeros((1, 2)), np.zeros((0, 2))):
            gp_horizon(*args, np.zeros((1, 2)), real, 0.5, 0.5, np.eye(2), 0.01, 1e-4,
                       np.empty((1, 2)), np.empty(1), np.empty(2))


__all__ = ["AVAILABLE", "dh_frames", "dh_jacobian", "enabled", "gp_horizon", "gp_predict",
           "set_enabled", "warm"]
