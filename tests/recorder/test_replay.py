"""Replay: cut a recording into ticks, re-run the controller, find where the commands differ."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lapctl.config.models import LapctlConfig
from lapctl.recorder import RecordingInfo, read_recordings
from lapctl.recorder.replay import Replayer, ReplayReport, format_report, ticks

from .synthetic import ENABLE_AT, config, make_recording, one_blas_thread


def replay(cfg: LapctlConfig, files: list[Path], tol: float = 1e-6) -> ReplayReport:
    return Replayer(cfg, tolerance_rad_s=tol).run(ticks(read_recordings(files)))


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    return make_recording(config(), tmp_path_factory.mktemp("rec"), n_ticks=150)


def test_ticks_pair_commands_and_cycles_by_index() -> None:
    recs = [
        ("in/joint_state", 1, {"seq": 0}),
        ("out/joint_velocity", 1, {"cycle": 0, "qd": [0.0]}),
        ("cycle", 1, {"cycle": 0}),
        ("in/joint_state", 2, {"seq": 1}),
        ("state", 2, {"from": "idle", "to": "active"}),
        ("out/joint_velocity", 2, {"cycle": 1, "qd": [0.0]}),  # no cycle record: not stepped
        ("in/keypoints", 3, {"seq": 0}),
        ("cycle", 3, {"cycle": 2}),                         # no command: a cycle error
        ("recorder/stats", 3, {"dropped": 0}),
        ("in/joint_state", 4, {"seq": 3}),                  # trailing inputs
    ]
    got = list(ticks(recs))
    assert [(t.index, [e[0] for e in t.events], t.command is not None, t.cycle is not None)
            for t in got] == [
        (0, ["in/joint_state"], True, True),
        (1, ["in/joint_state", "state"], True, False),
        (2, ["in/keypoints"], False, True),
        (None, ["in/joint_state"], False, False),
    ]
    assert got[1].command_stamp_ns == 2
    # A message of another thread's channel (the live view) between a command and its cycle
    # does not split the tick.
    mixed = [recs[1], ("/lapctl/plots", 1, {"cycle": 0}), ("recorder/stats", 1, {}), recs[2]]
    one = list(ticks(mixed))
    assert len(one) == 1 and one[0].command is not None and one[0].cycle is not None


def test_replay_of_a_recording_gives_the_same_commands(recorded: list[Path]) -> None:
    msgs = list(read_recordings(recorded))
    moving = [m for ch, _, m in msgs if ch == "out/joint_velocity" and np.any(m["qd"])]
    assert len(moving) > 30  # the camera really moved: the comparison is not of zeros
    rep = replay(config(), recorded)
    assert (rep.ticks, rep.stepped, rep.not_stepped) == (150, 150, 0)
    assert (rep.inputs_fed, rep.inputs_refused) == (200, 0)  # 150 joint states + 50 frames
    assert rep.controller.compared == rep.command.compared == 150
    assert rep.controller.max_abs_rad_s == 0.0 and rep.command.max_abs_rad_s == 0.0
    assert rep.status_mismatches == 0 and not rep.diverged
    assert "same commands" in format_report(rep)


def test_a_changed_command_is_found_at_its_cycle(tmp_path: Path) -> None:
    def tamper(k: int, cmd: np.ndarray) -> np.ndarray:
        if k == 70:
            cmd[0] += 0.01
        return cmd

    files = make_recording(config(), tmp_path, n_ticks=100, recorded_command=tamper)
    rep = replay(config(), files)
    d = rep.command
    assert d.first_cycle == 70 and d.max_at_cycle == 70
    assert d.max_abs_rad_s == pytest.approx(0.01, abs=1e-9)
    assert d.first_recorded is not None and d.first_replayed is not None
    assert d.first_recorded[0] - d.first_replayed[0] == pytest.approx(0.01, abs=1e-9)
    # The controller outputs before the changed command are identical.
    assert rep.controller.first_cycle is None or rep.controller.first_cycle > 70
    assert rep.diverged
    text = format_report(rep)
    assert "first difference at cycle 70, t = 0.700 s" in text and "DIFFERENT" in text


def test_another_configuration_diverges_where_the_controller_acts(
    recorded: list[Path],
) -> None:
    msgs = list(read_recordings(recorded))
    first_ok = next(m["cycle"] for ch, _, m in msgs
                    if ch == "cycle" and m["status"] == "ok" and np.any(m["qd_ctrl"]))
    rep = replay(config(r_weight=1.0), recorded)  # the recording ran with r_weight 0.1
    assert rep.controller.first_cycle == first_ok
    assert rep.command.first_cycle is not None and rep.command.first_cycle >= first_ok
    assert rep.controller.max_abs_rad_s > 1e-4 and rep.diverged


def test_strategy_switch_and_reset_after_a_fault_are_replayed(tmp_path: Path) -> None:
    with one_blas_thread():
        files = make_recording(config(), tmp_path, n_ticks=120,
                               switch_at=(40, "classical"), fault_at=(60, 80))
        rep = replay(config(), files)
    assert rep.strategy_switches == 1 and rep.controller_resets == 1
    assert rep.controller.max_abs_rad_s == 0.0 and rep.command.max_abs_rad_s == 0.0
    # Without the reset the replayed controller keeps its old track: it differs.
    msgs = [r for r in read_recordings(files)
            if not (r[0] == "ctl" and r[2].get("cmd") == "reset")]
    rep2 = Replayer(config()).run(ticks(msgs))
    assert rep2.controller_resets == 0 and rep2.diverged


def test_enhanced_preset_with_the_gp_replays_identically(tmp_path: Path) -> None:
    cfg = config("visionsafe_enhanced")
    with one_blas_thread():
        files = make_recording(cfg, tmp_path, n_ticks=100)
        replayer = Replayer(cfg)
        rep = replayer.run(ticks(read_recordings(files)))
    assert replayer.ctrl.counters["gp_samples"] > 5  # the GP learned along the way
    assert rep.stepped == 100 and rep.controller.max_abs_rad_s == 0.0 and not rep.diverged


def test_a_cut_recording_replays_its_prefix(recorded: list[Path], tmp_path: Path) -> None:
    data = recorded[0].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    infos: list[RecordingInfo] = []
    rep = Replayer(config()).run(ticks(read_recordings([cut], infos)))
    assert not infos[0].complete and infos[0].error
    assert ENABLE_AT < rep.stepped < 150
    assert not rep.diverged and rep.command.compared == rep.stepped
