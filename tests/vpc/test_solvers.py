"""Native solver workspaces against independent solvers through qpsolvers."""

from __future__ import annotations

import numpy as np
import pytest

from lapctl.bench.reference import build_qp
from lapctl.vpc import PRESETS, make_workspace
from tests.vpc.problems import default_cfg, make_params, random_inputs

REFERENCES = ["quadprog", "clarabel"]
# Largest allowed difference to the references [rad/s]. DAQP (active set) lands on the same
# vertex as quadprog to ~1e-12 (clarabel, an interior point, is itself ~5e-6 away).
# PIQP (proximal interior point) stops up to ~7e-5 rad/s away on
# about one problem in ten even at eps_abs 1e-10: 1e-6 rad per 10 ms step, far below what the
# arm resolves; measured in docs/performance.md.
TOLERANCE = {"daqp": 2e-5, "piqp": 2e-4}


@pytest.mark.parametrize("strategy", list(PRESETS))
@pytest.mark.parametrize("solver", ["daqp", "piqp"])
def test_workspace_matches_independent_solvers(strategy: str, solver: str) -> None:
    cfg = default_cfg()
    p = make_params(strategy, cfg)
    rng = np.random.default_rng(7)
    ws = make_workspace(solver)
    refs = {name: make_workspace(name) for name in REFERENCES}
    worst = 0.0
    for _ in range(12):
        x = random_inputs(cfg, rng)
        qp = build_qp(p, x)
        sol = ws.solve(qp)  # reused workspace: exercises the update path
        assert sol.found, sol.extras
        for name, ref in refs.items():
            rsol = ref.solve(qp)
            assert rsol.found, name
            diff = float(np.max(np.abs(sol.x - rsol.x)))
            worst = max(worst, diff)
            # Input part: rad/s; agreement far below anything that matters on the robot.
            # Clarabel (interior point) is itself within 6e-5 of quadprog since the RCM error
            # cost (DAQP and quadprog agree to 1e-14), so it is held to 1e-4.
            tol = max(TOLERANCE[solver], 1e-4) if name == "clarabel" else TOLERANCE[solver]
            assert diff < tol, (name, diff)
    assert worst < max(TOLERANCE[solver], 1e-4)


def test_solution_satisfies_constraints_and_bounds() -> None:
    cfg = default_cfg()
    p = make_params("visionsafe_enhanced", cfg)
    rng = np.random.default_rng(3)
    ws = make_workspace("daqp")
    for _ in range(30):
        qp = build_qp(p, random_inputs(cfg, rng))
        sol = ws.solve(qp)
        assert sol.found
        Ax = qp.A @ sol.x
        assert np.all(Ax <= qp.u + 1e-7)
        assert np.all(Ax >= qp.l - 1e-7)
        assert np.all(sol.x >= qp.lb - 1e-9) and np.all(sol.x <= qp.ub + 1e-9)


def test_scaling_does_not_change_the_solution() -> None:
    cfg = default_cfg()
    p = make_params("visionsafe", cfg)
    x = random_inputs(cfg, np.random.default_rng(11))
    a = make_workspace("quadprog").solve(build_qp(p, x, scale=True))
    b = make_workspace("quadprog").solve(build_qp(p, x, scale=False))
    assert a.found and b.found
    np.testing.assert_allclose(a.x[: p.nu], b.x[: p.nu], atol=1e-6)


def test_failure_is_reported_not_raised() -> None:
    cfg = default_cfg()
    p = make_params("classical", cfg)
    qp = build_qp(p, random_inputs(cfg, np.random.default_rng(0)))
    # Contradictory rows: no slack can help (the classical preset has no soft rows).
    qp.l[0], qp.u[0] = 1.0, -1.0
    for name in ["daqp", "piqp"]:
        sol = make_workspace(name).solve(qp)
        assert not sol.found
        assert "solve_us" in sol.extras
