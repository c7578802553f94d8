"""deploy/: the example /etc/lapctl/lapctl.toml, the console config, and the nodes' Zenoh configs.

The JSON5 configs of the vision node and the robot bridge are opened with Zenoh's own parser and
connected, over mutual TLS with certificates made here, to a router built from the example
lapctl.toml exactly as the daemon builds it: each node can do what its role allows, nothing
else, and finds the router again after the daemon restarts.
"""

from __future__ import annotations

import json
import threading
import time
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from hw_adapters.registry import load_adapter
from lapctl.cli import main
from lapctl.config import LapctlConfig, load_config
from lapctl.config.models import TlsConfig
from lapctl.net.session import open_session
from lapctl.security.certs import init_ca, issue_node
from tests.integration.netutil import free_port, wait_until

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
EXAMPLE = DEPLOY / "lapctl.toml"
NODES = {"vision": DEPLOY / "zenoh" / "vision-node.json5",
         "robot": DEPLOY / "zenoh" / "robot-bridge.json5"}

# Keys of the example that may differ from configs/default.toml: what a deployment changes.
DEPLOYMENT_KEYS = {
    "adapter", "recorder", "zenoh", "sim", "watchdog.deadman_required", "robot.calibration",
}


def calibrated(text: str) -> str:
    """The example with its [robot.calibration] placeholders replaced, as a site does."""
    import re

    text = re.sub(r'^date = "REPLACE:.*$', "date = 2025-03-14", text, count=1, flags=re.M)
    return re.sub(r'^(geometry|camera|trocar) = "REPLACE:.*$', r'\1 = "measured at the site"',
                  text, flags=re.M)


def _with_certs(tmp_path: Path, text: str, role: str, name: str = "lapctl.toml") -> Path:
    """``text`` with its /etc/lapctl/certs paths pointing at certificates made in ``tmp_path``
    (``role``'s certificate as the node's own); the file written there."""
    from tests.security.pki import make_pki

    pki = make_pki(tmp_path / "pki")
    own = pki.tls(role)
    text = text.replace("/etc/lapctl/certs/ca.crt", str(own.ca_path))
    for stem in ("ctl0", "console1"):
        text = text.replace(f"/etc/lapctl/certs/{stem}.crt", str(own.cert_path))
        text = text.replace(f"/etc/lapctl/certs/{stem}.key", str(own.key_path))
    out = tmp_path / name
    out.write_text(text)
    return out


def test_example_config_is_complete_and_accepted(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = tomllib.loads(EXAMPLE.read_text())
    assert "extends" not in data
    tables = set(LapctlConfig.model_fields) - {"sim"}
    assert tables <= set(data), f"missing tables: {sorted(tables - set(data))}"
    # As shipped, its certificates are not there yet and its calibration is placeholders:
    # config check names each missing file and each placeholder.
    assert main(["config", "check", str(EXAMPLE)]) == 2
    err = capsys.readouterr().err
    for key in ("ca_path", "cert_path", "key_path"):
        assert f"zenoh.tls.{key}: /etc/lapctl/certs/" in err
    for key in ("date", "geometry", "camera", "trocar"):
        assert f"robot.calibration.{key}: still the template's placeholder" in err
    # With the certificates issued as deploy/README.md says and the calibration written, it
    # passes.
    site = _with_certs(tmp_path, calibrated(EXAMPLE.read_text()), "controller")
    assert main(["config", "check", str(site)]) == 0
    assert f"{site}: OK" in capsys.readouterr().out
    cfg = load_config(EXAMPLE)
    assert cfg.zenoh.mode == "router" and cfg.zenoh.access_control and cfg.zenoh.tls is not None
    assert all(ep.startswith("tls/") for ep in cfg.zenoh.listen)
    assert cfg.watchdog.deadman_required and cfg.recorder.enabled
    assert cfg.recorder.directory == Path("/var/lib/lapctl/recordings")  # the unit's StateDirectory
    assert cfg.adapter is not None
    adapter = load_adapter(cfg.adapter.name, cfg, None)  # its [adapter.options] validate
    assert adapter.options.require_robot_alive is True


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def test_example_keeps_the_tuned_defaults() -> None:
    default = _flatten(tomllib.loads((ROOT / "configs" / "default.toml").read_text()))
    example = _flatten(tomllib.loads(EXAMPLE.read_text()))

    def deployment(key: str) -> bool:
        return any(key == k or key.startswith(k + ".") for k in DEPLOYMENT_KEYS)

    differ = sorted(k for k in set(default) | set(example)
                    if not deployment(k) and default.get(k) != example.get(k))
    assert differ == [], (
        "deploy/lapctl.toml no longer matches configs/default.toml (update the example): "
        + ", ".join(f"{k}: {default.get(k)!r} vs {example.get(k)!r}" for k in differ)
    )


def test_console_config_is_the_example_as_a_client(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "lapctl.toml").write_text(calibrated(EXAMPLE.read_text()))
    _with_certs(tmp_path, (DEPLOY / "console.toml").read_text(), "operator", "console.toml")
    assert main(["config", "check", str(tmp_path / "console.toml")]) == 0
    cfg = load_config(tmp_path / "console.toml")
    assert cfg.zenoh.mode == "client" and cfg.zenoh.listen == []
    assert cfg.zenoh.connect == ["tls/10.20.0.5:7447"]
    assert cfg.zenoh.tls is not None and cfg.zenoh.tls.cert_path.name == "operator1.crt"
    shipped = load_config(DEPLOY / "console.toml").zenoh.tls
    assert shipped is not None and shipped.cert_path.name == "console1.crt"
    assert cfg.robot.model_copy(update={"calibration": None}) == load_config(
        EXAMPLE).robot.model_copy(update={"calibration": None})


@pytest.mark.parametrize("role", sorted(NODES))
def test_node_configs_parse_with_zenoh(role: str) -> None:
    conf = zenoh.Config.from_file(str(NODES[role]))

    def get(key: str) -> Any:
        return json.loads(conf.get_json(key))

    assert get("mode") == "client" and get("listen/endpoints") == []
    assert get("connect/endpoints") == ["tls/10.20.0.5:7447"]
    assert get("connect/exit_on_failure") is False and get("connect/timeout_ms") == -1
    assert get("scouting/multicast/enabled") is False and get("scouting/gossip/enabled") is False
    assert get("transport/link/protocols") == ["tls"]
    tls = get("transport/link/tls")
    assert tls["enable_mtls"] is True and tls["verify_name_on_connect"] is True
    assert tls["root_ca_certificate"] == "/etc/lapctl/certs/ca.crt"
    assert tls["connect_certificate"].startswith("/etc/lapctl/certs/")


# --------------------------------------------------------------------------- over mTLS


class Fabric:
    """The controller's router from the example config on a free loopback port, and the nodes."""

    def __init__(self, tmp: Path) -> None:
        certs = tmp / "certs"
        init_ca(certs)
        issue_node(certs, "controller", "ctl0", hosts=["127.0.0.1"])
        issue_node(certs, "vision", "cam0")
        issue_node(certs, "robot", "arm0")
        self.certs = certs
        self.port = free_port()
        cfg = load_config(EXAMPLE)
        tls = TlsConfig(ca_path=certs / "ca.crt", cert_path=certs / "ctl0.crt",
                        key_path=certs / "ctl0.key", verify_name_on_connect=True)
        self.zcfg = cfg.zenoh.model_copy(
            update={"listen": [f"tls/127.0.0.1:{self.port}"], "tls": tls})
        self.robot = cfg.robot.name
        self.root = f"lapctl/{self.robot}"
        self.got: dict[str, int] = {}
        self.router: Any = None
        self.subs: list[Any] = []

    def open_router(self) -> None:
        # As the daemon opens its session: the [zenoh] table, access control for this robot.
        self.router = open_session(self.zcfg, robot_name=self.robot)
        for key in ("in/keypoints", "in/joint_state", "in/instruments"):
            self.subs.append(self.router.declare_subscriber(
                f"{self.root}/{key}", lambda s, k=key: self._count(k)))

    def _count(self, key: str) -> None:
        self.got[key] = self.got.get(key, 0) + 1

    def close_router(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.subs = []
        self.router.close()
        self.router = None

    def node(self, role: str, name: str) -> Any:
        """The node's session from its deploy/zenoh JSON5, with this test's address and files."""
        conf = zenoh.Config.from_file(str(NODES[role]))
        conf.insert_json5("connect/endpoints", json.dumps([f"tls/127.0.0.1:{self.port}"]))
        conf.insert_json5("transport/link/tls/root_ca_certificate",
                          json.dumps(str(self.certs / "ca.crt")))
        conf.insert_json5("transport/link/tls/connect_certificate",
                          json.dumps(str(self.certs / f"{name}.crt")))
        conf.insert_json5("transport/link/tls/connect_private_key",
                          json.dumps(str(self.certs / f"{name}.key")))
        return zenoh.open(conf)


def pump(pubs: list[Any], seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for p in pubs:
            p.put(b"\x80")
        time.sleep(0.02)


@pytest.fixture()
def fabric(tmp_path: Path) -> Iterator[Fabric]:
    f = Fabric(tmp_path)
    yield f
    if f.router is not None:
        f.close_router()


@pytest.mark.integration
def test_nodes_reach_the_router_with_their_roles_and_only_those(fabric: Fabric) -> None:
    # The vision node starts first and waits for the router (connect.timeout_ms = -1).
    holder: dict[str, Any] = {}
    t = threading.Thread(target=lambda: holder.update(vision=fabric.node("vision", "cam0")))
    t.start()
    time.sleep(0.5)
    assert t.is_alive()  # still waiting: no router yet
    fabric.open_router()
    t.join(20)
    vision = holder["vision"]
    robot = fabric.node("robot", "arm0")
    try:
        root = fabric.root
        cmds: list[bytes] = []
        sub = robot.declare_subscriber(f"{root}/out/joint_velocity",
                                       lambda s: cmds.append(s.payload.to_bytes()))
        cmd_pub = fabric.router.declare_publisher(f"{root}/out/joint_velocity")
        vis_ok = vision.declare_publisher(f"{root}/in/keypoints")
        vis_bad = vision.declare_publisher(f"{root}/in/joint_state")   # not the vision role's
        rob_ok = robot.declare_publisher(f"{root}/in/joint_state")
        rob_bad = robot.declare_publisher(f"{root}/in/keypoints")       # not the robot role's

        def flowing() -> bool:
            # Declarations travel first: publish until each allowed flow has delivered once.
            pump([vis_ok, rob_ok, cmd_pub], 0.05)
            return (fabric.got.get("in/keypoints", 0) > 0
                    and fabric.got.get("in/joint_state", 0) > 0 and len(cmds) > 0)

        assert wait_until(flowing, timeout_s=10)
        fabric.got.clear()
        cmds.clear()
        pump([vis_ok, rob_ok, cmd_pub], 1.0)
        ok_kp, ok_js, ok_cmd = fabric.got.get("in/keypoints", 0), fabric.got.get(
            "in/joint_state", 0), len(cmds)
        assert ok_kp > 20 and ok_js > 20 and ok_cmd > 20
        fabric.got.clear()
        pump([vis_bad, rob_bad], 1.0)
        assert fabric.got == {}  # both denied by the router's access control
        sub.undeclare()
    finally:
        vision.close()
        robot.close()


@pytest.mark.integration
def test_nodes_find_the_router_again_after_a_daemon_restart(fabric: Fabric) -> None:
    fabric.open_router()
    vision = fabric.node("vision", "cam0")
    try:
        pub = vision.declare_publisher(f"{fabric.root}/in/keypoints")

        def arrives() -> bool:
            pump([pub], 0.05)
            return "in/keypoints" in fabric.got

        assert wait_until(arrives, timeout_s=10)
        fabric.close_router()  # systemd restarts the daemon
        time.sleep(1.0)
        fabric.got.clear()
        fabric.open_router()
        assert wait_until(arrives, timeout_s=15), "the vision node did not reconnect"
    finally:
        vision.close()
