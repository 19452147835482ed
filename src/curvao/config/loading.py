"""Reading the configuration: YAML files (duplicate keys refused) merged onto the
defaults shipped with the package (:data:`DEFAULT_CONFIG`), then validated.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from pathlib import Path

import yaml

from curvao.config.messages import ConfigError
from curvao.config.sections.root import default_config
from curvao.config.settings import Settings, parse_settings, validate_config

__all__ = [
    "DEFAULT_CONFIG",
    "command_line_values",
    "load_config",
    "load_settings",
    "workflow_config",
]

DEFAULT_CONFIG = Path(__file__).resolve().with_name("defaults.yaml")
"""The default configuration file: the paper's system (Table 1) and the full reproduction,
every key with its comment, written from the model (:mod:`curvao.config.reference`).
Package data (``curvao/config/defaults.yaml``; a clone also shows it as
``config/config.yaml``). Every reader merges the user's files onto the defaults."""


# ---------------------------------------------------------------------------------------
# Reading and merging
# ---------------------------------------------------------------------------------------


class _UniqueKeyLoader(yaml.SafeLoader):
    """Safe YAML loader that refuses a key repeated in one mapping."""


def _construct_mapping(loader: _UniqueKeyLoader, node: yaml.MappingNode, deep: bool = False):
    loader.flatten_mapping(node)
    seen = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                "while constructing a mapping",
                node.start_mark,
                f"found duplicate key {key!r}",
                key_node.start_mark,
            )
        seen.add(key)
    return loader.construct_mapping(node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def _read_yaml(path: Path) -> dict:
    """Read one YAML file that must contain a mapping."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"config file '{path}': cannot be read ({exc.strerror or exc})") from exc
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)  # a SafeLoader subclass
    except yaml.YAMLError as exc:
        detail = " ".join(str(exc).split())
        raise ConfigError(f"config file '{path}': malformed YAML ({detail})") from exc
    if not isinstance(data, dict):
        kind = "empty" if data is None else f"a {type(data).__name__}"
        raise ConfigError(
            f"config file '{path}': must contain a mapping of keys at top level, found {kind}"
        )
    return data


def _deep_merge(base: dict, update: Mapping) -> dict:
    """Merge ``update`` onto ``base`` in place: mappings recursively, anything else replaced."""
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(base.get(key), dict):
            _deep_merge(base[key], value)
        else:
            base[key] = copy.deepcopy(value)
    return base


def load_config(
    *paths: str | Path | Mapping, overrides: Mapping | None = None, validate: bool = True
) -> dict:
    """Read the defaults, merge configuration files and overrides onto them, validate.

    Parameters
    ----------
    *paths : str, Path or mapping
        YAML files (or nested mappings of the same keys), each deep-merged in order onto
        :data:`DEFAULT_CONFIG` and those before it (mappings merged key by key, lists and
        scalars replaced), so that a file names only what differs from the defaults.
        Naming the default file itself (or ``config/config.yaml`` of a clone) changes
        nothing.
    overrides : mapping, optional
        Nested mapping merged last, in the same way (e.g. ``{"loop": {"gain": 0.3}}``).
    validate : bool
        Validate the merged configuration (:func:`validate_config`); ``False`` returns
        it as merged, for code that derives keys from it before they are complete.

    Returns
    -------
    dict
        The merged (and validated) configuration.

    Raises
    ------
    ConfigError
        If a file cannot be read, is malformed YAML or is not a mapping, or if the merged
        configuration is invalid (see :func:`validate_config`).
    """
    cfg = default_config()
    for source in (*paths, *(() if overrides is None else (overrides,))):
        if isinstance(source, Mapping):
            _deep_merge(cfg, source)
        elif isinstance(source, str | Path):
            if not _is_default(Path(source)):
                _deep_merge(cfg, _read_yaml(Path(source)))
        else:
            raise ConfigError(
                "a configuration must be a YAML file (str or Path) or a mapping of keys, "
                f"got {type(source).__name__}"
            )
    return validate_config(cfg) if validate else cfg


def _is_default(path: Path) -> bool:
    """Whether ``path`` is the default file (through a link such as a clone's
    ``config/config.yaml``)."""
    try:
        return path.resolve() == DEFAULT_CONFIG
    except OSError:
        return False


def load_settings(*paths: str | Path | Mapping, overrides: Mapping | None = None) -> Settings:
    """:func:`load_config`, parsed into :class:`curvao.config.settings.Settings`."""
    return parse_settings(load_config(*paths, overrides=overrides), validate=False)


def command_line_values(values: Mapping) -> dict:
    """Snakemake's ``--config`` values with the types a config file would give them.

    Snakemake reads ``--config key=value`` itself: a top-level value becomes an int, a
    float, a bool or a string, but the scalars inside a mapping (``loop={iterations:
    10}``) all stay strings. Each string is read again as a YAML scalar, as in a file
    (``"10"`` -> 10, ``"1.0e+13"`` -> 1e13, ``"null"`` -> None); anything that does not
    read as one scalar stays the string it was.
    """

    def typed(value):
        if isinstance(value, Mapping):
            return {key: typed(sub) for key, sub in value.items()}
        if isinstance(value, list):
            return [typed(sub) for sub in value]
        if isinstance(value, str):
            try:
                parsed = yaml.safe_load(value)
            except yaml.YAMLError:
                return value
            return parsed if not isinstance(parsed, dict | list) else value
        return value

    if not isinstance(values, Mapping):
        raise ConfigError(f"--config values must be key=value pairs, got {values!r}")
    return typed(values)


def workflow_config(
    default: str | Path, configfiles: list[str | Path], command_line: Mapping | None
) -> dict:
    """The configuration of a Snakemake run, read by curvao's loader rather than Snakemake's.

    ``default`` (the workflow's default file; :data:`DEFAULT_CONFIG` is read in any case),
    then every ``--configfile`` in order, each read with duplicate keys refused
    (Snakemake's own loader keeps the last of two sections of the same name), then the
    ``--config`` values
    (:func:`command_line_values`); validated as :func:`load_config` does.

    Raises
    ------
    ConfigError
        Naming the file (and line) or the key, as :func:`load_config`.
    """
    return load_config(
        default,
        *configfiles,
        overrides=command_line_values(command_line) if command_line else None,
    )
