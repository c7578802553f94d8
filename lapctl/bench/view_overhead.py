"""The loop's timing with and without the live view, measured in one run (``scripts/bench_view.py``).

One in-process daemon (the embedded default: sim adapter, real Zenoh session on a free loopback
port, the view server on another) runs for ``duration_s`` with a WebSocket client subscribed
to every view channel. The view is switched on and off in alternating windows of ``window_s``
(off: ``Daemon.view`` is None, so the loop takes no snapshot and the publisher thread sleeps;
on: snapshots at ``[view] rate_hz``, published and sent to the client). Each cycle's compute
time and period error is filed under the mode of its window; the first ``warmup_s`` and the
first cycle of each window are left out. Both modes thus see the same machine load, which on
a shared machine moves far more than the view does.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from lapctl.config.models import LapctlConfig


def _stats(xs: list[float]) -> dict[str, float]:
    a = np.asarray(xs, dtype=float)
    if a.size == 0:
        return {"n": 0, "p50": float("nan"), "p90": float("nan"), "p99": float("nan")}
    return {"n": int(a.size), "p50": round(float(np.median(a)), 1),
            "p90": round(float(np.percentile(a, 90)), 1),
            "p99": round(float(np.percentile(a, 99)), 1)}


def compare_windows(windows: list[tuple[str, list[float], list[float]]], field: int,
                    permutations: int = 400, seed: int = 0) -> dict[str, float]:
    """Median with the view over median without (``ratio``) of field 1 (cycle time) or 2
    (|period error|), and how unusual that ratio is for the machine's own variation:
    ``p99_null``, the 99th percentile of the same ratio with the windows' on/off labels
    shuffled (the windows stay whole, so slow stretches of load stay together)."""
    data = [(str(w[0]), np.asarray(w[field], dtype=float)) for w in windows]
    data = [(m, a) for m, a in data if a.size]
    on = [a for m, a in data if m == "on"]
    off = [a for m, a in data if m == "off"]
    if not on or not off:
        return {"ratio": float("nan"), "p99_null": float("nan"), "windows": len(data)}

    def ratio(a: list[np.ndarray], b: list[np.ndarray]) -> float:
        mb = float(np.median(np.concatenate(b)))
        return float(np.median(np.concatenate(a))) / mb if mb > 0 else float("inf")

    obs = ratio(on, off)
    rng = np.random.default_rng(seed)
    arrays = [a for _, a in data]
    n_on = len(on)
    null = []
    for _ in range(permutations):
        idx = rng.permutation(len(arrays))
        null.append(ratio([arrays[i] for i in idx[:n_on]], [arrays[i] for i in idx[n_on:]]))
    return {"ratio": round(obs, 4), "p99_null": round(float(np.percentile(null, 99)), 4),
            "windows": len(data)}


def with_free_ports(cfg: LapctlConfig, view_enabled: bool = True) -> LapctlConfig:
    """``cfg`` with its Zenoh router and its view server on free loopback ports."""
    from lapctl.bench.loop import free_port

    z = cfg.zenoh.model_copy(update={"listen": [f"tcp/127.0.0.1:{free_port()}"], "connect": []})
    v = cfg.view.model_copy(update={"enabled": view_enabled,
                                    "listen": f"127.0.0.1:{free_port()}"})
    return cfg.model_copy(update={"zenoh": z, "view": v})


def measure_view_overhead(cfg: LapctlConfig, duration_s: float = 20.0, window_s: float = 0.5,
                          warmup_s: float = 2.0, client: bool = True) -> dict[str, Any]:
    """Cycle time and |period error| [us] per mode (``on``/``off``), and what the client got."""
    from hw_adapters.registry import load_adapter
    from lapctl.controller import Controller
    from lapctl.daemon.app import load_gp_offline
    from lapctl.daemon.node import Daemon
    from lapctl.net.session import open_session
    from lapctl.view.client import ViewClient

    cfg = with_free_ports(cfg)
    assert cfg.adapter is not None
    controller = Controller(cfg, gp_offline=load_gp_offline(cfg))
    session = open_session(cfg.zenoh, robot_name=cfg.robot.name, role="controller")
    samples: dict[str, dict[str, list[float]]] = {
        m: {"cycle_us": [], "period_error_us": []} for m in ("on", "off")}
    windows: list[tuple[str, list[float], list[float]]] = []  # (mode, cycle_us, |error| us)
    try:
        adapter = load_adapter(cfg.adapter.name, cfg, session)
        daemon = Daemon(cfg, session=session, adapter=adapter, controller=controller,
                        enable_on_start=True)
        view = daemon.view
        assert view is not None
        state = {"mode": "on", "skip": True}
        orig = daemon.cycle
        t0 = [0.0]

        def cycle(tick: Any, now_ns: int | None = None) -> None:
            mode, skip = state["mode"], state["skip"]
            c0 = time.perf_counter_ns()
            orig(tick, now_ns)
            dt = (time.perf_counter_ns() - c0) * 1e-3
            if skip:
                state["skip"] = False
                windows.append((str(mode), [], []))
                return
            if time.monotonic() - t0[0] < warmup_s or tick.index == 0:
                return
            s = samples[str(mode)]
            s["cycle_us"].append(dt)
            s["period_error_us"].append(abs(tick.period_error_ns) * 1e-3)
            if windows:
                windows[-1][1].append(dt)
                windows[-1][2].append(abs(tick.period_error_ns) * 1e-3)

        daemon.cycle = cycle  # type: ignore[method-assign]
        stop = threading.Event()

        def toggle() -> None:
            on = True
            while not stop.wait(window_s):
                on = not on
                daemon.view = view if on else None
                state["mode"], state["skip"] = ("on" if on else "off"), True

        cl: ViewClient | None = None
        daemon.start()
        try:
            if client:
                cl = ViewClient(f"ws://127.0.0.1:{view.port}").start()
            t0[0] = time.monotonic()
            tog = threading.Thread(target=toggle, daemon=True)
            tog.start()
            daemon.loop(duration_s)
        finally:
            stop.set()
            daemon.view = view
            received = cl.stop() if cl is not None else None
            daemon.shutdown()
    finally:
        session.close()
    out: dict[str, Any] = {
        "duration_s": duration_s, "window_s": window_s, "rate_hz": cfg.view.rate_hz,
        "on": {k: _stats(v) for k, v in samples["on"].items()},
        "off": {k: _stats(v) for k, v in samples["off"].items()},
        "view": view.summary(),
        "compare": {"cycle_us": compare_windows(windows, 1),
                    "period_error_us": compare_windows(windows, 2)},
    }
    if received is not None:
        out["client_messages"] = {t: len(v) for t, v in received.messages.items()}
        if cl is not None and cl.error is not None:
            out["client_error"] = repr(cl.error)
    return out


__all__ = ["measure_view_overhead", "with_free_ports"]
