"""Joint limits the short horizon cannot see coming (lapctl.vpc.constraints.brake_joint_limits).

The dVRK ECM's insertion joint (0.06 m/s, 0.06 m/s^2: 1 s and 30 mm to stop) behind a 0.1 s
horizon: on paper-sim the plan retracted the scope onto its limit still moving, the next QPs had
no solution and the supervisor faulted on 10 solver failures in a row. These tests rebuild that
cycle, check the QP now has a solution that brakes, and close a loop on one slow joint.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lapctl.bench.reference import build_qp
from lapctl.config import LapctlConfig, load_config
from lapctl.eval.runner import lockstep_config
from lapctl.vpc import VpcInputs, make_workspace
from lapctl.vpc import constraints as cons
from lapctl.vpc.lean import QpBuilder
from tests.vpc.problems import make_inputs, make_params

ROOT = Path(__file__).resolve().parents[2]
INS = 2  # the ECM's insertion joint (prismatic, m)


def ecm_cfg() -> LapctlConfig:
    return lockstep_config(load_config(ROOT / "configs" / "robots" / "dvrk-ecm.toml"))


def _inputs(cfg: LapctlConfig, q: np.ndarray, u_prev: np.ndarray) -> VpcInputs:
    return make_inputs(cfg, (700.0, 560.0), (40.0, 10.0), q=q, u_prev=u_prev)


def _solve(strategy: str, cfg: LapctlConfig, x: VpcInputs, lean: bool = True) -> np.ndarray | None:
    p = make_params(strategy, cfg)
    qp = QpBuilder(p).build(x) if lean else build_qp(p, x)
    sol = make_workspace("daqp").solve(qp)
    return None if not sol.found else np.asarray(sol.x)[: p.n]


def _no_brake(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(cons, "brake_joint_limits", lambda *a, **k: False)


# The cycle of the ECM's fault (paper-sim, visionsafe_enhanced, seed 0, cycle 1225): the
# insertion 0.48 mm above its limit (q_min + margin = 0.03 m) retracting at 7.3 mm/s.
Q_FAULT = np.array([0.07876, 0.03787, 0.03048, -0.00073])
U_FAULT = np.array([-0.00306, 0.01887, -0.00729, 0.00003])


@pytest.mark.parametrize("lean", [True, False])
def test_the_faulting_cycle_has_a_solution_that_brakes(
        lean: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = ecm_cfg()
    x = _inputs(cfg, Q_FAULT, U_FAULT)
    u = _solve("visionsafe_enhanced", cfg, x, lean)
    assert u is not None
    a = cfg.robot.qdd_max_rad_s2[INS]
    d = Q_FAULT[INS] - (cfg.robot.q_min_rad[INS] + cfg.robot.joint_limit_margin_rad)
    # It moves toward the limit faster than the braking speed allows (5.4 mm/s at 0.48 mm):
    # the plan brakes as hard as qdd_max lets it this cycle.
    assert -np.sqrt(2 * cons.BRAKE_SHARE * a * d) > U_FAULT[INS] + a / cfg.loop.rate_hz
    assert u[INS] == pytest.approx(U_FAULT[INS] + a / cfg.loop.rate_hz, abs=1e-9)
    # The same cycle without the braking bounds: no solution (the fault's cause).
    _no_brake(monkeypatch)
    assert _solve("visionsafe_enhanced", cfg, x, lean) is None


@pytest.mark.parametrize("strategy", ["fully_tracking", "visionsafe"])
def test_past_the_limit_at_rest_the_plan_moves_back(
        strategy: str, monkeypatch: pytest.MonkeyPatch) -> None:
    # The arm's lag carried the insertion 0.1 mm past q_min + margin: the joint rows asked for
    # 0.01 m/s back within one 10 ms step, the acceleration rows allow 0.6 mm/s.
    cfg = ecm_cfg()
    q = Q_FAULT.copy()
    q[INS] = cfg.robot.q_min_rad[INS] + cfg.robot.joint_limit_margin_rad - 1e-4
    x = _inputs(cfg, q, np.zeros(4))
    u = _solve(strategy, cfg, x)
    assert u is not None
    assert 0.0 <= u[INS] <= cfg.robot.qdd_max_rad_s2[INS] / cfg.loop.rate_hz + 1e-9
    _no_brake(monkeypatch)
    assert _solve(strategy, cfg, x) is None


def test_far_from_the_limits_the_qp_is_unchanged() -> None:
    cfg = ecm_cfg()
    p = make_params("visionsafe", cfg)
    x = _inputs(cfg, np.array(cfg.robot.q_home_rad), np.zeros(4))
    qp = build_qp(p, x)
    lo, hi = qp.l.copy(), qp.u.copy()
    n, Np = p.n, p.Np
    changed = cons.brake_joint_limits(p, x, np.ones((Np, p.Nc)), p.qd_max_rad_s,
                                      lo[: n * Np].reshape(Np, n), hi[: n * Np].reshape(Np, n),
                                      lo[n * Np : n * Np + n], hi[n * Np : n * Np + n])
    assert not changed
    np.testing.assert_array_equal(lo, qp.l)
    np.testing.assert_array_equal(hi, qp.u)


def test_a_slow_joint_driven_at_its_limit_brakes_without_a_failure(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Closed loop on the insertion alone: fully_tracking pulls the image point toward the
    centre by retracting (the point's image moves with the insertion only), and the centre lies
    40 mm beyond the joint's limit. The joint follows the command through a 50 ms lag."""
    cfg = ecm_cfg()
    p = make_params("fully_tracking", cfg)
    f = cfg.camera.f_px
    lo_lim = cfg.robot.q_min_rad[INS] + cfg.robot.joint_limit_margin_rad

    def run(brake: bool) -> tuple[int, float, float]:
        if not brake:
            _no_brake(monkeypatch)
        b = QpBuilder(p)
        ws = make_workspace("daqp")
        dt = 1.0 / cfg.loop.rate_hz
        q = np.array(cfg.robot.q_home_rad)
        q[INS] = lo_lim + 0.02  # 20 mm above the limit
        J = np.zeros((2, 4))
        J[0, INS] = 10.0  # f-units per m: the image point moves with the insertion only
        q_centre = lo_lim - 0.04  # where the point would be centred: 40 mm past the limit
        u_prev = np.zeros(4)
        v = np.zeros(4)
        fails, q_lowest, v_fastest = 0, q[INS], 0.0
        for _ in range(300):
            s0 = J[0, INS] * (q[INS] - q_centre)
            x = make_inputs(cfg, (cfg.fov_center_px[0] + f * s0, cfg.fov_center_px[1]),
                            q=q.copy(), u_prev=u_prev)
            x = VpcInputs(**{**x.__dict__, "J": J})
            sol = ws.solve(b.build(x))
            if sol.found:
                u = np.asarray(sol.x)[:4]
            else:
                fails += 1
                u = np.zeros(4)  # the tick's stop
            u_prev = u
            v += (u - v) * (dt / 0.05)  # the arm's lag behind the command
            q = q + dt * v
            q_lowest = min(q_lowest, q[INS])
            v_fastest = max(v_fastest, -v[INS])
        return fails, q_lowest, v_fastest

    fails, q_lowest, v_fastest = run(brake=True)
    assert fails == 0
    assert v_fastest > 0.01  # it did retract fast (1 cm/s or more) toward the limit
    assert q_lowest > lo_lim - 2e-4  # and stopped there, within 0.2 mm of it
    fails_before, _, _ = run(brake=False)
    assert fails_before > 0
