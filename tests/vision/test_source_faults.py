"""A camera that stalls and one unplugged mid-run: a status the daemon can see, never a keypoint.

The fake is at the hardware boundary only: ``cv2.VideoCapture`` replaced by a capture that
behaves as OpenCV's V4L2 backend documents it (``grab()`` blocks until the driver has a buffer,
returns False once the device is gone; ``CAP_PROP_POS_MSEC`` is the buffer's CLOCK_MONOTONIC
time stamp; a device that is not there does not open). Everything else is real: the node's
``CaptureSource`` and reader thread, the marker detector on a rendered frame, Zenoh sessions on
loopback, the status and keypoint messages as the daemon receives them.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable
from typing import Any

import cv2
import msgpack
import numpy as np
import pytest

from lapctl.config import LapctlConfig
from lapctl.vision import sources
from lapctl.vision.config import SourceConfig, VisionConfig
from lapctl.vision.detectors import Detector
from lapctl.vision.lens import Lens
from lapctl.vision.node import VisionNode
from lapctl.vision.render import Conditions, Renderer, ToolPose
from lapctl.vision.sources import CaptureSource

AX = (-0.7 / 0.9110, -0.3 / 0.9110, -0.5 / 0.9110)
ROOT = "lapctl/lap0"


class Device:
    """The camera behind ``/dev/video7``: plugged or not, streaming or stalled, 30 fps."""

    def __init__(self, image: np.ndarray, fps: float = 30.0) -> None:
        self.image = image
        self.period_s = 1.0 / fps
        self.plugged = True
        self.streaming = threading.Event()
        self.streaming.set()
        self.lock = threading.Lock()
        self.captures_wall_ns: list[int] = []  # when each delivered frame was exposed

    def unplug(self) -> None:
        self.plugged = False
        self.streaming.set()  # a blocked grab() returns (and fails)

    def plug(self) -> None:
        self.plugged = True

    def stall(self) -> None:
        with self.lock:  # no frame is delivered once this returns
            self.streaming.clear()

    def resume(self) -> None:
        self.streaming.set()

    def delivered(self) -> list[int]:
        with self.lock:
            return list(self.captures_wall_ns)


class FakeCapture:
    """``cv2.VideoCapture`` of :class:`Device`, as the V4L2 backend behaves."""

    device: Device

    def __init__(self, target: Any, api: int = cv2.CAP_ANY) -> None:
        self.opened = self.device.plugged and target == "/dev/video7"
        self.ts_ms = 0.0
        self.next_s = time.monotonic()

    def isOpened(self) -> bool:
        return self.opened

    def grab(self) -> bool:
        d = self.device
        while True:
            if not (self.opened and d.plugged):
                return False
            if not d.streaming.wait(0.05):  # the driver has no buffer: grab() blocks
                continue
            wait = self.next_s - time.monotonic()
            if wait > 0:
                time.sleep(wait)  # the sensor's frame period
            with d.lock:
                if not d.streaming.is_set():
                    continue
                if not (self.opened and d.plugged):
                    return False
                self.next_s = max(self.next_s + d.period_s, time.monotonic())
                exposed = time.monotonic_ns() - 3_000_000  # 3 ms before the buffer is ready
                self.ts_ms = exposed * 1e-6
                d.captures_wall_ns.append(time.time_ns() - (time.monotonic_ns() - exposed))
                return True

    def retrieve(self) -> tuple[bool, np.ndarray | None]:
        if not self.opened:
            return False, None
        return True, self.device.image.copy()

    def get(self, prop: int) -> float:
        if prop == cv2.CAP_PROP_POS_MSEC:
            return self.ts_ms
        return 0.0

    def release(self) -> None:
        self.opened = False


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Link:
    """The daemon's side: keypoints and the node's status as received on the router."""

    def __init__(self, router: Any) -> None:
        self.cond = threading.Condition()
        self.keypoints: list[dict[str, Any]] = []
        self.status: list[dict[str, Any]] = []
        self._subs = [
            router.declare_subscriber(f"{ROOT}/in/keypoints", lambda s: self._add(
                self.keypoints, s)),
            router.declare_subscriber(f"{ROOT}/vision/status", lambda s: self._add(
                self.status, s)),
        ]

    def _add(self, to: list[dict[str, Any]], sample: Any) -> None:
        m = msgpack.unpackb(sample.payload.to_bytes())
        m["_rx_ns"] = time.time_ns()
        with self.cond:
            to.append(m)
            self.cond.notify_all()

    def wait(self, what: str, pred: Callable[[], bool], timeout_s: float = 15.0) -> None:
        with self.cond:
            assert self.cond.wait_for(pred, timeout_s), f"timed out waiting for {what}"

    def latest_status(self) -> dict[str, Any]:
        with self.cond:
            return self.last()

    def last(self) -> dict[str, Any]:
        """The newest status (call with ``cond`` held, as the predicates of :meth:`wait` are)."""
        return self.status[-1] if self.status else {"state": "", "reason": ""}

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


@pytest.fixture()
def rig(cfg: LapctlConfig, vcfg: VisionConfig, lens: Lens, marker_detector: Detector,
        monkeypatch: pytest.MonkeyPatch) -> Any:
    """The node on a fake V4L2 camera, publishing to a router on loopback."""
    from lapctl.net.session import open_session

    img = Renderer(lens, Conditions.named("clean"), seed=3).render(
        lambda t: [ToolPose("tool1", (0.0, 0.0, 0.08), AX, 0)], 0.0, 0).image
    dev = Device(img)
    FakeCapture.device = dev
    monkeypatch.setattr(sources.cv2, "VideoCapture", FakeCapture)
    port = _free_port()
    zc = cfg.zenoh.model_copy(update={"listen": [f"tcp/127.0.0.1:{port}"]})
    router = open_session(zc)
    node_sess = open_session(zc, mode="client", listen=[], connect=[f"tcp/127.0.0.1:{port}"])
    sc = SourceConfig(kind="v4l2", uri="/dev/video7", stall_timeout_s=0.3, reopen_s=0.2)
    v = vcfg.model_copy(update={"source": sc, "status": vcfg.status.model_copy(
        update={"rate_hz": 20.0})})
    node = VisionNode(cfg, v, lens, marker_detector)
    link = Link(router)
    opens: list[int] = []

    def make() -> CaptureSource:
        opens.append(time.monotonic_ns())
        return CaptureSource(sc)

    th = threading.Thread(target=node.run, args=(make, node_sess, ROOT, 60.0))
    th.start()
    try:
        yield dev, link, opens
    finally:
        node.stop()
        th.join(10.0)
        link.close()
        node_sess.close()
        router.close()
    assert not th.is_alive()


def _stamps_are_frames(link: Link, dev: Device) -> None:
    """Every keypoint message is a frame the camera delivered, stamped with its exposure (the
    V4L2 buffer time mapped to the wall clock, within 1 ms)."""
    frames = np.array(dev.delivered())
    with link.cond:
        kp = list(link.keypoints)
    assert kp
    for m in kp:
        assert float(np.min(np.abs(frames - m["frame_stamp_ns"]))) < 1e6, m["frame_stamp_ns"]
        assert [p["id"] for p in m["points"]] == ["tool1"]


@pytest.mark.integration
def test_a_stalled_camera_is_a_fault_and_publishes_nothing(rig: Any) -> None:
    dev, link, _ = rig
    link.wait("keypoints", lambda: len(link.keypoints) >= 5)
    assert link.latest_status().get("stamp_source") == "v4l2-buffer"
    dev.stall()
    t_stall = time.time_ns()
    n_frames = len(dev.delivered())
    link.wait("the stall in the status", lambda: link.last()["state"] == "fault"
              and "source stalled" in link.last()["reason"])
    st = link.latest_status()
    assert "source.stall_timeout_s 0.3 s" in st["reason"]
    assert len(dev.delivered()) == n_frames  # the camera gave nothing meanwhile
    # Nothing published for the stall: every keypoint is a frame exposed before it.
    _stamps_are_frames(link, dev)
    with link.cond:
        assert all(m["frame_stamp_ns"] < t_stall for m in link.keypoints)
        n_kp = len(link.keypoints)
    # The stream comes back: publishing resumes, the status says ok.
    dev.resume()
    link.wait("keypoints after the stall", lambda: len(link.keypoints) >= n_kp + 5)
    link.wait("ok after the stall", lambda: link.last()["state"] == "ok")
    _stamps_are_frames(link, dev)


@pytest.mark.integration
def test_an_unplugged_camera_is_a_fault_reopened_when_it_returns(rig: Any) -> None:
    dev, link, opens = rig
    link.wait("keypoints", lambda: len(link.keypoints) >= 5)
    dev.unplug()
    t_gone = time.time_ns()
    link.wait("the loss in the status", lambda: link.last()["state"] == "fault"
              and "device unplugged or stream lost" in link.last()["reason"])
    # Reopened every reopen_s while it is gone: each attempt fails and says so.
    n_open = len(opens)
    link.wait("a failed reopen", lambda: len(opens) >= n_open + 2
              and "cannot open v4l2 '/dev/video7'" in link.last()["reason"])
    assert link.latest_status()["state"] == "fault"
    assert link.latest_status()["counters"]["faults"] >= 2
    with link.cond:
        assert all(m["frame_stamp_ns"] < t_gone for m in link.keypoints)
        n_kp = len(link.keypoints)
    _stamps_are_frames(link, dev)
    # Plugged back: reopened, publishing again with fresh frames.
    t_back = time.time_ns()
    dev.plug()
    link.wait("keypoints after the replug", lambda: len(link.keypoints) >= n_kp + 5)
    link.wait("ok after the replug", lambda: link.last()["state"] == "ok")
    with link.cond:
        assert link.keypoints[-1]["frame_stamp_ns"] > t_back
    _stamps_are_frames(link, dev)
