"""lapctl.net.session: config dicts, start-up link checks, the lab-bench warning."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import pytest
import zenoh
from pydantic import ValidationError

from lapctl.config.load import config_from_dict, load_config, read_toml
from lapctl.config.models import ZenohConfig
from lapctl.exceptions import ConfigError
from lapctl.net.session import (
    MAX_MESSAGE_BYTES,
    check_link_security,
    endpoint_host,
    is_loopback,
    open_session,
    zenoh_config_dict,
)
from tests.security.pki import Pki, make_pki

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    return make_pki(tmp_path_factory.mktemp("pki"))


def test_plain_default_dict_is_unchanged() -> None:
    assert zenoh_config_dict(ZenohConfig()) == {
        "mode": "router",
        "connect": {"endpoints": []},
        "listen": {"endpoints": ["tcp/127.0.0.1:7447"]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
        "transport": {
            "link": {"tx": {"lease": 1000}, "rx": {"max_message_size": MAX_MESSAGE_BYTES}},
            "shared_memory": {"enabled": False},
        },
    }
    d = zenoh_config_dict(ZenohConfig(), "client", [], ["tcp/127.0.0.1:9"])
    assert d["mode"] == "client" and d["scouting"]["gossip"] == {"enabled": False}
    assert d["listen"]["endpoints"] == [] and d["connect"]["endpoints"] == ["tcp/127.0.0.1:9"]


def test_tls_and_access_control_dict(pki: Pki) -> None:
    z = ZenohConfig(listen=["tls/0.0.0.0:7447"], tls=pki.tls("controller"), access_control=True)
    with pytest.raises(ConfigError, match="robot name"):
        zenoh_config_dict(z)
    d = zenoh_config_dict(z, robot_name="or2")
    link = d["transport"]["link"]
    assert link["protocols"] == ["tls", "quic"]
    assert link["tls"] == {
        "root_ca_certificate": str(pki.good / "ca.crt"),
        "listen_certificate": str(pki.good / "controller1.crt"),
        "listen_private_key": str(pki.good / "controller1.key"),
        "connect_certificate": str(pki.good / "controller1.crt"),
        "connect_private_key": str(pki.good / "controller1.key"),
        "enable_mtls": True,
        "verify_name_on_connect": True,
        "close_link_on_expiration": False,
    }
    assert d["access_control"]["default_permission"] == "deny"
    assert d["access_control"]["rules"][0]["key_exprs"][0].startswith("lapctl/or2/")
    zenoh.Config.from_json5(json.dumps(d))  # zenoh's own parser accepts every field
    # A client gets the node's own certificate and no rules (the router holds them).
    c = zenoh_config_dict(z, "client", [], ["tls/10.0.0.5:7447"], tls=pki.tls("vision"))
    assert "access_control" not in c
    assert c["transport"]["link"]["tls"]["connect_certificate"].endswith("vision1.crt")


@pytest.mark.parametrize(
    ("endpoint", "proto", "host", "loopback"),
    [
        ("tcp/127.0.0.1:7447", "tcp", "127.0.0.1", True),
        ("tcp/127.3.0.1:7447", "tcp", "127.3.0.1", True),
        ("tcp/[::1]:7447", "tcp", "::1", True),
        ("tcp/localhost:7447", "tcp", "localhost", True),
        ("tcp/0.0.0.0:7447", "tcp", "0.0.0.0", False),
        ("tcp/[::]:7447", "tcp", "::", False),
        ("tls/10.0.0.5:7447#iface=eth0", "tls", "10.0.0.5", False),
        ("udp/192.168.1.2:7447?rel=0", "udp", "192.168.1.2", False),
        ("tcp/ctl.or.local:7447", "tcp", "ctl.or.local", False),
        ("unixsock-stream//tmp/z.sock", "unixsock-stream", "/tmp/z.sock", True),
    ],
)
def test_endpoint_parsing(endpoint: str, proto: str, host: str, loopback: bool) -> None:
    assert endpoint_host(endpoint) == (proto, host)
    assert is_loopback(endpoint) is loopback


def test_endpoint_without_protocol() -> None:
    with pytest.raises(ConfigError, match="not <protocol>/<address>"):
        endpoint_host("127.0.0.1:7447")


@pytest.mark.parametrize(
    ("listen", "connect", "where"),
    [
        (["tcp/0.0.0.0:7447"], [], "zenoh.listen[0]"),
        (["tcp/127.0.0.1:7447", "tcp/10.1.1.1:7447"], [], "zenoh.listen[1]"),
        ([], ["tcp/ctl.or.local:7447"], "zenoh.connect[0]"),
        ([], ["udp/10.1.1.1:7447"], "zenoh.connect[0]"),
    ],
)
def test_plain_non_loopback_is_refused(listen: list[str], connect: list[str], where: str) -> None:
    z = ZenohConfig(listen=listen, connect=connect)
    with pytest.raises(ConfigError) as ei:
        check_link_security(z)
    assert [p for p, _ in ei.value.problems] == [where]
    assert "lab_bench_insecure" in ei.value.problems[0][1]
    with pytest.raises(ConfigError):  # open_session checks before opening anything
        open_session(z)


def test_loopback_plain_is_fine(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING):
        sec = check_link_security(ZenohConfig(), "client", [], ["tcp/127.0.0.1:7447"])
    assert sec.insecure_endpoints == [] and sec.tls is None and caplog.records == []


def test_lab_bench_warns_at_every_start(caplog: pytest.LogCaptureFixture) -> None:
    z = ZenohConfig(listen=["tcp/0.0.0.0:7447"], lab_bench_insecure=True)
    with caplog.at_level(logging.WARNING, logger="lapctl.net"):
        for _ in range(2):
            sec = check_link_security(z)
            assert sec.insecure_endpoints == ["tcp/0.0.0.0:7447"]
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 2
    assert all("LAB BENCH, INSECURE" in w and "tcp/0.0.0.0:7447" in w for w in warnings)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="lapctl.net"):
        check_link_security(ZenohConfig(lab_bench_insecure=True))
    assert len(caplog.records) == 1 and "remove it outside a lab bench" in caplog.messages[0]


def test_tls_endpoint_needs_tls_material(pki: Pki) -> None:
    with pytest.raises(ConfigError) as ei:
        check_link_security(ZenohConfig(), "client", [], ["tls/10.0.0.5:7447"])
    assert ei.value.problems == [("zenoh.connect[0]", "'tls/10.0.0.5:7447' needs [zenoh.tls]")]
    sec = check_link_security(
        ZenohConfig(), "client", [], ["tls/10.0.0.5:7447"], tls=pki.tls("vision"), role="vision"
    )
    assert sec.tls is not None and sec.tls.role == "vision" and sec.insecure_endpoints == []


def test_access_control_needs_tls_links(pki: Pki) -> None:
    z = ZenohConfig(
        listen=["tls/0.0.0.0:7447", "tcp/127.0.0.1:7448"],
        tls=pki.tls("controller"),
        access_control=True,
    )
    with pytest.raises(ConfigError) as ei:
        check_link_security(z)
    ((where, msg),) = ei.value.problems
    assert where == "zenoh.listen[1]" and "denied everything" in msg


def test_unusable_tls_files_and_wrong_role(pki: Pki, tmp_path: Path) -> None:
    bad = pki.tls("vision").model_copy(update={"key_path": tmp_path / "gone.key"})
    with pytest.raises(ConfigError) as ei:
        check_link_security(ZenohConfig(), "client", [], ["tls/127.0.0.1:1"], tls=bad)
    assert ei.value.problems[0][0] == "zenoh.tls.key_path"
    with pytest.raises(ConfigError, match="'vision' certificate, not 'robot'"):
        open_session(
            ZenohConfig(), "client", [], ["tls/127.0.0.1:1"], tls=pki.tls("vision"), role="robot"
        )


def test_model_requires_tls_for_access_control_and_tls_endpoints(pki: Pki) -> None:
    with pytest.raises(ValidationError, match=r"needs \[zenoh\.tls\]"):
        ZenohConfig(access_control=True)
    with pytest.raises(ValidationError, match=r"needs \[zenoh\.tls\]"):
        ZenohConfig(listen=["tls/0.0.0.0:7447"])
    data = read_toml(CONFIGS / "default.toml")
    data["zenoh"]["access_control"] = True
    with pytest.raises(ConfigError) as ei:
        config_from_dict(data, "x.toml")
    assert ei.value.problems[0][0] == "zenoh"


def test_secure_example_loads_and_is_checked_at_start() -> None:
    cfg = load_config(CONFIGS / "secure-example.toml")
    z = cfg.zenoh
    assert z.access_control and z.tls is not None and z.listen == ["tls/0.0.0.0:7447"]
    assert z.tls.cert_path == Path("/etc/lapctl/certs/ctl0.crt")
    # The example's paths do not exist here: the start-up check names each missing file.
    with pytest.raises(ConfigError) as ei:
        check_link_security(z)
    assert [p for p, _ in ei.value.problems] == [
        "zenoh.tls.ca_path",
        "zenoh.tls.cert_path",
        "zenoh.tls.key_path",
    ]


def _largest_keypoints() -> bytes:
    """A keypoint frame at every cap of the schema: the largest valid input message."""
    from lapctl.controller.types import Keypoint, KeypointFrame
    from lapctl.wire import encode_keypoints
    from lapctl.wire.limits import MAX_ID_LEN, MAX_POINTS

    pts = tuple(Keypoint(id=f"{i:03d}" + "x" * (MAX_ID_LEN - 3), u_px=1.0 / 3, v_px=2.0 / 3,
                         depth_m=0.123456789, conf=0.987654321) for i in range(MAX_POINTS))
    return encode_keypoints(KeypointFrame(frame_stamp_ns=2**62, points=pts), seq=2**63,
                            stamp_ns=2**62)


def test_session_refuses_oversized_messages_at_the_transport() -> None:
    """The largest valid message passes (with room to spare); a 1 MB message is dropped by the
    transport of the receiving session, so no buffer grows for it (issue 11)."""
    import time

    import zenoh

    from lapctl.wire import WireLimits, decode_keypoints
    from lapctl.wire.limits import MAX_PAYLOAD_BYTES
    from tests.integration.netutil import free_port

    big_valid = _largest_keypoints()
    lim = WireLimits(6, (-1.0,) * 6, (1.0,) * 6, (1.0,) * 6, 1280.0, 1024.0, 0.005, 0.5)
    assert len(decode_keypoints(big_valid, lim).body.points) == 64
    assert len(big_valid) < MAX_PAYLOAD_BYTES < MAX_MESSAGE_BYTES
    port = free_port()
    router = open_session(ZenohConfig(listen=[f"tcp/127.0.0.1:{port}"]))
    client = open_session(ZenohConfig(), "client", [], [f"tcp/127.0.0.1:{port}"])
    try:
        sub = router.declare_subscriber("lapctl/test/**", zenoh.handlers.RingChannel(16))
        time.sleep(0.3)
        client.put("lapctl/test/a", b"x" * 1_000_000)
        client.put("lapctl/test/b", big_valid)
        client.put("lapctl/test/c", b"y" * (MAX_MESSAGE_BYTES + 1))
        client.put("lapctl/test/d", b"z" * 100)
        got: list[tuple[str, int]] = []
        end = time.monotonic() + 5.0
        while time.monotonic() < end and len(got) < 2:
            x = sub.try_recv()
            if x is None:
                time.sleep(0.01)
                continue
            got.append((str(x.key_expr), len(x.payload.to_bytes())))
        time.sleep(0.3)
        while (x := sub.try_recv()) is not None:
            got.append((str(x.key_expr), len(x.payload.to_bytes())))
        assert got == [("lapctl/test/b", len(big_valid)), ("lapctl/test/d", 100)]
    finally:
        client.close()
        router.close()
