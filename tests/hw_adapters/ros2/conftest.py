"""Fixtures of the ros2 adapter tests: a router on a free loopback port (the daemon's session),
the fake dVRK on its own client session, configs of both profiles."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest

from hw_adapters.ros2 import Ros2Adapter
from hw_adapters.ros2.fake_dvrk import FakeDvrk, FakeTiming, open_fake_session
from lapctl.config import LapctlConfig, load_config
from tests.conftest import REPO_ROOT
from tests.integration.netutil import endpoint, free_port, router

ROS2_TOML = REPO_ROOT / "configs" / "dvrk-ros2.toml"
#: Faster phases than a real arm's, the trap visible to a 100 Hz observer (3 states).
FAST = FakeTiming(powering_s=0.05, calibrating_s=0.1, trap_s=0.15, homing_speed=0.5,
                  min_homing_s=0.3)
#: Waits for Zenoh and the fake's loop: upper bounds (they return as soon as the condition
#: holds), sized for a loaded 2-core machine.
EVENTUALLY_S = 10.0


def ros2_cfg(profile: str = "bridge", **options: Any) -> LapctlConfig:
    """``configs/dvrk-ros2.toml`` with ``profile`` and option overrides."""
    cfg = load_config(ROS2_TOML)
    assert cfg.adapter is not None
    opts = dict(cfg.adapter.options)
    opts.update(profile=profile, connect_timeout_s=EVENTUALLY_S, enable_timeout_s=EVENTUALLY_S,
                home_timeout_s=EVENTUALLY_S * 2)
    opts.update(options)
    return cfg.model_copy(update={"adapter": cfg.adapter.model_copy(update={"options": opts})})


class Lab:
    """A router (the daemon's session) and the fakes / adapters made on it."""

    def __init__(self) -> None:
        self.port = free_port()
        self.endpoint = endpoint(self.port)
        self.cfg0 = load_config(ROS2_TOML)
        self.session = router(self.cfg0, self.port)
        self.fakes: list[FakeDvrk] = []
        self.adapters: list[Ros2Adapter] = []
        self.sessions: list[Any] = []

    def fake(self, cfg: LapctlConfig, **kw: Any) -> FakeDvrk:
        kw.setdefault("timing", FAST)
        kw.setdefault("camera", False)
        f = FakeDvrk(open_fake_session(cfg, self.endpoint), cfg, own_session=True, **kw)
        self.fakes.append(f)
        return f.start()

    def adapter(self, cfg: LapctlConfig) -> Ros2Adapter:
        a = Ros2Adapter(cfg, self.session)
        self.adapters.append(a)
        return a

    def client(self) -> Any:
        s = open_fake_session(self.cfg0, self.endpoint)
        self.sessions.append(s)
        return s

    def close(self) -> None:
        for a in self.adapters:
            a.close()
        crashed = [f.crashed for f in self.fakes if f.crashed]
        for f in self.fakes:
            f.close()
        for s in self.sessions:
            s.close()
        self.session.close()
        assert not crashed, f"the fake dVRK crashed: {crashed}"


@pytest.fixture()
def lab() -> Iterator[Lab]:
    lb = Lab()
    yield lb
    lb.close()


@pytest.fixture(params=["bridge", "rmw_zenoh"])
def profile(request: pytest.FixtureRequest) -> str:
    return str(request.param)


Waiter = Callable[[Callable[[], bool], float], bool]
