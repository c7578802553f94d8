"""The view's messages from a snapshot: every element of the image-plane scene, the plots, the
log, decoded with protobuf from the advertised schema (not with the SDK that wrote them)."""

from __future__ import annotations

import json
import math
import struct
import zlib

import numpy as np
import pytest

from lapctl.config import LapctlConfig
from lapctl.controller.types import CycleOutput, CycleStatus, Keypoint, KeypointFrame
from lapctl.view import LogEvent, ViewFeed, ViewGeometry, ViewScene, channel_specs
from lapctl.view.scene import TOPIC_ANNOTATIONS, TOPIC_PLOTS, grey_png
from tests.view.helpers import decoder

SPECS = {s.topic: s for s in channel_specs()}


def annotations_cls() -> object:
    s = SPECS[TOPIC_ANNOTATIONS]
    return decoder(s.schema_name, s.schema_data)


def three_tools() -> KeypointFrame:
    return KeypointFrame(1, (Keypoint("tool1", 900.0, 500.0, 0.08, 0.9),
                             Keypoint("tool2", 1100.0, 650.0, 0.08, 0.8),
                             Keypoint("tool3", 700.0, 400.0, None, 0.1)))


def output(cfg: LapctlConfig, **kw: object) -> CycleOutput:
    plan = np.column_stack([np.linspace(1000, 1040, 11), np.linspace(560, 600, 11)])
    base: dict[str, object] = dict(
        qd=np.array([0.15, -0.3, 0.0, 0.1, 0.0, -0.2]), status=CycleStatus.OK,
        s_px=(1000.0, 560.0), s_next_px=(1004.0, 564.0), s_horizon_px=(1040.0, 600.0),
        h_px2=100000.0, sigma_s_px=4.0, slack=0.0, active=True, solve_us=300.0,
        plan_px=plan, plan_sigma_px=np.linspace(3.0, 8.0, 11), cbf_active=False)
    base.update(kw)
    return CycleOutput(**base)  # type: ignore[arg-type]


def snapshot(cfg: LapctlConfig, t_ns: int, out: CycleOutput, kp: KeypointFrame | None) -> object:
    feed = ViewFeed(30.0)
    feed.put(t_ns, 7, out, kp, out.qd, "active", "visionsafe_enhanced", 850.0, -12.0)
    return feed.latest


def test_scene_draws_fov_comfort_every_instrument_plan_tube_and_estimate(
        cfg: LapctlConfig) -> None:
    g = ViewGeometry.from_config(cfg)
    scene = ViewScene(g, trail_s=1.0)
    cls = annotations_cls()
    out = output(cfg)
    for k in range(5):  # five snapshots 0.1 s apart: an executed path of 5 points
        msgs = dict(scene.messages(snapshot(cfg, 10**9 + k * 10**8, out, three_tools())))  # type: ignore[arg-type]
    ann = cls.FromString(msgs[TOPIC_ANNOTATIONS])  # type: ignore[attr-defined]
    cx, cy = cfg.fov_center_px
    fov, comfort = ann.circles[0], ann.circles[1]
    assert (fov.position.x, fov.position.y, fov.diameter) == (cx, cy, 2 * cfg.fov.radius_px)
    assert comfort.diameter == 2 * cfg.fov.comfort_radius_px
    assert fov.outline_color.g > 0.8 and fov.outline_color.r < 0.5  # green: barrier inactive
    # Every instrument: a point, an uncertainty circle of kappa_s * measurement std, a label.
    r_meas = g.kappa_s * cfg.estimator.measurement_std_px
    for kp in three_tools().points:
        pts = [p for p in ann.points if p.type == 1 and len(p.points) == 1  # POINTS
               and (p.points[0].x, p.points[0].y) == (kp.u_px, kp.v_px)]
        assert len(pts) == 1, kp.id
        circ = [c for c in ann.circles if (c.position.x, c.position.y) == (kp.u_px, kp.v_px)]
        assert len(circ) == 1 and circ[0].diameter == pytest.approx(max(2 * r_meas, 4.0))
        assert any(t.text.startswith(kp.id) for t in ann.texts)
    low = next(c for c in ann.circles if c.position.x == 700.0)
    assert low.outline_color.r == low.outline_color.g == low.outline_color.b  # grey: conf < min
    # Executed path (LINE_STRIP of the estimates within trail_s) and planned path (Np + 1).
    strips = [p for p in ann.points if p.type == 3]  # LINE_STRIP
    assert sorted(len(s.points) for s in strips) == [5, 11]
    plan = next(s for s in strips if len(s.points) == 11)
    assert (plan.points[-1].x, plan.points[-1].y) == (1040.0, 600.0)
    # The tube: one circle per horizon step, diameter 2 kappa_s sigma_k.
    tube = [c for c in ann.circles if c.position.x in set(np.linspace(1000, 1040, 11)[1:])
            and c.position.y != 560.0]
    assert len(tube) == 10
    assert tube[-1].diameter == pytest.approx(2 * g.kappa_s * 8.0)
    est = next(c for c in ann.circles if (c.position.x, c.position.y) == (1000.0, 560.0))
    assert est.diameter == pytest.approx(max(2 * g.kappa_s * 4.0, 6.0))
    assert any("tracked" in t.text or "virtual point" in t.text for t in ann.texts)
    assert ann.timestamp.seconds == 1 and ann.timestamp.nanos == 4 * 10**8


def test_barrier_state_colours_the_fov_and_outside_is_red(cfg: LapctlConfig) -> None:
    cls = annotations_cls()
    scene = ViewScene(ViewGeometry.from_config(cfg))
    act = cls.FromString(dict(scene.messages(snapshot(  # type: ignore[attr-defined]
        cfg, 1, output(cfg, cbf_active=True), None)))[TOPIC_ANNOTATIONS])  # type: ignore[arg-type]
    assert act.circles[0].outline_color.r == 1.0 and act.circles[0].outline_color.b == 0.0
    assert any("barrier ACTIVE" in t.text for t in act.texts)
    outside = cls.FromString(dict(scene.messages(snapshot(  # type: ignore[attr-defined]
        cfg, 2, output(cfg, h_px2=-5.0), None)))[TOPIC_ANNOTATIONS])  # type: ignore[arg-type]
    assert outside.circles[0].outline_color.r > 0.9 and outside.circles[0].outline_color.g < 0.2


def test_plots_give_each_joint_against_its_limit_and_json_without_nan(cfg: LapctlConfig) -> None:
    scene = ViewScene(ViewGeometry.from_config(cfg))
    out = output(cfg, h_px2=float("nan"), s_px=None, plan_px=None, plan_sigma_px=None)
    raw = dict(scene.messages(snapshot(cfg, 5, out, None)))[TOPIC_PLOTS]  # type: ignore[arg-type]
    d = json.loads(raw)  # strict JSON: NaN would not parse in Foxglove
    qd_max = list(cfg.robot.qd_max_rad_s)
    assert d["qd_max_rad_s"] == qd_max
    assert d["qd_abs_rad_s"] == [abs(v) for v in out.qd]
    assert d["qd_ratio"] == pytest.approx([abs(v) / m for v, m in zip(out.qd, qd_max, strict=True)])
    assert d["qd_ratio_max"] == pytest.approx(max(d["qd_ratio"]))
    assert d["h_px2"] is None and d["h_norm"] is None and d["margin_px"] is None
    assert d["cycle_us"] == 850.0 and d["period_error_us"] == -12.0
    assert d["state"] == "active" and d["status"] == "ok" and d["limit"] == 1.0
    schema = json.loads(SPECS[TOPIC_PLOTS].schema_data)
    assert set(d) <= set(schema["properties"])
    h = dict(scene.messages(snapshot(cfg, 6, output(cfg), None)))[TOPIC_PLOTS]  # type: ignore[arg-type]
    e = json.loads(h)
    assert e["h_norm"] == pytest.approx(100000.0 / cfg.fov.radius_px**2)
    dist = math.hypot(1000.0 - cfg.fov_center_px[0], 560.0 - cfg.fov_center_px[1])
    assert e["margin_px"] == pytest.approx(cfg.fov.radius_px - dist)


def test_log_and_canvas(cfg: LapctlConfig) -> None:
    scene = ViewScene(ViewGeometry.from_config(cfg))
    s = SPECS["/lapctl/log"]
    log = decoder(s.schema_name, s.schema_data).FromString(
        scene.log(LogEvent(3 * 10**9 + 5, "warning", "active -> hold (joint_state_stale)")))
    assert log.message == "active -> hold (joint_state_stale)" and log.level == 3  # WARNING
    assert (log.timestamp.seconds, log.timestamp.nanos) == (3, 5)
    s = SPECS["/lapctl/image"]
    img = decoder(s.schema_name, s.schema_data).FromString(scene.background(7))
    assert img.format == "png"
    png = img.data
    w, h = struct.unpack(">II", png[16:24])
    assert (w, h) == (cfg.camera.width_px, cfg.camera.height_px)
    assert len(png) < 20_000
    idat = png[png.index(b"IDAT") + 4: png.index(b"IEND") - 8]
    assert len(zlib.decompress(idat)) == h * (w + 1)
    assert grey_png(3, 2)[:8] == b"\x89PNG\r\n\x1a\n"


def test_trail_keeps_only_trail_s_and_restarts_when_time_goes_back(cfg: LapctlConfig) -> None:
    scene = ViewScene(ViewGeometry.from_config(cfg), trail_s=0.5)
    for k in range(20):
        scene.messages(snapshot(cfg, k * 10**8, output(cfg), None))  # type: ignore[arg-type]
    assert len(scene.trail) == 6  # 1.4 .. 1.9 s
    scene.messages(snapshot(cfg, 0, output(cfg), None))  # type: ignore[arg-type]
    assert len(scene.trail) == 1


def test_feed_hands_over_at_its_rate_and_bounds_events() -> None:
    feed = ViewFeed(30.0)
    out = CycleOutput(qd=np.zeros(6), status=CycleStatus.NO_STATE)
    qd = np.ones(6)
    taken = sum(feed.offer(k * 10_000_000, k, out, None, qd, "idle", "x", 1.0, 0.0)
                for k in range(1000))  # 10 s of a 100 Hz loop
    assert taken == pytest.approx(300, abs=35)  # every 3rd or 4th cycle: 33.3 ms on a 10 ms grid
    assert feed.latest is not None and feed.latest.qd_cmd is not qd
    qd[:] = 5.0
    assert np.all(feed.latest.qd_cmd == 1.0)  # a copy: the loop may reuse its buffer
    for i in range(1000):
        feed.event(i, "info", str(i))
    assert len(feed.events) == 256 and feed.events[0].text == "744"
    # After a gap the phase restarts from the gap's end instead of bursting to catch up.
    assert feed.offer(10**12, 0, out, None, qd, "idle", "x", 1.0, 0.0)
    assert not feed.offer(10**12 + 10_000_000, 0, out, None, qd, "idle", "x", 1.0, 0.0)


def test_a_long_trail_is_drawn_decimated_ending_at_the_newest_point(cfg: LapctlConfig) -> None:
    from lapctl.view.scene import TRAIL_POINTS

    scene = ViewScene(ViewGeometry.from_config(cfg), trail_s=10.0)
    cls = annotations_cls()
    for k in range(300):
        out = output(cfg, s_px=(800.0 + k, 500.0), plan_px=None, plan_sigma_px=None)
        raw = dict(scene.messages(snapshot(cfg, k * 10**7, out, None)))  # type: ignore[arg-type]
    ann = cls.FromString(raw[TOPIC_ANNOTATIONS])  # type: ignore[attr-defined]
    strip = next(p for p in ann.points if p.type == 3)
    assert len(scene.trail) == 300 and len(strip.points) <= TRAIL_POINTS
    assert strip.points[-1].x == 1099.0 and strip.points[0].x <= 802.0


def test_every_tip_estimate_is_drawn_fresh_or_predicted_with_its_sigma(cfg: LapctlConfig) -> None:
    g = ViewGeometry.from_config(cfg)
    scene = ViewScene(g)
    cls = annotations_cls()
    out = output(cfg, tips_px={"tool1": (850.0, 450.0), "tool2": (1200.0, 700.0)},
                 tips_fresh={"tool1": True, "tool2": False},
                 tips_sigma_px={"tool1": 2.0, "tool2": 9.0}, tip_priority="tool1",
                 tip_slack=0.01)
    msgs = dict(scene.messages(snapshot(cfg, 1, out, three_tools())))  # type: ignore[arg-type]
    ann = cls.FromString(msgs[TOPIC_ANNOTATIONS])  # type: ignore[attr-defined]
    crosses = [p for p in ann.points if p.type == 4]  # LINE_LIST
    centres = sorted((round(sum(q.x for q in p.points) / 4), round(sum(q.y for q in p.points) / 4))
                     for p in crosses)
    assert centres == [(850, 450), (1200, 700)]
    by_pos = {(c.position.x, c.position.y): c for c in ann.circles}
    assert by_pos[(1200.0, 700.0)].diameter == pytest.approx(2 * g.kappa_s * 9.0)
    assert by_pos[(1200.0, 700.0)].outline_color.a < 0.5 < by_pos[(850.0, 450.0)].outline_color.a
    labels = [t.text for t in ann.texts]
    assert "tool1 est  priority" in labels and "tool2 est (predicted)" in labels
    # The measured tool1 and its estimate share a colour.
    kp = next(c for c in ann.circles if (c.position.x, c.position.y) == (900.0, 500.0))
    assert kp.outline_color.r == by_pos[(850.0, 450.0)].outline_color.r
    d = json.loads(msgs[TOPIC_PLOTS])
    assert (d["tips"], d["tips_fresh"], d["tip_priority"], d["barrier_active"]) == (2, 1, "tool1", 1)
