"""The one-pass builder (lapctl.vpc.lean.QpBuilder) gives the reference build_qp's QP, and the
controller's QP is that QP; the second-solver check runs on the builder's QP. Each test runs
with the compiled build kernel (lapctl.accel.qp_build, where numba is installed) and without."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lapctl.bench.reference import build_qp
from lapctl.controller.controller import Controller
from lapctl.vpc import QP, make_workspace
from lapctl.vpc.lean import QpBuilder
from tests.accel.paths import kernel_path  # noqa: F401  (every test on both kernel paths)
from tests.vpc.problems import default_cfg, make_params, no_trocar_cfg, random_inputs
from tests.vpc.test_tip_barrier import tip_inputs, with_tips

RNG = np.random.default_rng(16)
STRATEGIES = ("classical", "fully_tracking", "visionsafe", "visionsafe_enhanced")


def assert_same_qp(a: QP, b: QP, rtol: float = 1e-13) -> None:
    """Same rows, same finite entries (to rounding: a few products are regrouped), same infs."""
    assert a.rows == b.rows
    for f in ("P", "c", "A", "l", "u", "lb", "ub", "S0", "Gamma"):
        x, y = getattr(a, f), getattr(b, f)
        assert x.shape == y.shape, f
        fin = np.isfinite(x)
        np.testing.assert_array_equal(fin, np.isfinite(y), err_msg=f)
        np.testing.assert_array_equal(x[~fin], y[~fin], err_msg=f)
        scale = max(float(np.max(np.abs(x[fin]), initial=0.0)), 1e-300)
        np.testing.assert_allclose(y[fin], x[fin], rtol=0.0, atol=rtol * scale, err_msg=f)


@pytest.mark.parametrize("trocar", [True, False])
@pytest.mark.parametrize("strategy", STRATEGIES)
@pytest.mark.parametrize("scale", [True, False])
def test_builder_equals_reference(strategy: str, trocar: bool, scale: bool) -> None:
    cfg = default_cfg() if trocar else no_trocar_cfg()
    p = make_params(strategy, cfg)
    b = QpBuilder(p, scale=scale)
    for _ in range(12):  # the builder's arrays are reused: every cycle must be complete
        x = random_inputs(cfg, RNG)
        x = dataclasses.replace(x, s_bar=x.s_bar + RNG.normal(0.0, 0.05, x.s_bar.shape))
        assert_same_qp(build_qp(p, x, scale=scale), b.build(x))


def test_builder_equals_reference_in_the_generic_cases() -> None:
    """Polygon CBF, per-tip barriers (active and inert slots), target tracking with its own
    Jacobian, a point at the centre (chance rows inert)."""
    cfg = default_cfg()
    for strategy in ("visionsafe", "visionsafe_enhanced"):
        pp = make_params(strategy, cfg, cbf_form="polygon")
        bp = QpBuilder(pp)
        pt = make_params(strategy, cfg, n_tips=2)
        bt = QpBuilder(pt)
        for k in range(6):
            x = random_inputs(cfg, RNG)
            assert_same_qp(build_qp(pp, x), bp.build(x))
            U = RNG.uniform(-0.02, 0.02, pt.nu)
            t1 = tip_inputs(cfg, pt, x, (900.0, 600.0), (120.0, -30.0), U, sigma=0.01)
            t2 = tip_inputs(cfg, pt, x, (400.0, 300.0), (-50.0, 80.0), U, sigma=0.02)
            if k % 2:
                t2 = dataclasses.replace(t2, active=False)
            xt = with_tips(x, (t1, t2))
            assert_same_qp(build_qp(pt, xt), bt.build(xt))
    p = make_params("classical", cfg)
    b = QpBuilder(p)
    x = random_inputs(cfg, RNG)
    xt = dataclasses.replace(x, target=x.s0 + 0.05, J_target=x.J * 1.1)
    assert_same_qp(build_qp(p, xt), b.build(xt))
    assert_same_qp(build_qp(p, x), b.build(x))  # no target: the point itself
    pc = make_params("visionsafe_enhanced", cfg)
    x0 = dataclasses.replace(x, s_bar=np.zeros_like(x.s_bar))
    assert_same_qp(build_qp(pc, x0), QpBuilder(pc).build(x0))


@pytest.mark.parametrize("strategy", ["visionsafe", "visionsafe_enhanced"])
def test_builder_qp_solved_by_daqp_and_quadprog_agree(strategy: str) -> None:
    cfg = default_cfg()
    p = make_params(strategy, cfg)
    b = QpBuilder(p)
    ws, ref = make_workspace("daqp"), make_workspace("quadprog")
    for _ in range(8):
        qp = b.build(random_inputs(cfg, RNG))
        a, r = ws.solve(qp), ref.solve(qp)
        assert a.found and r.found
        assert float(np.max(np.abs(a.x - r.x))) < 2e-5


class _Capture:
    """A workspace that keeps a copy of every QP and solves it with DAQP."""

    name = "daqp"

    def __init__(self) -> None:
        self.inner = make_workspace("daqp")
        self.qps: list[QP] = []

    def solve(self, qp: QP):  # type: ignore[no-untyped-def]
        from lapctl.bench.cycle import copy_qp

        self.qps.append(copy_qp(qp))
        return self.inner.solve(qp)

    def reset(self) -> None:
        self.inner.reset()


def test_controller_builds_the_reference_qp() -> None:
    """The controller's QP of a cycle is build_qp's QP of that cycle's inputs."""
    from lapctl.vpc import problem

    cfg = default_cfg()
    ctl = Controller(cfg, "visionsafe_enhanced")
    cap = _Capture()
    ctl.ws = cap  # type: ignore[assignment]
    seen: list[problem.VpcInputs] = []
    orig = ctl.planner.builder.build

    def build(x: problem.VpcInputs) -> QP:
        seen.append(x)
        return orig(x)

    ctl.planner.builder.build = build  # type: ignore[method-assign]
    from lapctl.bench.scene import CircleScene, SceneLoop

    loop = SceneLoop(cfg, ctl, CircleScene(cfg, seed=3))
    for _ in range(300):
        loop.step()
    assert len(seen) > 50 and len(cap.qps) == len(seen)
    for x, qp in zip(seen, cap.qps, strict=True):
        assert_same_qp(build_qp(ctl.params, x), qp)
