"""Typed, frozen settings: the configuration parsed once, from one model.

:class:`Settings` is a pydantic model of one field per section, each section a model of
its keys (:mod:`curvao.config.sections`): their defaults, types, units and allowed ranges,
the checks between keys and their messages are written there once, and the JSON schema,
the commented default file and the configuration reference page are generated from them
(:mod:`curvao.config.reference`). :func:`parse_settings` checks a configuration mapping
and returns its :class:`Settings`, every value converted to its type and unit (as the key
names say) and every range expanded to its values. All below the edges (rule scripts,
command line, publishing and replay) takes settings.

A :class:`Settings` also carries the hashes of the configuration it was parsed from (of
the whole and of each stage's sections, :mod:`curvao.config.hashing`): the stores'
provenance and the pipeline's cache keys. A derived object (``model_copy``) keeps its
parent's hashes, so it must not make a stored product.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from pydantic import ValidationError

from curvao.config.hashing import STAGE_SECTIONS, file_digest, named_files, stage_hash
from curvao.config.messages import ConfigError
from curvao.config.sections.adaptive import (
    AdaptiveSettings,
    ControllerSettings,
    K3Settings,
    MagnitudeScanSettings,
    ScenarioSettings,
)
from curvao.config.sections.base import config_error
from curvao.config.sections.loop import (
    BankSettings,
    CalibrationSettings,
    ImagingSettings,
    LoopSettings,
    RealizationSettings,
)
from curvao.config.sections.root import Settings
from curvao.config.sections.sweep import SweepSettings, TlsFiles
from curvao.config.sections.system import (
    AtmosphereSettings,
    MirrorSettings,
    SensorSettings,
    SourceSettings,
    TelescopeSettings,
)
from curvao.config.validate import check_mapping

__all__ = [
    "AdaptiveSettings",
    "AtmosphereSettings",
    "BankSettings",
    "CalibrationSettings",
    "ControllerSettings",
    "ImagingSettings",
    "K3Settings",
    "LoopSettings",
    "MagnitudeScanSettings",
    "MirrorSettings",
    "RealizationSettings",
    "ScenarioSettings",
    "SensorSettings",
    "Settings",
    "SourceSettings",
    "SweepSettings",
    "TelescopeSettings",
    "TlsFiles",
    "parse_settings",
    "validate_config",
]


def parse_settings(
    cfg: Mapping, *, validate: bool = True, base_dir: str | Path | None = None
) -> Settings:
    """Check a configuration mapping and turn it into :class:`Settings`.

    In order: no NaN or infinity in any numeric key and the JSON schema (types, ranges, no
    unknown keys; :func:`curvao.config.validate.check_mapping`); the sections' own checks
    and those between sections; then, if ``validate``, the files the configuration names
    (:meth:`Settings.check_files`).

    Parameters
    ----------
    cfg : mapping
        The merged configuration (from :func:`curvao.config.load_config`, or Snakemake's
        ``config``).
    validate : bool
        Check the mapping against the schema and read the files it names (default).
        False only for a mapping that has just been validated: the checks between keys
        still run, the files are not read again.
    base_dir : str or Path, optional
        Directory relative file paths start from (default: the current directory, the
        Snakemake working directory, where the jobs read the files).

    Raises
    ------
    ConfigError
        With one message naming the dotted key, its value (or the file and line) and
        what is allowed.
    """
    if validate:
        check_mapping(cfg)
    try:
        settings = Settings.model_validate(cfg)
    except ValidationError as err:
        raise config_error(err) from None
    if validate:
        settings.check_files(Path.cwd() if base_dir is None else Path(base_dir))
    settings._config_hash = stage_hash(cfg, "all")
    settings._stage_hashes = {stage: stage_hash(cfg, stage) for stage in STAGE_SECTIONS}
    settings._input_files = {
        key: {"path": path, "sha256": file_digest(path)} for key, path in named_files(cfg).items()
    }
    return settings


def validate_config(cfg: dict, base_dir: str | Path | None = None) -> dict:
    """Validate a complete configuration: each key, the keys together, the files it names
    (:func:`parse_settings`, whose :class:`~curvao.atmosphere.seeing_files.SeeingFileWarning`
    repairs of recorded seeing files are reported here).

    Parameters
    ----------
    cfg : dict
        Merged configuration (e.g. from :func:`curvao.config.load_config`, or Snakemake's
        ``config``).
    base_dir : str or Path, optional
        Directory that relative file paths start from; default the current directory.

    Returns
    -------
    dict
        ``cfg`` itself, unchanged.

    Raises
    ------
    ConfigError
        With one message naming the dotted key, its value (or the file and line) and
        what is allowed.
    """
    if not isinstance(cfg, Mapping):
        raise ConfigError(f"the configuration must be a mapping of keys, got {type(cfg).__name__}")
    parse_settings(cfg, base_dir=base_dir)
    return cfg
