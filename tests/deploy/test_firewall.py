"""deploy/README.md for Ubuntu 24.04 LTS and Debian 12 (issue 26): the Python minimum agrees
with pyproject.toml and the code, the packages and real-time kernel of each distribution are
named, and both firewall rule sets are valid (``nft -c`` on deploy/nftables/lapctl.nft, ``ufw
--dry-run`` on the README's ufw lines, which changes nothing) and open the router's own port to
the documented network only."""

from __future__ import annotations

import re
import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest

from lapctl.config import load_config

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "deploy" / "README.md"
NFT = ROOT / "deploy" / "nftables" / "lapctl.nft"
NET = "10.20.0.0/24"


def _router_port() -> int:
    cfg = load_config(ROOT / "deploy" / "lapctl.toml")
    (listen,) = cfg.zenoh.listen
    return int(listen.rsplit(":", 1)[1])


def _blocks(text: str) -> list[str]:
    """The ``sh`` code blocks of a Markdown text, indented ones (in a list item) dedented."""
    import textwrap

    return [textwrap.dedent(m.group(2)) for m in
            re.finditer(r"^( *)```sh\n(.*?)^\1```", text, flags=re.S | re.M)]


def test_python_minimum_is_one_figure_everywhere() -> None:
    req = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["requires-python"]
    assert req == ">=3.11"
    text = " ".join(README.read_text().split())
    assert "Python 3.11 or later" in text and "Ubuntu 22.04's Python 3.10 is too old" in text
    main = " ".join((ROOT / "README.md").read_text().split())
    assert "Python 3.11 or later" in main
    # The code needs it: tomllib and datetime.UTC are 3.11's.
    assert "import tomllib" in (ROOT / "lapctl" / "config" / "load.py").read_text()


def test_both_distributions_get_packages_kernel_and_firewall() -> None:
    text = README.read_text()
    row = {ln.split("|")[1].strip(): ln for ln in text.splitlines() if ln.startswith("| ")}
    assert "Ubuntu 24.04 LTS" in row[""] and "Debian 12" in row[""]
    assert row["Python (`python3`)"].count("3.1") == 2
    assert row["packages"].count("python3-venv") == 2
    assert "pro enable realtime-kernel" in row["real-time kernel (optional)"]
    assert "linux-image-rt-amd64" in row["real-time kernel (optional)"]
    assert "ufw" in row["firewall"] and "nftables" in row["firewall"]
    install = next(b for b in _blocks(text) if "useradd" in b)
    assert "apt install python3-venv" in install


def _ufw_lines() -> list[str]:
    block = next(b for b in _blocks(README.read_text()) if b.startswith("ufw "))
    return [ln for ln in block.splitlines() if ln.strip()]


def test_rules_open_the_router_port_to_the_network_only() -> None:
    port = _router_port()
    rules = _ufw_lines()
    assert rules[0] == (f"ufw allow from {NET} to any port {port} proto tcp "
                        "comment 'lapctl zenoh router'")
    assert f"ufw deny {port}/tcp" in rules
    assert rules.index("ufw allow ssh") < rules.index("ufw enable")   # keep the way in
    nft = NFT.read_text()
    assert f"tcp dport {port} ip saddr {NET} accept" in nft
    assert nft.index("accept") < nft.index(f"tcp dport {port} drop")
    assert "table inet lapctl" in nft and "inet filter" not in nft.split("table inet lapctl {")[1]


@pytest.mark.skipif(shutil.which("nft") is None, reason="nft not installed")
def test_nft_file_is_valid_and_the_check_has_teeth(tmp_path: Path) -> None:
    r = subprocess.run(["nft", "-c", "-f", str(NFT)], capture_output=True, text=True, timeout=30)
    if r.returncode != 0 and "Operation not permitted" in r.stderr:
        pytest.skip("nft -c needs CAP_NET_ADMIN here")
    assert r.returncode == 0, r.stderr
    bad = tmp_path / "bad.nft"
    bad.write_text(NFT.read_text().replace("ip saddr", "ip sadr"))
    r = subprocess.run(["nft", "-c", "-f", str(bad)], capture_output=True, text=True, timeout=30)
    assert r.returncode != 0


@pytest.mark.skipif(shutil.which("ufw") is None, reason="ufw not installed")
def test_ufw_rules_are_valid_in_a_dry_run() -> None:
    for line in _ufw_lines():
        if line in ("ufw enable",):
            continue  # turns the firewall on: not run on a test machine
        args = line.split()[1:]
        if "comment" in args:  # the quoted comment as one argument
            i = args.index("comment")
            args = [*args[:i + 1], " ".join(args[i + 1:]).strip("'")]
        r = subprocess.run(["ufw", "--dry-run", *args], capture_output=True, text=True,
                           timeout=30)
        assert r.returncode == 0, (line, r.stdout + r.stderr)
        assert "ERROR" not in r.stdout + r.stderr
    r = subprocess.run(["ufw", "--dry-run", "allow", "from", "10.20.0.0/33", "to", "any",
                        "port", "7447", "proto", "tcp"], capture_output=True, text=True,
                       timeout=30)
    assert r.returncode != 0     # the dry run does check
