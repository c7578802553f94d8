"""``lapctl.bench.actuator``: the actuator model's per-cycle cost on both kernel paths. Shape,
finite figures and the paths' agreement only (speed is measured by the benchmark, never
asserted)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lapctl import accel
from lapctl.bench.actuator import PATHS, actuator_cost, controller_like_commands
from lapctl.config.load import load_config
from lapctl.resources import packaged_file


def test_both_paths_are_timed_on_the_same_cycles_and_agree() -> None:
    cfg = load_config(packaged_file("default.toml"))
    res = actuator_cost(cfg, 40, chunk=15, calibration_s=6.0, warmup=10)
    assert res["compiled_kernels"] == accel.enabled()
    assert res["n_joints"] == 6 and res["horizon_np"] == cfg.controller.horizon_np
    for gp in ("gp_off", "gp_on"):
        r = res[gp]
        for path in PATHS:
            for stage in ("update_plan", "update", "plan_commands", "update_plan_wall"):
                s = r[path][stage]
                assert s["n"] == 40 and 0.0 < s["p50"] <= s["p99"] <= s["max"]
                assert all(math.isfinite(s[k]) for k in ("p50", "p99", "max"))
        # The same inputs on both paths: the same commands, the prediction to rounding.
        assert r["max_diff"]["U_abs"] == 0.0
        assert r["max_diff"]["M_rel"] < 1e-12 and r["max_diff"]["var_rel"] < 1e-9
        assert max(r["confidence"]) > 0.0  # calibrated: the model's path, not the identity
    assert res["gp_on"]["gp_samples"] > 0 and res["gp_off"]["gp_samples"] == 0
    assert len(res["load"]) == 2


def test_given_commands_are_used_and_checked() -> None:
    cfg = load_config(packaged_file("default.toml"))
    U = controller_like_commands(6, 1.0, 0.01, np.random.default_rng(0))
    res = actuator_cost(cfg, 20, calibration_s=4.0, warmup=5, commands=U)
    assert res["gp_off"]["numpy"]["update_plan"]["n"] == 20
    with pytest.raises(ValueError, match="commands must be"):
        actuator_cost(cfg, 20, calibration_s=4.0, commands=U[:, :5])
