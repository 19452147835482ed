"""Fresnel propagation to the curvature sensor's defocused planes: the propagation
distance, the grid size that holds the defocused pupil, the transfer function and the escape
taper at the grid edge.
"""

from __future__ import annotations

import numpy as np
import scipy.fft as sfft

FAST_SIZES = tuple(
    sorted(
        {
            2**a * 3**b * 5**c
            for a in range(4, 14)
            for b in range(0, 4)
            for c in range(0, 4)
            if 2**a * 3**b * 5**c <= 8192
        }
    )
)
"""Fresnel grid sizes: multiples of 16 with no prime factor above 5.

The factor 16 keeps every grid row a whole number of 128-byte lines (complex64) and
leaves FFTW its radix-16 codelets. Measured with FFTW_PATIENT on this project's
reference machine, the three transforms of one iteration: 384 px 1.35 ms against
1.54 ms for 360 px (2^3 3^2 5); 480 px 2.42 against 3.33 for 450 (2 3^2 5^2); 512 px
2.49 against 3.35 for 500 (2^2 5^3); 640 px 4.24 against 4.45 for 600; 960 px 12.2
against 13.0 for 900. The larger grid of these pairs is always the faster, and a larger
grid only moves the wrap-around further out. The rule is fixed, not timed on the
machine at hand, so the grid, and with it every number, is the same everywhere."""

ESCAPE_TAPER = 0.2
"""Width of the transfer function's roll-off beyond ``R + R_c``, a fraction of it.

Measured on the paper's system at l = 0.1 m (1.4" seeing, raw and high-passed
turbulence; signal change against an untapered 1536 px grid): roll-off 0.2 on the
640 px grid it allows, 0.9-1.5e-4; the untapered 960 px grid, 1.3-1.7e-4."""


def fresnel_distance(focal_length_m: float, defocus_m: float) -> float:
    """Pupil-space propagation distance [m] equivalent to a defocus ``l`` in the focal beam.

    Parameters
    ----------
    focal_length_m : float
        Focal length ``f`` of the beam [m] (``f = F D``).
    defocus_m : float
        Distance ``l`` of the detector plane from focus [m], ``0 < l < f``.

    Returns
    -------
    float
        ``z = f (f - l) / l`` [m].
    """
    if not 0.0 < defocus_m < focal_length_m:
        raise ValueError(
            f"defocus {defocus_m!r} m must lie in (0, focal length = {focal_length_m} m)"
        )
    return focal_length_m * (focal_length_m - defocus_m) / defocus_m


def fresnel_grid_size(
    dx_m: float,
    wavelength_m: float,
    z_m: float,
    r_pupil_m: float,
    r_collect_m: float,
    minimum: int = 0,
    max_shift_m: float | None = None,
) -> int:
    """Smallest FFT-friendly grid on which no light wraps into the collection disc.

    Light leaving the pupil edge (radius ``R``) at the grid's Nyquist frequency
    ``1 / (2 dx)`` moves by ``lambda z / (2 dx)``. On a periodic grid of width
    ``n dx`` it re-enters the collection disc (radius ``R_c``) once it has moved
    further than ``n dx - R - R_c``, so the grid needs

        n >= (R + R_c) / dx + min(lambda z / (2 dx), d_max) / dx,

    where ``d_max`` is the largest displacement the transfer function keeps (the
    end of the :func:`escape_taper`), and at least the collection disc itself,
    ``n >= 2 R_c / dx + 4``. The roll-off only binds at l = 0.1 m (640 px instead
    of 960 px).

    Measured on the paper's system at 1.4" seeing (the sweep's worst case),
    relative change of the signal against a 1024 px grid: l = 0.3 m needs 489 px
    (432 px: 1.0 %, 480 px: 0.04 %); l = 0.4 m, 438 px (384 px: 2.1 %, 432 px:
    0.06 %); l = 0.6 m, 387 px (384 px: 0.09 %); l = 0.1 m, 896 px without the
    roll-off (512 px: 42 %, 960 px: 0.013 %), 629 px with it (640 px: 0.008 %
    against an untapered 1440 px grid). The fixed 512 px of YAO is off by 1.2 % at
    l = 0.2 m.

    Parameters
    ----------
    dx_m : float
        Pupil pixel size [m].
    wavelength_m : float
        Sensing wavelength [m].
    z_m : float
        Propagation distance [m].
    r_pupil_m, r_collect_m : float
        Pupil radius and collection radius [m].
    minimum : int
        Lower bound (e.g. the phase grid) [pixels].
    max_shift_m : float, optional
        Largest displacement [m] of light that the transfer function keeps; None:
        all frequencies up to Nyquist.

    Returns
    -------
    int
        Grid size [pixels], the smallest of :data:`FAST_SIZES` that is large enough.
    """
    shift = wavelength_m * z_m / (2 * dx_m)
    if max_shift_m is not None:
        shift = min(shift, max_shift_m)
    wrap = (r_pupil_m + r_collect_m + shift) / dx_m
    need = max(minimum, int(np.ceil(wrap)), int(np.ceil(2 * r_collect_m / dx_m)) + 4)
    for n in FAST_SIZES:
        if n >= need:
            return n
    raise ValueError(f"a Fresnel grid of {need} pixels is needed; the largest allowed is 8192")


ESCAPE_RESOLUTION = 1.5
"""Smallest product of the roll-off's first cut frequency, ``(R + R_c) / (lambda z)``,
and the smallest sub-aperture dimension (:func:`curvao.optics.pupil.smallest_subaperture`)
for which the sensor uses the escape roll-off.

Cutting the field's spectrum at ``f0`` smooths the defocused images over about
``1 / f0``; while that is much smaller than a sub-aperture the signal does not notice,
but at small defocus on a small system it moves light across sub-aperture edges.
Measured at 1.4" seeing, change of the signal with the roll-off against an untapered
grid 1.5 times the one the rule needs without it: the PUEO-like system of
``config/systems/pueo.yaml`` (its thinnest sub-aperture, the central annulus, is 0.126 m
wide) at l = 0.03, 0.06, 0.09 and 0.12 m, products 0.54, 1.08, 1.62 and 2.17: 9.4e-3,
1.4e-3, 1.0e-4 and 5e-5; the paper's system at l = 0.1 m, product 4.5: 0.9-1.5e-4.
Below the product 1.5 the sensor keeps every frequency up to Nyquist (on the larger grid
that needs). The paper's systems never come near it."""


def transfer_function(
    n: int,
    dx_m: float,
    wavelength_m: float,
    z_m: float,
    taper_m: tuple[float, float] | None = None,
) -> np.ndarray:
    """Fresnel transfer function ``exp(-i pi lambda z |f|^2)`` in FFT order.

    Parameters
    ----------
    n : int
        Grid size [pixels].
    dx_m : float
        Pixel size [m].
    wavelength_m, z_m : float
        Wavelength and propagation distance [m].
    taper_m : (float, float), optional
        ``(d0, d1)`` [m]: the transfer function is multiplied by a raised-cosine
        roll-off in the displacement ``d = lambda z |f|`` of each spatial frequency,
        1 up to ``d0`` and 0 beyond ``d1`` (see :func:`escape_taper`). None: no
        roll-off.

    Returns
    -------
    ndarray of complex64, shape (n, n)
    """
    f = sfft.fftfreq(n, d=dx_m)
    f2 = f[:, None] ** 2 + f[None, :] ** 2
    h = np.exp(-1j * np.pi * wavelength_m * z_m * f2)
    if taper_m is not None:
        d0, d1 = taper_m
        if not 0.0 < d0 < d1:
            raise ValueError(f"taper_m must satisfy 0 < d0 < d1, got {taper_m!r}")
        t = np.clip((wavelength_m * z_m * np.sqrt(f2) - d0) / (d1 - d0), 0.0, 1.0)
        h *= 0.5 * (1.0 + np.cos(np.pi * t))
    return h.astype(np.complex64)


def escape_taper(
    r_pupil_m: float, r_collect_m: float, width: float | None = ESCAPE_TAPER
) -> tuple[float, float] | None:
    """Displacements [m] between which the sensor's transfer function rolls off.

    Light at spatial frequency ``f`` leaves every pupil point (``|x| <= R``) by
    ``d = lambda z |f|``; once ``d > R + R_c`` it lands outside the collection
    disc (radius ``R_c``) from wherever it starts, so no sub-aperture would see it.
    The roll-off from ``d0 = R + R_c`` to ``d1 = (1 + width) d0`` drops that light
    before it can wrap around the periodic grid, and the grid then only has to
    hold displacements up to ``d1`` (:func:`fresnel_grid_size`). A sharp cut
    (``width`` -> 0) rings: on the paper's system at l = 0.1 m, 1.4" seeing, it
    changes the signal by 3e-3 of its norm, the 0.2 roll-off by 9e-5.

    Parameters
    ----------
    r_pupil_m, r_collect_m : float
        Pupil radius ``R`` and collection radius ``R_c`` [m].
    width : float or None
        Roll-off width as a fraction of ``R + R_c``; None: no roll-off.

    Returns
    -------
    (float, float) or None
    """
    if width is None:
        return None
    if not width > 0:
        raise ValueError(f"the escape taper width must be > 0 or None, got {width!r}")
    d0 = r_pupil_m + r_collect_m
    return d0, (1.0 + width) * d0


def sensor_escape_taper(
    wavelength_m: float,
    z_m: float,
    r_outer_m: float,
    r_collect_m: float,
    taper: float | None = ESCAPE_TAPER,
    subaperture_m: float | None = None,
) -> tuple[float, float] | None:
    """The sensor's roll-off (:func:`escape_taper`), or None where it would blur the
    images on the scale of the smallest sub-aperture ``subaperture_m`` [m]
    (:data:`ESCAPE_RESOLUTION`; None: no such check)."""
    roll_off = escape_taper(r_outer_m, r_collect_m, taper)
    if roll_off is None or subaperture_m is None:
        return roll_off
    if roll_off[0] / (wavelength_m * z_m) * subaperture_m < ESCAPE_RESOLUTION:
        return None
    return roll_off


def sensor_grid_size(
    dx_m: float,
    wavelength_m: float,
    focal_length_m: float,
    defocus_m: float,
    r_outer_m: float,
    outer_collection_radius: float,
    grid: int | str = "auto",
    minimum: int = 0,
    taper: float | None = ESCAPE_TAPER,
    subaperture_m: float | None = None,
) -> int:
    """Fresnel grid of the sensor at one defocus, as
    :func:`~curvao.wfs.curvature.make_curvature_sensor` picks it.

    Parameters
    ----------
    dx_m, wavelength_m, focal_length_m, defocus_m, r_outer_m : float
        Pupil pixel size, sensing wavelength, focal length, defocus ``l`` and pupil
        radius [m].
    outer_collection_radius : float
        Collection radius in pupil radii.
    grid : int or "auto"
        A fixed grid [pixels] (checked to hold the collection disc and ``minimum``),
        or ``"auto"`` for :func:`fresnel_grid_size`.
    minimum : int
        Smallest grid (the phase grid) [pixels].
    taper : float or None
        Escape roll-off width (:func:`escape_taper`).
    subaperture_m : float, optional
        Smallest sub-aperture dimension [m]; where given, the roll-off is dropped when
        it would blur the images on that scale (:func:`sensor_escape_taper`).

    Returns
    -------
    int
        Grid size [pixels].
    """
    z = fresnel_distance(focal_length_m, defocus_m)
    r_collect = outer_collection_radius * r_outer_m
    if grid == "auto":
        roll_off = sensor_escape_taper(wavelength_m, z, r_outer_m, r_collect, taper, subaperture_m)
        return fresnel_grid_size(
            dx_m,
            wavelength_m,
            z,
            r_outer_m,
            r_collect,
            minimum,
            max_shift_m=None if roll_off is None else roll_off[1],
        )
    n = int(grid)
    need = int(np.ceil(2 * r_collect / dx_m)) + 2
    if n < max(need, minimum):
        raise ValueError(
            f"Fresnel grid {n} px cannot hold the collection disc ({need} px) "
            f"and the pupil grid ({minimum} px)"
        )
    return n
