"""``lapctl.config.calibration``: the [robot.calibration] check, entry by entry."""

from __future__ import annotations

import datetime

import pytest

from lapctl.config import LapctlConfig, load_config
from lapctl.config.calibration import PLACEHOLDER, check_calibration, is_placeholder
from lapctl.config.load import config_from_dict, read_toml
from tests.conftest import REPO_ROOT

TODAY = datetime.date(2025, 6, 1)


def _cfg(adapter: str, calibration: dict[str, object] | None,
         trocar: bool = True) -> LapctlConfig:
    data = read_toml(REPO_ROOT / "configs" / "default.toml")
    data["adapter"] = {"name": adapter}
    if calibration is not None:
        data["robot"]["calibration"] = calibration
    if not trocar:
        data["robot"]["rcm"] = "none"
        data["robot"].pop("trocar")
    return config_from_dict(data)


def _check(cfg: LapctlConfig) -> tuple[dict[str, str], list[str]]:
    problems: list[tuple[str, str]] = []
    warnings: list[str] = []
    check_calibration(cfg, problems, warnings, today=TODAY)
    return dict(problems), warnings


FULL = {"date": datetime.date(2025, 3, 14), "geometry": "factory DH",
        "camera": "checkerboard", "trocar": "pivots"}


@pytest.mark.parametrize("text", [f"{PLACEHOLDER} how", "replace: later", "", "  ", "TODO",
                                  "tbd", "?", "n/a"])
def test_placeholders_and_empty_words(text: str) -> None:
    assert is_placeholder(text)


@pytest.mark.parametrize("text", ["checkerboard, 25 views", "factory DH of serial 42",
                                  "replaced the lens, recalibrated"])
def test_real_descriptions_are_not_placeholders(text: str) -> None:
    assert not is_placeholder(text)


def test_sim_and_no_adapter_are_exempt() -> None:
    assert _check(_cfg("sim", None)) == ({}, [])
    data = read_toml(REPO_ROOT / "configs" / "default.toml")
    data.pop("adapter")
    assert _check(config_from_dict(data)) == ({}, [])


def test_a_complete_table_passes_and_the_example_values_are_warned() -> None:
    probs, warns = _check(_cfg("zenoh", FULL))
    assert probs == {}
    assert len(warns) == 2 and "p_in_base_m" in warns[0] and "camera_in_flange" in warns[1]


def test_each_missing_entry_is_named() -> None:
    for key in FULL:
        probs, _ = _check(_cfg("toumai", {k: v for k, v in FULL.items() if k != key}))
        assert list(probs) == [f"robot.calibration.{key}"], probs
        assert "required" in probs[f"robot.calibration.{key}"]


def test_trocar_is_needed_only_with_a_trocar() -> None:
    probs, _ = _check(_cfg("zenoh", {k: v for k, v in FULL.items() if k != "trocar"},
                           trocar=False))
    assert probs == {}


def test_date_as_text_or_date() -> None:
    assert _check(_cfg("zenoh", {**FULL, "date": "2025-03-14"}))[0] == {}
    assert _check(_cfg("zenoh", {**FULL, "date": "2025-06-02"}))[0] == {
        "robot.calibration.date": "2025-06-02 is in the future"}
    assert "not a date" in _check(_cfg("zenoh", {**FULL, "date": "March"}))[0][
        "robot.calibration.date"]


def test_the_init_template_parses_and_is_refused_entry_by_entry(tmp_path: object) -> None:
    from lapctl.commands.config import init_text

    path = tmp_path / "robot.toml"  # type: ignore[operator]
    path.write_text(init_text())
    probs, _ = _check(load_config(path))
    assert set(probs) == {f"robot.calibration.{k}" for k in FULL}
    assert all("placeholder" in m for m in probs.values())
