"""Uncorrected long-exposure images taken before the loop, and their theta50 (paper Eq. 4).

For every seeing of the Sec. 3 sweep, :func:`make_longexposure_dataset` averages the
instantaneous PSFs at the imaging wavelength (``loop.science_wavelength_m``) of
``focal_plane.exposure_iterations`` frames of the system's phase screen (the same screen
and scaling as the closed loops, :func:`curvao.pipeline.runner.loop_runs.turbulence_sequence`),
measures
the diameter theta50 of the circle holding half the energy, and compares it with the
semi-analytic Kolmogorov value :func:`curvao.optics.seeing_limited.kolmogorov_theta50`.

Physics choice: which frames make the exposure
----------------------------------------------
At the loop rate (1 kHz) and wind speed (2 m/s) of the paper, 500 *consecutive*
frames move the screen by only 1 m across the 7.9 m pupil: the image is then one
nearly frozen realisation of the turbulence, dominated by the instantaneous tip-tilt,
not a long exposure (a real acquisition image integrates seconds to minutes). The
frames are therefore spread evenly over the whole screen: frame ``t`` starts at the
integer column offset ``round(t (cols - n) / (T - 1))`` (``n`` the pupil grid,
``cols`` the screen length), from 0 to ``cols - n``, so the whole screen crosses the
pupil once. On the paper's 2048-column screen that is (2048 - 237) x 3.59 cm = 65 m
of turbulence, i.e. what a 2 m/s layer blows across the telescope in 32.5 s.
Integer offsets avoid the linear sub-pixel interpolation of the loop, which smooths
the phase of a window at a fractional offset. Measured on the paper's system at 0.8"
over eight screens (the configured one and seeds 1001..1007), theta50 /
theta50_reference is 1.08 +- 0.26 (sd) for 500 consecutive frames (0.80 .. 1.65:
where the frozen image happens to point) and 1.04 +- 0.15 spread over the screen;
about the image's own mean tilt, 0.77 +- 0.05 (consecutive: hardly any image motion)
against 0.89 +- 0.04 (spread). All seeing values share the screen
(as the sweep does), so their images differ by the seeing only.

One screen, one sample of the tilt
----------------------------------
Even so the exposure is one realisation of the large scales. With L0 = infinity most
of the tilt variance comes from scales comparable to or larger than the screen, which
barely change across it: the exposure-mean tilt (where the image points) is random
and displaces the image from the optical axis, and the tilt variance within the
exposure is a sample estimate. On the paper's system, the eight screens give
theta50 / theta50_reference at 0.8" between 0.89 and 1.33 (mean 1.04, sd 0.15; the
configured seed gives 0.97): unbiased, but one screen fixes theta50 only to ~15 %,
by about the same factor at every seeing (the screen is shared), and that factor
goes straight into k2 as a calibration of the image (as it would at a telescope).

``theta50`` is measured about the optical axis, as Eq. 4 and the ensemble reference
:func:`curvao.optics.seeing_limited.kolmogorov_theta50` (which includes all tilt) define it. The
store also holds ``theta50_centred``, measured about the exposure-mean least-squares
tilt (the image re-centred on where it points, as an observer would measure it; an
exact Fourier shift, :func:`recentre`), and that pointing. Re-centring removes the
screen-scale tilt, so it is lower than the reference (mean 0.89, sd 0.04 over the
same eight screens at 0.8"), but almost four times less dependent on the screen.

Image sampling
--------------
The pupil field is cut from the ``n x n`` pupil grid to the smallest centred grid
``m`` that holds the pupil and for which the FFT size ``n_fft = fft_size(m,
oversampling)`` has only small prime factors (:func:`image_grid_size`): on the
paper's system m = 224, n_fft = 448, i.e. 2.04 image pixels per lambda/D at
``oversampling = 2`` (the 237-px grid would give 474 = 2 x 3 x 79, twice as slow).
The image covers the full FFT field ``wavelength / dx`` (9.5" at 1.65 um) and is
band-limited, so theta50 is the exact disc integral of its trigonometric interpolant
(``method="fourier"`` of :func:`curvao.optics.focal_plane.theta50`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import scipy.fft
import xarray as xr

from curvao.config.settings import Settings
from curvao.optics import focal_plane, seeing_limited
from curvao.optics.pupil import crop, embed
from curvao.pipeline.runner.loop_runs import turbulence_sequence
from curvao.system import System, for_realization
from curvao.units import ARCSEC, seeing_to_r0

_SEEING_ATTRS = {"units": "arcsec", "long_name": "seeing FWHM at 0.5 um"}


def image_grid_size(pupil: np.ndarray, oversampling: float) -> int:
    """Side ``m`` of the centred grid the pupil field is cut to before the image FFT.

    The smallest ``m`` that holds every pupil pixel (grid convention of
    :mod:`curvao.optics.pupil`) and for which ``focal_plane.fft_size(m, oversampling)`` is a
    fast FFT length (factors 2, 3, 5, 7, 11 only).

    Parameters
    ----------
    pupil : ndarray of bool, shape (n, n)
        Pupil mask.
    oversampling : float
        Padding factor (:func:`curvao.optics.focal_plane.fft_size`).

    Returns
    -------
    int
        ``m`` [pixels]; may exceed ``n`` (the field is then zero-padded).
    """
    n = pupil.shape[0]
    iy, ix = np.nonzero(pupil)
    if iy.size == 0:
        raise ValueError("the pupil mask is empty")
    reach = int(max(np.abs(iy - n // 2).max(), np.abs(ix - n // 2).max()))
    m = 2 * reach + 1
    while True:
        n_fft = focal_plane.fft_size(m, oversampling)
        if scipy.fft.next_fast_len(n_fft) == n_fft:
            return m
        m += 1


def exposure_offsets(screen_columns: int, grid: int, frames: int) -> np.ndarray:
    """Integer column offsets of the exposure frames, spread evenly over the screen.

    Parameters
    ----------
    screen_columns : int
        Screen length along the wind [pixels].
    grid : int
        Side of the pupil window [pixels].
    frames : int
        Number of frames ``T`` >= 1.

    Returns
    -------
    ndarray of int, shape (T,)
        ``round(linspace(0, screen_columns - grid, T))`` (one frame: offset 0). Windows
        never wrap around the screen edge (see
        :func:`curvao.atmosphere.phase_screens.screen_window`).
    """
    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    span = screen_columns - grid
    if span < 0:
        raise ValueError(f"the screen ({screen_columns} columns) is shorter than the grid {grid}")
    if frames == 1:
        return np.zeros(1, dtype=np.int64)
    return np.rint(np.linspace(0.0, span, frames)).astype(np.int64)


class _TiltMeter:
    """Least-squares tip/tilt [rad m^-1] of phases given on the pupil pixels."""

    def __init__(self, pupil: np.ndarray, dx: float):
        n = pupil.shape[0]
        iy, ix = np.nonzero(pupil)
        basis = np.stack([(ix - n // 2) * dx, (iy - n // 2) * dx, np.ones(ix.size)], axis=1)
        self._pinv = np.linalg.pinv(basis)[:2]  # rows: d phase / dx, d phase / dy

    def __call__(self, phase_on_pupil: np.ndarray) -> np.ndarray:
        return self._pinv @ np.asarray(phase_on_pupil, dtype=float)


def _phases(
    system: System,
    seeing_arcsec: float,
    offsets: np.ndarray,
    m: int,
    ratio: float,
    tilts: list[np.ndarray],
) -> Iterator[np.ndarray]:
    """Imaging-wavelength phases on the ``m x m`` image grid, one per offset.

    Appends each frame's least-squares (x, y) tilt [rad m^-1] to ``tilts``.
    """
    n = system.pupil.shape[0]
    meter = _TiltMeter(system.pupil, system.dx)
    full = np.zeros((n, n), dtype=np.float32)
    for off in offsets:
        ph = turbulence_sequence(system, seeing_arcsec, start_px=float(off))(0) * np.float32(ratio)
        tilts.append(meter(ph))
        full[system.pupil] = ph
        yield (crop(full, m) if m <= n else embed(full, m)).copy()


@dataclass(frozen=True)
class LongExposure:
    """A long-exposure image and where its mean tilt points.

    Attributes
    ----------
    image : ndarray of float64, shape (n_fft, n_fft)
        Mean PSF, optical axis at pixel ``n_fft // 2``, the full field sums to 1.
    pixel_scale : float
        Image pixel size [rad].
    mean_tilt : ndarray, shape (2,)
        (x, y) image offset [rad] of the exposure-mean least-squares tilt of the frames,
        ``wavelength / (2 pi) * d phase / d x``: where the exposure points.
    """

    image: np.ndarray
    pixel_scale: float
    mean_tilt: np.ndarray


def long_exposure(
    system: System,
    seeing_arcsec: float,
    offsets: np.ndarray,
    oversampling: float = 2.0,
) -> LongExposure:
    """Uncorrected long-exposure image at the imaging wavelength for one seeing.

    Parameters
    ----------
    system : System
    seeing_arcsec : float
        Seeing FWHM at 0.5 um [arcsec].
    offsets : array_like of float
        Screen column offsets of the frames [pixels] (:func:`exposure_offsets`).
    oversampling : float
        Padding factor of the image FFT (2: Nyquist).

    Returns
    -------
    LongExposure
    """
    m = image_grid_size(system.pupil, oversampling)
    n = system.pupil.shape[0]
    pupil = crop(system.pupil, m) if m <= n else embed(system.pupil, m)
    lam = system.science_wavelength
    ratio = system.sensing_wavelength / lam
    tilts: list[np.ndarray] = []
    image = focal_plane.long_exposure_image(
        _phases(system, seeing_arcsec, np.asarray(offsets), m, ratio, tilts), pupil, oversampling
    )
    scale = focal_plane.image_pixel_scale(lam, system.dx, image.shape[0])
    mean_tilt = lam / (2 * np.pi) * np.mean(tilts, axis=0)
    return LongExposure(image, scale, mean_tilt)


def recentre(image: np.ndarray, centre_px: tuple[float, float]) -> np.ndarray:
    """Move the point ``centre_px`` = (x, y) [pixels from the axis] of an image to the axis.

    A Fourier (sub-pixel) shift, exact for a band-limited FFT image such as
    :func:`curvao.optics.focal_plane.long_exposure_image` output (its spectrum vanishes at the
    Nyquist frequency); the field is periodic, so what leaves one side enters the other.

    Parameters
    ----------
    image : ndarray, shape (ny, nx)
        Optical axis at pixel ``(ny // 2, nx // 2)``.
    centre_px : (float, float)
        (x, y) position [pixels] relative to the axis.

    Returns
    -------
    ndarray of float64, shape (ny, nx)
    """
    ny, nx = image.shape
    cx, cy = centre_px
    spec = scipy.fft.fft2(scipy.fft.ifftshift(np.asarray(image, dtype=float)), workers=1)
    ky = scipy.fft.fftfreq(ny)[:, None]
    kx = scipy.fft.fftfreq(nx)[None, :]
    spec *= np.exp(2j * np.pi * (ky * cy + kx * cx))
    return scipy.fft.fftshift(scipy.fft.ifft2(spec, workers=1).real)


def describe_cost(settings: Settings, pupil: np.ndarray) -> str:
    """One line: the long exposures the stage makes and the transforms they take.

    Parameters
    ----------
    settings : Settings
        ``realizations.longexposure``, ``sweep.seeing_arcsec``,
        ``imaging.exposure_iterations`` and ``imaging.oversampling``.
    pupil : ndarray of bool
        The pupil mask (sets the image grid, :func:`image_grid_size`).
    """

    n_real = settings.realizations.of("longexposure")
    n_seeing = settings.sweep.axes()[0].size
    frames = settings.imaging.exposure_iterations
    n_fft = focal_plane.fft_size(image_grid_size(pupil, settings.imaging.oversampling),
                                 settings.imaging.oversampling)  # fmt: skip
    exposures = n_real * n_seeing
    return (
        f"longexposure: {n_real} realisations x {n_seeing} seeing values = {exposures} long "
        f"exposures of {frames} frames, each frame one {n_fft} px image FFT "
        f"({exposures * frames / 1e6:.3g} M transforms, one process)"
    )


def make_longexposure_dataset(
    system: System,
    settings: Settings,
    progress: Callable[[int, int, float], None] | None = None,
    realizations: int | None = None,
) -> xr.Dataset:
    """Long-exposure images and theta50 for every seeing of the sweep and realisation.

    See the module notes for the choice of frames (spread evenly over the screen,
    not consecutive loop frames) and the image sampling. Realisation ``r`` uses the Sec. 3
    screen of that realisation (:func:`curvao.system.sec3_screen`), as the sweep's loops
    of realisation ``r`` do.

    Parameters
    ----------
    system : System
        The system (its screen, realisation 0, and pupil).
    settings : Settings
        The configuration: ``sweep.seeing_arcsec``, ``imaging.exposure_iterations``,
        ``imaging.oversampling``, ``telescope``, ``atmosphere.wind_speed_m_s``,
        ``realizations.longexposure`` (the imaging wavelength is the system's).
    progress : callable, optional
        ``progress(k, count, seeing)`` after each (realisation, seeing), ``k`` counting both.
    realizations : int, optional
        Number of realisations (default ``realizations.longexposure``).

    Returns
    -------
    xarray.Dataset
        ``image`` (seeing, image_y, image_x) float32 [1] of realisation 0, the full FFT
        field summing to 1; ``theta50`` (about the optical axis, the value Eq. 4 uses),
        ``theta50_centred`` (about the exposure-mean tilt), ``pointing_x``/``pointing_y``
        (that tilt), all (realization, seeing) [arcsec]; ``theta50_reference`` (seeing)
        [arcsec] and ``r0`` (seeing) [m] at the imaging wavelength. ``image_y``/``image_x``
        in arcsec from the optical axis.
    """

    n_real = settings.realizations.of("longexposure") if realizations is None else int(realizations)
    seeing = settings.sweep.axes()[0]
    frames = settings.imaging.exposure_iterations
    oversampling = settings.imaging.oversampling
    tel = settings.telescope
    diameter, obstruction = tel.diameter_m, tel.obstruction_m
    lam = system.science_wavelength
    n = system.pupil.shape[0]
    offsets = exposure_offsets(system.screen.shape[1], n, frames)
    m = image_grid_size(system.pupil, oversampling)
    n_fft = focal_plane.fft_size(m, oversampling)

    images = np.empty((seeing.size, n_fft, n_fft), dtype=np.float32)
    t50, t50_centred = (np.empty((n_real, seeing.size)) for _ in range(2))
    ref = np.empty(seeing.size)
    pointing = np.empty((n_real, seeing.size, 2))
    r0 = np.asarray(seeing_to_r0(seeing, lam), dtype=float)
    scale = focal_plane.image_pixel_scale(lam, system.dx, n_fft)
    for r in range(n_real):
        system_r = for_realization(system, r)
        for i, s in enumerate(seeing):
            exp = long_exposure(system_r, float(s), offsets, oversampling)
            scale = exp.pixel_scale
            t50[r, i] = focal_plane.theta50(exp.image, scale) / ARCSEC
            centred = recentre(exp.image, tuple(exp.mean_tilt / scale))
            t50_centred[r, i] = focal_plane.theta50(centred, scale) / ARCSEC
            pointing[r, i] = exp.mean_tilt / ARCSEC
            if r == 0:
                ref[i] = (
                    seeing_limited.kolmogorov_theta50(lam, float(r0[i]), diameter, obstruction)
                    / ARCSEC
                )
                images[i] = exp.image
            if progress is not None:
                progress(r * seeing.size + i, n_real * seeing.size, float(s))

    axis = (np.arange(n_fft) - n_fft // 2) * scale / ARCSEC
    wind = settings.atmosphere.wind_speed_m_s
    span_m = float(offsets[-1] - offsets[0]) * system.dx
    return xr.Dataset(
        {
            "image": (
                ("seeing", "image_y", "image_x"),
                images,
                {
                    "units": "1",
                    "long_name": "uncorrected long-exposure image at the imaging wavelength, "
                    "realisation 0 (the full FFT field sums to 1)",
                },
            ),
            "theta50": (
                ("realization", "seeing"),
                t50,
                {
                    "units": "arcsec",
                    "long_name": "diameter of the circle holding 50 % of the long-exposure "
                    "energy at the imaging wavelength",
                },
            ),
            "theta50_centred": (
                ("realization", "seeing"),
                t50_centred,
                {
                    "units": "arcsec",
                    "long_name": "theta50 about the exposure-mean tilt (image centred on its "
                    "pointing) instead of the optical axis",
                },
            ),
            "pointing_x": (
                ("realization", "seeing"),
                pointing[..., 0],
                {"units": "arcsec", "long_name": "x offset of the exposure-mean tilt"},
            ),
            "pointing_y": (
                ("realization", "seeing"),
                pointing[..., 1],
                {"units": "arcsec", "long_name": "y offset of the exposure-mean tilt"},
            ),
            "theta50_reference": (
                "seeing",
                ref,
                {
                    "units": "arcsec",
                    "long_name": "semi-analytic Kolmogorov long-exposure theta50 "
                    "(annular pupil OTF x exp(-3.44 (lambda f / r0)^(5/3)))",
                },
            ),
            "r0": (
                "seeing",
                r0,
                {"units": "m", "long_name": "Fried parameter at the imaging wavelength"},
            ),
        },
        coords={
            "realization": (
                "realization",
                np.arange(n_real),
                {"units": "1", "long_name": "independent realisation (phase screen)"},
            ),
            "seeing": ("seeing", seeing, dict(_SEEING_ATTRS)),
            "image_y": (
                "image_y",
                axis,
                {"units": "arcsec", "long_name": "image-plane y offset from the optical axis"},
            ),
            "image_x": (
                "image_x",
                axis,
                {"units": "arcsec", "long_name": "image-plane x offset from the optical axis"},
            ),
        },
        attrs={
            "title": "curvao uncorrected long-exposure images before the loop, theta50",
            "science_wavelength_m": lam,
            "exposure_frames": frames,
            "oversampling": oversampling,
            "fft_size": n_fft,
            "image_grid_pixels": m,
            "pixel_scale_arcsec": scale / ARCSEC,
            "frame_offsets": "integer screen columns spread evenly from 0 to cols - pupil grid",
            "frame_offset_first_px": int(offsets[0]),
            "frame_offset_last_px": int(offsets[-1]),
            "screen_span_m": span_m,
            "equivalent_exposure_s": span_m / wind if wind > 0 else float("inf"),
        },
    )
