"""``lapctl calibrate trocar``: simulated noisy pivots in, a [robot.trocar] fragment out."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from lapctl.cli import main
from lapctl.config import LapctlConfig, RecorderConfig
from lapctl.config.load import config_from_dict, read_toml
from lapctl.kinematics.pivot import simulate_pivots
from lapctl.kinematics.rcm import RcmModel
from lapctl.recorder.recorder import Recorder


def _pivots(cfg: LapctlConfig, p_t: np.ndarray, noise_rad: float) -> np.ndarray:
    model = RcmModel.from_config(cfg).with_trocar(p_t)
    q = np.asarray(cfg.robot.q_home_rad, dtype=float)
    for _ in range(5):
        st = model.state(q)
        q = q - np.linalg.pinv(st.J_lateral) @ st.lateral_m
    rng = np.random.default_rng(4)
    Q = simulate_pivots(model, q, 200, rng)
    return Q + rng.normal(0.0, noise_rad, Q.shape)


def test_csv_pivots_give_a_fragment_that_loads(
    cfg: LapctlConfig, default_config_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    p_t = np.asarray(cfg.robot.trocar.p_in_base_m) + np.array([0.004, -0.003, 0.002])  # type: ignore[union-attr]
    Q = _pivots(cfg, p_t, 1e-4)
    csv = tmp_path / "pivots.csv"
    np.savetxt(csv, Q, delimiter=",", header=",".join(f"q{j}" for j in range(6)))
    out = tmp_path / "trocar.toml"
    rc = main(["calibrate", "trocar", "--config", str(default_config_path), "--joints", str(csv),
               "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "200 shaft lines" in text and "residual rms" in text and "smallest eigenvalue" in text
    frag = tomllib.loads(out.read_text())
    est = np.asarray(frag["robot"]["trocar"]["p_in_base_m"])
    assert np.linalg.norm(est - p_t) < 1e-4
    # The fragment merges into the config (what a user does with it) and the result validates.
    data = read_toml(default_config_path)
    data["robot"]["trocar"].update(frag["robot"]["trocar"])
    merged = config_from_dict(data)
    assert merged.robot.trocar is not None
    assert merged.robot.trocar.p_in_base_m == pytest.approx(list(est))


def test_recorded_joint_states_and_refusals(
    cfg: LapctlConfig, default_config_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    p_t = np.asarray(cfg.robot.trocar.p_in_base_m)  # type: ignore[union-attr]
    Q = _pivots(cfg, p_t, 5e-5)
    rec_dir = tmp_path / "rec"
    rec = Recorder(RecorderConfig(enabled=True, directory=rec_dir), metadata={}, fsync=False)
    for k, q in enumerate(Q):
        rec.record("in/joint_state", 1000 + k, {"v": 1, "seq": k, "q": list(q), "qd": [0.0] * 6})
    assert rec.close()
    out = tmp_path / "trocar.toml"
    args = ["calibrate", "trocar", "--config", str(default_config_path), "--out", str(out)]
    assert main([*args, "--joints", str(rec_dir)]) == 0
    est = np.asarray(tomllib.loads(out.read_text())["robot"]["trocar"]["p_in_base_m"])
    assert np.linalg.norm(est - p_t) < 1e-4
    capsys.readouterr()
    # The scope never pivoted (the arm held still): refused, with the reason, nothing written.
    still = tmp_path / "still.csv"
    np.savetxt(still, np.tile(cfg.robot.q_home_rad, (50, 1)), delimiter=",")
    out2 = tmp_path / "none.toml"
    assert main(["calibrate", "trocar", "--config", str(default_config_path), "--joints",
                 str(still), "--out", str(out2)]) == 2
    assert "too close to parallel" in capsys.readouterr().err
    assert not out2.exists()
    wrong = tmp_path / "wrong.csv"
    np.savetxt(wrong, np.zeros((5, 4)), delimiter=",")
    assert main([*args, "--joints", str(wrong)]) == 2
    assert "do not have 6 joints" in capsys.readouterr().err
    assert main(args) == 2
    assert "needs --joints" in capsys.readouterr().err
