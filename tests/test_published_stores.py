"""Everything under ``published/`` verifies from a clone.

Every Zarr store (final stores and the sweep's parts) is checked against the checksums
recorded when it was written (:func:`curvao.store.integrity.verify_store`, what
``curvao show --verify`` runs): a file lost to a ``.gitignore`` pattern, a truncated or
edited chunk or attribute fails here, naming the store. Every published figure is checked
for a title, legend or label cut off at the canvas edge.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.image as mpimg
import pytest

from curvao.plots.sweep_figures import clipped_edges
from curvao.store.integrity import verify_store

PUBLISHED = Path(__file__).resolve().parents[1] / "published"


def _stores() -> list[Path]:
    found = []
    for path in sorted(PUBLISHED.rglob("*.zarr")):
        if path.is_dir() and not any(p.suffix == ".zarr" for p in path.parents):
            found.append(path)
    return found


STORES = _stores()
FIGURES = sorted(PUBLISHED.glob("*/figures/*.png"))


def test_the_published_run_is_there():
    names = {p.relative_to(PUBLISHED).as_posix() for p in STORES}
    for store in ("sweep", "longexposure", "fits", "k3", "adaptive", "magnitude_scan"):
        assert f"paper/{store}.zarr" in names
    assert FIGURES


@pytest.mark.parametrize("path", STORES, ids=lambda p: p.relative_to(PUBLISHED).as_posix())
def test_published_store_verifies(path):
    found = verify_store(path)
    assert found.status == "ok", f"{path}: {found.status}: {'; '.join(found.problems)}"
    assert found.checked > 0


@pytest.mark.parametrize("path", FIGURES, ids=lambda p: p.relative_to(PUBLISHED).as_posix())
def test_published_figure_is_not_cut_off(path):
    assert clipped_edges(mpimg.imread(path)) == [], f"{path}: drawn up to the edge"
