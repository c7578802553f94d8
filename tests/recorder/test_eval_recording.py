"""Issue 26: ``lapctl eval --record`` writes recordings ``lapctl replay`` re-runs exactly, and a
replay says what it did: a recording without what it needs is refused with the reason (exit 2),
and zero cycles compared is never "the same".

The eval and the replays run as real subprocesses; paper-sim's instrument leaves the comfort
disk after about 3 s, so a 5 s run has active cycles with non-zero commands to compare.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lapctl.config import load_config
from lapctl.config.models import RecorderConfig
from lapctl.recorder import ChannelSpec, Recorder, read_metadata, read_recording
from lapctl.recorder.replay import ReplayReport, format_report

REPO_ROOT = Path(__file__).resolve().parents[2]


def _lapctl(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "lapctl", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600, check=False)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("evalrec")
    r = _lapctl("eval", "--scenario", "paper-sim", "--strategies",
                "visionsafe_enhanced,oracle,no_controller", "--seeds", "1", "--duration", "5",
                "--record", "--no-plots", "--jobs", "1", "--out", "out", cwd=d)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "lapctl replay FILE re-runs one" in r.stdout
    return d / "out" / "recordings"


def _replay(path: Path, *extra: str) -> tuple[int, dict[str, object], str]:
    r = _lapctl("replay", str(path), "--json", *extra, cwd=path.parent)
    return r.returncode, json.loads(r.stdout) if r.stdout.strip() else {}, r.stderr


@pytest.mark.parametrize("run", ["visionsafe_enhanced-seed0", "visionsafe_enhanced-seed0-nominal",
                                 "no_controller-seed0"])
def test_eval_recordings_replay_exactly(recordings: Path, run: str) -> None:
    path = recordings / f"{run}.mcap"
    code, rep, err = _replay(path)
    assert code == 0, err
    assert rep["outcome"] == "same" and rep["diverged"] is False
    assert rep["ticks"] == rep["stepped"] == 500               # 5 s at 100 Hz, every tick
    for part in ("controller", "command"):
        d = rep[part]
        assert isinstance(d, dict)
        assert d["compared"] == 500 and d["max_abs_rad_s"] == 0.0, d
    assert rep["inputs_refused"] == 0
    # Not a comparison of zeros: the recorded commands move the arm (except the baseline's).
    qd = np.array([m["qd"] for ch, _, m in read_recording(path, channels=["out/joint_velocity"])])
    assert qd.shape == (500, 6)
    if run.startswith("no_controller"):
        assert np.all(qd == 0.0)
    else:
        assert np.max(np.abs(qd)) > 1e-3


def test_eval_recordings_carry_provenance(recordings: Path) -> None:
    meta = read_metadata(recordings / "visionsafe_enhanced-seed0.mcap")["lapctl"]
    assert meta["source"] == "lapctl eval --record"
    assert meta["eval_strategy"] == "visionsafe_enhanced" and meta["replayable"] == "yes"
    assert meta["lapctl_version"] and len(meta["config_sha256"]) == 64
    assert meta["command"].startswith("lapctl eval --scenario paper-sim")
    assert json.loads(meta["config_json"])["controller"]["strategy"] == "visionsafe_enhanced"


def test_another_config_differs_and_says_where(recordings: Path, tmp_path: Path) -> None:
    path = recordings / "visionsafe_enhanced-seed0.mcap"
    cfg = tmp_path / "other.toml"
    cfg.write_text('extends = "lapctl:default.toml"\n[controller]\nr_weight = 5.0\n'
                   "max_solve_time_s = 1.0\n")
    r = _lapctl("replay", str(path), "--config", str(cfg), cwd=tmp_path)
    assert r.returncode == 1, r.stderr
    assert "result     DIFFERENT" in r.stdout and "first difference at cycle" in r.stdout
    # A packaged config by name (issue 26, lapctl:NAME everywhere).
    r = _lapctl("replay", str(path), "--config", "lapctl:default.toml", cwd=tmp_path)
    assert r.returncode in (0, 1), r.stderr
    assert "config lapctl:default.toml" in r.stdout


def test_the_oracle_is_refused_with_the_reason(recordings: Path) -> None:
    code, rep, err = _replay(recordings / "oracle-seed0.mcap")
    assert code == 2
    assert rep["outcome"] == "refused"
    assert "cannot be re-run: the oracle's prediction uses the simulator's true plant residual" \
        in err


def test_a_recording_without_tick_records_is_refused(tmp_path: Path) -> None:
    # What `lapctl eval --record` wrote before issue 26: the view's channels only.
    cfg = load_config(REPO_ROOT / "configs" / "default.toml")
    rec = Recorder(RecorderConfig(enabled=True, directory=tmp_path),
                   metadata={"config_json": cfg.model_dump_json()}, fsync=False)
    rec.add_channel(ChannelSpec("/view/scene", "foxglove.SceneUpdate", "protobuf", b"",
                                "protobuf"))
    for k in range(20):
        rec.record("/view/scene", k * 10_000_000, b"\x00\x01")
    assert rec.close()
    code, rep, err = _replay(tmp_path)
    assert rep["outcome"] == "refused"
    assert code == 2
    assert ("no 'cycle' records of the daemon's ticks (JSON channels found: recorder/stats (1))"
            in err), err
    assert "same" not in err


def test_zero_compared_is_never_the_same(tmp_path: Path) -> None:
    cfg = load_config(REPO_ROOT / "configs" / "default.toml")
    rec = Recorder(RecorderConfig(enabled=True, directory=tmp_path),
                   metadata={"config_json": cfg.model_dump_json()}, fsync=False)
    for k in range(10):  # joint states and cycles, but no cycle the controller was stepped in
        rec.record("in/joint_state", k, {"v": 1, "seq": k, "stamp_ns": k, "q": [0.0] * 6,
                                         "qd": [0.0] * 6})
        rec.record("cycle", k, {"cycle": k})
    assert rec.close()
    r = _lapctl("replay", str(tmp_path), cwd=tmp_path)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "result     NOTHING COMPARED" in r.stdout and "same commands" not in r.stdout
    assert "nothing compared in 10 ticks" in r.stderr


def test_report_outcomes() -> None:
    rep = ReplayReport(ticks=3)
    assert rep.compared == 0 and rep.outcome == "nothing_compared" and not rep.diverged
    assert "NOTHING COMPARED: 3 ticks" in format_report(rep)
    rep.command.add(0, 0, [0.0], np.zeros(1))
    assert rep.outcome == "same" and "same commands (1 comparisons)" in format_report(rep)
    rep.command.add(1, 1, [1.0], np.zeros(1))
    assert rep.outcome == "different" and rep.as_dict()["outcome"] == "different"


def test_the_daemon_s_recordings_carry_provenance_too() -> None:
    from lapctl.provenance import commit, config_digest, set_command, version
    from lapctl.recorder import recording_metadata

    cfg = load_config(REPO_ROOT / "configs" / "sim.toml")
    set_command(["run", "--config", "lapctl:sim.toml"])
    meta = recording_metadata(cfg)
    assert meta["lapctl_version"] == version() and meta["commit"] == (commit() or "")
    assert meta["config_sha256"] == config_digest(cfg)
    assert meta["command"] == "lapctl run --config lapctl:sim.toml"
    # The digest names the configuration: another value, another digest.
    other = cfg.model_copy(update={"controller": cfg.controller.model_copy(
        update={"r_weight": 0.2})})
    assert config_digest(other) != meta["config_sha256"]
