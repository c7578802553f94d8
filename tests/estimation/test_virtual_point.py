"""virtual_point (experiment section, docs/method.md section 5): weights, renormalization, target law."""

from __future__ import annotations

import numpy as np
import pytest

from lapctl.estimation import virtual_point

W_MAX = 0.4
D0_PX = 300.0


def _tips() -> dict[str, tuple[np.ndarray, float]]:
    return {"tool1": (np.array([500.0, 400.0]), 0.06), "tool2": (np.array([800.0, 600.0]), 0.1)}


def test_two_tips_without_target_is_the_midpoint() -> None:
    vp = virtual_point(_tips(), None, W_MAX, D0_PX)
    assert vp is not None
    assert vp.weights == {"tool1": 0.5, "tool2": 0.5}
    np.testing.assert_allclose(vp.s_px, [650.0, 500.0], atol=1e-12)
    assert vp.depth_m == pytest.approx(0.08, abs=1e-15)


@pytest.mark.parametrize(
    ("dist_px", "w_l"),
    [(0.0, 0.4), (75.0, 0.3), (150.0, 0.2), (240.0, 0.08), (300.0, 0.0), (450.0, 0.0)],
)
def test_target_weight_law(dist_px: float, w_l: float) -> None:
    # w_l = w_max clip(1 - d / d0, 0, 1), d the distance of the nearest tip to the target.
    tips = _tips()
    s_t = tips["tool1"][0] + dist_px * np.array([0.6, -0.8])  # tool1 is the nearer one
    assert np.linalg.norm(s_t - tips["tool2"][0]) > dist_px
    vp = virtual_point(tips, (s_t, 0.07), W_MAX, D0_PX)
    assert vp is not None
    assert vp.weights.get("target", 0.0) == pytest.approx(w_l, abs=1e-12)
    assert sum(vp.weights.values()) == pytest.approx(1.0, abs=1e-12)
    w_tip = (1.0 - w_l) / 2.0
    assert vp.weights["tool1"] == pytest.approx(w_tip, abs=1e-12)
    assert vp.weights["tool2"] == pytest.approx(w_tip, abs=1e-12)
    expected_s = w_tip * (tips["tool1"][0] + tips["tool2"][0]) + w_l * s_t
    np.testing.assert_allclose(vp.s_px, expected_s, atol=1e-9)
    assert vp.depth_m == pytest.approx(w_tip * 0.16 + w_l * 0.07, abs=1e-12)


def test_missing_tip_renormalizes() -> None:
    tips = {"tool2": _tips()["tool2"]}
    s_t = np.array([800.0, 750.0])  # 150 px from tool2: w_l = 0.2
    vp = virtual_point(tips, (s_t, 0.05), W_MAX, D0_PX)
    assert vp is not None
    assert vp.weights == pytest.approx({"tool2": 0.8, "target": 0.2}, abs=1e-12)
    np.testing.assert_allclose(vp.s_px, 0.8 * np.array([800.0, 600.0]) + 0.2 * s_t, atol=1e-9)
    assert vp.depth_m == pytest.approx(0.8 * 0.1 + 0.2 * 0.05, abs=1e-12)
    # One tip, no target: the tip itself.
    only = virtual_point(tips, None, W_MAX, D0_PX)
    assert only is not None
    assert only.weights == {"tool2": 1.0}
    np.testing.assert_allclose(only.s_px, [800.0, 600.0], atol=0)
    assert only.depth_m == 0.1


def test_nothing_visible_is_none_and_target_alone_is_target() -> None:
    assert virtual_point({}, None, W_MAX, D0_PX) is None
    vp = virtual_point({}, (np.array([300.0, 200.0]), 0.09), W_MAX, D0_PX)
    assert vp is not None
    assert vp.weights == {"target": 1.0}
    np.testing.assert_allclose(vp.s_px, [300.0, 200.0], atol=0)
    assert vp.depth_m == 0.09


def test_weights_sum_to_one_over_random_scenes() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        tips = {
            f"t{i}": (rng.uniform(0, 1280, 2), float(rng.uniform(0.03, 0.12)))
            for i in range(int(rng.integers(1, 4)))
        }
        target = None
        if rng.random() < 0.7:
            target = (rng.uniform(0, 1280, 2), float(rng.uniform(0.03, 0.12)))
        vp = virtual_point(tips, target, W_MAX, D0_PX)
        assert vp is not None
        w = vp.weights
        assert sum(w.values()) == pytest.approx(1.0, abs=1e-12)
        assert all(0.0 <= x <= 1.0 for x in w.values())
        assert w.get("target", 0.0) <= W_MAX
        # The point is the weighted mean of what was used, so it is inside their bounding box.
        pts = [s for s, _ in tips.values()]
        if target is not None and "target" in w:
            pts.append(target[0])
        lo, hi = np.min(pts, axis=0), np.max(pts, axis=0)
        assert np.all(vp.s_px >= lo - 1e-9)
        assert np.all(vp.s_px <= hi + 1e-9)
