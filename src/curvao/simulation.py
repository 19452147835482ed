"""curvao from Python: a system from the defaults and one's own keys, its command
matrices, closed loops and their PSFs.

The pipeline's stages (Snakemake rules) are built from the same functions; this module
puts the few calls a notebook needs in one place::

    import curvao

    system = curvao.build_system()                        # the paper's Table 1
    loop = curvao.closed_loop(system, seeing_arcsec=0.8, defocus_m=0.6, gain=0.5)
    loop.strehl, loop.psf                                 # Strehl at 1.65 um, its PSF

A configuration is the defaults (``curvao config`` prints them) with YAML files or nested
mappings merged onto them, e.g. ``build_system({"telescope": {"diameter_m": 3.6}})``.
Every result is at the imaging (science) wavelength ``loop.science_wavelength_m`` unless
its attributes say otherwise; phases are in radians at the sensing wavelength.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from curvao.config.loading import load_settings
from curvao.control.bank import gather_bank, make_bank_entry
from curvao.optics import focal_plane
from curvao.optics.pupil import crop, embed, make_subaperture_map
from curvao.pipeline.runner.loop_runs import run_loop, run_loops, turbulence_sequence
from curvao.pipeline.sweep.longexposure import image_grid_size
from curvao.system import System, for_realization, make_system_dataset
from curvao.units import ARCSEC

__all__ = [
    "LoopOutcome",
    "build_system",
    "closed_loop",
    "command_matrices",
    "command_matrix",
    "influence_function",
    "pupil_image",
    "subaperture_image",
    "sweep",
]

ConfigSource = str | Path | Mapping


def build_system(*config: ConfigSource, device: str = "cpu") -> System:
    """The AO system of a configuration: pupil, sensor geometry, mirror, phase screen.

    Parameters
    ----------
    *config : str, Path or mapping
        YAML files or nested mappings merged in order onto the defaults (the paper's
        system; :data:`curvao.config.DEFAULT_CONFIG`), validated before anything is
        built (:class:`curvao.config.ConfigError` names the key).
    device : {"cpu", "gpu"}
        Where the sensors and loops compute (``"gpu"`` needs CuPy).

    Returns
    -------
    System
        Its ``settings`` hold the whole configuration. The influence functions and the
        Sec. 3 phase screen of realisation 0 are computed here (about 20 s for the
        paper's 237-pixel grid on one core).
    """
    settings = load_settings(*config)
    return System.from_dataset(make_system_dataset(settings), settings, device=device)


def command_matrix(system: System, defocus_m: float) -> xr.Dataset:
    """Calibrate the system at one defocus distance: its interaction and command matrix.

    Parameters
    ----------
    system : System
    defocus_m : float
        Defocus distance l in the f/``telescope.focal_ratio`` beam [m].

    Returns
    -------
    xarray.Dataset
        ``command_matrix`` (actuator, signal) [V], ``interaction_matrix``,
        ``singular_values``, ``modes_kept`` and ``condition_number`` (the inverse keeps
        the modes within ``calibration.max_condition`` of the strongest); see
        :func:`curvao.control.bank.make_bank_entry`.
    """
    return make_bank_entry(system, system.settings, float(defocus_m))


def command_matrices(system: System, defocus_m: Iterable[float] | None = None) -> xr.Dataset:
    """A bank of command matrices along ``defocus`` [m] (default: ``bank.defocus_m``)."""
    values = system.settings.bank.defocus_m if defocus_m is None else list(defocus_m)
    return gather_bank([command_matrix(system, value) for value in values])


def _matrix_at(system: System, defocus_m: float, calibration: xr.Dataset | None) -> np.ndarray:
    if calibration is None:
        return np.asarray(command_matrix(system, defocus_m)["command_matrix"].values)
    if "defocus" in calibration.dims:
        calibration = calibration.sel(defocus=defocus_m, method="nearest")
        found = float(calibration["defocus"])
        if abs(found - defocus_m) > 1e-6:
            raise ValueError(
                f"the bank has no command matrix at l = {defocus_m} m (nearest {found} m); "
                "pass calibration=None to calibrate at that defocus"
            )
    elif "defocus" in calibration.coords and abs(float(calibration["defocus"]) - defocus_m) > 1e-6:
        raise ValueError(
            f"the command matrix was made at l = {float(calibration['defocus'])} m, "
            f"the loop runs at {defocus_m} m"
        )
    return np.asarray(calibration["command_matrix"].values)


def _on_grid(system: System, values: np.ndarray, name: str, units: str, long_name: str):
    """Pupil-pixel values as a 2-D DataArray (y, x) [m], NaN outside the pupil."""
    n = system.pupil.shape[0]
    grid = np.full((n, n), np.nan, dtype=np.float64)
    grid[system.pupil] = values
    axis = (np.arange(n) - n // 2) * system.dx
    coords = {
        "y": ("y", axis, {"units": "m", "long_name": "pupil coordinate y"}),
        "x": ("x", axis, {"units": "m", "long_name": "pupil coordinate x"}),
    }
    return xr.DataArray(
        grid, dims=("y", "x"), coords=coords, name=name,
        attrs={"units": units, "long_name": long_name},
    )  # fmt: skip


@dataclass(frozen=True)
class LoopOutcome:
    """One closed loop: its Strehl, time series, last residual phase and long-exposure PSF.

    Attributes
    ----------
    strehl : float
        Long-exposure Strehl at the imaging wavelength: the mean instantaneous on-axis
        Strehl after the ``discard`` first iterations.
    series : xarray.Dataset
        Along ``time`` [s]: ``strehl`` (instantaneous, imaging wavelength),
        ``residual_rms`` and ``turbulence_rms`` [rad at the sensing wavelength, piston
        removed], ``mirror_variance`` [rad^2].
    residual_phase : xarray.DataArray
        Residual phase of the last iteration on the pupil grid (y, x) [m], piston
        removed, NaN outside the pupil [rad at the sensing wavelength].
    psf : xarray.DataArray or None
        Long-exposure PSF at the imaging wavelength (y, x) [arcsec from the optical
        axis], normalised so that the diffraction-limited PSF peaks at 1: its value on
        the axis is the Strehl of the frames it averages (``attrs["frames"]``).
    seeing_arcsec, defocus_m, gain : float
        The loop's seeing [arcsec at 0.5 um], defocus [m] and integrator gain.
    discard : int
        Initial iterations left out of ``strehl`` and ``psf``.
    diverged_at : int or None
        Iteration at which a runaway loop was stopped (``abort_ratio``).
    """

    strehl: float
    series: xr.Dataset
    residual_phase: xr.DataArray
    psf: xr.DataArray | None
    seeing_arcsec: float
    defocus_m: float
    gain: float
    discard: int
    diverged_at: int | None = None


def _residual_phases(system: System, seeing: float, volts: np.ndarray, frames: np.ndarray):
    """Residual phases on the pupil pixels of the given iterations [rad, sensing]."""
    turbulence = turbulence_sequence(system, seeing)
    ppv = system.phase_per_volt()
    for t in frames:
        yield turbulence(int(t)) + volts[int(t)].astype(np.float32) @ ppv


def _long_exposure_psf(system: System, phases, frames: int, oversampling: float) -> xr.DataArray:
    m = image_grid_size(system.pupil, oversampling)
    n = system.pupil.shape[0]
    pupil = crop(system.pupil, m) if m <= n else embed(system.pupil, m)
    ratio = system.sensing_wavelength / system.science_wavelength

    def on_grid(values):
        full = np.zeros((n, n), dtype=np.float32)
        full[system.pupil] = values * np.float32(ratio)
        return crop(full, m) if m <= n else embed(full, m)

    image = focal_plane.long_exposure_image((on_grid(p) for p in phases), pupil, oversampling)
    n_fft = image.shape[0]
    peak = float(pupil.sum()) ** 2 / (n_fft**2 * float(pupil.sum()))  # flat phase, on axis
    scale = focal_plane.image_pixel_scale(system.science_wavelength, system.dx, n_fft) / ARCSEC
    axis = (np.arange(n_fft) - n_fft // 2) * scale
    coords = {
        "y": ("y", axis, {"units": "arcsec", "long_name": "angle from the optical axis, y"}),
        "x": ("x", axis, {"units": "arcsec", "long_name": "angle from the optical axis, x"}),
    }
    return xr.DataArray(
        image / peak,
        dims=("y", "x"),
        coords=coords,
        name="psf",
        attrs={
            "units": "1",
            "long_name": "long-exposure PSF relative to the diffraction-limited peak",
            "wavelength_m": system.science_wavelength,
            "frames": frames,
            "oversampling": oversampling,
        },
    )


def closed_loop(
    system: System,
    seeing_arcsec: float,
    defocus_m: float,
    gain: float,
    *,
    calibration: xr.Dataset | None = None,
    iterations: int | None = None,
    magnitude: float | None = None,
    realization: int = 0,
    psf_frames: int | None = 200,
    oversampling: float = 2.0,
    abort_ratio: float | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> LoopOutcome:
    """Run one closed loop of the system, as one point of the Sec. 3 sweep.

    Parameters
    ----------
    system : System
        From :func:`build_system`.
    seeing_arcsec : float
        Seeing FWHM at 0.5 um [arcsec].
    defocus_m : float
        Defocus distance l [m].
    gain : float
        Integrator gain, in (0, 2].
    calibration : xarray.Dataset, optional
        A command matrix at ``defocus_m`` (:func:`command_matrix`) or a bank holding one
        (:func:`command_matrices`); calibrated here when not given.
    iterations : int, optional
        Loop iterations (default ``loop.iterations``; the first
        ``loop.discard_iterations`` are discarded).
    magnitude : float, optional
        Star magnitude (default ``source.magnitude``).
    realization : int
        Phase screen and photon-noise stream, as the sweep's realisations (0: the
        system's own screen).
    psf_frames : int or None
        Frames after the discarded ones, evenly spaced, averaged into the long-exposure
        PSF (one FFT each); ``None``: every one; 0: no PSF.
    oversampling : float
        PSF sampling: 2 is Nyquist at the imaging wavelength.
    abort_ratio : float, optional
        Stop a loop whose residual exceeds this many times the turbulence
        (:func:`curvao.control.loop.run_closed_loop`).
    progress : callable, optional
        ``progress(t, iterations)`` after each iteration.

    Returns
    -------
    LoopOutcome
    """
    defocus_m = float(defocus_m)
    cmat = _matrix_at(system, defocus_m, calibration)
    system = for_realization(system, realization)
    res = run_loop(
        system, cmat, float(seeing_arcsec), defocus_m, float(gain),
        iterations=iterations, magnitude=magnitude, keep_voltages=True,
        progress=progress, abort_ratio=abort_ratio, realization=realization,
    )  # fmt: skip
    n_it = res.strehl_series.size
    last = res.aborted_at - 1 if res.aborted_at is not None else n_it - 1
    (phase,) = _residual_phases(system, seeing_arcsec, res.voltages, np.array([last]))
    psf = None
    end = last + 1
    if psf_frames is None or psf_frames > 0:
        count = end - res.discard if psf_frames is None else min(psf_frames, end - res.discard)
        frames = np.unique(np.rint(np.linspace(res.discard, end - 1, count)).astype(int))
        phases = _residual_phases(system, seeing_arcsec, res.voltages, frames)
        psf = _long_exposure_psf(system, phases, int(frames.size), oversampling)
    time = np.arange(n_it) / system.rate_hz
    series = xr.Dataset(
        {
            "strehl": ("time", res.strehl_series, {"units": "1", "long_name": "Strehl"}),
            "residual_rms": ("time", res.residual_rms, {"units": "rad"}),
            "turbulence_rms": ("time", res.turbulence_rms, {"units": "rad"}),
            "mirror_variance": ("time", res.mirror_variance, {"units": "rad2"}),
        },
        coords={"time": ("time", time, {"units": "s", "long_name": "time since loop start"})},
    )
    return LoopOutcome(
        strehl=res.strehl,
        series=series,
        residual_phase=_on_grid(
            system,
            phase - phase.mean(),
            "residual_phase",
            "rad",
            "residual phase at the sensing wavelength, piston removed",
        ),
        psf=psf,
        seeing_arcsec=float(seeing_arcsec),
        defocus_m=defocus_m,
        gain=float(gain),
        discard=res.discard,
        diverged_at=res.aborted_at,
    )


def sweep(
    system: System,
    seeing_arcsec: Iterable[float],
    defocus_m: Iterable[float],
    gain: Iterable[float],
    *,
    calibration: xr.Dataset | None = None,
    iterations: int | None = None,
    realization: int = 0,
    abort_ratio: float | None = None,
    progress: Callable[[str], None] | None = None,
) -> xr.Dataset:
    """Closed loops over a seeing x defocus x gain grid, as the Sec. 3 sweep does.

    The loops of one (seeing, defocus) run in lockstep over the gains
    (:func:`curvao.pipeline.runner.loop_runs.run_loops`): each has the numbers
    :func:`closed_loop` would give it. A loop whose residual stays above ``abort_ratio``
    times the turbulence stops early, as in the pipeline's sweep (default
    ``sweep.abort_ratio``); ``progress`` is called with a line per (seeing, defocus).

    Returns
    -------
    xarray.Dataset
        ``strehl`` and ``residual_rms`` (mean after the discarded iterations) on
        (seeing, defocus, gain), coordinates in arcsec and m.
    """
    seeing = [float(s) for s in seeing_arcsec]
    defocus = [float(v) for v in defocus_m]
    gains = [float(g) for g in gain]
    strehl = np.full((len(seeing), len(defocus), len(gains)), np.nan)
    rms = np.full_like(strehl, np.nan)
    looped = for_realization(system, realization)
    if abort_ratio is None:
        abort_ratio = system.settings.sweep.abort_ratio
    for j, distance in enumerate(defocus):
        cmat = _matrix_at(system, distance, calibration)
        sensor = looped.sensor(distance)
        for i, s in enumerate(seeing):
            results = run_loops(
                looped, cmat, s, distance, gains, iterations=iterations, sensor=sensor,
                abort_ratio=abort_ratio, realization=realization,
            )  # fmt: skip
            for k, res in enumerate(results):
                strehl[i, j, k] = res.strehl
                rms[i, j, k] = np.nanmean(res.residual_rms[res.discard :])
            if progress is not None:
                values = np.round(strehl[i, j], 3).tolist()
                progress(f'l = {distance} m, seeing {s}": Strehl {values} at gains {gains}')
    coords = {
        "seeing": ("seeing", seeing, {"units": "arcsec", "long_name": "seeing FWHM at 0.5 um"}),
        "defocus": ("defocus", defocus, {"units": "m", "long_name": "defocus distance l"}),
        "gain": ("gain", gains, {"units": "1", "long_name": "integrator gain"}),
    }
    wavelength = system.settings.loop.science_wavelength_m
    return xr.Dataset(
        {
            "strehl": (
                ("seeing", "defocus", "gain"),
                strehl,
                {"units": "1", "long_name": f"long-exposure Strehl at {wavelength * 1e6:.2f} um"},
            ),
            "residual_rms": (
                ("seeing", "defocus", "gain"),
                rms,
                {"units": "rad", "long_name": "residual phase rms at the sensing wavelength"},
            ),
        },
        coords=coords,
        attrs={"realization": realization},
    )


def pupil_image(system: System) -> xr.DataArray:
    """The pupil transmission on the grid (y, x) [m]: 1 inside, 0 outside."""
    return _on_grid(system, 1.0, "pupil", "1", "pupil transmission").fillna(0.0)


def subaperture_image(system: System) -> xr.DataArray:
    """Index of the sub-aperture each pupil pixel belongs to (y, x) [m], NaN outside.

    Sub-apertures are numbered ring by ring from the centre outwards
    (:func:`curvao.optics.pupil.make_subaperture_map`); the bimorph's electrode ``k``
    lies under sub-aperture ``k``.
    """
    g = system.geometry
    labels = make_subaperture_map(
        system.pupil.shape[0], g["dx"], g["rings"], g["r_inner"], g["r_outer"]
    )
    return _on_grid(system, labels[system.pupil], "subaperture", "1", "sub-aperture index")


def influence_function(system: System, actuator: int) -> xr.DataArray:
    """Mirror surface per volt of one electrode on the pupil (y, x) [m V^-1]."""
    if not 0 <= actuator < system.n_act:
        raise IndexError(f"actuator {actuator} is not in [0, {system.n_act})")
    return _on_grid(
        system,
        system.influence_pupil[actuator],
        "influence",
        "m V-1",
        f"mirror surface per volt of electrode {actuator}",
    )
