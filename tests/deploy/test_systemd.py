"""systemd/lapctl.service: verified by systemd-analyze with no warning, and the settings we rely on."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
UNIT = ROOT / "systemd" / "lapctl.service"
BINARY = "/opt/lapctl/venv/bin/lapctl"


def parse_unit(text: str) -> dict[str, dict[str, list[str]]]:
    """Sections -> key -> values (a key may repeat), as systemd reads a unit file."""
    out: dict[str, dict[str, list[str]]] = {}
    section = ""
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("[") and line.endswith("]"):
            section = line[1:-1]
            out.setdefault(section, {})
            continue
        key, _, value = line.partition("=")
        out[section].setdefault(key.strip(), []).append(value.strip())
    return out


def verify_lines(unit_path: Path) -> list[str]:
    """Every line systemd-analyze verify prints about ``unit_path`` (warnings come with rc 0)."""
    res = subprocess.run(
        ["systemd-analyze", "verify", "--man=no", str(unit_path)],
        capture_output=True, text=True, timeout=60,
    )
    return [ln for ln in (res.stdout + res.stderr).splitlines() if ln.strip()]


def unit_with_binary(tmp_path: Path, text: str) -> Path:
    """A copy of the unit whose ExecStart points at an existing executable stub."""
    stub = tmp_path / "lapctl"
    stub.write_text("#!/bin/sh\nexit 0\n")
    stub.chmod(0o755)
    unit = tmp_path / "lapctl.service"
    unit.write_text(text.replace(BINARY, str(stub)))
    return unit


needs_analyze = pytest.mark.skipif(
    shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed"
)


@needs_analyze
def test_unit_verifies_without_any_warning(tmp_path: Path) -> None:
    lines = verify_lines(unit_with_binary(tmp_path, UNIT.read_text()))
    assert lines == []


@needs_analyze
def test_installed_unit_only_misses_the_binary_on_this_machine() -> None:
    # What .ci/run checks on the real file: nothing but the uninstalled binary.
    expected = f"lapctl.service: Command {BINARY} is not executable: No such file or directory"
    if Path(BINARY).exists():
        expected = ""
    assert all(ln == expected for ln in verify_lines(UNIT))


@needs_analyze
def test_the_check_catches_typos(tmp_path: Path) -> None:
    text = UNIT.read_text()
    for good, bad in (
        ("WatchdogSec=1s", "WatchdogSecs=1s"),
        ("ProtectSystem=strict", "ProtectSystem=strickt"),
        ("SystemCallFilter=@system-service", "SystemCallFilter=@system-servce"),
    ):
        assert good in text
        (tmp_path / "t").mkdir(exist_ok=True)
        lines = verify_lines(unit_with_binary(tmp_path / "t", text.replace(good, bad, 1)))
        key, value = bad.split("=")
        assert len(lines) == 1, lines
        assert f"'{key}'" in lines[0] or value in lines[0]


def test_unit_has_the_settings_the_daemon_relies_on() -> None:
    u = parse_unit(UNIT.read_text())
    svc = u["Service"]

    def one(key: str) -> str:
        (v,) = svc[key]
        return v

    assert one("Type") == "notify" and one("NotifyAccess") == "main"
    assert one("ExecStart") == f"{BINARY} run --config /etc/lapctl/lapctl.toml"
    assert one("WatchdogSec") == "1s"
    assert one("Restart") == "on-failure" and one("RestartSec") == "2s"
    assert u["Unit"]["StartLimitBurst"] == ["3"] and u["Unit"]["StartLimitIntervalSec"] == ["60"]
    assert one("KillSignal") == "SIGTERM" and one("TimeoutStopSec") == "5s"
    assert one("User") == "lapctl" and "DynamicUser" not in svc
    assert one("CPUSchedulingPolicy") == "fifo" and 1 <= int(one("CPUSchedulingPriority")) <= 99
    assert int(one("LimitRTPRIO")) >= int(one("CPUSchedulingPriority"))
    assert one("LimitMEMLOCK") == "infinity"
    assert one("CapabilityBoundingSet") == "" and one("NoNewPrivileges") == "yes"
    assert one("ProtectSystem") == "strict" and one("ProtectHome") == "yes"
    assert one("PrivateTmp") == "yes" and one("StateDirectory") == "lapctl"
    # numba's kernel cache in the writable cache directory (site-packages is read-only here).
    env = dict(kv.split("=", 1) for line in svc["Environment"] for kv in line.split())
    assert one("CacheDirectory") == "lapctl"
    assert env["NUMBA_CACHE_DIR"].startswith("/var/cache/lapctl/")
    families = set(one("RestrictAddressFamilies").split())
    assert families == {"AF_UNIX", "AF_INET", "AF_INET6", "AF_NETLINK"}
    # Real time must stay possible: these would forbid SCHED_FIFO or its syscalls.
    assert "RestrictRealtime" not in svc
    assert all("@resources" not in f for f in svc["SystemCallFilter"] if f.startswith("~"))
    assert u["Install"]["WantedBy"] == ["multi-user.target"]


TMPFILES = ROOT / "deploy" / "tmpfiles.d" / "lapctl.conf"


@pytest.mark.skipif(shutil.which("systemd-tmpfiles") is None, reason="no systemd-tmpfiles")
def test_tmpfiles_rule_creates_the_recordings_directory(tmp_path: Path) -> None:
    import getpass
    import grp
    import os

    text = TMPFILES.read_text()
    assert "/var/lib/lapctl/recordings" in text  # the recorder.directory of deploy/lapctl.toml
    # The same rule on a scratch path, owned by whoever runs the test (no lapctl user here).
    user = getpass.getuser()
    group = grp.getgrgid(os.getgid()).gr_name
    target = tmp_path / "recordings"
    conf = tmp_path / "lapctl.conf"
    conf.write_text(text.replace("/var/lib/lapctl/recordings", str(target))
                    .replace("lapctl  lapctl", f"{user}  {group}"))
    res = subprocess.run(["systemd-tmpfiles", "--create", "--clean", str(conf)],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and res.stdout + res.stderr == ""
    assert target.is_dir() and (target.stat().st_mode & 0o777) == 0o750
    conf.write_text(conf.read_text().replace(" 30d", " 30x"))  # the check has teeth
    res = subprocess.run(["systemd-tmpfiles", "--create", "--clean", str(conf)],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode != 0 and "Invalid age" in res.stderr


def _bytes(value: str) -> int:
    units = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30}
    return int(value[:-1]) * units[value[-1]] if value[-1] in units else int(value)


def test_memory_is_bounded_and_the_oom_score_explained() -> None:
    """issue 11: MemoryHigh below MemoryMax, both well above the measured RSS (~190 MB) and far
    below a robot PC's memory; OOMScoreAdjust set, not -1000, and explained beside it."""
    text = UNIT.read_text()
    svc = parse_unit(text)["Service"]
    high, cap = _bytes(svc["MemoryHigh"][0]), _bytes(svc["MemoryMax"][0])
    assert 300 << 20 <= high < cap <= 2 << 30
    assert svc["MemorySwapMax"] == ["0"]  # locked memory anyway; no swap for the loop
    oom = int(svc["OOMScoreAdjust"][0])
    assert -1000 < oom <= 0
    lines = text.splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith("OOMScoreAdjust="))
    comment = " ".join(ln for ln in lines[max(0, i - 6):i] if ln.startswith("#"))
    assert "MemoryMax" in comment and "OOM" in comment


#: The unit's exposure score as `systemd-analyze security` rates it with systemd 252 (1.7, "OK"
#: on its 0-10 scale, lower is better): a change that loosens the hardening fails here.
MAX_EXPOSURE = 2.0


@needs_analyze
def test_hardening_exposure_stays_at_today_s_score(tmp_path: Path) -> None:
    def exposure(unit: Path) -> float:
        res = subprocess.run(["systemd-analyze", "security", "--offline=yes", "--no-pager",
                              str(unit)], capture_output=True, text=True, timeout=60)
        m = re.search(r"Overall exposure level for \S+: ([0-9.]+)", res.stdout)
        assert m, res.stdout[-2000:] + res.stderr
        return float(m.group(1))

    score = exposure(unit_with_binary(tmp_path, UNIT.read_text()))
    assert score <= MAX_EXPOSURE, score
    # The measure has teeth: the same unit without its sandbox scores far worse.
    loose = "\n".join(ln for ln in UNIT.read_text().splitlines()
                      if not ln.startswith(("Protect", "Private", "CapabilityBoundingSet",
                                            "SystemCallFilter", "RestrictAddressFamilies",
                                            "NoNewPrivileges")))
    d = tmp_path / "loose"
    d.mkdir()
    assert exposure(unit_with_binary(d, loose)) > score + 3.0
