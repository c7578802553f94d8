"""The daemon over the ros2 adapter against the fake dVRK: estop latency and the adapter's cost.

In one process on loopback: the daemon (router session, the real controller, the ros2 adapter)
driven at its period on this thread, the fake dVRK on its own client session and thread, and a
probe subscriber on the ``hold`` key on a client session, the robot's side of the link (a
callback: its receive time). Each trial: the arm tracks
for ``--settle-s``, an estop is put on the daemon's estop key at a random phase of the period,
then ``reset`` and ``enable``. Figures (median and p99 of one run):

- put -> ``hold`` on the wire at the probe [ms], and the daemon's ticks from the put to the tick
  that went to ``estop``;
- ``servo_jp`` commands sent after the put (the tick that took the estop sends the zero one);
- the adapter's share of the tick: the daemon's ``inputs`` stage (adapter read included) and the
  tick's ``adapter`` stage (the ``servo_jp`` write) [us].

    python scripts/bench_ros2.py --profile bridge --trials 30 [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from hw_adapters.ros2 import Ros2Adapter  # noqa: E402
from hw_adapters.ros2.fake_dvrk import FakeDvrk, FakeTiming, open_fake_session  # noqa: E402
from hw_adapters.ros2.transport import TopicLayout  # noqa: E402
from lapctl.config import load_config  # noqa: E402
from lapctl.controller import Controller  # noqa: E402
from lapctl.daemon import Daemon  # noqa: E402
from lapctl.net import open_session  # noqa: E402
from lapctl.safety import SupervisorState  # noqa: E402
from lapctl.spine.clock import ClockTick  # noqa: E402
from lapctl.wire import encode_estop, keys, root_for  # noqa: E402

S = SupervisorState


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--profile", choices=("bridge", "rmw_zenoh"), default="bridge")
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--settle-s", type=float, default=1.0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    cfg = load_config(REPO / "configs" / "dvrk-ros2.toml")
    assert cfg.adapter is not None
    opts = dict(cfg.adapter.options)
    opts["profile"] = args.profile
    ep = f"tcp/127.0.0.1:{_free_port()}"
    cfg = cfg.model_copy(update={
        "adapter": cfg.adapter.model_copy(update={"options": opts}),
        "zenoh": cfg.zenoh.model_copy(update={"listen": [ep]})})
    session = open_session(cfg.zenoh, mode="router", listen=[ep], connect=[])
    fake = FakeDvrk(open_fake_session(cfg, ep), cfg, own_session=True,
                    timing=FakeTiming(calibrating_s=0.1, min_homing_s=0.3)).start()
    adapter = Ros2Adapter(cfg, session)
    daemon = Daemon(cfg, session=session, adapter=adapter, controller=Controller(cfg))
    daemon.start()
    k = keys(root_for(cfg.robot.name))
    hold_key = TopicLayout(args.profile, adapter.types).key("/ECM/hold", "std_msgs/msg/Empty")
    holds: list[float] = []
    client = open_fake_session(cfg, ep)   # the robot's side of the link
    probe = client.declare_subscriber(hold_key, lambda _s: holds.append(time.monotonic()))
    period_ns = int(1e9 / cfg.loop.rate_hz)
    state = {"k": 0, "next": time.monotonic_ns()}

    def tick() -> Any:
        delay = state["next"] - time.monotonic_ns()
        if delay > 0:
            time.sleep(delay * 1e-9)
        state["next"] = max(state["next"] + period_ns, time.monotonic_ns() - period_ns)
        res = daemon.cycle(ClockTick(index=state["k"], start_ns=time.monotonic_ns()))
        state["k"] += 1
        return res

    def run_until(pred: Any, max_ticks: int) -> bool:
        for _ in range(max_ticks):
            tick()
            if pred():
                return True
        return False

    lat_ms: list[float] = []
    ticks: list[int] = []
    after: list[int] = []
    rng = random.Random(0)
    try:
        if not run_until(lambda: daemon.mb_keypoints.latest is not None, 1000):
            raise SystemExit("no keypoints from the fake")
        for trial in range(args.trials):
            now = time.time_ns()
            if daemon.supervisor.state is not S.IDLE:
                daemon.tick.request("reset", None, now)
            rep = daemon.tick.request("enable", None, now)
            if not rep.ok and not run_until(
                    lambda: daemon.tick.request("enable", None, time.time_ns()).ok, 500):
                raise SystemExit(f"trial {trial}: enable refused: {rep.error}")
            n_settle = int(args.settle_s * cfg.loop.rate_hz)
            run_until(lambda: False, n_settle)
            if daemon.supervisor.state is not S.ACTIVE:
                run_until(lambda: daemon.supervisor.state is S.ACTIVE, 500)
            time.sleep(rng.random() * period_ns * 1e-9)
            n_holds = len(holds)
            k_put = state["k"]
            t_put_mono, t_put = time.monotonic(), time.time_ns()
            client.put(k.estop, encode_estop("bench", "latency", seq=trial + 1, stamp_ns=t_put),
                       priority=zenoh.Priority.REAL_TIME, express=True,
                       congestion_control=zenoh.CongestionControl.BLOCK)
            run_until(lambda: daemon.supervisor.state is S.ESTOP, 500)
            ticks.append(state["k"] - k_put)
            run_until(lambda n=n_holds: len(holds) > n, 500)
            run_until(lambda: False, 10)
            lat_ms.append((holds[n_holds] - t_put_mono) * 1e3)
            after.append(sum(1 for s in fake.servo_log if s.stamp_ns > t_put))
        stages = daemon.times.summary()
    finally:
        probe.undeclare()
        client.close()
        daemon.shutdown()
        fake.close()
        session.close()

    import os

    def pct(v: list[float]) -> dict[str, float]:
        a = np.asarray(v, dtype=float)
        return {"p50": round(float(np.percentile(a, 50)), 2),
                "p99": round(float(np.percentile(a, 99)), 2), "max": round(float(a.max()), 2)}

    out = {"profile": args.profile, "trials": args.trials,
           "estop_to_hold_ms": pct(lat_ms), "estop_ticks": pct([float(t) for t in ticks]),
           "servo_jp_after_estop": pct([float(a) for a in after]),
           "inputs_us": stages.get("inputs"), "adapter_write_us": stages.get("adapter"),
           "cycle_us": stages.get("cycle"), "load_1min": round(os.getloadavg()[0], 2)}
    print(json.dumps(out, indent=2))
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=2), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
