"""Checking a configuration mapping key by key, before it is parsed.

No NaN or infinity in any numeric key (JSON-schema bounds let NaN through), then the
JSON schema generated from the model (:func:`curvao.config.json_schema.config_schema`:
types, ranges, no unknown or missing keys), with messages that name the dotted key, the
value and what the schema allows (:mod:`curvao.config.messages`). The checks between keys
and of the files the configuration names are the model's
(:func:`curvao.config.settings.parse_settings`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from typing import Any

import jsonschema
import numpy as np
from jsonschema.exceptions import best_match

from curvao.config.json_schema import config_schema
from curvao.config.messages import (
    ConfigError,
    _describe,
    _dotted,
    _message,
    _not_allowed,
    _subschema,
)

__all__ = [
    "check_mapping",
    "load_schema",
]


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


def load_schema() -> dict:
    """The configuration's JSON schema, a fresh copy
    (:func:`curvao.config.json_schema.config_schema`)."""
    return config_schema()


@functools.cache
def _validator() -> jsonschema.protocols.Validator:
    schema = load_schema()
    _Validator.check_schema(schema)
    return _Validator(schema)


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


def check_mapping(cfg: Mapping) -> None:
    """Check a configuration mapping key by key: no NaN or infinity in any numeric key,
    then the JSON schema (types, ranges, no unknown keys, no missing key).

    Raises
    ------
    ConfigError
        With one message naming the dotted key, its value and what is allowed.
    """
    if not isinstance(cfg, Mapping):
        raise ConfigError(f"the configuration must be a mapping of keys, got {type(cfg).__name__}")
    validator = _validator()
    _check_finite(cfg, validator.schema)
    error = best_match(validator.iter_errors(cfg))
    if error is not None:
        raise _message(error, validator.schema) from None
