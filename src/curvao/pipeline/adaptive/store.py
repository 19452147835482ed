"""The store of the Sec. 4 scenario runs (:func:`make_adaptive_dataset`).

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
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import xarray as xr

from curvao.config.settings import Settings
from curvao.pipeline.adaptive.k3 import _realization_coord
from curvao.pipeline.adaptive.loops import _DEFOCUS_LONG, _var
from curvao.pipeline.adaptive.scenarios import (
    MODES,
    Scenario,
    ScenarioPlan,
    _screen_attr,
)
from curvao.pipeline.sweep.fits import (
    _summary,
)

__all__ = [
    "make_adaptive_dataset",
]


def _pad(values: Sequence[np.ndarray], length: int) -> np.ndarray:
    out = np.full((len(values), length), np.nan)
    for i, v in enumerate(values):
        out[i, : len(v)] = v
    return out


def make_adaptive_dataset(
    scenarios: Sequence[Scenario],
    plans: Mapping[tuple[int, str], ScenarioPlan],
    runs: Mapping[tuple[int, str, str], Mapping[str, np.ndarray]],
    settings: Settings,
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
    settings : Settings
        The configuration.
    k3, k3_uncertainty, k2, k3_spread : float
        Coefficients used (recorded as attributes).

    Returns
    -------
    xarray.Dataset
        Dims (realization, scenario, mode, iteration), (scenario, step) and the
        summaries over realisations; see the module notes. Scenarios shorter than the
        longest are NaN-padded.
    """
    ad = settings.adaptive
    per = ad.iterations_per_seeing
    rate = ad.rate_hz
    n_real = settings.realizations.of("adaptive")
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
            "mirror-phase (2 k I V) variance of Eq. 5 at the sensing wavelength "
            "(definition: attribute phase_variance)",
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
                [s.zero_point_per or settings.source.zero_point_per for s in scenarios],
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
    ctl = ad.controller
    return xr.Dataset(
        data,
        coords=coords,
        attrs={
            "title": "curvao Sec. 4 runs: defocus adjusted during the loop vs held",
            "k3": float(k3),
            "k3_uncertainty": float(k3_uncertainty),
            "k3_spread": float(k3_spread),
            "k2": float(k2),
            "phase_variance": settings.adaptive.phase_variance,
            "realizations": n_real,
            "rate_hz": rate,
            "iterations_per_seeing": per,
            "controller_start": ctl.start,
            "controller_period": ctl.period,
            "controller_window": ctl.window,
            "controller_bounds_m": list(ctl.bounds_m),
            "science_wavelength_m": settings.loop.science_wavelength_m,
            "sensing_wavelength_m": settings.wfs.wavelength_m,
            "screen": _screen_attr(settings),
            "photon_noise": settings.source.photon_noise,
        },
    )
