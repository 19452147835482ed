"""Checks of the user documentation: README.md and the pages under docs/.

* The module tree of docs/layout.md names every module of src/curvao exactly once and no
  module that does not exist, so the page cannot drift silently when modules move.
* README.md stays short and keeps the two set-up commands and an image.
* The pages describe the project, not the history of its development.

Plain text parsing only: no network, no MkDocs, well under a second.
"""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = ROOT / "docs"
LAYOUT = DOCS / "layout.md"
PACKAGE = ROOT / "src" / "curvao"

README_MAX_LINES = 200
SETUP_COMMANDS = (
    "python3.11 -m venv .venv && . .venv/bin/activate && pip install -e . && snakemake -j2",
    'python3.11 -m venv .venv && . .venv/bin/activate && pip install -e ".[test]"'
    " && python -m pytest",
)

# one tree entry: indentation made of "│   " / "    " units, a branch, then the name
TREE_ENTRY = re.compile(r"^(?P<indent>(?:│   |    )*)(?:├── |└── )(?P<name>\S+)")


def fenced_blocks(text: str) -> list[tuple[int, list[str]]]:
    """The fenced code blocks of a Markdown text: (line number of the first line, lines)."""
    blocks, current, start = [], None, 0
    for number, line in enumerate(text.splitlines(), start=1):
        if line.startswith("```"):
            if current is None:
                current, start = [], number + 1
            else:
                blocks.append((start, current))
                current = None
        elif current is not None:
            current.append(line)
    return blocks


def parse_tree(start: int, lines: list[str]) -> tuple[str, list[tuple[int, tuple[str, ...]]]]:
    """The root of a tree drawn like ``tree`` and its entries as (line number, path parts).

    The root is the block's first line (e.g. ``src/curvao/``); each entry's path is relative
    to it. A line that is neither the root nor an entry is an error, so that a mistyped
    branch cannot hide a module from the check.
    """
    root = lines[0].split()[0]
    entries: list[tuple[int, tuple[str, ...]]] = []
    parents: list[str] = []
    for offset, line in enumerate(lines[1:], start=1):
        number = start + offset
        match = TREE_ENTRY.match(line)
        if match is None:
            raise AssertionError(f"docs/layout.md line {number}: not a tree entry: {line!r}")
        depth = len(match["indent"]) // 4
        if depth > len(parents):
            raise AssertionError(
                f"docs/layout.md line {number}: {match['name']!r} is indented deeper than "
                "the folder above it"
            )
        del parents[depth:]
        name = match["name"]
        if name.endswith("/"):
            parents.append(name.rstrip("/"))
        else:
            entries.append((number, (*parents, name)))
    return root, entries


def layout_tree(root: str) -> list[tuple[int, tuple[str, ...]]]:
    """Entries of the tree of docs/layout.md whose root line is ``root``."""
    text = LAYOUT.read_text(encoding="utf-8")
    for start, lines in fenced_blocks(text):
        if lines and lines[0].split()[:1] == [root]:
            return parse_tree(start, lines)[1]
    raise AssertionError(f"docs/layout.md has no tree starting with the line {root!r}")


def dotted(parts: tuple[str, ...]) -> str:
    return ".".join(("curvao", *parts)).removesuffix(".py")


def test_layout_tree_lists_every_module_once():
    entries = layout_tree("src/curvao/")
    listed: dict[str, list[int]] = {}
    for number, parts in entries:
        if parts[-1].endswith(".py"):
            listed.setdefault(dotted(parts), []).append(number)

    actual = {
        dotted(path.relative_to(PACKAGE).parts): path
        for path in PACKAGE.rglob("*.py")
        if "__pycache__" not in path.parts
    }

    problems = []
    for module, path in sorted(actual.items()):
        if path.name == "__init__.py":
            continue
        if module not in listed:
            problems.append(
                f"{module} ({path.relative_to(ROOT)}) is missing from the tree in docs/layout.md"
            )
    for module, numbers in sorted(listed.items()):
        if len(numbers) > 1:
            problems.append(
                f"{module} is listed {len(numbers)} times (docs/layout.md lines {numbers})"
            )
        if module not in actual:
            problems.append(
                f"docs/layout.md line {numbers[0]}: {module} is listed but no such module "
                "exists under src/curvao"
            )
    assert not problems, "\n".join(problems)


def test_layout_tree_names_existing_workflow_files():
    entries = layout_tree(".")
    listed = {Path(*parts): number for number, parts in entries}
    problems = [
        f"docs/layout.md line {number}: {path} does not exist"
        for path, number in sorted(listed.items())
        if not (ROOT / path).exists()
    ]
    for folder, pattern in (("rules", "*.smk"), ("scripts", "*.py")):
        for path in sorted((ROOT / "workflow" / folder).glob(pattern)):
            if path.relative_to(ROOT) not in listed:
                problems.append(
                    f"{path.relative_to(ROOT)} is missing from the workflow tree in docs/layout.md"
                )
    assert not problems, "\n".join(problems)


def test_readme_is_short_with_setup_commands_and_image():
    text = README.read_text(encoding="utf-8")
    lines = text.splitlines()
    assert len(lines) <= README_MAX_LINES, (
        f"README.md has {len(lines)} lines, more than {README_MAX_LINES}: move detail to docs/"
    )
    code_lines = {line.strip() for _, block in fenced_blocks(text) for line in block}
    for command in SETUP_COMMANDS:
        assert command in code_lines, (
            f"README.md lacks the set-up command in a code block: {command}"
        )
    assert re.search(r"!\[[^\]]*\]\([^)\s]+\.(png|svg|jpg)\)", text), (
        "README.md shows no image (![...](path.png))"
    )


# Words about how the project was developed, not what it is. Physics and code words that
# look alike stay allowed: "rounding", "round up", "lap", "issue" without a number.
HISTORY_WORDS = {
    "session": re.compile(r"\bsessions?\b", re.IGNORECASE),
    "helper": re.compile(r"\bhelpers?\b", re.IGNORECASE),
    "this round": re.compile(r"\b(this|last|next|previous|earlier) rounds?\b", re.IGNORECASE),
    "round of work": re.compile(r"\brounds? of (the )?work\b", re.IGNORECASE),
    "issue number": re.compile(r"\bissues?\s*(#\s*)?\d+", re.IGNORECASE),
    "issue #": re.compile(r"#\d+\b"),
    "issue target": re.compile(r"\bissue'?s? (target|goal)s?\b", re.IGNORECASE),
    "speed issue": re.compile(r"\bspeed issue\b", re.IGNORECASE),
    "any more": re.compile(r"\bany ?more\b", re.IGNORECASE),
}
# In code, "session" (a pytest fixture scope, a process session) and "helper" (a helper
# function) are technical words; the rest holds there too.
CODE_HISTORY_WORDS = {k: v for k, v in HISTORY_WORDS.items() if k not in ("session", "helper")}


def documentation_files() -> list[Path]:
    return [README, *sorted(DOCS.rglob("*.md"))]


def code_files() -> list[Path]:
    """The package, the tests, the workflow and the analysis scripts."""
    roots = [ROOT / "src", ROOT / "tests", ROOT / "workflow", ROOT / "analyses"]
    files = [ROOT / "Snakefile"]
    for root in roots:
        files += sorted(
            f
            for f in root.rglob("*")
            if f.suffix in (".py", ".smk", ".yaml", ".rst") and "egg-info" not in str(f)
        )
    return [f for f in files if f != Path(__file__).resolve()]


@pytest.mark.parametrize(
    ("path", "words"),
    [
        *((p, HISTORY_WORDS) for p in documentation_files()),
        *((p, CODE_HISTORY_WORDS) for p in code_files()),
    ],
    ids=lambda v: str(v.relative_to(ROOT)) if isinstance(v, Path) else "",
)
def test_no_development_history_words(path, words):
    found = []
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        for label, pattern in words.items():
            match = pattern.search(line)
            if match:
                found.append(f"{path.relative_to(ROOT)}:{number}: {match[0]!r} ({label})")
    assert not found, "development-history wording:\n" + "\n".join(found)
