"""``lapctl config check FILE`` as a real subprocess: exit codes, summary, problems with paths."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
SCRIPT = Path(sys.executable).parent / "lapctl"  # the console script of the installed project


def _check(path: Path | str, cwd: Path = REPO_ROOT,
           script: bool = False) -> subprocess.CompletedProcess[str]:
    cmd = [str(SCRIPT)] if script else [sys.executable, "-m", "lapctl"]
    return subprocess.run(
        [*cmd, "config", "check", str(path)],
        cwd=cwd, capture_output=True, text=True, timeout=60, check=False,
    )


def _sub(text: str, pattern: str, repl: str) -> str:
    """Replace exactly one line matching ``pattern`` (anchored, multiline)."""
    out, n = re.subn(pattern, repl, text, count=0, flags=re.MULTILINE)
    assert n == 1, f"{pattern!r} matched {n} times"
    return out


@pytest.mark.parametrize("script", [False, True], ids=["python-m", "console-script"])
def test_default_config_passes_and_prints_summary(script: bool) -> None:
    if script and not SCRIPT.exists():
        pytest.skip(f"project not installed as a console script in {SCRIPT.parent}")
    r = _check("configs/default.toml", script=script)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == "configs/default.toml: OK"
    assert lines[1] == ("robot      lap0: 6 joints, standard DH, qd_max 0.30-0.40 rad/s, "
                        "margin 0.05 rad")
    assert "camera     1280x1024 px, f 1050/1050 px, working depth 80 mm, 30 Hz" in lines
    assert "fov        centre (640, 512) px, radius 420 px, comfort 250 px" in lines
    assert any(line.startswith("controller visionsafe_enhanced via daqp: Np 10, Nc 5, dt 10.0 ms")
               for line in lines)
    assert any(line.startswith("watchdog   keypoints 150 ms, joints 30/500 ms") for line in lines)
    assert "adapter    sim" in lines
    assert len(lines) <= 25  # one screen
    assert r.stderr == ""


def test_broken_copy_fails_with_every_problem_and_its_path(tmp_path: Path) -> None:
    text = (REPO_ROOT / "configs" / "default.toml").read_text()
    text = _sub(text, r"^frame_rate_hz = 30\.0$", "frame_rte_hz = 30.0")  # typo key
    text = _sub(text, r"^qd_max_rad_s = .*$", "qd_max_rad_s = [0.3, 0.3, -0.3, 0.4, 0.4, 0.4]")
    text = _sub(text, r"^keypoint_timeout_s = .*$", "")  # missing watchdog key
    broken = tmp_path / "broken.toml"
    broken.write_text(text)
    r = _check(broken, script=SCRIPT.exists())
    assert r.returncode == 2
    assert r.stdout == ""
    lines = r.stderr.splitlines()
    assert lines[0] == f"{broken}: 3 problem(s)"
    assert "  camera.frame_rte_hz: unknown key (typo?)" in lines
    assert "  robot.qd_max_rad_s[2]: Input should be greater than 0" in lines
    assert ("  watchdog.keypoint_timeout_s: required key is missing (safety limits have no "
            "defaults)") in lines
    assert len(lines) == 4


def test_missing_and_malformed_files_exit_2(tmp_path: Path) -> None:
    r = _check(tmp_path / "nope.toml")
    assert r.returncode == 2
    assert "cannot read config file" in r.stderr
    assert "Traceback" not in r.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text("[fov\nradius_px = 1\n")
    r = _check(bad)
    assert r.returncode == 2
    assert f"{bad}: not valid TOML" in r.stderr
    assert "Traceback" not in r.stderr


def test_extending_file_checked_from_another_directory(tmp_path: Path) -> None:
    site = tmp_path / "site.toml"
    site.write_text(f'extends = "{REPO_ROOT / "configs" / "default.toml"}"\n'
                    '[controller]\nstrategy = "classical"\nsolver = "piqp"\n')
    r = _check(site.name, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert any(line.startswith("controller classical via piqp:") for line in r.stdout.splitlines())


# --------------------------------------------------------------------------- what `run` checks
# (issue 11: config check passed configs that `run` then refused; absurd values passed both)


def _site(tmp_path: Path, body: str) -> Path:
    site = tmp_path / "site.toml"
    site.write_text(f'extends = "{REPO_ROOT / "configs" / "default.toml"}"\n' + body)
    return site


#: The wall-force trocar adaptation of configs/robots/ur5e-scope-ft.toml.
ADAPT = ('[robot.trocar.adapt]\nwall_stiffness_n_per_m = 500.0\ntime_constant_s = 0.1\n'
         'max_offset_m = 0.02\nmax_rate_m_s = 0.01\nmax_model_error_m = 0.001\n')


@pytest.mark.parametrize(("body", "expected"), [
    # The trocar adaptation needs a wrench source and a freshness limit (issue 15).
    (ADAPT, "  robot.trocar.adapt.wrench_timeout_s: required key is missing"),
    ('[adapter]\nname = "toumai"\n' + ADAPT + 'wrench_timeout_s = 0.05\n',
     "  robot.trocar.adapt: the Toumai camera arm has a mechanical remote centre of motion"),
    ('[adapter.options]\nnominal = true\n' + ADAPT + 'wrench_timeout_s = 0.05\n',
     "  robot.trocar.adapt: adapter.options.nominal switches every disturbance off: the "
     "simulated F/T sensor reads nothing"),
    ('[robot]\nrcm = "mechanical"\n' + ADAPT + 'wrench_timeout_s = 0.05\n',
     '  robot: Value error, robot.trocar.adapt given but rcm = "mechanical"'),
    ('[adapter]\nname = "sim"\n[adapter.options]\nscenarioo = "paper-sim"\n',
     "  adapter.options.scenarioo: unknown key (typo?)"),
    ('[adapter]\nname = "nosuch"\n', "  adapter.name: unknown adapter 'nosuch'"),
    ('[sim]\nscenario = "no-such-scenario"\n', "  sim.scenario: "),
    ('[zenoh.tls]\nca_path = "ca.crt"\ncert_path = "c.crt"\nkey_path = "c.key"\n',
     "  zenoh.tls.cert_path: "),
    ('[watchdog]\ncommand_valid_for_s = 1e9\n',
     "  watchdog.command_valid_for_s: Input should be less than or equal to 0.2"),
    ('[watchdog]\njoint_state_fault_s = 1e9\n',
     "  watchdog.joint_state_fault_s: Input should be less than or equal to 2"),
    ('[robot]\nqd_max_rad_s = [1e6, 0.3, 0.3, 0.4, 0.4, 0.4]\n',
     "  robot.qd_max_rad_s[0]: Input should be less than or equal to 6.28"),
    # Within the absolute ceiling, beyond what the sim adapter's arm declares.
    ('[robot]\nqd_max_rad_s = [3.0, 0.3, 0.3, 0.4, 0.4, 0.4]\n',
     "  robot.qd_max_rad_s[0]: 3 exceeds 1, the limit of the generic arm of adapter sim"),
    ('[adapter]\nname = "zenoh"\n[adapter.options]\narm_qdd_max_rad_s2 = [1, 1, 1, 1, 1, 1]\n',
     "  robot.qdd_max_rad_s2[0]: 2 exceeds 1, the limit of the arm (adapter.options.arm_*)"),
])
def test_check_refuses_what_run_refuses(tmp_path: Path, body: str, expected: str) -> None:
    r = _check(_site(tmp_path, body))
    assert r.returncode == 2, r.stdout
    assert r.stdout == ""
    assert any(line.startswith(expected) for line in r.stderr.splitlines()), r.stderr
    assert "Traceback" not in r.stderr


#: A filled-in calibration table (a real adapter needs one, lapctl.config.calibration).
CALIBRATED = ('[robot.calibration]\ndate = 2025-03-14\ngeometry = "factory DH"\n'
              'camera = "checkerboard, 25 views"\ntrocar = "lapctl calibrate trocar"\n')


def test_check_passes_the_adaptation_with_a_wrench_source(tmp_path: Path) -> None:
    for adapter in ("sim", "zenoh"):
        r = _check(_site(tmp_path, f'[adapter]\nname = "{adapter}"\n' + CALIBRATED + ADAPT
                         + 'wrench_timeout_s = 0.05\n'))
        assert r.returncode == 0, (adapter, r.stderr)


def test_run_with_a_bad_scenario_creates_nothing(tmp_path: Path) -> None:
    rec = tmp_path / "rec"
    site = _site(tmp_path, f'[recorder]\nenabled = true\ndirectory = "{rec}"\n'
                 '[sim]\nscenario = "no-such-scenario"\n')
    r = subprocess.run([sys.executable, "-m", "lapctl", "run", "--config", str(site),
                        "--duration", "1", "--quiet"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 2, r.stderr
    assert "sim.scenario" in r.stderr and "Traceback" not in r.stderr
    assert not rec.exists()  # no recording, no audit file
    assert sorted(p.name for p in tmp_path.iterdir()) == ["site.toml"]


def test_config_init_writes_a_complete_real_robot_config(tmp_path: Path) -> None:
    from lapctl.cli import main
    from lapctl.config import load_config

    target = tmp_path / "site" / "lapctl.toml"
    assert main(["config", "init", str(target)]) == 0
    text = target.read_text()
    assert "extends" not in text.split("[robot]")[1]  # complete on its own
    assert "Before the first run, replace the values of YOUR robot" in text
    assert "[robot.calibration]" in text
    cfg = load_config(target)
    default = load_config(REPO_ROOT / "configs" / "default.toml")
    assert cfg.adapter is not None and cfg.adapter.name == "zenoh"
    assert cfg.adapter.options == {"robot_node": "robot", "require_robot_alive": True}
    assert cfg.recorder.enabled
    assert cfg.robot.calibration is not None and not cfg.robot.calibration.simulated
    assert cfg.robot.model_copy(update={"calibration": None}) == default.robot
    assert cfg.watchdog == default.watchdog
    assert cfg.controller == default.controller
    # Never overwrites silently.
    assert main(["config", "init", str(target)]) == 2
    assert main(["config", "init", str(target), "--force"]) == 0
