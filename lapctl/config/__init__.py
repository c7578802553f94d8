"""Configuration: strict pydantic models loaded from TOML.

The names below are imported lazily (PEP 562): ``lapctl --help`` and the command modules do
not load pydantic until a config is read.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from lapctl.config.load import config_from_dict, load_config, read_toml
    from lapctl.config.models import (
        STRATEGIES,
        AdapterConfig,
        CalibrationConfig,
        CameraConfig,
        ControllerConfig,
        EstimatorConfig,
        FovConfig,
        GPConfig,
        LapctlConfig,
        LoopConfig,
        RecorderConfig,
        RobotConfig,
        SimConfig,
        TlsConfig,
        TrocarConfig,
        WatchdogConfig,
        ZenohConfig,
    )

_LOAD = ("config_from_dict", "load_config", "read_toml")
_MODELS = ("STRATEGIES", "AdapterConfig", "CalibrationConfig", "CameraConfig",
           "ControllerConfig", "EstimatorConfig", "FovConfig", "GPConfig", "LapctlConfig",
           "LoopConfig", "RecorderConfig", "RobotConfig", "SimConfig", "TlsConfig",
           "TrocarConfig", "WatchdogConfig", "ZenohConfig")


def __getattr__(name: str) -> Any:
    if name in _LOAD:
        mod = "lapctl.config.load"
    elif name in _MODELS:
        mod = "lapctl.config.models"
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(mod), name)
    globals()[name] = value
    return value


__all__ = [
    "STRATEGIES",
    "AdapterConfig",
    "CalibrationConfig",
    "CameraConfig",
    "ControllerConfig",
    "EstimatorConfig",
    "FovConfig",
    "GPConfig",
    "LapctlConfig",
    "LoopConfig",
    "RecorderConfig",
    "RobotConfig",
    "SimConfig",
    "TlsConfig",
    "TrocarConfig",
    "WatchdogConfig",
    "ZenohConfig",
    "config_from_dict",
    "load_config",
    "read_toml",
]
