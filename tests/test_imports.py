"""The package's import structure: layers, each importing only from those below it.

From the bottom: the units, random streams and array back ends; the atmosphere and the
optics; the sensor and the configuration model; the system; the control and the stores;
then the pipeline's stages (their shared runner, Sec. 3, Sec. 4, the instrument
summary) and at the top the edges (plots, the Python interface, publishing, the Snakemake
glue, the command line, the benchmark). Every import counts, also one inside a function;
only the edges may import inside functions (the command line and the benchmark for a
quick start, the rule scripts' start because thread counts must be set before NumPy is
first imported). The package root holds the version and the lazy notebook names.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "curvao"

LAYERS = [
    ("curvao.units", "curvao.seeds", "curvao.compute"),
    ("curvao.atmosphere", "curvao.optics"),
    ("curvao.wfs", "curvao.config"),
    ("curvao.system",),
    ("curvao.control", "curvao.store"),
    ("curvao.pipeline.runner",),
    ("curvao.pipeline.sweep",),
    ("curvao.pipeline.adaptive",),
    ("curvao.pipeline.instrument",),
    (
        "curvao.plots",
        "curvao.simulation",
        "curvao.release",
        "curvao.snakemake",
        "curvao.bench",
        "curvao.cli",
        "curvao.pipeline",
    ),
]
LAZY_IMPORTS_ALLOWED = ("curvao.cli", "curvao.bench", "curvao.snakemake.rulescript", "curvao")


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _unit(module: str) -> str | None:
    """The layer unit a module belongs to (the longest listed prefix)."""
    names = [u for layer in LAYERS for u in layer if module == u or module.startswith(u + ".")]
    return max(names, key=len) if names else None


def _rank(unit: str) -> int:
    return next(i for i, layer in enumerate(LAYERS) if unit in layer)


def _imports(path: Path):
    """``(imported module, line, inside a function)`` of every curvao import in a file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    in_function = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            in_function.update(id(sub) for sub in ast.walk(node) if sub is not node)
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("curvao"):
            for alias in node.names:
                candidate = f"{node.module}.{alias.name}"
                target = candidate if candidate in MODULES else node.module
                yield target, node.lineno, id(node) in in_function
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("curvao"):
                    yield alias.name, node.lineno, id(node) in in_function


def test_every_module_is_in_a_layer():
    missing = [m for m in MODULES if m != "curvao" and _unit(m) is None]
    assert not missing, missing


@pytest.mark.parametrize("module", sorted(m for m in MODULES if m != "curvao"))
def test_imports_go_down_the_layers(module):
    unit = _unit(module)
    wrong = []
    for target, line, _ in _imports(MODULES[module]):
        if target == "curvao":
            continue  # the version and the lazy names
        other = _unit(target)
        if other is None or other == unit:
            continue
        if _rank(other) >= _rank(unit):
            wrong.append(f"line {line}: {target} ({other}, not below {unit})")
    assert not wrong, f"{module} imports against the layers: " + "; ".join(wrong)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_import_hides_in_a_function(module):
    if module in LAZY_IMPORTS_ALLOWED:
        return
    hidden = [f"line {line}: {t}" for t, line, inside in _imports(MODULES[module]) if inside]
    assert not hidden, f"{module} imports inside functions: " + "; ".join(hidden)
