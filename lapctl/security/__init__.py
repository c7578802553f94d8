"""Deployment security: roles and access control, certificates, TLS checks, ctl audit.

The names below are imported lazily (PEP 562): ``lapctl ctl`` needs the audit attachment and
the roles, not the certificate tooling (``cryptography``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from lapctl.lazy import lazy_attributes

if TYPE_CHECKING:
    from lapctl.security.audit import (
        AuditLog,
        AuditRecord,
        Caller,
        caller_attachment,
        caller_from_query,
    )
    from lapctl.security.certs import describe, init_ca, issue_node
    from lapctl.security.roles import ROLES, Grant, access_control_config, is_allowed, root_key
    from lapctl.security.tls import TlsCheck, check_tls_files

_LAZY = {
    **dict.fromkeys(("AuditLog", "AuditRecord", "Caller", "caller_attachment",
                     "caller_from_query"), "lapctl.security.audit"),
    **dict.fromkeys(("describe", "init_ca", "issue_node"), "lapctl.security.certs"),
    **dict.fromkeys(("ROLES", "Grant", "access_control_config", "is_allowed", "root_key"),
                    "lapctl.security.roles"),
    **dict.fromkeys(("TlsCheck", "check_tls_files"), "lapctl.security.tls"),
}


__getattr__ = lazy_attributes(__name__, _LAZY, globals())


__all__ = [
    "ROLES",
    "AuditLog",
    "AuditRecord",
    "Caller",
    "Grant",
    "TlsCheck",
    "access_control_config",
    "caller_attachment",
    "caller_from_query",
    "check_tls_files",
    "describe",
    "init_ca",
    "is_allowed",
    "issue_node",
    "root_key",
]
