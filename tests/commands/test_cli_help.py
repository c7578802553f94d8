"""Issue 26: help and docs agree with the commands, ``--version``, and a light start.

- ``lapctl --version`` prints the version (and the commit in a checkout);
- ``--help`` shows choices and defaults (``--log-level``, ``eval --strategies``) and the exit
  codes each command really returns (``status``: 2 unreachable, 3 no status);
- ``ctl strategy oracle`` is refused with the reason, before any connection;
- the command modules import nothing heavy, and the parser imports only the chosen one's
  arguments (the start-up time itself is measured by ``lapctl bench --startup``).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from lapctl.cli import COMMAND_MODULES, build_parser, selected_command
from tests.integration.netutil import endpoint, free_port

REPO_ROOT = Path(__file__).resolve().parents[2]
HEAVY = ("numpy", "pydantic", "zenoh", "matplotlib", "scipy", "numba", "mcap", "cryptography",
         "foxglove", "msgpack")


def _lapctl(*args: str, cwd: Path = REPO_ROOT) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "lapctl", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120, check=False)


def _imported_after(code: str) -> list[str]:
    r = subprocess.run([sys.executable, "-c", code + "\nimport sys, json\n"
                        f"print(json.dumps([m for m in {list(HEAVY)!r} if m in sys.modules]))"],
                       capture_output=True, text=True, timeout=60, check=True, cwd=REPO_ROOT)
    return list(json.loads(r.stdout.strip().splitlines()[-1]))


def test_version(tmp_path: Path) -> None:
    from lapctl.provenance import commit, version

    r = _lapctl("--version", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    line = r.stdout.strip()
    assert line.startswith(f"lapctl {version()} (")
    c = commit()
    assert (f"commit {c}" in line) if c else ("installed in" in line)


def test_command_modules_import_nothing_heavy() -> None:
    mods = "; ".join(f"import {m}" for m in COMMAND_MODULES)
    assert _imported_after(f"import lapctl.cli; {mods}") == []


def test_top_level_help_builds_no_command_arguments() -> None:
    code = ("import io, contextlib\nfrom lapctl.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    try:\n        main(['--help'])\n    except SystemExit:\n        pass\n")
    assert _imported_after(code) == []


def test_selected_command_is_the_first_word() -> None:
    assert selected_command(["--version"]) is None
    assert selected_command(["eval", "--scenario", "x"]) == "eval"
    assert selected_command(["-h"]) is None
    # The parser of one command has only that command's arguments.
    p = build_parser("ctl")
    sub = next(a for a in p._actions if a.dest == "command")
    assert [a.dest for a in sub.choices["ctl"]._actions if a.dest != "help"]  # type: ignore[attr-defined]
    assert [a.dest for a in sub.choices["eval"]._actions] == ["help"]  # type: ignore[attr-defined]


def _help(*cmd: str) -> str:
    r = _lapctl(*cmd, "--help")
    assert r.returncode == 0, r.stderr
    return " ".join(r.stdout.split())  # argparse wraps lines: compare on one line


@pytest.mark.parametrize("cmd", ["run", "sim", "calibrate"])
def test_log_level_lists_its_values_and_default(cmd: str) -> None:
    h = _help(cmd)
    assert "--log-level {DEBUG,INFO,WARNING,ERROR}" in h
    assert "(default: INFO)" in h


def test_log_level_refuses_an_unknown_value() -> None:
    r = _lapctl("run", "--log-level", "loud")
    assert r.returncode == 2 and "invalid choice: 'LOUD'" in r.stderr


def test_eval_help_shows_the_strategies_and_the_default() -> None:
    from lapctl.eval.runner import ALL_STRATEGIES, NO_CONTROLLER

    h = _help("eval")
    m = re.search(r"--strategies LIST (.*?) \(default: all\)", h)
    assert m, h
    listed = re.findall(r"[a-z_]+", m.group(1).split("comma list of:")[1])
    assert listed == [*ALL_STRATEGIES, NO_CONTROLLER]
    assert "--figure-format LIST" in h and "png, pdf, svg" in h
    assert "oracle (VisionSafe predicting with the simulator's TRUE residual" in h


def test_ctl_presets_are_the_daemon_s() -> None:
    from lapctl.commands import ctl, eval
    from lapctl.config.models import STRATEGIES
    from lapctl.eval.runner import ALL_STRATEGIES, EVAL_VARIANTS, NO_CONTROLLER

    assert ctl.PRESETS == STRATEGIES == eval.PRESETS
    assert set(ctl.EVAL_ONLY) == {*EVAL_VARIANTS, NO_CONTROLLER} == set(eval.EVAL_ONLY)
    assert (*eval.PRESETS, *EVAL_VARIANTS) == ALL_STRATEGIES


def _documented_codes(help_text: str) -> dict[int, str]:
    tail = help_text.split("exit codes:", 1)[1]
    return {int(n): text.strip() for n, text in re.findall(r"(\d+) ([^;]*)", tail)}


def test_status_exit_codes_are_those_documented() -> None:
    codes = _documented_codes(_help("status"))
    assert "no router reachable" in codes[2] and "no status" in codes[3]
    # Unreachable: 2, as documented.
    r = _lapctl("status", "--once", "--connect", endpoint(free_port()), "--timeout", "0.5")
    assert r.returncode == 2 and "no lapctl daemon reachable" in r.stderr


def test_status_exit_3_when_connected_without_a_status() -> None:
    from lapctl.config import load_config
    from tests.integration.netutil import router

    port = free_port()
    cfg = load_config(REPO_ROOT / "configs" / "sim.toml")
    r0 = router(cfg, port)  # a router, no daemon behind it
    try:
        r = _lapctl("status", "--once", "--connect", endpoint(port), "--timeout", "0.5")
    finally:
        r0.close()
    assert r.returncode == 3, r.stderr
    assert "but no status on" in r.stderr


def test_ctl_exit_codes_are_documented_and_oracle_is_refused_with_the_reason() -> None:
    codes = _documented_codes(_help("ctl"))
    assert set(codes) == {0, 1, 2, 3}
    ep = endpoint(free_port())  # nobody there: the refusal comes before any connection
    for name, why in (("oracle", "simulator's TRUE plant residual"),
                      ("no_controller", "still-camera baseline")):
        r = _lapctl("ctl", "strategy", name, "--connect", ep)
        assert r.returncode == 2, r.stderr
        assert f"lapctl ctl strategy {name}: refused: {name} is" in r.stderr
        assert why in r.stderr and "no lapctl daemon reachable" not in r.stderr
    assert "oracle" in _help("ctl")


def test_every_command_documents_its_exit_codes() -> None:
    import importlib

    for name in COMMAND_MODULES:
        mod = importlib.import_module(name)
        if mod.NAME == "certs":
            continue  # 0 or 2 (a LapctlError), like every command; nothing of its own
        assert "exit codes:" in (getattr(mod, "EPILOG", "") or ""), name


def test_wire_doc_names_the_config_the_example_daemon_needs() -> None:
    text = (REPO_ROOT / "docs" / "wire.md").read_text()
    last = " ".join(text.rstrip().split("\n\n")[-1].split())
    assert "lapctl ctl enable --config robot.toml" in last
    assert "lapctl run --config robot.toml" in last
    # Every plain `lapctl ctl enable` in the doc names its config (or is the command's synopsis).
    for m in re.finditer(r"`lapctl ctl enable( [^`]*)?`", text):
        assert "--config" in (m.group(1) or ""), m.group(0)


@pytest.mark.parametrize("cmd", [["ctl", "enable"], ["status", "--once"]])
def test_client_commands_load_no_controller_stack(cmd: list[str]) -> None:
    """What ctl and status import to their first connection attempt: the config, the wire
    codecs and Zenoh; not the controller, the safety filter, scipy, numba or matplotlib (the
    time itself: `lapctl bench --startup`)."""
    r = subprocess.run([sys.executable, "-X", "importtime", "-m", "lapctl", *cmd, "--connect",
                        endpoint(free_port())], capture_output=True, text=True, timeout=120,
                       cwd=REPO_ROOT, check=False)
    assert r.returncode == 2, r.stderr[-2000:]
    mods = {ln.split("|")[-1].strip() for ln in r.stderr.splitlines()
            if ln.startswith("import time:")}
    assert "lapctl.wire" in mods and "zenoh" in mods        # the parse worked
    for heavy in ("scipy", "numba", "matplotlib", "filterpy", "mcap", "lapctl.controller",
                  "lapctl.safety.filter", "lapctl.kinematics", "lapctl.daemon.node"):
        assert heavy not in mods, heavy
