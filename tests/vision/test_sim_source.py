"""``lapctl vision --source sim``: the render process gives the in-process renderer's frames,
a dead one is a source error, and the whole path (plant, render process, node) publishes
keypoints on a real Zenoh router."""

from __future__ import annotations

import socket
import threading
from multiprocessing import shared_memory
from typing import Any

import msgpack
import numpy as np
import pytest

from lapctl.config import LapctlConfig
from lapctl.vision.config import VisionConfig
from lapctl.vision.detectors import Detector
from lapctl.vision.lens import Lens
from lapctl.vision.render import Conditions, Plane, Renderer, ToolPose
from lapctl.vision.sim import RenderProcess
from lapctl.vision.sources import SourceError

AX = (-0.7 / 0.9110, -0.3 / 0.9110, -0.5 / 0.9110)
PLANE = Plane(np.array([0.0, 0.0, 0.11]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))


def _tools(t: float) -> list[ToolPose]:
    return [ToolPose("tool1", (0.01 + 0.2 * t, 0.004, 0.08), AX, 0),
            ToolPose("tool2", (-0.02, 0.01 - 0.1 * t, 0.07), (0.6 / 0.98, -0.75 / 0.98,
                                                             -0.2 / 0.98), 1)]


def test_the_render_process_gives_the_same_frames(lens: Lens) -> None:
    cond = Conditions(exposure_s=1.0 / 30.0, blur_samples=5, smoke=0.3)
    local = Renderer(lens, cond, 5, PLANE)
    rp = RenderProcess(lens, cond, 5, PLANE)
    try:
        for k, t in enumerate((0.0, 0.05, 0.1)):
            T = np.eye(4)
            T[:3, 3] = (0.001 * k, 0.0, 0.0)
            a, b = local.render(_tools, t, k, T), rp.render(_tools, t, k, T)
            assert np.array_equal(a.image, b.image)
            assert a.truth == b.truth
        assert rp.last_render_ms > 0.0
    finally:
        rp.close()
    assert not rp.proc.is_alive()
    with pytest.raises(FileNotFoundError):
        shared_memory.SharedMemory(name=rp._shm.name)
    rp.close()  # twice is harmless


def test_a_dead_render_process_is_a_source_error(lens: Lens) -> None:
    rp = RenderProcess(lens, Conditions(), 1, PLANE)
    try:
        rp.proc.kill()
        rp.proc.join(10.0)
        with pytest.raises(SourceError, match="render process"):
            rp.render(_tools, 0.0, 0, np.eye(4))
    finally:
        rp.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.integration
@pytest.mark.parametrize("render_process", [False, True])
def test_source_sim_publishes_rendered_keypoints(vcfg: VisionConfig, lens: Lens,
                                                 marker_detector: Detector,
                                                 render_process: bool) -> None:
    """The plant, its captures rendered (in the node's process or the render process), the
    marker detector, the node: keypoints of tool1 with increasing capture stamps on the
    daemon's router."""
    from lapctl.config.load import load_config
    from lapctl.net.session import open_session
    from lapctl.resources import packaged_file
    from lapctl.vision.node import VisionNode
    from lapctl.vision.sim import run_sim

    cfg: LapctlConfig = load_config(packaged_file("sim-node.toml"))
    port = _free_port()
    zc = cfg.zenoh.model_copy(update={"listen": [f"tcp/127.0.0.1:{port}"]})
    cfg = cfg.model_copy(update={"zenoh": zc})
    router = open_session(zc)
    sess = open_session(zc, mode="client", listen=[], connect=[f"tcp/127.0.0.1:{port}"])
    got: list[dict[str, Any]] = []
    cond = threading.Condition()

    def on_kp(s: Any) -> None:
        with cond:
            got.append(msgpack.unpackb(s.payload.to_bytes()))
            cond.notify_all()

    sub = router.declare_subscriber("lapctl/lap0/in/keypoints", on_kp)
    v = vcfg.model_copy(update={
        "view": vcfg.view.model_copy(update={"enabled": False}),
        "source": vcfg.source.model_copy(update={"render_process": render_process})})
    node = VisionNode(cfg, v, lens, marker_detector)
    out: dict[str, Any] = {}
    th = threading.Thread(target=lambda: out.update(run_sim(node, cfg, v, sess, "lapctl/lap0",
                                                            60.0)))
    th.start()
    try:
        with cond:
            assert cond.wait_for(lambda: len(got) >= 5, 60.0), "no keypoints"
    finally:
        node.stop()
        th.join(30.0)
        sub.undeclare()
        sess.close()
        router.close()
    assert not th.is_alive()
    stamps = [m["frame_stamp_ns"] for m in got]
    assert bool(np.all(np.diff(stamps) > 0))
    assert all(m["points"] and m["points"][0]["id"] == "tool1" for m in got)
    assert out["vision"]["source"]["kind"] == "sim" and out["vision"]["counters"]["published"] >= 5
