"""Closed loops of the configured system: its turbulence, its settings and its photon noise."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from curvao.atmosphere import phase_screens
from curvao.compute import kernels
from curvao.compute.lapclock import StageClock
from curvao.control.loop import LoopResult, run_closed_loop, run_closed_loops
from curvao.seeds import loop_seed
from curvao.system import System, photon_noise
from curvao.units import seeing_to_r0
from curvao.wfs.curvature import CurvatureSensor


def moving_window_phase(
    system: System, step_px: float, start_px: float = 0.0
) -> Callable[[int, float], np.ndarray]:
    """``phase(t, scale)``: piston-free phase on the pupil pixels of the screen window
    moved by ``start_px + t * step_px`` columns, times ``scale`` [rad per screen unit].

    The window's rows are centred on the screen and its columns linearly interpolated
    (:func:`curvao.atmosphere.phase_screens.screen_window`); float32 screens go through the compiled
    :func:`curvao.compute.kernels.pupil_window`, which computes the same without temporaries.
    """
    size = system.pupil.shape[0]
    pupil = system.pupil
    screen = system.screen
    ny, nx = screen.shape
    if screen.dtype == np.float32 and size <= ny and size < nx:
        row0 = (ny - size) // 2  # centred rows, as screen_window
        runs = kernels.label_runs(np.where(pupil, 0, -1))[:3]
        n_pupil = int(pupil.sum())

        def phase(t: int, scale: float) -> np.ndarray:
            offset = start_px + t * step_px
            col0 = int(np.floor(offset))
            out = np.empty(n_pupil, dtype=np.float32)
            kernels.pupil_window(screen, row0, col0 % nx, offset - col0, *runs, scale, out)
            return out

        return phase

    def phase(t: int, scale: float) -> np.ndarray:
        window = phase_screens.screen_window(screen, start_px + t * step_px, size)
        ph = window[pupil].astype(np.float32) * np.float32(scale)
        return ph - ph.mean()

    return phase


def turbulence_sequence(
    system: System, seeing_arcsec: float, start_px: float = 0.0
) -> Callable[[int], np.ndarray]:
    """Phase on the pupil pixels at iteration ``t`` for a seeing at 0.5 um [arcsec].

    The normalised screen is scaled to ``r0`` at the sensing wavelength and
    translated by the wind (``wind_speed / system.rate_hz`` per frame, sub-pixel linear
    interpolation); rows are centred on the screen (:func:`moving_window_phase`).
    """
    r0 = float(seeing_to_r0(seeing_arcsec, system.sensing_wavelength))
    scale = float(np.float32(phase_screens.phase_scale(r0, system.dx)))
    step = phase_screens.shift_per_frame(
        system.settings.atmosphere.wind_speed_m_s, system.rate_hz, system.dx
    )
    window = moving_window_phase(system, step, start_px)
    return lambda t: window(t, scale)


def _loop_settings(
    system: System, iterations: int | None, seed: int | None
) -> tuple[int, int, int, float]:
    """Iterations, discarded iterations, master seed and voltage limit [V] of a loop."""
    loop = system.settings.loop
    n_it = int(loop.iterations if iterations is None else iterations)
    discard = min(loop.discard_iterations, n_it - 1)
    seed = int(system.settings.seed if seed is None else seed)
    return n_it, discard, seed, system.voltage_limit()


def run_loop(
    system: System,
    cmat: np.ndarray,
    seeing_arcsec: float,
    defocus_m: float,
    gain: float,
    iterations: int | None = None,
    magnitude: float | None = None,
    seed: int | None = None,
    sensor: CurvatureSensor | None = None,
    keep_voltages: bool = True,
    progress: Callable[[int, int], None] | None = None,
    abort_ratio: float | None = None,
    clock: StageClock | None = None,
    realization: int = 0,
) -> LoopResult:
    """One closed loop of the configured system.

    Parameters
    ----------
    system : System
    cmat : ndarray, shape (n_act, n_sub)
        Command matrix at ``defocus_m`` [V].
    seeing_arcsec : float
        Seeing FWHM at 0.5 um [arcsec].
    defocus_m : float
        Defocus distance [m] (must match ``cmat``).
    gain : float
        Integrator gain.
    iterations, magnitude, seed : optional
        Override ``loop.iterations``, ``source.magnitude`` and ``seed``.
    sensor : CurvatureSensor, optional
        Prebuilt sensor at ``defocus_m``.
    keep_voltages : bool
        Keep the voltage history.
    progress : callable, optional
        ``progress(t, iterations)``.
    abort_ratio : float, optional
        Early stop of diverged loops (see :func:`curvao.control.loop.run_closed_loop`).
    clock : StageClock, optional
        Books the loop's time stage by stage (:mod:`curvao.compute.lapclock`).
    realization : int
        Realisation of the photon-noise stream
        (:func:`curvao.seeds.loop_seed`), as :func:`run_loops`; the
        turbulence is ``system``'s screen (:func:`curvao.system.for_realization`).
    """
    n_it, discard, seed, limit = _loop_settings(system, iterations, seed)
    sensor = system.sensor(defocus_m) if sensor is None else sensor
    return run_closed_loop(
        sensor,
        cmat,
        system.phase_per_volt(),
        turbulence_sequence(system, seeing_arcsec),
        gain=gain,
        iterations=n_it,
        discard=discard,
        delay_frames=system.settings.loop.delay_frames,
        wavelength_ratio=system.sensing_wavelength / system.science_wavelength,
        noise=photon_noise(system, magnitude),
        rng=np.random.default_rng(loop_seed(seed, seeing_arcsec, defocus_m, gain, realization)),
        voltage_limit=limit,
        keep_voltages=keep_voltages,
        progress=progress,
        abort_ratio=abort_ratio,
        clock=clock,
    )


def run_loops(
    system: System,
    cmat: np.ndarray,
    seeing_arcsec: float,
    defocus_m: float,
    gains,
    iterations: int | None = None,
    seed: int | None = None,
    sensor: CurvatureSensor | None = None,
    abort_ratio: float | None = None,
    progress: Callable[[int, int], None] | None = None,
    clock: StageClock | None = None,
    realization: int = 0,
) -> list[LoopResult]:
    """Closed loops at several gains of one (seeing, defocus), in lockstep.

    Each loop has the noise seed :func:`run_loop` would give it and sees the same
    turbulence; see :func:`curvao.control.loop.run_closed_loops` for what is shared.
    Voltage histories are not kept. ``progress(t, iterations)`` is called after each
    iteration of the batch; ``clock`` books the batch's time stage by stage
    (:mod:`curvao.compute.lapclock`). ``realization`` selects the noise streams
    (:func:`curvao.seeds.loop_seed`); the turbulence is ``system``'s screen.
    """
    n_it, discard, seed, limit = _loop_settings(system, iterations, seed)
    sensor = system.sensor(defocus_m) if sensor is None else sensor
    gains = [float(g) for g in gains]
    return run_closed_loops(
        sensor,
        cmat,
        system.phase_per_volt(),
        turbulence_sequence(system, seeing_arcsec),
        gains,
        iterations=n_it,
        discard=discard,
        delay_frames=system.settings.loop.delay_frames,
        wavelength_ratio=system.sensing_wavelength / system.science_wavelength,
        noise=photon_noise(system),
        rngs=[
            np.random.default_rng(loop_seed(seed, seeing_arcsec, defocus_m, g, realization))
            for g in gains
        ],
        voltage_limit=limit,
        keep_voltages=False,
        progress=progress,
        abort_ratio=abort_ratio,
        clock=clock,
    )
