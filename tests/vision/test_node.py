"""The node's per-frame judgement, the sources' faults and frames on a Zenoh key."""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path
from typing import Any

import cv2
import msgpack
import numpy as np
import pytest

from lapctl.config import LapctlConfig
from lapctl.vision.config import SourceConfig, VisionConfig
from lapctl.vision.detectors import Detection, Detector, DetectorError
from lapctl.vision.lens import Lens
from lapctl.vision.node import VisionNode
from lapctl.vision.render import Conditions, Renderer, ToolPose
from lapctl.vision.sources import (
    CaptureSource,
    Frame,
    FrameRejected,
    SourceEnded,
    SourceError,
    decode_frame,
    encode_frame,
)

AX = (-0.7 / 0.9110, -0.3 / 0.9110, -0.5 / 0.9110)


class _Fixed(Detector):
    name = "fixed"

    def __init__(self, out: Any) -> None:
        self.out = out

    def detect(self, image: np.ndarray) -> list[Detection]:
        if isinstance(self.out, Exception):
            raise self.out
        return self.out  # type: ignore[no-any-return]


def _frame(lens: Lens, img: np.ndarray | None = None) -> Frame:
    w, h = lens.size
    return Frame(np.zeros((h, w, 3), np.uint8) if img is None else img, 123, "test", 0)


def test_a_rendered_frame_becomes_a_keypoint(cfg: LapctlConfig, vcfg: VisionConfig,
                                             lens: Lens, marker_detector: Detector) -> None:
    r = Renderer(lens, Conditions.named("specular"), seed=2)
    out = r.render(lambda t: [ToolPose("tool1", (0.035, 0.025, 0.075), AX, 0)], 0.0, 0)
    node = VisionNode(cfg, vcfg, lens, marker_detector)
    res = node.process(Frame(out.image, 987, "test", 0))
    assert res.keypoints is not None and res.keypoints.frame_stamp_ns == 987
    (kp,) = res.keypoints.points
    truth = out.truth["tool1"].px
    assert truth is not None and kp.id == "tool1" and kp.depth_m is None
    assert np.hypot(kp.u_px - truth[0], kp.v_px - truth[1]) < 4.0
    assert 0.0 < kp.conf <= 1.0


@pytest.mark.parametrize(("image", "why"), [
    (np.zeros((480, 640, 3), np.uint8), "size: frame is 640x480"),
    (np.zeros((1024, 1280), np.uint8), "format"),
    (np.zeros((1024, 1280, 3), np.float32), "format"),
    ("not an image", "format"),
])
def test_wrong_frames_are_refused(cfg: LapctlConfig, vcfg: VisionConfig, lens: Lens,
                                  image: Any, why: str) -> None:
    node = VisionNode(cfg, vcfg, lens, _Fixed([Detection("tool1", 600.0, 500.0, 0.9)]))
    res = node.process(Frame(image, 1, "test", 0))
    assert res.keypoints is None and res.refused.startswith(why)


@pytest.mark.parametrize("out", [
    DetectorError("model output garbage"),
    RuntimeError("boom"),
    [Detection("tool1", float("nan"), 500.0, 0.9)],
    [Detection("tool1", 600.0, 500.0, 1.5)],
    [Detection("tool1", 600.0, 500.0, 0.9), Detection("tool1", 610.0, 500.0, 0.9)],
    [Detection("tool1", 600.0, 500.0, 0.9, depth_m=-0.1)],
    "garbage",
])
def test_detector_garbage_publishes_nothing(cfg: LapctlConfig, vcfg: VisionConfig, lens: Lens,
                                            out: Any) -> None:
    node = VisionNode(cfg, vcfg, lens, _Fixed(out))
    res = node.process(_frame(lens))
    assert res.keypoints is None and res.refused.startswith("detector")
    assert node.counters["refused_detector"] == 1


def test_depth_outside_the_range_is_dropped_not_the_frame(cfg: LapctlConfig, vcfg: VisionConfig,
                                                          lens: Lens) -> None:
    node = VisionNode(cfg, vcfg, lens, _Fixed([Detection("a", 600.0, 500.0, 0.9, depth_m=2.0),
                                               Detection("b", 700.0, 500.0, 0.9, depth_m=0.07)]))
    res = node.process(_frame(lens))
    assert res.keypoints is not None and [p.id for p in res.keypoints.points] == ["b"]
    assert res.dropped == [("a", "depth_range")]


# --------------------------------------------------------------------------- files


def _video(path: Path, n: int, fps: float = 30.0) -> None:
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (320, 240))
    assert wr.isOpened()
    for k in range(n):
        img = np.full((240, 320, 3), 40, np.uint8)
        cv2.circle(img, (20 + 10 * k, 120), 8, (40, 220, 30), -1)
        wr.write(img)
    wr.release()


def test_file_source_stamps_from_the_file(tmp_path: Path) -> None:
    p = tmp_path / "v.avi"
    _video(p, 10)
    src = CaptureSource(SourceConfig(kind="file", uri=str(p), realtime=False))
    src.cfg = src.cfg.model_copy(update={"realtime": True})  # stamps from pts, paced
    frames = []
    with pytest.raises(SourceEnded):
        while True:
            frames.append(src.read())
    assert len(frames) == 10 and all(f.stamp_source == "file-pts" for f in frames)
    d = np.diff([f.capture_ns for f in frames]) * 1e-6
    assert np.allclose(d, 1000.0 / 30.0, atol=0.5)


def test_truncated_and_missing_files_are_errors(tmp_path: Path) -> None:
    with pytest.raises(SourceError, match="does not exist"):
        CaptureSource(SourceConfig(kind="file", uri=str(tmp_path / "none.avi")))
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"RIFF" + b"\x00" * 500)
    with pytest.raises(SourceError):
        src = CaptureSource(SourceConfig(kind="file", uri=str(junk)))
        src.read()
    p = tmp_path / "v.avi"
    _video(p, 30)
    data = p.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: len(data) // 2])
    src = CaptureSource(SourceConfig(kind="file", uri=str(cut), realtime=False))
    with pytest.raises(SourceError) as e:
        for _ in range(40):
            src.read()
    assert not isinstance(e.value, SourceEnded) or src.index < 30


def test_a_device_that_is_not_there(tmp_path: Path) -> None:
    with pytest.raises(SourceError, match="cannot open"):
        CaptureSource(SourceConfig(kind="v4l2", uri=str(tmp_path / "video9")))


# --------------------------------------------------------------------------- Zenoh frames


def test_frame_messages_round_trip_and_refusals() -> None:
    img = np.zeros((64, 80, 3), np.uint8)
    img[10:20, 30:40] = (1, 2, 3)
    now = time.time_ns()
    for enc in ("bgr8", "rgb8", "png"):
        back, cap, seq = decode_frame(encode_frame(img, now, 5, enc), 1 << 20, now)
        assert np.array_equal(back, img) and cap == now and seq == 5
    good = msgpack.unpackb(encode_frame(img, now, 1, "bgr8"))
    cases = {
        "too_large": encode_frame(img, now, 1, "bgr8") + b"\x00" * (1 << 20),
        "malformed": b"\xc1\xc1",
        "schema": msgpack.packb({**good, "v": 2}),
        "type": msgpack.packb({**good, "width": 1.5}),
        "range": msgpack.packb({**good, "width": 81}),
        "future": msgpack.packb({**good, "capture_ns": now + 10**9}),
        "stale": msgpack.packb({**good, "capture_ns": now - 5 * 10**9}),
        "corrupt": msgpack.packb({**good, "encoding": "jpeg", "data": b"\xff\xd8junk"}),
    }
    for reason, payload in cases.items():
        with pytest.raises(FrameRejected) as e:
            decode_frame(payload, 1 << 20, now)
        assert e.value.reason == reason, (reason, str(e.value))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.integration
def test_node_on_zenoh_frames_survives_a_flood(cfg: LapctlConfig, vcfg: VisionConfig,
                                               lens: Lens, marker_detector: Detector) -> None:
    """A grabber publishes rendered frames on a key of the node's own frame session; a flood of
    malformed messages on the same key is counted and never becomes a keypoint; the good
    frames still come through as in/keypoints on the daemon's router."""
    import zenoh

    from lapctl.net.session import open_session
    from lapctl.vision.sources import ZenohFrameSource

    rport, fport = _free_port(), _free_port()
    zc = cfg.zenoh.model_copy(update={"listen": [f"tcp/127.0.0.1:{rport}"]})
    router = open_session(zc)
    node_sess = open_session(zc, mode="client", listen=[], connect=[f"tcp/127.0.0.1:{rport}"])
    sc = SourceConfig(kind="zenoh", uri="cam/frames", listen=[f"tcp/127.0.0.1:{fport}"])
    node = VisionNode(cfg, vcfg.model_copy(update={"source": sc}), lens, marker_detector)
    got: list[Any] = []
    sub = router.declare_subscriber("lapctl/lap0/in/keypoints", lambda s: got.append(
        msgpack.unpackb(s.payload.to_bytes())))
    src_box: list[ZenohFrameSource] = []
    opened = threading.Event()

    def make() -> ZenohFrameSource:
        s = ZenohFrameSource(sc, zc)
        src_box.append(s)
        opened.set()
        return s

    th = threading.Thread(target=node.run, args=(make, node_sess, "lapctl/lap0", 20.0))
    th.start()
    assert opened.wait(10.0)
    grab_conf = zenoh.Config()
    grab_conf.insert_json5("mode", '"client"')
    grab_conf.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{fport}"]')
    grab_conf.insert_json5("scouting/multicast/enabled", "false")
    grab_conf.insert_json5("transport/shared_memory/enabled", "false")
    grab = zenoh.open(grab_conf)
    pub = grab.declare_publisher("cam/frames")
    r = Renderer(lens, Conditions.named("clean"), seed=3)
    img = r.render(lambda t: [ToolPose("tool1", (0.0, 0.0, 0.08), AX, 0)], 0.0, 0).image
    try:
        deadline = time.monotonic() + 15.0
        k = 0
        while time.monotonic() < deadline and len(got) < 5:
            for _ in range(50):
                pub.put(b"\x93\x01\x02")                       # malformed
                pub.put(msgpack.packb({"v": 1, "seq": 1}))      # fields missing
            pub.put(encode_frame(img, time.time_ns(), k, "jpeg"))
            k += 1
            time.sleep(0.05)
        assert len(got) >= 5
        assert all(m["points"] and m["points"][0]["id"] == "tool1" for m in got)
        rej = src_box[0].rejected
        assert rej["malformed"] > 0 and rej["type"] > 0
    finally:
        node.stop()
        th.join(10.0)
        grab.close()
        sub.undeclare()
        node_sess.close()
        router.close()
    assert not th.is_alive()
