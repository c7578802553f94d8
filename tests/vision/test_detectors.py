"""Detectors against rendered ground truth: colour markers, ArUco (depth and axis), ONNX."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from lapctl.exceptions import ConfigError
from lapctl.vision.detectors import Detector, DetectorContext, DetectorError, load_detector
from lapctl.vision.detectors.markers import suggest_range
from lapctl.vision.lens import Lens
from lapctl.vision.render import Conditions, Renderer, ToolPose, render_plane_view


def _unit(*v: float) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=float)
    a = a / np.linalg.norm(a)
    return (float(a[0]), float(a[1]), float(a[2]))


AX1 = _unit(-0.7, -0.3, -0.5)
AX2 = _unit(0.7, -0.2, -0.6)


def _err(lens: Lens, det: Detector, img: np.ndarray, tool: str, truth: tuple[float, float]
         ) -> float | None:
    ds = [d for d in det.detect(img) if d.id == tool]
    if not ds:
        return None
    u = lens.undistort(np.array([[ds[0].u_px, ds[0].v_px]]))[0]
    return float(np.hypot(u[0] - truth[0], u[1] - truth[1]))


@pytest.mark.parametrize("condition", ["clean", "specular", "blur"])
def test_marker_error_on_rendered_frames(lens: Lens, marker_detector: Detector,
                                         condition: str) -> None:
    """Tips across the whole image (periphery included): every one found, within 5 px of the
    truth in [camera] pixels (p95 figures by condition: docs/vision.md section 8)."""
    r = Renderer(lens, Conditions.named(condition), seed=4)
    rng = np.random.default_rng(11)
    errs = []
    for k in range(12):
        p = (rng.uniform(-0.04, 0.04), rng.uniform(-0.03, 0.03), rng.uniform(0.06, 0.10))
        vel = rng.normal(0.0, 0.03, 3)

        def tools(t: float, p: tuple[float, ...] = p, vel: np.ndarray = vel) -> list[ToolPose]:
            q = np.asarray(p) + vel * t
            return [ToolPose("tool1", (float(q[0]), float(q[1]), float(q[2])), AX1, 0)]

        out = r.render(tools, 0.0, k)
        tr = out.truth["tool1"]
        if not tr.in_image:
            continue
        assert tr.px is not None
        e = _err(lens, marker_detector, out.image, "tool1", tr.px)
        assert e is not None, f"frame {k}: tool1 at {tr.px} not found"
        errs.append(e)
    assert len(errs) >= 10
    assert max(errs) < 5.0


def test_no_detection_when_the_tip_is_out_of_the_image(lens: Lens,
                                                       marker_detector: Detector) -> None:
    r = Renderer(lens, Conditions.named("specular"), seed=5)
    # 9 cm to the side at 8 cm depth: beyond the distorted image's edge.
    out = r.render(lambda t: [ToolPose("tool1", (0.09, 0.0, 0.08), AX2, 0)], 0.0, 0)
    assert not out.truth["tool1"].in_image
    assert [d for d in marker_detector.detect(out.image) if d.id == "tool1"] == []


def test_a_band_cut_by_the_edge_is_reported_only_when_it_pins_the_tip(lens: Lens) -> None:
    """The tool slides out through the right edge in 0.5 mm steps, its band side-on. Of the
    frames whose band touches the edge (the detector without ``band_length_over_width`` finds
    nothing) with the tip in the image, those barely cut are reported within the tolerance
    (2 px, plus the uncut error), those cut further are not; a tip beyond the edge, never."""
    from lapctl.vision.config import load_vision_config

    opts = dict(load_vision_config("lapctl:vision/sim.toml")[0].detector.options)
    assert opts["band_length_over_width"] == pytest.approx(1.373, abs=1e-3)
    ctx = DetectorContext(lens.K, lens.dist, lens.size)
    det = load_detector("markers", opts, ctx)
    strict = load_detector("markers", {**opts, "band_length_over_width": None}, ctx)
    r = Renderer(lens, Conditions.named("specular"), seed=7)
    ax = _unit(1.0, 0.15, -0.1)
    reported, refused_cut = [], 0
    for x in np.linspace(0.050, 0.064, 29):
        p = (float(x), 0.004, 0.08)
        out = r.render(lambda t, p=p: [ToolPose("tool1", p, ax, 0)], 0.0, 0)
        tr = out.truth["tool1"]
        ds = [d for d in det.detect(out.image) if d.id == "tool1"]
        if not tr.in_image:
            assert ds == []
            continue
        if [d for d in strict.detect(out.image) if d.id == "tool1"]:
            continue  # the band is whole in the image
        if ds:
            assert tr.px is not None
            u = lens.undistort(np.array([[ds[0].u_px, ds[0].v_px]]))[0]
            reported.append(float(np.hypot(*(u - np.array(tr.px)))))
        else:
            refused_cut += 1
    assert reported and refused_cut >= 3, (reported, refused_cut)
    assert max(reported) < 3.5


def test_an_occluded_marker_is_not_reported_where_it_is_not(lens: Lens,
                                                            marker_detector: Detector) -> None:
    """tool2's shaft, nearer the camera, crosses tool1's marker: the truth says it is hidden,
    and whatever the detector reports is either nothing or a low-confidence point."""
    r = Renderer(lens, Conditions.named("clean"), seed=6)
    tools = [ToolPose("tool1", (0.0, 0.0, 0.09), AX1, 0),
             ToolPose("tool2", (-0.012, 0.012, 0.06), _unit(0.6, -0.75, -0.2), 1)]
    out = r.render(lambda t: tools, 0.0, 0)
    vis = out.truth["tool1"].visible
    assert vis < 0.6
    ds = [d for d in marker_detector.detect(out.image) if d.id == "tool1"]
    assert not ds or ds[0].conf <= 0.8


def test_renderer_is_deterministic(lens: Lens) -> None:
    tools = [ToolPose("tool1", (0.01, 0.0, 0.08), AX1, 0)]
    a = Renderer(lens, Conditions.named("smoke"), seed=9).render(lambda t: tools, 0.0, 3).image
    b = Renderer(lens, Conditions.named("smoke"), seed=9).render(lambda t: tools, 0.0, 3).image
    c = Renderer(lens, Conditions.named("smoke"), seed=10).render(lambda t: tools, 0.0, 3).image
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_suggested_range_finds_the_marker(lens: Lens) -> None:
    """``lapctl vision tune``'s range from one picked pixel selects the marker, not the tissue."""
    r = Renderer(lens, Conditions.named("clean"), seed=4)
    out = r.render(lambda t: [ToolPose("tool1", (0.0, 0.0, 0.08), AX1, 0)], 0.0, 0)
    u, v = (round(x) for x in out.truth["tool1"].px_distorted)  # type: ignore[union-attr]
    lo, hi = suggest_range(out.image, u + 12, v + 10)
    det = load_detector("markers", {"markers": [{"id": "tool1", "hsv_min": lo, "hsv_max": hi,
                                                 "expected_area_px": 6000}]},
                        DetectorContext(lens.K, lens.dist, lens.size))
    e = _err(lens, det, out.image, "tool1", out.truth["tool1"].px)  # type: ignore[arg-type]
    assert e is not None and e < 5.0


# --------------------------------------------------------------------------- ArUco


def _aruco_view(lens: Lens, T: np.ndarray, marker_id: int, side_m: float) -> np.ndarray:
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    px = 400
    tag = cv2.aruco.generateImageMarker(d, marker_id, px)
    pad = px // 4
    tex = cv2.copyMakeBorder(tag, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
    tex = cv2.cvtColor(tex, cv2.COLOR_GRAY2BGR)
    m_per_px = side_m / px
    # The texture's pixel (0, 0) is its corner; the marker's centre is the target origin.
    off = np.eye(4)
    off[:3, 3] = [-(pad + px / 2) * m_per_px, -(pad + px / 2) * m_per_px, 0.0]
    return render_plane_view(lens, tex, m_per_px, T @ off, seed=marker_id)


def _pose(rvec: tuple[float, float, float], t: tuple[float, float, float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=float))[0]
    T[:3, 3] = t
    return T


def test_aruco_gives_the_tip_its_depth_and_the_shaft_axis(lens: Lens) -> None:
    side = 0.008
    T = _pose((0.35, -0.25, 0.1), (0.01, -0.006, 0.075))
    img = _aruco_view(lens, T, 7, side)
    tip_in_marker = [0.0, 0.012, 0.0]   # 12 mm along the marker's y: the tip
    det = load_detector("aruco", {"marker_length_m": side, "tools": [
        {"id": "tool1", "marker_id": 7, "tip_in_marker_m": tip_in_marker,
         "axis_in_marker": [0.0, -1.0, 0.0]}]}, DetectorContext(lens.K, lens.dist, lens.size))
    ds = det.detect(img)
    assert [d.id for d in ds] == ["tool1"]
    d = ds[0]
    # OpenCV's marker frame: y up in the image of the marker; the plane texture's y runs down.
    flip = np.diag([1.0, -1.0, -1.0])
    R = T[:3, :3] @ flip
    tip = R @ np.asarray(tip_in_marker) + T[:3, 3]
    truth_px = lens.undistort(lens.project(tip))[0]
    got_px = lens.undistort(np.array([[d.u_px, d.v_px]]))[0]
    assert np.hypot(*(got_px - truth_px)) < 1.5
    assert d.depth_m is not None and abs(d.depth_m - tip[2]) < 0.002
    axis_truth = R @ np.array([0.0, -1.0, 0.0])
    assert d.axis_in_camera is not None
    ang = math.degrees(math.acos(float(np.clip(np.dot(d.axis_in_camera, axis_truth), -1, 1))))
    assert ang < 3.0
    assert d.conf > 0.5


def test_aruco_unknown_dictionary_is_a_config_error(lens: Lens) -> None:
    with pytest.raises(ConfigError, match="dictionary"):
        load_detector("aruco", {"dictionary": "DICT_NOPE", "marker_length_m": 0.01,
                                "tools": [{"id": "t", "marker_id": 1}]},
                      DetectorContext(lens.K, lens.dist, lens.size))


# --------------------------------------------------------------------------- ONNX


def _conv_model(path: Path, weights: tuple[float, float, float], bias: float,
                post: str = "Sigmoid", size: int = 64) -> None:
    """A 1x1 convolution of the RGB input, then ``post``: a tiny heat-map head of one tool."""
    import onnx
    from onnx import TensorProto, helper

    W = helper.make_tensor("W", TensorProto.FLOAT, [1, 3, 1, 1], list(weights))
    B = helper.make_tensor("B", TensorProto.FLOAT, [1], [bias])
    nodes = [helper.make_node("Conv", ["x", "W", "B"], ["z"])]
    if post:
        nodes.append(helper.make_node(post, ["z"], ["y"]))
    else:
        nodes.append(helper.make_node("Identity", ["z"], ["y"]))
    g = helper.make_graph(nodes, "heat",
                          [helper.make_tensor_value_info("x", TensorProto.FLOAT,
                                                         [1, 3, size, size])],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT,
                                                         [1, 1, size, size])], [W, B])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)])
    m.ir_version = 8
    onnx.checker.check_model(m)
    onnx.save(m, str(path))


def _green_spot(u: float, v: float, sigma_px: float = 40.0) -> np.ndarray:
    """Tissue-coloured frame with a green spot fading out from ``(u, v)`` (a Gaussian)."""
    ys, xs = np.mgrid[0:1024, 0:1280].astype(float)
    a = np.exp(-((xs - u) ** 2 + (ys - v) ** 2) / (2 * sigma_px ** 2))[..., None]
    img = (1 - a) * np.array([60.0, 70.0, 160.0]) + a * np.array([40.0, 220.0, 30.0])
    return np.asarray(np.round(img), dtype=np.uint8)


def test_onnx_heatmap_contract(tmp_path: Path, lens: Lens) -> None:
    """A model that lights up green: the point is the green spot's centre (to the heat map's
    resolution), its confidence the peak."""
    _conv_model(tmp_path / "m.onnx", (-3.0, 3.0, -3.0), -1.0)
    det = load_detector("onnx", {"model_path": "m.onnx", "tool_ids": ["tool1"]},
                        DetectorContext(lens.K, lens.dist, lens.size, str(tmp_path)))
    ds = det.detect(_green_spot(402.0, 611.0))
    assert [d.id for d in ds] == ["tool1"]
    # One heat-map cell is 20 x 16 px: the refined peak lies within a few pixels.
    assert abs(ds[0].u_px - 402.0) < 6.0 and abs(ds[0].v_px - 611.0) < 6.0
    assert 0.6 < ds[0].conf < 0.75   # sigmoid(3 (0.86 - 0.12 - 0.16) - 1) = 0.68
    assert det.detect(np.full((1024, 1280, 3), (60, 70, 160), np.uint8)) == []


def test_onnx_garbage_is_refused(tmp_path: Path, lens: Lens) -> None:
    ctx = DetectorContext(lens.K, lens.dist, lens.size, str(tmp_path))
    _conv_model(tmp_path / "raw.onnx", (-12.0, 12.0, -12.0), -2.0, post="")   # no sigmoid
    det = load_detector("onnx", {"model_path": "raw.onnx", "tool_ids": ["tool1"]}, ctx)
    with pytest.raises(DetectorError, match="outside"):
        det.detect(_green_spot(400.0, 600.0))
    _conv_model(tmp_path / "nan.onnx", (-1.0, -1.0, -1.0), -1.0, post="Log")  # log(<0) = NaN
    det = load_detector("onnx", {"model_path": "nan.onnx", "tool_ids": ["tool1"]}, ctx)
    with pytest.raises(DetectorError, match="non-finite"):
        det.detect(_green_spot(400.0, 600.0))
    # Two tools configured, one channel produced: a shape mismatch.
    _conv_model(tmp_path / "one.onnx", (-12.0, 12.0, -12.0), -2.0)
    det = load_detector("onnx", {"model_path": "one.onnx", "tool_ids": ["a", "b"]}, ctx)
    with pytest.raises(DetectorError, match="shape"):
        det.detect(_green_spot(400.0, 600.0))


def test_onnx_model_that_does_not_load(tmp_path: Path, lens: Lens) -> None:
    ctx = DetectorContext(lens.K, lens.dist, lens.size, str(tmp_path))
    with pytest.raises(DetectorError, match="does not exist"):
        load_detector("onnx", {"model_path": "missing.onnx", "tool_ids": ["t"]}, ctx)
    (tmp_path / "junk.onnx").write_bytes(b"\x08\x01garbage" * 10)
    with pytest.raises(DetectorError, match="does not load"):
        load_detector("onnx", {"model_path": "junk.onnx", "tool_ids": ["t"]}, ctx)


def test_unknown_detector_and_bad_options(lens: Lens) -> None:
    ctx = DetectorContext(lens.K, lens.dist, lens.size)
    with pytest.raises(ConfigError, match="available"):
        load_detector("nope", {}, ctx)
    with pytest.raises(ConfigError) as e:
        load_detector("markers", {"markers": [{"id": "t", "hsv_min": [0, 0], "hsv_max": [1, 2, 3]}]},
                      ctx)
    assert "detector.options.markers[0].hsv_min" in str(e.value)
