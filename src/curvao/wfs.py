"""Curvature wavefront sensor: Fresnel propagation, sub-aperture integration, photon noise.

Physics
-------
In an f/F beam of focal length ``f``, the intensity at a distance ``l`` before
(after) focus is, up to a scale change ``l / f``, the intensity of the pupil
field propagated by ``z = f (f - l) / l`` behind (in front of) the pupil. The
sensor therefore propagates the pupil field ``P exp(i phi)`` by ``+z`` and
``-z`` with the angular-spectrum (transfer-function) propagator

    U_z = F^-1[ F[U_0] * H_z ],  H_z(f_x, f_y) = exp(-i pi lambda z (f_x^2 + f_y^2)),

sharing the forward FFT between both planes (``H_-z = conj(H_z)``). The
intensities are summed over the sub-apertures of the detector (mapped back to
pupil coordinates) and the signal is ``(I_+ - I_-) / (I_+ + I_-)``.

The transfer-function propagator is exact for the periodic continuation of the
grid: light diffracted further than the guard band between the collection
radius and the grid edge wraps around and lands in the wrong sub-aperture.
Light at spatial frequency ``f`` moves by ``lambda z f``; :func:`fresnel_grid_size`
makes the grid wide enough that light up to the grid's Nyquist frequency
``1 / (2 dx)``, leaving the pupil edge, cannot wrap back into the collection
disc (see there). Light moved further than ``R + R_c`` misses the collection
disc from any pupil point, so the transfer function rolls off beyond that
displacement (:func:`escape_taper`) and the grid need not hold it: this is what
sets the grid at small defocus, where ``lambda z / (2 dx)`` is larger.
``tests/test_wfs.py`` checks the choice against larger grids without the roll-off.

In the geometric-optics limit the transport-of-intensity equation gives,
inside a uniformly illuminated region, ``signal = -(lambda z / 2 pi) lap(phi)``
and, at the pupil edge, a term proportional to the outward radial slope.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import ModuleType

import numpy as np
import scipy.fft as sfft
import scipy.sparse as sp

from . import kernels
from .backend import to_host
from .fft import FresnelFFT
from .pupil import embed, make_subaperture_map
from .stages import NO_CLOCK, StageClock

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


@dataclass
class CurvatureSensor:
    """Precomputed curvature sensor for one defocus distance.

    Build with :func:`make_curvature_sensor`. The phase is passed on the
    pupil pixels only (``phase[..., j]`` belongs to flat pixel ``pupil_index[j]``
    of the ``n x n`` Fresnel grid).

    Attributes
    ----------
    n : int
        Fresnel grid size [pixels].
    transfer : ndarray, complex64 (n, n)
        ``H_+z`` in FFT order.
    pupil_index : ndarray of int64
        Flat indices of the pupil pixels on the Fresnel grid.
    collect_index : ndarray of int64
        Flat indices of the pixels collected by some sub-aperture.
    collect_label : ndarray of int64
        Sub-aperture index of each collected pixel.
    collector : scipy.sparse.csr_matrix
        Sub-aperture integration over the collection box (built on creation).
    n_sub : int
        Number of sub-apertures.
    defocus_m, z_m, wavelength_m : float
        Defocus in the f/F beam, pupil-space distance, sensing wavelength [m].
    """

    n: int
    transfer: np.ndarray
    pupil_index: np.ndarray
    collect_index: np.ndarray
    collect_label: np.ndarray
    n_sub: int
    defocus_m: float
    z_m: float
    wavelength_m: float
    box_offset: int = 0
    box_size: int = 0
    collector: sp.csr_matrix | None = None
    xp: ModuleType = np
    compiled: bool | None = None

    def __post_init__(self) -> None:
        # Sub-aperture integration as a sparse (n_sub, box^2) matrix acting on the
        # intensity inside the smallest centred box holding every collected pixel.
        rows, cols = np.unravel_index(self.collect_index, (self.n, self.n))
        half = int(max(np.abs(rows - self.n // 2).max(), np.abs(cols - self.n // 2).max()))
        self.box_size = 2 * half + 2
        self.box_offset = self.n // 2 - self.box_size // 2
        flat_box = (rows - self.box_offset) * self.box_size + (cols - self.box_offset)
        self.collector = sp.csr_matrix(
            (np.ones(flat_box.size, dtype=np.float32), (self.collect_label, flat_box)),
            shape=(self.n_sub, self.box_size**2),
        )
        # work arrays and FFT plans, made once (allocating 6 MB per call costs ~3 ms in
        # page faults); the transforms are unnormalised, so 1/n^2 goes into H here
        xp = self.xp
        self._fft = FresnelFFT(self.n, xp=xp)
        scale = np.float32(1.0 / self.n**2)
        h_plus = (self.transfer * scale).astype(np.complex64)
        self._h_plus = xp.asarray(h_plus)
        if self.compiled is None:
            self.compiled = xp is np
        if not self.compiled:
            self._h_minus = xp.asarray(np.conj(h_plus))
            self._pupil_values = xp.empty(self.n_pupil, dtype=np.complex64)
            self._pupil_index = xp.asarray(self.pupil_index)
            self._collector = self.collector
            if xp is not np:
                import cupyx.scipy.sparse as xsp

                self._collector = xsp.csr_matrix(self.collector)
        else:
            if xp is not np:
                raise ValueError("the compiled kernels run on NumPy arrays only")
            self._sin = np.empty(self.n_pupil, dtype=np.float32)
            self._cos = np.empty(self.n_pupil, dtype=np.float32)
            grid = np.full(self.n * self.n, -1, dtype=np.int64)
            grid[self.pupil_index] = 0
            rows, starts, stops, _ = kernels.label_runs(grid.reshape(self.n, self.n))
            first = np.concatenate([[0], np.cumsum(stops - starts)[:-1]]).astype(np.int64)
            self._pupil_runs = (rows, starts, stops, first)
            grid[:] = -1
            grid[self.collect_index] = self.collect_label
            self._collect_runs = kernels.label_runs(grid.reshape(self.n, self.n))
            # H depends on |f| only: half its rows hold it exactly, half the bytes that the
            # loop reads and keeps per field (None: a transfer function without the symmetry)
            self._h_folded = kernels.fold_transfer(h_plus)

    @property
    def fft_engine(self) -> FresnelFFT:
        """The FFT engine with this sensor's work arrays and plans."""
        return self._fft

    @property
    def n_pupil(self) -> int:
        """Number of pupil pixels (total intensity of an unaberrated field)."""
        return int(self.pupil_index.size)

    def intensities(self, phase: np.ndarray, clock: StageClock | None = None) -> np.ndarray:
        """Intensity collected by every sub-aperture in both planes.

        Parameters
        ----------
        phase : ndarray, shape (..., n_pupil)
            Phase on the pupil pixels [rad at the sensing wavelength].

        Returns
        -------
        ndarray of float64, shape (..., 2, n_sub)
            Plane ``+z`` first. Units: pupil-pixel intensities, so the whole
            field carries ``n_pupil`` (energy is conserved by the propagation).

        ``clock`` (:class:`curvao.stages.StageClock`) books the stages of each field.
        """
        xp = self.xp
        phase = xp.asarray(phase, dtype=np.float32)
        batch = phase.shape[:-1]
        flat = phase.reshape(-1, phase.shape[-1])
        out = xp.empty((flat.shape[0], 2, self.n_sub), dtype=np.float64)
        # One field at a time: batched FFTs of several fields were measured 40 % slower
        # per field (a 400^2 batch of 10 falls out of cache; one field's work arrays fit).
        for k in range(flat.shape[0]):
            self.measure(flat[k], out[k], clock=clock)
        return to_host(out).reshape(*batch, 2, self.n_sub)

    def measure(
        self,
        phase: np.ndarray,
        out: np.ndarray,
        phase_max: float | None = None,
        clock: StageClock | None = None,
    ) -> None:
        """Both planes of one field into ``out``, allocating nothing (the loop's step).

        Parameters
        ----------
        phase : float32 ndarray, shape (n_pupil,)
            Phase on the pupil pixels [rad at the sensing wavelength].
        out : float64 ndarray, shape (2, n_sub)
            Overwritten with the intensities (as :meth:`intensities`).
        phase_max : float, optional
            ``max |phase|`` or an upper bound of it, when the caller knows one (the
            compiled sine/cosine needs it below :data:`curvao.kernels.SINCOS_LIMIT`);
            computed otherwise.
        clock : StageClock, optional
            Books the time of each stage (``field``, ``fft_forward``, ``split``,
            ``fft_inverse``, ``collect``; see :mod:`curvao.stages`).
        """
        clock = NO_CLOCK if clock is None else clock
        if self.compiled:
            self._one_compiled(phase, out, phase_max, clock)
            return
        o, b = self.box_offset, self.box_size
        xp, fft = self.xp, self._fft
        pupil_values = self._pupil_values
        re_im = pupil_values.view(np.float32).reshape(-1, 2)
        # exp(i phi) via cos/sin into the real/imaginary parts: ~10x faster than np.exp
        xp.cos(phase, out=re_im[:, 0])
        xp.sin(phase, out=re_im[:, 1])
        fft.field.reshape(-1)[self._pupil_index] = pupil_values
        clock.lap("field")
        spec = fft.forward()
        clock.lap("fft_forward")
        xp.multiply(spec, self._h_minus, out=fft.planes[1])
        xp.multiply(spec, self._h_plus, out=fft.planes[0])
        clock.lap("split")
        planes = fft.inverse()
        clock.lap("fft_inverse")
        box = planes[:, o : o + b, o : o + b]
        inten = (box.real**2 + box.imag**2).reshape(2, -1)
        out[0] = self._collector @ inten[0]
        out[1] = self._collector @ inten[1]
        clock.lap("collect")

    def _one_compiled(
        self, ph: np.ndarray, out: np.ndarray, phase_max: float | None, clock=NO_CLOCK
    ) -> None:
        """:meth:`measure` with the fused kernels of :mod:`curvao.kernels` (CPU)."""
        fft = self._fft
        field = fft.field.view(np.float32)
        if phase_max is None:
            phase_max = kernels.max_abs(ph)
        if phase_max <= kernels.SINCOS_LIMIT:
            kernels.pupil_field_sincos(ph, *self._pupil_runs, field)
        else:  # a diverged loop: phases of 1e7 rad need a full argument reduction
            np.sin(ph, out=self._sin)
            np.cos(ph, out=self._cos)
            kernels.pupil_field(self._sin, self._cos, *self._pupil_runs, field)
        clock.lap("field")
        fft.forward()  # the spectrum is in planes[0]
        clock.lap("fft_forward")
        planes = fft.planes.view(np.float32)
        if self._h_folded is not None:
            kernels.split_planes_folded(self._h_folded.view(np.float32), planes)
        else:
            kernels.split_planes(self._h_plus.view(np.float32), planes)
        clock.lap("split")
        planes = fft.inverse()
        clock.lap("fft_inverse")
        kernels.collect_runs(planes.view(np.float32), *self._collect_runs, out)
        clock.lap("collect")

    def signal(self, phase: np.ndarray) -> np.ndarray:
        """Noise-free curvature signal ``(I+ - I-) / (I+ + I-)`` per sub-aperture.

        Parameters
        ----------
        phase : ndarray, shape (..., n_pupil)
            Phase on the pupil pixels [rad at the sensing wavelength].

        Returns
        -------
        ndarray, shape (..., n_sub)
        """
        return normalised_difference(self.intensities(phase))


def normalised_difference(planes: np.ndarray) -> np.ndarray:
    """``(a - b) / (a + b)`` over the plane axis (-2); zero where both are zero."""
    a = planes[..., 0, :]
    b = planes[..., 1, :]
    total = a + b
    out = np.zeros(total.shape)
    return np.divide(a - b, total, out=out, where=total > 0)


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
) -> int:
    """Fresnel grid of the sensor at one defocus, as :func:`make_curvature_sensor` picks it.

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

    Returns
    -------
    int
        Grid size [pixels].
    """
    z = fresnel_distance(focal_length_m, defocus_m)
    r_collect = outer_collection_radius * r_outer_m
    if grid == "auto":
        roll_off = escape_taper(r_outer_m, r_collect, taper)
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


def make_curvature_sensor(
    pupil: np.ndarray,
    dx_m: float,
    wavelength_m: float,
    focal_length_m: float,
    defocus_m: float,
    rings,
    r_inner_m: float,
    r_outer_m: float,
    outer_collection_radius: float,
    grid: int | str = "auto",
    min_grid: int | None = None,
    xp: ModuleType = np,
    compiled: bool | None = None,
    taper: float | None = ESCAPE_TAPER,
) -> CurvatureSensor:
    """Build the curvature sensor for one defocus distance.

    Parameters
    ----------
    pupil : ndarray of bool, shape (m, m)
        Pupil mask on the phase grid (grid convention of :mod:`curvao.pupil`).
    dx_m : float
        Pupil pixel size [m].
    wavelength_m : float
        Sensing wavelength [m].
    focal_length_m : float
        Focal length of the beam in which ``defocus_m`` is measured [m].
    defocus_m : float
        Defocus distance ``l`` [m].
    rings : sequence of int
        Sub-apertures per ring, centre outwards.
    r_inner_m, r_outer_m : float
        Pupil radii (obstruction, outer edge) [m].
    outer_collection_radius : float
        The outer ring collects light out to this many pupil radii; the inner
        ring collects down to the axis.
    grid : int or "auto"
        Fresnel grid size [pixels]; ``"auto"`` picks :func:`fresnel_grid_size`.
    min_grid : int, optional
        Smallest grid for ``"auto"`` (default: the phase grid).
    xp : module
        Array module of the work arrays: NumPy (default) or CuPy.
    compiled : bool, optional
        Use the fused Numba kernels (default: with NumPy). ``False`` runs the
        array-module code that CuPy also runs.
    taper : float or None
        Width of the roll-off that drops light bound outside the collection disc
        (:func:`escape_taper`); None keeps all frequencies up to Nyquist.

    Returns
    -------
    CurvatureSensor
    """
    m = pupil.shape[-1]
    z = fresnel_distance(focal_length_m, defocus_m)
    r_collect = outer_collection_radius * r_outer_m
    roll_off = escape_taper(r_outer_m, r_collect, taper)
    n = sensor_grid_size(
        dx_m,
        wavelength_m,
        focal_length_m,
        defocus_m,
        r_outer_m,
        outer_collection_radius,
        grid=grid,
        minimum=max(m, min_grid or 0),
        taper=taper,
    )
    labels = make_subaperture_map(
        n, dx_m, rings, r_inner_m, r_outer_m, r_inner_collect=0.0, r_outer_collect=r_collect
    )
    big_pupil = embed(pupil.astype(bool), n)
    collect_index = np.flatnonzero(labels >= 0)
    return CurvatureSensor(
        n=n,
        transfer=transfer_function(n, dx_m, wavelength_m, z, roll_off),
        pupil_index=np.flatnonzero(big_pupil),
        collect_index=collect_index,
        collect_label=labels.ravel()[collect_index].astype(np.int64),
        n_sub=int(np.sum(rings)),
        defocus_m=float(defocus_m),
        z_m=float(z),
        wavelength_m=float(wavelength_m),
        xp=xp,
        compiled=compiled,
    )


# ---------------------------------------------------------------------------
# photon noise


def photon_budget(
    magnitude: float,
    sky_magnitude: float,
    zero_point: float,
    zero_point_per: str,
    throughput: float,
    pupil_area_m2: float,
    n_sub: int,
    field_stop_arcsec: float,
    rate_hz: float,
) -> tuple[float, float]:
    """Mean photon numbers per frame: star (whole pupil, both planes) and sky (per sub-aperture,
    per plane).

    Parameters
    ----------
    magnitude, sky_magnitude : float
        Star magnitude and sky surface brightness [mag arcsec^-2].
    zero_point : float
        Photon flux of magnitude 0 [photons s^-1 per m^2 or per aperture].
    zero_point_per : {"m2", "aperture"}
        Whether ``zero_point`` is per square metre (paper, Table 1) or for the
        whole telescope aperture (YAO's convention).
    throughput : float
        Atmosphere + instrument transmission.
    pupil_area_m2 : float
        Collecting area [m^2].
    n_sub : int
        Number of (equal-area) sub-apertures.
    field_stop_arcsec : float
        Diameter of the field stop through which each sub-aperture sees the sky [arcsec].
    rate_hz : float
        Frame rate [Hz].

    Returns
    -------
    star : float
        Star photons per frame, summed over both defocused planes.
    sky : float
        Sky photons per frame per sub-aperture in each plane.
    """
    if zero_point_per == "m2":
        area = pupil_area_m2
    elif zero_point_per == "aperture":
        area = 1.0
    else:
        raise ValueError(f"zero_point_per must be 'm2' or 'aperture', got {zero_point_per!r}")
    star = zero_point * 10 ** (-0.4 * magnitude) * throughput * area / rate_hz
    solid_angle = np.pi * (field_stop_arcsec / 2) ** 2
    sky_total = zero_point * 10 ** (-0.4 * sky_magnitude) * throughput * area * solid_angle
    sky = sky_total / n_sub / rate_hz / 2.0
    return float(star), float(sky)


def noisy_signal(
    planes: np.ndarray,
    n_pupil: int,
    star_photons: float,
    sky_photons: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """Curvature signal from Poisson photon counts.

    Parameters
    ----------
    planes : ndarray, shape (..., 2, n_sub)
        Intensities from :meth:`CurvatureSensor.intensities` (the field carries
        ``n_pupil`` in total per plane).
    n_pupil : int
        Number of pupil pixels (normalisation of ``planes``).
    star_photons : float
        Star photons per frame over both planes (half go to each plane).
    sky_photons : float
        Sky photons per frame, per sub-aperture and plane.
    rng : numpy.random.Generator

    Returns
    -------
    ndarray, shape (..., n_sub)
    """
    expected = planes * (0.5 * star_photons / n_pupil) + sky_photons
    counts = rng.poisson(expected).astype(np.float64)
    return normalised_difference(counts)
