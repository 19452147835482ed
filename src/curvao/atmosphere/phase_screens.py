"""Kolmogorov / von Karman phase screens and their translation in front of the pupil.

Normalisation
-------------
All screens handled here (generated or loaded) are phase in radians for a Fried
parameter of **one pixel**: for an infinite outer scale the phase structure
function is ``D(r) = 6.88 (r / 1 px)^(5/3)`` rad^2. Multiply by
:func:`phase_scale` to get radians for a Fried parameter ``r0`` [m] (given at the
wavelength of interest) on pixels of size ``dx`` [m].

Method
------
The phase power spectrum is ``W(f) = c (f^2 + L0^-2)^(-11/6)`` with
``c = 0.0229`` (:data:`KOLMOGOROV_PSD_CONSTANT`), ``f`` in cycles per pixel and
``L0 = inf`` for Kolmogorov. A screen of ``rows x cols`` pixels (``cols >= rows``;
a tall screen is made wide and transposed) is the sum of

* an FFT screen whose period is ``(m rows) x cols`` with ``m = round(cols / rows)``,
  so the Fourier cells are square (exactly when ``cols`` is a multiple of
  ``rows``: 256 x 2048 has a 2048 x 2048 period). A period of only ``rows`` along
  the short side would make vertical separations close to ``rows`` wrap, and
  would misweight the elongated cells near zero frequency. Only the ``rows``
  wanted are computed, as ``m`` transforms of length ``rows`` along y (decimation
  in frequency) and one real inverse FFT along x, so the memory stays at the
  screen size. Each lattice frequency except zero gets a complex Gaussian
  coefficient of variance ``2 W(f)`` times the cell area, and the real part is
  kept (the ``kx >= 0`` half of the lattice, with the ``-k`` partners folded in);
* ``subharmonics`` levels of low-frequency components (Lane et al. 1992;
  Johansson & Gavel 1994): at level ``p = 1 .. subharmonics`` the central cell
  of the previous level is split into 3 x 3 cells at spacing ``1/(3^p Py)``,
  ``1/(3^p Px)`` (``Py, Px`` the FFT period); the eight outer cells each get one
  Fourier component at their centre and the middle one is split at the next
  level. These components are evaluated exactly on the pixel grid.

Low-frequency weights: a cell near zero frequency mostly adds a tilt over the
separations of interest (``f r << 1``), whose size is set by the cell's *tilt
content* ``T = integral of W(f) |f|^2`` over the cell, not by ``W`` at its centre.
With subharmonics on, each subharmonic component and each of the eight FFT cells
around zero frequency has the variance ``T / |f_c|^2`` (``f_c`` its frequency),
which reproduces the cell's tilt, and the tilt content of the innermost cell left
after the last level (finite, although its power is not) is added to the eight
components of that last level. The exact ensemble average of the structure
function, computed from these weights, is 0.7 % below ``6.88 r^(5/3)`` at 220 px
on a 2048 px period with 3 levels (3.6 % on a 512 px period), against 22 %
below with the textbook point weights ``W(f_c)`` times the cell area. With
``subharmonics=0`` the screen is the plain point-weighted FFT screen (51 % low
at 220 px on a 2048 px period).

The finite pixel leaves out the power beyond the Nyquist frequency, so the
structure function is about 7 % low at a separation of 1 pixel and 2 % low at 2.
The piston (mean) of the sum is removed.

Periodicity and wrap-around: the FFT part is periodic over the columns (the long
side), so a window moved across the column edge (:func:`screen_window`) is
continuous in that part. The subharmonic part is not periodic: at the edge it
jumps by its low-order phase difference across the whole screen length, which
is *not* small (mean-square step of order ``D(cols)``, i.e. a tilt step of
hundreds of radians at the paper's r0). Size the screen so that the window does
not wrap during a run (2048 columns at 0.0557 px per frame last 33 000 frames),
or use ``subharmonics=0`` when a wrap must be continuous.
"""

from __future__ import annotations

from math import gamma, pi

import numpy as np
import scipy.fft as sfft

KOLMOGOROV_PSD_CONSTANT = (
    (24 / 5 * gamma(6 / 5)) ** (5 / 6) * gamma(11 / 6) ** 2 / (2 * pi ** (11 / 3))
)
"""Constant ``c`` = 0.02290 of the phase power spectrum ``W(f) = c r0^(-5/3) f^(-11/3)``.

It makes the structure function ``2 (24/5 Gamma(6/5))^(5/6) (r / r0)^(5/3)`` =
``6.884 (r / r0)^(5/3)``, the usual ``6.88 (r / r0)^(5/3)``.
"""

_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(16)


def _phase_psd(f2: np.ndarray, outer_scale_px: float | None) -> np.ndarray:
    """Phase power spectrum [rad^2 px^2] at squared frequency ``f2`` [px^-2] for r0 = 1 px."""
    if outer_scale_px is not None:
        f2 = f2 + 1.0 / outer_scale_px**2
    with np.errstate(divide="ignore"):
        return KOLMOGOROV_PSD_CONSTANT * f2 ** (-11.0 / 6.0)


def _psd_amplitude(f2: np.ndarray, outer_scale_px: float | None, area: float) -> np.ndarray:
    """``sqrt(W(f) area)`` [rad px] at squared frequency ``f2``, without a separate sqrt."""
    if outer_scale_px is not None:
        f2 = f2 + 1.0 / outer_scale_px**2
    with np.errstate(divide="ignore"):
        return np.sqrt(KOLMOGOROV_PSD_CONSTANT * area) * f2 ** (-11.0 / 12.0)


def _tilt_content_cell(
    fy: float, fx: float, hy: float, hx: float, outer_scale_px: float | None
) -> float:
    """Integral of ``W(f) |f|^2`` over the cell ``|f_y - fy| < hy, |f_x - fx| < hx``.

    The cell must not contain the origin (the integrand is then smooth);
    tensor Gauss-Legendre quadrature.
    """
    y = fy + hy * _GL_NODES
    x = fx + hx * _GL_NODES
    f2 = y[:, None] ** 2 + x[None, :] ** 2
    w = np.outer(_GL_WEIGHTS, _GL_WEIGHTS) * hy * hx
    return float(np.sum(w * _phase_psd(f2, outer_scale_px) * f2))


def _tilt_content_centre(hy: float, hx: float, outer_scale_px: float | None) -> float:
    """Integral of ``W(f) |f|^2`` over the centred cell ``|f_y| < hy, |f_x| < hx``.

    Polar coordinates with ``rho = R(theta) t^3``, which removes the
    ``rho^(-2/3)`` singularity of the Kolmogorov integrand at the origin.
    """
    total = 0.0
    corner = np.arctan2(hy, hx)
    t = 0.5 * (1.0 + _GL_NODES)
    wt = 0.5 * _GL_WEIGHTS
    for a, b, edge in ((0.0, corner, "x"), (corner, 0.5 * pi, "y")):
        theta = a + (b - a) * t
        radius = hx / np.cos(theta) if edge == "x" else hy / np.sin(theta)
        rho = radius[:, None] * t[None, :] ** 3
        jac = 3.0 * radius[:, None] * t[None, :] ** 2
        f2 = rho**2
        inner = np.sum(wt * _phase_psd(f2, outer_scale_px) * f2 * rho * jac, axis=1)
        total += (b - a) * np.sum(wt * inner)
    return 4.0 * total


def _check_outer_scale(outer_scale_px: float | None) -> None:
    if outer_scale_px is not None and not (np.isfinite(outer_scale_px) and outer_scale_px > 0):
        raise ValueError(
            f"outer_scale_px must be a positive finite number or None (L0 = infinity), "
            f"got {outer_scale_px!r}"
        )


def make_phase_screen(
    shape: tuple[int, int],
    rng: np.random.Generator,
    subharmonics: int = 3,
    outer_scale_px: float | None = None,
) -> np.ndarray:
    """Random Kolmogorov (or von Karman) phase screen for r0 = 1 pixel.

    See the module notes for the method (FFT screen with a near-square period
    plus subharmonics with tilt-preserving weights).

    Parameters
    ----------
    shape : tuple of int
        ``(rows, cols)`` of the screen [pixels]; any sizes >= 2 (rectangular is fine).
    rng : numpy.random.Generator
        Source of randomness; the screen is a deterministic function of its state.
    subharmonics : int
        Number of subharmonic levels added for the low spatial frequencies (0: pure
        FFT screen). Each level costs little; 3 leave about 1 % at 220 px on a 2048 px
        period.
    outer_scale_px : float or None
        Von Karman outer scale [pixels]; ``None`` is Kolmogorov (L0 = infinity).

    Returns
    -------
    ndarray of float64, shape ``(rows, cols)``
        Phase [rad] for r0 = 1 px (structure function ``6.88 (r/px)^(5/3)`` for L0 =
        infinity), zero mean.
    """
    ny, nx = (int(s) for s in shape)
    if ny < 2 or nx < 2:
        raise ValueError(f"screen shape must be at least (2, 2), got {tuple(shape)!r}")
    if int(subharmonics) != subharmonics or subharmonics < 0:
        raise ValueError(f"subharmonics must be an integer >= 0, got {subharmonics!r}")
    subharmonics = int(subharmonics)
    _check_outer_scale(outer_scale_px)

    if ny > nx:
        # Tall screen: build it wide (the period logic assumes cols >= rows) and transpose.
        return np.ascontiguousarray(
            make_phase_screen((nx, ny), rng, subharmonics, outer_scale_px).T
        )

    # FFT period: py = my * ny rows (near-square cells, py ~ nx), px = nx columns.
    my = max(1, round(nx / ny))
    py, px = my * ny, nx
    dfy, dfx = 1.0 / py, 1.0 / px
    fy_all = np.fft.fftfreq(py)
    nh = px // 2 + 1
    fx = np.arange(nh) / px
    # Real field from the kx >= 0 half of the lattice: a middle column (0 < kx < px/2)
    # stands for the pair (k, -k) and gets twice the variance; irfft doubles it again
    # when it takes the real part, hence the factor sqrt(2) / 2 on those columns.
    col_gain = np.full(nh, np.sqrt(0.5))
    col_gain[0] = 1.0
    if px % 2 == 0:
        col_gain[-1] = 1.0

    # Variances of the FFT cells around zero frequency (tilt-preserving weights), as
    # (ky mod py, kx) for the kx >= 0 half: (+-1, 0), (-1..1, 1).
    ring: dict[tuple[int, int], float] = {}
    if subharmonics:
        for i, j in ((-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)):
            t = _tilt_content_cell(i * dfy, j * dfx, dfy / 2, dfx / 2, outer_scale_px)
            ring[(i % py, j)] = t / ((i * dfy) ** 2 + (j * dfx) ** 2)

    # Rows y < ny of the length-py transform along y, split as ky = my q + s: each s is a
    # length-ny transform times the phase ramp exp(2 pi i s y / py) (decimation in
    # frequency); the transform along x is one real inverse FFT at the end.
    y = np.arange(ny)
    acc = np.zeros((ny, nh), dtype=np.complex128)
    for s in range(my):
        f2 = fy_all[s::my][:, None] ** 2 + fx[None, :] ** 2
        amp = _psd_amplitude(f2, outer_scale_px, dfy * dfx)
        if s == 0:
            amp[0, 0] = 0.0
        for (ky, kx), v in ring.items():
            if ky % my == s:
                amp[ky // my, kx] = np.sqrt(v)
        amp *= col_gain
        # Complex Gaussians, unit variance in each part: (re, im) pairs viewed as complex.
        coef = rng.standard_normal((ny, nh, 2)).view(np.complex128)[..., 0]
        coef *= amp
        part = sfft.ifft(coef, axis=0, norm="forward", overwrite_x=True)
        if s:
            part *= np.exp(2j * pi * s * y / py)[:, None]
        acc += part
    screen = sfft.irfft(acc, n=px, axis=1, norm="forward")
    x = np.arange(nx)

    if subharmonics:
        idx = np.array([-1.0, 0.0, 1.0])
        yf = y.astype(float)
        xf = x.astype(float)
        for p in range(1, subharmonics + 1):
            sy, sx = dfy / 3**p, dfx / 3**p
            var = np.zeros((3, 3))
            for i in range(3):
                for j in range(3):
                    if i != 1 or j != 1:
                        f2 = (idx[i] * sy) ** 2 + (idx[j] * sx) ** 2
                        t = _tilt_content_cell(
                            idx[i] * sy, idx[j] * sx, sy / 2, sx / 2, outer_scale_px
                        )
                        var[i, j] = t / f2
            if p == subharmonics:
                # Lump the tilt content of the innermost cell into this last ring.
                centre = _tilt_content_centre(sy / 2, sx / 2, outer_scale_px)
                f2ring = (idx[:, None] * sy) ** 2 + (idx[None, :] * sx) ** 2
                tilt_ring = np.sum(var * f2ring)
                var *= (tilt_ring + centre) / tilt_ring
            noise = rng.standard_normal((2, 3, 3))
            c = (noise[0] + 1j * noise[1]) * np.sqrt(var)
            # sum_ij c_ij exp(2 pi i (fy_i y + fx_j x)) as a separable matrix product.
            ey = np.exp(2j * pi * yf[:, None] * (idx * sy)[None, :])
            ex = np.exp(2j * pi * (idx * sx)[:, None] * xf[None, :])
            screen += (ey @ c @ ex).real

    screen -= screen.mean()
    return screen


def phase_scale(r0_m: float, dx_m: float) -> float:
    """Factor turning an r0 = 1 px screen into radians for Fried parameter ``r0_m``.

    Parameters
    ----------
    r0_m : float
        Fried parameter [m] at the wavelength the phase is wanted at.
    dx_m : float
        Screen pixel size [m].

    Returns
    -------
    float
        ``(dx / r0)^(5/6)`` (dimensionless).
    """
    if not (r0_m > 0 and dx_m > 0):
        raise ValueError(f"r0_m and dx_m must be positive, got r0_m={r0_m!r}, dx_m={dx_m!r}")
    return float((dx_m / r0_m) ** (5.0 / 6.0))


def shift_per_frame(wind_speed_m_s: float, rate_hz: float, dx_m: float) -> float:
    """Screen translation per loop frame [pixels].

    Parameters
    ----------
    wind_speed_m_s : float
        Layer speed [m/s].
    rate_hz : float
        Loop rate [Hz].
    dx_m : float
        Screen pixel size [m].

    Returns
    -------
    float
        ``v / (rate dx)`` [pixels per frame].
    """
    if not (rate_hz > 0 and dx_m > 0):
        raise ValueError(f"rate_hz and dx_m must be positive, got {rate_hz!r}, {dx_m!r}")
    return float(wind_speed_m_s / (rate_hz * dx_m))


def screen_window(
    screen: np.ndarray, offset_px: float, size: int, row0: int | None = None
) -> np.ndarray:
    """Square window of a screen translated by a fractional number of columns.

    Column ``j`` of the window is the screen at fractional column ``offset_px + j``,
    linearly interpolated between the two neighbouring integer columns; columns
    wrap around periodically. The wrap is continuous for the FFT part of a
    generated screen but not for its subharmonic part, which steps by its
    low-order phase difference across the screen (large; see the module notes):
    keep ``offset_px + size`` below the column count during a run.

    Parameters
    ----------
    screen : ndarray, shape (rows, cols)
        Phase screen.
    offset_px : float
        Fractional column of the window's first column [pixels]; any real value.
    size : int
        Window size [pixels]; ``size <= rows`` and ``size < cols``.
    row0 : int or None
        First row of the window; ``None`` centres the window vertically,
        ``(rows - size) // 2``.

    Returns
    -------
    ndarray, shape (size, size)
        New array (same float dtype as ``screen``).
    """
    ny, nx = screen.shape
    if size > ny or size >= nx or size < 1:
        raise ValueError(
            f"window size {size} must be between 1 and the screen rows ({ny}) and less than "
            f"its columns ({nx})"
        )
    if row0 is None:
        row0 = (ny - size) // 2
    if row0 < 0 or row0 + size > ny:
        raise ValueError(f"rows {row0}..{row0 + size} lie outside the screen's {ny} rows")
    i0 = int(np.floor(offset_px))
    frac = float(offset_px) - i0
    i0 %= nx
    band = screen[row0 : row0 + size]
    if i0 + size + 1 <= nx:
        cols = band[:, i0 : i0 + size + 1]
    else:
        cols = np.concatenate((band[:, i0:], band[:, : i0 + size + 1 - nx]), axis=1)
    if frac == 0.0:
        return cols[:, :size].copy()
    left = cols[:, :size]
    return left + frac * (cols[:, 1:] - left)


def structure_function(screen: np.ndarray, separations: np.ndarray, axis: int = 1) -> np.ndarray:
    """Empirical phase structure function along one axis.

    ``D(r) = <(phi(x + r) - phi(x))^2>`` averaged over all pixel pairs at integer
    separation ``r`` along ``axis`` that lie inside the screen (no wrap-around).

    Parameters
    ----------
    screen : ndarray, shape (rows, cols)
        Phase [rad].
    separations : array_like of int
        Separations [pixels], ``0 <= r < screen.shape[axis]``.
    axis : int
        0 for separations along rows (vertical), 1 along columns.

    Returns
    -------
    ndarray of float64, same shape as ``separations``
        ``D(r)`` [rad^2].
    """
    seps = np.asarray(separations)
    if not np.issubdtype(seps.dtype, np.integer):
        if not np.all(seps == np.round(seps)):
            raise ValueError("separations must be integers (pixels)")
        seps = seps.astype(int)
    n = screen.shape[axis]
    if np.any(seps < 0) or np.any(seps >= n):
        raise ValueError(f"separations must lie in 0..{n - 1} along axis {axis}")
    a = np.ascontiguousarray(np.moveaxis(np.asarray(screen, dtype=np.float64), axis, 0))
    out = np.empty(seps.shape, dtype=np.float64)
    for k, r in np.ndenumerate(seps):
        d = (a[r:] - a[: n - r]).ravel()
        out[k] = np.dot(d, d) / d.size
    return out
