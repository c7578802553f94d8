"""Two instruments: per-tip states, the virtual point formed from them, per-tip barriers,
kinematic tips with their latency, partial frames (issue 13). Closed loops on the nominal arm."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from lapctl.camera import EyeInHand
from lapctl.config import LapctlConfig
from lapctl.controller import Controller, CycleOutput, Keypoint, KeypointFrame
from lapctl.estimation import virtual_point
from lapctl.wire.decode import decode_keypoints
from lapctl.wire.encode import encode_keypoints
from lapctl.wire.limits import WireLimits
from tests.vpc.problems import default_cfg

DT = 0.01
F_PX = 1050.0
DEPTH_M = 0.08


def two_tip_cfg(**est: object) -> LapctlConfig:
    cfg = default_cfg()
    upd = {"tracked": "virtual", "tip_id": "tool1", "tools": ["tool1", "tool2"], **est}
    return cfg.model_copy(update={"estimator": cfg.estimator.model_copy(update=upd)})


def px_to_cam(u_off_px: float, v_off_px: float = 0.0) -> np.ndarray:
    """A point at ``DEPTH_M`` seen ``(u, v)`` px from the image centre at the start pose [m]."""
    return np.array([u_off_px * DEPTH_M / F_PX, v_off_px * DEPTH_M / F_PX, DEPTH_M])


def run(
    cfg: LapctlConfig,
    strategy: str,
    tips_cam: dict[str, Callable[[float], np.ndarray]],
    duration_s: float,
    move_camera: bool = True,
    frame_every: int = 3,
    kinematics: bool = False,
) -> dict[str, object]:
    """Closed loop: tips given in the start camera frame as functions of time; frames at
    ``100 / frame_every`` Hz carry the tips inside the image (no noise, no latency). With
    ``move_camera`` False the arm holds still (the estimate alone is tested); ``kinematics``
    reports every tip in ``base`` each cycle too (in/instruments, no latency)."""
    eye = EyeInHand.from_config(cfg)
    ctl = Controller(cfg, strategy=strategy)
    q = np.array(cfg.robot.q_home_rad)
    T0 = eye.camera_pose(q)
    cam = eye.camera
    c = np.array(cfg.fov_center_px)
    true: dict[str, list[np.ndarray]] = {k: [] for k in tips_cam}
    outs: list[CycleOutput] = []
    for k in range(round(duration_s / DT)):
        t = k * DT
        now = round(t * 1e9)
        base = {tid: T0[:3, :3] @ f(t) + T0[:3, 3] for tid, f in tips_cam.items()}
        pts = []
        for tid, p in base.items():
            s, d = eye.project_base_point(q, p)
            true[tid].append(s)
            if 0.0 <= s[0] < cam.width_px and 0.0 <= s[1] < cam.height_px:
                pts.append(Keypoint(tid, float(s[0]), float(s[1]), d))
        if k % frame_every == 0:
            ctl.on_keypoints(KeypointFrame(now, tuple(pts)), now)
        if kinematics:
            ctl.on_instruments({tid: (p[0], p[1], p[2]) for tid, p in base.items()}, now)
        out = ctl.step(q, now, np.zeros(len(q)) if not move_camera else None)
        ctl.note_applied(out.qd, now)
        outs.append(out)
        if move_camera:
            q = q + out.qd * DT
    tr = {k: np.array(v) for k, v in true.items()}
    mid = np.mean(np.stack(list(tr.values())), axis=0)
    return {"true": tr, "mid": mid, "out": outs, "c": c, "ctl": ctl}


def radius(s: np.ndarray, c: np.ndarray) -> np.ndarray:
    return np.asarray(np.linalg.norm(s - c, axis=-1))


def test_a_tip_leaving_the_image_does_not_pull_the_virtual_point_to_the_other() -> None:
    """tool2 runs out of the image at 400 px/s; the virtual point keeps following the midpoint
    (predicted tool2), not tool1, until the coasting bound ends the track."""
    cfg = two_tip_cfg(max_coast_s=1.0)
    tips = {
        "tool1": lambda t: px_to_cam(-200.0),
        "tool2": lambda t: px_to_cam(200.0 + 400.0 * t),
    }
    res = run(cfg, "visionsafe", tips, duration_s=3.0, move_camera=False)
    tr, mid, outs = res["true"], res["mid"], res["out"]
    assert isinstance(tr, dict) and isinstance(mid, np.ndarray) and isinstance(outs, list)
    s_est = np.array([o.s_px for o in outs], dtype=float)
    # tool2 leaves the 1280 px image (u0 = 640) when 200 + 400 t > 640: t = 1.1 s; the last
    # frame that saw it was captured at 1.08 s.
    exit_k = int(np.argmax(tr["tool2"][:, 0] >= 1280.0))
    assert 105 <= exit_k <= 112
    coast = slice(exit_k, exit_k + 80)  # 0.8 s after the exit (bound: 1.0 s)
    err = radius(s_est[coast], mid[coast])
    # What "visible tips only" gave: the virtual point jumps onto tool1, 420 px and more away.
    visible_only = np.array([
        virtual_point({"tool1": (tr["tool1"][k], DEPTH_M)}, None, 0.4, 300.0).s_px  # type: ignore[union-attr]
        for k in range(coast.start, coast.stop)
    ])
    assert float(np.min(radius(visible_only, mid[coast]))) > 400.0
    assert float(np.max(err)) < 15.0, float(np.max(err))
    # tool2 is reported, as predicted (not fresh), all along the coast.
    assert all("tool2" in o.tips_px and not o.tips_fresh["tool2"] for o in outs[exit_k + 10 : coast.stop])
    assert all(not o.vp_fresh for o in outs[exit_k + 10 : coast.stop])
    # After the bound the track ends and p_v is tool1 alone (bounded prediction, documented).
    late = outs[exit_k + 140]
    assert "tool2" not in late.tips_px
    assert float(np.hypot(*(np.array(late.s_px) - tr["tool1"][exit_k + 140]))) < 2.0


def test_per_tip_barrier_keeps_both_tips_in_view_where_the_virtual_point_alone_does_not() -> None:
    """tool1 still at -144 px, tool2 sliding out to +604 px: the midpoint (+230 px) never leaves
    the comfort disk, so a barrier on p_v alone never moves the camera and tool2 leaves the FoV
    (420 px); one barrier per tip pans the camera and keeps both inside."""
    tips = {
        "tool1": lambda t: px_to_cam(-144.0),
        "tool2": lambda t: px_to_cam(144.0 + 131.0 * min(t, 3.5)),
    }
    r_fov = default_cfg().fov.radius_px
    margin = default_cfg().controller.tip_margin_px
    assert margin < 40.0
    for strategy in ("visionsafe", "visionsafe_enhanced"):
        single = run(two_tip_cfg(tip_barriers=False), strategy, tips, duration_s=5.0)
        per_tip = run(two_tip_cfg(tip_barriers=True), strategy, tips, duration_s=5.0)
        for res in (single, per_tip):
            assert float(np.max(radius(res["mid"], res["c"]))) < r_fov  # type: ignore[arg-type]
        s_tr, p_tr = single["true"], per_tip["true"]
        assert isinstance(s_tr, dict) and isinstance(p_tr, dict)
        c = np.asarray(single["c"])
        assert float(np.max(radius(s_tr["tool2"], c))) > 1.3 * r_fov, strategy
        assert float(np.mean(radius(s_tr["tool2"], c) <= r_fov)) < 0.7, strategy
        for tid in ("tool1", "tool2"):
            # Held at r - margin, up to 2 px of linearization and discretization error.
            assert float(np.max(radius(p_tr[tid], c))) < r_fov - margin + 2.0, (strategy, tid)
        assert float(np.max(radius(p_tr["tool2"], c))) > r_fov - margin - 10.0  # and not more
        outs = per_tip["out"]
        assert isinstance(outs, list)
        assert not any(o.tip_priority for o in outs)  # both fit: no priority rule


def test_priority_rule_keeps_the_active_tool_when_both_cannot_fit() -> None:
    """Tips drifting 1400 px apart (the barriers allow 2 (420 - 30) = 780 px): only the active
    tool keeps its barrier and the output says so."""
    tips = {
        "tool1": lambda t: px_to_cam(-100.0 - 150.0 * min(t, 2.0)),
        "tool2": lambda t: px_to_cam(100.0 + 450.0 * min(t, 2.0)),
    }
    res = run(two_tip_cfg(priority_tip="tool1"), "visionsafe", tips, duration_s=4.0)
    outs, tr, c = res["out"], res["true"], np.asarray(res["c"])
    assert isinstance(outs, list) and isinstance(tr, dict)
    assert {o.tip_priority for o in outs[-150:]} == {"tool1"}
    assert not any(o.tip_priority for o in outs[:50])  # 200-400 px apart at first
    assert float(np.max(radius(tr["tool1"], c))) < default_cfg().fov.radius_px
    assert float(radius(tr["tool2"][-1], c)) > default_cfg().fov.radius_px  # given up


def test_kinematic_tips_fuse_with_their_latency() -> None:
    """A tip seen only through the instrument kinematics, reported 100 ms after it was measured,
    moving at 260 px/s: with the latency configured the estimate sits on the true position now;
    ignoring it lags by v L = 26 px."""
    L = 0.1
    v_px = 260.0

    def tip(t: float) -> np.ndarray:
        return px_to_cam(-300.0 + v_px * t, 50.0)

    errs = {}
    for lat in (L, 0.0):
        cfg = two_tip_cfg(tools=["tool1"], instruments_latency_s=lat, instruments_std_m=2e-4)
        eye = EyeInHand.from_config(cfg)
        q = np.array(cfg.robot.q_home_rad)
        T0 = eye.camera_pose(q)
        ctl = Controller(cfg, strategy="visionsafe")
        e = []
        for k in range(200):
            t = k * DT
            now = round(t * 1e9)
            p_meas = T0[:3, :3] @ tip(max(t - L, 0.0)) + T0[:3, 3]
            ctl.on_instruments({"tool1": (p_meas[0], p_meas[1], p_meas[2])}, now)
            out = ctl.step(q, now, np.zeros(len(q)))
            ctl.note_applied(np.zeros(len(q)), now)
            s_true, _ = eye.project_base_point(q, T0[:3, :3] @ tip(t) + T0[:3, 3])
            e.append(np.array(out.tips_px["tool1"]) - s_true)
            assert not out.tips_fresh["tool1"]  # kinematics are never "fresh" camera evidence
        errs[lat] = np.array(e)[100:]  # after 1 s of convergence
    assert float(np.max(np.abs(errs[L][:, 0]))) < 3.0
    assert abs(float(np.mean(errs[0.0][:, 0])) + v_px * L) < 3.0
    assert float(np.max(np.abs(errs[L][:, 1]))) < 1.0


def test_kinematics_keep_a_tip_outside_the_image_known() -> None:
    """With in/instruments, the tip outside the image never loses its track (no coasting bound)."""
    cfg = two_tip_cfg(max_coast_s=0.3, instruments_std_m=5e-4)
    tips = {
        "tool1": lambda t: px_to_cam(-200.0),
        "tool2": lambda t: px_to_cam(200.0 + 400.0 * t),
    }
    res = run(cfg, "visionsafe", tips, duration_s=2.5, move_camera=False, kinematics=True)
    outs, mid = res["out"], np.asarray(res["mid"])
    assert isinstance(outs, list)
    s_est = np.array([o.s_px for o in outs], dtype=float)
    assert all("tool2" in o.tips_px for o in outs[5:])
    assert float(np.max(radius(s_est[150:], mid[150:]))) < 5.0


def test_a_frame_with_one_bad_point_still_updates_the_other() -> None:
    """Over the wire: tool1 far outside the image, tool2 valid; the decoder drops tool1 (counted)
    and tool2's estimate takes the new measurement."""
    cfg = two_tip_cfg()
    limits = WireLimits.from_config(cfg)
    ctl = Controller(cfg, strategy="visionsafe")
    q = np.array(cfg.robot.q_home_rad)
    good = KeypointFrame(0, (Keypoint("tool1", 500.0, 500.0, None), Keypoint("tool2", 700.0, 500.0, None)))
    ctl.on_keypoints(good, 0)
    ctl.step(q, 0, np.zeros(6))
    now = round(0.01 * 1e9)
    bad = KeypointFrame(now, (Keypoint("tool1", 1.0e9, 500.0, None), Keypoint("tool2", 760.0, 520.0, None)))
    frame = decode_keypoints(encode_keypoints(bad, seq=2, stamp_ns=now), limits).body
    assert [k.id for k in frame.points] == ["tool2"] and frame.dropped == (("tool1", "outside_image"),)
    ctl.on_keypoints(frame, now)
    out = ctl.step(q, now, np.zeros(6))
    assert ctl.counters["points_dropped"] == 1
    assert ctl.counters["points_dropped_outside_image"] == 1
    assert out.tips_fresh == {"tool1": True, "tool2": True}
    # tool2 moved most of the way to its new measurement (Kalman gain), tool1 stayed put.
    assert out.tips_px["tool2"][0] > 730.0 and out.tips_px["tool2"][1] > 510.0
    assert abs(out.tips_px["tool1"][0] - 500.0) < 1.0


def test_view_fields_tip_sigma_and_the_tip_barrier_marks_the_barrier_active() -> None:
    """The live view's inputs: each tip's position std (its filter's largest axis) and
    cbf_active when a tip's FoV barrier row binds while the virtual point sits in the comfort
    disk (the case above: only the per-tip barrier acts)."""
    tips = {
        "tool1": lambda t: px_to_cam(-144.0),
        "tool2": lambda t: px_to_cam(144.0 + 131.0 * min(t, 3.5)),
    }
    res = run(two_tip_cfg(tip_barriers=True), "visionsafe", tips, duration_s=4.0)
    outs = res["out"]
    assert isinstance(outs, list)
    assert any(o.cbf_active for o in outs)
    ctl = res["ctl"]
    assert isinstance(ctl, Controller)
    last = outs[-1]
    assert set(last.tips_sigma_px) == set(last.tips_px) == {"tool1", "tool2"}
    for st in ctl.tracker.states():
        if st is not None:
            expect = F_PX * float(np.sqrt(np.max(np.linalg.eigvalsh(st.cov))))
            assert last.tips_sigma_px[st.id] == pytest.approx(expect, rel=1e-9)
    single = run(two_tip_cfg(tip_barriers=False), "visionsafe", tips, duration_s=4.0)
    assert not any(o.cbf_active for o in single["out"])  # type: ignore[attr-defined]
