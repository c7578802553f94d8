"""The generic Zenoh adapter over real loopback sessions: what a robot-side driver receives."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import zenoh

from hw_adapters.zenoh_adapter import ZenohAdapter
from lapctl.config import LapctlConfig
from lapctl.wire import (
    WireLimits,
    decode_joint_state,
    decode_joint_velocity,
    encode_joint_state,
    keys,
    root_for,
)
from tests.integration.netutil import client, free_port, router, wait_until


@pytest.fixture()
def pair(cfg: LapctlConfig) -> Iterator[tuple[Any, Any, LapctlConfig]]:
    port = free_port()
    ad = cfg.adapter.model_copy(update={"name": "zenoh",
                                        "options": {"require_robot_alive": True}})
    c2 = cfg.model_copy(update={"adapter": ad})
    r = router(c2, port)
    c = client(c2, port)
    yield r, c, c2
    c.close()
    r.close()


def drain(sub: Any, into: list[Any]) -> bool:
    while (s := sub.try_recv()) is not None:
        into.append(s)
    return True


def test_commands_reach_the_driver(pair: tuple[Any, Any, LapctlConfig]) -> None:
    r, c, cfg = pair
    k = keys(root_for(cfg.robot.name))
    lim = WireLimits.from_config(cfg)
    sub = c.declare_subscriber(k.joint_velocity, zenoh.handlers.RingChannel(64))
    a = ZenohAdapter(cfg, r)
    a.configure()
    a.activate()
    assert a.publishes_commands
    # No driver alive yet: unhealthy (the supervisor faults on that).
    ok, why = a.health()
    assert not ok and "not alive" in why
    tok = c.liveliness().declare_token(k.alive("robot"))
    assert wait_until(lambda: a.health()[0], 3.0)
    got: list[Any] = []
    qd = np.array([0.1, -0.1, 0.05, 0.0, 0.0, 0.2])
    now = time.time_ns()
    assert wait_until(lambda: (a.write(qd, now + 50_000_000) is None) and drain(sub, got)
                      and len(got) > 0, 3.0)
    env = decode_joint_velocity(got[-1].payload.to_bytes(), lim)
    np.testing.assert_allclose(env.body.qd_rad_s, qd)
    assert env.body.valid_until_ns == now + 50_000_000
    # stop(): zero, already expired, so the driver halts at once.
    a.stop()
    stop_seq = a._seq._next - 1

    def stopped() -> bool:
        drain(sub, got)
        return decode_joint_velocity(got[-1].payload.to_bytes(), lim).seq == stop_seq

    assert wait_until(stopped, 3.0)
    env = decode_joint_velocity(got[-1].payload.to_bytes(), lim)
    assert not env.body.qd_rad_s.any() and env.body.valid_until_ns <= time.time_ns()
    tok.undeclare()
    assert wait_until(lambda: not a.health()[0], 3.0)   # the driver died
    a.close()
    sub.undeclare()


def test_the_adapter_reads_the_robots_joint_state(pair: tuple[Any, Any, LapctlConfig]) -> None:
    """ros2_control's read: the newest in/joint_state from the driver, handed to the tick."""
    r, c, cfg = pair
    k = keys(root_for(cfg.robot.name))
    pub = c.declare_publisher(k.joint_state)
    a = ZenohAdapter(cfg, r)
    assert a.read() == []                       # not configured: nothing, no exception
    a.configure()
    assert a.supplies == {"in/joint_state"} and a.read_ring == 64
    q = np.asarray(cfg.robot.q_home_rad, dtype=float) + 0.01
    got: list[tuple[str, bytes]] = []
    seq = iter(range(1000))
    assert wait_until(lambda: ((pub.put(encode_joint_state(q, 0 * q, seq=next(seq),
                                                          stamp_ns=time.time_ns()))
                               or True) and bool(got.extend(a.read()))) or bool(got), 3.0)
    assert {ch for ch, _ in got} == {"in/joint_state"}
    env = decode_joint_state(got[-1][1], WireLimits.from_config(cfg))
    np.testing.assert_allclose(env.body.q_rad, q)
    time.sleep(0.05)
    a.read()
    assert a.read() == []                       # read once
    a.close()
    pub.undeclare()
