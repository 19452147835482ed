"""The configuration's JSON schema (draft 2020-12), generated from the model
(:class:`curvao.config.sections.root.Settings`).

Pydantic writes the schema of the model; it is then put in the plain form the messages
read (:mod:`curvao.config.messages`): references inlined, titles dropped, an optional
section written ``"type": ["null", "object"]`` and ``null`` named first among the
alternatives of a key, every item of a fixed-length list given (``items: false``). A copy
ships with the package (``curvao/schema/config.schema.json``) for editors and other
tools; :mod:`curvao.config.reference` writes it.
"""

from __future__ import annotations

import copy
import functools
from typing import Any

from curvao.config.sections.root import Settings

__all__ = [
    "SCHEMA_ID",
    "config_schema",
]

SCHEMA_ID = "https://curvao.invalid/schema/config.schema.json"

_DESCRIPTION = (
    "Complete curvao configuration: the defaults (curvao config prints them) with the "
    "user's files merged onto them. Every key is required; unknown keys are errors. The "
    "checks between keys are the model's (curvao.config.sections)."
)


def _inline(node: Any, defs: dict[str, Any]) -> Any:
    """``node`` with every ``$ref`` replaced by a copy of its definition."""
    if isinstance(node, list):
        return [_inline(v, defs) for v in node]
    if not isinstance(node, dict):
        return node
    if "$ref" in node:
        target = copy.deepcopy(defs[node["$ref"].rsplit("/", 1)[1]])
        rest = {k: v for k, v in node.items() if k != "$ref"}
        return _inline({**target, **rest}, defs)
    return {k: _inline(v, defs) for k, v in node.items()}


def _plain(node: Any) -> Any:
    """The plain form described in the module docstring."""
    if isinstance(node, list):
        return [_plain(v) for v in node]
    if not isinstance(node, dict):
        return node
    out = {}
    for key, value in node.items():
        if key == "title":
            continue
        if key == "properties":
            out[key] = {name: _plain(sub) for name, sub in value.items()}
        elif key in ("default", "const", "enum", "examples"):
            out[key] = value
        else:
            out[key] = _plain(value)
    branches = out.get("anyOf")
    if branches is not None:
        nulls = [b for b in branches if b == {"type": "null"}]
        others = [b for b in branches if b != {"type": "null"}]
        if nulls and len(others) == 1 and others[0].get("type") == "object":
            # an optional section: one mapping schema that also takes null
            merged = {k: v for k, v in out.items() if k != "anyOf"}
            merged.update(others[0])
            merged["type"] = ["null", "object"]
            for k in ("description", "default"):
                if k in out:
                    merged[k] = out[k]
            out = merged
        elif nulls:
            out["anyOf"] = nulls + others
    if "prefixItems" in out and "items" not in out:
        out["items"] = False
    return out


@functools.cache
def _schema() -> dict[str, Any]:
    raw = Settings.model_json_schema()
    defs = raw.pop("$defs", {})
    body = _plain(_inline(raw, defs))
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": SCHEMA_ID,
        "title": "curvao configuration",
        **{k: v for k, v in body.items() if k != "description"},
        "description": _DESCRIPTION,
    }


def config_schema() -> dict[str, Any]:
    """The configuration's JSON schema (a fresh copy)."""
    return copy.deepcopy(_schema())
