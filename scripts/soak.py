#!/usr/bin/env python3
"""Soak: the daemon and the simulator for ``--minutes`` with random faults injected.

Processes (real Zenoh on loopback, ports picked free):

- the daemon: by default ``tests/faults/inject_child.py`` (``lapctl run``'s composition plus the
  solver and adapter injection switches), ``--daemon run`` for ``lapctl run`` itself (then the
  rows that need the switches are left out); zenoh adapter, flight recorder on;
- the simulator, ``lapctl sim``, under its own key root (``lapctl/soaksim``), on a scenario that
  repeats the paper's L1 -> L2 -> L3 -> L1 path for the whole run;
- this process: the lab router and the *relay* between them, the external node the faults come
  through. It forwards the simulator's joint state and keypoints to the daemon (renumbered, as
  the one publisher of each stream) and the daemon's commands to the simulator, and can pause,
  flood, duplicate, reorder or re-stamp the streams; it also publishes bad messages and
  SIGSTOPs the daemon.

Every ``--mean-gap-s`` on average (exponential) one row of ``tests/faults/catalog.py`` is
injected and checked as the fault suite does (``tests.faults.harness.exercise``: counter,
state, zero velocity, recovery, every command against the limits). The report: cycles,
overruns, faults injected / recovered, the largest command against the limits, FoVSR (the
simulator's ground truth), messages sent / received / recorded per channel (the recording read
back with ``lapctl.recorder.read_recording``), the load average.

    python scripts/soak.py --minutes 10 --json soak.json
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import msgpack
import zenoh

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from lapctl.config import LapctlConfig  # noqa: E402
from lapctl.recorder import RecordingInfo, read_recording, recording_files  # noqa: E402
from lapctl.wire import keys, root_for  # noqa: E402
from tests.faults.catalog import FAULTS, Fault  # noqa: E402
from tests.faults.harness import (  # noqa: E402
    INJECT_CHILD,
    KEYPOINT_EVERY,
    LAPCTL,
    Bench,
    NotSolvingError,
    child_env,
    exercise,
)
from tests.integration.netutil import endpoint  # noqa: E402

SIM_ROOT = "soaksim"
PAPER_SIM = REPO / "configs" / "scenarios" / "paper-sim.toml"
DEFAULT_TOML = REPO / "configs" / "default.toml"
INPUT_CHANNELS = ("in/joint_state", "in/keypoints", "in/instruments", "in/target")


# --------------------------------------------------------------------------- the relay


class Relay:
    """The simulator's robot and vision streams, relayed to the daemon (a :class:`Source`).

    Commands go back on a Zenoh callback, so that an injection action running in the relay's
    thread never holds them up (the simulator would halt on ``valid_until_ns``).
    """

    shared_keys = ("joint_state", "instruments", "target")

    def __init__(self, session: Any, cfg: LapctlConfig) -> None:
        k = keys(root_for(cfg.robot.name))
        sk = keys(root_for(SIM_ROOT))
        dp = zenoh.CongestionControl.DROP
        ring = zenoh.handlers.RingChannel
        self.pub_js = session.declare_publisher(k.joint_state, congestion_control=dp)
        self.pub_kp = session.declare_publisher(k.keypoints, congestion_control=dp)
        self._pub_raw = {
            sk.instruments: session.declare_publisher(k.instruments, congestion_control=dp),
            sk.target: session.declare_publisher(k.target),
        }
        self._pub_cmd = session.declare_publisher(
            sk.joint_velocity, priority=zenoh.Priority.REAL_TIME, congestion_control=dp,
            express=False)
        self._sub_cmd = session.declare_subscriber(k.joint_velocity, self._forward_command)
        self._sub_js = session.declare_subscriber(sk.joint_state, ring(64))
        self._sub_kp = session.declare_subscriber(sk.keypoints, ring(64))
        self._sub_raw = [(key, session.declare_subscriber(key, ring(64)))
                         for key in self._pub_raw]
        self.js_paused = False
        self.kp_paused = False
        self.rate_factor = 1
        self.js_seq = 0
        self.kp_seq = 0
        self.last_js_stamp_ns = 0
        self.last_kp_stamp_ns = 0
        self.sent: collections.Counter[str] = collections.Counter()
        self.dropped: collections.Counter[str] = collections.Counter()
        self._js: dict[str, Any] | None = None
        self._kp: dict[str, Any] | None = None
        self._actions: list[Any] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True, name="relay")
        self._t.start()

    # -- builders (the catalog's actions use these)
    def joint_state(self, stamp_ns: int, seq: int | None = None) -> bytes:
        assert self._js is not None, "no joint state from the simulator yet"
        if seq is None:
            seq, self.js_seq = self.js_seq, self.js_seq + 1
        return bytes(msgpack.packb({**self._js, "seq": seq, "stamp_ns": stamp_ns}))

    def keypoints(self, stamp_ns: int, seq: int | None = None) -> bytes:
        assert self._kp is not None, "no keypoints from the simulator yet"
        if seq is None:
            seq, self.kp_seq = self.kp_seq, self.kp_seq + 1
        lag = self._kp["stamp_ns"] - self._kp["frame_stamp_ns"]  # keep the camera latency
        body = {**self._kp, "seq": seq, "stamp_ns": stamp_ns,
                "frame_stamp_ns": max(0, stamp_ns - lag)}
        return bytes(msgpack.packb(body))

    def _forward_command(self, sample: Any) -> None:
        self._pub_cmd.put(sample.payload.to_bytes())
        self.sent["out/joint_velocity"] += 1

    def do(self, action: Any) -> threading.Event:
        done = threading.Event()

        def wrapped(node: Relay, now_ns: int) -> None:
            try:
                action(node, now_ns)
            finally:
                done.set()

        with self._lock:
            self._actions.append(wrapped)
        return done

    def _run(self) -> None:
        i = 0
        while not self._stop.is_set():
            with self._lock:
                actions, self._actions = self._actions, []
            for a in actions:
                a(self, time.time_ns())
            while (s := self._sub_js.try_recv()) is not None:
                self._js = msgpack.unpackb(s.payload.to_bytes())
                if self.js_paused:
                    self.dropped["in/joint_state"] += 1
                    continue
                self.pub_js.put(self.joint_state(self._js["stamp_ns"]))
                self.sent["in/joint_state"] += 1
                self.last_js_stamp_ns = self._js["stamp_ns"]
            while (s := self._sub_kp.try_recv()) is not None:
                self._kp = msgpack.unpackb(s.payload.to_bytes())
                if self.kp_paused:
                    self.dropped["in/keypoints"] += 1
                    continue
                self.pub_kp.put(self.keypoints(self._kp["stamp_ns"]))
                self.sent["in/keypoints"] += 1
                self.last_kp_stamp_ns = self._kp["stamp_ns"]
            for key, sub in self._sub_raw:
                while (s := sub.try_recv()) is not None:
                    self._pub_raw[key].put(s.payload.to_bytes())
                    self.sent["in/" + key.rsplit("/", 1)[1]] += 1
            if self.rate_factor > 1 and self._js is not None and self._kp is not None:
                now = time.time_ns()  # a flood of fresh copies: 1 kHz and 333 Hz
                self.pub_js.put(self.joint_state(now))
                self.sent["in/joint_state"] += 1
                if i % KEYPOINT_EVERY == 0:
                    self.pub_kp.put(self.keypoints(now))
                    self.sent["in/keypoints"] += 1
            i += 1
            time.sleep(0.0005)

    def close(self) -> None:
        self._stop.set()
        self._t.join(2.0)
        for e in [self.pub_js, self.pub_kp, self._pub_cmd, self._sub_cmd, self._sub_js,
                  self._sub_kp, *self._pub_raw.values(), *(s for _, s in self._sub_raw)]:
            with contextlib.suppress(Exception):
                e.undeclare()


# --------------------------------------------------------------------------- setup


def soak_scenario(tmp: Path, minutes: float) -> Path:
    """paper-sim with its waypoint path repeated for the whole run (it ends after 20 s)."""
    text = PAPER_SIM.read_text(encoding="utf-8")
    m = re.search(r"waypoints = \[\n(.*?)\n\]", text, re.S)
    assert m is not None, "paper-sim.toml: no waypoints list"
    legs = [ln for ln in m.group(1).splitlines() if ln.strip().startswith("{")]
    legs = [ln.split("#")[0].rstrip() for ln in legs]
    repeats = int(minutes * 60 / 18) + 3  # one round takes about 18 s
    body = "\n".join(legs[1:] * repeats)
    text = text[:m.start()] + "waypoints = [\n" + legs[0] + "\n" + body + "\n]" + text[m.end():]
    text = re.sub(r'^config = ".*"$', f'config = "{DEFAULT_TOML}"', text, flags=re.M)
    text = re.sub(r"^duration_s = .*$", f"duration_s = {minutes * 60 + 60:.0f}", text, flags=re.M)
    p = tmp / "soak-scenario.toml"
    p.write_text(text, encoding="utf-8")
    return p


def eligible(daemon: str, include_known: bool, names: list[str] | None) -> list[Fault]:
    out = [f for f in FAULTS if (include_known or not f.known_bug)
           and (daemon == "inject" or not f.hooks)]
    if names:
        out = [f for f in out if f.name in names]
    return out


def count_recording(directory: Path) -> tuple[dict[str, int], list[RecordingInfo]]:
    counts: collections.Counter[str] = collections.Counter()
    infos = []
    for path in recording_files([directory]):
        info = RecordingInfo(path)
        for channel, _, _ in read_recording(path, info, restore_nonfinite=False):
            counts[channel] += 1
        infos.append(info)
    return dict(counts), infos


def stop_process(p: subprocess.Popen[bytes], timeout_s: float = 30.0) -> int:
    if p.poll() is None:
        p.send_signal(signal.SIGCONT)
        p.send_signal(signal.SIGTERM)
    try:
        return p.wait(timeout_s)
    except subprocess.TimeoutExpired:
        p.kill()
        return p.wait(5)


# --------------------------------------------------------------------------- the run


def run(args: argparse.Namespace) -> dict[str, Any]:
    from tqdm import tqdm

    keep = Path(args.dir) if args.dir else None
    tmp_ctx = tempfile.TemporaryDirectory(prefix="lapctl-soak-") if keep is None else None
    tmp = keep if keep is not None else Path(tmp_ctx.name)  # type: ignore[union-attr]
    tmp.mkdir(parents=True, exist_ok=True)
    rng = random.Random(args.seed)
    faults = eligible(args.daemon, args.include_known_bugs, args.faults)
    assert faults, "no fault rows to inject"
    scenario = soak_scenario(tmp, args.minutes)
    rec_dir = tmp / "recordings"
    extra = (f'[recorder]\nenabled = true\ndirectory = "{rec_dir}"\n'
             f'[sim]\nscenario = "{scenario}"\nseed = {args.seed}\n'
             f'[fov]\ncomfort_radius_px = {args.comfort_radius_px}\n')
    summary_path, sim_path = tmp / "daemon-summary.json", tmp / "sim-summary.json"
    launcher = [sys.executable, str(INJECT_CHILD)] if args.daemon == "inject" else [*LAPCTL,
                                                                                    "run"]
    load0 = os.getloadavg()
    bench = Bench(tmp, extra, launcher=launcher,
                  args=("--enable", "--quiet", "--summary-json", str(summary_path)),
                  robot_factory=Relay)
    relay: Relay = bench.robot
    sim_cfg = tmp / "sim.toml"
    sim_cfg.write_text(f'extends = "{bench.cfg_path}"\n[robot]\nname = "{SIM_ROOT}"\n',
                       encoding="utf-8")
    sim_log = open(tmp / "sim.log", "wb")  # noqa: SIM115 - closed below
    sim = subprocess.Popen([*LAPCTL, "sim", "--config", str(sim_cfg), "--connect",
                            endpoint(bench.lab_port), "--summary-json", str(sim_path)],
                           stdout=sim_log, stderr=subprocess.STDOUT, env=child_env(), cwd=REPO)
    injected: collections.Counter[str] = collections.Counter()
    recovered: collections.Counter[str] = collections.Counter()
    not_solving: collections.Counter[str] = collections.Counter()
    failures: list[dict[str, str]] = []
    recovery_s: list[float] = []
    loads = [load0]
    try:
        bench.ensure_active(60.0, require_motion=False)
        t_start_ns = time.time_ns()
        start = time.monotonic()
        end = start + args.minutes * 60.0
        bar = tqdm(total=round(args.minutes * 60), unit="s", disable=args.no_progress,
                   dynamic_ncols=True)
        while True:
            gap = max(0.5, rng.expovariate(1.0 / args.mean_gap_s))
            wake = min(time.monotonic() + gap, end)
            while time.monotonic() < wake:
                time.sleep(min(0.5, wake - time.monotonic()))
                bar.n = round(time.monotonic() - start)
                bar.refresh()
            if time.monotonic() >= end:
                break
            f = rng.choice(faults)
            try:
                o = exercise(bench, f, require_motion=False, solving_wait_s=args.solving_wait_s,
                             counter_wait_s=args.solving_wait_s if f.needs_solving else 3.0)
                injected[f.name] += 1
                recovered[f.name] += 1
                recovery_s.append(o.recovery_s)
            except NotSolvingError:
                not_solving[f.name] += 1  # the tool rested in the comfort disk: nothing to fail
            except AssertionError as e:
                injected[f.name] += 1
                failures.append({"fault": f.name, "t_s": f"{time.monotonic() - start:.1f}",
                                 "error": str(e)[:800]})
                if not bench.alive():
                    break
            loads.append(os.getloadavg())
            st = bench.status.latest() or {}
            bar.set_postfix(state=st.get("state", "?"), faults=sum(injected.values()),
                            failed=len(failures), refresh=False)
        bar.close()
        duration_s = (time.time_ns() - t_start_ns) * 1e-9
        violations = bench.cmds.violations(t_start_ns)
        largest, ratio = bench.cmds.largest(t_start_ns)
        void = len(bench.cmds.void(t_start_ns))
        alive_at_end = bench.alive()
    finally:
        sim_rc = stop_process(sim)
        sim_log.close()
        daemon_rc = bench.stop()
        received_cmds = len(bench.cmds.items)
        bench.close()
    loads.append(os.getloadavg())
    daemon = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    sim_s = json.loads(sim_path.read_text()) if sim_path.exists() else {}
    recorded, infos = count_recording(rec_dir)
    inputs = daemon.get("inputs", {})
    messages = {}
    for ch in INPUT_CHANNELS:
        snap = inputs.get(ch, {})
        rej = snap.get("rejected", {})
        # Stale and future messages decode (and are recorded); they are counted under
        # rejected too since issue 11.
        undecodable = sum(rej.values()) - rej.get("stale", 0) - rej.get("future", 0)
        messages[ch] = {
            "sent_by_relay": relay.sent.get(ch, 0),
            "received_by_daemon": snap.get("received"),
            "decodable": None if not snap else snap["received"] - undecodable,
            "recorded": recorded.get(ch, 0),
        }
    messages["out/joint_velocity"] = {
        "cycles": daemon.get("cycles"), "recorded": recorded.get("out/joint_velocity", 0),
        "received_by_soak": received_cmds,
        "relayed_to_sim": relay.sent.get("out/joint_velocity", 0),
        "accepted_by_sim": sim_s.get("commands"), "refused_by_sim": sim_s.get("commands_rejected"),
    }
    qd_max = list(bench.cmds.qd_max)
    return {
        "minutes": args.minutes, "duration_s": round(duration_s, 1), "seed": args.seed,
        "comfort_radius_px": args.comfort_radius_px,
        "daemon": args.daemon, "daemon_exit": daemon_rc, "sim_exit": sim_rc,
        "alive_at_end": alive_at_end,
        "load_average": {"start": load0, "end": loads[-1],
                         "max_1min": max(x[0] for x in loads),
                         "mean_1min": round(sum(x[0] for x in loads) / len(loads), 2)},
        "cycles": daemon.get("cycles"), "rate_hz": daemon.get("rate_hz"),
        "overruns": daemon.get("overruns"), "skipped": daemon.get("skipped"),
        "cycle_errors": daemon.get("cycle_errors"), "cycle_us": daemon.get("cycle_us"),
        "holds": daemon.get("holds"), "faults_latched": daemon.get("faults"),
        "fault_reasons": daemon.get("fault_reasons"),
        "faults_injected": sum(injected.values()), "faults_recovered": sum(recovered.values()),
        "per_fault": {n: {"injected": injected[n], "recovered": recovered[n]}
                      for n in sorted(injected)},
        "failed_checks": failures,
        "skipped_not_solving": dict(not_solving),
        "recovery_s": {"median": _pct(recovery_s, 50), "p95": _pct(recovery_s, 95),
                       "max": max(recovery_s, default=None)},
        "largest_command_rad_s": largest, "largest_command_vs_limit": ratio,
        "qd_max_rad_s": qd_max, "unsafe_commands": violations[:20],
        "unsafe_command_count": len(violations), "void_commands": void,
        "fovsr_sim": sim_s.get("fovsr"), "avss_sim": sim_s.get("avss"),
        "out_of_view_events": sim_s.get("out_of_view_events"),
        "fovsr_daemon_estimate": daemon.get("fovsr_estimated"),
        "messages": messages,
        "recording": {"files": len(infos), "complete": all(i.complete for i in infos),
                      "messages": sum(recorded.values()), "per_channel": recorded},
        "injections_applied": daemon.get("injections_applied"),
        "dir": str(tmp) if keep is not None else None,
    }


def _pct(xs: list[float], p: float) -> float | None:
    if not xs:
        return None
    s = sorted(xs)
    return round(s[min(len(s) - 1, round(p / 100 * (len(s) - 1)))], 3)


def report_text(r: dict[str, Any]) -> str:
    la = r["load_average"]
    m = r["messages"]
    lines = [
        f"soak {r['duration_s']:.0f} s ({r['daemon']} daemon, seed {r['seed']}, comfort radius "
        f"{r['comfort_radius_px']:.0f} px), load average "
        f"{la['start'][0]:.2f} -> {la['end'][0]:.2f} (1 min; max {la['max_1min']:.2f})",
        f"cycles {r['cycles']} ({r['rate_hz']} Hz), overruns {r['overruns']} (skipped "
        f"{r['skipped']}), cycle errors {r['cycle_errors']}, cycle us {r['cycle_us']}",
        f"faults injected {r['faults_injected']}, recovered {r['faults_recovered']}, failed "
        f"checks {len(r['failed_checks'])}; latched faults {r['faults_latched']} "
        f"{r['fault_reasons']}, holds {r['holds']}",
        f"recovery s {r['recovery_s']}",
        f"largest command {r['largest_command_rad_s']:.4f} rad/s = "
        f"{r['largest_command_vs_limit']:.3f} of its limit; unsafe commands "
        f"{r['unsafe_command_count']}; void (expired when sent) {r['void_commands']}",
        f"FoVSR (simulator, true positions) {r['fovsr_sim']}, AVSS {r['avss_sim']}, "
        f"out-of-view events {r['out_of_view_events']}; daemon estimate "
        f"{r['fovsr_daemon_estimate']}",
    ]
    for ch, v in m.items():
        lines.append(f"  {ch:<20} " + ", ".join(f"{k} {x}" for k, x in v.items()))
    lines.append(f"recording: {r['recording']['files']} file(s), complete "
                 f"{r['recording']['complete']}, {r['recording']['messages']} messages")
    for name, v in r["per_fault"].items():
        lines.append(f"  {name:<26} injected {v['injected']:3d} recovered {v['recovered']:3d}")
    if r["skipped_not_solving"]:
        lines.append(f"  skipped, controller not solving: {r['skipped_not_solving']}")
    for f in r["failed_checks"]:
        lines.append(f"  FAILED {f['fault']} at {f['t_s']} s: {f['error'][:300]}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=10.0, help="run time (10)")
    p.add_argument("--mean-gap-s", type=float, default=4.0,
                   help="mean time between injected faults [s] (4)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--solving-wait-s", type=float, default=20.0,
                   help="how long a solver row waits for the controller to solve, and for the "
                   "injected failures to show (20)")
    p.add_argument("--daemon", choices=["inject", "run"], default="inject",
                   help="inject: the launcher with solver/adapter switches; run: lapctl run")
    p.add_argument("--faults", type=lambda s: s.split(","), default=None,
                   help="comma-separated rows of the fault table (default: all eligible)")
    p.add_argument("--include-known-bugs", action="store_true",
                   help="also inject the rows marked known_bug (they fail their checks)")
    p.add_argument("--comfort-radius-px", type=float, default=60.0,
                   help="the controller's dead band (default.toml: 250): smaller keeps it "
                   "solving most of the time, so that solver faults have solves to fail (60)")
    p.add_argument("--dir", help="keep configs, logs and recordings here (default: a temp dir)")
    p.add_argument("--json", help="write the report as JSON")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    r = run(args)
    print(report_text(r), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=1, default=str), encoding="utf-8")
    ok = (r["unsafe_command_count"] == 0 and not r["failed_checks"] and r["alive_at_end"]
          and r["daemon_exit"] == 0)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
