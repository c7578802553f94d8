"""The simulator as robot + vision node on real loopback Zenoh; commands honoured until
``valid_until_ns`` only."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import zenoh

from hw_adapters.sim import SimAdapter, SimRunner, connect_endpoints
from lapctl.config import LapctlConfig
from lapctl.wire import (
    WireLimits,
    decode_joint_state,
    decode_keypoints,
    decode_target,
    encode_joint_velocity,
    keys,
    root_for,
)
from tests.integration.netutil import client, endpoint, free_port, router, wait_until

MS = 1_000_000


@pytest.fixture()
def net(cfg: LapctlConfig) -> Iterator[tuple[Any, Any, int]]:
    port = free_port()
    r = router(cfg, port)
    c = client(cfg, port)
    yield r, c, port
    c.close()
    r.close()


def drain(sub: Any) -> list[Any]:
    out = []
    while (s := sub.try_recv()) is not None:
        out.append(s)
    return out


def test_connect_endpoints() -> None:
    assert connect_endpoints(["tcp/0.0.0.0:7447", "tcp/127.0.0.1:1"]) == [
        "tcp/127.0.0.1:7447", "tcp/127.0.0.1:1"]


def test_commands_only_until_valid(cfg: LapctlConfig, net: tuple[Any, Any, int]) -> None:
    _, c, _ = net
    sim = SimRunner(cfg, c, "paper-sim", seed=1, rate_hz=100.0, nominal=True)
    try:
        q0 = sim.plant.q_motor_rad
        qd = np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0])
        sim.set_command(qd, time.time_ns() - 1)        # already expired: ignored
        sim.step(0.01)
        np.testing.assert_allclose(sim.plant.q_motor_rad, q0, atol=1e-12)
        sim.set_command(qd, time.time_ns() + 500 * MS)
        for _ in range(10):
            sim.step(0.01)
        np.testing.assert_allclose(sim.plant.q_motor_rad[0] - q0[0], 0.01, rtol=1e-6)
        sim.set_command(qd, time.time_ns() - 1)         # the daemon went silent
        q1 = sim.plant.q_motor_rad
        for _ in range(5):
            sim.step(0.01)
        np.testing.assert_allclose(sim.plant.q_motor_rad, q1, atol=1e-12)
        assert sim.expired == 1 and not sim.last_qd_rad_s.any()
        sim.halt()
        s = sim.summary()
        assert s["steps"] == 16 and s["commands"] == 3 and s["scenario"] == "paper-sim"
        assert 0.0 <= s["fovsr"] <= 1.0
    finally:
        sim.close()


def test_publishes_like_a_robot_and_vision_node(cfg: LapctlConfig,
                                                net: tuple[Any, Any, int]) -> None:
    r, c, _ = net
    k = keys(root_for(cfg.robot.name))
    lim = WireLimits.from_config(cfg)
    ring = zenoh.handlers.RingChannel
    js_sub = r.declare_subscriber(k.joint_state, ring(512))
    kp_sub = r.declare_subscriber(k.keypoints, ring(64))
    tg_sub = r.declare_subscriber(k.target, ring(16))
    alive = r.liveliness().declare_subscriber(k.alive("sim"), ring(4), history=True)
    sim = SimRunner(cfg, c, "paper-sim", seed=1, rate_hz=100.0)
    try:
        assert wait_until(lambda: alive.try_recv() is not None, 3.0)
        for _ in range(30):                           # 0.3 s of simulated time, as fast as we can
            sim.step(0.01)
        js: list[Any] = []
        kp: list[Any] = []
        assert wait_until(lambda: (js.extend(drain(js_sub)) or kp.extend(drain(kp_sub)) or True)
                          and len(js) >= 30 and len(kp) >= 5, 3.0)
        envs = [decode_joint_state(s.payload.to_bytes(), lim) for s in js]
        assert [e.seq for e in envs] == list(range(len(envs)))
        np.testing.assert_allclose(envs[-1].body.q_rad, sim.plant.q_motor_rad)
        frames = [decode_keypoints(s.payload.to_bytes(), lim) for s in kp]
        # Capture stamps on the wall clock, the plant's latency before the publish stamp.
        for f in frames:
            assert f.body.frame_stamp_ns < f.stamp_ns
        assert frames[-1].body.points[0].id == "tool1"
        tgt = decode_target(tg_sub.try_recv().payload.to_bytes(), lim).body
        assert tgt.id == "site" and tgt.p_in_base_m is not None
    finally:
        sim.close()
    for s in (js_sub, kp_sub, tg_sub, alive):
        s.undeclare()


def test_standalone_commands_from_zenoh(cfg: LapctlConfig, net: tuple[Any, Any, int]) -> None:
    r, c, _ = net
    k = keys(root_for(cfg.robot.name))
    pub = r.declare_publisher(k.joint_velocity)
    sim = SimRunner(cfg, c, "paper-sim", seed=1, rate_hz=100.0, nominal=True)
    sim.subscribe_commands()
    try:
        qd = np.array([0.0, 0.05, 0.0, 0.0, 0.0, 0.0])

        def got() -> bool:
            pub.put(encode_joint_velocity(qd, time.time_ns() + 200 * MS, seq=sim.commands,
                                          stamp_ns=time.time_ns()))
            time.sleep(0.01)
            sim.poll_commands()
            return sim.commands > 0

        assert wait_until(got, 3.0)
        np.testing.assert_allclose(sim._cmd[0], qd)
        bad = np.array([9.0, 0, 0, 0, 0, 0])              # beyond the limits: refused
        pub.put(encode_joint_velocity(bad, time.time_ns() + 200 * MS, seq=99,
                                      stamp_ns=time.time_ns()))
        assert wait_until(lambda: (sim.poll_commands() or True) and sim.commands_rejected == 1,
                          3.0)
        np.testing.assert_allclose(sim._cmd[0], qd)
    finally:
        sim.close()
        pub.undeclare()


def test_sim_adapter_lifecycle(cfg: LapctlConfig, net: tuple[Any, Any, int]) -> None:
    r, _, port = net
    k = keys(root_for(cfg.robot.name))
    js_sub = r.declare_subscriber(k.joint_state, zenoh.handlers.RingChannel(8))
    ad = cfg.adapter.model_copy(update={"name": "sim", "options": {
        "connect": [endpoint(port)], "nominal": True}})
    a = SimAdapter(cfg.model_copy(update={"adapter": ad}))
    try:
        a.configure()                                   # its link is up: state flows, no motion
        assert wait_until(lambda: js_sub.try_recv() is not None, 3.0)
        assert a.health() == (True, "")
        # The adapter reads the arm's state itself: the newest message, once.
        assert a.supplies == {"in/joint_state"} and a.read_ring == 0
        got: list[tuple[str, bytes]] = []
        assert wait_until(lambda: bool(got.extend(a.read())) or bool(got), 3.0)
        assert len(got) == 1 and got[0][0] == "in/joint_state"
        env = decode_joint_state(got[-1][1], WireLimits.from_config(cfg))
        assert a.runner is not None and env.body.q_rad.shape == (cfg.robot.n_joints,)
        assert np.all(np.isfinite(env.body.q_rad))
        k_before = a.runner.latest_js[0]
        assert a.read() == [] or a.runner.latest_js[0] > k_before
        a.activate()
        qd = np.array([0.02, 0.0, 0.0, 0.0, 0.0, 0.0])
        a.write(qd, time.time_ns() + 100 * MS)
        assert a.runner is not None
        np.testing.assert_allclose(a.runner._cmd[0], qd)
        a.stop()
        assert a.runner._cmd[1] == 0                   # halted: nothing valid any more
        assert a.summary()["scenario"] == "paper-sim"
    finally:
        a.close()
        js_sub.undeclare()
    assert a.lifecycle.value == "finalized"
