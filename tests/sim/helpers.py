"""Small scenarios built in code for the simulator tests."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from lapctl.sim.scenario import Scenario

REPO_ROOT = Path(__file__).resolve().parents[2]
SCENARIO_DIR = REPO_ROOT / "configs" / "scenarios"

DISTURBANCE_NAMES = (
    "dh_perturbation",
    "friction",
    "cable_elasticity",
    "payload",
    "process_noise",
    "image_noise",
    "latency",
    "dropouts",
    "body_wall",
)
ALL_OFF: dict[str, Any] = {name: {"enabled": False} for name in DISTURBANCE_NAMES}


def still_tool(p_m: tuple[float, float, float] = (0.0, 0.0, 0.08), tool: str = "tool1") -> dict:
    """A scripted instrument that stays at ``p_m`` (camera frame at the start pose)."""
    return {"kind": "scripted", "id": tool, "speed_m_s": 0.01, "waypoints": [{"p_m": list(p_m)}]}


def make_scenario(
    disturbances: dict[str, Any] | None = None,
    instruments: list[dict] | None = None,
    duration_s: float = 2.0,
    **extra: Any,
) -> Scenario:
    """A scenario with every disturbance off except those in ``disturbances`` (merged per table)."""
    dist = {k: dict(v) for k, v in ALL_OFF.items()}
    for k, v in (disturbances or {}).items():
        dist[k] = {"enabled": True, **v}
    data = {
        "name": "test",
        "config": str(REPO_ROOT / "configs" / "default.toml"),
        "duration_s": duration_s,
        "instruments": instruments or [still_tool()],
        "disturbances": dist,
        "source_dir": str(SCENARIO_DIR),
        **extra,
    }
    return Scenario.model_validate(data)
