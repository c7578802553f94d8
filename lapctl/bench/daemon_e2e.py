"""The real daemon (``lapctl run`` as its own process, zenoh adapter) on loopback: its 100 Hz
period error and overruns (its own summary) and e2e latency from a keypoint publish to the
resulting ``out/joint_velocity``.

The bench plays robot and vision node: a client session publishes ``in/joint_state`` at 100 Hz
(the nominal arm integrating the commands received) and the scene's keypoints (30 Hz) from one
thread, and a second thread receives the commands with a blocking ``recv`` and stamps them.
The resulting command of a keypoint is the first one whose tick began after the publish:
the zenoh adapter stamps a command when it writes it, so the tick start is estimated as
``stamp - t_pre_adapter`` (the daemon's median time from tick start to the adapter write,
from its summary: inputs + controller + supervisor + filter). The tick wait is then
``tick_start - t_publish`` (it contains the inbound transport); ``after_tick_start`` is
``t_receive - tick_start``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from lapctl.bench.loop import _receive, _session, free_port
from lapctl.bench.scene import CircleScene
from lapctl.bench.stats import summary_us
from lapctl.config.load import load_config
from lapctl.gp import input_names, save_offline_samples
from lapctl.spine.clock import FixedRateClock
from lapctl.wire.decode import parse_joint_velocity, unpack
from lapctl.wire.encode import Sequencer, encode_joint_state, encode_keypoints
from lapctl.wire.keys import keys, root_for
from lapctl.wire.limits import WireLimits

_PRE_ADAPTER = ("inputs", "controller", "supervisor", "filter")


def daemon_e2e(config_path: Path, gp_offline: tuple[Any, Any] | None, duration_s: float,
               startup_s: float = 3.0) -> dict[str, Any]:
    """Run ``lapctl run`` for ``duration_s`` against the bench's robot and vision emulation."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    with tempfile.TemporaryDirectory(prefix="lapctl-bench-") as td:
        tdir = Path(td)
        gp_line = ""
        base = load_config(config_path)
        if gp_offline is not None:
            npz = tdir / "gp_offline.npz"
            save_offline_samples(npz, gp_offline[0], gp_offline[1],
                                 input_names(base.gp.features, base.robot.n_joints))
            gp_line = f'offline_samples_path = "{npz}"\n'
        cfg_file = tdir / "bench.toml"
        gp_table = f"[gp]\n{gp_line}" if gp_line else ""
        cfg_file.write_text(
            f'extends = "{Path(config_path).resolve()}"\n'
            f'[zenoh]\nmode = "router"\nlisten = ["{ep}"]\nconnect = []\n'
            f'[adapter]\nname = "zenoh"\n[robot.calibration]\nsimulated = true\n{gp_table}', encoding="utf-8")
        cfg = load_config(cfg_file)
        summary_file = tdir / "summary.json"
        run_s = startup_s + duration_s + 1.0
        proc = subprocess.Popen(
            [sys.executable, "-m", "lapctl", "run", "--config", str(cfg_file), "--enable",
             "--quiet", "--duration", f"{run_s}", "--summary-json", str(summary_file),
             "--log-level", "WARNING"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            time.sleep(1.0)
            fig = _drive(cfg, ep, startup_s, duration_s)
            _, err = proc.communicate(timeout=run_s + 30.0)
        finally:
            if proc.poll() is None:
                proc.terminate()
                proc.wait(10.0)
        if proc.returncode != 0 or not summary_file.is_file():
            return {"ok": False, "error": f"lapctl run exited {proc.returncode}: {err[-500:]}"}
        summ = json.loads(summary_file.read_text(encoding="utf-8"))
    stages = summ.get("stages_us", {})
    pre_us = sum(float(stages.get(s, {}).get("p50", 0.0)) for s in _PRE_ADAPTER)
    fig.update(_attribute(fig.pop("_pubs"), fig.pop("_cmds"), pre_us))
    fig["ok"] = True
    fig["t_pre_adapter_us"] = round(pre_us, 1)
    fig["daemon"] = {k: summ.get(k) for k in (
        "cycles", "duration_s", "rate_hz", "overruns", "skipped", "cycle_us", "period_error_us",
        "stages_us", "state", "strategy", "holds", "faults", "fault_reasons")}
    return fig


def _drive(cfg: Any, ep: str, startup_s: float, duration_s: float) -> dict[str, Any]:
    k = keys(root_for(cfg.robot.name))
    limits = WireLimits.from_config(cfg)
    client = None
    deadline = time.monotonic() + 20.0
    while client is None:  # the daemon needs a few seconds to import and listen
        try:
            client = _session("client", ep)
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
    try:
        pub_js = client.declare_publisher(k.joint_state)
        pub_kp = client.declare_publisher(k.keypoints)
        sub = client.declare_subscriber(k.joint_velocity, zenoh.handlers.FifoChannel(8192))
        scene = CircleScene(cfg, seed=9)
        cmds: list[tuple[int, bytes]] = []
        stop = threading.Event()
        rx = threading.Thread(target=_receive, args=(sub, cmds, stop), daemon=True)
        rx.start()
        seq_js, seq_kp = Sequencer(), Sequencer()
        pubs: list[int] = []
        qd = np.zeros(cfg.robot.n_joints)
        n_seen = 0
        clock = FixedRateClock(0.01)
        t0 = time.time_ns()
        end_warm = time.monotonic_ns() + int(startup_s * 1e9)
        end = end_warm + int(duration_s * 1e9)
        clock.start()
        while True:
            tick = clock.wait()
            if tick.start_ns >= end:
                break
            while n_seen < len(cmds):  # the newest command drives the arm
                env = parse_joint_velocity(unpack(cmds[n_seen][1]), limits)
                qd = env.body.qd_rad_s
                n_seen += 1
            scene.apply(qd, 0.01)
            now = time.time_ns()
            pub_js.put(encode_joint_state(scene.q, qd, seq=seq_js(), stamp_ns=now))
            for fr in scene.frames_due(now - t0):
                fr = type(fr)(fr.frame_stamp_ns + t0, fr.points)
                t = time.time_ns()
                pub_kp.put(encode_keypoints(fr, seq=seq_kp(), stamp_ns=t))
                if tick.start_ns >= end_warm:
                    pubs.append(t)
        time.sleep(0.1)
        stop.set()  # the receiver ends after the daemon's next command (it still runs)
        rx.join(2.0)
        sub.undeclare()
        stamped = []
        for t_recv, raw in list(cmds):
            env = parse_joint_velocity(unpack(raw), limits)
            stamped.append((env.stamp_ns, t_recv, bool(np.any(env.body.qd_rad_s))))
        active = sum(1 for s in stamped if s[2]) / max(len(stamped), 1)
        pub_js.undeclare()
        pub_kp.undeclare()
    finally:
        client.close()
    return {"_pubs": pubs, "_cmds": stamped, "commands": len(stamped),
            "nonzero_command_share": round(active, 4), "keypoints": len(pubs)}


def _attribute(pubs: list[int], cmds: list[tuple[int, int, bool]], pre_us: float
               ) -> dict[str, Any]:
    starts = np.array([c[0] - pre_us * 1e3 for c in cmds])
    recv = np.array([c[1] for c in cmds], dtype=float)
    total, wait, after = [], [], []
    order = np.argsort(starts)
    starts, recv = starts[order], recv[order]
    for tp in pubs:
        i = int(np.searchsorted(starts, tp, side="right"))
        if i >= starts.size:
            continue
        total.append((recv[i] - tp) / 1e3)
        wait.append((starts[i] - tp) / 1e3)
        after.append((recv[i] - starts[i]) / 1e3)
    return {"samples": len(total), "total_us": summary_us(total),
            "tick_wait_us": summary_us(wait), "after_tick_start_us": summary_us(after)}
