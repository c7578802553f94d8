"""``lapctl certs init|issue|list``: the deployment CA and node certificates (docs/security.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

NAME = "certs"
HELP = "make the deployment CA and node certificates for mutual TLS"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from lapctl.security.roles import ROLES

    sub = p.add_subparsers(dest="certs_cmd", required=True)
    i = sub.add_parser("init", help="create the CA in DIR: ca.crt and ca.key (mode 0600)")
    i.add_argument("dir", type=Path)
    i.add_argument("--name", default="lapctl", help="CA name (its CN is '<name> CA')")
    i.add_argument("--days", type=int, default=3650, help="validity [days] (default 3650)")
    i.add_argument("--force", action="store_true", help="overwrite an existing CA")
    s = sub.add_parser(
        "issue",
        help="sign a node certificate: DIR/NAME.crt and DIR/NAME.key, common name = ROLE",
    )
    s.add_argument("dir", type=Path, help="directory holding ca.crt and ca.key")
    s.add_argument("role", choices=list(ROLES))
    s.add_argument("name", help="unique node name: file name, OU and a DNS subjectAltName")
    s.add_argument(
        "--host",
        action="append",
        default=[],
        help="extra subjectAltName (IP or DNS) other nodes dial to reach this one; repeatable",
    )
    s.add_argument("--days", type=int, default=365, help="validity [days] (default 365)")
    s.add_argument("--out", type=Path, default=None, help="write the files here (default DIR)")
    s.add_argument("--force", action="store_true", help="overwrite existing files")
    ls = sub.add_parser("list", help="list the certificates in DIR with role and expiry")
    ls.add_argument("dir", type=Path)


def run(args: argparse.Namespace) -> int:
    from lapctl.security.certs import describe, init_ca, issue_node

    if args.certs_cmd == "init":
        f = init_ca(args.dir, name=args.name, days=args.days, force=args.force)
        print(f"CA written: {f.cert_path} and {f.key_path} (keep the key off the network)")
        return 0
    if args.certs_cmd == "issue":
        f = issue_node(
            args.dir,
            args.role,
            args.name,
            hosts=args.host,
            days=args.days,
            out_dir=args.out,
            force=args.force,
        )
        info = describe(f.cert_path)
        print(
            f"{args.role} certificate for {args.name!r}: {f.cert_path}, key {f.key_path}\n"
            f"  subjectAltName {', '.join(info.sans)}; valid until {info.not_after:%Y-%m-%d}"
        )
        return 0
    return _list(args.dir)


def _list(directory: Path) -> int:
    from lapctl.exceptions import ConfigError
    from lapctl.security.certs import describe
    from lapctl.security.tls import EXPIRY_WARNING_DAYS

    files = sorted(directory.glob("*.crt"))
    if not files:
        raise ConfigError(f"no certificates (*.crt) in {directory}")
    status = 0
    for path in files:
        try:
            info = describe(path)
        except ConfigError as e:
            print(f"{path.name}: {e}", file=sys.stderr)
            status = 1
            continue
        days = info.days_left()
        flag = "EXPIRED" if days < 0 else ("renew soon" if days < EXPIRY_WARNING_DAYS else "")
        if days < 0:
            status = 1
        kind = "CA" if info.is_ca else f"role {info.common_name}"
        print(
            f"{path.name:24s} {kind:18s} name {info.name or '-':14s} "
            f"until {info.not_after:%Y-%m-%d} ({days:.0f} d) {flag}".rstrip()
        )
    return status
