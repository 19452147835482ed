"""The k3 stage (Eq. 5): loops at each seeing's optimum, windowed estimates of the mirror
variance, and the fit of l0 against the Eq. 5 abscissa.

For every realisation and every seeing of ``fits.zarr``, one loop of
``adaptive.k3.iterations`` iterations at that seeing's optimum (l0, g0) of the
sweep. Before each iteration ``t = start .. iterations - 1`` the mirror-phase
variance averaged over the last ``window`` iterations, ``mean(var[t - window :
t])``, is the estimate the in-loop controller would use
(:class:`curvao.control.defocus_control.DefocusController`); the 200 (paper) overlapping estimates
give a mean and a standard deviation per seeing. k3 is the least-squares slope
through the origin of l0 against the Eq. 5 abscissa ``lambda_S (f/D)^2 sqrt(N)
sigma^(6/5)`` of the mean variance (:func:`fit_k3`). The pooled ``k3`` takes, per
seeing, the mean of the estimates of all realisations together (realisations x
estimates values) and fits l0 against the abscissa of that mean; ``k3_realization``
is the same fit with each realisation's own mean, ``k3_spread`` their standard
deviation.

Store
-----
``results/k3.zarr`` (:func:`make_k3_dataset`), coordinates ``realization``,
``seeing``, ``iteration``, ``estimate`` (the iteration before which a windowed variance
is taken): ``l0``, ``g0`` (seeing) from the fits; ``mirror_variance`` [rad2] and
``strehl`` (realization, seeing, iteration) of the k3 loops; ``diverged`` (realization,
seeing), a loop whose final residual exceeds ``sweep.divergence_ratio`` times the open
loop's, which every mean and fit leaves out; ``variance_estimates``
(realization, seeing, estimate) [rad2]; ``variance_mean``, ``variance_std`` [rad2],
``eq5_abscissa``, ``eq5_abscissa_std`` [m], ``strehl_mean`` (realization, seeing);
``k3_realization``, ``k3_realization_uncertainty`` (realization); the pooled fit's
``variance_mean_pooled``, ``variance_std_pooled`` [rad2], ``eq5_abscissa_pooled`` [m],
``in_fit``, ``defocus_eq5`` [m] (seeing) and scalars ``k3``, ``k3_uncertainty``,
``k3_spread``.

Settings, screens and realisations: :mod:`curvao.pipeline.adaptive.loops`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import xarray as xr

from curvao.config.settings import Settings
from curvao.control.defocus_control import eq5_abscissa, windowed_mean
from curvao.control.loop import LoopResult
from curvao.pipeline.adaptive.loops import _SEEING, FITS_VARIABLES, _loop, _var
from curvao.pipeline.adaptive.scenarios import _screen_attr
from curvao.pipeline.sweep.fits import (
    _summary,
    fit_through_origin,
)
from curvao.seeds import k3_loop_seed
from curvao.store.schema import require
from curvao.system import System
from curvao.wfs.curvature import CurvatureSensor

__all__ = [
    "K3_VARIABLES",
    "K3Statistics",
    "fit_k3",
    "k3_statistics",
    "make_k3_dataset",
    "run_k3_loop",
    "variance_estimates",
]
#: Variables (and dims) the scenario stage reads from ``results/k3.zarr``.
K3_VARIABLES: dict[str, tuple[str, ...]] = {"k3": ()}


# ---------------------------------------------------------------------------------------
# k3
# ---------------------------------------------------------------------------------------


def variance_estimates(mirror_variance: np.ndarray, start: int, window: int) -> np.ndarray:
    """The controller's variance estimates before iterations ``start .. n - 1``.

    Element ``j`` is ``mean(mirror_variance[t - window : t])`` with ``t = start + j``:
    what :meth:`curvao.control.defocus_control.DefocusController.proposal` averages before iteration
    ``t``. With the paper's 500 iterations, start 300 and window 100: 200 values (the
    paper's "200 realisations" of one loop; not to be confused with the independent
    realisations of :mod:`curvao.seeds`).

    Parameters
    ----------
    mirror_variance : ndarray, shape (n,)
        Mirror-phase variance per iteration [rad^2].
    start, window : int
        ``window <= start < n``.

    Returns
    -------
    ndarray, shape (n - start,)
        [rad^2]
    """
    series = np.asarray(mirror_variance, dtype=float)
    n = series.size
    if not 1 <= window <= start < n:
        raise ValueError(f"need 1 <= window ({window}) <= start ({start}) < iterations ({n})")
    return windowed_mean(series, window)[start - window : n - window]


def fit_k3(
    variance_mean, l0, wavelength_s_m: float, focal_ratio: float, n_sub: int
) -> tuple[float, float, np.ndarray]:
    """k3 of Eq. 5: slope through the origin of ``l0`` against the Eq. 5 abscissa.

    Parameters
    ----------
    variance_mean : array_like, shape (n,)
        Mean windowed mirror-phase variance per seeing [rad^2 at the sensing wavelength].
    l0 : array_like, shape (n,)
        Optimal defocus per seeing [m]. Pairs with a non-finite value are left out.
    wavelength_s_m, focal_ratio, n_sub
        Sensing wavelength [m], f/D, number of sub-apertures.

    Returns
    -------
    k3, k3_uncertainty : float
        Slope and its standard error (:func:`curvao.pipeline.sweep.fits.fit_through_origin`).
    abscissa : ndarray, shape (n,)
        ``lambda_S (f/D)^2 sqrt(N) sigma^(6/5)`` [m].
    """
    x = np.asarray(eq5_abscissa(variance_mean, wavelength_s_m, focal_ratio, n_sub), dtype=float)
    k3, err = fit_through_origin(x, np.asarray(l0, dtype=float))
    return k3, err, x


def run_k3_loop(
    system: System, cmat: np.ndarray, seeing_arcsec: float, defocus_m: float, gain: float,
    sensor: CurvatureSensor | None = None, realization: int = 0,
) -> LoopResult:  # fmt: skip
    """One k3 loop: ``adaptive.k3.iterations`` at constant seeing, defocus and gain.

    ``system`` is the Sec. 4 system of the realisation
    (:func:`~curvao.pipeline.adaptive.loops.adaptive_system`); photon noise at
    ``source.magnitude``, seeded for ``realization``.
    """
    settings = system.settings
    n = settings.adaptive.k3.iterations
    sensor = system.sensor(defocus_m) if sensor is None else sensor
    return _loop(
        system,
        sensor,
        cmat,
        np.full(n, float(seeing_arcsec)),
        gain,
        None,
        k3_loop_seed(settings.seed, seeing_arcsec, defocus_m, gain, realization),
    )


def _mean_std(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and sample standard deviation (ddof 1; 0 for one value) along axis 1."""
    with np.errstate(invalid="ignore"):
        mean = np.mean(values, axis=1)
        if values.shape[1] > 1:
            return mean, np.std(values, axis=1, ddof=1)
    return mean, np.zeros(values.shape[0])


def _realization_coord(n: int, what: str) -> tuple:
    return (
        "realization",
        np.arange(n),
        {"units": "1", "long_name": f"independent realisation ({what})"},
    )


@dataclass(frozen=True)
class K3Statistics:
    """What the k3 store derives from the k3 loops' mirror-variance series (arrays over
    realisation and seeing as in :func:`make_k3_dataset`; see the module notes)."""

    estimates: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    x: np.ndarray
    x_std: np.ndarray
    strehl_mean: np.ndarray
    k3_realization: np.ndarray
    k3_realization_err: np.ndarray
    pooled_mean: np.ndarray
    pooled_std: np.ndarray
    x_pooled: np.ndarray
    in_fit: np.ndarray
    k3: float
    k3_err: float
    k3_mean: float
    k3_spread: float


def k3_statistics(
    var_series: np.ndarray,
    strehl_series: np.ndarray,
    diverged: np.ndarray,
    l0: np.ndarray,
    settings: Settings,
    fits_path: str | os.PathLike = "fits dataset",
) -> K3Statistics:
    """The windowed estimates, their means, each realisation's k3 and the pooled fit.

    Parameters
    ----------
    var_series, strehl_series : ndarray, shape (realization, seeing, iteration)
        Mirror-phase variance [rad^2] and Strehl of the k3 loops (NaN where none ran).
    diverged : ndarray of bool, shape (realization, seeing)
        Loops left out of every mean and fit.
    l0 : ndarray, shape (seeing,)
        The sweep's optimal defocus [m].
    settings : Settings
        ``adaptive.k3``, the sensing wavelength, f/D, the sub-apertures, the discarded
        iterations.

    Raises
    ------
    ValueError
        If fewer than two seeing values have a finite l0 and a loop.
    """
    k3_settings = settings.adaptive.k3
    n_it, start, window = k3_settings.iterations, k3_settings.start, k3_settings.window
    n_real, ns = diverged.shape
    est = np.full((n_real, ns, n_it - start), np.nan)
    for r, i in np.ndindex(n_real, ns):
        if not diverged[r, i] and np.all(np.isfinite(var_series[r, i])):
            est[r, i] = variance_estimates(var_series[r, i], start, window)
    lam_s = settings.wfs.wavelength_m
    ratio = settings.telescope.focal_ratio
    n_sub = settings.wfs.n_subapertures
    discard = min(settings.loop.discard_iterations, n_it - 1)
    mean, std, x = (np.full((n_real, ns), np.nan) for _ in range(3))
    strehl_mean = np.full((n_real, ns), np.nan)
    k3_r, k3_r_err = np.full(n_real, np.nan), np.full(n_real, np.nan)
    for r in range(n_real):
        mean[r], std[r] = _mean_std(est[r])
        x[r] = eq5_abscissa(mean[r], lam_s, ratio, n_sub)
        if (np.isfinite(mean[r]) & np.isfinite(l0)).sum() >= 2:
            k3_r[r], k3_r_err[r], _ = fit_k3(mean[r], l0, lam_s, ratio, n_sub)
        strehl_mean[r] = np.mean(strehl_series[r][:, discard:], axis=1)
    # the pooled fit: per seeing, all realisations' estimates together
    pooled_mean, pooled_std = _mean_std(
        np.ascontiguousarray(est.transpose(1, 0, 2)).reshape(ns, -1)
    )
    for i in np.flatnonzero(diverged.any(axis=0)):  # there, pool the loops that converged
        kept = est[~diverged[:, i], i].reshape(1, -1)
        if kept.size:
            (pooled_mean[i],), (pooled_std[i],) = _mean_std(kept)
    in_fit = np.isfinite(pooled_mean) & np.isfinite(l0)
    if in_fit.sum() < 2:
        raise ValueError(
            f"{fits_path}: only {int(in_fit.sum())} seeing value(s) have a finite l0 and a k3 "
            "loop; the k3 fit needs at least 2"
        )
    k3, k3_err, x_pooled = fit_k3(pooled_mean, l0, lam_s, ratio, n_sub)
    k3_mean, k3_spread = _summary(k3_r)
    with np.errstate(invalid="ignore", divide="ignore"):
        x_std = 0.6 * x * std / mean  # first order: x ~ var^(3/5)
    return K3Statistics(
        estimates=est,
        mean=mean,
        std=std,
        x=x,
        x_std=x_std,
        strehl_mean=strehl_mean,
        k3_realization=k3_r,
        k3_realization_err=k3_r_err,
        pooled_mean=pooled_mean,
        pooled_std=pooled_std,
        x_pooled=x_pooled,
        in_fit=in_fit,
        k3=k3,
        k3_err=k3_err,
        k3_mean=k3_mean,
        k3_spread=k3_spread,
    )


def make_k3_dataset(
    fits: xr.Dataset,
    series: Mapping[tuple[int, float], Mapping[str, np.ndarray]],
    settings: Settings,
    fits_path: str | os.PathLike = "fits dataset",
) -> xr.Dataset:
    """The k3 store from the fits and the k3 loops' series.

    Parameters
    ----------
    fits : xarray.Dataset
        ``results/fits.zarr`` with ``l0`` and ``g0`` (seeing): one optimum per seeing
        (:func:`curvao.pipeline.sweep.fits.reference_realization`), the loops' defocus and gain.
    series : mapping
        ``{(realization, seeing): {"mirror_variance": (iterations,), "strehl":
        (iterations,), "diverged": bool (optional, default False)}}`` of the loops that
        ran, realisations ``0 .. realizations.k3 - 1``; a (realisation, seeing) without an
        entry (no finite l0) gets NaN, a diverged loop is kept but left out of the means.
    settings : Settings
        The configuration.

    Returns
    -------
    xarray.Dataset
        ``l0``, ``g0`` (seeing); ``mirror_variance``, ``strehl`` (realization, seeing,
        iteration); ``variance_estimates`` (realization, seeing, estimate) [rad2];
        ``variance_mean``, ``variance_std``, ``eq5_abscissa``, ``eq5_abscissa_std``,
        ``strehl_mean`` (realization, seeing); ``k3_realization``,
        ``k3_realization_uncertainty`` (realization); from all realisations pooled
        ``variance_mean_pooled``, ``variance_std_pooled``, ``eq5_abscissa_pooled``,
        ``in_fit``, ``defocus_eq5`` (seeing) and the scalars ``k3``, ``k3_uncertainty``,
        ``k3_spread`` (module notes).

    Raises
    ------
    ValueError
        If a series names a realisation outside ``0 .. realizations.k3 - 1``, or fewer
        than two seeing values have a finite l0 and a loop.
    """
    require(fits, fits_path, FITS_VARIABLES, ordered=False)
    k3_settings = settings.adaptive.k3
    n_it, start, window = k3_settings.iterations, k3_settings.start, k3_settings.window
    n_real = settings.realizations.of("k3")
    seeing_values = np.asarray(fits["seeing"].values, dtype=float)
    ns = seeing_values.size
    l0 = np.asarray(fits["l0"].transpose("seeing").values, dtype=float)
    g0 = np.asarray(fits["g0"].transpose("seeing").values, dtype=float)
    var_series = np.full((n_real, ns, n_it), np.nan)
    strehl_series = np.full((n_real, ns, n_it), np.nan)
    diverged = np.zeros((n_real, ns), dtype=bool)
    for (r, key), values in series.items():
        if not 0 <= int(r) < n_real:
            raise ValueError(
                f"k3 series of realisation {r}: realizations.k3 = {n_real} allows 0 .. {n_real - 1}"
            )
        hit = np.flatnonzero(np.abs(seeing_values - float(key)) < 1e-9)
        if hit.size:
            var_series[int(r), hit[0]] = values["mirror_variance"]
            strehl_series[int(r), hit[0]] = values["strehl"]
            diverged[int(r), hit[0]] = bool(values.get("diverged", False))
    stats = k3_statistics(var_series, strehl_series, diverged, l0, settings, fits_path)
    est, mean, std, x, x_std = stats.estimates, stats.mean, stats.std, stats.x, stats.x_std
    strehl_mean, k3_r, k3_r_err = stats.strehl_mean, stats.k3_realization, stats.k3_realization_err
    pooled_mean, pooled_std, x_pooled = stats.pooled_mean, stats.pooled_std, stats.x_pooled
    in_fit, k3, k3_err = stats.in_fit, stats.k3, stats.k3_err
    k3_mean, k3_spread = stats.k3_mean, stats.k3_spread
    lam_s = settings.wfs.wavelength_m
    ratio = settings.telescope.focal_ratio
    n_sub = settings.wfs.n_subapertures
    seeing_coord = fits["seeing"]
    per_seeing = ("realization", "seeing")
    ds = xr.Dataset(
        {
            "l0": _var(
                "seeing", l0, "m", "optimal defocus of the sweep (fits.zarr), k3 loop defocus"
            ),
            "g0": _var("seeing", g0, "1", "optimal gain of the sweep (fits.zarr), k3 loop gain"),
            "mirror_variance": _var(
                (*per_seeing, "iteration"),
                var_series,
                "rad2",
                "mirror-phase (2 k I V) variance of Eq. 5 at the sensing wavelength "
                "(definition: attribute phase_variance)",
            ),
            "strehl": _var(
                (*per_seeing, "iteration"),
                strehl_series,
                "1",
                "instantaneous Strehl at the imaging wavelength",
            ),
            "diverged": _var(
                per_seeing,
                diverged,
                "1",
                "k3 loop diverged (sweep.divergence_ratio); left out of every mean and fit",
            ),
            "variance_estimates": _var(
                (*per_seeing, "estimate"),
                est,
                "rad2",
                "mirror-phase variance averaged over the window before each iteration",
            ),
            "variance_mean": _var(per_seeing, mean, "rad2", "mean of the windowed variances"),
            "variance_std": _var(
                per_seeing, std, "rad2", "standard deviation of the windowed variances"
            ),
            "eq5_abscissa": _var(
                per_seeing,
                x,
                "m",
                "Eq. 5 abscissa lambda_S (f/D)^2 sqrt(N) sigma^(6/5) of the mean variance",
            ),
            "eq5_abscissa_std": _var(
                per_seeing,
                x_std,
                "m",
                "spread of the Eq. 5 abscissa (first order, 3/5 x relative std)",
            ),
            "strehl_mean": _var(
                per_seeing,
                strehl_mean,
                "1",
                "long-exposure Strehl of the k3 loop after the discarded iterations",
            ),
            "k3_realization": _var(
                "realization", k3_r, "1", "k3 of each realisation's own fit (its variance_mean)"
            ),
            "k3_realization_uncertainty": _var(
                "realization", k3_r_err, "1", "standard error of k3_realization"
            ),
            "variance_mean_pooled": _var(
                "seeing",
                pooled_mean,
                "rad2",
                "mean of the windowed variances of all realisations together",
            ),
            "variance_std_pooled": _var(
                "seeing",
                pooled_std,
                "rad2",
                "standard deviation of the windowed variances of all realisations together",
            ),
            "eq5_abscissa_pooled": _var(
                "seeing",
                x_pooled,
                "m",
                "Eq. 5 abscissa lambda_S (f/D)^2 sqrt(N) sigma^(6/5) of variance_mean_pooled",
            ),
            "in_fit": _var(
                "seeing", in_fit, "1", "point (eq5_abscissa_pooled, l0) used in the k3 fit"
            ),
            "defocus_eq5": _var(
                "seeing", k3 * x_pooled, "m", "defocus given by Eq. 5, k3 x eq5_abscissa_pooled"
            ),
            "k3": _var(
                (),
                k3,
                "1",
                "Eq. 5 coefficient k3: least-squares slope of l0 vs eq5_abscissa_pooled",
            ),
            "k3_uncertainty": _var(
                (), k3_err, "1", "standard error of k3 (residual scatter, n - 1 degrees of freedom)"
            ),
            "k3_spread": _var(
                (),
                k3_spread,
                "1",
                "standard deviation of k3_realization over realisations (ddof 1)",
            ),
        },
        coords={
            "realization": _realization_coord(n_real, "Sec. 4 screen and noise seeds"),
            "seeing": ("seeing", seeing_values, dict(seeing_coord.attrs) or dict(_SEEING)),
            "iteration": (
                "iteration",
                np.arange(n_it),
                {"units": "1", "long_name": "loop iteration"},
            ),
            "estimate": (
                "estimate",
                np.arange(start, n_it),
                {
                    "units": "1",
                    "long_name": "iteration before which the windowed variance is taken",
                },
            ),
        },
        attrs={
            "title": "curvao Sec. 4 k3 calibration (Eq. 5) from the mirror-phase variance",
            "k3": k3,
            "k3_uncertainty": k3_err,
            "k3_spread": float(k3_spread),
            "k3_mean": float(k3_mean),
            "fit_points": int(in_fit.sum()),
            "diverged_loops": int(diverged.sum()),
            "realizations": n_real,
            "iterations": n_it,
            "start": start,
            "window": window,
            "phase_variance": settings.adaptive.phase_variance,
            "rate_hz": settings.adaptive.rate_hz,
            "magnitude": settings.source.magnitude,
            "sensing_wavelength_m": lam_s,
            "focal_ratio": ratio,
            "n_subapertures": n_sub,
            "screen": _screen_attr(settings),
        },
    )
    return ds
