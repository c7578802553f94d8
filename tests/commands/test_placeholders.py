"""Issue 26: a real robot's config cannot run with placeholders.

``lapctl config init`` writes a ``[robot.calibration]`` of ``REPLACE: ...`` placeholders;
``config check``, ``run`` and ``calibrate gp`` refuse the file (exit 2) with the TOML path of
each, until they are replaced. The simulator's configs are exempt; the shipped configs either
pass (sim adapter), say ``simulated = true`` (sim-node), or refuse as shipped (deploy example).
Real subprocesses for the commands.
"""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from lapctl.config import load_config

REPO_ROOT = Path(__file__).resolve().parents[2]
PATHS = ("robot.calibration.date", "robot.calibration.geometry", "robot.calibration.camera",
         "robot.calibration.trocar")


def _lapctl(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "lapctl", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120, check=False)


def _fill(text: str, date: str = "2025-03-14") -> str:
    """The init'd file with its placeholders replaced as a user would."""
    text = re.sub(r'^date = "REPLACE:.*$', f"date = {date}", text, count=1, flags=re.M)
    for key, how in (("geometry", "UR5e factory DH, serial 123"),
                     ("camera", "checkerboard 25 views, 0.3 px; Tsai-Lenz hand-eye"),
                     ("trocar", "lapctl calibrate trocar, 40 pivots, 0.4 mm")):
        text, n = re.subn(rf'^{key} = "REPLACE:.*$', f'{key} = "{how}"', text, count=1,
                          flags=re.M)
        assert n == 1, key
    return text


@pytest.fixture
def init_file(tmp_path: Path) -> Path:
    r = _lapctl("config", "init", "robot.toml", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "REPLACE placeholders" in r.stdout
    return tmp_path / "robot.toml"


def _problem_lines(stderr: str) -> dict[str, str]:
    return {ln.strip().split(":", 1)[0]: ln.strip().split(":", 1)[1]
            for ln in stderr.splitlines() if ln.startswith("  ")}


def test_init_then_check_refuses_every_placeholder_with_its_path(init_file: Path) -> None:
    r = _lapctl("config", "check", init_file.name, cwd=init_file.parent)
    assert r.returncode == 2, r.stdout
    assert r.stdout == ""
    probs = _problem_lines(r.stderr)
    assert set(probs) == set(PATHS), r.stderr
    for p in PATHS:
        assert "placeholder" in probs[p], probs[p]
    assert "camera_in_flange" in probs["robot.calibration.camera"]
    assert "robot.dh_*" in probs["robot.calibration.geometry"]
    assert "Traceback" not in r.stderr


def test_run_refuses_the_same_and_creates_nothing(init_file: Path) -> None:
    before = sorted(p.name for p in init_file.parent.iterdir())
    r = _lapctl("run", "--config", init_file.name, "--duration", "1", "--quiet",
                cwd=init_file.parent)
    assert r.returncode == 2, r.stderr
    probs = _problem_lines(r.stderr)
    assert set(PATHS) <= set(probs), r.stderr
    assert sorted(p.name for p in init_file.parent.iterdir()) == before  # no recordings dir


def test_calibrate_gp_which_moves_the_arm_refuses_them_too(init_file: Path) -> None:
    r = _lapctl("calibrate", "--config", init_file.name, "--out", "gp.npz",
                cwd=init_file.parent)
    assert r.returncode == 2, r.stderr
    assert set(PATHS) <= set(_problem_lines(r.stderr)), r.stderr
    assert not (init_file.parent / "gp.npz").exists()


def test_replaced_placeholders_pass_with_the_example_values_warned(init_file: Path) -> None:
    init_file.write_text(_fill(init_file.read_text()))
    r = _lapctl("config", "check", init_file.name, cwd=init_file.parent)
    # Its certificates and endpoints are loopback; the adapter is zenoh: only the calibration
    # stood in the way.
    assert r.returncode == 0, r.stderr
    assert f"{init_file.name}: OK" in r.stdout
    assert "robot.trocar.p_in_base_m is the packaged example's value" in r.stderr
    assert "camera.camera_in_flange_xyz_m is the packaged example's value" in r.stderr


@pytest.mark.parametrize(("date", "expected"), [
    ("2999-01-01", "2999-01-01 is in the future"),
    ('"last week"', "'last week' is not a date"),
    ('"TODO"', "still the template's placeholder"),
])
def test_a_bad_date_is_refused(init_file: Path, date: str, expected: str) -> None:
    init_file.write_text(_fill(init_file.read_text(), date=date))
    r = _lapctl("config", "check", init_file.name, cwd=init_file.parent)
    assert r.returncode == 2
    probs = _problem_lines(r.stderr)
    assert list(probs) == ["robot.calibration.date"], r.stderr
    assert probs["robot.calibration.date"].startswith(" " + expected), r.stderr


def _site(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "site.toml"
    p.write_text('extends = "lapctl:default.toml"\n' + body)
    return p


def test_sim_is_exempt_a_real_adapter_needs_the_table(tmp_path: Path) -> None:
    assert _lapctl("config", "check", str(_site(tmp_path, "")), cwd=tmp_path).returncode == 0
    for adapter in ("zenoh", "toumai"):
        r = _lapctl("config", "check", str(_site(tmp_path, f'[adapter]\nname = "{adapter}"\n')),
                    cwd=tmp_path)
        assert r.returncode == 2
        msg = _problem_lines(r.stderr)["robot.calibration"]
        assert f"required with the '{adapter}' adapter" in msg and "simulated = true" in msg


def test_simulated_is_accepted_with_a_warning_but_not_with_a_measurement(tmp_path: Path) -> None:
    body = '[adapter]\nname = "zenoh"\n[robot.calibration]\nsimulated = true\n'
    r = _lapctl("config", "check", str(_site(tmp_path, body)), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "robot.calibration.simulated = true" in r.stderr and "never a real arm" in r.stderr
    r = _lapctl("config", "check", str(_site(tmp_path, body + 'camera = "checkerboard"\n')),
                cwd=tmp_path)
    assert r.returncode == 2
    assert "say one or the other" in _problem_lines(r.stderr)["robot.calibration.simulated"]


def _shipped() -> list[Path]:
    out = sorted((REPO_ROOT / "configs").glob("*.toml"))
    out += sorted((REPO_ROOT / "configs" / "robots").glob("*.toml"))
    return out + sorted((REPO_ROOT / "deploy").glob("*.toml"))


@pytest.mark.parametrize("path", _shipped(), ids=lambda p: str(p.relative_to(REPO_ROOT)))
def test_every_shipped_config_is_sim_marked_or_refused_as_shipped(path: Path) -> None:
    from lapctl.config.calibration import check_calibration

    cfg = load_config(path)
    problems: list[tuple[str, str]] = []
    warnings: list[str] = []
    check_calibration(cfg, problems, warnings)
    name = cfg.adapter.name if cfg.adapter else None
    cal = cfg.robot.calibration
    if name in (None, "sim"):
        assert problems == [] and warnings == []        # the simulator's own model: exempt
    elif cal is not None and cal.simulated:
        assert problems == [] and any("simulated" in w for w in warnings)   # sim-node
    else:
        # A real robot's example (deploy/lapctl.toml, its console): placeholders, refused
        # until the site replaces them.
        assert {p for p, _ in problems} == set(PATHS), problems
        raw = tomllib.loads(path.read_text())
        top = raw.get("robot", {}).get("calibration") or tomllib.loads(
            (path.parent / raw["extends"]).read_text())["robot"]["calibration"]
        assert all(str(v).startswith("REPLACE:") for v in top.values())
