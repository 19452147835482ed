"""What is generated from the configuration model: the default configuration (as a
mapping, and as the commented default file), the JSON schema file and the configuration
reference page.

``python -m curvao.config.reference`` writes the three files (the default file and the
schema into the package, the page into ``docs/``); ``--check`` only compares them, as a
test does. A new key is a new field of its section's model
(:mod:`curvao.config.sections`); these files follow from it.
"""

from __future__ import annotations

import argparse
import json
import sys
import textwrap
from pathlib import Path
from typing import Any

from pydantic import BaseModel
from pydantic.fields import FieldInfo

from curvao.config.json_schema import config_schema
from curvao.config.loading import DEFAULT_CONFIG
from curvao.config.messages import _describe, _subschema
from curvao.config.sections.adaptive import (
    _KIND_KEYS,
    RECORDED_EXAMPLE,
    SCENARIO_NOTES,
    AdaptiveSettings,
    ScenarioSettings,
)
from curvao.config.sections.base import Section
from curvao.config.sections.root import Settings, default_config, file_form, section_class

__all__ = [
    "DEFAULT_FILE",
    "REFERENCE_PAGE",
    "SCHEMA_FILE",
    "default_config",
    "default_file_text",
    "reference_page_text",
    "schema_file_text",
]

_PACKAGE = Path(__file__).resolve().parents[1]
DEFAULT_FILE = DEFAULT_CONFIG
"""The commented default configuration, package data (a clone shows it as
``config/config.yaml``)."""
SCHEMA_FILE = _PACKAGE / "schema" / "config.schema.json"
"""The JSON schema, package data."""
REFERENCE_PAGE = Path("docs") / "config-reference.md"
"""The configuration reference page, relative to the repository root."""

_COMMENT_COLUMN = 31
_WIDTH = 100


# ---------------------------------------------------------------------------------------
# The default file
# ---------------------------------------------------------------------------------------

_HEADER = """\
# curvao default configuration: the paper's system (Kellerer, Chun & Ftaclas, Table 1).
# `snakemake -j2` with it is the full reproduction. Units are in the key names; seeing is
# always the FWHM at 0.5 um in arcsec. A configuration file names only what differs; each
# comment says what a key sets and where its default comes from.
# Generated from the model (curvao.config.sections) by `python -m curvao.config.reference`.
"""


def _scalar(value: Any) -> str:
    """One value in YAML flow form, read back as the same value and type."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if value != 0 and (abs(value) >= 1e5 or abs(value) < 1e-3):
            mantissa, exponent = f"{value:e}".split("e")
            mantissa = mantissa.rstrip("0")
            mantissa += "0" if mantissa.endswith(".") else ""
            sign = "-" if exponent.startswith("-") else "+"
            return f"{mantissa}e{sign}{int(exponent.lstrip('+-'))}"  # YAML 1.1 needs the sign
        return repr(value)
    if isinstance(value, str):
        return value if value.isidentifier() or _plain_word(value) else json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_scalar(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_scalar(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"no YAML form for {value!r}")


def _plain_word(text: str) -> bool:
    return bool(text) and all(c.isalnum() or c in "_-./" for c in text) and not text[0].isdigit()


def _comment_text(info: FieldInfo) -> str:
    extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
    origin = extra.get("origin")
    text = info.description or ""
    return f"{origin}: {text}" if origin else text


def _with_comment(line: str, comment: str, indent: int) -> list[str]:
    if not comment:
        return [line]
    column = _COMMENT_COLUMN
    wrap = {"break_on_hyphens": False, "break_long_words": False}
    if len(line) >= column:  # a long value: its comment on the lines below
        rest = textwrap.wrap(comment, width=_WIDTH - column - 4, **wrap)
        return [line, *(f"{'':{column}}#   {piece}" for piece in rest)]
    wrapped = textwrap.wrap(comment, width=_WIDTH - column - 2, **wrap)
    out = [f"{line.ljust(column)}# {wrapped[0]}"]
    if len(wrapped) > 1:
        rest = textwrap.wrap(" ".join(wrapped[1:]), width=_WIDTH - column - 4, **wrap)
        out += [f"{'':{column}}#   {piece}" for piece in rest]
    return out


def _scenario_lines(indent: int) -> list[str]:
    pad = " " * indent
    out: list[str] = []
    for name, spec in AdaptiveSettings.model_fields["scenarios"].default.items():
        out += _with_comment(f"{pad}{name}:", SCENARIO_NOTES.get(name, ""), indent)
        out += [f"{pad}  {k}: {_scalar(file_form(v))}" for k, v in _scenario_order(spec)]
    out += _with_comment(f"{pad}# recorded:", "a recorded seeing file (none ships with curvao)", 0)
    out += [f"{pad}#   {k}: {_scalar(v)}" for k, v in _scenario_order(RECORDED_EXAMPLE)]
    return out


def _scenario_order(spec: dict) -> list[tuple[str, Any]]:
    """A scenario's keys: the sequence and its parameters first, then the model's order."""
    params = _KIND_KEYS[spec["sequence"]]
    rest = [k for k in ScenarioSettings.model_fields if k not in ("name", "sequence", *params)]
    kind_first = ["sequence", *params, *rest]
    return [(k, spec[k]) for k in kind_first if k in spec]


def _section_lines(model: type[Section], indent: int) -> list[str]:
    pad = " " * indent
    out: list[str] = []
    for name, info in model.model_fields.items():
        section = section_class(info)
        if section is not None:
            if indent == 0:
                out.append("")
            out += _with_comment(f"{pad}{name}:", _comment_text(info), indent)
            out += _section_lines(section, indent + 2)
        elif name == "scenarios":
            out += _with_comment(f"{pad}{name}:", _comment_text(info), indent)
            out += _scenario_lines(indent + 2)
        else:
            line = f"{pad}{name}: {_scalar(file_form(info.default))}"
            out += _with_comment(line, _comment_text(info), indent)
    return out


def default_file_text() -> str:
    """The commented default configuration file (``curvao/config/defaults.yaml``)."""
    return _HEADER + "\n".join(_section_lines(Settings, 0)).replace("\n\n\n", "\n\n") + "\n"


def schema_file_text() -> str:
    """The JSON schema file (``curvao/schema/config.schema.json``)."""
    return json.dumps(config_schema(), indent=2, ensure_ascii=True) + "\n"


# ---------------------------------------------------------------------------------------
# The reference page
# ---------------------------------------------------------------------------------------


def _code_cell(text: str) -> str:
    """Text for a code span in a Markdown table cell: only bars escaped."""
    return text.replace("|", "\\|")


def _cell(text: str) -> str:
    """Text for a Markdown table cell: bars and brackets escaped (a unit in brackets
    after another bracket would read as a link)."""
    return text.replace("|", "\\|").replace("[", "\\[").replace("]", "\\]").replace("\n", " ")


def _page_rows(model: type[BaseModel], prefix: str, schema: dict, rows: list, sections: list):
    for name, info in model.model_fields.items():
        key = f"{prefix}{name}"
        section = section_class(info)
        if section is not None:
            sections.append((key, info.description or "", section))
            continue
        sub = _subschema(schema, key.split("."), exact=True) or {}
        default = _scalar(file_form(info.default))
        if name == "scenarios":
            default = ", ".join(info.default)
        extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
        rows.append(
            f"| `{key}` | `{_code_cell(default)}` | {_cell(_describe(sub))} | "
            f"{_cell(info.description or '')} | {_cell(extra.get('origin', ''))} |"
        )


def reference_page_text() -> str:
    """The configuration reference page (``docs/config-reference.md``)."""
    schema = config_schema()
    lines = [
        "# Configuration reference",
        "",
        "Every key of the configuration, its default, what it allows and where the default",
        "comes from. The page is generated from the model (`curvao.config.sections`) by",
        "`python -m curvao.config.reference`, as are the default file (`curvao config` prints",
        "it) and the JSON schema; [Configuration](configuration.md) says how files are merged",
        "and checked. Units are in the key names; seeing is the FWHM at 0.5 um in arcsec.",
        "",
    ]
    top: list[str] = []
    pending: list = []
    _page_rows(Settings, "", schema, top, pending)
    header = [
        "| key | default | allowed | meaning | default from |",
        "| --- | --- | --- | --- | --- |",
    ]
    lines += ["## Top level", "", *header, *top, ""]
    while pending:
        key, description, section = pending.pop(0)
        rows: list[str] = []
        nested: list = []
        _page_rows(section, f"{key}.", schema, rows, nested)
        pending[0:0] = nested
        lines += [f"## `{key}`", "", description[:1].upper() + description[1:] + ".", ""]
        lines += [*header, *rows, ""]
        if key == "adaptive":
            lines += _scenario_reference(schema)
    return "\n".join(lines).rstrip() + "\n"


def _scenario_reference(schema: dict) -> list[str]:
    entry = schema["properties"]["adaptive"]["properties"]["scenarios"]["additionalProperties"]
    out = [
        "### Keys of a scenario",
        "",
        "| key | allowed | meaning |",
        "| --- | --- | --- |",
    ]
    for name, info in ScenarioSettings.model_fields.items():
        if name == "name":
            continue
        out.append(
            f"| `{name}` | {_cell(_describe(entry['properties'][name]))} | "
            f"{_cell(info.description or '')} |"
        )
    out += ["", "### The default scenarios", ""]
    out += [f"- `{name}`: {note}." for name, note in SCENARIO_NOTES.items()]
    return [*out, ""]


# ---------------------------------------------------------------------------------------
# Writing and checking
# ---------------------------------------------------------------------------------------


def generated_files(repo: Path) -> dict[Path, str]:
    """Each generated file's path and expected text (the page under ``repo``)."""
    return {
        DEFAULT_FILE: default_file_text(),
        SCHEMA_FILE: schema_file_text(),
        repo / REFERENCE_PAGE: reference_page_text(),
    }


def stale_files(repo: Path) -> list[Path]:
    """The generated files whose text differs from what the model gives."""
    stale = []
    for path, text in generated_files(repo).items():
        current = path.read_text(encoding="utf-8") if path.is_file() else None
        if current != text:
            stale.append(path)
    return stale


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m curvao.config.reference", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--check", action="store_true", help="compare only; exit 1 if stale")
    parser.add_argument("--repo", type=Path, default=Path.cwd(), help="repository root")
    args = parser.parse_args(argv)
    if args.check:
        stale = stale_files(args.repo)
        for path in stale:
            print(f"stale: {path} (run python -m curvao.config.reference)")
        return 1 if stale else 0
    for path, text in generated_files(args.repo).items():
        path.write_text(text, encoding="utf-8")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
