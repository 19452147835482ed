"""Reading, merging and validating the curvao configuration.

The configuration is a nested mapping read from YAML: ``config/config.yaml`` in the
repository holds every key (the paper's Table 1) and override files such as
``config/quick.yaml`` or ``config/test.yaml`` change a few of them. Validation has two
parts: a JSON schema shipped with the package (``curvao/schema/config.schema.json``,
draft 2020-12: types, ranges, no unknown keys) and cross-checks between keys done here
(e.g. the obstruction must be smaller than the pupil). Any failure raises
:class:`ConfigError` with one message that names the dotted key, the offending value and
what is allowed.

Values are in the units written in the key names (metres, arcsec, Hz, pixels).
"""

from __future__ import annotations

import copy
import functools
import hashlib
import json
import math
import re
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import yaml
from jsonschema.exceptions import best_match

__all__ = [
    "DEFAULT_CONFIG",
    "ConfigError",
    "config_hash",
    "defocus_label",
    "defocus_values",
    "load_config",
    "load_schema",
    "parse_defocus_label",
    "validate_config",
]

DEFAULT_CONFIG = Path("config") / "config.yaml"
"""The default configuration, relative to the repository root (the Snakemake working
directory). It is not shipped inside the package; :func:`load_config` reads it when it
is given no path."""

_SCHEMA_RESOURCE = ("schema", "config.schema.json")

_LABEL_RE = re.compile(r"^-?\d+\.\d{3}$")


class ConfigError(ValueError):
    """An invalid configuration file or value."""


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


def load_config(*paths: str | Path, overrides: Mapping | None = None) -> dict:
    """Read, merge and validate configuration files.

    Parameters
    ----------
    *paths : str or Path
        YAML files read in order; each is deep-merged onto the previous ones (mappings
        merged key by key, lists and scalars replaced). The first is normally the complete
        ``config/config.yaml``; later ones are override files. With no path,
        :data:`DEFAULT_CONFIG` (relative to the current directory) is read.
    overrides : mapping, optional
        Nested mapping merged last, in the same way (e.g. ``{"loop": {"gain": 0.3}}``).

    Returns
    -------
    dict
        The merged, validated configuration.

    Raises
    ------
    ConfigError
        If a file cannot be read, is malformed YAML or is not a mapping, or if the merged
        configuration is invalid (see :func:`validate_config`).
    """
    if not paths:
        paths = (DEFAULT_CONFIG,)
    cfg: dict = {}
    for path in paths:
        _deep_merge(cfg, _read_yaml(Path(path)))
    if overrides is not None:
        if not isinstance(overrides, Mapping):
            raise ConfigError(f"config overrides must be a mapping, got {type(overrides).__name__}")
        _deep_merge(cfg, overrides)
    return validate_config(cfg)


# ---------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------


def _is_strict_integer(_checker, instance) -> bool:
    # JSON schema counts 3.0 as an integer; array shapes and counts must be true ints.
    return isinstance(instance, int) and not isinstance(instance, bool)


_Validator = jsonschema.validators.extend(
    jsonschema.Draft202012Validator,
    type_checker=jsonschema.Draft202012Validator.TYPE_CHECKER.redefine(
        "integer", _is_strict_integer
    ),
)


@functools.cache
def _schema_text() -> str:
    return resources.files("curvao").joinpath(*_SCHEMA_RESOURCE).read_text(encoding="utf-8")


def load_schema() -> dict:
    """The configuration JSON schema shipped with the package (a fresh copy)."""
    return json.loads(_schema_text())


@functools.cache
def _validator() -> jsonschema.protocols.Validator:
    schema = load_schema()
    _Validator.check_schema(schema)
    return _Validator(schema)


def _show(value: Any) -> str:
    """A value as the user would write it in YAML."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, dict):
        return "a mapping"
    return repr(value)


def _dotted(path) -> str:
    out = ""
    for part in path:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out


def _section(path) -> str:
    return f"in '{_dotted(path)}'" if path else "at top level"


_TYPE_WORDS = {
    "number": "a number",
    "integer": "an integer",
    "string": "a string",
    "boolean": "true or false",
    "null": "null",
    "array": "a list",
    "object": "a mapping",
}


def _describe(schema: Mapping) -> str:
    """Plain-words description of what a (sub)schema allows."""
    for key in ("anyOf", "oneOf"):
        if key in schema:
            return " or ".join(_describe(branch) for branch in schema[key])
    if "const" in schema:
        return _show(schema["const"])
    if "enum" in schema:
        return "one of " + ", ".join(_show(v) for v in schema["enum"])
    types = schema.get("type")
    if isinstance(types, list):
        words = " or ".join(_TYPE_WORDS.get(t, t) for t in types)
    elif types == "array":
        return _describe_array(schema)
    elif types == "object":
        keys = ", ".join(schema.get("properties", {}))
        return f"a mapping with keys {keys}" if keys else "a mapping"
    else:
        words = _TYPE_WORDS.get(types, "a value") if types else "a value"
    bounds = []
    for key, op in (
        ("minimum", ">="),
        ("exclusiveMinimum", ">"),
        ("maximum", "<="),
        ("exclusiveMaximum", "<"),
    ):
        if key in schema:
            bounds.append(f"{op} {schema[key]!r}")
    if bounds:
        words += " " + " and ".join(bounds)
    if "pattern" in schema:
        ext = re.fullmatch(r"\\\.(\w+)\$", schema["pattern"])
        words += f" ending in '.{ext.group(1)}'" if ext else f" matching {schema['pattern']!r}"
    return words


def _plural(description: str) -> str:
    # "an integer >= 1" -> "integers >= 1"
    for word in ("number", "integer", "string"):
        for article in ("a ", "an "):
            if description.startswith(article + word):
                return word + "s" + description[len(article + word) :]
    return description


def _describe_array(schema: Mapping) -> str:
    prefix = schema.get("prefixItems")
    if prefix and schema.get("items") is False:
        kinds = {_describe(item) for item in prefix}
        if len(kinds) == 1:
            return f"a list of {len(prefix)} {_plural(kinds.pop())}"
        return "a list [" + ", ".join(_describe(item) for item in prefix) + "]"
    items = schema.get("items")
    lo, hi = schema.get("minItems"), schema.get("maxItems")
    head = "a non-empty list" if lo == 1 and hi is None else "a list"
    if lo is not None and hi is not None:
        head = f"a list of {lo}" if lo == hi else f"a list of {lo} to {hi}"
    elif lo is not None and lo > 1:
        head = f"a list of at least {lo}"
    if isinstance(items, Mapping):
        sep = " " if head[-1].isdigit() else " of "
        return head + sep + _plural(_describe(items))
    return head


def _subschema(root: Mapping, path) -> Mapping:
    """The schema that governs the value at ``path`` (a key/index sequence)."""
    schema = root
    for part in path:
        if isinstance(part, int):
            prefix = schema.get("prefixItems", [])
            nxt = prefix[part] if part < len(prefix) else schema.get("items")
        else:
            nxt = schema.get("properties", {}).get(part)
        if not isinstance(nxt, Mapping):
            break
        schema = nxt
    return schema


def _not_allowed(key: str, value: Any, allowed: str) -> ConfigError:
    return ConfigError(f"config key '{key}': {_show(value)} is not allowed (must be {allowed})")


def _message(error: jsonschema.ValidationError, root: Mapping) -> ConfigError:
    """One clear :class:`ConfigError` from a jsonschema error."""
    path = list(error.absolute_path)
    instance = error.instance
    if error.validator == "additionalProperties" and isinstance(instance, Mapping):
        known = list(error.schema.get("properties", {}))
        extra = [k for k in instance if k not in known]
        key = _dotted([*path, extra[0]]) if extra else _dotted(path)
        where = f"in '{_dotted(path)}'" if path else "at top level"
        return ConfigError(
            f"config key '{key}': unknown key (allowed keys {where}: {', '.join(known)})"
        )
    if error.validator == "required" and isinstance(instance, Mapping):
        missing = [k for k in error.validator_value if k not in instance]
        key = _dotted([*path, missing[0]]) if missing else _dotted(path)
        return ConfigError(
            f"config key '{key}': missing (required {_section(path)}; config/config.yaml "
            "lists every key)"
        )
    # Anything else is a value error: describe everything the key's schema allows, so that
    # alternatives ("an integer >= 16 or 'auto'") and full ranges appear in the message.
    key = _dotted(path) if path else "<top level>"
    allowed = _describe(_subschema(root, path))
    exc = _not_allowed(key, instance, allowed)
    if isinstance(instance, str) and error.validator in ("type", "anyOf", "oneOf"):
        try:
            float(instance)
        except ValueError:
            pass
        else:
            exc = ConfigError(
                f"{exc}; YAML reads a number such as 1.0e13 as a string: write 1.0e+13"
            )
    return exc


def _cross_checks(cfg: Mapping) -> None:
    """Constraints between keys (the schema has already checked each key alone)."""
    tel, wfs, dm, atm, loop = (cfg[k] for k in ("telescope", "wfs", "dm", "atmosphere", "loop"))

    if not tel["obstruction_m"] < tel["diameter_m"]:
        raise _not_allowed(
            "telescope.obstruction_m",
            tel["obstruction_m"],
            f"< telescope.diameter_m = {tel['diameter_m']!r}",
        )
    if dm["influence_pixels"] < tel["pupil_pixels"]:
        raise _not_allowed(
            "dm.influence_pixels",
            dm["influence_pixels"],
            f">= telescope.pupil_pixels = {tel['pupil_pixels']!r}",
        )
    if wfs["grid"] != "auto":
        needed = wfs["outer_collection_radius"] * tel["pupil_pixels"]
        if wfs["grid"] < needed:
            raise _not_allowed(
                "wfs.grid",
                wfs["grid"],
                "'auto' or an integer >= wfs.outer_collection_radius * telescope.pupil_pixels"
                f" = {needed:g}, so that the outer ring fits on the Fresnel grid",
            )
    rows, cols = atm["screen_pixels"]
    for index, size in ((0, rows), (1, cols)):
        if size < dm["influence_pixels"]:
            raise _not_allowed(
                f"atmosphere.screen_pixels[{index}]",
                size,
                f">= dm.influence_pixels = {dm['influence_pixels']!r}",
            )
    if loop["discard_iterations"] >= loop["iterations"]:
        raise _not_allowed(
            "loop.discard_iterations",
            loop["discard_iterations"],
            f"< loop.iterations = {loop['iterations']!r}",
        )

    reals = cfg.get("realizations")
    if reals is not None:
        if reals["longexposure"] < reals["count"]:
            raise _not_allowed(
                "realizations.longexposure",
                reals["longexposure"],
                f">= realizations.count = {reals['count']!r} (the fits use one theta50 per "
                "sweep realisation)",
            )
        if atm.get("screen_file") and reals["count"] > 1:
            raise _not_allowed(
                "realizations.count",
                reals["count"],
                "1 while atmosphere.screen_file is set (a file is one screen; realisations "
                "need generated screens)",
            )

    grid = cfg["bank"]["defocus_m"]
    if grid["start"] > grid["stop"]:
        raise _not_allowed(
            "bank.defocus_m.start", grid["start"], f"<= bank.defocus_m.stop = {grid['stop']!r}"
        )
    focal_length = tel["focal_ratio"] * tel["diameter_m"]
    if grid["stop"] >= focal_length:
        raise _not_allowed(
            "bank.defocus_m.stop",
            grid["stop"],
            f"< the focal length telescope.focal_ratio * telescope.diameter_m = {focal_length:g} m",
        )
    values = defocus_values(cfg)  # raises if stop - start is not a whole number of steps
    if "sweep" in cfg:
        _, sweep_defocus, gains = sweep_axes(cfg)
        missing = [v for v in sweep_defocus if not np.any(np.abs(values - v) < 1e-9)]
        if missing:
            raise _not_allowed(
                "sweep.defocus_m",
                float(missing[0]),
                f"a defocus of the bank (bank.defocus_m gives {values.tolist()})",
            )
        if gains.max() > 2:
            raise _not_allowed("sweep.gain.stop", float(gains.max()), "<= 2")
    for value in values:
        if abs(parse_defocus_label(defocus_label(value)) - value) > 1e-9:
            raise ConfigError(
                f"config key 'bank.defocus_m': defocus {float(value)!r} m is not allowed (every "
                "defocus of the bank must be a whole number of millimetres, which the "
                "0.001 m file labels record exactly)"
            )


def validate_config(cfg: dict) -> dict:
    """Validate a complete configuration against the schema and the cross-checks.

    Parameters
    ----------
    cfg : dict
        Merged configuration (e.g. from :func:`load_config`, or Snakemake's ``config``).

    Returns
    -------
    dict
        ``cfg`` itself, unchanged.

    Raises
    ------
    ConfigError
        With one message naming the dotted key, its value and what is allowed.
    """
    if not isinstance(cfg, Mapping):
        raise ConfigError(f"the configuration must be a mapping of keys, got {type(cfg).__name__}")
    validator = _validator()
    error = best_match(validator.iter_errors(cfg))
    if error is not None:
        raise _message(error, validator.schema) from None
    _cross_checks(cfg)
    return cfg


# ---------------------------------------------------------------------------------------
# Helpers for stages that use the configuration
# ---------------------------------------------------------------------------------------


def _json_default(value: Any):
    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"config value of type {type(value).__name__} cannot be hashed")


def config_hash(cfg: Mapping) -> str:
    """Short content hash of a configuration.

    Parameters
    ----------
    cfg : mapping
        Configuration; key order does not matter.

    Returns
    -------
    str
        First 16 hex digits of the SHA-256 of the canonical JSON (sorted keys, compact
        separators). Note that ``1`` and ``1.0`` hash differently.
    """
    text = json.dumps(
        cfg, sort_keys=True, separators=(",", ":"), ensure_ascii=True, default=_json_default
    )
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


#: Configuration sections each stage's products depend on. A stage is rerun (and a
#: stored product reused) according to the hash of these sections only, so changing,
#: e.g., the sweep grid does not rebuild the influence functions.
_SYSTEM = ("seed", "telescope", "wfs", "dm", "atmosphere")
_BANK = (*_SYSTEM, "calibration", "bank")
_SWEEP = (*_BANK, "source", "loop", "sweep")
_SWEEP_REALIZATIONS = ("realizations.count", "realizations.sweep_window")
_SEC4 = (*_SWEEP, "imaging", "adaptive", *_SWEEP_REALIZATIONS)
STAGE_SECTIONS: dict[str, tuple[str, ...]] = {
    "system": _SYSTEM,
    "calibration": (*_SYSTEM, "calibration"),
    "bank": _BANK,
    # the tasks of realisation 0 (their part stores); the whole store: curvao.sweep_store
    "sweep": _SWEEP,
    "longexposure": (*_SYSTEM, "loop", "imaging", "sweep", "realizations.longexposure"),
    "fits": (*_SWEEP, "imaging", *_SWEEP_REALIZATIONS, "realizations.longexposure"),
    "k3": (*_SWEEP, "imaging", "adaptive", *_SWEEP_REALIZATIONS, "realizations.k3"),
    "adaptive": (*_SWEEP, "imaging", "adaptive", *_SWEEP_REALIZATIONS, "realizations.adaptive"),
    "magnitude_scan": (*_SEC4, "realizations.adaptive", "magnitude_scan"),
}


#: Keys that never change a product (where to compute, defaults of other commands).
HASH_IGNORED: tuple[str, ...] = ("sweep.scheduler_address", "sweep.split", "loop.gain")


def stage_hash(cfg: Mapping, stage: str) -> str:
    """Hash of the configuration sections a pipeline stage depends on.

    Parameters
    ----------
    cfg : mapping
        Configuration.
    stage : str
        A key of :data:`STAGE_SECTIONS`, or ``"all"`` for the whole configuration.

    Returns
    -------
    str
        16 hex digits (see :func:`config_hash`).
    """
    if stage == "all":
        return config_hash(cfg)
    try:
        sections = STAGE_SECTIONS[stage]
    except KeyError:
        raise ValueError(
            f"unknown stage {stage!r} (known: {', '.join(STAGE_SECTIONS)}, all)"
        ) from None
    picked: dict[str, Any] = {}
    for key in sections:
        section, _, sub = key.partition(".")
        if section not in cfg:
            continue
        if not sub:
            picked[section] = cfg[section]
        elif isinstance(cfg[section], Mapping) and sub in cfg[section]:
            picked.setdefault(section, {})[sub] = cfg[section][sub]
    for dotted in HASH_IGNORED:
        section, key = dotted.split(".")
        if section in picked and isinstance(picked[section], Mapping):
            picked[section] = {k: v for k, v in picked[section].items() if k != key}
    return config_hash(picked)


def stepped_values(cfg: Mapping, key: str) -> np.ndarray:
    """Values ``start, start + step, ..., stop`` of a ``{start, stop, step}`` grid.

    Parameters
    ----------
    cfg : mapping
        Configuration.
    key : str
        Dotted key of the grid, e.g. ``"bank.defocus_m"``.

    Returns
    -------
    ndarray
        Stop included, rounded to 1e-9. The number of steps is
        ``round((stop - start) / step)``, so floating-point error in the ratio does not
        drop or add the last value.

    Raises
    ------
    ConfigError
        If ``start > stop`` or ``stop - start`` is not a whole number of steps (to 1e-6
        of a step).
    """
    grid: Any = cfg
    for part in key.split("."):
        grid = grid[part]
    start, stop, step = (float(grid[k]) for k in ("start", "stop", "step"))
    ratio = (stop - start) / step
    n = round(ratio)
    if n < 0:
        raise _not_allowed(f"{key}.start", grid["start"], f"<= {key}.stop = {grid['stop']!r}")
    if not math.isclose(ratio, n, rel_tol=0.0, abs_tol=1e-6):
        raise _not_allowed(
            f"{key}.stop",
            grid["stop"],
            f"{key}.start plus a whole number of {key}.step ({start!r} + n * {step!r})",
        )
    return np.round(start + np.arange(n + 1) * step, 9)


def defocus_values(cfg: Mapping) -> np.ndarray:
    """Defocus distances of the command-matrix bank [m] (see :func:`stepped_values`)."""
    return stepped_values(cfg, "bank.defocus_m")


def sweep_axes(cfg: Mapping) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Seeing [arcsec at 0.5 um], defocus [m] and gain values of the Sec. 3 sweep."""
    sw = cfg["sweep"]
    see = sw["seeing_arcsec"]
    if see["start"] > see["stop"]:
        raise _not_allowed(
            "sweep.seeing_arcsec.start",
            see["start"],
            f"<= sweep.seeing_arcsec.stop = {see['stop']!r}",
        )
    seeing = np.round(np.linspace(float(see["start"]), float(see["stop"]), int(see["num"])), 9)
    return seeing, stepped_values(cfg, "sweep.defocus_m"), stepped_values(cfg, "sweep.gain")


def defocus_label(defocus_m: float) -> str:
    """Stable text label of a defocus distance for file and group names.

    Parameters
    ----------
    defocus_m : float
        Defocus distance [m].

    Returns
    -------
    str
        The distance in metres with three decimals, e.g. ``"0.600"``.
    """
    return f"{float(defocus_m):.3f}"


def parse_defocus_label(label: str) -> float:
    """Inverse of :func:`defocus_label`: the defocus distance [m] of a label like ``"0.600"``."""
    if not isinstance(label, str) or not _LABEL_RE.fullmatch(label):
        raise ValueError(f"not a defocus label (metres with three decimals): {label!r}")
    return round(float(label), 3)
