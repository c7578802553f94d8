"""``lapctl vision --source sim``: the simulator's arm and scene, seen through rendered pixels.

It replaces ``lapctl sim`` beside a daemon whose adapter is ``zenoh``: the same plant
(:class:`hw_adapters.sim.SimRunner`: joint state, commands, targets, instruments) except that
its simulated keypoints are not published; instead every camera capture of the plant (the TRUE
camera pose and the instruments at the capture instant) is rendered
(:mod:`lapctl.vision.render`) and goes through the node like a camera's frame: detector,
undistortion, ``in/keypoints`` stamped with the capture time. Rendering takes the place of the
camera's exposure and readout: the plant's own latency is switched off by nothing, so a frame is
published ``latency_s`` + render + detection after capture.

Instruments: each tool's shaft runs from its tip to a port fixed in the scene (left and right
of the scope, 7 cm above the tips' plane), as instruments pivot about their own trocars.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from typing import Any

import numpy as np

from lapctl.config.models import LapctlConfig
from lapctl.vision.config import VisionConfig
from lapctl.vision.lens import Lens
from lapctl.vision.node import VisionNode
from lapctl.vision.render import Conditions, Plane, Renderer, ToolPose
from lapctl.vision.sources import Frame, Source, SourceEnded

_log = logging.getLogger("lapctl.vision")

#: Where each tool's port lies from its start point, in the start camera frame [m], by index.
PORT_OFFSETS_M = ((-0.10, -0.04, -0.07), (0.10, -0.04, -0.07), (-0.08, 0.06, -0.07),
                  (0.08, 0.06, -0.07))


@dataclasses.dataclass
class _Capture:
    t_s: float
    T_camera_in_base: np.ndarray
    index: int


class SimScene:
    """The plant's instruments as :class:`ToolPose` s in a camera, and its tissue plane."""

    def __init__(self, plant: Any, tissue_depth_m: float) -> None:
        self.plant = plant
        T0 = plant.T_camera_in_base()
        R0, o0 = T0[:3, :3], T0[:3, 3]
        self.ports = {}
        for k, tool in enumerate(plant.tool_ids):
            off = np.asarray(PORT_OFFSETS_M[k % len(PORT_OFFSETS_M)])
            self.ports[tool] = plant.tip_in_base(tool, 0.0) + R0 @ off
        self.plane = Plane(o0 + R0[:, 2] * tissue_depth_m, R0[:, 0], R0[:, 1])

    def tools_at(self, T_camera_in_base: np.ndarray) -> Any:
        """``t -> [ToolPose]`` in the camera at ``T_camera_in_base``."""
        R, o = T_camera_in_base[:3, :3], T_camera_in_base[:3, 3]
        ids = self.plant.tool_ids

        def at(t: float) -> list[ToolPose]:
            out = []
            for k, tool in enumerate(ids):
                tip = self.plant.tip_in_base(tool, max(t, 0.0))
                axis = self.ports[tool] - tip
                axis = axis / max(float(np.linalg.norm(axis)), 1e-9)
                pc, ac = R.T @ (tip - o), R.T @ axis
                out.append(ToolPose(tool, (float(pc[0]), float(pc[1]), float(pc[2])),
                                    (float(ac[0]), float(ac[1]), float(ac[2])), k))
            return out

        return at


class SimFrameSource(Source):
    """Renders the plant's captures as they come (the newest; older ones are superseded)."""

    kind = "sim"
    stamp_source = "sim-capture"

    def __init__(self, runner: Any, renderer: Renderer, scene: SimScene) -> None:
        self.runner = runner
        self.renderer = renderer
        self.scene = scene
        self._cond = threading.Condition()
        self._latest: _Capture | None = None
        self._closed = False
        self.rendered = 0
        self.render_ms: list[float] = []
        plant = runner.plant
        orig = plant._capture

        def capture(t_cap: float) -> None:  # the plant's state at the capture instant
            orig(t_cap)
            T = plant.true_model.camera_pose(plant._link_angles(plant._q_motor))
            with self._cond:
                self._latest = _Capture(t_cap, T, plant.frames_captured - 1)
                self._cond.notify_all()

        plant._capture = capture

    def read(self) -> Frame:
        with self._cond:
            while self._latest is None and not self._closed:
                self._cond.wait(0.1)
            if self._closed:
                raise SourceEnded("simulator stopped")
            cap, self._latest = self._latest, None
        assert cap is not None
        t0 = time.perf_counter()
        r = self.renderer.render(self.scene.tools_at(cap.T_camera_in_base), cap.t_s, cap.index,
                                 cap.T_camera_in_base)
        self.render_ms.append((time.perf_counter() - t0) * 1e3)
        self.rendered += 1
        capture_ns = self.runner._wall0_ns + round(cap.t_s * 1e9)
        return Frame(r.image, capture_ns, self.stamp_source, cap.index, truth=r.truth)

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def describe(self) -> dict[str, Any]:
        ms = self.render_ms[-200:]
        return {"kind": "sim", "stamp_source": self.stamp_source, "rendered": self.rendered,
                "render_ms_p50": round(float(np.median(ms)), 2) if ms else None}


def make_runner(cfg: LapctlConfig, session: Any, scenario: str, seed: int) -> Any:
    """A :class:`hw_adapters.sim.SimRunner` that publishes no simulated keypoints."""
    from hw_adapters.sim import SimRunner

    class _PixelRunner(SimRunner):
        def _publish(self, obs: Any, now_ns: int) -> None:
            if obs.keypoints is not None:
                self.frames_published += 1  # a capture went to the renderer instead
            super()._publish(dataclasses.replace(obs, keypoints=None), now_ns)

    return _PixelRunner(cfg, session, scenario, seed, cfg.loop.rate_hz,
                        publish_instruments=False)


def run_sim(node: VisionNode, cfg: LapctlConfig, vcfg: VisionConfig, session: Any, root: str,
            duration_s: float | None) -> dict[str, Any]:
    """Run the plant (its thread), the renderer and the node until stopped; the summary."""
    sc = vcfg.source
    scenario = sc.scenario or cfg.sim.scenario
    seed = cfg.sim.seed if sc.seed is None else sc.seed
    runner = make_runner(cfg, session, scenario, seed)
    runner.subscribe_commands()
    cond = Conditions(**sc.conditions)
    lens = Lens.from_config(vcfg.lens, cfg.camera, vcfg.undistort)
    renderer = Renderer(lens, cond, seed)
    scene = SimScene(runner.plant, cond.tissue_depth_m)
    renderer.plane = scene.plane
    src = SimFrameSource(runner, renderer, scene)
    view = None
    if vcfg.view.enabled:
        from lapctl.vision.view import VisionView

        view = VisionView(vcfg.view, cfg.robot.name)
        view.start()
        node.on_result = view.offer
    runner.start()
    try:
        node.run(lambda: src, session, root, duration_s)
    finally:
        runner.close()
        if view is not None:
            view.stop()
    out = runner.summary()
    out["vision"] = node.status()
    return out


__all__ = ["PORT_OFFSETS_M", "SimFrameSource", "SimScene", "make_runner", "run_sim"]
