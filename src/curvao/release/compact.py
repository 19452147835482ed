"""Published copies of the bulky arrays of a run, rounded to a stated precision.

A paper-scale run's per-iteration series (Sec. 4: 14 000 iterations of every scenario,
mode and realisation) and its long-exposure images are most of its bytes, yet carry far
more digits than any result resolves: float64 noise-like data compresses to about 6
bytes a value. The published copy of such an array is stored as float32 with its mantissa
rounded to a stated number of bits (round to nearest), which the bit-shuffling compressor
of the stores then packs into 1-2 bytes a value. Everything else is left as it was made:
the coordinates, the sweep, the fits, k3 (which the replay test recomputes bit for bit)
and every summary value (final Strehl, gains, spreads), which the stage computed from
the full-precision series before they were rounded.

With ``b`` bits kept the relative rounding error is at most ``2**-(b + 1)``: 7.6e-6 for
the series (16 bits; float64 values add float32's own 6e-8) and 1.2e-4 for the images
(12 bits, float32 already). The first is 70 times below
the replay tolerance (:data:`curvao.release.replay.CROSS_MACHINE_RTOL`, 5e-4), which is
itself far below the screen-to-screen scatter of the loops.

Each rounded variable records ``rounded_mantissa_bits`` and ``rounded_from_dtype`` in its
attributes, and the store lists them in ``published_rounding``; the store's checksums are
recorded afresh (:func:`curvao.store.zarr_io.write_store`), its provenance is kept.

    python -m curvao.release.compact published/paper      # round, then report the sizes
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import xarray as xr

from curvao.release.ledger import LEDGER, read_ledger, write_ledger
from curvao.store.zarr_io import open_store, write_store

__all__ = [
    "BUDGET_BYTES",
    "ROUNDING",
    "compact_dataset",
    "compact_run",
    "compact_store",
    "round_mantissa",
    "rounding_record",
    "run_bytes",
]

#: Mantissa bits kept in the published copy, per store name and variable.
ROUNDING: dict[str, dict[str, int]] = {
    "adaptive": {"strehl": 16, "strehl_running": 16, "residual_rms": 16, "mirror_variance": 16},
    "magnitude_scan": {"strehl": 16, "strehl_running": 16, "residual_rms": 16},
    "longexposure": {"image": 12},
}

#: Bytes allowed for a published run directory (stores, figures, ledger, manifest).
BUDGET_BYTES = 25_000_000

_FLOAT32_MANTISSA = 23


def round_mantissa(values: np.ndarray, bits: int) -> np.ndarray:
    """Values as float32 with all but ``bits`` bits of the mantissa rounded away.

    Rounds to nearest (ties away from zero in the magnitude), so the relative error of
    a finite value is at most ``2**-(bits + 1)``; zeros, infinities and NaN pass through.
    A value that rounds past the largest float32 becomes infinite, as a cast would.

    Parameters
    ----------
    values : array_like
        Real values (any float or integer dtype).
    bits : int
        Mantissa bits kept, 1 to 23 (23 keeps float32 as it is).

    Returns
    -------
    numpy.ndarray
        float32, same shape.
    """
    if not 1 <= int(bits) <= _FLOAT32_MANTISSA:
        raise ValueError(f"mantissa bits must be 1 to {_FLOAT32_MANTISSA}, got {bits!r}")
    out = np.array(values, dtype=np.float32, copy=True)
    drop = _FLOAT32_MANTISSA - int(bits)
    if drop == 0:
        return out
    raw = out.view(np.uint32)
    finite = np.isfinite(out)
    half = np.uint32(1 << (drop - 1))
    keep = np.uint32((0xFFFFFFFF << drop) & 0xFFFFFFFF)
    raw[finite] = (raw[finite] + half) & keep
    return out


def compact_dataset(ds: xr.Dataset, rounding: Mapping[str, int]) -> xr.Dataset:
    """``ds`` with the data variables of ``rounding`` rounded by :func:`round_mantissa`.

    A variable already rounded to the same bits is left as it is, one rounded to more
    bits is rounded again (the error bound is then the sum of both roundings'); names not
    in ``ds`` are skipped. Each rounded variable is computed (in memory) and keeps the chunks it
    had; the others are left as they are (lazy, if ``ds`` is).

    Raises
    ------
    ValueError
        If a named variable is not a real floating-point array, or was rounded before to
        fewer bits than asked now (rounding cannot give the digits back).
    """
    out = ds.copy(deep=False)
    done: dict[str, int] = dict(ds.attrs.get("published_rounding") or {})
    for name, bits in rounding.items():
        if name not in ds.data_vars:
            continue
        var = ds[name]
        if var.dtype.kind != "f":
            raise ValueError(f"{name!r}: only floating-point arrays are rounded, not {var.dtype}")
        before = var.attrs.get("rounded_mantissa_bits")
        if before is not None and int(before) < int(bits):
            raise ValueError(
                f"{name!r} was rounded to {before} mantissa bits already; it cannot be "
                f"brought back to {bits}"
            )
        if before is not None and int(before) == int(bits):
            continue
        rounded = var.copy(data=round_mantissa(np.asarray(var.values), bits))
        if var.chunks is not None:
            rounded = rounded.chunk(dict(zip(var.dims, var.chunks, strict=True)))
        rounded.attrs.update(
            rounded_mantissa_bits=int(bits),
            rounded_from_dtype=str(var.attrs.get("rounded_from_dtype", var.dtype)),
        )
        out[name] = rounded
        done[name] = int(bits)
    if done:
        out.attrs["published_rounding"] = dict(sorted(done.items()))
    return out


def _file_bytes(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def compact_store(path: str | os.PathLike, rounding: Mapping[str, int] | None = None) -> bool:
    """Round the bulky arrays of one store in place; returns whether it was rewritten.

    ``rounding`` defaults to :data:`ROUNDING` for the store's name (``adaptive.zarr``
    -> ``"adaptive"``). The store is verified against its checksums first and rewritten
    atomically, so a reader sees the old store or the new one.
    """

    path = Path(path)
    rules = ROUNDING.get(path.name.removesuffix(".zarr"), {}) if rounding is None else rounding
    if not rules:
        return False
    ds = open_store(path)
    try:
        pending = [
            n
            for n, bits in rules.items()
            if n in ds.data_vars and ds[n].attrs.get("rounded_mantissa_bits") != int(bits)
        ]
        out = compact_dataset(ds, rules)  # raises on a store rounded too coarsely before
        if pending:
            # written to a temporary store, then renamed over the old one: the lazy
            # variables are read from the old store before it is replaced
            write_store(out, path)
    finally:
        ds.close()
    return bool(pending)


def run_bytes(dest: str | os.PathLike) -> dict[str, int]:
    """Bytes of every top-level entry of a run directory (stores, ``parts``, ``figures``,
    files), and their ``total``."""
    dest = Path(dest)
    sizes = {p.name: _file_bytes(p) for p in sorted(dest.iterdir()) if not p.name.startswith(".")}
    sizes["total"] = sum(sizes.values())
    return sizes


def rounding_record(dest: str | os.PathLike) -> dict[str, dict[str, int]]:
    """The rounding of every final store of a run directory, ``{store: {variable: bits}}``
    (from each store's ``published_rounding``; stores never rounded are left out)."""
    import zarr

    record = {}
    for path in sorted(Path(dest).glob("*.zarr")):
        rounding = zarr.open_group(path, mode="r").attrs.get("published_rounding")
        if rounding:
            record[path.name] = dict(rounding)
    return record


def compact_run(dest: str | os.PathLike) -> list[str]:
    """Round the bulky arrays of every final store of a run directory (:data:`ROUNDING`),
    note the rounding in the ledger entry of each store rewritten and, if the run has a
    manifest, record there the rounding of every store (``published_rounding``) and the
    directory's bytes apart from the manifest itself (``published_bytes``).

    Returns
    -------
    list of str
        The stores rewritten now.
    """
    dest = Path(dest)
    rewritten = [
        f"{name}.zarr" for name in ROUNDING if (dest / f"{name}.zarr").exists()
        and compact_store(dest / f"{name}.zarr")
    ]  # fmt: skip

    if rewritten and (dest / LEDGER).exists():
        ledger = read_ledger(dest)
        for key in rewritten:
            if key in ledger:
                ledger[key]["rounded_mantissa_bits"] = ROUNDING[key.removesuffix(".zarr")]
        write_ledger(dest, ledger)
    manifest_path = dest / "manifest.json"
    if manifest_path.exists():
        manifest = json.loads(manifest_path.read_text())
        manifest["published_rounding"] = rounding_record(dest)
        sizes = run_bytes(dest)
        manifest["published_bytes"] = sizes["total"] - sizes["manifest.json"]
        tmp = manifest_path.with_name(f".{manifest_path.name}.tmp")
        tmp.write_text(json.dumps(manifest, indent=1) + "\n")
        tmp.replace(manifest_path)
    return rewritten


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m curvao.release.compact",
        description="Round the bulky arrays of a run directory's final stores for publication "
        "and report its size against the budget.",
    )
    parser.add_argument("dest", type=Path, help="run directory (e.g. published/paper)")
    parser.add_argument(
        "--check", action="store_true", help="only report the sizes; exit 1 over the budget"
    )
    args = parser.parse_args(argv)
    if not args.dest.is_dir():
        parser.error(f"{args.dest}: no such run directory")
    if not args.check:
        for name in compact_run(args.dest):
            print(f"rounded {args.dest / name}")
    sizes = run_bytes(args.dest)
    for name, size in sizes.items():
        print(f"{size / 1e6:9.2f} MB  {name}")
    over = sizes["total"] > BUDGET_BYTES
    print(f"budget {BUDGET_BYTES / 1e6:.0f} MB: {'over' if over else 'within'}")
    return int(over and args.check)


if __name__ == "__main__":
    raise SystemExit(main())
