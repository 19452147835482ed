"""What the Sec. 4 stages share: the system at the Sec. 4 rate, its screen, the seeing.

The k3 calibration of Eq. 5 (:mod:`curvao.pipeline.adaptive.k3`) and the scenario
runs of Figs. 3-6 (:mod:`curvao.pipeline.adaptive.scenarios`, stored by
:mod:`curvao.pipeline.adaptive.store`, run by :mod:`curvao.pipeline.adaptive.tasks`) run the loop
of the Sec. 3 system at the Sec. 4 settings of the
``adaptive`` configuration section: 200 Hz (so the 2 m/s wind moves the screen by
0.28 px per frame and a frame collects 5 times the photons of a 1 kHz frame) on a
screen of its own, ``adaptive.screen_pixels``, generated here with
:func:`curvao.atmosphere.phase_screens.make_phase_screen` (:func:`adaptive_screen`; the Sec. 3
screen
of ``system.zarr`` uses ``[seed, 0]``). Every loop starts with the pupil window at
column 0 of that screen.

Realisations (:mod:`curvao.seeds`): both stages repeat their loops over
``realizations.k3`` and ``realizations.adaptive`` realisations. Realisation ``r`` has
its own Sec. 4 screen, drawn from ``rng(stream_key([seed, 1], r))``, and its own noise
streams (the noise keys below with ``r`` appended for ``r > 0``); realisation 0 is the
single-realisation run, bit for bit. Every realisation uses the per-seeing optimum
(l0, g0) of realisation 0 of ``fits.zarr``
(:func:`curvao.pipeline.sweep.fits.reference_realization`,
the one with the full sweep grid) and the pooled ``k2``: the realisations measure how
the Sec. 4 results scatter with the turbulence at fixed settings.

Determinism: the photon noise of a k3 loop is seeded by the master seed and its
(seeing, defocus, gain), that of a scenario run by the master seed, the scenario name
and the mode, each with the realisation appended for ``r > 0``; random sequences by
``[seed, 2, seed_offset]``. Results do not depend on the number of workers or the
order of the tasks.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Sequence

import numpy as np

from curvao.atmosphere import phase_screens
from curvao.config.settings import Settings
from curvao.control.defocus_control import variance_form
from curvao.control.loop import LoopResult, run_closed_loop
from curvao.pipeline.runner.loop_runs import moving_window_phase
from curvao.seeds import stream_key
from curvao.system import System, photon_noise
from curvao.units import seeing_to_r0
from curvao.wfs.curvature import CurvatureSensor

__all__ = [
    "FITS_VARIABLES",
    "adaptive_screen",
    "adaptive_system",
    "seeing_turbulence",
]

log = logging.getLogger("curvao.pipeline.adaptive.loops")
#: Variables (and dims) the Sec. 4 stages read from ``results/fits.zarr``.
FITS_VARIABLES: dict[str, tuple[str, ...]] = {"l0": ("seeing",), "g0": ("seeing",)}

_SEEING = {"units": "arcsec", "long_name": "seeing FWHM at 0.5 um"}
_DEFOCUS_LONG = "defocus distance l in the f/60 beam"


def _var(dims, data, units: str, long_name: str) -> tuple:
    return (dims, data, {"units": units, "long_name": long_name})


# ---------------------------------------------------------------------------------------
# the Sec. 4 screen and turbulence
# ---------------------------------------------------------------------------------------


def adaptive_screen(settings: Settings, realization: int = 0) -> np.ndarray:
    """The Sec. 4 phase screen of a realisation [rad for r0 = 1 pixel], float32.

    ``adaptive.screen_pixels`` (rows, columns), generated with
    :func:`curvao.atmosphere.phase_screens.make_phase_screen` from
    ``numpy.random.default_rng(stream_key([seed, 1], realization))`` (realisation 0:
    ``[seed, 1]``), with ``atmosphere.subharmonics`` and ``atmosphere.outer_scale_m`` as
    the Sec. 3 screen.
    """
    atm = settings.atmosphere
    outer = atm.outer_scale_m
    screen = phase_screens.make_phase_screen(
        settings.adaptive.screen_pixels,
        np.random.default_rng(stream_key([settings.seed, 1], realization)),
        subharmonics=atm.subharmonics,
        outer_scale_px=None if outer is None else outer / settings.telescope.pixel_size_m,
    )
    return screen.astype(np.float32)


def adaptive_system(
    system: System, screen: np.ndarray | None = None, realization: int = 0
) -> System:
    """The Sec. 3 system at the Sec. 4 frame rate ``adaptive.rate_hz`` on the Sec. 4
    screen of ``realization`` (or on ``screen``, when given)."""
    settings = system.settings
    if screen is None:
        screen = adaptive_screen(settings, realization)
    screen = np.asarray(screen, dtype=np.float32)
    return dataclasses.replace(system, rate_hz=settings.adaptive.rate_hz, screen=screen)


def seeing_turbulence(
    system: System, seeing_per_iteration: Sequence[float] | np.ndarray, start_px: float = 0.0
) -> Callable[[int], np.ndarray]:
    """Turbulent phase on the pupil pixels at iteration ``t`` for a seeing changing in time.

    The screen window moves with the wind as in
    :func:`curvao.pipeline.runner.loop_runs.turbulence_sequence`
    (``wind / rate`` per frame, rate ``system.rate_hz``) and is scaled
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
    values = np.asarray(seeing_per_iteration, dtype=float)
    if values.ndim != 1 or values.size == 0 or not np.all(values > 0):
        raise ValueError("seeing_per_iteration must be a non-empty 1-D array of positive seeing")
    r0 = np.asarray(seeing_to_r0(values, system.sensing_wavelength), dtype=float)
    scale = ((system.dx / r0) ** (5.0 / 6.0)).astype(np.float32)
    step = phase_screens.shift_per_frame(
        system.settings.atmosphere.wind_speed_m_s, system.rate_hz, system.dx
    )
    window = moving_window_phase(system, step, start_px)
    return lambda t: window(t, float(scale[t]))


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
    loop = system.settings.loop
    n = int(seeing_series.size)
    return run_closed_loop(
        sensor,
        cmat,
        system.phase_per_volt(),
        seeing_turbulence(system, seeing_series),
        gain=float(gain),
        iterations=n,
        discard=min(loop.discard_iterations, n - 1),
        delay_frames=loop.delay_frames,
        wavelength_ratio=system.sensing_wavelength / system.science_wavelength,
        noise=photon_noise(system, magnitude, zero_point_per),
        rng=np.random.default_rng(seed),
        voltage_limit=system.voltage_limit(),
        keep_voltages=False,
        controller=controller,
        variance_form=eq5_variance_form(system),
    )


def eq5_variance_form(system: System) -> np.ndarray:
    """``Q`` of the configured mirror-phase variance ``V^T Q V`` of Eq. 5 [rad^2 V^-2]
    (``adaptive.phase_variance``, :func:`curvao.control.defocus_control.variance_form`)."""
    settings = system.settings
    n = system.pupil.shape[0]
    iy, ix = np.nonzero(system.pupil)  # the order of the pupil pixels of phase_per_volt
    return variance_form(
        system.phase_per_volt(),
        settings.adaptive.phase_variance,
        settings.dm.influence_pixels**2,
        pupil_xy=np.vstack([(ix - n // 2) * system.dx, (iy - n // 2) * system.dx]),
    )
