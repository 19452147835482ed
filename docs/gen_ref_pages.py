"""Write the API reference: one page per module of ``src/curvao``, and its navigation.

Run by the ``gen-files`` plugin of MkDocs at every build, so the reference follows the
package as modules are added, renamed or moved into subpackages. Each page holds a single
``::: curvao.<module>`` directive, which mkdocstrings fills from the module's docstrings;
``reference/SUMMARY.md`` is the navigation that the ``literate-nav`` plugin reads.
"""

from pathlib import Path

import mkdocs_gen_files

ROOT = Path(__file__).resolve().parent.parent
SRC = ROOT / "src"
PACKAGE = SRC / "curvao"

nav = mkdocs_gen_files.Nav()

for path in sorted(PACKAGE.rglob("*.py")):
    relative = path.relative_to(SRC).with_suffix("")
    parts = tuple(relative.parts)
    if "__pycache__" in parts or parts[-1] == "__main__":
        continue
    if parts[-1] == "__init__":
        parts = parts[:-1]
        doc_path = Path(*parts, "index.md")
    else:
        doc_path = relative.with_suffix(".md")
    full_doc_path = Path("reference", doc_path)

    nav[parts] = doc_path.as_posix()
    with mkdocs_gen_files.open(full_doc_path, "w") as page:
        page.write(f"::: {'.'.join(parts)}\n")
    mkdocs_gen_files.set_edit_path(full_doc_path, path.relative_to(ROOT))

with mkdocs_gen_files.open("reference/SUMMARY.md", "w") as summary:
    summary.writelines(nav.build_literate_nav())
