"""``[view]``: loopback by default, elsewhere only with TLS material; read-only server."""

from __future__ import annotations

from pathlib import Path

import foxglove
import pytest

from lapctl.config import load_config
from lapctl.exceptions import ConfigError
from lapctl.view.client import ViewClient
from lapctl.view.server import start_websocket

SIM = Path(__file__).resolve().parents[2] / "configs" / "sim.toml"


def config(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "v.toml"
    p.write_text(f'extends = "{SIM}"\n{body}', encoding="utf-8")
    return p


def test_embedded_default_has_the_view_on_loopback() -> None:
    cfg = load_config(SIM)
    assert cfg.view.enabled and cfg.view.loopback and cfg.view.listen == "127.0.0.1:8765"
    assert not load_config(SIM.parent / "default.toml").view.enabled


@pytest.mark.parametrize("listen", ["0.0.0.0:8765", "192.168.1.20:8765", "[::]:8765",
                                    "robot-pc:8765"])
def test_non_loopback_without_tls_is_refused_with_its_path(tmp_path: Path, listen: str) -> None:
    with pytest.raises(ConfigError, match=r"view\.listen.*not loopback.*zenoh\.tls"):
        load_config(config(tmp_path, f'[view]\nlisten = "{listen}"\n'))


@pytest.mark.parametrize("listen", ["127.0.0.1:8765", "localhost:9000", "[::1]:8765",
                                    "127.0.0.5:1"])
def test_loopback_forms_are_accepted(tmp_path: Path, listen: str) -> None:
    assert load_config(config(tmp_path, f'[view]\nlisten = "{listen}"\n')).view.loopback


@pytest.mark.parametrize("listen", ["8765", "127.0.0.1:", "127.0.0.1:99999", ":8765"])
def test_malformed_listen_is_a_config_error_naming_view_listen(tmp_path: Path, listen: str) -> None:
    with pytest.raises(ConfigError, match=r"view\.listen"):
        load_config(config(tmp_path, f'[view]\nlisten = "{listen}"\n'))


def test_rate_is_bounded(tmp_path: Path) -> None:
    for bad in ("0", "-1", "500"):
        with pytest.raises(ConfigError, match=r"view\.rate_hz"):
            load_config(config(tmp_path, f"[view]\nrate_hz = {bad}\n"))


def test_non_loopback_with_tls_serves_wss_only(tmp_path: Path) -> None:
    from lapctl.security.certs import init_ca, issue_node

    init_ca(tmp_path / "certs")
    issue_node(tmp_path / "certs", "controller", "ctl0", hosts=["127.0.0.1"])
    c = tmp_path / "certs"
    cfg = load_config(config(tmp_path, (
        '[view]\nlisten = "0.0.0.0:0"\n'
        f'[zenoh.tls]\nca_path = "{c / "ca.crt"}"\ncert_path = "{c / "ctl0.crt"}"\n'
        f'key_path = "{c / "ctl0.key"}"\n')))
    assert not cfg.view.loopback
    server = start_websocket(cfg, foxglove.Context())
    try:
        plain = ViewClient(f"ws://127.0.0.1:{server.port}").start()
        import time

        time.sleep(1.5)
        plain.stop()
        assert plain.error is not None and not plain.rx.server_info  # plain ws is refused
    finally:
        server.stop()


def test_unreadable_tls_material_refuses_to_start(tmp_path: Path) -> None:
    cfg = load_config(config(tmp_path, (
        '[view]\nlisten = "0.0.0.0:0"\n'
        f'[zenoh.tls]\nca_path = "{tmp_path / "none.crt"}"\ncert_path = "{tmp_path / "x.crt"}"\n'
        f'key_path = "{tmp_path / "x.key"}"\n')))
    with pytest.raises(ConfigError, match="view: cannot read the TLS material"):
        start_websocket(cfg, foxglove.Context())


def test_server_is_read_only_and_a_busy_loopback_port_falls_back(tmp_path: Path) -> None:
    cfg = load_config(config(tmp_path, '[view]\nlisten = "127.0.0.1:0"\n'))
    a = start_websocket(cfg, foxglove.Context())
    try:
        busy = load_config(config(tmp_path, f'[view]\nlisten = "127.0.0.1:{a.port}"\n'))
        b = start_websocket(busy, foxglove.Context())
        assert b.port != a.port
        cl = ViewClient(f"ws://127.0.0.1:{b.port}").start()
        import time

        deadline = time.monotonic() + 10
        while not cl.rx.server_info and time.monotonic() < deadline:
            time.sleep(0.05)
        cl.stop()
        b.stop()
        info = cl.rx.server_info
        assert info["op"] == "serverInfo"
        assert info["capabilities"] == []  # no clientPublish, no services, no parameters
        assert "supportedEncodings" not in info or not info["supportedEncodings"]
    finally:
        a.stop()
