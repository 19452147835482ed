"""The Sec. 4 scenario runs: seeing sequences expanded into run pairs (adjusted, held), the
initial defocus of Eq. 4, the gain, and one run of the loop with the defocus controller.

Each configured scenario is a seeing sequence of ``steps`` values, one per
``adaptive.iterations_per_seeing`` iterations, expanded into one run pair per star
magnitude (named ``<scenario>_m<magnitude>`` when a scenario has several), and run
for every realisation. The seeing sequence is the same for all realisations (it is
the scenario, not the turbulence). At each iteration the normalised screen window
is scaled to the seeing of that iteration, ``(dx / r0(seeing_t))^(5/6)``
(:func:`~curvao.pipeline.adaptive.loops.seeing_turbulence`). The initial defocus is Eq. 4:
``k2`` of ``fits.zarr`` times the Eq. 4 abscissa of theta50 of an uncorrected
long-exposure image at the initial seeing on the realisation's Sec. 4 screen
(:func:`curvao.pipeline.sweep.longexposure.long_exposure`, frames spread over the screen), snapped
to the bank within ``adaptive.controller.bounds_m``. The gain is ``g0`` of
``fits.zarr`` at the sweep seeing closest to the mean seeing of the sequence, kept
for the whole run. Mode ``adjusted`` runs the controller (the pooled k3 of
``k3.zarr``); mode ``held`` keeps the initial defocus.

Settings, screens and realisations: :mod:`curvao.pipeline.adaptive.loops`; the store:
:mod:`curvao.pipeline.adaptive.store`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import numpy as np
import xarray as xr

from curvao.atmosphere import seeing_files, seeing_sequences
from curvao.config.messages import ConfigError
from curvao.config.settings import ScenarioSettings, Settings
from curvao.control.bank import snap
from curvao.control.defocus_control import DefocusController
from curvao.optics import focal_plane
from curvao.pipeline.adaptive.loops import _loop
from curvao.pipeline.sweep.fits import (
    eq4_abscissa,
)
from curvao.pipeline.sweep.longexposure import exposure_offsets, long_exposure
from curvao.seeds import scenario_seed
from curvao.system import System
from curvao.units import ARCSEC
from curvao.wfs.curvature import CurvatureSensor

__all__ = [
    "MODES",
    "Scenario",
    "ScenarioPlan",
    "expand_scenario",
    "expand_scenarios",
    "initial_defocus",
    "plan_scenarios",
    "run_scenario",
    "scenario_gain",
    "scenario_steps",
]

#: Modes of every scenario, in the order of the ``mode`` coordinate.
MODES: tuple[str, ...] = ("adjusted", "held")


def _screen_attr(settings: Settings) -> str:
    return (
        f"generated, rng(stream_key([seed, 1], realization)), "
        f"{list(settings.adaptive.screen_pixels)} px"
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
    spec: ScenarioSettings, settings: Settings
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
    """Seeing per step of one configured scenario, and its recording for a file.

    ``initial_seeing_arcsec`` (when not null) replaces the first step: the long-exposure
    image is taken at the seeing the run starts with.

    Parameters
    ----------
    spec : ScenarioSettings
        The scenario (an entry of ``settings.adaptive.scenarios``).
    settings : Settings
        The configuration (the master seed, the duration of a seeing step).

    Returns
    -------
    steps : ndarray, shape (steps,)
        [arcsec at 0.5 um]
    recording : (time_s, seeing_arcsec) or None
        The samples read from the file (:func:`curvao.atmosphere.seeing_files.read_seeing_file`).
    """
    n = spec.steps
    kind = spec.sequence
    name = spec.name
    recording = None
    if kind == "rising":
        values = seeing_sequences.rising_sequence(spec.start_arcsec, spec.stop_arcsec, n)
    elif kind == "random":
        rng = np.random.default_rng([settings.seed, 2, spec.seed_offset])
        values = seeing_sequences.random_sequence(n, spec.low_arcsec, spec.high_arcsec, rng)
    elif kind == "file":
        t, s = seeing_files.read_seeing_file(spec.path, spec.format)
        step_s = settings.adaptive.step_s
        try:
            values = seeing_sequences.resample_to_steps(t, s, n, step_s, spec.mode)
        except ValueError as err:
            raise ValueError(f"scenario {name!r}, {spec.path}: {err}") from None
        recording = (t, s)
    else:
        raise ValueError(f"scenario {name!r}: unknown sequence {kind!r}")
    values = np.array(values, dtype=float)
    if spec.initial_seeing_arcsec is not None:
        values[0] = spec.initial_seeing_arcsec
    return values, recording


def _check_run_names(runs: list[Scenario]) -> list[Scenario]:
    names = [s.name for s in runs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"config key 'adaptive.scenarios': run names {dup} occur twice")
    return runs


def expand_scenario(settings: Settings, spec: ScenarioSettings) -> list[Scenario]:
    """One configured scenario, one :class:`Scenario` per magnitude, in its order.

    Parameters
    ----------
    settings : Settings
        The configuration.
    spec : ScenarioSettings
        The scenario (an entry of ``settings.adaptive.scenarios``).

    Raises
    ------
    ConfigError
        If two of its runs have the same name.
    """
    steps, rec = scenario_steps(spec, settings)
    mags = list(spec.magnitudes)
    recording = None
    if rec is not None:
        recording = (tuple(float(v) for v in rec[0]), tuple(float(v) for v in rec[1]))
    out = []
    for mag in mags:
        name = spec.name if len(mags) == 1 else f"{spec.name}_m{mag:g}"
        out.append(
            Scenario(
                name=name,
                base=spec.name,
                magnitude=mag,
                sequence=spec.sequence,
                steps=tuple(float(v) for v in steps),
                initial_seeing=float(steps[0]),
                figure=spec.figure,
                recording=recording,
                zero_point_per=spec.zero_point_per,
            )
        )
    return _check_run_names(out)


def expand_scenarios(settings: Settings) -> list[Scenario]:
    """Every configured scenario, one :class:`Scenario` per magnitude, in config order
    (:func:`expand_scenario` of each).

    Raises
    ------
    ConfigError
        If two runs have the same name.
    """
    return _check_run_names(
        [run for spec in settings.adaptive.scenarios for run in expand_scenario(settings, spec)]
    )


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

    The image (``focal_plane.exposure_iterations`` frames spread over ``system.screen``,
    :func:`curvao.pipeline.sweep.longexposure.long_exposure`) gives theta50 about the optical axis
    at
    the imaging wavelength, as in the k2 fit of ``fits.zarr``.

    Returns
    -------
    snapped, unsnapped, theta50_arcsec : float
        Defocus snapped to the bank within ``bounds`` [m], Eq. 4 before snapping [m],
        theta50 [arcsec].
    """

    settings = system.settings
    imaging, tel = settings.imaging, settings.telescope
    frames = imaging.exposure_iterations
    offsets = exposure_offsets(system.screen.shape[1], system.pupil.shape[0], frames)
    exp = long_exposure(system, float(seeing_arcsec), offsets, imaging.oversampling)
    theta = focal_plane.theta50(exp.image, exp.pixel_scale)
    n_sub = settings.wfs.n_subapertures
    x = eq4_abscissa(
        theta,
        system.science_wavelength,
        system.sensing_wavelength,
        tel.focal_length_m,
        n_sub,
        tel.diameter_m,
    )
    raw = float(k2) * float(x)
    return float(snap(raw, bank_defocus, bounds)), raw, theta / ARCSEC


def plan_scenarios(
    system: System,
    scenarios: Sequence[Scenario],
    fits: xr.Dataset,
    bank_defocus: Sequence[float],
) -> dict[str, ScenarioPlan]:
    """Gain and initial defocus of every scenario (one long exposure per initial seeing)."""
    bounds = system.settings.adaptive.controller.bounds_m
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
        The Sec. 4 system of the realisation
        (:func:`~curvao.pipeline.adaptive.loops.adaptive_system` with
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
    settings = system.settings
    ad = settings.adaptive
    per = ad.iterations_per_seeing
    n = len(scenario.steps) * per
    seeing_series = seeing_sequences.step_seeing(scenario.steps, per, n)
    sensor, cmat = make(plan.initial_defocus)
    controller = None
    if mode == "adjusted":
        ctl = ad.controller
        controller = DefocusController(
            bank_defocus=list(bank_defocus),
            k3=float(k3),
            wavelength_s_m=system.sensing_wavelength,
            focal_ratio=settings.telescope.focal_ratio,
            n_sub=settings.wfs.n_subapertures,
            make=make,
            initial=plan.initial_defocus,
            start=ctl.start,
            period=ctl.period,
            window=ctl.window,
            bounds=ctl.bounds_m,
        )
    res = _loop(
        system,
        sensor,
        cmat,
        seeing_series,
        plan.gain,
        scenario.magnitude,
        scenario_seed(settings.seed, scenario.name, mode, realization),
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
