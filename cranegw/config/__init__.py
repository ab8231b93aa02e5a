"""The configuration: its schema (every key, unit, default and bound) and its loading and checks."""

from cranegw.config.loading import (
    ConfigError,
    config_from_mapping,
    config_to_mapping,
    gain_bound,
    load_config,
    rope_range,
    swing_gain_for,
    with_overrides,
)
from cranegw.config.schema import (
    DEFAULT_DBC,
    PLANNERS,
    PROTOCOLS,
    TICK_SOURCES,
    BusConfig,
    Config,
    ControllerConfig,
    CraneConfig,
    DaemonConfig,
    FramesConfig,
    LimitsConfig,
    MinTimeConfig,
    PlannerConfig,
    ReferenceConfig,
    SensorConfig,
    SimConfig,
)

__all__ = [
    "DEFAULT_DBC", "PLANNERS", "PROTOCOLS", "TICK_SOURCES", "BusConfig", "Config", "ConfigError",
    "ControllerConfig", "CraneConfig", "DaemonConfig", "FramesConfig", "LimitsConfig", "MinTimeConfig", "PlannerConfig",
    "ReferenceConfig", "SensorConfig", "SimConfig", "config_from_mapping", "config_to_mapping", "gain_bound",
    "load_config", "rope_range", "swing_gain_for", "with_overrides",
]
