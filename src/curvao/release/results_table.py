"""The paper's headline numbers beside curvao's, read from the stores of a run.

:func:`headline_numbers` reads the stores of one run directory (``sweep.zarr``,
``fits.zarr``, ``k3.zarr``, ``adaptive.zarr``, ``magnitude_scan.zarr`` where present) and
returns one :class:`Headline` per quantity of the paper's abstract and figures: the
paper's value and curvao's, as mean +- standard deviation over the realisations that have
it (ddof 1), with the fit's own standard error for k2 and k3. :func:`markdown_table` puts
several runs (e.g. the published paper-scale run and a quick run) side by side:

    python -m curvao.release.results_table published/paper results  # paper-scale, quick

A quantity a run does not have (a defocus off its grid, a scenario it did not run) reads
"-". A value read at a grid seeing other than the quantity's (the paper-scale grid has
0.77" and 0.83" either side of 0.8"; midway, the lower is taken) names that seeing.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from curvao.store.zarr_io import open_store

__all__ = ["Headline", "headline_numbers", "markdown_table", "mean_spread"]

#: The paper's values (abstract, Sec. 3-4, Figs. 2-6).
PAPER = {
    "strehl_0.2_l0.2": "0.94",
    "strehl_0.2_l0.6": "0.87",
    "strehl_0.2_l1.1": "0.83",
    "strehl_0.8_opt": "~0.5",
    "l0_0.2": "~0.2 m (Fig. 2)",
    "l0_0.8": "(Fig. 2)",
    "l0_1.4": "(Fig. 2)",
    "k2": "0.68 +- 0.07",
    "k3": "1.2 +- 0.1",
    "fig4": "~0.45 / breaks down",
    "fig5": "~0.5 / unstable",
    "fig6_5": "no gain (large constant l as good)",
    "fig6_9": "adjusting better",
    "fig6_11": "adjusting better",
}

LABELS = {
    "strehl_0.2_l0.2": 'Strehl at 0.2", l = 0.2 m (best gain)',
    "strehl_0.2_l0.6": 'Strehl at 0.2", l = 0.6 m (best gain)',
    "strehl_0.2_l1.1": 'Strehl at 0.2", l = 1.1 m (best gain)',
    "strehl_0.8_opt": 'Strehl at the 0.8" optimum (l0, g0)',
    "l0_0.2": 'l0 at 0.2" [m]',
    "l0_0.8": 'l0 at 0.8" [m]',
    "l0_1.4": 'l0 at 1.4" [m]',
    "k2": "k2 (Eq. 4): pooled fit; spread of the realisations' fits",
    "k3": "k3 (Eq. 5): pooled fit; spread of the realisations' fits",
    "fig4": "Fig. 4 rising seeing: final Strehl, adjusted / held",
    "fig5": "Fig. 5 random seeing: final Strehl, adjusted / held",
    "fig6_5": "Fig. 6, magnitude 5: Strehl gained by adjusting",
    "fig6_9": "Fig. 6, magnitude 9: Strehl gained by adjusting",
    "fig6_11": "Fig. 6, magnitude 11: Strehl gained by adjusting",
}


@dataclass(frozen=True)
class Headline:
    """One quantity: its key, label, the paper's value and curvao's (text)."""

    key: str
    label: str
    paper: str
    curvao: str


def mean_spread(values, digits: int = 3) -> str:
    """``"m +- s (n = N)"`` of the finite values (s: sample standard deviation); one value
    alone is given as it is; none reads ``"-"``."""
    v = np.asarray(values, dtype=float).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        return "-"
    if v.size == 1:
        return f"{v[0]:.{digits}f} (n = 1)"
    return f"{np.mean(v):.{digits}f} +- {np.std(v, ddof=1):.{digits}f} (n = {v.size})"


def _nearest(coord: xr.DataArray, value: float, tol: float) -> int | None:
    """Index of the coordinate value nearest ``value`` within ``tol``; of two equally near
    (``value`` midway between grid points), the lower one."""
    c = np.asarray(coord.values, dtype=float)
    k = int(np.lexsort((c, np.round(np.abs(c - value), 9)))[0])  # nearest, then lower
    return k if abs(c[k] - value) <= tol else None


def _at_seeing(text: str, seeing: float, wanted: float) -> str:
    """``text`` with the grid seeing it was read at, when that is not ``wanted``."""
    if text == "-" or abs(seeing - wanted) < 5e-3:
        return text
    return f'{text} at {seeing:.2f}"'


def _sweep_numbers(sweep: xr.Dataset) -> dict[str, str]:
    out = {}
    i = _nearest(sweep["seeing"], 0.2, 0.02)
    for lval in (0.2, 0.6, 1.1):
        key = f"strehl_0.2_l{lval}"
        j = _nearest(sweep["defocus"], lval, 1e-6)
        if i is None or j is None:
            out[key] = "-"
            continue
        strehl = sweep["strehl"].transpose("realization", "seeing", "defocus", "gain").values
        cell = strehl[:, i, j, :]
        finite = np.isfinite(cell)
        best = np.full(cell.shape[0], np.nan)  # best gain per realisation that ran the cell
        has = finite.any(axis=1)
        best[has] = np.max(np.where(finite, cell, -np.inf), axis=1)[has]
        out[key] = mean_spread(best)
    return out


def _fits_numbers(fits: xr.Dataset) -> dict[str, str]:
    out = {}
    seeing = np.asarray(fits["seeing"].values, dtype=float)
    at = {s: _nearest(fits["seeing"], s, 0.03) for s in (0.2, 0.8, 1.4)}

    def read(name: str, s: float, digits: int = 3) -> str:
        i = at[s]
        if i is None:
            return "-"
        return _at_seeing(mean_spread(fits[name].isel(seeing=i).values, digits), seeing[i], s)

    for s in at:
        out[f"l0_{s}"] = read("l0", s, 2)
    out["strehl_0.8_opt"] = read("strehl_optimum", 0.8)
    out["k2"] = _fit_text(fits, "k2")
    return out


def _fit_text(ds: xr.Dataset, name: str) -> str:
    value = float(ds[name].values) if name in ds else float("nan")
    if not np.isfinite(value):
        return "-"
    err = float(ds[f"{name}_uncertainty"].values)
    text = f"{value:.3f} +- {err:.3f}"
    spread = float(ds[f"{name}_spread"].values) if f"{name}_spread" in ds else float("nan")
    n = int(ds.sizes.get("realization", 1))
    if np.isfinite(spread):
        text += f"; spread {spread:.2g} (n = {n})"
    return text


def _scenario(ds: xr.Dataset, figure: int, magnitude: float | None = None) -> int | None:
    fig = np.asarray(ds["figure"].values)
    hits = np.flatnonzero(fig == figure)
    if magnitude is not None:
        mags = np.asarray(ds["magnitude"].values, dtype=float)
        hits = [k for k in hits if abs(mags[k] - magnitude) < 1e-9]
    return int(hits[0]) if len(hits) else None


def _adaptive_numbers(ds: xr.Dataset) -> dict[str, str]:
    out = {}
    final = ds["strehl_final"].transpose("realization", "scenario", "mode")
    modes = [str(m) for m in ds["mode"].values]
    for figure in (4, 5):
        k = _scenario(ds, figure)
        if k is None:
            out[f"fig{figure}"] = "-"
            continue
        adjusted = mean_spread(final.values[:, k, modes.index("adjusted")])
        held = mean_spread(final.values[:, k, modes.index("held")])
        out[f"fig{figure}"] = f"{adjusted} / {held}"
    for mag in (5.0, 9.0, 11.0):
        k = _scenario(ds, 6, mag)
        key = f"fig6_{mag:g}"
        out[key] = (
            "-"
            if k is None
            else mean_spread(ds["strehl_gained"].transpose("realization", "scenario").values[:, k])
        )
    return out


def headline_numbers(run_dir: str | Path) -> list[Headline]:
    """The headline quantities of the run in ``run_dir`` (its ``results/`` or a published
    run directory), in the order of :data:`LABELS`."""

    run_dir = Path(run_dir)
    values: dict[str, str] = {}
    readers = (
        ("sweep.zarr", _sweep_numbers),
        ("fits.zarr", _fits_numbers),
        ("adaptive.zarr", _adaptive_numbers),
    )
    for name, read in readers:
        if (run_dir / name).exists():
            values.update(read(open_store(run_dir / name).load()))
    if (run_dir / "k3.zarr").exists():
        values["k3"] = _fit_text(open_store(run_dir / "k3.zarr").load(), "k3")
    return [Headline(k, LABELS[k], PAPER[k], values.get(k, "-")) for k in LABELS]


def markdown_table(runs: dict[str, str | Path]) -> str:
    """A Markdown table: quantity, paper, then one column per run (``{title: run_dir}``)."""
    columns = {title: headline_numbers(path) for title, path in runs.items()}
    head = "| quantity | paper | " + " | ".join(columns) + " |"
    rule = "| --- | --- | " + " | ".join("---" for _ in columns) + " |"
    rows = []
    for k, label in enumerate(LABELS.values()):
        first = next(iter(columns.values()))[k]
        cells = " | ".join(col[k].curvao for col in columns.values())
        rows.append(f"| {label} | {first.paper} | {cells} |")
    return "\n".join([head, rule, *rows])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m curvao.release.results_table",
        description="The paper's headline numbers beside those of curvao runs (Markdown).",
    )
    parser.add_argument("runs", nargs="+", type=Path, help="run directories (stores inside)")
    parser.add_argument("--titles", nargs="*", default=None, help="column titles")
    args = parser.parse_args(argv)
    titles = args.titles or [str(p) for p in args.runs]
    if len(titles) != len(args.runs):
        parser.error("give one title per run directory")
    print(markdown_table(dict(zip(titles, args.runs, strict=True))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
