"""The configuration: reading, validation, stage hashes, the sweep's axes and the typed
settings every stage takes (:class:`~curvao.config.settings.Settings`)."""

from curvao.config.axes import (
    MAX_GRID_VALUES,
    defocus_label,
    defocus_values,
    parse_defocus_label,
    stepped_values,
    sweep_axes,
)
from curvao.config.hashing import STAGE_SECTIONS, config_hash, stage_hash
from curvao.config.loading import (
    DEFAULT_CONFIG,
    command_line_values,
    load_config,
    load_settings,
    workflow_config,
)
from curvao.config.messages import ConfigError
from curvao.config.sections.system import required_screen_columns
from curvao.config.settings import Settings, parse_settings, validate_config
from curvao.config.validate import load_schema

__all__ = [
    "DEFAULT_CONFIG",
    "MAX_GRID_VALUES",
    "STAGE_SECTIONS",
    "ConfigError",
    "Settings",
    "command_line_values",
    "config_hash",
    "defocus_label",
    "defocus_values",
    "load_config",
    "load_schema",
    "load_settings",
    "parse_defocus_label",
    "parse_settings",
    "required_screen_columns",
    "stage_hash",
    "stepped_values",
    "sweep_axes",
    "validate_config",
    "workflow_config",
]
