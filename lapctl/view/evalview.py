"""The live view of ``lapctl eval --view`` / ``--record``: the same channels, from the lockstep
simulation instead of the daemon.

Each run gets a fresh scene (its own executed path) and publishes synchronously from the eval
loop at ``[view] rate_hz`` of simulated time (nothing runs in real time there, so no thread is
needed). Messages are stamped ``start + simulated time`` (the wall clock at the run's start).
``--view`` serves them on the read-only WebSocket server and paces the simulation to real time
so a person can watch; ``--record DIR`` writes one MCAP per run through the Foxglove SDK's writer
(``<strategy>-seed<k>[-nominal].mcap``), to scrub through in Foxglove with the same layout.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import foxglove

from lapctl.config.models import LapctlConfig
from lapctl.controller.types import KeypointFrame
from lapctl.eval.runner import Array, Job, Observer
from lapctl.spine import TickResult
from lapctl.view.feed import ViewFeed
from lapctl.view.scene import ViewGeometry, ViewScene
from lapctl.view.server import FoxgloveSink, ViewPublisher, start_websocket, view_url

_log = logging.getLogger("lapctl.view")


def run_name(job: Job) -> str:
    """``<strategy>-seed<k>[-nominal]``: the MCAP file name of one run (without ``.mcap``)."""
    return f"{job.strategy}-seed{job.seed}{'-nominal' if job.nominal else ''}"


class EvalView:
    """Observers for :func:`lapctl.eval.runner.evaluate` (``observe=``); see the module docstring.

    Use as a context manager (it starts and stops the server).
    """

    def __init__(self, cfg: LapctlConfig, live: bool, record_dir: Path | None,
                 realtime: bool | None = None) -> None:
        self.cfg = cfg
        self.live = live
        self.realtime = live if realtime is None else realtime
        self.record_dir = record_dir
        self.context = foxglove.Context()
        self.sink = FoxgloveSink(self.context)
        self.geom = ViewGeometry.from_config(cfg)
        self.server: Any = None
        self.url = ""
        self.files: list[Path] = []

    def __enter__(self) -> EvalView:
        if self.live:
            self.server = start_websocket(self.cfg, self.context)
            self.url = view_url(self.server)
            _log.info("live view of the evaluation; open in Foxglove: %s", self.url)
        if self.record_dir is not None:
            self.record_dir.mkdir(parents=True, exist_ok=True)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.server is not None:
            with contextlib.suppress(Exception):
                self.server.stop()
        self.sink.close()

    @contextlib.contextmanager
    def observe(self, job: Job) -> Iterator[Observer]:
        """The observer of one run (and its MCAP file while it lasts)."""
        writer = None
        if self.record_dir is not None:
            path = self.record_dir / f"{run_name(job)}.mcap"
            writer = foxglove.open_mcap(path, allow_overwrite=True, context=self.context)
            self.files.append(path)
        feed = ViewFeed(self.cfg.view.rate_hz)
        pub = ViewPublisher(feed, ViewScene(self.geom, self.cfg.view.trail_s), [self.sink])
        t0_ns = time.time_ns()
        wall0 = time.monotonic()
        feed.event(t0_ns, "info", f"eval run {run_name(job)}")
        pub.publish_events()

        def observer(k: int, now_ns: int, res: TickResult, kp: KeypointFrame | None,
                     qd: Array) -> None:
            for t in res.transitions:
                feed.transition(t, t0_ns + t.stamp_ns)
            out = res.output
            if out is None or not feed.due(now_ns):
                if feed.events:
                    pub.publish_events()
                return
            feed.put(t0_ns + now_ns, k, out, kp, qd, res.state.value, job.strategy,
                     float(out.stage_us.get("total", 0.0)), 0.0)
            pub.step()
            if self.realtime:
                ahead = now_ns * 1e-9 - (time.monotonic() - wall0)
                if ahead > 0:
                    time.sleep(ahead)

        try:
            yield observer
        finally:
            if writer is not None:
                writer.close()


__all__ = ["EvalView", "run_name"]
