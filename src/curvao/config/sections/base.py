"""What every configuration section shares: the frozen model it is made from, the
:func:`setting` that declares one key (default, meaning, units, where the value comes
from, allowed range), and the value ranges written ``{start, stop, step}`` or
``{start, stop, num}`` that a section stores expanded.

A section is a pydantic model. Its fields are the section's keys with their defaults in
the form a configuration file writes them; validating it converts every value to its
type and expands every range, so that a parsed section holds the values the code uses.
The JSON schema, the commented default file and the reference page are generated from
the fields (:mod:`curvao.config.reference`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, WithJsonSchema, field_validator

from curvao.config.messages import ConfigError, _not_allowed

__all__ = [
    "MAX_GRID_VALUES",
    "CountedRange",
    "EntriesByName",
    "Section",
    "SteppedRange",
    "config_error",
    "counted_range",
    "entries_by_name",
    "existing_file",
    "setting",
    "stepped_range",
    "stepped_values",
]

MAX_GRID_VALUES = 10_000
"""Most values a ``{start, stop, step}`` range may have (``num`` of a ``{start, stop,
num}`` range is capped alike): far above any sweep that can run, far below a size that
would exhaust memory while the configuration is checked."""


def _every_key_required(schema: dict[str, Any]) -> None:
    # A configuration is always merged onto the defaults before it is checked, so a key
    # absent from the merged mapping was deleted from it: the schema requires them all.
    schema["required"] = list(schema.get("properties", {}))


class Section(BaseModel):
    """One section of the configuration (a mapping of keys), parsed and frozen.

    Subclasses set :attr:`key`, the section's dotted key, which names the keys in error
    messages; their model validators hold the checks between keys of the section, and a
    ``check(settings)`` method the checks against other sections.
    """

    model_config = ConfigDict(
        frozen=True,
        extra="forbid",
        validate_default=True,
        json_schema_extra=_every_key_required,
    )

    key: ClassVar[str] = ""

    @field_validator("*", mode="before")
    @classmethod
    def _read_markers(cls, value: Any, info: ValidationInfo) -> Any:
        # Ranges and named entries arrive in their file form and are expanded here,
        # where the section's key is known for the messages.
        for marker in cls.model_fields[info.field_name].metadata:
            if isinstance(marker, _Expanded):
                return marker.expand(value, f"{cls.key}.{info.field_name}")
        return value


def setting(
    default: Any,
    description: str,
    *,
    origin: str | None = None,
    unique: bool = False,
    **constraints: Any,
) -> Any:
    """One configuration key: a pydantic ``Field``.

    Parameters
    ----------
    default
        The default, written as a configuration file writes it (a range as its
        ``{start, stop, step}`` mapping; ``1`` and ``1.0`` differ in the stage hashes).
    description : str
        What the key sets, with its unit in brackets.
    origin : str, optional
        Where the default comes from: ``"Table 1"``, ``"Sec. 3"``, ``"our choice"`` ...
        (the default file's comment starts with it).
    unique : bool
        The list's items must differ.
    **constraints
        ``gt``, ``ge``, ``lt``, ``le``, ``min_length`` ... as ``pydantic.Field`` takes them.
    """
    extra: dict[str, Any] = {}
    if origin:
        extra["origin"] = origin
    if unique:
        extra["uniqueItems"] = True
    return Field(default, description=description, json_schema_extra=extra or None, **constraints)


class _Expanded:
    """Marker of a field given in one form and stored in another (see :class:`Section`)."""

    def expand(self, value: Any, key: str) -> Any:  # pragma: no cover - interface
        raise NotImplementedError

    def input_schema(self) -> dict[str, Any]:  # pragma: no cover - interface
        raise NotImplementedError


def _bound_schema(bounds: dict[str, float]) -> dict[str, Any]:
    names = {"gt": "exclusiveMinimum", "ge": "minimum", "lt": "exclusiveMaximum", "le": "maximum"}
    return {names[k]: v for k, v in bounds.items()}


class SteppedRange(_Expanded):
    """A range written ``{start, stop, step}``, stored as its values, stop included.

    The number of steps is ``round((stop - start) / step)``, so floating-point error in
    the ratio neither drops nor adds the last value; values are rounded to 1e-9.
    ``stop - start`` must be a whole number of steps (to 1e-6 of a step).
    """

    def __init__(self, step_bounds: dict[str, float] | None = None, **bounds: float):
        self.bounds = bounds
        self.step_bounds = step_bounds or {"gt": 0}

    def input_schema(self) -> dict[str, Any]:
        ends = {"type": "number", **_bound_schema(self.bounds)}
        return {
            "type": "object",
            "additionalProperties": False,
            "required": ["start", "stop", "step"],
            "properties": {
                "start": ends,
                "stop": dict(ends),
                "step": {"type": "number", **_bound_schema(self.step_bounds)},
            },
        }

    def expand(self, value: Any, key: str) -> Any:
        if not isinstance(value, dict):
            return value  # already values (a parsed section copied), or refused by type
        return tuple(float(v) for v in stepped_values(value, key))


class CountedRange(_Expanded):
    """A range written ``{start, stop, num}``: ``num`` evenly spaced values, both ends
    included, rounded to 1e-9."""

    def __init__(self, **bounds: float):
        self.bounds = bounds

    def input_schema(self) -> dict[str, Any]:
        ends = {"type": "number", **_bound_schema(self.bounds)}
        return {
            "type": "object",
            "additionalProperties": False,
            "required": ["start", "stop", "num"],
            "properties": {
                "start": ends,
                "stop": dict(ends),
                "num": {"type": "integer", "minimum": 1, "maximum": MAX_GRID_VALUES},
            },
        }

    def expand(self, value: Any, key: str) -> Any:
        if not isinstance(value, dict):
            return value
        if value["start"] > value["stop"]:
            raise _not_allowed(f"{key}.start", value["start"], f"<= {key}.stop = {value['stop']!r}")
        values = np.linspace(float(value["start"]), float(value["stop"]), int(value["num"]))
        return tuple(float(v) for v in np.round(values, 9))


class EntriesByName(_Expanded):
    """A mapping of named entries (``adaptive.scenarios``), stored as a tuple of entries
    that each carry their ``name``."""

    def __init__(self, entry: type[BaseModel], **schema: Any):
        self.entry = entry
        self.schema = schema

    def input_schema(self) -> dict[str, Any]:
        return {
            "type": "object",
            **self.schema,
            "additionalProperties": self.entry.model_json_schema(),
        }

    def expand(self, value: Any, key: str) -> Any:
        if not isinstance(value, dict):
            return value
        return tuple({"name": str(name), **dict(spec)} for name, spec in value.items())


def stepped_values(grid: dict, key: str) -> np.ndarray:
    """Values ``start, start + step, ..., stop`` of the ``{start, stop, step}`` range
    ``grid`` at the dotted ``key`` (see :class:`SteppedRange`).

    Raises
    ------
    ConfigError
        If ``start > stop``, ``stop - start`` is not a whole number of steps or the range
        would have more than :data:`MAX_GRID_VALUES` values.
    """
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


def config_error(err: Exception) -> ConfigError:
    """The :class:`ConfigError` a section's check raised, out of pydantic's wrapping; for
    any other validation error, one naming the first failing key."""
    errors = getattr(err, "errors", None)
    if errors is None:
        return ConfigError(str(err))
    details = errors()
    for detail in details:
        cause = (detail.get("ctx") or {}).get("error")
        if isinstance(cause, ConfigError):
            return cause
    first = details[0]
    key = ".".join(str(p) for p in first["loc"]) or "<top level>"
    return ConfigError(f"config key '{key}': {first['msg']}")


def stepped_range(step_bounds: dict[str, float] | None = None, **bounds: float) -> Any:
    """The type of a key written ``{start, stop, step}`` (ends within ``bounds``, e.g.
    ``gt=0``) and stored as its values."""
    marker = SteppedRange(step_bounds, **bounds)
    return Annotated[tuple[float, ...], marker, WithJsonSchema(marker.input_schema())]


def counted_range(**bounds: float) -> Any:
    """The type of a key written ``{start, stop, num}`` and stored as its values."""
    marker = CountedRange(**bounds)
    return Annotated[tuple[float, ...], marker, WithJsonSchema(marker.input_schema())]


def entries_by_name(entry: type[BaseModel], **schema: Any) -> Any:
    """The type of a mapping of named ``entry`` mappings, stored as a tuple of entries."""
    marker = EntriesByName(entry, **schema)
    return Annotated[tuple[entry, ...], marker, WithJsonSchema(marker.input_schema())]


def existing_file(key: str, value: str, base: Path) -> Path:
    """``value`` resolved against ``base``; refused unless it is an existing file."""
    path = Path(value)
    full = path if path.is_absolute() else base / path
    if not full.is_file():
        what = "is not a file" if full.exists() else "does not exist"
        where = "" if path.is_absolute() else f" (relative paths start from {base})"
        raise ConfigError(f"config key '{key}': {value!r} {what}{where}")
    return full
