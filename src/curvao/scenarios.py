"""Sec. 4 stages: the k3 calibration of Eq. 5 and the scenario runs of Figs. 4-6.

Both stages run the loop of the Sec. 3 system at the Sec. 4 settings of the
``adaptive`` configuration section: 200 Hz (so the 2 m/s wind moves the screen by
0.28 px per frame and a frame collects 5 times the photons of a 1 kHz frame) on a
screen of its own, ``adaptive.screen_pixels``, generated here with
:func:`curvao.turbulence.make_phase_screen` (:func:`adaptive_screen`; the Sec. 3 screen
of ``system.zarr`` uses ``[seed, 0]``). Every loop starts with the pupil window at
column 0 of that screen.

Realisations (:mod:`curvao.realizations`): both stages repeat their loops over
``realizations.k3`` and ``realizations.adaptive`` realisations. Realisation ``r`` has
its own Sec. 4 screen, drawn from ``rng(stream_key([seed, 1], r))``, and its own noise
streams (the noise keys below with ``r`` appended for ``r > 0``); realisation 0 is the
single-realisation run, bit for bit. Every realisation uses the per-seeing optimum
(l0, g0) of realisation 0 of ``fits.zarr`` (:func:`curvao.fits.reference_realization`,
the one with the full sweep grid) and the pooled ``k2``: the realisations measure how
the Sec. 4 results scatter with the turbulence at fixed settings.

k3 (:func:`make_k3_dataset`)
    For every realisation and every seeing of ``fits.zarr``, one loop of
    ``adaptive.k3.iterations`` iterations at that seeing's optimum (l0, g0) of the
    sweep. Before each iteration ``t = start .. iterations - 1`` the mirror-phase
    variance averaged over the last ``window`` iterations, ``mean(var[t - window :
    t])``, is the estimate the in-loop controller would use
    (:class:`curvao.adaptive.DefocusController`); the 200 (paper) overlapping estimates
    give a mean and a standard deviation per seeing. k3 is the least-squares slope
    through the origin of l0 against the Eq. 5 abscissa ``lambda_S (f/D)^2 sqrt(N)
    sigma^(6/5)`` of the mean variance (:func:`fit_k3`). The pooled ``k3`` takes, per
    seeing, the mean of the estimates of all realisations together (realisations x
    estimates values) and fits l0 against the abscissa of that mean; ``k3_realization``
    is the same fit with each realisation's own mean, ``k3_spread`` their standard
    deviation.

Scenarios (:func:`make_adaptive_dataset`)
    Each configured scenario is a seeing sequence of ``steps`` values, one per
    ``adaptive.iterations_per_seeing`` iterations, expanded into one run pair per star
    magnitude (named ``<scenario>_m<magnitude>`` when a scenario has several), and run
    for every realisation. The seeing sequence is the same for all realisations (it is
    the scenario, not the turbulence). At each iteration the normalised screen window
    is scaled to the seeing of that iteration, ``(dx / r0(seeing_t))^(5/6)``
    (:func:`seeing_turbulence`). The initial defocus is Eq. 4: ``k2`` of ``fits.zarr``
    times the Eq. 4 abscissa of theta50 of an uncorrected long-exposure image at the
    initial seeing on the realisation's Sec. 4 screen
    (:func:`curvao.longexposure.long_exposure`, frames spread over the screen), snapped
    to the bank within ``adaptive.controller.bounds_m``. The gain is ``g0`` of
    ``fits.zarr`` at the sweep seeing closest to the mean seeing of the sequence, kept
    for the whole run. Mode ``adjusted`` runs the controller (the pooled k3 of
    ``k3.zarr``); mode ``held`` keeps the initial defocus.

Stores
------
``results/k3.zarr`` (:func:`make_k3_dataset`), coordinates ``realization``,
``seeing``, ``iteration``, ``estimate`` (the iteration before which a windowed variance
is taken): ``l0``, ``g0`` (seeing) from the fits; ``mirror_variance`` [rad2] and
``strehl`` (realization, seeing, iteration) of the k3 loops; ``variance_estimates``
(realization, seeing, estimate) [rad2]; ``variance_mean``, ``variance_std`` [rad2],
``eq5_abscissa``, ``eq5_abscissa_std`` [m], ``strehl_mean`` (realization, seeing);
``k3_realization``, ``k3_realization_uncertainty`` (realization); the pooled fit's
``variance_mean_pooled``, ``variance_std_pooled`` [rad2], ``eq5_abscissa_pooled`` [m],
``in_fit``, ``defocus_eq5`` [m] (seeing) and scalars ``k3``, ``k3_uncertainty``,
``k3_spread``.

``results/adaptive.zarr`` (:func:`make_adaptive_dataset`), coordinates ``realization``,
``scenario`` (run name; with ``base_scenario``, ``magnitude`` [mag], ``sequence``,
``figure`` (0: none) and ``initial_seeing`` [arcsec] along it), ``mode`` (adjusted,
held), ``iteration`` (with ``time`` [s]), ``step``: ``defocus`` [m], ``strehl``,
``strehl_running``, ``mirror_variance`` [rad2], ``residual_rms`` [rad] (realization,
scenario, mode, iteration); ``strehl_final``, ``switches`` (realization, scenario,
mode); ``initial_defocus``, ``initial_defocus_eq4`` [m], ``initial_theta50`` [arcsec],
``strehl_gained`` (realization, scenario); ``seeing`` [arcsec] (scenario, iteration);
``seeing_step`` [arcsec] (scenario, step); ``strehl_final_mean``,
``strehl_final_spread`` (scenario, mode); ``strehl_gained_mean``,
``strehl_gained_spread``, ``gain``, ``gain_seeing`` [arcsec], ``iterations``
(scenario); with a file scenario ``recording_time`` [s] and ``recording_seeing``
[arcsec] (recording, sample). Shorter runs are NaN-padded. Spreads are standard
deviations over realisations (ddof 1; NaN with one realisation). Attributes: ``k3``,
``k3_uncertainty``, ``k3_spread``, ``k2``, ``rate_hz``, ``iterations_per_seeing``, the
controller settings, the wavelengths, ``realizations``.

Determinism: the photon noise of a k3 loop is seeded by the master seed and its
(seeing, defocus, gain), that of a scenario run by the master seed, the scenario name
and the mode, each with the realisation appended for ``r > 0``; random sequences by
``[seed, 2, seed_offset]``. Results do not depend on the number of workers or the
order of the tasks.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import os
import time
import zlib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np
import xarray as xr

from . import dm, imaging, seeing, turbulence
from .adaptive import DefocusController, eq5_abscissa, snap, windowed_mean
from .bank import select_defocus
from .cluster import make_client, scheduler_settings
from .config import (
    ConfigError,
    check_adaptive_config,
    config_hash,
    required_screen_columns,
)
from .fits import _summary, eq4_abscissa, fit_through_origin, reference_realization, require
from .loop import LoopResult, run_closed_loop
from .realizations import count as realization_count
from .realizations import stream_key, stream_seed
from .simulate import moving_window_phase, photon_noise
from .system import System
from .units import ARCSEC, seeing_to_r0
from .wfs import CurvatureSensor

__all__ = [
    "FITS_VARIABLES",
    "K3_VARIABLES",
    "MODES",
    "Scenario",
    "ScenarioPlan",
    "adaptive_config",
    "adaptive_screen",
    "adaptive_system",
    "check_adaptive_config",
    "describe_loops",
    "expand_scenarios",
    "fit_k3",
    "initial_defocus",
    "make_adaptive_dataset",
    "make_k3_dataset",
    "plan_scenarios",
    "required_screen_columns",
    "run_adaptive_stage",
    "run_k3_loop",
    "run_k3_stage",
    "run_scenario",
    "run_scenario_runs",
    "scenario_gain",
    "scenario_steps",
    "seeing_turbulence",
    "variance_estimates",
    "with_zero_point",
]

log = logging.getLogger("curvao.scenarios")

#: Modes of every scenario, in the order of the ``mode`` coordinate.
MODES: tuple[str, ...] = ("adjusted", "held")
#: Variables (and dims) the Sec. 4 stages read from ``results/fits.zarr``.
FITS_VARIABLES: dict[str, tuple[str, ...]] = {"l0": ("seeing",), "g0": ("seeing",)}
#: Variables (and dims) the scenario stage reads from ``results/k3.zarr``.
K3_VARIABLES: dict[str, tuple[str, ...]] = {"k3": ()}

_SEEING = {"units": "arcsec", "long_name": "seeing FWHM at 0.5 um"}
_DEFOCUS_LONG = "defocus distance l in the f/60 beam"


def _var(dims, data, units: str, long_name: str) -> tuple:
    return (dims, data, {"units": units, "long_name": long_name})


# ---------------------------------------------------------------------------------------
# configuration
# ---------------------------------------------------------------------------------------


def adaptive_config(cfg: Mapping) -> dict:
    """Copy of ``cfg`` with ``loop.rate_hz`` set to ``adaptive.rate_hz``.

    :func:`curvao.simulate.photon_noise` and the wind step read the rate from
    ``loop.rate_hz``, so a :class:`System` built with this copy runs at the Sec. 4 rate.
    """
    out = copy.deepcopy(dict(cfg))
    out["loop"]["rate_hz"] = float(cfg["adaptive"]["rate_hz"])
    return out


def _n_sub(cfg: Mapping) -> int:
    return int(sum(int(k) for k in cfg["wfs"]["rings"]))


def _dx(cfg: Mapping) -> float:
    return float(cfg["telescope"]["diameter_m"]) / int(cfg["telescope"]["pupil_pixels"])


# ---------------------------------------------------------------------------------------
# the Sec. 4 screen and turbulence
# ---------------------------------------------------------------------------------------


def adaptive_screen(cfg: Mapping, realization: int = 0) -> np.ndarray:
    """The Sec. 4 phase screen of a realisation [rad for r0 = 1 pixel], float32.

    ``adaptive.screen_pixels`` (rows, columns), generated with
    :func:`curvao.turbulence.make_phase_screen` from
    ``numpy.random.default_rng(stream_key([seed, 1], realization))`` (realisation 0:
    ``[seed, 1]``), with ``atmosphere.subharmonics`` and ``atmosphere.outer_scale_m`` as
    the Sec. 3 screen.
    """
    atm = cfg["atmosphere"]
    shape = tuple(int(v) for v in cfg["adaptive"]["screen_pixels"])
    outer = atm.get("outer_scale_m")
    screen = turbulence.make_phase_screen(
        shape,
        np.random.default_rng(stream_key([int(cfg["seed"]), 1], realization)),
        subharmonics=int(atm["subharmonics"]),
        outer_scale_px=None if outer is None else float(outer) / _dx(cfg),
    )
    return screen.astype(np.float32)


def adaptive_system(
    system: System, cfg: Mapping, screen: np.ndarray | None = None, realization: int = 0
) -> System:
    """The Sec. 3 system at the Sec. 4 rate (:func:`adaptive_config`) on the Sec. 4 screen
    of ``realization`` (or on ``screen``, when given)."""
    if screen is None:
        screen = adaptive_screen(cfg, realization)
    screen = np.asarray(screen, dtype=np.float32)
    return dataclasses.replace(system, cfg=adaptive_config(cfg), screen=screen)


def seeing_turbulence(
    system: System, seeing_per_iteration: Sequence[float] | np.ndarray, start_px: float = 0.0
) -> Callable[[int], np.ndarray]:
    """Turbulent phase on the pupil pixels at iteration ``t`` for a seeing changing in time.

    The screen window moves with the wind as in :func:`curvao.simulate.turbulence_sequence`
    (``wind / rate`` per frame, rate from ``system.cfg['loop']['rate_hz']``) and is scaled
    to the seeing of iteration ``t``: ``(dx / r0_t)^(5/6)`` with ``r0_t`` the Fried
    parameter at the sensing wavelength for ``seeing_per_iteration[t]`` [arcsec at
    0.5 um]. So the phase variance goes as ``r0_t^(-5/3)``, and a seeing change rescales
    the same turbulence (the paper's "values of the phase screen are scaled").

    Returns
    -------
    callable
        ``phase(t)`` -> float32 array (n_pupil,) [rad at the sensing wavelength],
        piston removed; ``t`` must index ``seeing_per_iteration``.
    """
    cfg = system.cfg
    values = np.asarray(seeing_per_iteration, dtype=float)
    if values.ndim != 1 or values.size == 0 or not np.all(values > 0):
        raise ValueError("seeing_per_iteration must be a non-empty 1-D array of positive seeing")
    r0 = np.asarray(seeing_to_r0(values, system.sensing_wavelength), dtype=float)
    scale = ((system.dx / r0) ** (5.0 / 6.0)).astype(np.float32)
    step = turbulence.shift_per_frame(
        float(cfg["atmosphere"]["wind_speed_m_s"]), float(cfg["loop"]["rate_hz"]), system.dx
    )
    window = moving_window_phase(system, step, start_px)
    return lambda t: window(t, float(scale[t]))


def _voltage_limit(cfg: Mapping) -> float:
    return dm.voltage_limit(
        float(cfg["dm"]["min_curvature_radius_m"]), float(cfg["dm"]["laplacian_per_volt"])
    )


def with_zero_point(system: System, zero_point_per: str | None) -> System:
    """The system with another photon-budget convention (``None``: unchanged)."""
    if zero_point_per is None:
        return system
    source = {**system.cfg["source"], "zero_point_per": zero_point_per}
    return dataclasses.replace(system, cfg={**system.cfg, "source": source})


def _loop(
    system: System,
    sensor: CurvatureSensor,
    cmat: np.ndarray,
    seeing_series: np.ndarray,
    gain: float,
    magnitude: float | None,
    seed: np.random.SeedSequence,
    controller=None,
    zero_point_per: str | None = None,
) -> LoopResult:
    cfg = system.cfg
    n = int(seeing_series.size)
    budget = with_zero_point(system, zero_point_per)
    return run_closed_loop(
        sensor,
        cmat,
        system.phase_per_volt(),
        seeing_turbulence(system, seeing_series),
        gain=float(gain),
        iterations=n,
        discard=min(int(cfg["loop"]["discard_iterations"]), n - 1),
        delay_frames=int(cfg["loop"]["delay_frames"]),
        wavelength_ratio=system.sensing_wavelength / system.science_wavelength,
        noise=photon_noise(budget, magnitude),
        rng=np.random.default_rng(seed),
        voltage_limit=_voltage_limit(cfg),
        keep_voltages=False,
        controller=controller,
    )


# ---------------------------------------------------------------------------------------
# k3
# ---------------------------------------------------------------------------------------


def variance_estimates(mirror_variance: np.ndarray, start: int, window: int) -> np.ndarray:
    """The controller's variance estimates before iterations ``start .. n - 1``.

    Element ``j`` is ``mean(mirror_variance[t - window : t])`` with ``t = start + j``:
    what :meth:`curvao.adaptive.DefocusController.proposal` averages before iteration
    ``t``. With the paper's 500 iterations, start 300 and window 100: 200 values (the
    paper's "200 realisations" of one loop; not to be confused with the independent
    realisations of :mod:`curvao.realizations`).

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
        Slope and its standard error (:func:`curvao.fits.fit_through_origin`).
    abscissa : ndarray, shape (n,)
        ``lambda_S (f/D)^2 sqrt(N) sigma^(6/5)`` [m].
    """
    x = np.asarray(eq5_abscissa(variance_mean, wavelength_s_m, focal_ratio, n_sub), dtype=float)
    k3, err = fit_through_origin(x, np.asarray(l0, dtype=float))
    return k3, err, x


def _k3_seed(
    seed: int, seeing_arcsec: float, defocus: float, gain: float, realization: int = 0
) -> np.random.SeedSequence:
    key = [int(seed), 4, round(seeing_arcsec * 1000), round(defocus * 1000), round(gain * 1000)]
    return stream_seed(key, realization)


def run_k3_loop(
    system: System, cmat: np.ndarray, seeing_arcsec: float, defocus_m: float, gain: float,
    sensor: CurvatureSensor | None = None, realization: int = 0,
) -> LoopResult:  # fmt: skip
    """One k3 loop: ``adaptive.k3.iterations`` at constant seeing, defocus and gain.

    ``system`` is the Sec. 4 system of the realisation (:func:`adaptive_system`);
    photon noise at ``source.magnitude``, seeded for ``realization``.
    """
    cfg = system.cfg
    n = int(cfg["adaptive"]["k3"]["iterations"])
    sensor = system.sensor(defocus_m) if sensor is None else sensor
    return _loop(
        system,
        sensor,
        cmat,
        np.full(n, float(seeing_arcsec)),
        gain,
        None,
        _k3_seed(int(cfg["seed"]), seeing_arcsec, defocus_m, gain, realization),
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


def make_k3_dataset(
    fits: xr.Dataset,
    series: Mapping[tuple[int, float], Mapping[str, np.ndarray]],
    cfg: Mapping,
    fits_path: str | os.PathLike = "fits dataset",
) -> xr.Dataset:
    """The k3 store from the fits and the k3 loops' series.

    Parameters
    ----------
    fits : xarray.Dataset
        ``results/fits.zarr`` with ``l0`` and ``g0`` (seeing): one optimum per seeing
        (:func:`curvao.fits.reference_realization`), the loops' defocus and gain.
    series : mapping
        ``{(realization, seeing): {"mirror_variance": (iterations,), "strehl":
        (iterations,)}}`` of the loops that ran, realisations ``0 .. realizations.k3 -
        1``; a (realisation, seeing) without an entry (no finite l0) gets NaN.
    cfg : mapping
        Validated configuration.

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
    k3cfg = cfg["adaptive"]["k3"]
    n_it, start, window = (int(k3cfg[k]) for k in ("iterations", "start", "window"))
    n_real = realization_count(cfg, "k3")
    seeing_values = np.asarray(fits["seeing"].values, dtype=float)
    ns = seeing_values.size
    l0 = np.asarray(fits["l0"].transpose("seeing").values, dtype=float)
    g0 = np.asarray(fits["g0"].transpose("seeing").values, dtype=float)
    var_series = np.full((n_real, ns, n_it), np.nan)
    strehl_series = np.full((n_real, ns, n_it), np.nan)
    for (r, key), values in series.items():
        if not 0 <= int(r) < n_real:
            raise ValueError(
                f"k3 series of realisation {r}: realizations.k3 = {n_real} allows 0 .. {n_real - 1}"
            )
        hit = np.flatnonzero(np.abs(seeing_values - float(key)) < 1e-9)
        if hit.size:
            var_series[int(r), hit[0]] = values["mirror_variance"]
            strehl_series[int(r), hit[0]] = values["strehl"]
    est = np.full((n_real, ns, n_it - start), np.nan)
    for r, i in np.ndindex(n_real, ns):
        if np.all(np.isfinite(var_series[r, i])):
            est[r, i] = variance_estimates(var_series[r, i], start, window)
    lam_s = float(cfg["wfs"]["wavelength_m"])
    ratio = float(cfg["telescope"]["focal_ratio"])
    n_sub = _n_sub(cfg)
    discard = min(int(cfg["loop"]["discard_iterations"]), n_it - 1)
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
                "mirror phase (2 k I V) spatial variance at the sensing wavelength",
            ),
            "strehl": _var(
                (*per_seeing, "iteration"),
                strehl_series,
                "1",
                "instantaneous Strehl at the imaging wavelength",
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
            "realizations": n_real,
            "iterations": n_it,
            "start": start,
            "window": window,
            "rate_hz": float(cfg["adaptive"]["rate_hz"]),
            "magnitude": float(cfg["source"]["magnitude"]),
            "sensing_wavelength_m": lam_s,
            "focal_ratio": ratio,
            "n_subapertures": n_sub,
            "screen": _screen_attr(cfg),
        },
    )
    return ds


def _screen_attr(cfg: Mapping) -> str:
    return (
        f"generated, rng(stream_key([seed, 1], realization)), "
        f"{list(cfg['adaptive']['screen_pixels'])} px"
    )


# ---------------------------------------------------------------------------------------
# scenarios
# ---------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Scenario:
    """One run pair (adjusted and held) of a configured scenario at one magnitude.

    Attributes
    ----------
    name : str
        Entry name: the scenario's, plus ``_m<magnitude>`` when it has several magnitudes.
    base : str
        Name of the configured scenario.
    magnitude : float
        Star magnitude.
    sequence : str
        ``rising``, ``random`` or ``file``.
    steps : tuple of float
        Seeing of every step [arcsec at 0.5 um] (first step = initial seeing).
    initial_seeing : float
        Seeing of the long-exposure image that sets the initial defocus [arcsec].
    figure : int or None
        Paper figure drawn from the scenario.
    recording : tuple of (tuple, tuple) or None
        For a file: the recorded (time [s], seeing [arcsec]) samples.
    zero_point_per : str or None
        Photon-budget convention of this run ("m2" or "aperture"); None: the
        configuration's ``source.zero_point_per``.
    """

    name: str
    base: str
    magnitude: float
    sequence: str
    steps: tuple[float, ...]
    initial_seeing: float
    figure: int | None = None
    recording: tuple[tuple[float, ...], tuple[float, ...]] | None = None
    zero_point_per: str | None = None


def scenario_steps(
    spec: Mapping, cfg: Mapping, name: str = "scenario"
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
    """Seeing per step of one configured scenario, and its recording for a file.

    ``initial_seeing_arcsec`` (when not null) replaces the first step: the long-exposure
    image is taken at the seeing the run starts with.

    Returns
    -------
    steps : ndarray, shape (steps,)
        [arcsec at 0.5 um]
    recording : (time_s, seeing_arcsec) or None
        The samples read from the file (:func:`curvao.seeing.read_seeing_file`).
    """
    n = int(spec["steps"])
    kind = spec["sequence"]
    recording = None
    if kind == "rising":
        values = seeing.rising_sequence(spec["start_arcsec"], spec["stop_arcsec"], n)
    elif kind == "random":
        rng = np.random.default_rng([int(cfg["seed"]), 2, int(spec["seed_offset"])])
        values = seeing.random_sequence(n, spec["low_arcsec"], spec["high_arcsec"], rng)
    elif kind == "file":
        t, s = seeing.read_seeing_file(spec["path"], spec["format"])
        step_s = int(cfg["adaptive"]["iterations_per_seeing"]) / float(cfg["adaptive"]["rate_hz"])
        try:
            values = seeing.resample_to_steps(t, s, n, step_s, spec["mode"])
        except ValueError as err:
            raise ValueError(f"scenario {name!r}, {spec['path']}: {err}") from None
        recording = (t, s)
    else:
        raise ValueError(f"scenario {name!r}: unknown sequence {kind!r}")
    values = np.array(values, dtype=float)
    if spec["initial_seeing_arcsec"] is not None:
        values[0] = float(spec["initial_seeing_arcsec"])
    return values, recording


def expand_scenarios(cfg: Mapping) -> list[Scenario]:
    """Every configured scenario, one :class:`Scenario` per magnitude, in config order."""
    out = []
    for base, spec in cfg["adaptive"]["scenarios"].items():
        steps, rec = scenario_steps(spec, cfg, base)
        mags = [float(m) for m in spec["magnitudes"]]
        recording = None
        if rec is not None:
            recording = (tuple(float(v) for v in rec[0]), tuple(float(v) for v in rec[1]))
        for mag in mags:
            name = str(base) if len(mags) == 1 else f"{base}_m{mag:g}"
            out.append(
                Scenario(
                    name=name,
                    base=str(base),
                    magnitude=mag,
                    sequence=str(spec["sequence"]),
                    steps=tuple(float(v) for v in steps),
                    initial_seeing=float(steps[0]),
                    figure=None if spec["figure"] is None else int(spec["figure"]),
                    recording=recording,
                    zero_point_per=spec.get("zero_point_per"),
                )
            )
    names = [s.name for s in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"config key 'adaptive.scenarios': run names {dup} occur twice")
    return out


@dataclasses.dataclass(frozen=True)
class ScenarioPlan:
    """What a scenario run needs beyond its seeing: the gain and the initial defocus.

    Attributes
    ----------
    gain : float
        Integrator gain for the whole run.
    gain_seeing : float
        Sweep seeing whose g0 it is [arcsec].
    initial_defocus : float
        Eq. 4 defocus snapped to the bank [m].
    initial_defocus_eq4 : float
        Eq. 4 defocus before snapping [m].
    theta50 : float
        theta50 of the long-exposure image at the initial seeing [arcsec].
    """

    gain: float
    gain_seeing: float
    initial_defocus: float
    initial_defocus_eq4: float
    theta50: float


def scenario_gain(fits: xr.Dataset, mean_seeing: float) -> tuple[float, float]:
    """``g0`` of the sweep seeing closest to ``mean_seeing`` (finite g0 only).

    Returns
    -------
    gain, seeing : float
        The gain and the sweep seeing it belongs to [arcsec].
    """
    s = np.asarray(fits["seeing"].values, dtype=float)
    g = np.asarray(fits["g0"].transpose("seeing").values, dtype=float)
    ok = np.isfinite(g)
    if not ok.any():
        raise ValueError("fits store has no finite g0")
    idx = np.flatnonzero(ok)[np.argmin(np.abs(s[ok] - mean_seeing))]
    return float(g[idx]), float(s[idx])


def initial_defocus(
    system: System,
    seeing_arcsec: float,
    k2: float,
    bank_defocus: Sequence[float],
    bounds: tuple[float, float],
) -> tuple[float, float, float]:
    """Initial defocus from Eq. 4 and a long-exposure image at ``seeing_arcsec``.

    The image (``imaging.exposure_iterations`` frames spread over ``system.screen``,
    :func:`curvao.longexposure.long_exposure`) gives theta50 about the optical axis at
    the imaging wavelength, as in the k2 fit of ``fits.zarr``.

    Returns
    -------
    snapped, unsnapped, theta50_arcsec : float
        Defocus snapped to the bank within ``bounds`` [m], Eq. 4 before snapping [m],
        theta50 [arcsec].
    """
    from .longexposure import exposure_offsets, long_exposure

    cfg = system.cfg
    frames = int(cfg["imaging"]["exposure_iterations"])
    offsets = exposure_offsets(system.screen.shape[1], system.pupil.shape[0], frames)
    exp = long_exposure(
        system, float(seeing_arcsec), offsets, float(cfg["imaging"]["oversampling"])
    )
    theta = imaging.theta50(exp.image, exp.pixel_scale)
    diameter = float(cfg["telescope"]["diameter_m"])
    focal = float(cfg["telescope"]["focal_ratio"]) * diameter
    x = eq4_abscissa(
        theta, system.science_wavelength, system.sensing_wavelength, focal, _n_sub(cfg), diameter
    )
    raw = float(k2) * float(x)
    return snap(raw, bank_defocus, bounds), raw, theta / ARCSEC


def plan_scenarios(
    system: System,
    scenarios: Sequence[Scenario],
    fits: xr.Dataset,
    bank_defocus: Sequence[float],
) -> dict[str, ScenarioPlan]:
    """Gain and initial defocus of every scenario (one long exposure per initial seeing)."""
    cfg = system.cfg
    bounds = tuple(float(v) for v in cfg["adaptive"]["controller"]["bounds_m"])
    k2 = float(np.asarray(fits["k2"].values).reshape(()))
    cache: dict[float, tuple[float, float, float]] = {}
    out = {}
    for sc in scenarios:
        key = round(sc.initial_seeing, 9)
        if key not in cache:
            cache[key] = initial_defocus(system, sc.initial_seeing, k2, bank_defocus, bounds)
        snapped, raw, theta = cache[key]
        gain, gain_seeing = scenario_gain(fits, float(np.mean(sc.steps)))
        out[sc.name] = ScenarioPlan(gain, gain_seeing, snapped, raw, theta)
    return out


def _scenario_seed(seed: int, name: str, mode: str, realization: int = 0) -> np.random.SeedSequence:
    key = [int(seed), 3, zlib.crc32(name.encode()), zlib.crc32(mode.encode())]
    return stream_seed(key, realization)


def run_scenario(
    system: System,
    scenario: Scenario,
    mode: str,
    plan: ScenarioPlan,
    k3: float,
    make: Callable[[float], tuple[CurvatureSensor, np.ndarray]],
    bank_defocus: Sequence[float],
    realization: int = 0,
) -> dict[str, np.ndarray]:
    """One scenario run, defocus ``adjusted`` by the controller or ``held``.

    Parameters
    ----------
    system : System
        The Sec. 4 system of the realisation (:func:`adaptive_system` with
        ``realization``): its screen is the run's turbulence.
    scenario : Scenario
    mode : {"adjusted", "held"}
    plan : ScenarioPlan
        Gain and initial defocus.
    k3 : float
        Eq. 5 coefficient (used when adjusted).
    make : callable
        ``make(defocus) -> (sensor, command matrix)`` for a bank defocus (cache it).
    bank_defocus : sequence of float
        Defocus values of the bank [m].
    realization : int
        Realisation of the photon-noise stream (``system`` holds its screen).

    Returns
    -------
    dict
        ``seeing``, ``defocus`` [m], ``strehl``, ``strehl_running``, ``mirror_variance``
        [rad2], ``residual_rms`` [rad], each (iterations,); ``switches`` (int).
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    cfg = system.cfg
    ad = cfg["adaptive"]
    n = len(scenario.steps) * int(ad["iterations_per_seeing"])
    seeing_series = seeing.step_seeing(scenario.steps, int(ad["iterations_per_seeing"]), n)
    sensor, cmat = make(plan.initial_defocus)
    controller = None
    if mode == "adjusted":
        ctl = ad["controller"]
        controller = DefocusController(
            bank_defocus=list(bank_defocus),
            k3=float(k3),
            wavelength_s_m=system.sensing_wavelength,
            focal_ratio=float(cfg["telescope"]["focal_ratio"]),
            n_sub=_n_sub(cfg),
            make=make,
            initial=plan.initial_defocus,
            start=int(ctl["start"]),
            period=int(ctl["period"]),
            window=int(ctl["window"]),
            bounds=(float(ctl["bounds_m"][0]), float(ctl["bounds_m"][1])),
        )
    res = _loop(
        system,
        sensor,
        cmat,
        seeing_series,
        plan.gain,
        scenario.magnitude,
        _scenario_seed(int(cfg["seed"]), scenario.name, mode, realization),
        controller=controller,
        zero_point_per=scenario.zero_point_per,
    )
    if controller is None:
        defocus = np.full(n, plan.initial_defocus)
        switches = 0
    else:
        defocus = controller.defocus_series(n)
        switches = len(controller.history) - 1
    strehl = res.strehl_series
    return {
        "seeing": seeing_series,
        "defocus": defocus,
        "strehl": strehl,
        "strehl_running": np.cumsum(strehl) / np.arange(1, n + 1),
        "mirror_variance": res.mirror_variance,
        "residual_rms": res.residual_rms,
        "switches": switches,
    }


def _pad(values: Sequence[np.ndarray], length: int) -> np.ndarray:
    out = np.full((len(values), length), np.nan)
    for i, v in enumerate(values):
        out[i, : len(v)] = v
    return out


def make_adaptive_dataset(
    scenarios: Sequence[Scenario],
    plans: Mapping[tuple[int, str], ScenarioPlan],
    runs: Mapping[tuple[int, str, str], Mapping[str, np.ndarray]],
    cfg: Mapping,
    k3: float,
    k3_uncertainty: float,
    k2: float,
    k3_spread: float = float("nan"),
) -> xr.Dataset:
    """The Sec. 4 scenario store.

    Parameters
    ----------
    scenarios : sequence of Scenario
    plans : mapping
        ``{(realization, name): ScenarioPlan}`` for realisations ``0 ..
        realizations.adaptive - 1``.
    runs : mapping
        ``{(realization, name, mode): run_scenario output}`` for every realisation,
        scenario and mode.
    cfg : mapping
    k3, k3_uncertainty, k2, k3_spread : float
        Coefficients used (recorded as attributes).

    Returns
    -------
    xarray.Dataset
        Dims (realization, scenario, mode, iteration), (scenario, step) and the
        summaries over realisations; see the module notes. Scenarios shorter than the
        longest are NaN-padded.
    """
    ad = cfg["adaptive"]
    per = int(ad["iterations_per_seeing"])
    rate = float(ad["rate_hz"])
    n_real = realization_count(cfg, "adaptive")
    reals = range(n_real)
    names = [s.name for s in scenarios]
    n_it = max(len(s.steps) for s in scenarios) * per
    n_step = max(len(s.steps) for s in scenarios)

    def stack(key: str) -> np.ndarray:
        return np.stack(
            [
                np.stack([_pad([runs[(r, s, m)][key] for m in MODES], n_it) for s in names])
                for r in reals
            ]
        )

    def plan_values(field: str) -> np.ndarray:
        return np.array([[getattr(plans[(r, s)], field) for s in names] for r in reals])

    seeing_it = _pad([runs[(0, s, MODES[0])]["seeing"] for s in names], n_it)
    switches = np.array(
        [[[int(runs[(r, s, m)]["switches"]) for m in MODES] for s in names] for r in reals]
    )
    running = stack("strehl_running")
    last = np.array([len(s.steps) * per - 1 for s in scenarios])
    final = np.stack([running[r][np.arange(len(names)), :, last] for r in reals])
    gained = final[:, :, MODES.index("adjusted")] - final[:, :, MODES.index("held")]
    final_mean, final_spread = _summary(final)
    gained_mean, gained_spread = _summary(gained)
    run_dims = ("realization", "scenario", "mode", "iteration")
    data = {
        "seeing": _var(
            ("scenario", "iteration"),
            seeing_it,
            "arcsec",
            "seeing FWHM at 0.5 um during the iteration (the same in every realisation)",
        ),
        "seeing_step": _var(
            ("scenario", "step"),
            _pad([np.asarray(s.steps) for s in scenarios], n_step),
            "arcsec",
            "seeing FWHM at 0.5 um of each step of the sequence",
        ),
        "defocus": _var(run_dims, stack("defocus"), "m", f"{_DEFOCUS_LONG} in use"),
        "strehl": _var(
            run_dims, stack("strehl"), "1", "instantaneous Strehl at the imaging wavelength"
        ),
        "strehl_running": _var(
            run_dims,
            running,
            "1",
            "running average of the Strehl at the imaging wavelength from the first iteration",
        ),
        "mirror_variance": _var(
            run_dims,
            stack("mirror_variance"),
            "rad2",
            "mirror phase (2 k I V) spatial variance at the sensing wavelength",
        ),
        "residual_rms": _var(
            run_dims,
            stack("residual_rms"),
            "rad",
            "residual phase rms at the sensing wavelength",
        ),
        "strehl_final": _var(
            ("realization", "scenario", "mode"),
            final,
            "1",
            "average Strehl at the imaging wavelength over the whole run",
        ),
        "switches": _var(
            ("realization", "scenario", "mode"), switches, "1", "number of defocus changes"
        ),
        "strehl_gained": _var(
            ("realization", "scenario"),
            gained,
            "1",
            "strehl_final adjusted minus held: the average Strehl gained by adjusting",
        ),
        "strehl_final_mean": _var(
            ("scenario", "mode"), final_mean, "1", "strehl_final, mean over realisations"
        ),
        "strehl_final_spread": _var(
            ("scenario", "mode"),
            final_spread,
            "1",
            "strehl_final, standard deviation over realisations (ddof 1)",
        ),
        "strehl_gained_mean": _var(
            "scenario", gained_mean, "1", "strehl_gained, mean over realisations"
        ),
        "strehl_gained_spread": _var(
            "scenario",
            gained_spread,
            "1",
            "strehl_gained, standard deviation over realisations (ddof 1)",
        ),
        "gain": _var(
            "scenario",
            plan_values("gain")[0],
            "1",
            "integrator gain (g0 at the mean seeing)",
        ),
        "gain_seeing": _var(
            "scenario",
            plan_values("gain_seeing")[0],
            "arcsec",
            "sweep seeing closest to the mean seeing, whose g0 is the gain",
        ),
        "initial_defocus": _var(
            ("realization", "scenario"),
            plan_values("initial_defocus"),
            "m",
            "initial defocus: Eq. 4 snapped to the bank",
        ),
        "initial_defocus_eq4": _var(
            ("realization", "scenario"),
            plan_values("initial_defocus_eq4"),
            "m",
            "initial defocus given by Eq. 4 before snapping",
        ),
        "initial_theta50": _var(
            ("realization", "scenario"),
            plan_values("theta50"),
            "arcsec",
            "theta50 of the long-exposure image at the initial seeing (imaging wavelength)",
        ),
        "iterations": _var(
            "scenario", [len(s.steps) * per for s in scenarios], "1", "iterations run"
        ),
    }
    recs = [s for s in scenarios if s.recording is not None]
    rec_names: list[str] = []
    rec_t: list[np.ndarray] = []
    rec_s: list[np.ndarray] = []
    for s in recs:
        if s.base not in rec_names:
            rec_names.append(s.base)
            rec_t.append(np.asarray(s.recording[0]))
            rec_s.append(np.asarray(s.recording[1]))
    coords = {
        "realization": _realization_coord(n_real, "Sec. 4 screen and noise seeds"),
        "scenario": (
            "scenario",
            np.array(names, dtype=object),
            {"units": "1", "long_name": "scenario run name"},
        ),
        "mode": (
            "mode",
            np.array(MODES, dtype=object),
            {
                "units": "1",
                "long_name": "defocus adjusted by the controller, or held at its initial value",
            },
        ),
        "iteration": ("iteration", np.arange(n_it), {"units": "1", "long_name": "loop iteration"}),
        "time": (
            "iteration",
            np.arange(n_it) / rate,
            {"units": "s", "long_name": "time since the loop start"},
        ),
        "step": ("step", np.arange(n_step), {"units": "1", "long_name": "seeing step"}),
        "base_scenario": (
            "scenario",
            np.array([s.base for s in scenarios], dtype=object),
            {"units": "1", "long_name": "configured scenario (adaptive.scenarios key)"},
        ),
        "magnitude": (
            "scenario",
            [s.magnitude for s in scenarios],
            {"units": "mag", "long_name": "star magnitude"},
        ),
        "sequence": (
            "scenario",
            np.array([s.sequence for s in scenarios], dtype=object),
            {"units": "1", "long_name": "kind of seeing sequence"},
        ),
        "zero_point_per": (
            "scenario",
            np.array(
                [s.zero_point_per or str(cfg["source"]["zero_point_per"]) for s in scenarios],
                dtype=object,
            ),
            {
                "units": "1",
                "long_name": "photon-budget convention of the zero point (m2, aperture)",
            },
        ),
        "figure": (
            "scenario",
            [0 if s.figure is None else s.figure for s in scenarios],
            {"units": "1", "long_name": "paper figure drawn from the scenario (0: none)"},
        ),
        "initial_seeing": (
            "scenario",
            [s.initial_seeing for s in scenarios],
            {"units": "arcsec", "long_name": "seeing FWHM at 0.5 um of the long-exposure image"},
        ),
    }
    if rec_names:
        n_rec = max(t.size for t in rec_t)
        data["recording_time"] = _var(
            ("recording", "sample"),
            _pad(rec_t, n_rec),
            "s",
            "time of the recorded sample since the first",
        )
        data["recording_seeing"] = _var(
            ("recording", "sample"), _pad(rec_s, n_rec), "arcsec", "recorded seeing FWHM at 0.5 um"
        )
        coords["recording"] = (
            "recording",
            np.array(rec_names, dtype=object),
            {"units": "1", "long_name": "scenario whose seeing file is recorded"},
        )
        coords["sample"] = (
            "sample",
            np.arange(n_rec),
            {"units": "1", "long_name": "recorded sample"},
        )
    ctl = ad["controller"]
    return xr.Dataset(
        data,
        coords=coords,
        attrs={
            "title": "curvao Sec. 4 runs: defocus adjusted during the loop vs held",
            "k3": float(k3),
            "k3_uncertainty": float(k3_uncertainty),
            "k3_spread": float(k3_spread),
            "k2": float(k2),
            "realizations": n_real,
            "rate_hz": rate,
            "iterations_per_seeing": per,
            "controller_start": int(ctl["start"]),
            "controller_period": int(ctl["period"]),
            "controller_window": int(ctl["window"]),
            "controller_bounds_m": [float(v) for v in ctl["bounds_m"]],
            "science_wavelength_m": float(cfg["loop"]["science_wavelength_m"]),
            "sensing_wavelength_m": float(cfg["wfs"]["wavelength_m"]),
            "screen": _screen_attr(cfg),
            "photon_noise": bool(cfg["source"]["photon_noise"]),
        },
    )


# ---------------------------------------------------------------------------------------
# workers and drivers
# ---------------------------------------------------------------------------------------


class _Context:
    """What a worker process keeps between tasks: the Sec. 4 systems, the bank, sensors."""

    #: Sec. 4 systems of realisations > 0 kept at once (one screen each).
    kept_screens = 4

    def __init__(self, system_path: str, bank_path: str, cfg: Mapping):
        from .longexposure import load_system
        from .store import open_store

        self.cfg = cfg
        self.system = adaptive_system(load_system(system_path, dict(cfg)), cfg)
        bank = open_store(bank_path)
        try:
            self.bank = bank.load()
        finally:
            bank.close()
        self.bank_defocus = [float(v) for v in self.bank["defocus"].values]
        self._made: dict[str, tuple[CurvatureSensor, np.ndarray]] = {}
        self._systems: dict[int, System] = {}

    def system_of(self, realization: int) -> System:
        """The Sec. 4 system on the screen of ``realization`` (realisation 0: ``system``)."""
        r = int(realization)
        if r == 0:
            return self.system
        if r not in self._systems:
            if len(self._systems) >= self.kept_screens:
                self._systems.pop(next(iter(self._systems)))
            self._systems[r] = adaptive_system(self.system, self.cfg, realization=r)
        return self._systems[r]

    def make(self, defocus: float) -> tuple[CurvatureSensor, np.ndarray]:
        """Sensor and command matrix at a bank defocus, built once."""
        key = f"{float(defocus):.6f}"
        if key not in self._made:
            cmat = np.asarray(select_defocus(self.bank, float(defocus))["command_matrix"].values)
            self._made[key] = (self.system.sensor(float(defocus)), cmat)
        return self._made[key]


_CONTEXTS: dict[tuple[str, str, str], _Context] = {}


def _context(system_path: str, bank_path: str, cfg: Mapping) -> _Context:
    key = (str(system_path), str(bank_path), config_hash(cfg))
    if key not in _CONTEXTS:
        _CONTEXTS.clear()
        _CONTEXTS[key] = _Context(str(system_path), str(bank_path), cfg)
    return _CONTEXTS[key]


def k3_task(
    system_path: str,
    bank_path: str,
    cfg: Mapping,
    seeing_arcsec: float,
    defocus: float,
    gain: float,
    realization: int = 0,
) -> tuple[int, float, dict[str, np.ndarray], float]:
    """Worker task: one k3 loop; returns (realization, seeing, series, seconds)."""
    t0 = time.perf_counter()
    ctx = _context(system_path, bank_path, cfg)
    sensor, cmat = ctx.make(defocus)
    res = run_k3_loop(
        ctx.system_of(realization), cmat, seeing_arcsec, defocus, gain, sensor=sensor,
        realization=realization,
    )  # fmt: skip
    out = {"mirror_variance": res.mirror_variance, "strehl": res.strehl_series}
    return int(realization), seeing_arcsec, out, time.perf_counter() - t0


def scenario_task(
    system_path: str,
    bank_path: str,
    cfg: Mapping,
    scenario: Scenario,
    mode: str,
    plan: ScenarioPlan,
    k3: float,
    realization: int = 0,
) -> tuple[int, str, str, dict[str, np.ndarray], float]:
    """Worker task: one scenario run; returns (realization, name, mode, series, seconds)."""
    t0 = time.perf_counter()
    ctx = _context(system_path, bank_path, cfg)
    out = run_scenario(
        ctx.system_of(realization), scenario, mode, plan, k3, ctx.make, ctx.bank_defocus,
        realization,
    )  # fmt: skip
    return int(realization), scenario.name, mode, out, time.perf_counter() - t0


def describe_loops(cfg: Mapping, loops: Sequence[tuple[float, int]]) -> str:
    """One line: the number of loops, their iterations, and the iterations per Fresnel grid.

    Parameters
    ----------
    cfg : mapping
        Validated configuration (the grids of :func:`curvao.system.fresnel_grids`).
    loops : sequence of (defocus [m], iterations)
        One entry per loop; a defocus outside the bank counts as grid 0.
    """
    from .system import fresnel_grids

    grids = fresnel_grids(dict(cfg))
    bank = np.array(sorted(grids))
    by_grid: dict[int, int] = {}
    for defocus, iterations in loops:
        near = np.flatnonzero(np.abs(bank - float(defocus)) < 1e-9)
        n = grids[float(bank[near[0]])] if near.size else 0
        by_grid[n] = by_grid.get(n, 0) + int(iterations)
    total = sum(by_grid.values())
    parts = ", ".join(f"{n} px: {it / 1e6:.3g} M" for n, it in sorted(by_grid.items()))
    return f"{len(loops)} loops, {total / 1e6:.3g} M iterations; by Fresnel grid {parts}"


def _run_tasks(
    fn: Callable,
    tasks: Sequence[tuple],
    n_workers: int,
    scheduler: tuple,
    report: Callable[[str], None],
    label: Callable[[tuple], str],
) -> list:
    """Run ``fn(*args)`` for every task; in this process when one worker and no scheduler.

    ``scheduler``: address and security (:func:`curvao.cluster.scheduler_settings`).
    """
    results = []
    t0 = time.perf_counter()
    address, security = scheduler
    if n_workers <= 1 and not address:
        for k, args in enumerate(tasks, start=1):
            out = fn(*args)
            results.append(out)
            report(
                f"{label(out)} in {out[-1]:.1f} s; {k}/{len(tasks)} done, "
                f"elapsed {time.perf_counter() - t0:.0f} s"
            )
        return results
    from dask.distributed import as_completed

    client, cluster = make_client(n_workers, address, security)
    try:
        futures = [client.submit(fn, *args, pure=False) for args in tasks]
        index = {f.key: i for i, f in enumerate(futures)}
        slots: list = [None] * len(tasks)
        for k, fut in enumerate(as_completed(futures), start=1):
            out = fut.result()
            slots[index[fut.key]] = out
            report(
                f"{label(out)} in {out[-1]:.1f} s; {k}/{len(tasks)} done, "
                f"elapsed {time.perf_counter() - t0:.0f} s"
            )
        results = slots
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return results


def _open(path: str | os.PathLike) -> xr.Dataset:
    from .store import open_store

    ds = open_store(Path(path))
    try:
        return ds.load()
    finally:
        ds.close()


def run_k3_stage(
    system_path: str | os.PathLike,
    bank_path: str | os.PathLike,
    fits_path: str | os.PathLike,
    cfg: Mapping,
    n_workers: int = 1,
    report: Callable[[str], None] | None = None,
) -> xr.Dataset:
    """The k3 loops of every realisation and every seeing of ``fits.zarr`` with a finite
    l0, and the k3 dataset."""
    report = report or log.info
    check_adaptive_config(cfg)
    scheduler = scheduler_settings(cfg)  # a bad TLS setting stops here
    fits = reference_realization(_open(fits_path))
    require(fits, fits_path, FITS_VARIABLES, ordered=False)
    s = np.asarray(fits["seeing"].values, dtype=float)
    l0 = np.asarray(fits["l0"].transpose("seeing").values, dtype=float)
    g0 = np.asarray(fits["g0"].transpose("seeing").values, dtype=float)
    n_real = realization_count(cfg, "k3")
    order = [i for i in np.argsort(l0) if np.isfinite(l0[i]) and np.isfinite(g0[i])]
    tasks = [
        (str(system_path), str(bank_path), dict(cfg), float(s[i]), float(l0[i]), float(g0[i]), r)
        for r in range(n_real)  # realisation by realisation: a worker keeps few screens
        for i in order  # small defocus (large Fresnel grid) first
    ]
    n_it = int(cfg["adaptive"]["k3"]["iterations"])
    report(
        f"k3: {len(order)} seeing values x {n_real} realisations: "
        + describe_loops(cfg, [(t[4], n_it) for t in tasks])
        + f"; Sec. 4 screen {list(cfg['adaptive']['screen_pixels'])} px per realisation"
    )
    out = _run_tasks(
        k3_task,
        tasks,
        n_workers,
        scheduler,
        report,
        lambda r: f"k3 loop at {r[1]:.3f} arcsec, realisation {r[0]}",
    )
    return make_k3_dataset(fits, {(r[0], r[1]): r[2] for r in out}, cfg, fits_path)


def run_scenario_runs(
    system_path: str | os.PathLike,
    bank_path: str | os.PathLike,
    fits_path: str | os.PathLike,
    k3_path: str | os.PathLike,
    cfg: Mapping,
    scenarios: Sequence[Scenario],
    n_workers: int = 1,
    report: Callable[[str], None] | None = None,
) -> tuple[dict, dict, dict[str, float]]:
    """Every scenario in both modes for every realisation of ``realizations.adaptive``.

    Returns
    -------
    plans : dict
        ``{(realization, name): ScenarioPlan}``; the initial defocus from a long
        exposure on the realisation's Sec. 4 screen.
    runs : dict
        ``{(realization, name, mode): run_scenario output}``.
    coefficients : dict
        ``k3``, ``k3_uncertainty``, ``k3_spread`` (of ``k3.zarr``; NaN spread for a
        store without it) and ``k2`` (of ``fits.zarr``).
    """
    from .longexposure import image_grid_size

    report = report or log.info
    check_adaptive_config(cfg)
    scheduler = scheduler_settings(cfg)  # a bad TLS setting stops here
    fits = reference_realization(_open(fits_path))
    require(fits, fits_path, {**FITS_VARIABLES, "k2": ()}, ordered=False)
    k3ds = _open(k3_path)
    require(k3ds, k3_path, {"k3": (), "k3_uncertainty": ()})

    def scalar(ds: xr.Dataset, name: str) -> float:
        return float(np.asarray(ds[name].values).reshape(())) if name in ds else float("nan")

    coefficients = {
        "k3": scalar(k3ds, "k3"),
        "k3_uncertainty": scalar(k3ds, "k3_uncertainty"),
        "k3_spread": scalar(k3ds, "k3_spread"),
        "k2": scalar(fits, "k2"),
    }
    n_real = realization_count(cfg, "adaptive")
    ctx = _context(str(system_path), str(bank_path), cfg)
    im = cfg["imaging"]
    initial = sorted({round(sc.initial_seeing, 9) for sc in scenarios})
    report(
        f"initial defocus: {n_real} realisations x {len(initial)} initial seeing values = "
        f"{n_real * len(initial)} long exposures of {im['exposure_iterations']} frames on a "
        f"{image_grid_size(ctx.system.pupil, float(im['oversampling']))} px pupil grid"
    )
    t0 = time.perf_counter()
    plans = {}
    for r in range(n_real):
        for name, p in plan_scenarios(ctx.system_of(r), scenarios, fits, ctx.bank_defocus).items():
            plans[(r, name)] = p
    for sc in scenarios:
        p = plans[(0, sc.name)]
        eq4 = ", ".join(f"{plans[(r, sc.name)].initial_defocus:.2f}" for r in range(n_real))
        report(
            f"{sc.name}: initial seeing {sc.initial_seeing:.3g} arcsec, theta50 {p.theta50:.3f} "
            f"arcsec (realisation 0), Eq. 4 defocus per realisation {eq4} m, gain {p.gain:g} "
            f"(g0 at {p.gain_seeing:.3g} arcsec)"
        )
    report(f"initial defocus of {len(scenarios)} runs in {time.perf_counter() - t0:.1f} s")
    tasks = [
        (str(system_path), str(bank_path), dict(cfg), sc, mode, plans[(r, sc.name)],
         coefficients["k3"], r)
        for r in range(n_real)  # realisation by realisation: a worker keeps few screens
        for sc in scenarios
        for mode in MODES
    ]  # fmt: skip
    per = int(cfg["adaptive"]["iterations_per_seeing"])
    report(
        f"{len(scenarios)} scenario runs x {len(MODES)} modes x {n_real} realisations: "
        + describe_loops(cfg, [(t[5].initial_defocus, len(t[3].steps) * per) for t in tasks])
        + " (adjusted runs counted at their initial defocus)"
    )
    out = _run_tasks(
        scenario_task,
        tasks,
        n_workers,
        scheduler,
        report,
        lambda r: (
            f"{r[1]} ({r[2]}, realisation {r[0]}): final average Strehl "
            f"{r[3]['strehl_running'][-1]:.3f}"
        ),
    )
    return plans, {(r[0], r[1], r[2]): r[3] for r in out}, coefficients


def run_adaptive_stage(
    system_path: str | os.PathLike,
    bank_path: str | os.PathLike,
    fits_path: str | os.PathLike,
    k3_path: str | os.PathLike,
    cfg: Mapping,
    n_workers: int = 1,
    report: Callable[[str], None] | None = None,
) -> xr.Dataset:
    """Every scenario in both modes and every realisation, and the scenario dataset."""
    scenarios = expand_scenarios(cfg)
    plans, runs, c = run_scenario_runs(
        system_path, bank_path, fits_path, k3_path, cfg, scenarios, n_workers, report
    )
    return make_adaptive_dataset(
        scenarios, plans, runs, cfg, c["k3"], c["k3_uncertainty"], c["k2"], c["k3_spread"]
    )
