"""docs/wire.md's minimal vision node and robot bridge, run as written against the real daemon.

The two code blocks are taken from the document itself, so what a reader copies is what is tested:
the daemon (adapter ``zenoh``) goes active, the arm the bridge integrates follows the vision node's
tool, and when the daemon is killed the bridge halts by itself through ``valid_until_ns``.
"""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from lapctl.config import load_config
from lapctl.wire import WireLimits, decode_joint_state, decode_status, keys, root_for
from tests.conftest import REPO_ROOT
from tests.integration.netutil import client, endpoint, free_port, router, wait_until
from tests.integration.test_daemon_processes import Watch, env, start, stop

pytestmark = pytest.mark.integration

WIRE_MD = REPO_ROOT / "docs" / "wire.md"


def code_block(name: str) -> str:
    """The ```python block of docs/wire.md whose first line is ``# <name>: ...``."""
    blocks = re.findall(r"```python\n(.*?)```", WIRE_MD.read_text(encoding="utf-8"), re.S)
    for b in blocks:
        if b.startswith(f"# {name}:"):
            return b
    raise AssertionError(f"docs/wire.md has no python block starting with '# {name}:'")


def test_wire_md_vision_node_and_robot_bridge_drive_the_daemon(tmp_path: Path) -> None:
    # The nodes and this test reach the daemon through a lab router of the test's own, which
    # outlives the daemon when it is killed (so the bridge's halt can be watched).
    port, daemon_port = free_port(), free_port()
    ep = endpoint(port)
    cfg_path = tmp_path / "robot.toml"
    cfg_path.write_text('extends = "lapctl:default.toml"\n'
                        f'[zenoh]\nlisten = ["{endpoint(daemon_port)}"]\nconnect = ["{ep}"]\n'
                        '[adapter]\nname = "zenoh"\n[robot.calibration]\nsimulated = true\n')
    cfg = load_config(cfg_path)
    lab = router(cfg, port)
    k = keys(root_for(cfg.robot.name))
    limits = WireLimits.from_config(cfg)
    scripts = {}
    for name in ("vision_node.py", "robot_bridge.py"):
        scripts[name] = tmp_path / name
        scripts[name].write_text(code_block(name))
    daemon = start(["run", "--config", str(cfg_path), "--duration", "60", "--enable", "--quiet"],
                   tmp_path / "daemon.log")
    procs: list[subprocess.Popen[bytes]] = []
    session = None

    def logs() -> str:
        return "\n".join(f"--- {p.name}\n{p.read_text()[-1500:]}" for p in tmp_path.glob("*.log"))

    try:
        for name, path in scripts.items():
            log = open(tmp_path / f"{name}.log", "wb")  # noqa: SIM115 - closed at exit
            procs.append(subprocess.Popen([sys.executable, str(path), ep], stdout=log,
                                          stderr=subprocess.STDOUT, env=env()))
        session = client(cfg, port)
        js = Watch(session, k.joint_state, lambda b: decode_joint_state(b, limits))
        st = Watch(session, k.status, decode_status)

        def active() -> bool:
            return any(e.body["state"] == "active" for _, e in st.items[-5:])

        assert wait_until(active, 40.0, 0.05), logs()
        q0 = js.items[0][1].body.q_rad.copy()

        def moved() -> bool:
            return float(np.max(np.abs(js.items[-1][1].body.q_rad - q0))) > 0.01

        # The tool circles 350 px from the centre, outside the 250 px comfort disk: the arm moves.
        assert wait_until(moved, 20.0, 0.05), logs()
        assert daemon.poll() is None, logs()
        # The daemon dies: no new command, the bridge halts by itself within valid_until (50 ms).
        daemon.send_signal(signal.SIGKILL)
        daemon.wait(10)
        t_kill = time.time_ns()
        assert wait_until(lambda: js.items[-1][0] > t_kill + 300_000_000, 5.0), logs()
        late = [e.body for t, e in js.items if t > t_kill + 200_000_000]
        assert late and all(float(np.max(np.abs(b.qd_rad_s))) == 0.0 for b in late), logs()
        js.close()
        st.close()
        for p in procs:
            assert p.poll() is None, logs()   # the nodes outlive the daemon
    finally:
        if session is not None:
            session.close()
        stop(daemon, signal.SIGKILL)
        for p in procs:
            stop(p, signal.SIGINT)
        lab.close()
