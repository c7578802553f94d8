"""Per-tip tracks: slots, coasting bound, camera and kinematic updates (issue 13)."""

from __future__ import annotations

import numpy as np

from lapctl.estimation import TipTracker


def tracker(ids: list[str] | None = None, max_coast_s: float = 0.5) -> TipTracker:
    return TipTracker(ids or [], 2, 0.01, 0.4, 0.1, max_coast_s, 0.1, 0.08)


def test_dynamic_slots_keep_their_order_and_refuse_a_third_tip() -> None:
    tr = tracker()
    tr.t_s = 0.0
    assert tr.update_camera("b", np.array([0.1, 0.0]), 0.0, None)
    assert tr.update_camera("a", np.array([-0.1, 0.0]), 0.0, 0.07)
    assert not tr.update_camera("c", np.zeros(2), 0.0, None)
    assert tr.slots == ["b", "a"] and tr.counters["tips_unknown"] == 1
    st = tr.states()
    assert [s.id for s in st if s is not None] == ["b", "a"]
    assert st[1] is not None and st[1].depth_m == 0.07 and st[0] is not None and st[0].depth_m == 0.08


def test_a_coasting_tip_is_predicted_with_growing_covariance_then_ends() -> None:
    tr = tracker(["t"], max_coast_s=0.5)
    v = np.array([0.3, 0.0])  # f-units/s
    for k in range(30):  # measured at 100 Hz for 0.3 s: velocity learned
        t = k * 0.01
        tr.predict(t, {})
        tr.update_camera("t", v * t, t, None)
    st0 = tr.live()["t"]
    for k in range(30, 70):  # 0.4 s without measurements
        tr.predict(k * 0.01, {})
    st = tr.live()["t"]
    assert abs(st.s[0] - 0.3 * 0.69) < 0.01 and not st.fresh and st.age_s > 0.39
    assert st.cov[0, 0] > 5 * st0.cov[0, 0]
    tr.predict(0.81, {})  # past the 0.5 s bound
    assert tr.live() == {} and tr.counters["tracks_expired"] == 1


def test_camera_displacement_input_moves_the_tip() -> None:
    tr = tracker(["t"])
    tr.predict(0.0, {})
    tr.update_camera("t", np.zeros(2), 0.0, None)
    tr.predict(0.01, {"t": np.array([0.02, -0.01])})
    np.testing.assert_allclose(tr.live()["t"].s, [0.02, -0.01], atol=1e-12)


def test_an_old_kinematic_report_is_ignored() -> None:
    tr = tracker(["t"])
    tr.predict(0.0, {})
    assert tr.update_kinematic("t", np.zeros(2), 0.0, 1e-4, 0.08)
    tr.predict(0.01, {})
    assert not tr.update_kinematic("t", np.ones(2), 0.0, 1e-4, 0.08)
    assert tr.update_kinematic("t", np.array([0.001, 0.0]), 0.01, 1e-4, 0.08)
    st = tr.live()["t"]
    assert st.source == "kinematics" and not st.fresh
