"""Compare every store under two results/ directories, as for a change that must not alter
any result: values bit for bit (NaN = NaN), dtypes, shapes, and attributes apart from the
run's provenance (commit, package tree, CPU, times, checksums).

Both runs need the same FFT plans, e.g. for each of two checkouts A and B:

    CURVAO_FFTW_PLANNER=estimate CURVAO_FFTW_WISDOM=/tmp/wisdom-quick.json \
        A/.venv/bin/python -m snakemake -j2 --snakefile A/Snakefile --directory /tmp/a \
        --configfile A/config/quick.yaml
    python analyses/compare_stores.py /tmp/a/results /tmp/b/results
"""

import sys
from pathlib import Path

import numpy as np
import zarr

SKIP_ATTRS = {
    "created_utc",
    "git_commit",
    "package_tree",
    "curvao_checksums",
    "cpu_model",
    "fft_backend",
    "wall_s",
}


def stores(root: Path):
    for p in sorted(root.rglob("*.zarr")):
        if "work" in p.relative_to(root).parts:
            continue
        if any(q.suffix == ".zarr" for q in p.parents if q != root and root in q.parents):
            continue
        yield p.relative_to(root)


def compare(a: Path, b: Path) -> list[str]:
    ga, gb = zarr.open_group(str(a), mode="r"), zarr.open_group(str(b), mode="r")
    bad = []
    aa = {k: v for k, v in ga.attrs.items() if k not in SKIP_ATTRS}
    ab = {k: v for k, v in gb.attrs.items() if k not in SKIP_ATTRS}
    if aa != ab:
        keys = sorted(k for k in set(aa) | set(ab) if aa.get(k) != ab.get(k))
        bad.append(f"group attrs differ: {keys}")
    na, nb = set(ga.array_keys()), set(gb.array_keys())
    if na != nb:
        bad.append(f"arrays differ: {sorted(na ^ nb)}")
    for name in sorted(na & nb):
        x, y = ga[name], gb[name]
        if x.dtype != y.dtype or x.shape != y.shape:
            bad.append(f"{name}: {x.dtype}{x.shape} vs {y.dtype}{y.shape}")
            continue
        vx, vy = x[...], y[...]
        if vx.dtype.kind in "fc":
            same = np.array_equal(vx, vy, equal_nan=True)
        else:
            same = np.array_equal(vx, vy)
        if not same:
            bad.append(f"{name}: values differ")
        ax = {k: v for k, v in x.attrs.items() if k not in SKIP_ATTRS}
        ay = {k: v for k, v in y.attrs.items() if k not in SKIP_ATTRS}
        if ax != ay:
            bad.append(f"{name}: attrs differ")
    return bad


before, after = Path(sys.argv[1]), Path(sys.argv[2])
names_b, names_a = set(stores(before)), set(stores(after))
ok = True
if names_b != names_a:
    print("stores differ:", sorted(names_b ^ names_a))
    ok = False
for rel in sorted(names_b & names_a):
    bad = compare(before / rel, after / rel)
    print(f"{rel}: {'identical' if not bad else '; '.join(bad)}")
    ok &= not bad
print("ALL IDENTICAL" if ok else "DIFFERENCES")
