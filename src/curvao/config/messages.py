"""The configuration error and its messages: each names the key, the value found and
what is allowed, in words taken from the schema.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import Any

import jsonschema
import numpy as np

__all__ = [
    "ConfigError",
]


class ConfigError(ValueError):
    """An invalid configuration file or value."""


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
            f"config key '{key}': missing (required {_section(path)}; the defaults, "
            "printed by `curvao config`, list every key)"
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
