"""Configuration: strict pydantic models loaded from TOML."""

from lapctl.config.load import config_from_dict, load_config, read_toml
from lapctl.config.models import (
    STRATEGIES,
    AdapterConfig,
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

__all__ = [
    "STRATEGIES",
    "AdapterConfig",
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
