"""Start-up checks of a node's TLS files: readable, parseable, matching, signed, in date."""

from __future__ import annotations

import datetime as dt
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.x509.oid import ExtendedKeyUsageOID

from lapctl.exceptions import ConfigError
from lapctl.security.certs import CertInfo, cert_info
from lapctl.security.roles import ROLES

if TYPE_CHECKING:
    from lapctl.config.models import TlsConfig

#: A certificate closer than this to its expiry is reported at every start [days].
EXPIRY_WARNING_DAYS = 30.0


@dataclass(frozen=True)
class TlsCheck:
    """What :func:`check_tls_files` found: the node's certificate, the CA, and warnings."""

    cert: CertInfo
    ca: CertInfo
    warnings: list[str] = field(default_factory=list)

    @property
    def role(self) -> str:
        """The node's role: the common name of its certificate."""
        return self.cert.common_name


def _read(path: Path, where: str, problems: list[tuple[str, str]]) -> bytes | None:
    if not path.exists():
        problems.append((where, f"{path}: no such file"))
        return None
    if not path.is_file():
        problems.append((where, f"{path}: not a regular file"))
        return None
    try:
        return path.read_bytes()
    except OSError as e:
        problems.append((where, f"{path}: cannot read ({e.strerror})"))
        return None


def _allows_usage(cert: x509.Certificate, oid: x509.ObjectIdentifier) -> bool:
    """Whether ``cert`` may be used for ``oid``: rustls accepts a certificate with no EKU at all."""
    try:
        return oid in cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    except x509.ExtensionNotFound:
        return True


def _issued(cert: x509.Certificate, ca: x509.Certificate) -> bool:
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        return False
    return True


def check_tls_files(
    tls: TlsConfig,
    role: str | None = None,
    where: str = "zenoh.tls",
    now: dt.datetime | None = None,
    listens: bool = True,
) -> TlsCheck:
    """Check the CA, certificate and key of ``tls``; raise :class:`ConfigError` listing problems.

    Problems: a file missing or unreadable, not PEM, a CA without ``CA:TRUE``, a certificate not
    signed by that CA, a key that is not the certificate's, out of date, an extendedKeyUsage
    without clientAuth, or (``listens``: the node accepts TLS links) without serverAuth or
    without a subjectAltName, or (``role`` given) a common name other than ``role``; rustls in
    eclipse-zenoh 1.10.2 rejects these (measured here) with no useful message. Warnings: a key
    readable by group or others, expiry within 30 days, a common name that is no role.
    ``where`` prefixes the TOML paths in the error.
    """
    now = now or dt.datetime.now(dt.UTC)
    problems: list[tuple[str, str]] = []
    warnings: list[str] = []
    raw_ca = _read(Path(tls.ca_path), f"{where}.ca_path", problems)
    raw_cert = _read(Path(tls.cert_path), f"{where}.cert_path", problems)
    raw_key = _read(Path(tls.key_path), f"{where}.key_path", problems)
    cas: list[x509.Certificate] = []
    cert = None
    key = None
    if raw_ca is not None:
        # A bundle of several CAs is allowed (what a CA rotation needs, docs/security.md).
        try:
            cas = x509.load_pem_x509_certificates(raw_ca)
        except ValueError:
            problems.append((f"{where}.ca_path", f"{tls.ca_path}: not a PEM certificate"))
    if raw_cert is not None:
        try:
            cert = x509.load_pem_x509_certificate(raw_cert)
        except ValueError:
            problems.append((f"{where}.cert_path", f"{tls.cert_path}: not a PEM certificate"))
    if raw_key is not None:
        try:
            key = serialization.load_pem_private_key(raw_key, password=None)
        except (ValueError, TypeError):
            problems.append(
                (f"{where}.key_path", f"{tls.key_path}: not an unencrypted PEM private key")
            )
        mode = Path(tls.key_path).stat().st_mode
        if mode & (stat.S_IRWXG | stat.S_IRWXO):
            text = f"{tls.key_path} is readable by group or others (mode {mode & 0o777:o})"
            if tls.allow_group_readable_key:
                warnings.append(f"{text}; allowed by allow_group_readable_key")
            else:
                problems.append((f"{where}.key_path", f"{text}: chmod 600, or set "
                                 f"{where}.allow_group_readable_key = true"))
    ca_infos = [cert_info(c, Path(tls.ca_path)) for c in cas]
    if any(not c.is_ca for c in ca_infos):
        problems.append(
            (f"{where}.ca_path", f"{tls.ca_path} holds a non-CA (basicConstraints CA:FALSE)")
        )
    cert_i = cert_info(cert, Path(tls.cert_path)) if cert is not None else None
    ca_info = ca_infos[0] if ca_infos else None
    if cert is not None and cert_i is not None:
        cp = f"{where}.cert_path"
        if cas:
            issuer = next((i for c, i in zip(cas, ca_infos, strict=True) if _issued(cert, c)), None)
            if issuer is None:
                problems.append((cp, f"{tls.cert_path} was not signed by the CA in {tls.ca_path}"))
            else:
                ca_info = issuer
        if key is not None:
            pub = serialization.PublicFormat.SubjectPublicKeyInfo
            enc = serialization.Encoding.DER
            if key.public_key().public_bytes(enc, pub) != cert.public_key().public_bytes(enc, pub):
                problems.append(
                    (f"{where}.key_path", f"{tls.key_path} is not the key of {tls.cert_path}")
                )
        if now < cert_i.not_before:
            problems.append((cp, f"{tls.cert_path} is not valid before {cert_i.not_before}"))
        elif now > cert_i.not_after:
            problems.append((cp, f"{tls.cert_path} expired on {cert_i.not_after}"))
        elif cert_i.days_left(now) < EXPIRY_WARNING_DAYS:
            warnings.append(
                f"{tls.cert_path} expires in {cert_i.days_left(now):.0f} days ({cert_i.not_after})"
            )
        usages = [(ExtendedKeyUsageOID.CLIENT_AUTH, "clientAuth")]
        if listens:
            usages.append((ExtendedKeyUsageOID.SERVER_AUTH, "serverAuth"))
        for oid, label in usages:
            if not _allows_usage(cert, oid):
                problems.append((cp, f"{tls.cert_path}: extendedKeyUsage lacks {label}"))
        if listens and not cert_i.sans:
            problems.append(
                (cp, f"{tls.cert_path} has no subjectAltName: nodes dialling it cannot verify it")
            )
        if role is not None and cert_i.common_name != role:
            problems.append(
                (
                    cp,
                    f"{tls.cert_path} is a {cert_i.common_name!r} certificate, not {role!r}",
                )
            )
        elif cert_i.common_name not in ROLES:
            warnings.append(
                f"{tls.cert_path} has common name {cert_i.common_name!r}, which is no lapctl role: "
                "the controller's access control will deny it everything"
            )
    if ca_info is not None and ca_info.not_after < now:
        problems.append((f"{where}.ca_path", f"{tls.ca_path} expired on {ca_info.not_after}"))
    if problems:
        raise ConfigError("TLS material is not usable", problems)
    assert cert_i is not None and ca_info is not None
    return TlsCheck(cert=cert_i, ca=ca_info, warnings=warnings)
