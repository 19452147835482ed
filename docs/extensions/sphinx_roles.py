"""Griffe extension of the docs build: the Sphinx roles of curvao's docstrings as links.

The docstrings are numpydoc and cross-reference with Sphinx roles (``:func:`name```,
``:class:`~curvao.system.System```), which MkDocs would show as raw text. Each role becomes a
Markdown cross-reference that mkdocs-autorefs resolves: a name inside curvao (dotted
``curvao.``, or a bare name, looked up in the scope of the docstring's object) links to
its page, and an unresolvable one fails the strict build, so a stale name cannot stay. A
name outside curvao (NumPy, Matplotlib, ...) is shown as code: the build has no
inventories of other projects. A leading ``~`` shows only the last component, as Sphinx does.
"""

from __future__ import annotations

import re

import griffe

ROLE = re.compile(r":(?:py:)?(func|class|meth|attr|mod|data|obj|exc|const):`(~?)([^`]+)`")


def _replace(match: re.Match) -> str:
    short, target = match[2], match[3].strip()
    target = target.removesuffix("()")
    shown = target.rsplit(".", 1)[-1] if short else target
    if target.startswith("curvao.") or target == "curvao":
        return f"[`{shown}`][{target}]"
    if "." not in target:
        return f"[`{shown}`][{target}]"  # a name in the object's scope (scoped_crossrefs)
    return f"`{shown}`"


def sphinx_roles_to_links(text: str) -> str:
    """``text`` with every Sphinx role written as a Markdown cross-reference or as code."""
    return ROLE.sub(_replace, text)


class SphinxRoles(griffe.Extension):
    """Rewrites the roles of every docstring as it is loaded."""

    def on_instance(self, *, obj: griffe.Object, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = sphinx_roles_to_links(obj.docstring.value)
