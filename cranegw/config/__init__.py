"""The configuration: its schema (every key, unit, default and bound) and its loading and checks."""

from cranegw.config.loading import (
    ConfigError,
    config_from_mapping,
    config_to_mapping,
    gain_bound,
    load_config,
    with_overrides,
)
from cranegw.config.schema import (
    DEFAULT_DBC,
    EDS_DIR,
    PLANNERS,
    PROTOCOLS,
    TICK_SOURCES,
    BusConfig,
    CanopenConfig,
    CanopenDriveConfig,
    CanopenEncoderConfig,
    CanopenInclinometerConfig,
    Config,
    ControllerConfig,
    CraneConfig,
    DaemonConfig,
    FramesConfig,
    LimitsConfig,
    PlannerConfig,
    ReferenceConfig,
    SensorConfig,
    SimConfig,
)

__all__ = [
    "DEFAULT_DBC", "EDS_DIR", "PLANNERS", "PROTOCOLS", "TICK_SOURCES", "BusConfig", "CanopenConfig",
    "CanopenDriveConfig", "CanopenEncoderConfig", "CanopenInclinometerConfig", "Config", "ConfigError",
    "ControllerConfig", "CraneConfig", "DaemonConfig", "FramesConfig", "LimitsConfig", "PlannerConfig",
    "ReferenceConfig", "SensorConfig", "SimConfig", "config_from_mapping", "config_to_mapping", "gain_bound",
    "load_config", "with_overrides",
]
