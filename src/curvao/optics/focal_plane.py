"""Focal-plane images: instantaneous and long-exposure PSFs, encircled energy, theta50.

Conventions
-----------
* Phases are in radians *at the imaging wavelength*; the caller scales a
  sensing-wavelength phase by ``lambda_S / lambda_I``.
* The pupil grid is zero-padded to ``n_fft`` pixels (see :func:`fft_size`), so an
  image pixel subtends ``wavelength / (n_fft * dx)`` radians
  (:func:`image_pixel_scale`). Images follow the grid convention of
  :mod:`curvao.optics.pupil`: the optical axis is pixel ``n // 2`` in both axes.
* Sign: a phase that increases along +x (column index) moves the image towards
  +x, by ``(wavelength / (2 pi)) dphi/dx`` radians (a wave travelling towards +x).
* A PSF is normalised to unit energy over the full ``n_fft x n_fft`` array
  (analytically, by Parseval, not by dividing by its own sum); a cropped PSF
  therefore sums to slightly less than one.

Encircled energy
----------------
The images produced here are band-limited: the intensity of the zero-padded
pupil field is a trigonometric polynomial whose frequencies span the pupil
autocorrelation, and ``n_fft >= 2 n`` samples it without aliasing. The default
``method="fourier"`` integrates that trigonometric interpolant of the samples
exactly over the disc, ``EE(R) = sum_k c_k * pi R^2 * 2 J1(2 pi |k| R) / (2 pi |k| R)``
(``c_k`` the image's discrete Fourier coefficients), so the result has no
pixelisation error even when theta50 spans only two pixels (a diffraction-
limited image at Nyquist sampling). ``method="pixel"`` instead treats every
pixel as a uniformly bright square and sums the exact area of each square inside
the circle; use it for images that are not band-limited (detector frames,
cropped images). Both are tested against the Airy pattern in
``tests/test_imaging.py``.

An independent reference for long-exposure images through Kolmogorov turbulence (no
FFTs, no phase screens) is :mod:`curvao.optics.seeing_limited`.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import scipy.fft
from scipy.optimize import brentq
from scipy.special import j1

_HALF_DIAG = np.sqrt(0.5)  # half the diagonal of a unit pixel


# ----------------------------------------------------------------------------------------------
# PSFs
# ----------------------------------------------------------------------------------------------


def fft_size(n_pupil_grid: int, oversampling: float = 2.0) -> int:
    """Size of the zero-padded FFT grid: ``ceil(oversampling * n_pupil_grid)``, made even.

    Parameters
    ----------
    n_pupil_grid : int
        Side of the pupil array [pixels].
    oversampling : float
        Padding factor; 2 gives Nyquist sampling (two image pixels per
        ``wavelength / (n_pupil_grid * dx)``). Must be >= 1; below 2 the image is
        aliased (the pupil autocorrelation is wider than the grid).

    Returns
    -------
    int
        ``n_fft`` [pixels].
    """
    if oversampling < 1.0:
        raise ValueError(f"oversampling must be >= 1, got {oversampling}")
    n_fft = int(np.ceil(oversampling * n_pupil_grid - 1e-9))
    return n_fft + (n_fft % 2)


def image_pixel_scale(wavelength_m: float, dx_m: float, n_fft: int) -> float:
    """Angular size of one image pixel [rad/pixel]: ``wavelength / (n_fft * dx)``.

    Parameters
    ----------
    wavelength_m : float
        Imaging wavelength [m].
    dx_m : float
        Pupil pixel size [m].
    n_fft : int
        Side of the zero-padded FFT grid [pixels] (:func:`fft_size`).
    """
    return wavelength_m / (n_fft * dx_m)


def _field(phase: np.ndarray, pupil: np.ndarray) -> np.ndarray:
    """Complex64 pupil field ``pupil * exp(i phase)``."""
    ph = np.asarray(phase, dtype=np.float32)
    amp = np.asarray(pupil, dtype=np.float32)
    field = np.empty(ph.shape, dtype=np.complex64)
    np.cos(ph, out=field.real)
    np.sin(ph, out=field.imag)
    field *= amp
    return field


def _check_shapes(phase: np.ndarray, pupil: np.ndarray) -> None:
    if pupil.ndim != 2 or pupil.shape[0] != pupil.shape[1]:
        raise ValueError(f"pupil must be a square 2-D array, got shape {pupil.shape}")
    if phase.shape[-2:] != pupil.shape:
        raise ValueError(f"phase shape {phase.shape} does not end with pupil shape {pupil.shape}")


def _psf_unnormalised(field: np.ndarray, n_fft: int, n_image: int) -> np.ndarray:
    """|DFT|^2 of the zero-padded field, centred and cropped to ``n_image``, float32.

    The first 1-D pass skips the all-zero padded rows (about 25 % fewer
    operations at oversampling 2); when cropping, only the kept columns go
    through the second pass. Zero padding at the end rather than around the pupil only
    multiplies the field's transform by a linear phase, which ``|.|^2`` removes.
    """
    f1 = scipy.fft.fft(field, n=n_fft, axis=-1, workers=1)
    if n_image == n_fft:
        f2 = scipy.fft.fft(f1, n=n_fft, axis=-2, workers=1)
        return scipy.fft.fftshift(f2.real**2 + f2.imag**2, axes=(-2, -1))
    keep = (np.arange(n_image) - n_image // 2) % n_fft  # centred output pixel -> DFT index
    f2 = scipy.fft.fft(np.take(f1, keep, axis=-1), n=n_fft, axis=-2, workers=1)
    f2 = np.take(f2, keep, axis=-2)
    return f2.real**2 + f2.imag**2


def psf(
    phase: np.ndarray,
    pupil: np.ndarray,
    oversampling: float = 2.0,
    n_image: int | None = None,
) -> np.ndarray:
    """Instantaneous point-spread function of a pupil phase.

    Parameters
    ----------
    phase : ndarray, shape (..., n, n)
        Pupil phase [rad] at the imaging wavelength; one phase or a batch.
    pupil : ndarray, shape (n, n)
        Pupil amplitude (bool mask or real transmission).
    oversampling : float
        Zero-padding factor; the FFT grid has ``n_fft = fft_size(n, oversampling)``
        pixels and the image pixel is ``wavelength / (n_fft * dx)`` rad.
    n_image : int or None
        Side of the returned (centred) image [pixels]; ``None`` returns the full
        ``n_fft x n_fft`` image.

    Returns
    -------
    ndarray of float64, shape (..., n_image, n_image)
        PSF with the optical axis at pixel ``n_image // 2``, normalised so that
        the full ``n_fft x n_fft`` image sums to 1 (by Parseval: divided by
        ``n_fft^2 * sum(|pupil|^2)``). For a flat phase the axis pixel holds
        ``sum(pupil)^2 / (n_fft^2 * sum(pupil^2))`` (Strehl ratio 1).
    """
    phase = np.asarray(phase)
    pupil = np.asarray(pupil)
    _check_shapes(phase, pupil)
    n_fft = fft_size(pupil.shape[0], oversampling)
    n_image = n_fft if n_image is None else int(n_image)
    if not 1 <= n_image <= n_fft:
        raise ValueError(f"n_image must be in [1, {n_fft}], got {n_image}")
    norm = float(n_fft) ** 2 * float(np.sum(np.asarray(pupil, dtype=float) ** 2))
    img = _psf_unnormalised(_field(phase, pupil), n_fft, n_image)
    return img.astype(np.float64) / norm


def long_exposure_image(
    phases: np.ndarray | Iterable[np.ndarray],
    pupil: np.ndarray,
    oversampling: float = 2.0,
    n_image: int | None = None,
    batch: int = 16,
) -> np.ndarray:
    """Mean PSF over a sequence of pupil phases (a long-exposure image).

    Parameters
    ----------
    phases : ndarray, shape (T, n, n), or iterable of (n, n) arrays
        Pupil phases [rad] at the imaging wavelength. An iterable (e.g. a
        generator of shifted phase-screen windows) is consumed in chunks, so the
        whole sequence never needs to be in memory.
    pupil : ndarray, shape (n, n)
        Pupil amplitude.
    oversampling : float
        Zero-padding factor (see :func:`psf`).
    n_image : int or None
        Side of the returned image [pixels]; ``None`` for the full FFT grid.
    batch : int
        Number of phases transformed together (complex64, one thread).

    Returns
    -------
    ndarray of float64, shape (n_image, n_image)
        Mean PSF, normalised as in :func:`psf` (the full image sums to 1).
    """
    pupil = np.asarray(pupil)
    n_fft = fft_size(pupil.shape[0], oversampling)
    n_image = n_fft if n_image is None else int(n_image)
    if not 1 <= n_image <= n_fft:
        raise ValueError(f"n_image must be in [1, {n_fft}], got {n_image}")
    acc = np.zeros((n_image, n_image), dtype=np.float64)
    count = 0

    def _add(chunk: list[np.ndarray] | np.ndarray) -> None:
        nonlocal count
        arr = np.asarray(chunk)
        _check_shapes(arr, pupil)
        img = _psf_unnormalised(_field(arr, pupil), n_fft, n_image)
        acc[...] += img.sum(axis=0, dtype=np.float64)
        count += arr.shape[0]

    if isinstance(phases, np.ndarray):
        if phases.ndim != 3:
            raise ValueError(f"phases array must be (T, n, n), got shape {phases.shape}")
        for start in range(0, phases.shape[0], batch):
            _add(phases[start : start + batch])
    else:
        chunk: list[np.ndarray] = []
        for ph in phases:
            chunk.append(np.asarray(ph))
            if len(chunk) == batch:
                _add(chunk)
                chunk = []
        if chunk:
            _add(chunk)
    if count == 0:
        raise ValueError("no phases given")
    norm = float(n_fft) ** 2 * float(np.sum(np.asarray(pupil, dtype=float) ** 2))
    return acc / (count * norm)


# ----------------------------------------------------------------------------------------------
# Encircled energy and theta50 of an image
# ----------------------------------------------------------------------------------------------


class _FourierEE:
    """Exact disc integral of the trigonometric interpolant of a sampled image.

    The image's DFT coefficients, referred to the axis pixel ``n // 2``, are
    grouped by spatial-frequency modulus ``f`` [cycles/pixel]; with ``w0`` the
    zero-frequency weight, EE(R) = ``pi R^2 w0 + R sum_f (w_f / f) J1(2 pi f R)``
    (R in pixels), the Fourier transform of the disc applied term by term.
    """

    def __init__(self, image: np.ndarray):
        ny, nx = image.shape
        coeff = scipy.fft.fft2(scipy.fft.ifftshift(image), workers=1).real / (nx * ny)
        ky = np.rint(scipy.fft.fftfreq(ny) * ny).astype(np.int64)
        kx = np.rint(scipy.fft.fftfreq(nx) * nx).astype(np.int64)
        key = (ky[:, None] * nx) ** 2 + (kx[None, :] * ny) ** 2  # |f|^2 (nx ny)^2, integer
        keys, inverse = np.unique(key.ravel(), return_inverse=True)  # keys[0] == 0
        weight = np.bincount(inverse, weights=coeff.ravel())
        self.w0 = weight[0]
        self.freq = np.sqrt(keys[1:].astype(float)) / (nx * ny)  # cycles/pixel
        self.w_over_f = weight[1:] / self.freq
        self.r_max = 0.5 * min(nx, ny)

    def __call__(self, radius_px: np.ndarray) -> np.ndarray:
        r = np.atleast_1d(np.asarray(radius_px, dtype=float))
        if np.any(r > self.r_max * (1 + 1e-12)):
            raise ValueError(
                f"fourier encircled energy needs radii <= half the image side ({self.r_max} px)"
            )
        out = np.empty_like(r)
        step = max(1, 2**20 // max(self.freq.size, 1))  # radii per block (bounded memory)
        for i in range(0, r.size, step):
            rb = r[i : i + step]
            osc = j1(2 * np.pi * np.outer(rb, self.freq)) @ self.w_over_f
            out[i : i + step] = np.pi * rb**2 * self.w0 + rb * osc
        return out


def _quadrant_area(x: np.ndarray, y: np.ndarray, radius: float) -> np.ndarray:
    """Signed area of the disc (radius R, at the origin) inside the rectangle [0, x] x [0, y]."""
    sx, sy = np.sign(x), np.sign(y)
    x, y = np.abs(x), np.abs(y)
    r2 = radius * radius

    def g(u):  # integral of sqrt(R^2 - t^2) from 0 to u, 0 <= u <= R
        return 0.5 * (u * np.sqrt(np.maximum(r2 - u * u, 0.0)) + r2 * np.arcsin(u / radius))

    a = np.minimum(x, radius)
    b = np.minimum(np.sqrt(np.maximum(r2 - y * y, 0.0)), a)
    return sx * sy * (y * b + g(a) - g(b))


class _PixelEE:
    """Exact area-weighted sum for an image made of uniformly bright square pixels."""

    def __init__(self, image: np.ndarray):
        ny, nx = image.shape
        yy, xx = np.meshgrid(np.arange(ny) - ny // 2, np.arange(nx) - nx // 2, indexing="ij")
        rc = np.hypot(xx, yy).ravel()
        order = np.argsort(rc, kind="stable")
        self.rc = rc[order]
        self.x = xx.ravel()[order].astype(float)
        self.y = yy.ravel()[order].astype(float)
        self.val = image.ravel()[order].astype(float)
        self.cum = np.concatenate([[0.0], np.cumsum(self.val)])

    def __call__(self, radius_px: np.ndarray) -> np.ndarray:
        r = np.atleast_1d(np.asarray(radius_px, dtype=float))
        out = np.empty_like(r)
        for i, ri in enumerate(r):
            if ri <= 0:
                out[i] = 0.0
                continue
            i_in = np.searchsorted(self.rc, ri - _HALF_DIAG, side="right")  # wholly inside
            i_out = np.searchsorted(self.rc, ri + _HALF_DIAG, side="left")  # beyond: outside
            x, y = self.x[i_in:i_out], self.y[i_in:i_out]
            x1, x2, y1, y2 = x - 0.5, x + 0.5, y - 0.5, y + 0.5
            area = (
                _quadrant_area(x2, y2, ri)
                - _quadrant_area(x1, y2, ri)
                - _quadrant_area(x2, y1, ri)
                + _quadrant_area(x1, y1, ri)
            )
            out[i] = self.cum[i_in] + np.dot(area, self.val[i_in:i_out])
        return out


def _ee_evaluator(image: np.ndarray, method: str):
    image = np.asarray(image, dtype=float)
    if image.ndim != 2:
        raise ValueError(f"image must be 2-D, got shape {image.shape}")
    if method == "fourier":
        return _FourierEE(image)
    if method == "pixel":
        return _PixelEE(image)
    raise ValueError(f"method must be 'fourier' or 'pixel', got {method!r}")


def encircled_energy(
    image: np.ndarray,
    pixel_scale_rad: float,
    radii_rad: np.ndarray,
    method: str = "fourier",
    total: float | None = None,
) -> np.ndarray:
    """Fraction of the image energy inside circles centred on the optical axis.

    Parameters
    ----------
    image : ndarray, shape (ny, nx)
        Intensity image with the optical axis at pixel ``(ny // 2, nx // 2)``.
    pixel_scale_rad : float
        Angular size of one pixel [rad/pixel].
    radii_rad : array_like
        Circle radii [rad].
    method : {"fourier", "pixel"}
        ``"fourier"`` (default): exact integral of the band-limited
        (trigonometric) interpolant of the samples, right for unaliased FFT
        images such as :func:`psf` output; radii must not exceed half the image
        side. ``"pixel"``: pixels are uniform squares, each weighted by its exact
        area inside the circle. See the module notes.
    total : float or None
        Energy that EE is a fraction of; ``None`` uses ``image.sum()``. Pass 1.0
        for a cropped :func:`psf` to refer to the full-grid energy.

    Returns
    -------
    ndarray, shape of ``radii_rad``
        Encircled-energy fraction.
    """
    radii = np.asarray(radii_rad, dtype=float)
    ev = _ee_evaluator(image, method)
    tot = float(np.sum(image)) if total is None else float(total)
    return (ev(radii.ravel() / pixel_scale_rad) / tot).reshape(radii.shape)


def theta50(
    image: np.ndarray,
    pixel_scale_rad: float,
    method: str = "fourier",
    total: float | None = None,
) -> float:
    """Diameter [rad] of the axis-centred circle holding 50 % of the image energy.

    The paper's theta50 (Eq. 4) is this diameter. The radius is the root of
    ``EE(R) = 0.5`` found by Brent's method on the continuous encircled energy
    of :func:`encircled_energy` (no radial binning), bracketed from a coarse
    pixel-centre cumulative sum.

    Parameters
    ----------
    image : ndarray, shape (ny, nx)
        Intensity image, optical axis at pixel ``(ny // 2, nx // 2)``.
    pixel_scale_rad : float
        Angular size of one pixel [rad/pixel].
    method, total
        As in :func:`encircled_energy`.

    Returns
    -------
    float
        theta50 [rad] (a diameter).
    """
    image = np.asarray(image, dtype=float)
    ev = _ee_evaluator(image, method)
    tot = float(np.sum(image)) if total is None else float(total)
    ny, nx = image.shape
    r_max = 0.5 * min(nx, ny) if method == "fourier" else float(np.hypot(nx, ny))

    def f(r: float) -> float:
        return float(ev(r)[0]) / tot - 0.5

    # coarse guess: pixel-centre cumulative sum
    yy, xx = np.meshgrid(np.arange(ny) - ny // 2, np.arange(nx) - nx // 2, indexing="ij")
    rc = np.hypot(xx, yy).ravel()
    order = np.argsort(rc)
    cum = np.cumsum(image.ravel()[order]) / tot
    guess = float(rc[order][min(np.searchsorted(cum, 0.5), rc.size - 1)])
    lo, hi = max(guess - 1.0, 0.0), min(guess + 1.0, r_max)
    while lo > 0 and f(lo) > 0:
        lo = max(lo - 2.0, 0.0)
    while f(hi) < 0:
        if hi >= r_max:
            raise ValueError("the image holds less than 50 % of `total` within the allowed radii")
        hi = min(hi + 2.0, r_max)
    if lo == 0.0:
        lo = 1e-9 * max(hi, 1.0)  # EE(0) = 0 < 0.5
    return 2.0 * brentq(f, lo, hi, xtol=1e-10, rtol=1e-12) * pixel_scale_rad
