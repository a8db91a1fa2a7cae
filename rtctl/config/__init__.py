"""The rtctl config file: YAML with engineering units in the key names -> frozen SI objects.

Conversion to SI happens here, once, section by section (the table in
rtctl/config/sections.py). Any problem raises `ConfigError` with one line naming the file,
the key and what is wrong. The config imports nothing above it: physical parameters,
the YAML reader, the protocol's tables, the driver registry's option check and the
controllers' gain types.
"""

from rtctl.config.basic import LOOP_RATE_HZ_RANGE, DriverConfig, LimitsConfig, LoopConfig
from rtctl.config.daemon import DEFAULT_SOCKET_PATH, DaemonConfig, RtSettings
from rtctl.config.files import load_config, load_config_data
from rtctl.config.hydraulics import HYDRAULIC_KEYS
from rtctl.config.safety import DEVICE_BITS, SafetyConfig
from rtctl.config.sections import SECTIONS, Config, Section, check_config, parse_config
from rtctl.config.telemetry import TelemetryConfig
from rtctl.config.uncertainty import UNCERTAIN_PARAMETERS, Range, UncertaintySet
from rtctl.core.resources import configs_dir, default_config_path, resolve_config_path, shipped
from rtctl.core.schema import ConfigError
from rtctl.core.units import BAR, MA, MM, MS

__all__ = ["Config", "ConfigError", "SECTIONS", "Section", "LoopConfig", "LimitsConfig", "DriverConfig",
           "SafetyConfig", "DaemonConfig", "RtSettings", "TelemetryConfig", "UncertaintySet", "Range",
           "UNCERTAIN_PARAMETERS", "DEVICE_BITS", "DEFAULT_SOCKET_PATH", "HYDRAULIC_KEYS",
           "LOOP_RATE_HZ_RANGE", "load_config", "load_config_data", "parse_config", "check_config",
           "default_config_path", "configs_dir", "resolve_config_path", "shipped",
           "MM", "MA", "BAR", "MS"]
