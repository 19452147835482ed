"""Compare the curvao stores of two result directories, array by array and bit for bit.

Used by the tests that run the pipeline in two ways (locally and on SLURM, on a dask
cluster, interrupted and resumed) and expect the same numbers. Every Zarr store under
each ``results/`` directory is found (a directory named ``*.zarr`` holding a
``zarr.json``; the sweep's work stores under ``results/work/`` are left out: they are
scratch), and for each store both sides must have the same arrays, with the same
metadata (shape, dtype, chunks, codecs, fill value, attributes) and the same values,
compared as raw bytes, so NaN equals NaN only where both are the same NaN. The root
attributes must agree except :data:`VOLATILE`.

Also a command: ``python tests/store_compare.py DIR_A DIR_B`` prints the differences
and exits 1 if there are any.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import zarr

#: Root attributes allowed to differ: the creation time, and the hash of the whole
#: configuration (which covers sweep.split and sweep.scheduler_address; the stage hash,
#: which does not, must agree).
# the checksums attribute also covers the creation time and configuration hash; the values
# and attributes it covers are compared one by one here
VOLATILE = frozenset({"created_utc", "config_hash", "curvao_checksums"})


def find_stores(results: Path, skip: tuple[str, ...] = ("work",)) -> list[str]:
    """Paths (relative to ``results``, sorted) of the Zarr stores under ``results``,
    not descending into a store or into the top-level directories named in ``skip``."""
    found: list[str] = []

    def walk(folder: Path) -> None:
        for path in sorted(folder.iterdir()):
            if not path.is_dir() or path.name.startswith("."):
                continue
            if path.name.endswith(".zarr") and (path / "zarr.json").is_file():
                found.append(str(path.relative_to(results)))
            elif not (folder == results and path.name in skip):
                walk(path)

    walk(results)
    return found


def _values_equal(a: np.ndarray, b: np.ndarray) -> bool:
    if a.dtype != b.dtype or a.shape != b.shape:
        return False
    if a.dtype.kind in "OUTS":  # strings: compare the values, not object pointers
        return a.tolist() == b.tolist()
    return np.ascontiguousarray(a).tobytes() == np.ascontiguousarray(b).tobytes()


def compare_store(a: Path, b: Path, volatile: frozenset[str] = VOLATILE) -> list[str]:
    """Differences between two Zarr stores (empty if they hold the same arrays, metadata
    and values; root attributes in ``volatile`` are ignored)."""
    ga = zarr.open_group(a, mode="r")
    gb = zarr.open_group(b, mode="r")
    diffs = []
    attrs_a = {k: v for k, v in ga.attrs.asdict().items() if k not in volatile}
    attrs_b = {k: v for k, v in gb.attrs.asdict().items() if k not in volatile}
    if attrs_a != attrs_b:
        keys = sorted(
            k for k in attrs_a.keys() | attrs_b.keys() if attrs_a.get(k) != attrs_b.get(k)
        )
        diffs.append(f"{a.name}: root attributes differ: {keys}")
    arrays_a = dict(ga.arrays())
    arrays_b = dict(gb.arrays())
    if sorted(arrays_a) != sorted(arrays_b):
        diffs.append(f"{a.name}: arrays {sorted(arrays_a)} against {sorted(arrays_b)}")
    for name in sorted(arrays_a.keys() & arrays_b.keys()):
        x, y = arrays_a[name], arrays_b[name]
        if x.metadata.to_dict() != y.metadata.to_dict():
            diffs.append(f"{a.name}/{name}: metadata differ")
        elif not _values_equal(x[...], y[...]):
            diffs.append(f"{a.name}/{name}: values differ")
    return diffs


def compare_results(a: Path, b: Path, volatile: frozenset[str] = VOLATILE) -> list[str]:
    """Differences between the stores of two ``results/`` directories (empty if both hold
    the same stores and :func:`compare_store` finds none in any of them)."""
    stores_a, stores_b = find_stores(a), find_stores(b)
    diffs = []
    if stores_a != stores_b:
        diffs.append(f"stores {stores_a} against {stores_b}")
    for rel in sorted(set(stores_a) & set(stores_b)):
        diffs += compare_store(a / rel, b / rel, volatile)
    return diffs


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: python tests/store_compare.py RESULTS_A RESULTS_B")
    first, second = (Path(arg) for arg in sys.argv[1:])
    found = compare_results(first, second)
    print("\n".join(found) or f"{len(find_stores(first))} stores, all identical")
    sys.exit(1 if found else 0)
