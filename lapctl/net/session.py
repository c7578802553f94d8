"""Open one Zenoh session from a ``[zenoh]`` config table, with TLS and access control.

Security at start-up (docs/security.md): :func:`check_link_security` refuses a non-loopback
endpoint without TLS unless ``zenoh.lab_bench_insecure = true`` (and then logs a warning at every
start), checks the TLS files, and, with ``access_control``, that every link is TLS.
:func:`open_session` runs it before it opens anything.
"""

from __future__ import annotations

import ipaddress
import json
import logging
from dataclasses import dataclass, field
from typing import Any

import zenoh

from lapctl.config.models import TlsConfig, ZenohConfig
from lapctl.exceptions import ConfigError
from lapctl.security.roles import access_control_config
from lapctl.security.tls import TlsCheck, check_tls_files
from lapctl.wire.limits import MAX_PAYLOAD_BYTES

log = logging.getLogger("lapctl.net")

#: The largest message a session accepts from a link [bytes] (``transport.link.rx
#: .max_message_size``; Zenoh's default is 1 GiB). Every valid lapctl message is below the
#: decoders' cap :data:`lapctl.wire.limits.MAX_PAYLOAD_BYTES` (64 KiB; the largest valid one,
#: a keypoint frame at every cap, is measured in tests/net/test_session.py), plus the key
#: expression and the attachment: 8 KiB of room for those.
MAX_MESSAGE_BYTES = MAX_PAYLOAD_BYTES + 8 * 1024

#: Protocols whose links are encrypted and authenticated with ``[zenoh.tls]``.
SECURE_PROTOCOLS = ("tls", "quic")
#: Protocols that never leave the machine.
LOCAL_PROTOCOLS = ("unixsock-stream", "unixpipe", "shm")


def endpoint_host(endpoint: str) -> tuple[str, str]:
    """``(protocol, host)`` of a Zenoh locator such as ``tls/10.0.0.5:7447#iface=eth0``."""
    proto, sep, rest = endpoint.partition("/")
    if not sep or not proto:
        raise ConfigError(f"endpoint {endpoint!r} is not <protocol>/<address>")
    addr = rest.split("?", 1)[0].split("#", 1)[0]
    if proto in LOCAL_PROTOCOLS:
        return proto, addr
    if addr.startswith("["):  # [::1]:7447
        host = addr[1 : addr.find("]")] if "]" in addr else addr[1:]
    else:
        host = addr.rsplit(":", 1)[0] if ":" in addr else addr
    return proto, host


def is_loopback(endpoint: str) -> bool:
    """Whether ``endpoint`` stays on this machine (loopback, ``localhost``, a socket file)."""
    proto, host = endpoint_host(endpoint)
    if proto in LOCAL_PROTOCOLS:
        return True
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name other than localhost may resolve anywhere


@dataclass(frozen=True)
class LinkSecurity:
    """The outcome of :func:`check_link_security` for one session."""

    tls: TlsCheck | None
    insecure_endpoints: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def _effective(
    zcfg: ZenohConfig,
    mode: str | None,
    listen: list[str] | None,
    connect: list[str] | None,
    tls: TlsConfig | None,
) -> tuple[str, list[str], list[str], TlsConfig | None]:
    return (
        mode or zcfg.mode,
        list(zcfg.listen if listen is None else listen),
        list(zcfg.connect if connect is None else connect),
        tls if tls is not None else zcfg.tls,
    )


def check_link_security(
    zcfg: ZenohConfig,
    mode: str | None = None,
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    *,
    tls: TlsConfig | None = None,
    role: str | None = None,
    logger: logging.Logger | None = None,
) -> LinkSecurity:
    """Check the links one session would open; raise :class:`ConfigError`, log warnings.

    Refused: a non-loopback endpoint that is not TLS (unless ``zcfg.lab_bench_insecure``),
    a ``tls/`` or ``quic/`` endpoint without TLS material, unusable TLS files
    (:func:`lapctl.security.tls.check_tls_files`; ``role`` is the common name this node's
    certificate must carry), and a non-TLS endpoint while ``access_control`` is on.
    With ``lab_bench_insecure`` a warning is logged each time this runs.
    """
    lg = logger or log
    m, lis, con, t = _effective(zcfg, mode, listen, connect, tls)
    problems: list[tuple[str, str]] = []
    insecure: list[str] = []
    for where, eps in (("zenoh.listen", lis), ("zenoh.connect", con)):
        for i, ep in enumerate(eps):
            proto, _ = endpoint_host(ep)
            if proto in SECURE_PROTOCOLS:
                if t is None:
                    problems.append((f"{where}[{i}]", f"{ep!r} needs [zenoh.tls]"))
                continue
            if zcfg.access_control and m == "router":
                problems.append(
                    (
                        f"{where}[{i}]",
                        f"{ep!r} is not TLS: with access_control on, a node without a "
                        "certificate would be denied everything; use tls/...",
                    )
                )
            elif not is_loopback(ep):
                insecure.append(ep)
                if not zcfg.lab_bench_insecure:
                    problems.append(
                        (
                            f"{where}[{i}]",
                            f"{ep!r} leaves this machine without TLS; use tls/... with "
                            "[zenoh.tls], or set zenoh.lab_bench_insecure = true on a lab bench",
                        )
                    )
    tls_check: TlsCheck | None = None
    if t is not None:
        listens = any(endpoint_host(ep)[0] in SECURE_PROTOCOLS for ep in lis)
        try:
            tls_check = check_tls_files(t, role=role, listens=listens)
        except ConfigError as e:
            problems.extend(e.problems)
    if problems:
        raise ConfigError("insecure or unusable Zenoh links", problems)
    warnings = list(tls_check.warnings) if tls_check else []
    if zcfg.lab_bench_insecure:
        if insecure:
            warnings.append(
                "LAB BENCH, INSECURE: zenoh.lab_bench_insecure = true and "
                f"{', '.join(insecure)} carry unencrypted links: anyone on that network can "
                "read every message and send joint states, keypoints, enable and estop. "
                "Never in an OR."
            )
        else:
            warnings.append(
                "zenoh.lab_bench_insecure = true (no plain non-loopback endpoint in use now); "
                "remove it outside a lab bench"
            )
    for w in warnings:
        lg.warning("%s", w)
    return LinkSecurity(tls=tls_check, insecure_endpoints=insecure, warnings=warnings)


def _tls_dict(t: TlsConfig) -> dict[str, Any]:
    return {
        "root_ca_certificate": str(t.ca_path),
        "listen_certificate": str(t.cert_path),
        "listen_private_key": str(t.key_path),
        "connect_certificate": str(t.cert_path),
        "connect_private_key": str(t.key_path),
        # Both sides present certificates: the router accepts only nodes signed by the CA.
        "enable_mtls": True,
        "verify_name_on_connect": bool(t.verify_name_on_connect),
        # Expiry is enforced when a link opens (start, reconnect), not on an open link: a
        # certificate running out mid-procedure must not cut the camera arm's links.
        # check_tls_files warns 30 days ahead at every start.
        "close_link_on_expiration": False,
    }


def zenoh_config_dict(
    zcfg: ZenohConfig,
    mode: str | None = None,
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    *,
    tls: TlsConfig | None = None,
    robot_name: str | None = None,
) -> dict[str, Any]:
    """The zenoh JSON5 configuration (as a dict) for ``zcfg``; arguments override its fields.

    ``tls`` replaces ``zcfg.tls`` (a node's own certificate). With ``zcfg.access_control`` a
    router gets the per-role ``access_control`` of ``lapctl/<robot_name>``
    (:func:`lapctl.security.roles.access_control_config`), so ``robot_name`` is required then.
    """
    m, lis, con, t = _effective(zcfg, mode, listen, connect, tls)
    link: dict[str, Any] = {
        "tx": {"lease": int(zcfg.lease_s * 1000)},
        # Larger messages are refused at the transport, before any buffer grows for them.
        "rx": {"max_message_size": MAX_MESSAGE_BYTES},
    }
    conf: dict[str, Any] = {
        "mode": m,
        "connect": {"endpoints": con},
        "listen": {"endpoints": lis},
        "scouting": {
            "multicast": {"enabled": bool(zcfg.multicast_scouting)},
            "gossip": {"enabled": m != "client"},
        },
        # No shared memory: with it on (eclipse-zenoh 1.10's default), each local client that
        # sends a large message maps a 16 MiB pool into this process, kept after it leaves
        # (measured: 40 sessions x 20 x 1 MB took a bare router from 22 to 450-650 MB RSS;
        # without, +2.5 MB), and payloads in shared memory bypass max_message_size.
        "transport": {"link": link, "shared_memory": {"enabled": False}},
    }
    if t is not None:
        link["tls"] = _tls_dict(t)
    if zcfg.access_control:
        if t is None:
            raise ConfigError("zenoh.access_control needs [zenoh.tls]")
        # Only TLS links exist, so every remote node has a certificate the ACL can match.
        link["protocols"] = list(SECURE_PROTOCOLS)
        if m == "router":
            if robot_name is None:
                raise ConfigError(
                    "zenoh.access_control: the router's rules need the robot name "
                    "(open_session(..., robot_name=cfg.robot.name))"
                )
            conf["access_control"] = access_control_config(robot_name)
    return conf


def open_session(
    zcfg: ZenohConfig,
    mode: str | None = None,
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    *,
    tls: TlsConfig | None = None,
    robot_name: str | None = None,
    role: str | None = None,
    logger: logging.Logger | None = None,
    router_role: str | None = "controller",
) -> zenoh.Session:
    """Open a Zenoh session; the daemon uses ``zcfg`` as is, other nodes override mode and links.

    Runs :func:`check_link_security` first (``ConfigError`` on an insecure or unusable set-up,
    the lab-bench warning at every start). ``tls`` is this node's own certificate (default
    ``zcfg.tls``), ``role`` the common name it must carry, ``robot_name`` the key root of the
    access-control rules (router with ``zcfg.access_control`` only). A TLS client checks that
    the router it reached holds a ``router_role`` certificate (None: no check).
    """
    sec = check_link_security(zcfg, mode, listen, connect, tls=tls, role=role, logger=logger)
    conf_dict = zenoh_config_dict(zcfg, mode, listen, connect, tls=tls, robot_name=robot_name)
    conf = zenoh.Config.from_json5(json.dumps(conf_dict))
    session = zenoh.open(conf)
    if conf_dict["mode"] == "client" and sec.tls is not None and router_role is not None:
        try:
            verify_router_identity(session, router_role)
        except ConfigError:
            session.close()
            raise
    return session


def verify_router_identity(session: zenoh.Session, router_role: str = "controller") -> None:
    """Raise :class:`ConfigError` unless every TLS link of ``session`` ends at a ``router_role``.

    The CA check alone would let any deployment certificate (a stolen vision key, say) listen
    in the controller's place at its address; a client checks the role of what it reached.
    """
    for link in session.info.links():
        proto = str(link.dst).split("/", 1)[0]
        if proto in SECURE_PROTOCOLS and link.auth_identifier != router_role:
            raise ConfigError(
                f"{link.dst} presented a {link.auth_identifier!r} certificate, not "
                f"{router_role!r}: refusing to use it as the router"
            )
