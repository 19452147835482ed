"""Readable text summaries of curvao stores (the ``curvao show`` command).

:func:`summarize` describes any store: provenance, dimensions with their coordinate ranges
and units, every variable with its dimensions, units, long name and range, and the key
numbers of the known stores (sweep completion and best points, theta50, l0 and k2, modes
kept per defocus). :func:`format_variable` prints the values of one variable. :func:`run`
is the command behind ``curvao show STORE [--var NAME] [--verify]``.

Every store is checked against the checksums recorded when it was written
(:func:`curvao.store.integrity.verify_store`): the summary says whether they match, a damaged store
is flagged (its damaged variables are listed, not summarised) and ``--verify`` prints the
check alone.

Statistics are NaN-aware: NaN marks values not computed yet (an unfinished sweep), so
ranges are over the finite values and the NaN count is given separately.
"""

from __future__ import annotations

import math
import sys
import textwrap
from collections.abc import Sequence
from typing import TYPE_CHECKING, TextIO

import dask
import numpy as np
import xarray as xr

from curvao.store.integrity import CHECKSUMS_ATTR, is_work_store, verify_store
from curvao.store.zarr_io import open_store

if TYPE_CHECKING:
    from curvao.store.integrity import Verification

__all__ = ["format_variable", "run", "summarize"]

#: Arrays up to this many elements are printed in full by :func:`format_variable`.
FULL_PRINT_SIZE = 400

_PROVENANCE = ("curvao_version", "config_hash", "stage", "stage_hash", "seed", "created_utc")


def _num(value: float) -> str:
    """Compact number: 4 significant digits, NaN as ``nan``."""
    if isinstance(value, bool | np.bool_):
        return str(bool(value))
    if isinstance(value, int | np.integer):
        return str(int(value))
    value = float(value)
    if math.isnan(value):
        return "nan"
    return f"{value:.4g}"


def _units(da: xr.DataArray) -> str:
    units = da.attrs.get("units")
    return f"[{units}]" if units is not None else "[no units]"


def _table(headers: Sequence[str], rows: Sequence[Sequence[str]], indent: str = "  ") -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(headers)]
    lines = [indent + "  ".join(h.ljust(w) for h, w in zip(headers, widths, strict=True))]
    lines += [
        indent + "  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) for row in rows
    ]
    return "\n".join(line.rstrip() for line in lines)


def _stats(da: xr.DataArray):
    """Lazy statistics of a variable: what :func:`_describe_values` needs, to compute at once."""
    kind = da.dtype.kind
    if kind == "b":
        return {"true": da.sum()}
    if kind in "iu":
        return {"min": da.min(), "max": da.max()}
    if kind in "fc":
        mag = abs(da) if kind == "c" else da
        finite = np.isfinite(mag)
        return {
            "finite": finite.sum(),
            "min": mag.where(finite, np.inf).min(),
            "max": mag.where(finite, -np.inf).max(),
        }
    return {}


def _describe_values(da: xr.DataArray, stats: dict) -> str:
    size = int(da.size)
    kind = da.dtype.kind
    if size == 0:
        return "empty"
    if kind == "b":
        true = int(stats["true"])
        return f"{true} of {size} True ({100 * true / size:.0f} %)"
    if kind in "iu":
        lo, hi = int(stats["min"]), int(stats["max"])
        return str(lo) if lo == hi else f"{lo} .. {hi}"
    if kind in "fc":
        finite = int(stats["finite"])
        prefix = "|z| " if kind == "c" else ""
        if finite == 0:
            return "all NaN (not computed yet)" if size > 1 else "nan"
        lo, hi = float(stats["min"]), float(stats["max"])
        text = prefix + (_num(lo) if lo == hi else f"{_num(lo)} .. {_num(hi)}")
        if finite < size:
            text += f"  ({size - finite} of {size} NaN)"
        return text
    values = np.asarray(da.values).ravel()
    shown = ", ".join(str(v) for v in values[:6])
    return shown + (", ..." if values.size > 6 else "")


def _coordinate_range(coord: xr.DataArray, units: bool = True) -> str:
    values = np.asarray(coord.values)
    unit = f" {coord.attrs['units']}" if units and "units" in coord.attrs else ""
    if values.size == 0:
        return "empty"
    if values.dtype.kind in "iuf" and values.ndim <= 1:
        values = values.ravel()
        if values.size == 1:
            return f"{_num(values[0])}{unit}"
        lo, hi = values.min(), values.max()
        text = f"{_num(lo)} .. {_num(hi)}{unit}"
        steps = np.diff(values.astype(float))
        if np.allclose(steps, steps[0], rtol=1e-6, atol=1e-12):
            text += f", step {_num(steps[0])}"
        return text
    shown = ", ".join(str(v) for v in values.ravel()[:8])
    return shown + (", ..." if values.size > 8 else "")


def _provenance(ds: xr.Dataset) -> list[str]:
    a = ds.attrs
    parts = [f"{key} {a[key]}" for key in _PROVENANCE if key in a]
    return textwrap.wrap("provenance: " + ", ".join(parts), 96, subsequent_indent="  ")


def _integrity(found: Verification) -> list[str]:
    if found.ok:
        return [f"integrity: checksums of {found.checked} arrays and of the attributes match"]
    if found.status == "unchecked":
        return [f"integrity: not checked: {found.message().splitlines()[0]}"]
    lines = ["integrity: DAMAGED (this summary leaves the damaged variables out)"]
    return lines + [f"  {problem}" for problem in found.problems]


def _other_attrs(ds: xr.Dataset) -> list[str]:

    rest = {k: v for k, v in ds.attrs.items() if k not in (*_PROVENANCE, CHECKSUMS_ATTR)}
    if not rest:
        return []
    lines = ["attributes"]
    for key, value in rest.items():
        text = str(value)
        if len(text) > 80:
            text = text[:77] + "..."
        lines.append(f"  {key}: {text}")
    return lines


def _values(ds: xr.Dataset, name: str) -> np.ndarray:
    return np.asarray(ds[name].values, dtype=float)


def _key_numbers(ds: xr.Dataset) -> list[str]:
    """Key numbers of the known stores, found by their variables."""
    out: list[str] = []
    names = set(ds.variables)
    seeing = _values(ds, "seeing") if "seeing" in ds.coords else None

    if "k2" in names:
        k2 = float(ds["k2"].values)
        unc = float(ds["k2_uncertainty"].values) if "k2_uncertainty" in names else math.nan
        used = ""
        if "in_fit" in names:
            in_fit = np.asarray(ds["in_fit"].values, dtype=bool)
            used = f", fit to {in_fit.sum()} of {in_fit.size} points"
        out.append(f"  k2 = {_num(k2)} +- {_num(unc)}{used}  (paper: 0.68 +- 0.07)")
        if "k2_spread" in names and "realization" in ds.dims:
            out.append(
                f"  k2 over {ds.sizes['realization']} realisations: sd "
                f"{_num(float(ds['k2_spread'].values))} (each: "
                + ", ".join(_num(v) for v in _values(ds, "k2_realization"))
                + ")"
            )
    if "k3" in names:
        k3 = float(ds["k3"].values)
        unc = float(ds["k3_uncertainty"].values) if "k3_uncertainty" in names else math.nan
        out.append(f"  k3 = {_num(k3)} +- {_num(unc)}  (paper: 1.2 +- 0.1)")
        if "k3_spread" in names and "realization" in ds.dims:
            spread = float(ds["k3_spread"].values)
            out.append(f"  k3 sd over {ds.sizes['realization']} realisations: {_num(spread)}")
    if "constant_defocus" in names and "policy" in ds.coords:
        held_da = ds["constant_defocus"]
        where = ""
        if "realization" in held_da.dims:
            held_da, where = held_da.isel(realization=0), " (realisation 0)"
        held = ", ".join(
            f"{p} {_num(v)} m"
            for p, v in zip(ds["policy"].values, np.asarray(held_da.values, float), strict=True)
        )
        out.append(f"  defocus held constant{where}: {held}")

    per_seeing = [
        ("l0", "l0 [m]"),
        ("g0", "g0"),
        ("strehl_optimum", "Strehl at l0"),
        ("defocus_eq4", "Eq. 4 l [m]"),
        ("strehl_eq4", "Strehl at Eq. 4 l"),
        ("theta50", "theta50 [arcsec]"),
        ("theta50_reference", "Kolmogorov theta50 [arcsec]"),
    ]
    columns = []
    for n, label in per_seeing:
        if n not in names:
            continue
        if ds[n].dims == ("seeing",):
            columns.append((label, [_num(v) for v in _values(ds, n)]))
        elif ds[n].dims == ("realization", "seeing"):
            values = _values(ds, n)
            mean = np.nanmean(values, axis=0) if values.shape[0] else values[0]
            sd = np.nanstd(values, axis=0, ddof=1) if values.shape[0] > 1 else None
            cells = [
                _num(m) if sd is None else f"{_num(m)} +- {_num(d)}"
                for m, d in zip(mean, mean if sd is None else sd, strict=True)
            ]
            unit = "" if sd is None else f" (mean +- sd of {values.shape[0]})"
            columns.append((label + unit, cells))
    if seeing is not None and columns:
        rows = [[_num(s), *(col[i] for _, col in columns)] for i, s in enumerate(seeing)]
        out.append("  per seeing:")
        out.append(_table(["seeing [arcsec]", *(label for label, _ in columns)], rows, "    "))

    if "done" in names and "strehl" in names:
        done = np.asarray(ds["done"].values, dtype=bool)
        if ds["done"].dims[:1] == ("realization",):
            out.append(
                f"  sweep done: realisation 0 {done[0].sum()} of {done[0].size} (seeing, "
                f"defocus) tasks ({100 * done[0].mean():.0f} %); the other "
                f"{done.shape[0] - 1} realisations {done[1:].sum()} tasks (defocus windows)"
            )
        else:
            out.append(
                f"  sweep done: {done.sum()} of {done.size} (seeing, defocus) tasks "
                f"({100 * done.mean():.0f} %)"
            )
    if "diverged" in names:
        diverged = np.asarray(ds["diverged"].values, dtype=bool)
        out.append(f"  diverged loops: {diverged.sum()} of {diverged.size}")
    strehl_dims = ds["strehl"].dims if "strehl" in names else ()
    if strehl_dims in (("seeing", "defocus", "gain"), ("realization", "seeing", "defocus", "gain")):
        strehl = _values(ds, "strehl")
        if strehl.ndim == 4:
            strehl = strehl[0]  # realisation 0: the whole grid
        defocus, gain = _values(ds, "defocus"), _values(ds, "gain")
        rows = []
        for i, s in enumerate(_values(ds, "seeing")):
            flat = strehl[i].ravel()
            if not np.isfinite(flat).any():
                rows.append([_num(s), "-", "-", "-"])
                continue
            best = int(np.nanargmax(flat))
            j, k = np.unravel_index(best, strehl.shape[1:])
            rows.append([_num(s), _num(flat[best]), _num(defocus[j]), _num(gain[k])])
        which = " of realisation 0" if len(strehl_dims) == 4 else ""
        out.append(f"  best point per seeing{which} (over the finished loops):")
        out.append(_table(["seeing [arcsec]", "Strehl", "l [m]", "g"], rows, "    "))

    if "modes_kept" in names and ds["modes_kept"].dims == ("defocus",):
        pairs = ", ".join(
            f"{_num(d)} m: {int(m)}"
            for d, m in zip(_values(ds, "defocus"), ds["modes_kept"].values, strict=True)
        )
        out += textwrap.wrap(
            "modes kept per defocus: " + pairs, 96, initial_indent="  ", subsequent_indent="    "
        )
    return ["key numbers", *out] if out else []


def summarize(ds: xr.Dataset, path: str, integrity: Verification | None = None) -> str:
    """A readable text summary of a curvao store.

    Parameters
    ----------
    ds : xarray.Dataset
        The store's dataset (lazy or loaded), e.g. from :func:`curvao.store.zarr_io.open_store`.
    path : str
        Path shown in the first line.
    integrity : curvao.store.integrity.Verification, optional
        What :func:`curvao.store.integrity.verify_store` found: reported after the provenance, and
        the variables it found damaged are listed without being read.

    Returns
    -------
    str
        Several lines: path and stage, provenance, dimensions (size, coordinate range with
        units), coordinates that are not dimensions, variables (dims, units, long name and
        range over finite values, NaN count; count of True for booleans), other attributes,
        and the key numbers of the known stores (k2 +- its uncertainty and the per-seeing
        l0, g0, Strehl and Eq. 4 defocus of ``fits.zarr``; theta50 of
        ``longexposure.zarr``; completion, divergences and best point per seeing of
        ``sweep.zarr``; modes kept per defocus of ``bank.zarr``).
    """
    lines = [f"{path}  (curvao store, stage {ds.attrs.get('stage', '?')!r})", *_provenance(ds)]
    if integrity is not None:
        lines += _integrity(integrity)
        damaged = [name for name in integrity.damaged if name in ds.variables]
        ds = ds.drop_vars(damaged)

    lines.append("dimensions")
    dim_rows = []
    for dim, size in ds.sizes.items():
        if dim in ds.coords:
            coord = ds[dim]
            dim_rows.append(
                [str(dim), str(size), _units(coord), _coordinate_range(coord, units=False),
                 coord.attrs.get("long_name", "")]
            )  # fmt: skip
        else:
            dim_rows.append([str(dim), str(size), "", "(no coordinate: index 0..n-1)", ""])
    if dim_rows:
        lines.append(_table(["name", "size", "units", "values", "long_name"], dim_rows))
    else:
        lines.append("  (none)")

    other_coords = [c for c in ds.coords if c not in ds.dims]
    if other_coords:
        lines.append("coordinates")
        rows = [
            [str(c), f"({', '.join(map(str, ds[c].dims))})", _units(ds[c]),
             _coordinate_range(ds[c]), ds[c].attrs.get("long_name", "")]
            for c in other_coords
        ]  # fmt: skip
        lines.append(_table(["name", "dims", "units", "values", "long_name"], rows))

    names = list(ds.data_vars)
    stats = dask.compute([_stats(ds[n]) for n in names])[0]
    lines.append("variables")
    if names:
        rows = [
            [str(n), f"({', '.join(map(str, ds[n].dims))})", str(ds[n].dtype), _units(ds[n]),
             _describe_values(ds[n], st), ds[n].attrs.get("long_name", "")]
            for n, st in zip(names, stats, strict=True)
        ]  # fmt: skip
        lines.append(_table(["name", "dims", "dtype", "units", "range", "long_name"], rows))
    else:
        lines.append("  (none)")

    lines += _other_attrs(ds)
    lines += _key_numbers(ds)
    return "\n".join(lines) + "\n"


def format_variable(ds: xr.Dataset, name: str, full_size: int = FULL_PRINT_SIZE) -> str:
    """The values of one variable or coordinate of a store, as text.

    Parameters
    ----------
    ds : xarray.Dataset
        The store's dataset.
    name : str
        A data variable or coordinate of ``ds``.
    full_size : int
        Arrays with at most this many elements are printed in full (labelled by their
        coordinates); larger ones are summarised (range, then NumPy's abbreviated print).

    Returns
    -------
    str

    Raises
    ------
    KeyError
        If ``ds`` has no variable or coordinate ``name`` (the message lists those it has).
    """
    if name not in ds.variables:
        known = ", ".join(sorted(str(v) for v in ds.variables))
        raise KeyError(f"no variable {name!r} in this store (it has: {known})")
    da = ds[name]
    head = (
        f"{name} ({', '.join(map(str, da.dims))}) {da.dtype} {_units(da)}  "
        f"{da.attrs.get('long_name', '')}".rstrip()
    )
    lines = [head]
    desc = _describe_values(da, dask.compute(_stats(da))[0])
    lines.append(f"range: {desc}")
    if da.ndim == 0:
        lines.append(f"value: {da.values.item()}")
    elif da.size <= full_size:
        da = da.load()
        if da.ndim == 1:
            text = da.to_pandas().to_string()
        elif da.ndim == 2:
            text = da.to_pandas().to_string()
        else:
            text = da.to_series().to_string()
        lines.append(text)
    else:
        with np.printoptions(threshold=50, edgeitems=3, precision=4):
            lines.append(np.array2string(np.asarray(da.values)))
        sel = ", ".join(f"{d}=..." for d in da.dims)
        lines.append(
            f"({da.size} values; slice it in Python: "
            f"curvao.store.zarr_io.open_store(path)[{name!r}].sel({sel}))"
        )
    return "\n".join(lines) + "\n"


def run(
    path: str,
    var: str | None = None,
    out: TextIO | None = None,
    err: TextIO | None = None,
    verify: bool = False,
) -> int:
    """``curvao show``: print the summary of a store, or one variable's values.

    Parameters
    ----------
    path : str
        The store.
    var : str, optional
        Print this variable's values instead of the summary.
    out, err : text streams, optional
        Where the text and the error messages go (default: standard output and error).
    verify : bool
        Only check the store against its checksums and print what was found.

    Returns
    -------
    int
        Exit status: 0; 1 if the store is damaged (or, with ``verify``, records no
        checksums); 2 if the path is missing, is not a curvao store, or has no variable
        ``var``.
    """

    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    try:
        ds = open_store(path, verify=False)
        found = verify_store(path)
    except (FileNotFoundError, ValueError) as error:
        print(f"curvao show: {error}", file=err)
        return 2
    try:
        if verify:
            print(found.message(), file=out if found.ok else err)
            return 0 if found.ok else 1
        if not (found.ok or is_work_store(path)):
            print(f"curvao show: warning: {found.message()}", file=err)
        if var is None:
            out.write(summarize(ds, str(path), found))
        elif var in found.damaged:
            print(f"curvao show: {found.message()}", file=err)
            return 1
        else:
            out.write(format_variable(ds, var))
    except KeyError as error:
        print(f"curvao show: {error.args[0]}", file=err)
        return 2
    finally:
        ds.close()
    return 1 if found.status == "damaged" else 0
