"""Scenario models and loader: names, paths, strictness, path resolution."""

from __future__ import annotations

from pathlib import Path

import pytest

from lapctl.exceptions import ConfigError
from lapctl.resources import configs_dir
from lapctl.sim.scenario import (
    ENDOVIS_ENV,
    CsvInstrument,
    EndoVisInstrument,
    Scenario,
    ScriptedInstrument,
    available_scenarios,
    find_scenario,
    load_scenario,
    load_scenario_config,
    scenario_with,
)
from tests.sim.helpers import REPO_ROOT, SCENARIO_DIR, make_scenario

BUNDLED = ["paper-sim", "paper-experiment", "endovis-replay", "csv-replay"]


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_scenarios_load_by_name(name: str) -> None:
    scn = load_scenario(name)
    assert scn.name == name
    assert scn.config == (REPO_ROOT / "configs" / "default.toml").resolve()
    assert scn.source_dir == SCENARIO_DIR.resolve()
    cfg = load_scenario_config(scn)
    assert cfg.estimator.tracked == scn.tracked.mode
    assert cfg.estimator.tip_id == scn.tracked.tip_id


def test_available_lists_bundled() -> None:
    assert set(BUNDLED) <= set(available_scenarios())


def test_name_found_from_another_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert find_scenario("paper-sim") == SCENARIO_DIR / "paper-sim.toml"


def test_name_in_current_directory_wins(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    d = tmp_path / "configs" / "scenarios"
    d.mkdir(parents=True)
    (d / "paper-sim.toml").write_text((SCENARIO_DIR / "paper-sim.toml").read_text())
    monkeypatch.chdir(tmp_path)
    assert find_scenario("paper-sim").resolve() == (d / "paper-sim.toml").resolve()


def test_explicit_path_and_relative_config(tmp_path: Path) -> None:
    f = tmp_path / "mine.toml"
    f.write_text(
        f'config = "{REPO_ROOT / "configs" / "default.toml"}"\nduration_s = 1.0\n'
        '[[instruments]]\nkind = "csv"\nid = "tool1"\npath = "tips.csv"\n'
    )
    scn = load_scenario(f)
    assert scn.name == "mine"
    inst = scn.instruments[0]
    assert isinstance(inst, CsvInstrument)
    assert inst.path == (tmp_path / "tips.csv").resolve()


def test_unknown_name_lists_available() -> None:
    with pytest.raises(ConfigError, match=r"available: .*paper-sim"):
        load_scenario("no-such-scenario")


def test_missing_file_path() -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_scenario("/nonexistent/dir/x.toml")


def test_unknown_key_reported_with_toml_path(tmp_path: Path) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(
        '[[instruments]]\nkind = "scripted"\nid = "tool1"\nspeed_m_s = 0.01\n'
        "waypoints = [{ p_m = [0.0, 0.0, 0.08] }]\n"
        "[disturbances.friction]\ncoulomb = 0.1\n"
    )
    with pytest.raises(ConfigError) as e:
        load_scenario(f)
    assert "disturbances.friction.coulomb" in str(e.value)
    assert "unknown key" in str(e.value)


def test_source_dir_is_not_a_file_key(tmp_path: Path) -> None:
    f = tmp_path / "bad.toml"
    f.write_text('source_dir = "/"\n')
    with pytest.raises(ConfigError, match="source_dir"):
        load_scenario(f)


def test_waypoint_target_must_exist() -> None:
    with pytest.raises(ValueError, match="target 'L9'"):
        make_scenario(
            instruments=[
                {
                    "kind": "scripted",
                    "id": "tool1",
                    "speed_m_s": 0.01,
                    "waypoints": [{"p_m": [0, 0, 0.08], "target": "L9"}],
                }
            ]
        )


def test_tracked_tip_must_be_an_instrument() -> None:
    with pytest.raises(ValueError, match=r"tracked\.tip_id 'tool7'"):
        make_scenario(tracked={"mode": "tip", "tip_id": "tool7"})


def test_endovis_path_defaults_to_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    f = tmp_path / "ev.toml"
    f.write_text('[[instruments]]\nkind = "endovis"\nid = "tool1"\n')
    monkeypatch.setenv(ENDOVIS_ENV, str(tmp_path / "elsewhere"))
    inst = load_scenario(f).instruments[0]
    assert isinstance(inst, EndoVisInstrument)
    assert inst.data_path == tmp_path / "elsewhere"
    monkeypatch.delenv(ENDOVIS_ENV)
    inst = load_scenario(f).instruments[0]
    assert isinstance(inst, EndoVisInstrument)
    assert inst.data_path == configs_dir() / "scenarios" / "data" / "endovis15-pose"
    assert (inst.data_path / "train4.csv").is_file()


def test_endovis_relative_data_path(tmp_path: Path) -> None:
    f = tmp_path / "ev.toml"
    f.write_text('[[instruments]]\nkind = "endovis"\nid = "tool1"\ndata_path = "data/ev"\n')
    inst = load_scenario(f).instruments[0]
    assert isinstance(inst, EndoVisInstrument)
    assert inst.data_path == (tmp_path / "data" / "ev").resolve()


def test_scenario_with_duration_keeps_resolved_paths() -> None:
    scn = load_scenario("csv-replay")
    short = scenario_with(scn, duration_s=1.5)
    assert short.duration_s == 1.5
    assert short.instruments == scn.instruments
    with pytest.raises(ConfigError, match="duration_s"):
        scenario_with(scn, duration_s=-1.0)


def test_models_are_frozen() -> None:
    scn = make_scenario()
    with pytest.raises(ValueError):
        scn.duration_s = 3.0  # type: ignore[misc]
    assert isinstance(scn.instruments[0], ScriptedInstrument)
    assert isinstance(scn, Scenario)


def test_held_out_scenarios_use_motion_no_other_scenario_uses() -> None:
    """Issue 27: the held-out real-motion scenarios load, say so, and replay recorded tracks
    (file, tool) that no tuned scenario replays."""
    names = available_scenarios()
    held = [n for n in names if n.startswith("heldout-")]
    assert len(held) >= 4

    def tracks(name: str) -> set[tuple[str, str]]:
        scn = load_scenario(name)
        out = set()
        for inst in scn.instruments:
            if isinstance(inst, EndoVisInstrument):
                assert inst.data_path is not None
                f = inst.data_path if inst.data_path.is_file() else (
                    inst.data_path / f"train{inst.sequence}.csv")
                out.add((f.resolve().name, inst.tool))
        return out

    tuned: set[tuple[str, str]] = set()
    for n in names:
        if not n.startswith("heldout-"):
            assert not load_scenario(n).held_out, n
            tuned |= tracks(n)
    for n in held:
        assert load_scenario(n).held_out, n
        mine = tracks(n)
        assert mine and not (mine & tuned), (n, mine & tuned)
