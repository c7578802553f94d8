"""Closed loop of the real controller and the simulated plant."""

from __future__ import annotations

import numpy as np
import pytest

from lapctl.eval.runner import evaluate, parse_strategies, run_closed_loop, run_metrics
from lapctl.exceptions import ConfigError
from lapctl.sim.scenario import Scenario, load_scenario_config
from tests.sim.helpers import DISTURBANCE_NAMES, make_scenario

ALL_ON: dict[str, dict] = {k: {} for k in DISTURBANCE_NAMES}


@pytest.fixture(scope="module")
def exit_scenario() -> Scenario:
    """The tip leaves a still camera's FoV: 51 mm from the axis at 80 mm depth (670 px > 420)."""
    return make_scenario(
        disturbances=ALL_ON,
        duration_s=4.5,
        instruments=[
            {
                "kind": "scripted",
                "id": "tool1",
                "speed_m_s": 0.02,
                "waypoints": [
                    {"p_m": [0.0, 0.0, 0.08], "dwell_s": 0.5},
                    {"p_m": [0.05, -0.01, 0.08], "dwell_s": 1.5},
                ],
            }
        ],
    )


def test_visionsafe_keeps_what_classical_loses(exit_scenario: Scenario) -> None:
    cfg = load_scenario_config(exit_scenario)
    classical = run_metrics(cfg, run_closed_loop(cfg, exit_scenario, "classical", 0), None)
    safe = run_metrics(cfg, run_closed_loop(cfg, exit_scenario, "visionsafe", 0), None)
    # Classical centres the start point and then holds still: the tip is out for the last ~2.5 s.
    assert 0.35 < classical["fovsr"] < 0.55
    assert classical["avss"] > 0.2
    assert classical["out_of_view_events"] == 1
    assert safe["fovsr"] == 1.0
    assert safe["avss"] == 0.0
    assert safe["path_length_m"] > 0.01  # it had to move the camera


def test_trace_shapes_and_twin(exit_scenario: Scenario) -> None:
    cfg = load_scenario_config(exit_scenario)
    short = exit_scenario.model_copy(update={"duration_s": 0.5})
    tr = run_closed_loop(cfg, short, "visionsafe", 1)
    nom = run_closed_loop(cfg, short, "visionsafe", 1, nominal=True)
    assert tr.t_s.shape == (50,)
    assert tr.qd_rad_s.shape == (50, 6)
    assert tr.s_true_px.shape == (50, 2)
    assert np.all(np.isfinite(tr.qd_rad_s))
    # The first cycle sees the tip at the centre in both twins (view anchor).
    np.testing.assert_allclose(tr.s_true_px[0], nom.s_true_px[0], atol=1e-6)
    met = run_metrics(cfg, tr, nom)
    assert 0.0 <= met["mae"] <= met["rmse"] + 1e-12
    assert tr.counters["plant_frames"] == 16  # 30 Hz over 0.5 s
    # The controller predicts the next point in every cycle where it has an estimate.
    has_estimate = np.isfinite(tr.s_est_px[:, 0])
    assert has_estimate[-20:].all()
    np.testing.assert_array_equal(np.isfinite(tr.s_pred_px[:, 0]), has_estimate)


def test_closed_loop_is_deterministic(exit_scenario: Scenario) -> None:
    cfg = load_scenario_config(exit_scenario)
    short = exit_scenario.model_copy(update={"duration_s": 3.0})
    a = run_closed_loop(cfg, short, "visionsafe_enhanced", 4)
    b = run_closed_loop(cfg, short, "visionsafe_enhanced", 4)
    np.testing.assert_array_equal(a.qd_rad_s, b.qd_rad_s)
    np.testing.assert_array_equal(a.s_true_px, b.s_true_px)
    assert np.any(a.qd_rad_s != 0.0)


def test_evaluate_summary(exit_scenario: Scenario) -> None:
    cfg = load_scenario_config(exit_scenario)
    short = exit_scenario.model_copy(update={"duration_s": 0.3})
    res = evaluate(cfg, short, ["classical", "visionsafe"], [0, 1], jobs=1)
    summ = res.summary()
    assert summ["seeds"] == 2
    assert set(summ["strategies"]) == {"classical", "visionsafe"}
    for stats in summ["strategies"].values():
        for key in ("fovsr", "avss", "mae", "rmse", "mac", "path_length_m", "out_of_view_events"):
            assert set(stats[key]) >= {"mean", "std"}
    assert len(res.traces) == 8


def test_parse_strategies() -> None:
    assert parse_strategies("all") == [
        "classical",
        "fully_tracking",
        "visionsafe",
        "visionsafe_enhanced",
        "oracle",
    ]
    assert parse_strategies("oracle") == ["oracle"]
    assert parse_strategies("visionsafe, classical") == ["visionsafe", "classical"]
    with pytest.raises(ConfigError, match="unknown strategy"):
        parse_strategies("visionsafe,bogus")


def test_mac_until_each_target() -> None:
    scn = make_scenario(
        duration_s=2.0,
        targets=[{"id": "A", "p_m": [0.0, 0.0, 0.08]}, {"id": "B", "p_m": [0.02, 0.0, 0.08]}],
        instruments=[
            {
                "kind": "scripted",
                "id": "tool1",
                "speed_m_s": 0.02,
                "waypoints": [
                    {"p_m": [0.0, 0.0, 0.08], "dwell_s": 0.5, "target": "A"},
                    {"p_m": [0.02, 0.0, 0.08], "dwell_s": 0.5, "target": "B"},
                ],
            }
        ],
    )
    cfg = load_scenario_config(scn)
    tr = run_closed_loop(cfg, scn, "fully_tracking", 0)
    assert tr.target[0] == "A" and tr.target[49] == "A" and tr.target[50] == "B"
    met = run_metrics(cfg, tr, None)
    inertia = np.asarray(cfg.robot.mac_inertia_diag)
    expected = float(np.sum((tr.qd_rad_s[:50] ** 2) @ inertia) * tr.dt_s)
    assert met["mac_until_A"] == pytest.approx(expected)
    assert met["mac_until_B"] == pytest.approx(met["mac"])
    assert met["mac"] > met["mac_until_A"] > 0.0


def test_software_rcm_holds_the_port_that_free_motion_levers(exit_scenario: Scenario) -> None:
    # Exact kinematics (no DH error, no payload): what the software RCM can promise. The wall
    # pushes back on whatever error there is.
    scn = exit_scenario.model_copy(update={"disturbances": make_scenario(
        disturbances={"body_wall": {}, "friction": {}, "cable_elasticity": {}}).disturbances})
    cfg = load_scenario_config(scn)
    assert cfg.robot.rcm == "software" and cfg.robot.trocar is not None
    free_cfg = cfg.model_copy(update={"robot": cfg.robot.model_copy(
        update={"rcm": "none", "trocar": None})})
    held = run_metrics(cfg, run_closed_loop(cfg, scn, "visionsafe", 0), None)
    free = run_metrics(free_cfg, run_closed_loop(free_cfg, scn, "visionsafe", 0), None)
    assert held["fovsr"] == free["fovsr"] == 1.0
    assert free["rcm_error_max_mm"] > 5.0  # the shaft levers the port by millimetres
    assert np.isnan(free["rcm_model_error_max_mm"])  # the controller knows of no port
    # The arm executes the plan late (cable lag) and not quite in the commanded direction
    # (friction); the error cost steers back each cycle, so the error stays well inside the
    # tolerance. Without that cost it rode at the tolerance and went 0.14 mm past it.
    tol_mm = cfg.robot.trocar.lateral_tolerance_m * 1e3
    assert held["rcm_model_error_max_mm"] <= 0.5 * tol_mm
    assert held["rcm_error_max_mm"] <= 0.5 * tol_mm
    no_cost = cfg.robot.trocar.model_copy(update={"error_weight": 0.0})
    cfg0 = cfg.model_copy(update={"robot": cfg.robot.model_copy(update={"trocar": no_cost})})
    riding = run_metrics(cfg0, run_closed_loop(cfg0, scn, "visionsafe", 0), None)
    assert riding["rcm_model_error_max_mm"] > tol_mm
    assert held["rcm_error_rms_mm"] <= held["rcm_error_max_mm"]


def two_tool_scenario(**extra: object) -> Scenario:
    """tool1 still at -0.011 m (-144 px), tool2 sliding out to +0.046 m (+604 px, past the 420 px
    FoV) at 80 mm depth: the midpoint stays inside the comfort disk."""
    return make_scenario(
        disturbances=ALL_ON,
        duration_s=5.0,
        instruments=[
            {"kind": "scripted", "id": "tool1", "speed_m_s": 0.01,
             "waypoints": [{"p_m": [-0.011, 0.0, 0.08]}]},
            {"kind": "scripted", "id": "tool2", "speed_m_s": 0.012,
             "waypoints": [{"p_m": [0.011, 0.0, 0.08], "dwell_s": 0.5},
                           {"p_m": [0.046, 0.0, 0.08], "dwell_s": 2.0}]},
        ],
        tracked={"mode": "virtual", "tip_id": "tool1", "tools": ["tool1", "tool2"]},
        **extra,
    )


@pytest.mark.parametrize("kinematics", [False, True])
def test_two_tools_per_tip_metrics_and_the_fixed_camera_baseline(kinematics: bool) -> None:
    extra = {"kinematics": {"enabled": True, "latency_s": 0.02, "std_m": 0.001}} if kinematics else {}
    scn = two_tool_scenario(**extra)
    cfg = load_scenario_config(scn)
    assert cfg.estimator.tools == ["tool1", "tool2"] and cfg.estimator.tracked == "virtual"
    assert cfg.estimator.instruments_latency_s == (0.02 if kinematics else 0.0)
    base = run_metrics(cfg, run_closed_loop(cfg, scn, "no_controller", 0), None)
    safe = run_metrics(cfg, run_closed_loop(cfg, scn, "visionsafe", 0), None)
    assert base["path_length_m"] == 0.0 and base["mac"] == 0.0
    # The still camera loses tool2 for about the last 2.3 s; the midpoint stays in view.
    assert base["fovsr_midpoint"] == 1.0 and base["fovsr_tool1"] == 1.0
    assert 0.4 < base["fovsr_tool2"] < 0.7
    assert base["fovsr_all_tips"] == base["fovsr_tool2"]
    # Every disturbance on: tool2 rides its barrier at r - 30 px while the estimate errs (13 px
    # image noise, 40 ms latency, 10% DH error); measured 1.000 (0.966 with a 15 px margin).
    assert safe["fovsr_tool1"] == 1.0 and safe["fovsr_midpoint"] == 1.0
    assert safe["fovsr_tool2"] >= 0.99
    assert safe["path_length_m"] > 0.005


def test_no_controller_is_a_known_strategy_but_not_in_all() -> None:
    assert "no_controller" not in parse_strategies("all")
    assert parse_strategies("no_controller,visionsafe") == ["no_controller", "visionsafe"]


def _with_adapt(cfg, **kw):  # type: ignore[no-untyped-def]
    from lapctl.config.models import TrocarAdaptConfig

    a = TrocarAdaptConfig(**{"wall_stiffness_n_per_m": 500.0, "time_constant_s": 0.1,
                             "max_offset_m": 0.02, "max_rate_m_s": 0.01,
                             "max_model_error_m": 0.001, "wrench_timeout_s": 0.05, **kw})
    tr = cfg.robot.trocar.model_copy(update={"adapt": a})
    return cfg.model_copy(update={"robot": cfg.robot.model_copy(update={"trocar": tr})})


def test_wall_force_adaptation_moves_the_pivot_onto_the_true_port(exit_scenario: Scenario) -> None:
    # Every disturbance on, the 10% DH error included: the nominal model pivots about a point
    # the true arm does not; the flange F/T sensor reads the wall's push and moves the trocar.
    cfg = load_scenario_config(exit_scenario)
    fixed = run_metrics(cfg, run_closed_loop(cfg, exit_scenario, "visionsafe", 0), None)
    acfg = _with_adapt(cfg)
    tr = run_closed_loop(acfg, exit_scenario, "visionsafe", 0)
    adapted = run_metrics(acfg, tr, None)
    assert adapted["fovsr"] == fixed["fovsr"] == 1.0
    assert fixed["rcm_error_max_mm"] > 1.0
    assert adapted["rcm_error_max_mm"] < 0.5 * fixed["rcm_error_max_mm"]
    assert adapted["rcm_error_rms_mm"] < 0.5 * fixed["rcm_error_rms_mm"]
    assert tr.counters["trocar_adapt_offset_um"] > 100  # the point moved
    # The adapted point stays within its anti-windup bound of the model's shaft.
    assert adapted["rcm_model_error_max_mm"] < 1.0 + 0.5
    # A noisy sensor (0.05 N per axis, 0.1 mm of wall displacement) still helps.
    noisy = exit_scenario.model_copy(update={"trocar": exit_scenario.trocar.model_copy(
        update={"force_sensor_std_n": 0.05})})
    n = run_metrics(acfg, run_closed_loop(acfg, noisy, "visionsafe", 0), None)
    assert n["rcm_error_max_mm"] < 0.5 * fixed["rcm_error_max_mm"]


def test_calibrated_trocar_is_what_the_nominal_model_gives(exit_scenario: Scenario) -> None:
    from lapctl.sim.plant import SimPlant

    cfg = load_scenario_config(exit_scenario)
    exact = exit_scenario.model_copy(update={"disturbances": make_scenario(
        disturbances={"body_wall": {}}).disturbances})
    p = SimPlant(cfg, exact, 0)
    est = p.calibrated_trocar()
    # Exact kinematics: the lines meet at the true port (encoder noise 0.1 mrad only).
    assert np.linalg.norm(est.p_trocar_in_base_m - p.true_rcm.p_trocar_in_base_m) < 2e-4
    assert est.residual_rms_m < 1e-4
    # 10% DH error: the nominal model's shaft lines of a true pivot do not meet.
    d = SimPlant(cfg, exit_scenario, 0).calibrated_trocar()
    assert d.residual_rms_m > 5e-4
    scn = exit_scenario.model_copy(update={"trocar": exit_scenario.trocar.model_copy(
        update={"controller_point": "calibrated"})})
    tr = run_closed_loop(cfg, scn, "visionsafe", 0)
    assert tr.counters["trocar_calibration_residual_um"] == round(1e6 * d.residual_rms_m)


def test_tracking_preset_holds_the_insertion_under_the_software_rcm(exit_scenario: Scenario) -> None:
    # fully_tracking's image objective leaves the zoom free: the plan slid the scope 42 mm
    # along its shaft (on paper-sim into the tissue: the lens 7 mm from the tip, the keypoints
    # dropped, the view lost). The insertion cost holds it where autonomy started.
    cfg = load_scenario_config(exit_scenario)
    assert cfg.robot.trocar is not None and cfg.robot.trocar.insertion_weight > 0.0
    free_tr = cfg.robot.trocar.model_copy(update={"insertion_weight": 0.0})
    free = cfg.model_copy(update={"robot": cfg.robot.model_copy(update={"trocar": free_tr})})
    held = run_metrics(cfg, run_closed_loop(cfg, exit_scenario, "fully_tracking", 0), None)
    drift = run_metrics(free, run_closed_loop(free, exit_scenario, "fully_tracking", 0), None)
    assert drift["insertion_change_max_mm"] > 30.0
    assert held["insertion_change_max_mm"] < 10.0
    assert held["fovsr"] == 1.0
