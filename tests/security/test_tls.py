"""lapctl.security.tls: unusable TLS material is refused at start-up with its TOML path."""

from __future__ import annotations

import datetime as dt
import os
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from lapctl.config.models import TlsConfig
from lapctl.exceptions import ConfigError
from lapctl.security.tls import check_tls_files
from tests.security.pki import Pki, make_pki, write_issued


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    return make_pki(tmp_path_factory.mktemp("pki"))


def _problems(tls: TlsConfig, **kw: object) -> list[tuple[str, str]]:
    with pytest.raises(ConfigError) as ei:
        check_tls_files(tls, **kw)  # type: ignore[arg-type]
    assert "TLS material is not usable" in str(ei.value)
    return ei.value.problems


def test_good_material(pki: Pki) -> None:
    chk = check_tls_files(pki.tls("vision"), role="vision")
    assert chk.role == "vision" and chk.cert.name == "vision1"
    assert chk.ca.is_ca and chk.warnings == []


def test_missing_files_are_all_reported(pki: Pki, tmp_path: Path) -> None:
    t = pki.tls("vision").model_copy(
        update={"ca_path": tmp_path / "nope.crt", "key_path": tmp_path / "nope.key"}
    )
    probs = _problems(t)
    assert [p for p, _ in probs] == ["zenoh.tls.ca_path", "zenoh.tls.key_path"]
    assert all("no such file" in m for _, m in probs)


def test_directory_and_garbage(pki: Pki, tmp_path: Path) -> None:
    garbage = tmp_path / "garbage.pem"
    garbage.write_text("-----BEGIN CERTIFICATE-----\nnot base64\n")
    t = pki.tls("vision").model_copy(update={"ca_path": garbage, "cert_path": tmp_path})
    probs = dict(_problems(t))
    assert "not a PEM certificate" in probs["zenoh.tls.ca_path"]
    assert "not a regular file" in probs["zenoh.tls.cert_path"]
    key_garbage = tmp_path / "k.pem"
    key_garbage.write_text("hello")
    os.chmod(key_garbage, 0o600)
    probs = dict(_problems(pki.tls("vision").model_copy(update={"key_path": key_garbage})))
    assert "not an unencrypted PEM private key" in probs["zenoh.tls.key_path"]


def test_certificate_from_another_ca(pki: Pki) -> None:
    t = pki.tls("operator", ca_dir=pki.good, node_dir=pki.rogue)
    (path, msg), *_ = _problems(t)
    assert path == "zenoh.tls.cert_path" and "was not signed by the CA" in msg


def test_key_of_another_certificate(pki: Pki) -> None:
    t = pki.tls("vision").model_copy(update={"key_path": pki.good / "robot1.key"})
    assert dict(_problems(t))["zenoh.tls.key_path"].endswith(
        "is not the key of " + str(t.cert_path)
    )


def test_ca_path_must_be_a_ca(pki: Pki) -> None:
    t = pki.tls("vision").model_copy(update={"ca_path": pki.good / "robot1.crt"})
    probs = dict(_problems(t))
    assert "holds a non-CA" in probs["zenoh.tls.ca_path"]
    assert "was not signed" in probs["zenoh.tls.cert_path"]


def test_ca_bundle_during_rotation(pki: Pki, tmp_path: Path) -> None:
    bundle = tmp_path / "bundle.crt"
    bundle.write_bytes((pki.rogue / "ca.crt").read_bytes() + (pki.good / "ca.crt").read_bytes())
    # Trusting old and new CA, a node certificate of either verifies.
    for node_dir in (pki.good, pki.rogue):
        t = pki.tls("operator", node_dir=node_dir).model_copy(update={"ca_path": bundle})
        chk = check_tls_files(t)
        assert chk.ca.path == bundle and chk.role == "operator"


def test_role_must_match_common_name(pki: Pki) -> None:
    (_, msg), *_ = _problems(pki.tls("vision"), role="operator")
    assert "is a 'vision' certificate, not 'operator'" in msg


def test_validity_window(pki: Pki) -> None:
    info = check_tls_files(pki.tls("vision")).cert
    (_, msg), *_ = _problems(pki.tls("vision"), now=info.not_after + dt.timedelta(days=1))
    assert "expired on" in msg
    (_, msg), *_ = _problems(pki.tls("vision"), now=info.not_before - dt.timedelta(days=1))
    assert "is not valid before" in msg
    soon = check_tls_files(pki.tls("vision"), now=info.not_after - dt.timedelta(days=10))
    assert len(soon.warnings) == 1 and "expires in 10 days" in soon.warnings[0]


def test_world_readable_key_is_refused_unless_allowed(pki: Pki, tmp_path: Path) -> None:
    key = tmp_path / "loose.key"
    key.write_bytes((pki.good / "vision1.key").read_bytes())
    os.chmod(key, 0o644)
    t = pki.tls("vision").model_copy(update={"key_path": key})
    msg = dict(_problems(t))["zenoh.tls.key_path"]
    assert "mode 644" in msg and "chmod 600" in msg and "allow_group_readable_key" in msg
    os.chmod(key, 0o640)  # group-readable only: refused too
    assert "mode 640" in dict(_problems(t))["zenoh.tls.key_path"]
    chk = check_tls_files(t.model_copy(update={"allow_group_readable_key": True}))
    assert len(chk.warnings) == 1 and "allowed by allow_group_readable_key" in chk.warnings[0]


def _hand_made(
    pki: Pki, tmp_path: Path, ekus: list[x509.ObjectIdentifier] | None, san: bool
) -> TlsConfig:
    """A certificate signed by the good CA with chosen extensions (what other tools make)."""
    ca = x509.load_pem_x509_certificate((pki.good / "ca.crt").read_bytes())
    ca_key = serialization.load_pem_private_key((pki.good / "ca.key").read_bytes(), None)
    assert isinstance(ca_key, ec.EllipticCurvePrivateKey)
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.UTC)
    b = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "robot")]))
        .issuer_name(ca.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=1))
        .not_valid_after(now + dt.timedelta(days=100))
    )
    if ekus is not None:
        b = b.add_extension(x509.ExtendedKeyUsage(ekus), critical=False)
    if san:
        b = b.add_extension(x509.SubjectAlternativeName([x509.DNSName("arm")]), critical=False)
    cert = b.sign(ca_key, hashes.SHA256())
    return write_issued(pki, cert, key, tmp_path / "hand.crt", tmp_path / "hand.key")


def test_usages_and_subject_alt_name(pki: Pki, tmp_path: Path) -> None:
    server_only = _hand_made(pki, tmp_path, [ExtendedKeyUsageOID.SERVER_AUTH], san=True)
    assert "extendedKeyUsage lacks clientAuth" in _problems(server_only, listens=False)[0][1]
    client_only = _hand_made(pki, tmp_path, [ExtendedKeyUsageOID.CLIENT_AUTH], san=False)
    check_tls_files(client_only, listens=False)  # a pure client: accepted by rustls too
    msgs = [m for _, m in _problems(client_only, listens=True)]
    assert any("lacks serverAuth" in m for m in msgs)
    assert any("no subjectAltName" in m for m in msgs)
    # No extendedKeyUsage at all means any usage.
    check_tls_files(_hand_made(pki, tmp_path, None, san=True), listens=True)
