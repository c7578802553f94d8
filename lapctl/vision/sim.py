"""``lapctl vision --source sim``: the simulator's arm and scene, seen through rendered pixels.

It replaces ``lapctl sim`` beside a daemon whose adapter is ``zenoh``: the same plant
(:class:`hw_adapters.sim.SimRunner`: joint state, commands, targets, instruments) except that
its simulated keypoints are not published; instead every camera capture of the plant (the TRUE
camera pose and the instruments at the capture instant) is rendered
(:mod:`lapctl.vision.render`, in a process of its own with ``source.render_process``) and
goes through the node like a camera's frame: detector,
undistortion, ``in/keypoints`` stamped with the capture time. Rendering takes the place of the
camera's exposure and readout: the plant's own latency is switched off by nothing, so a frame is
published ``latency_s`` + render + detection after capture.

Instruments: each tool's shaft runs from its tip to a port fixed in the scene (left and right
of the scope, 7 cm above the tips' plane), as instruments pivot about their own trocars.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import threading
import time
from collections import deque
from typing import Any

import numpy as np

from lapctl.config.models import LapctlConfig
from lapctl.vision.config import VisionConfig
from lapctl.vision.lens import Lens
from lapctl.vision.node import VisionNode
from lapctl.vision.render import Conditions, Plane, Rendered, Renderer, ToolPose, exposure_times
from lapctl.vision.sources import Frame, Source, SourceEnded, SourceError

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


def _render_main(conn: Any, lens: Lens, cond: Conditions, seed: int, plane: Plane,
                 shm_name: str) -> None:
    """The render process: jobs ``(t_s, index, T_camera_in_base, [(t, [ToolPose])])`` in, the
    image into the shared buffer and ``(truth, render_ms)`` out; ``None`` ends it."""
    from multiprocessing import shared_memory

    from lapctl.daemon.app import limit_blas_threads

    limit_blas_threads()
    r = Renderer(lens, cond, seed, plane)
    w, h = lens.size
    shm = shared_memory.SharedMemory(name=shm_name)
    try:
        buf = np.ndarray((h, w, 3), np.uint8, buffer=shm.buf)
        conn.send("ready")
        while True:
            job = conn.recv()
            if job is None:
                break
            t_s, index, T, samples = job
            table = dict(samples)
            t0 = time.perf_counter()
            out = r.render(table.__getitem__, t_s, index, np.asarray(T, float))
            buf[...] = out.image
            conn.send((out.truth, (time.perf_counter() - t0) * 1e3))
    finally:
        del buf
        shm.close()


class RenderProcess:
    """:class:`Renderer` in a process of its own (``multiprocessing``, spawn), the frame
    passed back through shared memory: the plant's thread and the node keep this process's
    interpreter. Same frames as the in-process renderer (tests/vision/test_sim_source.py)."""

    def __init__(self, lens: Lens, cond: Conditions, seed: int, plane: Plane,
                 start_timeout_s: float = 60.0) -> None:
        import multiprocessing as mp
        from multiprocessing import shared_memory

        self.cond = cond
        self.size = lens.size
        self._closed = False
        w, h = lens.size
        self._shm = shared_memory.SharedMemory(create=True, size=w * h * 3)
        self._buf = np.ndarray((h, w, 3), np.uint8, buffer=self._shm.buf)
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_render_main, name="lapctl-vision-render", daemon=True,
                                args=(child, lens, cond, seed, plane, self._shm.name))
        self.proc.start()
        child.close()
        self.last_render_ms = 0.0
        try:
            self._wait(start_timeout_s, "start")
            if self._conn.recv() != "ready":
                raise SourceError("the render process did not start")
        except BaseException:
            self.close()
            raise

    def _wait(self, timeout_s: float, what: str) -> None:
        end = time.monotonic() + timeout_s
        while not self._conn.poll(0.1):
            if not self.proc.is_alive():
                raise SourceError(f"the render process died (exit code {self.proc.exitcode}) "
                                  f"before its {what}")
            if time.monotonic() > end:
                raise SourceError(f"the render process gave no {what} within {timeout_s:g} s")

    def render(self, tools_at: Any, t_s: float, frame_index: int,
               T_camera_in_base: np.ndarray | None = None) -> Rendered:
        """As :meth:`Renderer.render` (the instruments are evaluated here, at the exposure's
        instants, and sent)."""
        times = exposure_times(self.cond, t_s)
        samples = [(t, tools_at(t)) for t in dict.fromkeys([*times, float(t_s)])]
        T = None if T_camera_in_base is None else np.asarray(T_camera_in_base, float)
        try:
            self._conn.send((t_s, frame_index, T, samples))
            self._wait(30.0, "frame")
            truth, ms = self._conn.recv()
        except (OSError, EOFError, BrokenPipeError) as e:
            raise SourceError(f"the render process is gone: {type(e).__name__}: {e}") from e
        self.last_render_ms = float(ms)
        return Rendered(self._buf.copy(), truth)

    def close(self) -> None:
        """Stop the process and free the buffer (once)."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(OSError):
            if self.proc.is_alive():
                self._conn.send(None)
                self.proc.join(5.0)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(5.0)
        self._conn.close()
        del self._buf
        self._shm.close()
        with contextlib.suppress(FileNotFoundError):
            self._shm.unlink()


class SimFrameSource(Source):
    """Renders the plant's captures as they come (the newest; older ones are superseded)."""

    kind = "sim"
    stamp_source = "sim-capture"

    def __init__(self, runner: Any, renderer: Renderer | RenderProcess, scene: SimScene) -> None:
        self.runner = runner
        self.renderer = renderer
        self.scene = scene
        self._cond = threading.Condition()
        self._latest: _Capture | None = None
        self._closed = False
        self.rendered = 0
        # The newest 200 frames' render times (the status's median): a list grew by 30 a second.
        self.render_ms: deque[float] = deque(maxlen=200)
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
        # The wall time of the frame here (in a render process: its own time plus the hand-off).
        self.render_ms.append((time.perf_counter() - t0) * 1e3)
        self.rendered += 1
        capture_ns = self.runner._wall0_ns + round(cap.t_s * 1e9)
        return Frame(r.image, capture_ns, self.stamp_source, cap.index, truth=r.truth)

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def describe(self) -> dict[str, Any]:
        ms = list(self.render_ms)  # one copy (the reader thread appends)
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
    scene = SimScene(runner.plant, cond.tissue_depth_m)
    renderer: Renderer | RenderProcess = (RenderProcess(lens, cond, seed, scene.plane)
                                          if sc.render_process
                                          else Renderer(lens, cond, seed, scene.plane))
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
        if isinstance(renderer, RenderProcess):
            renderer.close()
        if view is not None:
            view.stop()
    out = runner.summary()
    out["vision"] = node.status()
    return out


__all__ = ["PORT_OFFSETS_M", "RenderProcess", "SimFrameSource", "SimScene", "make_runner",
           "run_sim"]
