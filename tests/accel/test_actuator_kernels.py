"""The actuator model's compiled kernels (``lapctl.accel.actuator_*``) against the numpy code they
replace (:mod:`lapctl.gp.actuator`), on the real SimPlant data of tests/actuator: two models fed
the same adapter data, one on each path, through a calibration and a closed-loop-like run.

What is bit-equal: the statistics, the parameters, the confidences, the lag state and every
command (``plan_commands``' ``U``, ``compensate``). The prediction's mean and variance are equal to
rounding (numpy's matmul and einsum sum in orders of their own); both are checked against an
extended-precision evaluation of the same formulas, where the compiled path must be as close as
numpy's own.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from lapctl import accel
from lapctl.config.models import LapctlConfig
from lapctl.eval.actuator_oracle import oracle_actuator
from lapctl.gp.actuator import A_MAX, ActuatorModel, excitation
from lapctl.sim.plant import SimPlant
from lapctl.sim.scenario import Scenario
from tests.actuator.test_actuator import DT, _scenario, closed_loop_like

pytestmark = pytest.mark.skipif(not accel.AVAILABLE, reason="numba is not installed")

NP = 10
#: The model's state that must be bit-equal on both paths.
STATE = ("_counts", "_zf", "_oe", "_zt", "_oet", "_confidence", "_R", "_noise_var", "_x", "_P")


@pytest.fixture(autouse=True)
def _restore() -> Iterator[None]:
    old = accel.set_enabled(True)
    yield
    accel.set_enabled(old)


def _cfg(gp_kernel: str, **actuator: object) -> tuple[LapctlConfig, Scenario]:
    cfg, scn = _scenario()
    upd: dict[str, object] = {"gp_kernel": gp_kernel, "gp_signal_variance": 4e-6, **actuator}
    return cfg.model_copy(update={"actuator": cfg.actuator.model_copy(update=upd)}), scn


def _on(path: str) -> None:
    accel.set_enabled(path == "compiled")


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    """Largest difference relative to the largest magnitude of ``a``."""
    return float(np.max(np.abs(a - b)) / max(float(np.max(np.abs(a))), 1e-300))


def _plans(U: np.ndarray, k: int, rng: np.random.Generator) -> list[np.ndarray]:
    """The plan a controller would pass (the next commands), and every 7th cycle one that jumps
    (the acceleration limit binds) and one of a single step."""
    V = U[k : k + NP]
    out = [V]
    if k % 7 == 0:
        out += [V + rng.normal(0.0, 0.1, V.shape), V[:1]]
    return out


@pytest.mark.parametrize("gp_kernel", ["none", "squared_exponential"])
def test_a_run_on_the_plant_equals_the_numpy_path(gp_kernel: str) -> None:
    cfg, scn = _cfg(gp_kernel)
    U = np.vstack([excitation(6, 20.0, DT, 0.1, np.random.default_rng(1)),
                   closed_loop_like(6, 15.0, np.random.default_rng(5))])
    plant = SimPlant(cfg, scn, 0)
    models = {"numpy": ActuatorModel.from_config(cfg), "compiled": ActuatorModel.from_config(cfg)}
    dqd = np.asarray(cfg.robot.qdd_max_rad_s2) * DT
    rng = np.random.default_rng(9)
    worst = {"M": 0.0, "var": 0.0, "cov": 0.0}
    clamped = gp_engaged = full = partial = 0
    prev = np.zeros(6)
    for k in range(U.shape[0] - NP):
        obs = plant.observe()
        q, qd, dt = obs.q_rad, obs.qd_rad_s, DT
        if k % 97 == 0:
            qd = None  # no velocity reported: the state is rolled by the model
        if k % 211 == 0:
            dt = 1.5 * DT  # an irregular interval: not learnt from
        if k == 1500:
            q = np.full(6, np.nan)  # refused
        plans = _plans(U, k, rng)
        out: dict[str, list[tuple[np.ndarray, ...]]] = {}
        for path, m in models.items():
            _on(path)
            m.update(q, qd, prev, dt)
            res: list[tuple[np.ndarray, ...]] = []
            for V in plans:
                res.append(m.plan_commands(V, prev))
                res.append(m.predict(V, 2 * DT))
                res.append((m.compensate(V, prev),))
            out[path] = res
        ref, got = models["numpy"], models["compiled"]
        for name in STATE:
            assert np.array_equal(getattr(ref, name), getattr(got, name)), (k, name)
        for name in ("a", "gain", "dead_band_rad_s"):
            assert np.array_equal(getattr(ref.params, name), getattr(got.params, name)), (k, name)
        assert (ref.n_updates, ref.n_rejected) == (got.n_updates, got.n_rejected)
        full += int(np.all(ref.confidence == 1.0))
        partial += int(np.any((ref.confidence > 0.0) & (ref.confidence < 1.0)))
        # The (g, c) block is a 2x2 matrix product (numpy's own order): equal to rounding.
        worst["cov"] = max(worst["cov"], _rel(ref._cov, got._cov))
        for r, g in zip(out["numpy"], out["compiled"], strict=True):
            if len(r) == 1:  # compensate: bit-equal
                assert np.array_equal(r[0], g[0]), k
                continue
            if len(r) == 3:  # plan_commands: the commands bit-equal
                assert np.array_equal(r[0], g[0]), k
                clamped += int(np.any(np.abs(r[0][0] - prev) >= dqd - 1e-15))
            worst["M"] = max(worst["M"], _rel(r[-2], g[-2]))
            worst["var"] = max(worst["var"], _rel(r[-1], g[-1]))
        if ref.gp is not None:
            assert ref.gp.n_factored == got.gp.n_factored  # type: ignore[union-attr]
            for a, b in zip(ref.gp.data(), got.gp.data(), strict=True):  # type: ignore[union-attr]
                assert np.array_equal(a, b)
            Zq = np.stack([plans[0].T, np.repeat(ref.state[:, None], plans[0].shape[0], 1)], -1)
            gp = ref._gp_at(Zq)
            gp_engaged += int(gp is not None and bool(np.any(gp[0] != 0.0)))
        plant.step(U[k], DT)
        prev = U[k]
    # The run exercised what it compares: none, partial and full confidence, the acceleration
    # limit, the GP.
    assert full > 1000 and partial > 20, (full, partial)
    assert models["numpy"].n_rejected == 1
    assert clamped > 50
    assert worst["M"] < 1e-13, worst
    assert worst["var"] < 1e-10, worst  # see the extended-precision test: numpy's own rounding
    assert worst["cov"] < 1e-14, worst
    if gp_kernel != "none":
        assert gp_engaged > 100


def _predict_extended(m: ActuatorModel, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``predict(U)`` at the loop period from the model's formulas (the roll as its recursion, the
    gain and dead band sensitivities exact, the pole's by the same central difference) in
    extended precision; the parameters as the model holds them (float64)."""
    L = np.longdouble
    p = m.params
    a64 = p.a
    da = 1e-6 + 1e-4 * a64  # the model's step (_ABS_STEP, _REL_STEP)
    a_lo, a_hi = np.maximum(a64 - da, 0.0), np.minimum(a64 + da, A_MAX)
    span = (a_hi - a_lo).astype(L)
    g, c = p.gain.astype(L), p.dead_band_rad_s.astype(L)
    x0, px = m.state.astype(L), m._P.astype(L)
    Ut = U.T.astype(L)
    s = np.sign(Ut)
    dz = s * np.maximum(np.abs(Ut) - c[:, None], L(0))
    f = g[:, None] * dz

    def w_of(a: np.ndarray) -> np.ndarray:
        out = np.zeros(a.shape, dtype=L)
        pos = a > 0
        out[pos] = (L(1) - a[pos]) / -np.log(a[pos])
        return out

    def roll(a: np.ndarray, x_start: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w = w_of(a)
        X = np.empty(F.shape, dtype=L)
        x = x_start.copy()
        for i in range(F.shape[1]):
            X[:, i] = x
            x = a * x + (L(1) - a) * F[:, i]
        return w[:, None] * X + (L(1) - w)[:, None] * F, X

    a = a64.astype(L)
    M, _ = roll(a, x0, f)
    zero = np.zeros(m.n, dtype=L)
    D_g, _ = roll(a, zero, dz)
    D_c, _ = roll(a, zero, -g[:, None] * s * (np.abs(Ut) > c[:, None]))
    M_hi, _ = roll(a_hi.astype(L), x0, f)
    M_lo, _ = roll(a_lo.astype(L), x0, f)
    D = np.stack([(M_hi - M_lo) / span[:, None], D_g, D_c], axis=-1)
    w = w_of(a)
    h = a[:, None] ** np.arange(U.shape[0])[None, :]
    var = (w[:, None] * h) ** 2 * px[:, None]
    var += np.einsum("jik,jkl,jil->ji", D, m._cov.astype(L), D)
    conf = m.confidence.astype(L)[:, None]
    return (Ut + conf * (M - Ut)).T, (var * conf).T


@pytest.mark.skipif(np.finfo(np.longdouble).eps > 1e-18, reason="no extended precision here")
def test_the_prediction_is_as_exact_as_numpys() -> None:
    """The prediction's variance carries the pole's central difference (a step of 1e-4 a), which
    multiplies the roll's rounding by about 1e4: the two paths differ there by up to ~1e-12 of
    the variance. Against the same formulas in extended precision, the compiled path is as
    close as numpy's."""
    cfg, scn = _cfg("none")
    U = np.vstack([excitation(6, 20.0, DT, 0.1, np.random.default_rng(1)),
                   closed_loop_like(6, 8.0, np.random.default_rng(5))])
    plant = SimPlant(cfg, scn, 0)
    m = ActuatorModel.from_config(cfg)
    prev = np.zeros(6)
    err = {p: {"M": 0.0, "var": 0.0} for p in ("numpy", "compiled")}
    for k in range(U.shape[0] - NP):
        obs = plant.observe()
        m.update(obs.q_rad, obs.qd_rad_s, prev, DT)
        if k >= 2000 and k % 5 == 0:
            V = U[k : k + NP]
            M_x, var_x = _predict_extended(m, V)
            for path in err:
                _on(path)
                M, var = m.predict(V)
                # Relative to the commands' size too: at rest M is a cancellation of ~1e-9.
                scale = max(float(np.max(np.abs(M_x))), float(np.max(np.abs(V))))
                err[path]["M"] = max(err[path]["M"], float(np.max(np.abs(M_x - M))) / scale)
                err[path]["var"] = max(err[path]["var"], _rel(var_x, var))
        plant.step(U[k], DT)
        prev = U[k]
    assert np.all(m.confidence == 1.0)
    for q in ("M", "var"):
        assert err["compiled"][q] <= 4.0 * err["numpy"][q] + 1e-16, err
    assert err["numpy"]["var"] < 1e-10 and err["compiled"]["var"] < 1e-10, err
    assert err["numpy"]["M"] < 1e-14 and err["compiled"]["M"] < 1e-14, err


def test_the_oracle_equals_the_numpy_path() -> None:
    """The simulator's exact actuator (KnownActuator: exact parameters, the plant's lag state)."""
    cfg, scn = _cfg("none")
    plant = SimPlant(cfg, scn, 0)
    oracle = oracle_actuator(plant, cfg)
    rng = np.random.default_rng(3)
    U = closed_loop_like(6, 3.0, rng)
    prev = np.zeros(6)
    for k in range(U.shape[0] - NP):
        for V in [*_plans(U, k, rng), U[k : k + 2]]:
            out = {}
            for path in ("numpy", "compiled"):
                _on(path)
                out[path] = (oracle.plan_commands(V, prev), oracle.predict(V, 3 * DT),
                             oracle.compensate(V, prev))
            (pr, mr, cr), (pg, mg, cg) = out["numpy"], out["compiled"]
            assert np.array_equal(pr[0], pg[0]) and np.array_equal(cr, cg)
            assert _rel(pr[1], pg[1]) < 1e-14 and _rel(mr[0], mg[0]) < 1e-14
            assert np.all(pg[2] == 0.0) and np.all(mg[1] == 0.0)  # exact parameters
        plant.step(U[k], DT)
        prev = U[k]


def test_the_pairwise_sum_is_numpys() -> None:
    """The refit's sample count is ``counts.sum(axis=1)``: numpy's pairwise summation, which
    the kernel repeats in its order (bit-equal), up to the 1001 bins the config allows."""
    rng = np.random.default_rng(0)
    x = rng.normal(size=5400) * np.exp(rng.normal(size=5400) * 8.0)
    for n in [*range(1, 300), 511, 512, 999, 1001, 1024, 1800]:
        assert accel._pairwise_sum(x, 0, n) == np.sum(x[:n]), n
        rows = x[: 3 * n].reshape(3, n)
        for j in range(3):
            assert accel._pairwise_sum(rows[j], 0, n) == rows.sum(axis=1)[j], n


def test_no_actuator_kernel_compiles_in_the_loop() -> None:
    """After :func:`accel.warm`, what a controller cycle passes (a learnt model with and without
    its GP, no qd, irregular intervals, refused input, plans as lists and strided views, other
    prediction steps, the oracle) calls the kernels only with the types warm() compiled."""
    accel.warm()
    kernels = [accel.actuator_update, accel.actuator_refit, accel.actuator_commands,
               accel.actuator_roll, accel.actuator_plan]
    before = [len(k.signatures) for k in kernels]  # type: ignore[attr-defined]
    U = excitation(6, 6.0, DT, 0.1, np.random.default_rng(2))
    for gp_kernel in ("none", "squared_exponential"):
        cfg, scn = _cfg(gp_kernel, confident_samples=20)
        plant = SimPlant(cfg, scn, 0)
        m = ActuatorModel.from_config(cfg)
        oracle = oracle_actuator(plant, cfg)
        prev = np.zeros(6)
        for k in range(U.shape[0] - NP):
            obs = plant.observe()
            m.update(list(obs.q_rad), None if k % 13 == 0 else obs.qd_rad_s, prev,
                     DT * (1.5 if k % 17 == 0 else 1.0))
            if k == 50:
                m.update(obs.q_rad, obs.qd_rad_s, np.full(6, np.inf), DT)
            V = U[k : k + NP]
            for model in (m, oracle):
                model.plan_commands(V, prev)
                model.plan_commands(np.asfortranarray(V), prev[::-1].copy()[::-1], 2 * DT)
                model.predict(V.tolist())
                model.predict(np.repeat(V, 2, axis=1)[:, ::2], 2 * DT)
                model.compensate(V, list(prev))
            plant.step(U[k], DT)
            prev = U[k]
        assert np.all(m.confidence > 0.0)
        assert gp_kernel == "none" or (m.gp is not None and m.gp.n_factored > 0)
    after = [len(k.signatures) for k in kernels]  # type: ignore[attr-defined]
    assert after == before, [k.py_func.__name__ for k, a, b in zip(kernels, after, before,  # type: ignore[attr-defined]
                                                                   strict=True) if a != b]
