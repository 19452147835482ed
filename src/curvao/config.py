"""Reading, merging and validating the curvao configuration.

The configuration is a nested mapping read from YAML: ``config/config.yaml`` in the
repository holds every key (the paper's Table 1) and override files such as
``config/quick.yaml`` or ``config/test.yaml`` change a few of them. Validation has four
parts: no NaN or infinity in any numeric key; a JSON schema shipped with the package
(``curvao/schema/config.schema.json``, draft 2020-12: types, ranges, no unknown keys);
cross-checks between keys done here (e.g. the obstruction must be smaller than the
pupil, each phase screen long enough for its run); and the files the configuration names
(the screen file's ``.npy`` header, every recorded seeing file read in full). Any failure
raises :class:`ConfigError` with one message that names the dotted key, the offending
value (or the file and line) and what is allowed.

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

from . import seeing, turbulence

__all__ = [
    "DEFAULT_CONFIG",
    "MAX_GRID_VALUES",
    "ConfigError",
    "check_adaptive_config",
    "config_hash",
    "defocus_label",
    "defocus_values",
    "load_config",
    "load_schema",
    "parse_defocus_label",
    "required_screen_columns",
    "validate_config",
]

DEFAULT_CONFIG = Path("config") / "config.yaml"
"""The default configuration, relative to the repository root (the Snakemake working
directory). It is not shipped inside the package; :func:`load_config` reads it when it
is given no path."""

_SCHEMA_RESOURCE = ("schema", "config.schema.json")

_LABEL_RE = re.compile(r"^-?\d+\.\d{3}$")

MAX_GRID_VALUES = 10_000
"""Most values a ``{start, stop, step}`` grid may have (the schema caps
``sweep.seeing_arcsec.num`` alike): far above any sweep that can run, far below a size
that would exhaust memory while the configuration is checked."""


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
    if isinstance(value, float | np.floating) and not math.isfinite(value):
        return ".nan" if math.isnan(value) else (".inf" if value > 0 else "-.inf")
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


def _subschema(root: Mapping, path, exact: bool = False) -> Mapping | None:
    """The schema that governs the value at ``path`` (a key/index sequence).

    Where the schema does not reach that far, the deepest schema found, or None if
    ``exact``.
    """
    schema = root
    for part in path:
        if isinstance(part, int):
            prefix = schema.get("prefixItems", [])
            nxt = prefix[part] if part < len(prefix) else schema.get("items")
        else:
            nxt = schema.get("properties", {}).get(part)
            if nxt is None and "properties" not in schema:
                nxt = schema.get("additionalProperties")  # free-named entries
        if not isinstance(nxt, Mapping):
            return None if exact else schema
        schema = nxt
    return schema


def _not_allowed(key: str, value: Any, allowed: str) -> ConfigError:
    return ConfigError(f"config key '{key}': {_show(value)} is not allowed (must be {allowed})")


def _below(key: str, value: Any, limit: str, bound: Any, why: str = "", strict=True) -> None:
    """Refuse ``value`` unless ``< bound`` (``<= bound`` if not ``strict``); ``limit``
    names the bound (a key or an expression of keys), ``why`` says what it is for."""
    if value >= bound if strict else value > bound:
        raise _not_allowed(key, value, f"{'<' if strict else '<='} {limit} = {bound!r}{why}")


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
    _below(
        "loop.delay_frames",
        loop["delay_frames"],
        "loop.iterations - loop.discard_iterations",
        loop["iterations"] - loop["discard_iterations"],
        ", the iterations the averages keep",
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
        for key, value in (cfg["sweep"].get("security") or {}).items():
            path = Path(value).expanduser()
            if not path.is_file():
                raise ConfigError(
                    f"config key 'sweep.security.{key}': {value!r} is not a file (looked for "
                    f"{path.absolute()}; a relative path is from the working directory)"
                )
    for value in values:
        if abs(parse_defocus_label(defocus_label(value)) - value) > 1e-9:
            raise ConfigError(
                f"config key 'bank.defocus_m': defocus {float(value)!r} m is not allowed (every "
                "defocus of the bank must be a whole number of millimetres, which the "
                "0.001 m file labels record exactly)"
            )


# ---------------------------------------------------------------------------------------
# Non-finite numbers
# ---------------------------------------------------------------------------------------


def _allows_number(schema: Mapping) -> bool:
    """Whether a (sub)schema accepts some number (a numeric type, enum or const)."""
    types = schema.get("type")
    types = set(types) if isinstance(types, list) else {types}
    listed = [*schema.get("enum", ()), *([schema["const"]] if "const" in schema else [])]
    if types & {"number", "integer"} or any(
        isinstance(v, int | float) and not isinstance(v, bool) for v in listed
    ):
        return True
    return any(_allows_number(b) for key in ("anyOf", "oneOf") for b in schema.get(key, ()))


def _non_finite(value: Any, path: tuple = ()):
    """Yield ``(path, value)`` of every NaN or infinite number in a nested value."""
    if isinstance(value, Mapping):
        items = value.items()
    elif isinstance(value, list | tuple):
        items = enumerate(value)
    else:
        if isinstance(value, float | np.floating) and not math.isfinite(value):
            yield path, value
        return
    for key, sub in items:
        yield from _non_finite(sub, (*path, key))


def _check_finite(cfg: Mapping, root: Mapping) -> None:
    """Refuse NaN and infinity in any numeric key (JSON-schema bounds let NaN through).

    Every leaf is looked at, so a key added to the schema is covered without a change
    here. A non-finite value where the schema has no number (an unknown key, a string
    key) is left to the schema's message.
    """
    for path, value in _non_finite(cfg):
        schema = _subschema(root, path, exact=True)
        if schema is not None and _allows_number(schema):
            raise _not_allowed(_dotted(path), value, f"finite: {_describe(schema)}")


# ---------------------------------------------------------------------------------------
# Screens long enough for their runs
# ---------------------------------------------------------------------------------------


def required_screen_columns(cfg: Mapping, iterations: int, rate_hz: float | None = None) -> int:
    """Screen columns a run of ``iterations`` frames reads without wrapping.

    The pupil window (``dm.influence_pixels`` wide, plus one column for the sub-pixel
    interpolation) starts at column 0 and moves ``wind / (rate dx)`` columns per frame.

    Parameters
    ----------
    cfg : mapping
        Configuration.
    iterations : int
        Frames of the run.
    rate_hz : float, optional
        Loop rate [Hz]; default ``adaptive.rate_hz`` (the Sec. 4 screen). The Sec. 3
        screen runs at ``loop.rate_hz``.

    Returns
    -------
    int
        ``floor((iterations - 1) * wind / (rate dx)) + dm.influence_pixels + 1``.
    """
    rate = float(cfg["adaptive"]["rate_hz"] if rate_hz is None else rate_hz)
    dx = float(cfg["telescope"]["diameter_m"]) / int(cfg["telescope"]["pupil_pixels"])
    step = turbulence.shift_per_frame(float(cfg["atmosphere"]["wind_speed_m_s"]), rate, dx)
    last = max(int(iterations) - 1, 0) * step
    return math.floor(last) + int(cfg["dm"]["influence_pixels"]) + 1


def _check_sec3_screen(cfg: Mapping, file_shape: tuple[int, int] | None) -> None:
    """The Sec. 3 screen (generated, or the screen file's) must hold the whole loop."""
    loop, wind = cfg["loop"], cfg["atmosphere"]["wind_speed_m_s"]
    needed = required_screen_columns(cfg, loop["iterations"], loop["rate_hz"])
    n_if = cfg["dm"]["influence_pixels"]
    why = (
        f"the pupil window (dm.influence_pixels = {n_if} px, plus 1 for the interpolation) "
        f"moves {needed - n_if - 1} px in loop.iterations = {loop['iterations']} frames at "
        f"loop.rate_hz = {loop['rate_hz']!r} Hz and atmosphere.wind_speed_m_s = {wind!r}, "
        "and a screen that wraps jumps by its subharmonic tilt"
    )
    if file_shape is None:
        cols = cfg["atmosphere"]["screen_pixels"][1]
        if cols < needed:
            raise _not_allowed("atmosphere.screen_pixels[1]", cols, f">= {needed}: {why}")
    elif file_shape[1] < needed:
        raise _not_allowed(
            "atmosphere.screen_file",
            cfg["atmosphere"]["screen_file"],
            f"a screen of >= {needed} columns (this one has shape {file_shape}): {why}",
        )


# ---------------------------------------------------------------------------------------
# The adaptive (Sec. 4) section
# ---------------------------------------------------------------------------------------

_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_-]*$")
_KIND_KEYS: dict[str, tuple[str, ...]] = {
    "rising": ("start_arcsec", "stop_arcsec"),
    "random": ("low_arcsec", "high_arcsec", "seed_offset"),
    "file": ("path", "format", "mode"),
}


def _check_scenario(key: str, spec: Mapping) -> None:
    """Name, sequence keys and bounds of one scenario."""
    name = key.rsplit(".", 1)[1]
    if not _NAME.fullmatch(name):
        raise ConfigError(
            f"config key '{key}': scenario name {name!r} is not allowed (must start with a "
            "letter and hold only letters, digits, '_' and '-')"
        )
    kind = spec["sequence"]
    for k in (k for keys in _KIND_KEYS.values() for k in keys if k not in _KIND_KEYS[kind]):
        if k in spec:
            raise ConfigError(
                f"config key '{key}.{k}': not used by sequence {kind!r} (its keys: "
                f"{', '.join(_KIND_KEYS[kind])}); remove it"
            )
    if kind == "random" and spec["low_arcsec"] > spec["high_arcsec"]:
        raise _not_allowed(
            f"{key}.low_arcsec",
            spec["low_arcsec"],
            f"<= {key}.high_arcsec = {spec['high_arcsec']!r}",
        )


def _check_sec4_runs(cfg: Mapping, shortest: int, shortest_key: str) -> None:
    """The loop's delay and discard against the k3 loops and the shortest scenario run."""
    loop, ad = cfg["loop"], cfg["adaptive"]
    ctl, k3 = ad["controller"], ad["k3"]
    delay, discard = loop["delay_frames"], loop["discard_iterations"]
    k3_kept = "adaptive.k3.iterations - adaptive.k3.start"
    k3_why = ", the iterations whose mirror variance the k3 fit uses"
    _below("loop.delay_frames", delay, k3_kept, k3["iterations"] - k3["start"], k3_why)
    _below("loop.discard_iterations", discard, "adaptive.k3.iterations", k3["iterations"])
    run = f"{shortest_key}.steps * adaptive.iterations_per_seeing"
    _below("loop.discard_iterations", discard, run, shortest, ", the shortest run")
    _below("loop.delay_frames", delay, f"{run} - loop.discard_iterations", shortest - discard)
    never = ": the controller would never act in that run"
    _below("adaptive.controller.start", ctl["start"], run, shortest, never)
    one_step = ", so that the variance estimate can see a single seeing step"
    ips, ips_key = ad["iterations_per_seeing"], "adaptive.iterations_per_seeing"
    _below("adaptive.controller.window", ctl["window"], ips_key, ips, one_step, strict=False)


def check_adaptive_config(cfg: Mapping) -> None:
    """Cross-checks of the ``adaptive`` section (the schema has checked each key alone).

    Scenario names; no key of another sequence kind; ``low <= high``; the controller
    and k3 windows within their starts; ``k3.start < k3.iterations``; bounds increasing
    and holding a bank defocus; a screen long enough for the longest scenario and for
    the k3 loops; at most one scenario per paper figure; the read-out delay and the
    discarded iterations shorter than the k3 loops and the shortest scenario run, which
    the controller must act in; the controller window within one seeing step.
    Recorded seeing files are read by :func:`validate_config`.

    Raises
    ------
    ConfigError
        Naming the dotted key, its value and what is allowed.
    """
    ad = cfg["adaptive"]
    ctl, k3 = ad["controller"], ad["k3"]
    window = "adaptive.controller.window"
    _below(window, ctl["window"], "adaptive.controller.start", ctl["start"], strict=False)
    _below("adaptive.k3.window", k3["window"], "adaptive.k3.start", k3["start"], strict=False)
    _below("adaptive.k3.start", k3["start"], "adaptive.k3.iterations", k3["iterations"])
    lo, hi = (float(v) for v in ctl["bounds_m"])
    if lo >= hi:
        raise _not_allowed(
            "adaptive.controller.bounds_m", list(ctl["bounds_m"]), "[low, high] with low < high"
        )
    bank = defocus_values(cfg)
    if not np.any((bank >= lo - 1e-9) & (bank <= hi + 1e-9)):
        raise _not_allowed(
            "adaptive.controller.bounds_m",
            list(ctl["bounds_m"]),
            f"a range holding a bank defocus (bank.defocus_m gives {bank.tolist()})",
        )
    rows, cols = (int(v) for v in ad["screen_pixels"])
    n_if = int(cfg["dm"]["influence_pixels"])
    if rows < n_if:
        raise _not_allowed("adaptive.screen_pixels[0]", rows, f">= dm.influence_pixels = {n_if}")
    figures: dict[int, str] = {}
    longest = int(k3["iterations"])
    shortest, shortest_key = math.inf, ""
    for name, spec in ad["scenarios"].items():
        key = f"adaptive.scenarios.{name}"
        _check_scenario(key, spec)
        fig = spec["figure"]
        if fig is not None:
            if fig in figures:
                raise _not_allowed(
                    f"{key}.figure", fig, f"another figure than scenario {figures[fig]!r} draws"
                )
            figures[fig] = str(name)
        length = int(spec["steps"]) * int(ad["iterations_per_seeing"])
        longest = max(longest, length)
        if length < shortest:
            shortest, shortest_key = length, key
    needed = required_screen_columns(cfg, longest)
    if cols < needed:
        raise _not_allowed(
            "adaptive.screen_pixels[1]",
            cols,
            f">= {needed}: the longest run ({longest} iterations at {ad['rate_hz']!r} Hz) moves "
            "the pupil window that far, and the screen does not wrap smoothly",
        )
    _check_sec4_runs(cfg, int(shortest), shortest_key)


# ---------------------------------------------------------------------------------------
# Files named in the configuration
# ---------------------------------------------------------------------------------------


def _existing_file(key: str, value: str, base: Path) -> Path:
    """``value`` resolved against ``base``; refused unless it is an existing file."""
    path = Path(value)
    full = path if path.is_absolute() else base / path
    if not full.is_file():
        what = "is not a file" if full.exists() else "does not exist"
        where = "" if path.is_absolute() else f" (relative paths start from {base})"
        raise ConfigError(f"config key '{key}': {value!r} {what}{where}")
    return full


def _check_screen_file(cfg: Mapping, base: Path) -> tuple[int, int] | None:
    """Shape of the screen file from its ``.npy`` header (None without one)."""
    value = cfg["atmosphere"]["screen_file"]
    if value is None:
        return None
    path = _existing_file("atmosphere.screen_file", value, base)
    min_shape = tuple(int(v) for v in cfg["atmosphere"]["screen_pixels"])
    try:
        return turbulence.screen_file_shape(path, min_shape)
    except ValueError as err:
        raise ConfigError(f"config key 'atmosphere.screen_file': {err}") from None


def _check_seeing_files(cfg: Mapping, base: Path) -> None:
    """Read every recorded seeing file and map it onto its scenario's steps."""
    ad = cfg["adaptive"]
    step_s = int(ad["iterations_per_seeing"]) / float(ad["rate_hz"])
    for name, spec in ad["scenarios"].items():
        if spec["sequence"] != "file":
            continue
        key = f"adaptive.scenarios.{name}"
        path = _existing_file(f"{key}.path", spec["path"], base)
        try:
            t, s = seeing.read_seeing_file(path, spec["format"])
        except seeing.SeeingFileError as err:
            raise ConfigError(f"config key '{key}.path': {err}") from None
        except OSError as err:
            raise ConfigError(
                f"config key '{key}.path': {str(path)!r} cannot be read ({err.strerror or err})"
            ) from None
        try:
            seeing.resample_to_steps(t, s, int(spec["steps"]), step_s, spec["mode"])
        except ValueError as err:
            raise ConfigError(f"config key '{key}': {path}: {err}") from None


def validate_config(cfg: dict, base_dir: str | Path | None = None) -> dict:
    """Validate a complete configuration: each key, the keys together, the files it names.

    In order: no NaN or infinity in any numeric key; the JSON schema (types, ranges, no
    unknown keys); the cross-checks between keys (:func:`check_adaptive_config` for the
    ``adaptive`` section); ``atmosphere.screen_file`` from its ``.npy`` header (the data
    is not read); each Sec. 3 and Sec. 4 screen long enough for its run; every recorded
    seeing file (``sequence: file``) read in full (:func:`curvao.seeing.read_seeing_file`,
    whose :class:`~curvao.seeing.SeeingFileWarning` repairs are reported here) and mapped
    onto its scenario's steps.

    Parameters
    ----------
    cfg : dict
        Merged configuration (e.g. from :func:`load_config`, or Snakemake's ``config``).
    base_dir : str or Path, optional
        Directory that relative file paths start from; default the current directory
        (the Snakemake working directory, where the jobs read the files).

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
    validator = _validator()
    _check_finite(cfg, validator.schema)
    error = best_match(validator.iter_errors(cfg))
    if error is not None:
        raise _message(error, validator.schema) from None
    _cross_checks(cfg)
    check_adaptive_config(cfg)
    base = Path.cwd() if base_dir is None else Path(base_dir)
    _check_sec3_screen(cfg, _check_screen_file(cfg, base))
    _check_seeing_files(cfg, base)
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
HASH_IGNORED: tuple[str, ...] = (
    "sweep.scheduler_address",
    "sweep.security",
    "sweep.split",
    "loop.gain",
)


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
        If ``start > stop``, ``stop - start`` is not a whole number of steps (to 1e-6
        of a step) or the grid would have more than :data:`MAX_GRID_VALUES` values.
    """
    grid: Any = cfg
    for part in key.split("."):
        grid = grid[part]
    start, stop, step = (float(grid[k]) for k in ("start", "stop", "step"))
    ratio = (stop - start) / step
    if not ratio < MAX_GRID_VALUES:  # also an infinite ratio
        raise _not_allowed(
            f"{key}.step",
            grid["step"],
            f"a step giving at most {MAX_GRID_VALUES} values from {key}.start to {key}.stop",
        )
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
