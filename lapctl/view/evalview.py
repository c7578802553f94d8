"""The live view of ``lapctl eval --view`` / ``--record``: the same channels, from the lockstep
simulation instead of the daemon.

Each run gets a fresh scene (its own executed path) and publishes synchronously from the eval
loop at ``[view] rate_hz`` of simulated time (nothing runs in real time there, so no thread is
needed). Messages are stamped ``start + simulated time`` (the wall clock at the run's start).
``--view`` serves them on the read-only WebSocket server and paces the simulation to real time
so a person can watch; ``--record DIR`` writes one MCAP per run (``<strategy>-seed<k>[-nominal]
.mcap``) with the flight recorder (:class:`lapctl.recorder.Recorder`, in the eval's thread, so
nothing is dropped): the view's channels, to scrub through in Foxglove with the same layout, and
the tick's own records (inputs, requests, transitions, commands, cycles) with the run's config in
the metadata, so that ``lapctl replay`` re-runs it exactly. The runner asks for that recorder
with the run's own config (``observer.recorder_for(cfg)``). The tick's log times are the
simulated time plus the wall clock at the run's start (metadata ``log_time_offset_ns``), the
view's time line; ``lapctl replay`` subtracts it.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import foxglove

from lapctl.config.models import STRATEGIES, LapctlConfig, RecorderConfig
from lapctl.controller.types import KeypointFrame
from lapctl.eval.runner import EVAL_VARIANTS, Array, Job
from lapctl.spine import TickResult
from lapctl.view.feed import ViewFeed
from lapctl.view.scene import ViewGeometry, ViewScene
from lapctl.view.server import (
    FoxgloveSink,
    RecorderSink,
    ViewPublisher,
    start_websocket,
    view_url,
)

_log = logging.getLogger("lapctl.view")


def run_name(job: Job) -> str:
    """``<strategy>-seed<k>[-nominal]``: the MCAP file name of one run (without ``.mcap``)."""
    return f"{job.strategy}-seed{job.seed}{'-nominal' if job.nominal else ''}"


#: Why a run of an evaluation-only strategy cannot be re-run from its recording.
NOT_REPLAYABLE = {
    "oracle": "the oracle's prediction uses the simulator's true plant residual (exact "
              "kinematics, friction, lag, payload), which is not in the recording",
}


def run_config(cfg: LapctlConfig, strategy: str) -> LapctlConfig:
    """``cfg`` with ``controller.strategy`` the preset ``strategy`` runs (``oracle`` and
    ``no_controller`` step ``visionsafe``), as a replay builds its controller from it."""
    preset = strategy if strategy in STRATEGIES else EVAL_VARIANTS.get(strategy, "visionsafe")
    return cfg.model_copy(update={"controller": cfg.controller.model_copy(
        update={"strategy": preset})})


class _Shifted:
    """The tick's recorder: log times moved by ``offset_ns`` onto the view's time line."""

    def __init__(self, recorder: Any, offset_ns: int) -> None:
        self.recorder = recorder
        self.offset_ns = offset_ns

    def record(self, channel: str, stamp_ns: int, msg: Any) -> None:
        self.recorder.record(channel, stamp_ns + self.offset_ns, msg)


class RunObserver:
    """The observer of one run: called after each tick (:data:`lapctl.eval.runner.Observer`);
    :meth:`recorder_for` gives the tick its recorder (``--record``)."""

    def __init__(self, view: EvalView, job: Job, pub: ViewPublisher, feed: ViewFeed,
                 t0_ns: int) -> None:
        self.view = view
        self.job = job
        self.pub = pub
        self.feed = feed
        self.t0_ns = t0_ns
        self.wall0 = time.monotonic()
        self.recorder: Any = None

    def recorder_for(self, cfg: LapctlConfig) -> Any:
        """The run's recorder (None without ``--record``), for the tick of ``cfg`` (the
        config the run's controller and tick use: the lockstep budget, a calibrated trocar)."""
        v, job = self.view, self.job
        if v.record_dir is None or self.recorder is not None:
            return None if self.recorder is None else _Shifted(self.recorder, self.t0_ns)
        from lapctl.recorder import Recorder, recording_metadata

        name = run_name(job)
        why = NOT_REPLAYABLE.get(job.strategy, "")
        meta = recording_metadata(
            run_config(cfg, job.strategy), source="lapctl eval --record",
            eval_strategy=job.strategy, seed=str(job.seed), nominal=str(job.nominal).lower(),
            log_time_offset_ns=str(self.t0_ns), replayable="no: " + why if why else "yes")
        rcfg = RecorderConfig(enabled=True, directory=v.record_dir, max_file_mb=4096.0)
        self.recorder = Recorder(
            rcfg, metadata=meta, fsync=False, threaded=False,
            open_file=lambda p: open(p, "wb"),  # noqa: SIM115 - the recorder closes it
            file_name=lambda i: f"{name}.mcap" if i == 0 else f"{name}-{i:04d}.mcap")
        v.files.append(v.record_dir / f"{name}.mcap")
        self.pub.sinks.append(RecorderSink(self.recorder))
        self.pub.publish_events()  # the run's first event, held back for the file
        return _Shifted(self.recorder, self.t0_ns)

    def __call__(self, k: int, now_ns: int, res: TickResult, kp: KeypointFrame | None,
                 qd: Array) -> None:
        feed, pub, t0_ns = self.feed, self.pub, self.t0_ns
        for t in res.transitions:
            feed.transition(t, t0_ns + t.stamp_ns)
        out = res.output
        if out is None or not feed.due(now_ns):
            if feed.events:
                pub.publish_events()
            return
        feed.put(t0_ns + now_ns, k, out, kp, qd, res.state.value, self.job.strategy,
                 float(out.stage_us.get("total", 0.0)), 0.0)
        pub.step()
        if self.view.realtime:
            ahead = now_ns * 1e-9 - (time.monotonic() - self.wall0)
            if ahead > 0:
                time.sleep(ahead)

    def close(self) -> None:
        if self.recorder is not None:
            self.recorder.close()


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
    def observe(self, job: Job) -> Iterator[RunObserver]:
        """The observer of one run (and its MCAP file while it lasts)."""
        feed = ViewFeed(self.cfg.view.rate_hz)
        sinks: list[Any] = [self.sink] if self.live else []
        pub = ViewPublisher(feed, ViewScene(self.geom, self.cfg.view.trail_s), sinks)
        t0_ns = time.time_ns()
        feed.event(t0_ns, "info", f"eval run {run_name(job)}")
        if self.record_dir is None:
            pub.publish_events()
        obs = RunObserver(self, job, pub, feed, t0_ns)
        try:
            yield obs
        finally:
            obs.close()


__all__ = ["NOT_REPLAYABLE", "EvalView", "RunObserver", "run_config", "run_name"]
