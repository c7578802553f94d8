"""eval plots: axes that show the image and the excursions beyond it, every seed drawn."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lapctl.config import LapctlConfig
from lapctl.eval.report import _image_limits, write_plots
from lapctl.eval.runner import evaluate
from lapctl.sim.scenario import load_scenario, load_scenario_config, scenario_with


def test_image_limits_cover_the_image_and_excursions_up_to_one_image_beyond() -> None:
    inside = np.array([[100.0, 100.0], [500.0, 400.0]])
    lo_u, hi_u, lo_v, hi_v = _image_limits([inside], 1280, 1024)
    assert lo_u < 0 < 1280 < hi_u and lo_v < 0 < 1024 < hi_v
    assert hi_u < 1280 * 1.05 and hi_v < 1024 * 1.05
    off = np.array([[-300.0, 1500.0], [np.nan, np.nan], [9e9, 0.0]])
    lo_u, hi_u, lo_v, hi_v = _image_limits([inside, off], 1280, 1024)
    assert lo_u < -300 and hi_v > 1500          # the excursion is on the axes
    assert hi_u <= 2 * 1280 * 1.03              # the absurd point is not


def test_write_plots_draws_every_seed(tmp_path: Path, cfg: LapctlConfig) -> None:
    scn = scenario_with(load_scenario("paper-sim"), duration_s=0.6)
    c = load_scenario_config(scn)
    res = evaluate(c, scn, ["classical", "visionsafe"], seeds=[0, 1])
    files = write_plots(res, c, tmp_path)
    assert [f.name for f in files] == ["image_paths.png", "mac.png", "h_sigma.png"]
    for f in files:
        assert f.stat().st_size > 10_000
