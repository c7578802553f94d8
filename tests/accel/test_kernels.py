"""The compiled kernels (lapctl.accel) against the numpy code they replace, on the same inputs:
DH frames and Jacobians (standard, modified, prismatic joints), the GP posterior (SE, SE x
linear, lag prior mean, growing data), and the switch itself."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from lapctl import accel
from lapctl.kinematics.dh import DHArm
from tests.gp.test_lag_inputs import D, _cfg, _samples

pytestmark = pytest.mark.skipif(not accel.AVAILABLE, reason="numba is not installed")


@pytest.fixture(autouse=True)
def _restore() -> Iterator[None]:
    old = accel.set_enabled(True)
    yield
    accel.set_enabled(old)


def _both(fn):  # type: ignore[no-untyped-def]
    accel.set_enabled(False)
    ref = fn()
    accel.set_enabled(True)
    got = fn()
    return ref, got


def _arm(rng: np.random.Generator, convention: str, prismatic: list[bool]) -> DHArm:
    n = len(prismatic)
    return DHArm(a_m=rng.uniform(-0.5, 0.5, n), d_m=rng.uniform(-0.3, 0.3, n),
                 alpha_rad=rng.uniform(-np.pi, np.pi, n),
                 theta_offset_rad=rng.uniform(-np.pi, np.pi, n),
                 prismatic=np.array(prismatic), convention=convention)


@pytest.mark.parametrize("convention", ["standard", "modified"])
@pytest.mark.parametrize("prismatic", [[False] * 6, [False, False, True, False, False, False, True]])
def test_dh_frames_and_jacobian_equal_numpy(convention: str, prismatic: list[bool]) -> None:
    rng = np.random.default_rng(len(prismatic) + len(convention))
    T_tool = np.eye(4)
    T_tool[:3, 3] = [0.01, -0.02, 0.2]
    for _ in range(20):
        arm = _arm(rng, convention, prismatic)
        q = rng.uniform(-np.pi, np.pi, arm.n)
        (F0, T0, J0), (F1, T1, J1) = _both(
            lambda arm=arm, q=q: (arm.frames(q), *arm.fk_and_jacobian(q, T_tool)))
        np.testing.assert_allclose(F1, F0, rtol=0, atol=1e-14)
        np.testing.assert_allclose(T1, T0, rtol=0, atol=1e-14)
        np.testing.assert_allclose(J1, J0, rtol=0, atol=1e-14)
        # a list and a strided view are accepted as the numpy path accepts them
        _, Jl = _both(lambda arm=arm, q=q: arm.jacobian(list(q)))
        _, Jv = _both(lambda arm=arm, q=q: arm.jacobian(np.repeat(q, 2)[::2]))
        np.testing.assert_array_equal(Jl, Jv)


@pytest.mark.parametrize("kernel", ["squared_exponential", "se_linear_u"])
@pytest.mark.parametrize("prior_mean", ["zero", "lag"])
def test_gp_predict_equals_numpy(kernel: str, prior_mean: str) -> None:
    from lapctl.gp import ResidualGP

    rng = np.random.default_rng(7)
    gp = ResidualGP(_cfg(kernel=kernel, prior_mean=prior_mean), n_inputs=D)
    Zd, Yd = _samples(rng, 45)
    gp.set_offline(Zd[:20], Yd[:20])
    checked = 0
    for z, y in zip(Zd[20:], Yd[20:], strict=True):
        gp.add_sample(z, y)  # the factor changes size and slots: each n is checked
        Z, _ = _samples(rng, 10)
        Z[:3] *= 6.0  # far from the data: variance near the prior
        (m0, v0), (m1, v1) = _both(lambda Z=Z: gp.predict(Z))
        scale = max(float(np.max(np.abs(m0))), 1e-12)
        np.testing.assert_allclose(m1, m0, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(v1, v0, rtol=0, atol=1e-12 * float(np.max(np.abs(v0))))
        assert np.all(v1 >= 0.0)
        checked += 1
    assert checked == 25


def test_switch_and_environment() -> None:
    import subprocess
    import sys

    assert accel.set_enabled(False) in (True, False)
    assert not accel.enabled()
    accel.set_enabled(True)
    assert accel.enabled()
    code = ("import sys; from lapctl import accel; from lapctl.kinematics.dh import DHArm; "
            "from lapctl.vpc.lean import QpBuilder; from lapctl.gp import ResidualGP; "
            "a = ['numba' in sys.modules]; "
            "print(a + [accel.enabled(), 'numba' in sys.modules])")
    off = subprocess.run([sys.executable, "-c", code], env={"LAPCTL_NUMBA": "0", "PATH": ""},
                         capture_output=True, text=True, check=True)
    assert off.stdout.strip() == "[False, False, False]"
    # Nothing imported or compiled before the first enabled() / warm() (a process that never
    # reaches a kernel pays nothing); from then on the kernels are in use.
    on = subprocess.run([sys.executable, "-c", code], env={"PATH": ""},
                        capture_output=True, text=True, check=True)
    assert on.stdout.strip() == "[False, True, True]"


@pytest.mark.parametrize("prior_mean", ["zero", "lag"])
def test_fused_gp_horizon_equals_numpy(prior_mean: str) -> None:
    from lapctl.gp import ResidualGP
    from lapctl.gp.horizon import gp_horizon

    rng = np.random.default_rng(11)
    gp = ResidualGP(_cfg(prior_mean=prior_mean), n_inputs=D)
    Zd, Yd = _samples(rng, 40)
    gp.set_offline(Zd, Yd)
    gated = capped = 0
    for k in range(40):
        Z, _ = _samples(rng, 10)
        Z[: k % 4] *= 8.0
        nom = rng.normal(0.0, 0.02 * (k % 3), (10, 2))
        real = None if k % 2 else rng.normal(0.0, 0.02, (10, 2))
        S0 = np.array([[2e-5, 3e-6], [3e-6, 1e-5]])
        ref, got = _both(lambda Z=Z, nom=nom, real=real, S0=S0: gp_horizon(
            gp, Z, nom, real, S0, 0.01, 0.5, 0.5, 1e-4))
        for a, b in zip(ref, got, strict=True):
            np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-15)
        mu_raw, var = gp.predict(Z)
        gated += int(np.any(1.0 - var / gp.prior_variance(Z) < 0.5))
        capped += int(np.any(np.linalg.norm(got[0], axis=1) < np.linalg.norm(mu_raw, axis=1) - 1e-12))
    assert gated > 0 and capped > 0


def test_no_kernel_compiles_in_the_loop() -> None:
    # After warm(), closed loops of every preset, with and without the trocar, and a lockstep
    # eval run call the kernels only with the types warm() compiled: a new signature would be a
    # compile (seconds) inside a tick.
    from lapctl.bench import cycle as cyc
    from lapctl.eval.runner import evaluate
    from lapctl.sim.scenario import load_scenario, load_scenario_config, scenario_with
    from tests.vpc.problems import default_cfg, no_trocar_cfg

    accel.set_enabled(True)
    accel.warm()
    kernels = [accel.dh_frames, accel.dh_jacobian, accel.gp_predict, accel.gp_horizon,
               accel.qp_build]
    before = [len(k.signatures) for k in kernels]  # type: ignore[attr-defined]
    for cfg in (default_cfg(), no_trocar_cfg()):
        for preset in ("classical", "fully_tracking", "visionsafe", "visionsafe_enhanced"):
            run = cyc.make_run(cfg, preset, "daqp", cyc.gp_offline_set(cfg), None, seed=1,
                               record=False)
            run.run(40)
    scn = scenario_with(load_scenario("paper-sim"), duration_s=0.5)
    evaluate(load_scenario_config(scn), scn, ["visionsafe_enhanced"], [0], jobs=1)
    after = [len(k.signatures) for k in kernels]  # type: ignore[attr-defined]
    assert after == before, [k.py_func.__name__ for k, a, b in zip(kernels, after, before,  # type: ignore[attr-defined]
                                                                   strict=True) if a != b]


def test_kernels_compile_without_a_writable_cache_directory() -> None:
    """The deployed unit's ProtectSystem=strict makes site-packages read-only: with no cache
    directory numba refuses ``cache=True`` ("no locator available"); the kernels are then
    compiled in memory with a warning, and the controller still gets them."""
    import subprocess
    import sys

    code = (
        "import logging, sys\n"
        "from numba.core import caching\n"
        "impl = getattr(caching, 'CacheImpl', None) or caching._CacheImpl\n"
        "impl._locator_classes = []  # no directory is writable\n"
        "logging.basicConfig(level=logging.WARNING)\n"
        "from lapctl import accel\n"
        "accel.warm()\n"
        "assert accel.enabled(), 'kernels not enabled'\n"
        "print(len(accel._uncached), len(accel._KERNELS))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    n_uncached, n_kernels = map(int, r.stdout.split())
    assert n_uncached == n_kernels > 0
    assert "no writable cache directory" in r.stderr
