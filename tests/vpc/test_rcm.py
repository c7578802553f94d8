"""Software-RCM rows: every prediction step within the tolerance, a second solver, the gap order."""

from __future__ import annotations

import numpy as np
import pytest

from lapctl.bench.reference import build_qp
from lapctl.vpc import make_workspace
from lapctl.vpc.prediction import blocking_counts, joint_map
from lapctl.vpc.rcm import RCM_APOTHEM, RCM_NORMALS, rcm_steps
from tests.vpc.problems import default_cfg, make_inputs, make_params, rcm_model_at


def _linearized_errors(p, x, U):  # type: ignore[no-untyped-def]
    """(Np, 2) lateral [mm] and (Np,) insertion [mm] of every step, from the joint map."""
    Aq = joint_map(blocking_counts(p.Np, p.Nc), p.n, p.dt_s)
    dq = (Aq @ U).reshape(p.Np, p.n)
    lin = x.rcm
    return lin.e0_mm + dq @ lin.J_mm.T, lin.d0_mm + dq @ lin.Jd_mm


def test_rows_on_a_few_steps_bound_every_step() -> None:
    assert list(rcm_steps(10, 5)) == [1, 2, 3, 4, 5, 10]
    cfg = default_cfg()
    p = make_params("visionsafe", cfg)
    assert p.rcm is not None
    x = make_inputs(cfg, (900.0, 600.0), drift_px_s=(200.0, 0.0))
    qp = build_qp(p, x, scale=False)
    rows = qp.rows["rcm"]
    rng = np.random.default_rng(3)
    feasible = 0
    for _ in range(3000):
        U = rng.uniform(-0.3, 0.3, p.nu) * rng.uniform(0.0, 0.1)
        xx = np.concatenate([U, np.zeros(p.nx - p.nu)])
        ok = bool(np.all(qp.A[rows] @ xx <= qp.u[rows] + 1e-12))
        E, D = _linearized_errors(p, x, U)
        # Exactly the inscribed polygon at every step, not just at the rows' steps.
        in_polygon = np.all(p.rcm.tolerance_mm * RCM_APOTHEM + 1e-9 >= E @ RCM_NORMALS.T)
        in_range = np.all((p.rcm.insertion_min_mm - 1e-9 <= D) & (p.rcm.insertion_max_mm + 1e-9 >= D))
        assert ok == bool(in_polygon and in_range)
        if ok:
            feasible += 1
            assert np.max(np.linalg.norm(E, axis=1)) <= p.rcm.tolerance_mm + 1e-9
    assert 100 < feasible < 2900  # both cases were exercised


@pytest.mark.parametrize("reference", ["quadprog", "clarabel"])
def test_solution_matches_a_second_solver_and_holds_the_rcm(reference: str) -> None:
    cfg = default_cfg()
    p = make_params("visionsafe_enhanced", cfg)
    # A point escaping fast at the edge: the unconstrained optimum would lever the port.
    x = make_inputs(cfg, (640 + 400.0, 512 + 50.0), drift_px_s=(300.0, 60.0), sigma=0.005)
    qp = build_qp(p, x)
    a = make_workspace("daqp").solve(qp)
    b = make_workspace(reference).solve(qp)
    assert a.found and b.found
    np.testing.assert_allclose(a.x[: p.nu], b.x[: p.nu], atol=2e-5)
    E, _ = _linearized_errors(p, x, a.x[: p.nu])
    assert np.max(np.linalg.norm(E, axis=1)) <= p.rcm.tolerance_mm + 1e-6
    assert a.x[-1] < 1e-7  # the RCM slack stays unused when the port is on the shaft
    # Without the rows the same cycle moves the shaft off the trocar within the horizon.
    free = make_params("visionsafe_enhanced", cfg, rcm=None)
    c = make_workspace("daqp").solve(build_qp(free, x))
    E_free, _ = _linearized_errors(p, x, c.x[: p.nu])
    assert np.max(np.linalg.norm(E_free, axis=1)) > 3 * p.rcm.tolerance_mm


def test_an_offset_trocar_uses_the_rcm_slack_and_steers_back() -> None:
    cfg = default_cfg()
    p = make_params("visionsafe", cfg)
    # The port 1 mm off the shaft (beyond the 0.3 mm tolerance): feasible only with the slack,
    # and the plan moves the shaft toward the port.
    m = rcm_model_at(cfg, np.asarray(cfg.robot.q_home_rad))
    side = 1e-3 * m.state(np.asarray(cfg.robot.q_home_rad)).basis[:, 0]
    x = make_inputs(cfg, (640 + 300.0, 512.0), trocar_offset_m=tuple(side))
    assert np.linalg.norm(x.rcm.e0_mm) == pytest.approx(1.0, rel=1e-9)
    sol = make_workspace("daqp").solve(build_qp(p, x))
    assert sol.found and sol.x[-1] > 0.0
    E, _ = _linearized_errors(p, x, sol.x[: p.nu])
    assert np.linalg.norm(E[-1]) < np.linalg.norm(x.rcm.e0_mm)


def test_first_step_gap_is_second_order() -> None:
    cfg = default_cfg()
    q0 = np.asarray(cfg.robot.q_home_rad)
    m = rcm_model_at(cfg, q0)
    st = m.state(q0)
    u = np.array([0.2, -0.25, 0.15, 0.3, -0.2, 0.25])
    gaps = []
    for dt in (0.04, 0.02, 0.01, 0.005):
        dq = dt * u
        e_exact, _ = m.error(q0 + dq)
        gaps.append(float(np.linalg.norm(e_exact - (st.lateral_m + st.J_lateral @ dq))))
    ratios = [gaps[i] / gaps[i + 1] for i in range(3)]
    assert all(3.6 < r < 4.4 for r in ratios), (gaps, ratios)
    assert gaps[2] < 1e-5  # at the 10 ms step and full speed: 3% of the 0.3 mm tolerance


def test_error_cost_is_the_sum_of_squared_planned_errors() -> None:
    from lapctl.vpc.build import structure
    from lapctl.vpc.rcm import rcm_cost

    cfg = default_cfg()
    p = make_params("visionsafe", cfg)
    assert p.rcm is not None and p.rcm.weight > 0.0
    m = rcm_model_at(cfg, np.asarray(cfg.robot.q_home_rad))
    side = 4e-4 * m.state(np.asarray(cfg.robot.q_home_rad)).basis[:, 1]
    x = make_inputs(cfg, (900.0, 600.0), trocar_offset_m=tuple(side))
    P, c = rcm_cost(p, x, structure(p).C)
    rng = np.random.default_rng(5)
    steps = rcm_steps(p.Np, p.Nc) - 1
    for _ in range(5):
        U = rng.uniform(-0.2, 0.2, p.nu)
        E, _ = _linearized_errors(p, x, U)
        direct = p.rcm.weight * float(np.sum(E[steps] ** 2))
        const = p.rcm.weight * len(steps) * float(x.rcm.e0_mm @ x.rcm.e0_mm)
        assert 0.5 * U @ P @ U + c @ U + const == pytest.approx(direct, rel=1e-10)


def test_insertion_cost_is_the_sum_of_squared_insertion_changes() -> None:
    from dataclasses import replace

    from lapctl.vpc.build import structure
    from lapctl.vpc.rcm import rcm_cost

    cfg = default_cfg()
    p0 = make_params("fully_tracking", cfg)
    assert p0.rcm is not None
    p = replace(p0, rcm=replace(p0.rcm, weight=0.3, insertion_weight=0.02))
    x0 = make_inputs(cfg, (900.0, 600.0))
    x = replace(x0, rcm=replace(x0.rcm, d_ref_mm=x0.rcm.d0_mm - 4.0))
    x0 = replace(x0, rcm=replace(x0.rcm, d_ref_mm=float("nan")))
    P, c = rcm_cost(p, x, structure(p).C)
    rng = np.random.default_rng(6)
    steps = rcm_steps(p.Np, p.Nc) - 1
    for _ in range(5):
        U = rng.uniform(-0.2, 0.2, p.nu)
        E, D = _linearized_errors(p, x, U)
        direct = 0.3 * float(np.sum(E[steps] ** 2)) + 0.02 * float(
            np.sum((D[steps] - x.rcm.d_ref_mm) ** 2))
        const = len(steps) * (0.3 * float(x.rcm.e0_mm @ x.rcm.e0_mm) + 0.02 * 16.0)
        assert 0.5 * U @ P @ U + c @ U + const == pytest.approx(direct, rel=1e-10)
    with pytest.raises(ValueError, match="d_ref_mm"):
        rcm_cost(p, x0, structure(p).C)  # no reference insertion given
    # The lean builder carries the same cost.
    from lapctl.vpc.lean import QpBuilder

    ref, lean = build_qp(p, x, scale=False), QpBuilder(p, scale=False).build(x)
    np.testing.assert_allclose(lean.P, ref.P, rtol=0, atol=1e-12 * np.max(np.abs(ref.P)))
    np.testing.assert_allclose(lean.c, ref.c, rtol=0, atol=1e-12 * np.max(np.abs(ref.c)))
