"""Put the figures of the published paper-scale run into the documentation site.

Run by the ``gen-files`` plugin of MkDocs at every build: each PNG of
``published/paper/figures/`` becomes ``images/paper/<name>.png`` of the site, so that the
pages show the figures the repository keeps, without a second copy in ``docs/``.
"""

from pathlib import Path

import mkdocs_gen_files

FIGURES = Path(__file__).resolve().parent.parent / "published" / "paper" / "figures"

for png in sorted(FIGURES.glob("*.png")):
    with mkdocs_gen_files.open(f"images/paper/{png.name}", "wb") as out:
        out.write(png.read_bytes())
