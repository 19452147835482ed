"""Calibration of one instrument: its k2, its k3, its defocus law l0(seeing), and what the
law gains over the best fixed defocus (``results/calibration.zarr``).

The paper closes on the point that k2 (Eq. 4) and k3 (Eq. 5) depend on the instrument
(obstruction, sub-aperture layout, N, D) and have to be found by simulation for each
system. This stage gathers, from the stores of a (reduced) run of the pipeline on the
user's system, what a real-time controller needs:

* ``k2`` and ``k3`` with their fit errors and their spreads over realisations (from
  ``fits.zarr`` and ``k3.zarr``);
* the table ``l0(seeing)``: the optimum defocus per seeing (mean and spread over
  realisations), the defocus Eq. 4 gives from the long-exposure theta50 and k2, its
  nearest command matrix of the bank, the gain g0, and the Strehl there;
* the Strehl the law gains over the best *fixed* defocus: per realisation, the mean
  over seeing of the Strehl at the Eq. 4 defocus (best gain per seeing) minus the best,
  over the sweep's defocus values, of the mean over seeing of the Strehl at that
  defocus held fixed (best gain per seeing). Only realisations whose sweep holds every
  (seeing, defocus) enter it (``realizations.sweep_window`` covering the grid).

Pure functions of datasets; the rule script writes the store, the CSV table
(:func:`l0_table_csv`) and the one-page summary (:func:`summary_markdown`).
"""

from __future__ import annotations

import io

import numpy as np
import xarray as xr

from curvao.config.settings import Settings
from curvao.control.bank import snap
from curvao.pipeline.sweep.fits import _summary
from curvao.store.schema import require

__all__ = [
    "CALIBRATION_FITS_VARIABLES",
    "CSV_COLUMNS",
    "SWEEP_STORE_VARIABLES",
    "fixed_defocus_strehl",
    "l0_table_csv",
    "make_calibration_dataset",
    "summary_markdown",
]

#: Variables (and dims) read from ``results/fits.zarr``.
CALIBRATION_FITS_VARIABLES: dict[str, tuple[str, ...]] = {
    "l0": ("realization", "seeing"),
    "g0": ("realization", "seeing"),
    "theta50": ("realization", "seeing"),
    "eq4_abscissa": ("realization", "seeing"),
    "strehl_optimum": ("realization", "seeing"),
    "strehl_eq4": ("realization", "seeing"),
}

#: Variables (and dims) read from ``results/sweep.zarr``.
SWEEP_STORE_VARIABLES: dict[str, tuple[str, ...]] = {
    "strehl": ("realization", "seeing", "defocus", "gain"),
    "done": ("realization", "seeing", "defocus"),
}

#: Columns of the CSV table, in order, with their units.
CSV_COLUMNS: tuple[tuple[str, str], ...] = (
    ("seeing_arcsec", "seeing FWHM at 0.5 um [arcsec]"),
    ("theta50_arcsec", "long-exposure 50 % energy diameter at the science wavelength [arcsec]"),
    ("l0_eq4_m", "defocus of Eq. 4, k2 x abscissa of the mean theta50 [m]"),
    ("l0_bank_m", "nearest command matrix of the bank to l0_eq4_m [m]"),
    ("l0_optimum_m", "best sweep defocus, mean over realisations [m]"),
    ("l0_optimum_spread_m", "its standard deviation over realisations [m]"),
    ("g0", "best integrator gain, mean over realisations"),
    ("strehl_optimum", "Strehl at (l0, g0), mean over realisations"),
    ("strehl_optimum_spread", "its standard deviation over realisations"),
)


def _var(dims, data, units: str, long_name: str) -> tuple:
    return (dims, data, {"units": units, "long_name": long_name})


def fixed_defocus_strehl(sweep: xr.Dataset) -> np.ndarray:
    """Mean over seeing of the best-gain Strehl at each defocus held fixed.

    Parameters
    ----------
    sweep : xarray.Dataset
        ``strehl`` (realization, seeing, defocus, gain) and ``done`` (realization,
        seeing, defocus).

    Returns
    -------
    ndarray, shape (realization, defocus)
        NaN where some seeing of that realisation was not run at that defocus.
    """
    require(sweep, "sweep dataset", SWEEP_STORE_VARIABLES, ordered=False)
    strehl = sweep["strehl"].transpose("realization", "seeing", "defocus", "gain").values
    done = sweep["done"].transpose("realization", "seeing", "defocus").values
    with np.errstate(invalid="ignore"):
        best = np.where(np.isfinite(strehl), strehl, -np.inf).max(axis=-1)  # best gain
    best = np.where(done & np.isfinite(best), best, np.nan)
    return best.mean(axis=1)  # NaN unless every seeing was run at that defocus


def make_calibration_dataset(
    sweep: xr.Dataset, fits: xr.Dataset, k3: xr.Dataset, settings: Settings
) -> xr.Dataset:
    """The calibration of the configured instrument from its sweep, fits and k3 stores.

    Returns
    -------
    xarray.Dataset
        Per seeing: ``theta50``, ``l0_eq4``, ``l0_bank``, ``l0_optimum`` and
        ``l0_optimum_spread``, ``g0``, ``strehl_optimum`` and its spread; per
        realisation: ``strehl_law`` and ``strehl_best_fixed`` (means over seeing),
        ``best_fixed_defocus`` and ``strehl_gained``; ``l0_at_grid_edge`` (seeing), the
        realisations whose optimum lies on the edge of the defocus run; scalars ``k2``, ``k3`` with
        ``*_uncertainty`` and ``*_spread``, ``strehl_gained_mean`` and its spread.
        Attributes: the system (diameter, obstruction, N, rings, focal ratio,
        wavelengths) and the run's size.
    """
    require(fits, "fits dataset", CALIBRATION_FITS_VARIABLES, ordered=False)
    seeing = np.asarray(fits["seeing"].values, dtype=float)
    if not np.allclose(seeing, np.asarray(sweep["seeing"].values, dtype=float), atol=1e-9):
        raise ValueError("calibration: the fits and sweep stores have different seeing values")

    def per_seeing(name: str) -> tuple[np.ndarray, np.ndarray]:
        return _summary(fits[name].transpose("realization", "seeing").values)

    theta50, _ = per_seeing("theta50")
    abscissa, _ = per_seeing("eq4_abscissa")
    l0_opt, l0_spread = per_seeing("l0")
    g0, _ = per_seeing("g0")
    s_opt, s_spread = per_seeing("strehl_optimum")
    k2 = float(fits["k2"].values)
    l0_eq4 = k2 * abscissa
    bank = settings.bank.defocus_values()
    l0_bank = np.where(np.isfinite(l0_eq4), snap(np.nan_to_num(l0_eq4, nan=bank[0]), bank), np.nan)

    fixed = fixed_defocus_strehl(sweep)  # (realization, defocus)
    defocus = np.asarray(sweep["defocus"].values, dtype=float)
    law = fits["strehl_eq4"].transpose("realization", "seeing").values
    law_mean = np.where(np.all(np.isfinite(law), axis=1), np.nanmean(law, axis=1), np.nan)
    has_fixed = np.any(np.isfinite(fixed), axis=1)
    best_j = np.argmax(np.where(np.isfinite(fixed), fixed, -np.inf), axis=1)
    best_fixed = np.where(has_fixed, fixed[np.arange(fixed.shape[0]), best_j], np.nan)
    best_l = np.where(has_fixed, defocus[best_j], np.nan)
    complete = np.all(np.isfinite(fixed), axis=1)  # the whole grid: the true best is in it
    gained = np.where(complete, law_mean - best_fixed, np.nan)
    g_mean, g_spread = _summary(gained[:, None])

    reals = np.asarray(fits["realization"].values)
    ds = xr.Dataset(
        {
            "theta50": _var(
                "seeing", theta50, "arcsec", "long-exposure theta50, mean over realisations"
            ),
            "l0_eq4": _var(
                "seeing", l0_eq4, "m", "defocus of Eq. 4: k2 x abscissa of the mean theta50"
            ),
            "l0_bank": _var("seeing", l0_bank, "m", "command matrix of the bank nearest to l0_eq4"),
            "l0_optimum": _var("seeing", l0_opt, "m", "best sweep defocus, mean over realisations"),
            "l0_optimum_spread": _var(
                "seeing",
                l0_spread,
                "m",
                "l0_optimum, standard deviation over realisations (ddof 1)",
            ),
            "g0": _var("seeing", g0, "1", "best integrator gain, mean over realisations"),
            "strehl_optimum": _var(
                "seeing", s_opt, "1", "Strehl at (l0, g0), mean over realisations"
            ),
            "strehl_optimum_spread": _var(
                "seeing",
                s_spread,
                "1",
                "strehl_optimum, standard deviation over realisations (ddof 1)",
            ),
            "strehl_law": _var(
                "realization",
                law_mean,
                "1",
                "Strehl at the Eq. 4 defocus (best gain), mean over seeing",
            ),
            "strehl_best_fixed": _var(
                "realization",
                best_fixed,
                "1",
                "Strehl of the best defocus held fixed (best gain per seeing), mean over seeing",
            ),
            "best_fixed_defocus": _var("realization", best_l, "m", "that best fixed defocus"),
            "strehl_gained": _var(
                "realization",
                gained,
                "1",
                "strehl_law - strehl_best_fixed (NaN: the sweep of that realisation does "
                "not hold the whole grid)",
            ),
            "strehl_gained_mean": _var(
                (),
                float(g_mean[0]),
                "1",
                "strehl_gained, mean over realisations with the whole grid",
            ),
            "strehl_gained_spread": _var(
                (),
                float(g_spread[0]),
                "1",
                "strehl_gained, standard deviation over those realisations (ddof 1)",
            ),
        },
        coords={
            "seeing": ("seeing", seeing, {"units": "arcsec", "long_name": "seeing FWHM at 0.5 um"}),
            "realization": (
                "realization",
                reals,
                {"units": "1", "long_name": "independent realisation"},
            ),
        },
    )
    if "at_grid_edge" in fits:  # optional: a fits store may not record it
        edge = fits["at_grid_edge"].transpose("realization", "seeing").values.astype(bool)
        ds["l0_at_grid_edge"] = _var(
            "seeing",
            edge.sum(axis=0).astype(np.int64),
            "1",
            "realisations whose optimum at this seeing lies on the edge of the defocus values "
            "run (a bound: the grid should be widened)",
        )
    for name, store in (("k2", fits), ("k3", k3)):
        for suffix, what in (
            ("", "pooled fit"),
            ("_uncertainty", "standard error of the pooled fit"),
            ("_spread", "standard deviation of the per-realisation fits (ddof 1)"),
        ):
            key = name + suffix
            ds[key] = _var(
                (),
                float(store[key].values),
                "1",
                f"{name} (Eq. {4 if name == 'k2' else 5}): {what}",
            )
    tel, wfs = settings.telescope, settings.wfs
    ds.attrs.update(
        {
            "title": "curvao instrument calibration: k2, k3 and the defocus law l0(seeing)",
            "diameter_m": tel.diameter_m,
            "obstruction_m": tel.obstruction_m,
            "focal_ratio": tel.focal_ratio,
            "rings": list(wfs.rings),
            "n_subapertures": wfs.n_subapertures,
            "sensing_wavelength_m": wfs.wavelength_m,
            "science_wavelength_m": settings.loop.science_wavelength_m,
            "loop_rate_hz": settings.loop.rate_hz,
            "iterations": settings.loop.iterations,
            "realizations": int(reals.size),
            "realizations_with_whole_grid": int(np.isfinite(gained).sum()),
        }
    )
    return ds


def l0_table_csv(ds: xr.Dataset) -> str:
    """The defocus law as CSV text: a commented header naming every column and its unit,
    a header row (:data:`CSV_COLUMNS`), then one row per seeing (the form a real-time
    controller loads: look up the seeing, or theta50, and set the defocus)."""
    out = io.StringIO()
    out.write(f"# curvao defocus law: {ds.attrs.get('title', '')}\n")
    out.write(
        f"# k2 = {float(ds['k2']):.4f} +- {float(ds['k2_uncertainty']):.4f} (fit), spread "
        f"{float(ds['k2_spread']):.4f}; k3 = {float(ds['k3']):.4f} +- "
        f"{float(ds['k3_uncertainty']):.4f} (fit), spread {float(ds['k3_spread']):.4f}\n"
    )
    for name, meaning in CSV_COLUMNS:
        out.write(f"# {name}: {meaning}\n")
    out.write(",".join(name for name, _ in CSV_COLUMNS) + "\n")
    columns = {
        "seeing_arcsec": ds["seeing"].values,
        "theta50_arcsec": ds["theta50"].values,
        "l0_eq4_m": ds["l0_eq4"].values,
        "l0_bank_m": ds["l0_bank"].values,
        "l0_optimum_m": ds["l0_optimum"].values,
        "l0_optimum_spread_m": ds["l0_optimum_spread"].values,
        "g0": ds["g0"].values,
        "strehl_optimum": ds["strehl_optimum"].values,
        "strehl_optimum_spread": ds["strehl_optimum_spread"].values,
    }
    for i in range(ds.sizes["seeing"]):  # fixed point: 1 um in defocus, 1e-6 in Strehl
        out.write(",".join(f"{float(columns[name][i]):.6f}" for name, _ in CSV_COLUMNS) + "\n")
    return out.getvalue()


def _pm(ds: xr.Dataset, name: str) -> str:
    return (
        f"{float(ds[name]):.3f} +- {float(ds[name + '_uncertainty']):.3f} (fit error), "
        f"spread over realisations {float(ds[name + '_spread']):.3f}"
    )


def summary_markdown(ds: xr.Dataset) -> str:
    """One page: the system, k2 and k3, the defocus law and what it gains (Markdown)."""
    a = ds.attrs
    n_all, n_whole = a.get("realizations", 0), a.get("realizations_with_whole_grid", 0)
    lines = [
        "# Instrument calibration",
        "",
        f"System: D = {a['diameter_m']:g} m, obstruction {a['obstruction_m']:g} m, "
        f"N = {a['n_subapertures']} sub-apertures on rings {a['rings']}, defocus in an "
        f"f/{a['focal_ratio']:g} beam, sensing at {a['sensing_wavelength_m'] * 1e6:.2f} um, "
        f"Strehl at {a['science_wavelength_m'] * 1e6:.2f} um, {a['loop_rate_hz']:g} Hz loop, "
        f"{a['iterations']} iterations per loop, {n_all} realisations.",
        "",
        f"* k2 (Eq. 4) = {_pm(ds, 'k2')}",
        f"* k3 (Eq. 5) = {_pm(ds, 'k3')}",
    ]
    if n_whole:
        lines.append(
            f"* Strehl gained by the Eq. 4 law over the best fixed defocus, mean over seeing: "
            f"{float(ds['strehl_gained_mean']):+.3f} +- {float(ds['strehl_gained_spread']):.3f} "
            f"(spread over the {n_whole} realisations whose sweep holds the whole grid)"
        )
    else:
        lines.append(
            "* Strehl gained over the best fixed defocus: not available (no realisation's "
            "sweep holds the whole grid; widen realizations.sweep_window)"
        )
    if "l0_at_grid_edge" in ds and int(ds["l0_at_grid_edge"].sum()):
        at = [
            f'{float(ds["seeing"][i]):.2f}" ({int(n)} of {n_all})'
            for i, n in enumerate(ds["l0_at_grid_edge"].values)
            if n
        ]
        lines.append(
            "* **The optimum lies on the edge of the defocus grid** at "
            + ", ".join(at)
            + ": there it is a bound, not an optimum, and it is left out of the k2 fit. "
            "Widen sweep.defocus_m (and bank.defocus_m) to hold it, and run again."
        )
    lines += [
        "",
        "| seeing [arcsec] | theta50 [arcsec] | l0 Eq. 4 [m] | bank [m] | l0 optimum [m] | g0 "
        "| Strehl at optimum |",
        "|---|---|---|---|---|---|---|",
    ]
    for i in range(ds.sizes["seeing"]):
        v = {
            k: float(ds[k].values[i])
            for k in (
                "seeing",
                "theta50",
                "l0_eq4",
                "l0_bank",
                "l0_optimum",
                "l0_optimum_spread",
                "g0",
                "strehl_optimum",
                "strehl_optimum_spread",
            )
        }
        lines.append(
            f"| {v['seeing']:.2f} | {v['theta50']:.3f} | {v['l0_eq4']:.3f} | {v['l0_bank']:.3f} "
            f"| {v['l0_optimum']:.3f} +- {v['l0_optimum_spread']:.3f} | {v['g0']:.2f} "
            f"| {v['strehl_optimum']:.3f} +- {v['strehl_optimum_spread']:.3f} |"
        )
    lines += ["", "The same table, for a real-time controller: `l0_table.csv`.", ""]
    return "\n".join(lines)
