"""Curvature wavefront sensor: two defocused planes, sub-aperture integration, the signal.

The propagation grid and transfer function are in :mod:`curvao.wfs.fresnel`, the photon
noise in :mod:`curvao.wfs.photons`.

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
Light at spatial frequency ``f`` moves by ``lambda z f``;
:func:`~curvao.wfs.fresnel.fresnel_grid_size` makes the grid wide enough that light up
to the grid's Nyquist frequency ``1 / (2 dx)``, leaving the pupil edge, cannot wrap back
into the collection disc (see there). Light moved further than ``R + R_c`` misses the
collection disc from any pupil point, so the transfer function rolls off beyond that
displacement (:func:`~curvao.wfs.fresnel.escape_taper`) and the grid need not hold it:
this is what sets the grid at small defocus, where ``lambda z / (2 dx)`` is larger.
``tests/test_wfs.py`` checks the choice against larger grids without the roll-off.

In the geometric-optics limit the transport-of-intensity equation gives,
inside a uniformly illuminated region, ``signal = -(lambda z / 2 pi) lap(phi)``
and, at the pupil edge, a term proportional to the outward radial slope.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import ModuleType

import numpy as np
import scipy.sparse as sp

from curvao.compute import kernels
from curvao.compute.backend import to_host
from curvao.compute.fft import FresnelFFT
from curvao.compute.lapclock import NO_CLOCK, StageClock
from curvao.optics.pupil import embed, make_subaperture_map, smallest_subaperture
from curvao.wfs.fresnel import (
    ESCAPE_TAPER,
    fresnel_distance,
    sensor_escape_taper,
    sensor_grid_size,
    transfer_function,
)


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

        ``clock`` (:class:`curvao.compute.lapclock.StageClock`) books the stages of each field.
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
            compiled sine/cosine needs it below :data:`curvao.compute.kernels.SINCOS_LIMIT`);
            computed otherwise.
        clock : StageClock, optional
            Books the time of each stage (``field``, ``fft_forward``, ``split``,
            ``fft_inverse``, ``collect``; see :mod:`curvao.compute.lapclock`).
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
        """:meth:`measure` with the fused kernels of :mod:`curvao.compute.kernels` (CPU)."""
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
        Pupil mask on the phase grid (grid convention of :mod:`curvao.optics.pupil`).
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
        Fresnel grid size [pixels]; ``"auto"`` picks :func:`~curvao.wfs.fresnel.fresnel_grid_size`.
    min_grid : int, optional
        Smallest grid for ``"auto"`` (default: the phase grid).
    xp : module
        Array module of the work arrays: NumPy (default) or CuPy.
    compiled : bool, optional
        Use the fused Numba kernels (default: with NumPy). ``False`` runs the
        array-module code that CuPy also runs.
    taper : float or None
        Width of the roll-off that drops light bound outside the collection disc
        (:func:`~curvao.wfs.fresnel.escape_taper`); None keeps all frequencies up to
        Nyquist, as does a roll-off that would blur the images on the scale of the
        smallest sub-aperture (:func:`curvao.wfs.fresnel.sensor_escape_taper`).

    Returns
    -------
    CurvatureSensor
    """
    m = pupil.shape[-1]
    z = fresnel_distance(focal_length_m, defocus_m)
    r_collect = outer_collection_radius * r_outer_m
    smallest = smallest_subaperture(rings, r_inner_m, r_outer_m)
    roll_off = sensor_escape_taper(wavelength_m, z, r_outer_m, r_collect, taper, smallest)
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
        subaperture_m=smallest,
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
