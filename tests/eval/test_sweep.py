"""The mismatch sweep: scaling of the disturbances, the grid, the nominal twin run once."""

from __future__ import annotations

import math

import pytest

from lapctl.eval import sweep
from lapctl.sim.scenario import load_scenario, load_scenario_config, scenario_with


def test_scaled_disturbances_numbers() -> None:
    d = load_scenario("paper-sim").disturbances
    x2 = sweep.scaled_disturbances(d, 2.0, image_noise=False)
    assert x2.dh_perturbation.rel == pytest.approx(2 * d.dh_perturbation.rel)
    assert x2.friction.coulomb_rad_s == pytest.approx(2 * d.friction.coulomb_rad_s)
    assert x2.friction.viscous_ratio == pytest.approx(2 * d.friction.viscous_ratio)
    assert x2.cable_elasticity.time_constant_s == pytest.approx(2 * d.cable_elasticity.time_constant_s)
    assert x2.payload.mass_kg == pytest.approx(2 * d.payload.mass_kg)
    assert x2.hand_eye.enabled and x2.hand_eye.rotation_deg == pytest.approx(4.0)
    assert x2.depth_bias.enabled and x2.depth_bias.rel == pytest.approx(0.2)
    assert not x2.image_noise.enabled
    # Random disturbances keep their size.
    assert x2.process_noise == d.process_noise and x2.latency == d.latency
    x0 = sweep.scaled_disturbances(d, 0.0, image_noise=True)
    for name in ("dh_perturbation", "friction", "cable_elasticity", "payload", "hand_eye",
                 "depth_bias"):
        assert not getattr(x0, name).enabled, name
    assert x0.image_noise == d.image_noise
    assert sweep.scaled_disturbances(d, 20.0, True).friction.viscous_ratio == 0.9
    with pytest.raises(ValueError, match="scale"):
        sweep.scaled_disturbances(d, -1.0, True)


def test_sweep_grid_runs_each_cell_and_one_nominal_twin_per_seed() -> None:
    scn = scenario_with(load_scenario("paper-sim"), duration_s=1.0)
    cfg = load_scenario_config(scn)
    done: list[sweep.SweepJob] = []
    res = sweep.run_sweep(cfg, scn, ["visionsafe"], [0, 1], [0.0, 3.0], [True, False],
                          on_done=done.append)
    assert sum(j.nominal for j in done) == 2
    assert len(done) == 2 + 2 * 2 * 2
    assert set(res.per_seed) == {(s, n, "visionsafe") for s in (0.0, 3.0) for n in (True, False)}
    assert all(len(v) == 2 for v in res.per_seed.values())
    # Scale 0 without image noise is the nominal plant up to execution noise, latency and
    # dropouts; the camera stays inactive in the first second, so it follows its twin exactly.
    assert res.mean(0.0, False, "visionsafe", "rmse") == pytest.approx(0.0, abs=1e-12)
    assert math.isfinite(res.mean(3.0, True, "visionsafe", "fovsr"))
    doc = res.summary()
    assert len(doc["rows"]) == 4
    assert "## Where visionsafe breaches the FoV" in sweep.sweep_markdown(res)


def test_breach_check_applies_the_target() -> None:
    def row(fovsr: float, avss: float) -> list[dict[str, float]]:
        return [{"fovsr": fovsr, "avss": avss, "rmse": 0.1}]

    per = {
        (1.0, True, "visionsafe"): row(1.0, 0.0),              # no breach: not checked
        (1.0, True, "visionsafe_enhanced"): row(1.0, 0.0),
        (2.0, True, "visionsafe"): row(0.99, 1e-3),            # breach
        (2.0, True, "visionsafe_enhanced"): row(0.9995, 5e-5),  # >= 99.9% and 20x lower: met
        (3.0, True, "visionsafe"): row(0.999, 1e-3),           # AVSS > 0: breach
        (3.0, True, "visionsafe_enhanced"): row(0.9995, 2e-4),  # only 5x lower: missed
    }
    res = sweep.SweepResult("x", [1.0, 2.0, 3.0], [True], ["visionsafe", "visionsafe_enhanced"],
                            [0], per)
    checks = sweep.breach_check(res)
    assert [(c["scale"], c["met"]) for c in checks] == [(2.0, True), (3.0, False)]
    assert "MISSED" in sweep.sweep_markdown(res)
