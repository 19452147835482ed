"""Validating the curvao configuration.

The configuration is a nested mapping read from YAML (:mod:`curvao.config.loading`):
``config/config.yaml`` in the
repository holds every key (the paper's Table 1) and override files such as
``config/quick.yaml`` or ``config/test.yaml`` change a few of them. Validation has four
parts: no NaN or infinity in any numeric key; a JSON schema shipped with the package
(``curvao/schema/config.schema.json``, draft 2020-12: types, ranges, no unknown keys);
cross-checks between keys done here (e.g. the obstruction must be smaller than the
pupil, each phase screen long enough for its run); and the files the configuration names
(the screen file's ``.npy`` header, every recorded seeing file read in full). Any failure
raises :class:`curvao.config.messages.ConfigError` with one message that names the dotted key, the
offending
value (or the file and line) and what is allowed.

Values are in the units written in the key names (metres, arcsec, Hz, pixels).
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
from jsonschema.exceptions import best_match

from curvao.atmosphere import screen_files, seeing_files, seeing_sequences
from curvao.config.axes import defocus_label, defocus_values, parse_defocus_label, sweep_axes
from curvao.config.messages import (
    ConfigError,
    _below,
    _describe,
    _dotted,
    _message,
    _not_allowed,
    _subschema,
)
from curvao.config.section4_checks import _check_sec3_screen, check_adaptive_config
from curvao.optics.pupil import make_annular_pupil, make_subaperture_map

__all__ = [
    "load_schema",
    "validate_config",
]

_SCHEMA_RESOURCE = ("schema", "config.schema.json")

MAX_SUBAPERTURE_AREA_ERROR = 0.05
"""Largest relative difference allowed between the pixel area of a sub-aperture inside
the pupil and its equal share of the pupil's area. The curvature sensor's rings are
equal-area by construction; too coarse a pupil sampling breaks that, and the smallest
sub-apertures (thin rings, the sectors next to the obstruction) go first. The paper's
system (220 px, 80 sub-apertures) is within 2.7 %."""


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
    _check_subaperture_sampling(tel, wfs["rings"])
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


def subaperture_area_error(
    diameter_m: float, obstruction_m: float, pupil_pixels: int, rings
) -> float:
    """Largest relative difference between a sub-aperture's pixel area inside the
    pupil and its equal share, ``pi (R^2 - r^2) / N``, on a pupil of ``pupil_pixels``
    across (the sampling of :func:`curvao.system.make_system_dataset`)."""
    dx = diameter_m / pupil_pixels
    n = int(pupil_pixels) + 4
    r_in, r_out = obstruction_m / 2, diameter_m / 2
    pupil = make_annular_pupil(n, dx, diameter_m, obstruction_m)
    labels = make_subaperture_map(n, dx, [int(k) for k in rings], r_in, r_out, 0.0, r_out)
    n_sub = int(sum(int(k) for k in rings))
    area = np.bincount(labels[pupil], minlength=n_sub)[:n_sub] * dx**2
    share = np.pi * (r_out**2 - r_in**2) / n_sub
    return float(np.max(np.abs(area / share - 1)))


def _check_subaperture_sampling(tel: Mapping, rings) -> None:
    """Refuse a pupil sampling too coarse for the sub-apertures' equal areas
    (:data:`MAX_SUBAPERTURE_AREA_ERROR`), naming a sampling that would do."""
    args = (float(tel["diameter_m"]), float(tel["obstruction_m"]))
    error = subaperture_area_error(*args, int(tel["pupil_pixels"]), rings)
    if error <= MAX_SUBAPERTURE_AREA_ERROR:
        return
    hint = ""
    start = int(tel["pupil_pixels"])
    for candidate in range(start + 8 - start % 8, 4 * start + 9, 8):
        if subaperture_area_error(*args, candidate, rings) <= MAX_SUBAPERTURE_AREA_ERROR:
            hint = f"; e.g. {candidate} pixels do"
            break
    raise _not_allowed(
        "telescope.pupil_pixels",
        tel["pupil_pixels"],
        f"a sampling on which every sub-aperture of wfs.rings = {list(rings)} keeps its "
        f"equal share of the pupil area to within {MAX_SUBAPERTURE_AREA_ERROR:.0%} (one is "
        f"off by {error:.1%}{hint})",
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
    """Shape of the screen file from its ``.npy`` header (None without one), its values
    read and checked (finite) too."""
    value = cfg["atmosphere"]["screen_file"]
    if value is None:
        return None
    path = _existing_file("atmosphere.screen_file", value, base)
    min_shape = tuple(int(v) for v in cfg["atmosphere"]["screen_pixels"])
    try:
        shape = screen_files.screen_file_shape(path, min_shape)
        screen_files.load_screen(path, min_shape)  # the data too: NaN, infinities
    except (ValueError, OSError) as err:
        raise ConfigError(f"config key 'atmosphere.screen_file': {err}") from None
    return shape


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
            t, s = seeing_files.read_seeing_file(path, spec["format"])
        except seeing_files.SeeingFileError as err:
            raise ConfigError(f"config key '{key}.path': {err}") from None
        except OSError as err:
            raise ConfigError(
                f"config key '{key}.path': {str(path)!r} cannot be read ({err.strerror or err})"
            ) from None
        try:
            seeing_sequences.resample_to_steps(t, s, int(spec["steps"]), step_s, spec["mode"])
        except ValueError as err:
            raise ConfigError(f"config key '{key}': {path}: {err}") from None


def validate_config(cfg: dict, base_dir: str | Path | None = None) -> dict:
    """Validate a complete configuration: each key, the keys together, the files it names.

    In order: no NaN or infinity in any numeric key; the JSON schema (types, ranges, no
    unknown keys); the cross-checks between keys (:func:`check_adaptive_config` for the
    ``adaptive`` section); ``atmosphere.screen_file``, its ``.npy`` header and its values
    (real and finite); each Sec. 3 and Sec. 4 screen long enough for its run; every recorded
    seeing file (``sequence: file``) read in full
    (:func:`curvao.atmosphere.seeing_files.read_seeing_file`,
    whose :class:`~curvao.atmosphere.seeing_files.SeeingFileWarning` repairs are reported here) and
    mapped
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
