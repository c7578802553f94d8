"""The QP of one cycle built in one pass into arrays allocated once per parameters.

:class:`QpBuilder` gives the same QP as :func:`lapctl.bench.reference.build_qp` (the reference; the
equality is tested, ``tests/vpc/test_lean.py``) with about a third of its numpy calls: the
constant rows are stored already scaled, the input map ``Gamma`` is written through a 4-D
view, the variable rows' slack columns come from one template copy, and the row norms of the
variable rows are computed once. The returned :class:`QP` shares the builder's arrays: it is
valid until the next :meth:`QpBuilder.build` (copy what you keep, e.g. a benchmark that keeps
QPs to solve again).

Cases the one-pass path does not cover (the polygon CBF, per-tip barriers, target tracking)
fill their blocks with the reference functions, into the same arrays.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from lapctl import accel
from lapctl.vpc import constraints as cons
from lapctl.vpc.build import structure
from lapctl.vpc.prediction import input_map
from lapctl.vpc.problem import QP, VpcInputs, VpcParams
from lapctl.vpc.rcm import _N_EXT, RCM_SIDES, _structure, rcm_cost_factors

Array = NDArray[np.float64]


class QpBuilder:
    """One-pass builder of the QP of ``p`` (see the module doc); ``scale`` as in ``build_qp``."""

    def __init__(self, p: VpcParams, scale: bool = True) -> None:
        self.p = p
        self.scale = scale
        st = structure(p)
        self._st = st
        n, Np, Nc, nu, nx = p.n, p.Np, p.Nc, p.nu, p.nx
        pre = p.preset
        self._m_joint = n * Np
        self._m_fixed = n * Np + n * Nc
        blocks: list[tuple[str, int]] = []
        if pre.cbf:
            blocks.append(("cbf", Np * (p.polygon_facets_per_step if p.cbf_form == "polygon"
                                        else 1)))
        if pre.chance:
            blocks.append(("chance", Np))
        if pre.cbf and p.n_tips:
            blocks.append(("tips", p.n_tips * Np))
        self._rcm = _structure(p, st.C) if p.rcm is not None else None
        if self._rcm is not None:
            blocks.append(("rcm", self._rcm.steps.shape[0] * (RCM_SIDES + 2)))
        self.rows: dict[str, slice] = {"joint": slice(0, self._m_joint),
                                       "accel": slice(self._m_joint, self._m_fixed)}
        start = self._m_fixed
        for name, k in blocks:
            self.rows[name] = slice(start, start + k)
            start += k
        m = start
        self.m = m
        self.P = np.empty((nx, nx))
        self.c = np.empty(nx)
        self.A = np.empty((m, nx))
        self.lo = np.empty(m)
        self.hi = np.empty(m)
        # Constant rows, scaled once (A_fixed * (1 / norm), the reference's operation).
        inv_fixed = 1.0 / st.norms_fixed if scale else np.ones(self._m_fixed)
        self._inv_fixed = inv_fixed
        self.A[: self._m_fixed] = st.A_fixed * inv_fixed[:, None]
        # Variable rows: zeros and the slacks' -1 (a template copied each cycle).
        tmpl = np.zeros((m - self._m_fixed, nx))
        lo_t = np.full(m - self._m_fixed, -np.inf)
        off = self._m_fixed
        for name, _ in blocks:
            sl = self.rows[name]
            r = np.arange(sl.start, sl.stop) - off
            if name == "cbf" and p.cbf_form != "polygon":
                tmpl[r, nu + np.arange(Np)] = -1.0
            elif name == "cbf":
                F = p.polygon_facets_per_step
                tmpl[r, nu + np.repeat(np.arange(Np), F)] = -1.0
            elif name == "chance":
                tmpl[r, nu + np.arange(Np)] = -1.0
            elif name == "tips":
                tmpl[r, nu + Np + np.repeat(np.arange(p.n_tips), Np)] = -1.0
            elif name == "rcm":
                tmpl[r, -1] = -1.0
        self._tmpl = tmpl
        self._lo_tmpl = lo_t
        self._A_var = self.A[self._m_fixed :]
        # Scratch.
        self.S0 = np.empty((Np, 2))
        self.Gamma = np.empty((2 * Np, nu))
        self._G4 = self.Gamma.reshape(Np, 2, Nc, n)
        self._dtC4 = (p.dt_s * st.C)[:, None, :, None]
        self._steps = np.arange(1, Np + 1, dtype=float)[:, None]
        self._Gw = np.empty((2 * Np, nu))
        self._Ptr = np.empty((nu, nu))
        self._w2 = np.empty(2 * Np)
        self._d0 = p.qdd_max_rad_s2 * p.loop_dt_s
        self._C = st.C
        self._r_u = cons.input_radius(p)
        self._brake_zone = self._r_u * self._r_u / (2.0 * cons.BRAKE_SHARE * p.qdd_max_rad_s2)
        self._d = (p.qdd_max_rad_s2 * p.dt_s)[None, :]
        self._zero_mu = np.zeros((Np, 2))
        self._zero_sigma = np.zeros(Np + 1)
        self._rho_fov = np.full(Np + 1, p.r_fov)
        self._norms = np.empty(m)
        self._norms[: self._m_fixed] = st.norms_fixed
        self._ones = np.ones(Np)
        self._diag_u = np.arange(nu) * (nx + 1)
        self._g_prev = np.empty(Np)
        self._dtC3 = (p.dt_s * st.C)[:, :, None]
        self._2dtC3 = 2.0 * self._dtC3
        # The compiled kernel (lapctl.accel.qp_build) covers comfort / center tracking with the
        # linearized circle CBF, the chance rows and the RCM rows, away from the joint limits'
        # braking zone; the rest stays on this path.
        self._compiled_case = (pre.tracking in ("comfort", "center") and p.n_tips == 0
                               and not (pre.cbf and p.cbf_form == "polygon"))
        c = accel.carr
        self._dtC = c(p.dt_s * st.C)
        self._qdd = c(p.qdd_max_rad_s2)
        self._d_acc = c(self._d[0])
        self._d0_arr = c(np.broadcast_to(self._d0, (n,)))
        self._k_const = (c(st.P_const), c(st.c_const), c(p.q_min_rad), c(p.q_max_rad),
                         self._d_acc, c(self._inv_fixed), c(self._tmpl))
        self._rcm_const = (() if self._rcm is None else
                           (c(self._rcm.Ci), c(self._rcm.CtC), c(self._rcm.c_sum),
                            c(self._rcm.b_const), c(_N_EXT)))
        e1, e2 = np.zeros(0), np.zeros((0, 0))
        self._no_rcm = (e2, e1, e2, e2, e1, e1, np.zeros((0, 3)), e2, e1, e1, 0.0)

    def build(self, x: VpcInputs) -> QP:
        """The QP of inputs ``x`` (the builder's arrays; valid until the next call)."""
        if self._compiled_case and accel.enabled() and not self._near_limit(x.q0):
            return self._build_compiled(x)
        p, st = self.p, self._st
        Np, n, nu = p.Np, p.n, p.nu
        pre = p.preset
        mu = x.mu if pre.gp else self._zero_mu
        # S0 = s0 + dt (i drift + cumsum mu) (predict_free).
        S0 = self.S0
        np.cumsum(mu, axis=0, out=S0)
        S0 += self._steps * x.drift[None, :]
        S0 *= p.dt_s
        S0 += x.s0[None, :]
        Gamma = self.Gamma
        np.multiply(self._dtC4, x.J[None, :, None, :], out=self._G4)

        # Cost: the constant part, tracking, RCM error.
        P, c = self.P, self.c
        np.copyto(P, st.P_const)
        np.copyto(c, st.c_const)
        mode = pre.tracking
        G_feat = Gamma
        if mode == "comfort":
            # comfort_reference: the nearest point of the comfort disk outside it, weight 0/1.
            sb = x.s_bar[1:]
            norm = np.sqrt(sb[:, 0] * sb[:, 0] + sb[:, 1] * sb[:, 1])
            w = (norm > p.r_comfort).astype(float)
            scale = np.where(w > 0.0, p.r_comfort / np.maximum(norm, 1e-12), 1.0)
            e0 = (S0 - sb * scale[:, None]).reshape(-1)
        elif mode == "center":
            w = self._ones
            e0 = S0.reshape(-1)
        else:
            tgt = x.s0 if x.target is None else x.target
            w = self._ones
            e0 = np.tile(tgt, Np)
            if x.target is not None and x.J_target is not None:
                G_feat = input_map(st.C, x.J_target, p.dt_s)
        w2 = self._w2
        w2[0::2] = w
        w2[1::2] = w
        w2 *= p.q_weight
        Gw = self._Gw
        np.multiply(G_feat, w2[:, None], out=Gw)
        Puu = P[:nu, :nu]
        np.matmul(G_feat.T, Gw, out=self._Ptr)
        self._Ptr *= 2.0
        Puu += self._Ptr
        c[:nu] += 2.0 * (Gw.T @ e0)
        rst = self._rcm
        lin = x.rcm
        if rst is not None:
            assert p.rcm is not None
            if lin is None:
                raise ValueError("rcm_rows needs VpcParams.rcm and VpcInputs.rcm")
            if p.rcm.weight > 0.0 or p.rcm.insertion_weight > 0.0:
                # rcm_cost's closed form: kron(Ci^T Ci, H) and kron(sum_s Ci_s, g).
                H, g = rcm_cost_factors(p.rcm, lin)
                Puu += (rst.CtC[:, None, :, None] * (2.0 * H)[None, :, None, :]).reshape(nu, nu)
                c[:nu] += (rst.c_sum[:, None] * (2.0 * g)[None, :]).reshape(nu)

        # Rows: bounds of the constant rows, then the variable blocks.
        A, lo, hi = self.A, self.lo, self.hi
        mj, mf = self._m_joint, self._m_fixed
        lo[:mj].reshape(Np, n)[:] = p.q_min_rad - x.q0
        hi[:mj].reshape(Np, n)[:] = p.q_max_rad - x.q0
        d0 = self._d0 if x.loop_dt_s is None else p.qdd_max_rad_s2 * x.loop_dt_s
        lo[mj : mj + n] = x.u_prev - d0
        hi[mj : mj + n] = x.u_prev + d0
        lo[mj + n : mf].reshape(p.Nc - 1, n)[:] = -self._d
        hi[mj + n : mf].reshape(p.Nc - 1, n)[:] = self._d
        cons.brake_joint_limits(p, x, self._C, self._r_u, lo[:mj].reshape(Np, n),
                                hi[:mj].reshape(Np, n), lo[mj : mj + n], hi[mj : mj + n])
        Av = self._A_var
        np.copyto(Av, self._tmpl)
        np.copyto(lo[mf:], self._lo_tmpl)
        rows = self.rows
        if pre.cbf:
            sl = rows["cbf"]
            sigma = x.sigma if pre.gp else self._zero_sigma
            rho = cons.shrunk_radius(p, sigma) if pre.gp else self._rho_fov
            if p.cbf_form == "polygon":
                A_b, _, b = cons.cbf_rows_polygon(p, x, S0, Gamma, rho)
                A[sl] = A_b
                hi[sl] = b
            else:
                k = 1.0 - p.alpha
                sb = x.s_bar[1:]
                # sb_i . Gamma_i = dt C_i (x) (sb_i J): one (Np, 2) @ (2, n) product.
                lin_ = (self._2dtC3 * (sb @ x.J)[:, None, :]).reshape(Np, nu)
                Au = A[sl, :nu]
                Au[:] = lin_
                Au[1:] -= k * lin_[:-1]
                const = 2.0 * (sb[:, 0] * S0[:, 0] + sb[:, 1] * S0[:, 1]) - (
                    sb[:, 0] * sb[:, 0] + sb[:, 1] * sb[:, 1])
                g_prev = self._g_prev
                g_prev[0] = float(x.s0 @ x.s0)
                g_prev[1:] = const[:-1]
                r2 = rho * rho
                hi[sl] = r2[1:] - k * r2[:-1] - const + k * g_prev
        if pre.chance:
            sl = rows["chance"]
            sb = x.s_bar[1:]
            norm = np.sqrt(sb[:, 0] * sb[:, 0] + sb[:, 1] * sb[:, 1])
            nrm = sb / np.maximum(norm, 1e-12)[:, None]
            A[sl, :nu] = (self._dtC3 * (nrm @ x.J)[:, None, :]).reshape(Np, nu)
            b = p.r_fov - p.kappa_s * x.sigma[1:] - (nrm[:, 0] * S0[:, 0] + nrm[:, 1] * S0[:, 1])
            hi[sl] = np.where(norm > 1e-6, b, np.inf)
        if "tips" in rows:
            sl = rows["tips"]
            A_b, _, b = cons.tip_cbf_rows(p, x, st.C)
            A[sl] = A_b
            hi[sl] = b
        if rst is not None:
            assert lin is not None
            sl = rows["rcm"]
            S, per = rst.Ci.shape[0], RCM_SIDES + 2
            G = _N_EXT @ np.vstack([lin.J_mm, lin.Jd_mm[None, :]])
            b0 = rst.b_const - _N_EXT @ np.append(lin.e0_mm, lin.d0_mm)
            A[sl, :nu].reshape(S, per, nu)[:] = (
                rst.Ci[:, None, :, None] * G[None, :, None, :]).reshape(S, per, nu)
            hi[sl].reshape(S, per)[:] = b0

        if self.scale:
            s_cost = 1.0 / max(float(P.flat[self._diag_u].max()), 1e-12)
            P *= s_cost
            c *= s_cost
            norms = self._norms
            if self.m > mf:
                nb = np.sqrt(np.einsum("ij,ij->i", Av, Av))
                nb[nb < 1e-12] = 1.0
                norms[mf:] = nb
                inv_v = 1.0 / nb
                Av *= inv_v[:, None]
                lo[mf:] *= inv_v
                hi[mf:] *= inv_v
            inv_f = self._inv_fixed
            lo[:mf] *= inv_f
            hi[:mf] *= inv_f
        return QP(P=P, c=c, A=A, l=lo, u=hi, lb=st.lb, ub=st.ub, S0=S0, Gamma=Gamma,
                  rows=dict(rows))

    def _near_limit(self, q0: Array) -> bool:
        """A joint within :func:`lapctl.vpc.constraints.brake_joint_limits`' zone of a limit:
        its bound changes are built on the numpy path (they are rare; the kernel has none)."""
        p = self.p
        return bool(np.any(q0 - p.q_min_rad < self._brake_zone)
                    or np.any(p.q_max_rad - q0 < self._brake_zone))

    def _build_compiled(self, x: VpcInputs) -> QP:
        """:meth:`build` in one compiled kernel (:func:`lapctl.accel.qp_build`)."""
        p, st = self.p, self._st
        pre = p.preset
        rows = self.rows
        rst = self._rcm
        if rst is not None:
            lin = x.rcm
            assert p.rcm is not None
            if lin is None:
                raise ValueError("rcm_rows needs VpcParams.rcm and VpcInputs.rcm")
            if p.rcm.weight > 0.0 or p.rcm.insertion_weight > 0.0:
                H, g = rcm_cost_factors(p.rcm, lin)
            else:
                H, g = self._no_rcm[0], self._no_rcm[1]
            c = accel.carr
            rcm: tuple[Any, ...] = (
                c(H), c(g), *self._rcm_const, c(lin.J_mm), c(lin.Jd_mm), c(lin.e0_mm),
                float(lin.d0_mm))
            rcm0 = rows["rcm"].start
        else:
            rcm, rcm0 = self._no_rcm, -1
        d0 = self._d0_arr if x.loop_dt_s is None else self._qdd * x.loop_dt_s
        c = accel.carr
        accel.qp_build(  # type: ignore[call-arg]
            p.n, self._m_joint, self._m_fixed,
            rows["cbf"].start if "cbf" in rows else -1,
            rows["chance"].start if "chance" in rows else -1, rcm0,
            pre.tracking == "center", bool(pre.gp), self.scale, float(p.dt_s),
            float(p.q_weight), float(p.r_comfort), 1.0 - float(p.alpha), float(p.beta),
            float(p.rho_min_fraction), float(p.r_fov), float(p.kappa_s), self._dtC,
            *self._k_const,
            c(x.s0), c(x.J), c(x.drift), c(x.mu) if pre.gp else self._zero_mu,
            c(x.sigma) if x.sigma is not None else self._zero_sigma, c(x.s_bar), c(x.q0),
            c(x.u_prev), c(d0),
            *rcm,
            self.P, self.c, self.A, self.lo, self.hi, self.S0, self.Gamma, self._norms)
        return QP(P=self.P, c=self.c, A=self.A, l=self.lo, u=self.hi, lb=st.lb, ub=st.ub,
                  S0=self.S0, Gamma=self.Gamma, rows=dict(rows))
