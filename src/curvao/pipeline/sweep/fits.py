"""Sec. 3 law of the defocus: k2 of Eq. 4 and the fits store (``results/fits.zarr``).

Pure functions on xarray datasets (no file access); the stores are read and written by
``workflow/scripts/build_fits.py``. The optimum per seeing and the constant-defocus curves
come from :mod:`curvao.pipeline.sweep.optimum`.

* :func:`eq4_abscissa` and :func:`fit_through_origin`: Eq. 4 of the paper,
  ``l0 = k2 (lambda_I / lambda_S)^(1/5) f^2 sqrt(N) / D * theta50``, is a line through
  the origin in ``x = (lambda_I / lambda_S)^(1/5) f^2 sqrt(N) / D * theta50``; k2 is its
  least-squares slope, with the standard error from the residual scatter.
* :func:`make_fits_dataset`: all of it, plus the defocus Eq. 4 prescribes per seeing
  (snapped to the sweep grid) and the best-gain Strehl there (Fig. 2 solid line).

NaN handling: the sweep marks loops not computed with NaN Strehl; every maximum here
is over the finite values only, and a seeing with none gives NaN (and is left out of
the k2 fit). Ties go to the smallest defocus, then the smallest gain.
"""

from __future__ import annotations

import os

import numpy as np
import xarray as xr

from curvao.config.settings import Settings
from curvao.control.bank import snap
from curvao.pipeline.sweep.optimum import (
    SWEEP_VARIABLES,
    _best_gain,
    constant_defocus_curves,
    optimum,
)
from curvao.store.schema import require
from curvao.units import ARCSEC

__all__ = [
    "LONGEXPOSURE_VARIABLES",
    "eq4_abscissa",
    "fit_through_origin",
    "grid_edge_optimum",
    "make_fits_dataset",
    "reference_realization",
]
#: Variables (and dims) the fits read from ``results/longexposure.zarr``.
LONGEXPOSURE_VARIABLES: dict[str, tuple[str, ...]] = {"theta50": ("seeing",)}


def eq4_abscissa(
    theta50_rad,
    lambda_i: float,
    lambda_s: float,
    focal_length: float,
    n_sub: int,
    diameter: float,
):
    """Abscissa of the paper's Eq. 4: ``l0 = k2 * x``.

    ``x = (lambda_I / lambda_S)^(1/5) * f^2 sqrt(N) / D * theta50(lambda_I)``.

    Parameters
    ----------
    theta50_rad : float or array_like
        Long-exposure 50 % energy diameter at the imaging wavelength [rad].
    lambda_i, lambda_s : float
        Imaging and sensing wavelengths [m].
    focal_length : float
        Telescope focal length f [m] (f/60 beam: 60 D).
    n_sub : int
        Number of sub-apertures N.
    diameter : float
        Pupil diameter D [m].

    Returns
    -------
    float or ndarray
        x [m] (a defocus distance when multiplied by the dimensionless k2).
    """
    theta = np.asarray(theta50_rad, dtype=float)
    factor = (lambda_i / lambda_s) ** 0.2 * focal_length**2 * np.sqrt(n_sub) / diameter
    out = factor * theta
    return float(out) if out.ndim == 0 else out


def fit_through_origin(x, y) -> tuple[float, float]:
    """Least-squares slope of ``y = k x`` and its standard error.

    ``k = sum(x y) / sum(x^2)``; with residuals ``r = y - k x`` over the ``n`` points,
    ``s^2 = sum(r^2) / (n - 1)`` (one fitted parameter) and the standard error is
    ``s / sqrt(sum(x^2))``. Pairs where x or y is not finite are left out.

    Parameters
    ----------
    x, y : array_like, same shape

    Returns
    -------
    slope, standard_error : float

    Raises
    ------
    ValueError
        With fewer than two finite pairs, or if all x are zero.
    """
    xa = np.asarray(x, dtype=float).ravel()
    ya = np.asarray(y, dtype=float).ravel()
    if xa.shape != ya.shape:
        raise ValueError(f"x and y differ in size: {xa.size} and {ya.size}")
    ok = np.isfinite(xa) & np.isfinite(ya)
    xa, ya = xa[ok], ya[ok]
    if xa.size < 2:
        raise ValueError(f"a fit through the origin needs at least 2 finite points, got {xa.size}")
    sxx = float(np.dot(xa, xa))
    if sxx == 0.0:
        raise ValueError("all x are zero: the slope is undefined")
    slope = float(np.dot(xa, ya)) / sxx
    resid = ya - slope * xa
    s2 = float(np.dot(resid, resid)) / (xa.size - 1)
    return slope, float(np.sqrt(s2 / sxx))


def _check_same_seeing(sweep, longexposure, sweep_path, longexposure_path) -> None:
    a = np.asarray(sweep["seeing"].values, dtype=float)
    b = np.asarray(longexposure["seeing"].values, dtype=float)
    if a.shape != b.shape or not np.allclose(a, b, rtol=0, atol=1e-9):
        raise ValueError(
            f"{longexposure_path}: seeing coordinate {b.tolist()} differs from that of "
            f"{sweep_path} {a.tolist()}"
        )


def _summary(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and sample standard deviation (ddof 1; NaN for one value) over axis 0, of the
    finite values only."""
    values = np.asarray(values, dtype=float)
    n = np.isfinite(values).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        total = np.where(np.isfinite(values), values, 0.0).sum(axis=0)
        mean = np.where(n > 0, total / np.maximum(n, 1), np.nan)
        dev = np.where(np.isfinite(values), values - mean, 0.0)
        spread = np.where(n > 1, np.sqrt((dev**2).sum(axis=0) / np.maximum(n - 1, 1)), np.nan)
    return mean, spread


def reference_realization(fits: xr.Dataset) -> xr.Dataset:
    """The fits with per-seeing values of realisation 0 (the one with the full sweep grid)
    and the pooled scalars (``k2``), for stages that need one optimum per seeing (k3, the
    Sec. 4 gain). A store without a ``realization`` dimension is returned as it is."""
    if "realization" not in fits.dims:
        return fits
    return fits.sel(realization=0, drop=True)


def make_fits_dataset(
    sweep: xr.Dataset,
    longexposure: xr.Dataset,
    settings: Settings,
    sweep_path: str | os.PathLike = "sweep dataset",
    longexposure_path: str | os.PathLike = "long-exposure dataset",
) -> xr.Dataset:
    """The Sec. 3 fits per realisation, and k2 from all realisations.

    Each realisation of the sweep is fitted on its own (optimum, constant-defocus curves,
    k2 and the Eq. 4 defocus, with the theta50 of the same realisation); realisations > 0
    ran only a defocus window around the optimum, so their constant-defocus and Eq. 4
    values are NaN where the defocus is outside it. k2 is then fitted once more through
    the points (eq4_abscissa, l0) of all realisations together.

    Parameters
    ----------
    sweep : xarray.Dataset
        ``results/sweep.zarr``: ``strehl`` (realization, seeing, defocus, gain); a store
        without ``realization`` is one realisation.
    longexposure : xarray.Dataset
        ``results/longexposure.zarr``: ``theta50`` (realization, seeing) [arcsec], same
        seeing values, at least the sweep's realisations.
    settings : Settings
        The configuration: ``telescope`` (f = focal_ratio x diameter_m, D),
        ``wfs.rings`` (N = their sum), ``wfs.wavelength_m``, ``loop.science_wavelength_m``.
    sweep_path, longexposure_path : str or path-like
        Names of the inputs in error messages.

    Returns
    -------
    xarray.Dataset
        Per realisation: ``l0``, ``g0``, ``strehl_optimum``, ``theta50``, ``eq4_abscissa``,
        ``in_fit``, ``defocus_eq4_unsnapped``, ``defocus_eq4``, ``strehl_eq4``,
        ``gain_eq4`` (realization, seeing); ``constant_defocus`` (realization, policy),
        ``strehl_constant``, ``gain_constant`` (realization, policy, seeing);
        ``k2_realization`` and ``k2_realization_uncertainty`` (realization). From all
        realisations: ``k2`` and ``k2_uncertainty`` (scalars, the pooled fit), ``k2_spread``
        (standard deviation of ``k2_realization``), and ``<name>_mean`` / ``<name>_spread``
        (seeing) of ``l0``, ``g0``, ``strehl_optimum`` and ``theta50`` over realisations.
    """
    if "realization" not in sweep.dims:
        sweep = sweep.expand_dims(realization=[0])
    if "realization" not in longexposure["theta50"].dims:
        longexposure = longexposure.expand_dims(realization=[0])
    reals = [int(r) for r in sweep["realization"].values]
    missing = sorted(set(reals) - {int(r) for r in longexposure["realization"].values})
    if missing:
        raise ValueError(
            f"{longexposure_path}: no theta50 of realisation(s) {missing} of {sweep_path} "
            "(realizations.longexposure must be >= realizations.count)"
        )
    per = [
        _fits_one(
            sweep.sel(realization=r),
            longexposure.sel(realization=r),
            settings,
            sweep_path,
            longexposure_path,
        )
        for r in reals
    ]
    attrs = dict(per[0].attrs)
    ds = xr.concat(per, dim="realization", data_vars="all", coords="minimal")
    ds = ds.assign_coords(
        realization=(
            "realization",
            np.asarray(reals),
            {"units": "1", "long_name": "independent realisation (phase screen and noise seeds)"},
        )
    )
    ds = ds.rename({"k2": "k2_realization", "k2_uncertainty": "k2_realization_uncertainty"})
    x = ds["eq4_abscissa"].values
    l0 = ds["l0"].values
    ok = ds["in_fit"].values
    k2, k2_err = fit_through_origin(x[ok], l0[ok])
    k2_mean, k2_spread = _summary(ds["k2_realization"].values)

    def var(dims, data, units, long_name):
        return (dims, data, {"units": units, "long_name": long_name})

    extra = {
        "k2": var(
            (),
            k2,
            "1",
            "Eq. 4 coefficient k2: least-squares slope of l0 vs "
            "eq4_abscissa, through the points of all realisations",
        ),
        "k2_uncertainty": var(
            (),
            k2_err,
            "1",
            "standard error of the pooled k2 (residual scatter, n - 1 degrees of freedom)",
        ),
        "k2_spread": var(
            (), k2_spread, "1", "standard deviation of k2_realization over realisations (ddof 1)"
        ),
    }
    for name in ("l0", "g0", "strehl_optimum", "theta50"):
        mean, spread = _summary(ds[name].values)
        units = ds[name].attrs.get("units", "1")
        extra[f"{name}_mean"] = var("seeing", mean, units, f"{name}, mean over realisations")
        extra[f"{name}_spread"] = var(
            "seeing", spread, units, f"{name}, standard deviation over realisations (ddof 1)"
        )
    ds["k2_realization"].attrs["long_name"] = "k2 of each realisation's own fit"
    ds["k2_realization_uncertainty"].attrs["long_name"] = (
        "standard error of k2_realization (residual scatter)"
    )
    ds = ds.assign(extra)
    attrs.update(
        {
            "fit_points": int(ok.sum()),
            "edge_points": int(ds["at_grid_edge"].values.sum()),
            "edge_points_fitted": int(max(int(d.attrs["edge_points_fitted"]) for d in per)),
            "realizations": len(reals),
            "k2": k2,
            "k2_uncertainty": k2_err,
            "k2_spread": float(k2_spread),
            "k2_mean": float(k2_mean),
        }
    )
    ds.attrs = attrs
    return ds


def grid_edge_optimum(sweep: xr.Dataset, l0: np.ndarray) -> np.ndarray:
    """Per seeing: whether ``l0`` is the smallest or the largest defocus at which the sweep
    has a finite Strehl there (the whole grid, or a realisation's window), so that the
    optimum may lie beyond it; True also where only one defocus was run."""
    strehl = np.asarray(sweep["strehl"].transpose("seeing", "defocus", "gain").values, float)
    defocus = np.asarray(sweep["defocus"].values, dtype=float)
    ran = np.isfinite(strehl).any(axis=2)  # (seeing, defocus)
    edge = np.zeros(l0.shape, dtype=bool)
    for i, row in enumerate(ran):
        if not row.any() or not np.isfinite(l0[i]):
            continue
        first, last = defocus[row].min(), defocus[row].max()
        edge[i] = bool(np.isclose(l0[i], first) or np.isclose(l0[i], last))
    return edge


def _fits_one(sweep: xr.Dataset, longexposure: xr.Dataset, settings: Settings, sweep_path, le_path):
    """The Sec. 3 fits of one realisation (see :func:`make_fits_dataset`).

    The inputs are one realisation's ``strehl`` (seeing, defocus, gain) and ``theta50``
    (seeing); the other parameters as :func:`make_fits_dataset`.

    Returns
    -------
    xarray.Dataset
        ``l0``, ``g0``, ``strehl_optimum`` (seeing); ``constant_defocus`` (policy),
        ``strehl_constant``, ``gain_constant`` (policy, seeing); ``theta50`` (seeing)
        [arcsec], ``eq4_abscissa`` (seeing) [m]; ``in_fit`` and ``at_grid_edge`` (seeing)
        bool (an optimum on the edge of the defocus run, :func:`grid_edge_optimum`, is left
        out of the fit unless fewer than two points would remain; attribute
        ``edge_points_fitted``); scalars ``k2`` and ``k2_uncertainty``;
        ``defocus_eq4_unsnapped`` = k2 x abscissa, ``defocus_eq4`` (snapped to the sweep
        grid), ``strehl_eq4`` and ``gain_eq4`` (seeing).

    Raises
    ------
    ValueError
        For a malformed input (missing variable, wrong dims, different seeing values), or
        fewer than two seeing values with a finite optimum.
    """
    require(sweep, sweep_path, SWEEP_VARIABLES, ordered=False)
    require(longexposure, le_path, LONGEXPOSURE_VARIABLES, ordered=False)
    _check_same_seeing(sweep, longexposure, sweep_path, le_path)

    tel = settings.telescope
    diameter = tel.diameter_m
    focal_length = tel.focal_ratio * diameter
    n_sub = settings.wfs.n_subapertures
    lam_i = settings.loop.science_wavelength_m
    lam_s = settings.wfs.wavelength_m

    opt = optimum(sweep)
    l0 = opt["l0"].values
    theta50 = np.asarray(longexposure["theta50"].values, dtype=float)  # arcsec
    x = eq4_abscissa(theta50 * ARCSEC, lam_i, lam_s, focal_length, n_sub, diameter)
    usable = np.isfinite(x) & np.isfinite(l0)
    if usable.sum() < 2:
        raise ValueError(
            f"{sweep_path}: only {int(usable.sum())} seeing value(s) have a finite Strehl "
            "optimum and theta50; the k2 fit needs at least 2 (is the sweep finished?)"
        )
    at_edge = grid_edge_optimum(sweep, l0)
    in_fit = usable & ~at_edge
    edges_kept = int(in_fit.sum()) < 2
    if edges_kept:  # a grid too narrow for any interior optimum: fitted, and flagged
        in_fit = usable
    k2, k2_err = fit_through_origin(x[in_fit], l0[in_fit])
    curves = constant_defocus_curves(sweep, l0)
    grid = np.asarray(sweep["defocus"].values, dtype=float)
    l_eq4 = k2 * x
    d_eq4 = snap(l_eq4, grid)
    s_eq4, g_eq4 = _best_gain(sweep, d_eq4)

    def var(dims, data, units, long_name):
        return (dims, data, {"units": units, "long_name": long_name})

    ds = opt.assign(
        theta50=var("seeing", theta50, "arcsec", "long-exposure 50 % energy diameter at lambda_I"),
        eq4_abscissa=var(
            "seeing",
            x,
            "m",
            "Eq. 4 abscissa (lambda_I/lambda_S)^(1/5) f^2 sqrt(N) / D * theta50",
        ),
        in_fit=var("seeing", in_fit, "1", "point (eq4_abscissa, l0) used in the k2 fit"),
        at_grid_edge=var(
            "seeing",
            at_edge,
            "1",
            "l0 on the first or last defocus the sweep ran at this seeing: a bound, not an "
            "optimum (left out of the k2 fit unless fewer than 2 points remain)",
        ),
        k2=var((), k2, "1", "Eq. 4 coefficient k2: least-squares slope of l0 vs eq4_abscissa"),
        k2_uncertainty=var(
            (), k2_err, "1", "standard error of k2 (residual scatter, n - 1 degrees of freedom)"
        ),
        defocus_eq4_unsnapped=var(
            "seeing", l_eq4, "m", "defocus prescribed by Eq. 4, k2 x abscissa"
        ),
        defocus_eq4=var(
            "seeing", d_eq4, "m", "defocus prescribed by Eq. 4, snapped to the sweep grid"
        ),
        strehl_eq4=var(
            "seeing", s_eq4, "1", "long-exposure Strehl at the Eq. 4 defocus, best gain"
        ),
        gain_eq4=var("seeing", g_eq4, "1", "best gain at the Eq. 4 defocus"),
    )
    ds = ds.merge(curves)
    ds.attrs.update(
        {
            "title": "curvao Sec. 3 fits: optimum defocus and gain, constant-defocus curves, "
            "k2 (Eq. 4)",
            "focal_length_m": focal_length,
            "n_subapertures": n_sub,
            "diameter_m": diameter,
            "science_wavelength_m": lam_i,
            "sensing_wavelength_m": lam_s,
            "fit_points": int(in_fit.sum()),
            "edge_points_fitted": int(edges_kept),
            "k2": k2,
            "k2_uncertainty": k2_err,
        }
    )
    return ds
