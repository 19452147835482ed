"""The Fig. 6 magnitude scan: the Strehl gained by adjusting the defocus, against photons.

The paper's Fig. 6 shows the defocus adjusted during the loop doing better than a
defocus held at its initial value for faint stars (magnitudes 9 and 11) and no better
for a bright one (5). This stage measures that effect over a range of star magnitudes
and under both readings of the zero point (``source.zero_point_per``: ``m2``, photons
per square metre as Table 1 gives it, and ``aperture``, per telescope aperture as in
YAO), so that the gain can be read against the photon budget itself.

Configuration (``magnitude_scan``; null: no scan)::

    magnitude_scan:
      scenario: faint           # a scenario of adaptive.scenarios: seeing sequence, steps,
                                #   initial seeing (Fig. 6: random 0.1-1.8", set at 1.6")
      magnitudes: [5.0, 7.0, 9.0, 11.0, 12.0, 13.0, 14.0, 15.0]
      zero_points: [m2, aperture]

For every zero point ``z`` and magnitude ``m`` the scenario is run adjusted and held,
as :func:`curvao.pipeline.adaptive.scenarios.run_scenario` runs it, for each of
``realizations.adaptive``
realisations (own Sec. 4 screen and noise; the same seeing sequence, gain and k3). The
run is named ``<scenario>_scan_<z>_m<m>``; the name seeds its photon noise. The initial
defocus (Eq. 4 from the long exposure at the initial seeing) and the gain do not depend
on the star, so one long exposure per realisation serves every run.

Store ``results/magnitude_scan.zarr`` (:func:`make_magnitude_scan_dataset`), dims
(realization, zero_point, magnitude, mode, iteration): ``defocus`` [m] and
``strehl_running`` (realization, zero_point, magnitude, mode, iteration);
``strehl_final``, ``switches`` (realization, zero_point, magnitude, mode);
``strehl_gained`` = adjusted - held ``strehl_final`` (realization, zero_point,
magnitude), its ``_mean`` and ``_spread`` (standard deviation over realisations, ddof 1)
(zero_point, magnitude); ``strehl_final_mean`` / ``_spread`` (zero_point, magnitude,
mode); ``initial_defocus`` [m], ``initial_theta50`` [arcsec] (realization); ``seeing``
(iteration) and ``seeing_step`` (step) [arcsec]; ``gain``. Coordinates
``photons_per_subaperture`` (zero_point, magnitude): star photons per sub-aperture per
frame at the Sec. 4 rate, both defocused images together (the budget of
:func:`curvao.wfs.photons.photon_budget` over the sub-apertures); ``sky_photons_per_subaperture``
(zero_point): sky photons per sub-aperture, per image and frame; ``run`` (zero_point,
magnitude): the run name.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable, Mapping, Sequence

import numpy as np
import xarray as xr

from curvao.config.messages import ConfigError
from curvao.config.settings import Settings
from curvao.pipeline.adaptive.scenarios import Scenario, ScenarioPlan, expand_scenario
from curvao.pipeline.adaptive.store import make_adaptive_dataset
from curvao.pipeline.adaptive.tasks import run_scenario_runs, section4_inputs
from curvao.system import System, photon_noise

__all__ = [
    "SCAN_VARIABLES",
    "check_magnitude_scan",
    "make_magnitude_scan_dataset",
    "photons_per_subaperture",
    "run_magnitude_scan_stage",
    "scan_scenarios",
]

#: Variables of the scenario store kept in the scan store (and their new dims).
SCAN_VARIABLES: dict[str, tuple[str, ...]] = {
    "defocus": ("realization", "zero_point", "magnitude", "mode", "iteration"),
    "strehl_running": ("realization", "zero_point", "magnitude", "mode", "iteration"),
    "strehl_final": ("realization", "zero_point", "magnitude", "mode"),
    "switches": ("realization", "zero_point", "magnitude", "mode"),
    "strehl_gained": ("realization", "zero_point", "magnitude"),
    "strehl_final_mean": ("zero_point", "magnitude", "mode"),
    "strehl_final_spread": ("zero_point", "magnitude", "mode"),
    "strehl_gained_mean": ("zero_point", "magnitude"),
    "strehl_gained_spread": ("zero_point", "magnitude"),
}
#: Variables the same for every run of the scan (taken from its first run).
_COMMON = {
    "initial_defocus": ("realization",),
    "initial_defocus_eq4": ("realization",),
    "initial_theta50": ("realization",),
    "seeing": ("iteration",),
    "seeing_step": ("step",),
    "gain": (),
    "gain_seeing": (),
}


def check_magnitude_scan(settings: Settings) -> None:
    """The checks of a scan about to run
    (:meth:`~curvao.config.sections.adaptive.MagnitudeScanSettings.check_scan`).

    The scenario must be one of ``adaptive.scenarios``; photon noise on (without it
    every magnitude gives the same loop). :func:`scan_scenarios`
    makes these checks, and the workflow makes them before any job runs
    (``workflow/rules/adaptive.smk``).

    Parameters
    ----------
    settings : Settings
        The configuration.

    Raises
    ------
    ConfigError
        Naming the key, its value and what is allowed.
    """
    scan = settings.magnitude_scan
    if scan is not None:
        scan.check_scan(settings)


def scan_scenarios(settings: Settings) -> list[Scenario]:
    """The scan's runs, zero point by zero point and magnitude by magnitude.

    Each is the configured scenario ``magnitude_scan.scenario`` of ``settings`` with one
    magnitude and one zero-point reading, named ``<scenario>_scan_<zero point>_m<magnitude>``
    (the name seeds the run's photon noise), with no paper figure. A null
    ``magnitude_scan``, or one that fails :func:`check_magnitude_scan`, raises
    :class:`ConfigError`.
    """
    check_magnitude_scan(settings)
    scan = settings.magnitude_scan
    if scan is None:
        raise ConfigError("config key 'magnitude_scan' is null: no scan is configured")
    (base, *_) = expand_scenario(settings, settings.adaptive.scenario(scan.scenario))
    out = []
    for zp, mag in itertools.product(scan.zero_points, scan.magnitudes):
        out.append(
            Scenario(
                name=f"{base.base}_scan_{zp}_m{float(mag):g}",
                base=base.base,
                magnitude=float(mag),
                sequence=base.sequence,
                steps=base.steps,
                initial_seeing=base.initial_seeing,
                figure=None,
                recording=base.recording,
                zero_point_per=str(zp),
            )
        )
    return out


def photons_per_subaperture(
    system: System, magnitude: float, zero_point_per: str
) -> tuple[float, float]:
    """Photon budget of one sub-aperture per Sec. 4 frame.

    The budget the loop uses (:func:`curvao.system.photon_noise` of ``system`` with
    the given magnitude and zero-point reading, the other ``source`` keys as
    configured): the star photons of a frame, both defocused images together, shared by
    the ``N`` equal-area sub-apertures (one per actuator), and the sky photons per
    sub-aperture and image.

    Parameters
    ----------
    system : System
        The Sec. 4 system (:func:`curvao.pipeline.adaptive.loops.adaptive_system`: its rate).
    magnitude : float
        Star magnitude.
    zero_point_per : {"m2", "aperture"}
        Reading of ``source.zero_point``.

    Returns
    -------
    star, sky : float
        [photons per sub-aperture per frame]
    """
    noise = photon_noise(system, float(magnitude), zero_point_per)
    if noise is None:
        raise ValueError("source.photon_noise is false: there is no photon budget")
    return noise.star_photons / system.n_act, noise.sky_photons


def _split(da: xr.DataArray, shape: tuple[int, int], dims: tuple[str, ...]) -> xr.DataArray:
    """``da`` with its ``scenario`` axis (zero-point major) split into (zero_point, magnitude)."""
    axis = da.dims.index("scenario")
    values = np.asarray(da.values).reshape(da.shape[:axis] + shape + da.shape[axis + 1 :])
    split = (*da.dims[:axis], "zero_point", "magnitude", *da.dims[axis + 1 :])
    return xr.DataArray(values, dims=split, attrs=dict(da.attrs)).transpose(*dims)


def make_magnitude_scan_dataset(
    scenarios: Sequence[Scenario],
    plans: Mapping[tuple[int, str], ScenarioPlan],
    runs: Mapping[tuple[int, str, str], Mapping[str, np.ndarray]],
    settings: Settings,
    coefficients: Mapping[str, float],
    budget: np.ndarray,
) -> xr.Dataset:
    """The magnitude-scan store (module notes) from the runs of :func:`scan_scenarios`.

    Parameters
    ----------
    scenarios : sequence of Scenario
        :func:`scan_scenarios` of ``settings``, in its order (zero point, then magnitude).
    plans, runs : mapping
        As for :func:`curvao.pipeline.adaptive.store.make_adaptive_dataset`.
    settings : Settings
        The configuration (its ``magnitude_scan`` section must not be null).
    coefficients : mapping
        ``k3``, ``k3_uncertainty``, ``k3_spread``, ``k2`` used (attributes).
    budget : ndarray, shape (zero points, magnitudes, 2)
        :func:`photons_per_subaperture` (star, sky) of every run.
    """
    scan = settings.magnitude_scan
    if scan is None:
        raise ConfigError("config key 'magnitude_scan' is null: no scan is configured")
    zps = list(scan.zero_points)
    mags = list(scan.magnitudes)
    shape = (len(zps), len(mags))
    expected = [f"{s.base}_scan_{z}_m{m:g}" for s in scenarios[:1] for z in zps for m in mags]
    if [s.name for s in scenarios] != expected:
        raise ValueError("the scenarios are not those of scan_scenarios(settings), in its order")
    budget = np.asarray(budget, dtype=float)
    if budget.shape != (*shape, 2):
        raise ValueError(f"budget has shape {budget.shape}, expected {(*shape, 2)}")
    c = coefficients
    ds = make_adaptive_dataset(
        scenarios, plans, runs, settings, c["k3"], c["k3_uncertainty"], c["k2"], c["k3_spread"]
    )
    out = xr.Dataset({name: _split(ds[name], shape, dims) for name, dims in SCAN_VARIABLES.items()})
    first = ds.isel(scenario=0)
    for name, dims in _COMMON.items():
        out[name] = first[name].transpose(*dims).reset_coords(drop=True)
    coords = {name: ds[name] for name in ("realization", "mode", "iteration", "time", "step")}
    out = out.assign_coords(coords).assign_coords(
        zero_point=(
            "zero_point",
            np.array(zps, dtype=object),
            {
                "units": "1",
                "long_name": "reading of source.zero_point: per m2 (Table 1) or per aperture (YAO)",
            },
        ),
        magnitude=("magnitude", mags, {"units": "mag", "long_name": "star magnitude"}),
        photons_per_subaperture=(
            ("zero_point", "magnitude"),
            budget[..., 0],
            {
                "units": "1",
                "long_name": "star photons per sub-aperture per frame (both defocused images) "
                "at the Sec. 4 rate",
            },
        ),
        sky_photons_per_subaperture=(
            "zero_point",
            budget[:, 0, 1],
            {"units": "1", "long_name": "sky photons per sub-aperture per frame in each image"},
        ),
        run=(
            ("zero_point", "magnitude"),
            np.array([s.name for s in scenarios], dtype=object).reshape(shape),
            {"units": "1", "long_name": "run name (seeds its photon noise)"},
        ),
    )
    out.attrs = {
        **ds.attrs,
        "title": "curvao magnitude scan: average Strehl gained by adjusting the defocus",
        "scenario": scan.scenario,
    }
    return out


def run_magnitude_scan_stage(
    system_path: str | os.PathLike,
    bank_path: str | os.PathLike,
    fits_path: str | os.PathLike,
    k3_path: str | os.PathLike,
    settings: Settings,
    n_workers: int = 1,
    report: Callable[[str], None] | None = None,
) -> xr.Dataset:
    """Every run of the scan in both modes and every realisation, and the scan dataset."""
    scenarios = scan_scenarios(settings)
    plans, runs, coefficients = run_scenario_runs(
        system_path, bank_path, fits_path, k3_path, settings, scenarios, n_workers, report
    )
    system = section4_inputs(str(system_path), str(bank_path), settings).system
    budget = np.array(
        [[photons_per_subaperture(system, s.magnitude, s.zero_point_per)] for s in scenarios]
    ).reshape(len(settings.magnitude_scan.zero_points), -1, 2)
    return make_magnitude_scan_dataset(scenarios, plans, runs, settings, coefficients, budget)
