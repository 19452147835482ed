"""Compiled (Numba) inner loops of the sensor and the loop, on the CPU.

Each kernel fuses what NumPy would do in several passes with temporaries:

* :func:`pupil_field_sincos`: ``exp(i phi)`` on the pupil pixels, written into the
  Fresnel grid, with a vectorisable single-precision sine/cosine (:func:`sincos` and
  :func:`pupil_field` are its two halves);
* :func:`strehl_sums`: ``sum cos(r phi)`` and ``sum sin(r phi)`` (the on-axis Strehl);
* :func:`pupil_window`: the turbulent phase on the pupil pixels of the moving
  screen window, interpolated, scaled and piston-free;
* :func:`mean_variance`, :func:`residual_moments`: the loop's residual phase and its
  spatial moments, mean removed before squaring;
* :func:`split_planes`: the spectra of both defocused planes from one transfer function
  (:func:`split_planes_folded`: from half its rows);
* :func:`collect_runs`: ``|U|^2`` summed over the sub-apertures of both planes, from
  runs of consecutive pixels of one sub-aperture along the grid rows.

The sine/cosine reduces the argument by a three-part ``pi / 2`` (Cody and Waite)
and evaluates minimax polynomials on ``[-pi/4, pi/4]`` (the single-precision
coefficients of the Cephes library); the error is below 2e-7 for
``|phi| <= SINCOS_LIMIT`` (``tests/test_kernels.py``). Beyond, the callers use
NumPy's functions (a diverged loop's phases reach 1e7 rad).

Compiled on first use and cached next to the module (``cache=True``).
"""

from __future__ import annotations

import itertools

import numba
import numpy as np

SINCOS_LIMIT = 2.0e4
"""Largest ``|phi|`` [rad] the compiled sine/cosine is used for."""

_BLOCK = 256
"""Elements per float32 partial sum: short enough for float32 accuracy (~1e-6 relative),
long enough to vectorise. Partial sums are added in float64."""

_TWO_OVER_PI = np.float32(2.0 / np.pi)
_PIO2_1 = np.float32(1.5703125)
_PIO2_2 = np.float32(4.837512969970703125e-4)
_PIO2_3 = np.float32(7.549789948768648e-8)
_S1, _S2, _S3 = (
    np.float32(-1.6666654611e-1),
    np.float32(8.3321608736e-3),
    np.float32(-1.9515295891e-4),
)
_C1, _C2, _C3 = (
    np.float32(4.166664568298827e-2),
    np.float32(-1.388731625493765e-3),
    np.float32(2.443315711809948e-5),
)
_HALF = np.float32(0.5)
_ONE = np.float32(1.0)


@numba.njit(inline="always", fastmath=False)
def _sincos(x):
    j = np.rint(x * _TWO_OVER_PI)
    r = ((x - j * _PIO2_1) - j * _PIO2_2) - j * _PIO2_3
    r2 = r * r
    s = r + r * r2 * (_S1 + r2 * (_S2 + r2 * _S3))
    c = _ONE - _HALF * r2 + r2 * r2 * (_C1 + r2 * (_C2 + r2 * _C3))
    q = np.int32(j)
    swap = (q & 1) != 0
    sn = c if swap else s
    cs = s if swap else c
    sn = -sn if (q & 2) != 0 else sn
    cs = -cs if ((q + 1) & 2) != 0 else cs
    return sn, cs


@numba.njit(cache=True, fastmath=True)
def max_abs(x):
    """``max |x|`` of a float32 vector (finite values: compiled with fastmath, so NaN
    handling is unspecified)."""
    m = np.float32(0.0)
    for k in range(x.size):
        a = abs(x[k])
        m = a if a > m else m
    return m


@numba.njit(cache=True)
def sincos(x, sin_out, cos_out):
    """Sine and cosine of a float32 vector (``|x| <= SINCOS_LIMIT``)."""
    for k in range(x.size):
        sin_out[k], cos_out[k] = _sincos(x[k])


@numba.njit(cache=True)
def pupil_field(sin, cos, rows, starts, stops, first, field):
    """Write ``cos + i sin`` into the pupil pixels of the grid, row run by row run.

    Parameters
    ----------
    sin, cos : float32 (n_pupil,)
        On the pupil pixels in row-major order.
    rows, starts, stops, first : int64 (n_run,)
        Run ``k`` covers pixel columns ``starts[k]:stops[k]`` of grid row ``rows[k]``;
        its first pixel is element ``first[k]`` of ``sin`` and ``cos``.
    field : float32 (n, 2 n)
        The complex64 grid viewed as interleaved real/imaginary float32.
    """
    # contiguous slices and counted loops: 4x faster than indexing the row directly
    for k in range(rows.size):
        seg = field[rows[k], 2 * starts[k] : 2 * stops[k]]
        n = stops[k] - starts[k]
        s = sin[first[k] : first[k] + n]
        c = cos[first[k] : first[k] + n]
        for j in range(n):
            seg[2 * j] = c[j]
            seg[2 * j + 1] = s[j]


@numba.njit(cache=True)
def pupil_field_sincos(phase, rows, starts, stops, first, field):
    """:func:`pupil_field` of ``exp(i phase)``, the sine/cosine computed on the way
    (``|phase| <= SINCOS_LIMIT``); runs as :func:`pupil_field`.

    One pass instead of :func:`sincos` then :func:`pupil_field` (41 against 31 + 11 us
    with the grid in cache, 55 against 67 us without, at the paper's size).
    """
    for k in range(rows.size):
        seg = field[rows[k], 2 * starts[k] : 2 * stops[k]]
        p = phase[first[k] : first[k] + stops[k] - starts[k]]
        for j in range(p.size):
            sn, cs = _sincos(p[j])
            seg[2 * j] = cs
            seg[2 * j + 1] = sn


@numba.njit(cache=True, fastmath=True)
def strehl_sums(phase, ratio):
    """``(sum cos(ratio phase), sum sin(ratio phase))`` (``|ratio phase| <= SINCOS_LIMIT``).

    Float32 partial sums over blocks of ``_BLOCK`` pixels, added in float64: twice as
    fast as float64 throughout (24 against 54 us at the paper's size), within 1e-9 of it.
    """
    c_acc = 0.0
    s_acc = 0.0
    r = np.float32(ratio)
    for b0 in range(0, phase.size, _BLOCK):
        seg = phase[b0 : min(b0 + _BLOCK, phase.size)]
        c_blk = np.float32(0.0)
        s_blk = np.float32(0.0)
        for k in range(seg.size):
            sn, cs = _sincos(seg[k] * r)
            c_blk += cs
            s_blk += sn
        c_acc += c_blk
        s_acc += s_blk
    return c_acc, s_acc


@numba.njit(cache=True, fastmath=True)
def collect_runs(planes, rows, starts, stops, labels, out):
    """Sub-aperture sums of ``|U|^2`` for both planes.

    Parameters
    ----------
    planes : float32 (2, n, 2 n)
        The two complex64 planes viewed as interleaved real/imaginary float32.
    rows, starts, stops, labels : int64 (n_run,)
        Run ``k`` covers pixel columns ``starts[k]:stops[k]`` of grid row ``rows[k]``
        and belongs to sub-aperture ``labels[k]``.
    out : float64 (2, n_sub)
        Overwritten with the sums.
    """
    # Both planes in one pass over the runs (3708 runs of 26 px on average at the paper's
    # size: the per-run overhead counts), each run a contiguous slice and a counted loop,
    # which vectorise: 77 us against 138 us plane by plane.
    out[:] = 0.0
    p0 = planes[0]
    p1 = planes[1]
    for k in range(rows.size):
        a = p0[rows[k], 2 * starts[k] : 2 * stops[k]]  # real, imag interleaved
        b = p1[rows[k], 2 * starts[k] : 2 * stops[k]]
        acc0 = np.float32(0.0)
        acc1 = np.float32(0.0)
        for j in range(a.size):
            acc0 += a[j] * a[j]
            acc1 += b[j] * b[j]
        out[0, labels[k]] += acc0
        out[1, labels[k]] += acc1


@numba.njit(cache=True, fastmath=True)
def _mean_block_sums(x):
    total = 0.0
    for b0 in range(0, x.size, _BLOCK):
        seg = x[b0 : min(b0 + _BLOCK, x.size)]
        acc = np.float32(0.0)
        for k in range(seg.size):
            acc += seg[k]
        total += acc
    return total / x.size


@numba.njit(cache=True, fastmath=True)
def _centred_square_sums(x, mean):
    total = 0.0
    mu = np.float32(mean)
    for b0 in range(0, x.size, _BLOCK):
        seg = x[b0 : min(b0 + _BLOCK, x.size)]
        acc = np.float32(0.0)
        for k in range(seg.size):
            d = seg[k] - mu
            acc += d * d
        total += acc
    return total


@numba.njit(cache=True)
def mean_variance(x):
    """``(mean, variance)`` of a float32 vector: two passes (mean removed before squaring)."""
    mean = _mean_block_sums(x)
    return mean, _centred_square_sums(x, mean) / x.size


@numba.njit(cache=True)
def _add(a, b, out):
    for k in range(out.size):
        out[k] = a[k] + b[k]


@numba.njit(cache=True)
def residual_moments(turbulence, mirror, residual):
    """``residual = turbulence + mirror`` (float32) and the moments the loop records.

    Returns
    -------
    mirror_variance, residual_mean, residual_variance : float
        Spatial moments (two passes each, as :func:`mean_variance`).
    """
    _add(turbulence, mirror, residual)
    m_var = mean_variance(mirror)[1]
    r_mean, r_var = mean_variance(residual)
    return m_var, r_mean, r_var


@numba.njit(inline="always")
def _split_run(h, h0, p, q, p0, count):
    """``q = p conj(h)``, then ``p = p h``, for ``count`` interleaved complex values from
    float32 offset ``h0`` of ``h`` and ``p0`` of ``p`` and ``q``."""
    for k in range(count):
        a = p0 + 2 * k
        b = h0 + 2 * k
        ar = p[a]
        ai = p[a + 1]
        hr = h[b]
        hi = h[b + 1]
        rr = ar * hr
        ii = ai * hi
        ri = ar * hi
        ir = ai * hr
        p[a] = rr - ii
        p[a + 1] = ri + ir
        q[a] = rr + ii
        q[a + 1] = ir - ri


@numba.njit(cache=True)
def split_planes(transfer, planes):
    """Both defocused spectra from the one in ``planes[0]``, in place:
    ``planes[1] = S conj(H)``, then ``planes[0] = S H``.

    One pass over the spectrum and one transfer function, where two NumPy products
    read the spectrum twice and need ``H`` and ``conj(H)`` (2.6 MB at 400 px).

    Parameters
    ----------
    transfer : float32 (n, 2 n)
        ``H`` as a complex64 grid viewed as interleaved real/imaginary float32.
    planes : float32 (2, n, 2 n)
        The two complex64 planes, likewise; ``planes[0]`` holds the spectrum ``S``.
    """
    h = transfer.ravel()
    _split_run(h, 0, planes[0].ravel(), planes[1].ravel(), 0, h.size // 2)


def fold_transfer(transfer: np.ndarray) -> np.ndarray | None:
    """The rows ``H[:n//2+1]`` of a transfer function that depends on ``|f|`` only, or
    None if the other rows are not exactly their mirror images.

    In FFT order frequency ``n - i`` is exactly ``-f_i``, so ``H(f_x^2 + f_y^2)`` has the
    same bits in rows ``i`` and ``n - i``, and the first ``n // 2 + 1`` rows hold all of it:
    about half the bytes for :func:`split_planes_folded` to read and keep in cache
    (0.6 instead of 1.2 MB at 384 px). (The quadrant would hold it too, but reading its
    rows backwards for the negative ``f_x`` does not vectorise: 2.2-2.8x slower.)

    Parameters
    ----------
    transfer : complex64 (n, n)

    Returns
    -------
    complex64 (n // 2 + 1, n), C-contiguous, or None
    """
    n = transfer.shape[0]
    if transfer.ndim != 2 or transfer.shape[1] != n or transfer.dtype != np.complex64:
        return None
    folded = np.ascontiguousarray(transfer[: n // 2 + 1])
    if not np.array_equal(folded[np.minimum(np.arange(n), n - np.arange(n))], transfer):
        return None
    return folded


@numba.njit(cache=True)
def split_planes_folded(folded, planes):
    """:func:`split_planes` with ``H`` given by its first ``n // 2 + 1`` rows
    (:func:`fold_transfer`): the same products, bit for bit, reading half the transfer
    function (as fast per call as :func:`split_planes` on one idle core: 0.25 against
    0.27 ms at 384 px).

    Parameters
    ----------
    folded : float32 (n // 2 + 1, 2 n)
        The rows as complex64 viewed as interleaved real/imaginary float32.
    planes : float32 (2, n, 2 n)
        As :func:`split_planes`.
    """
    n = planes.shape[1]
    half = n // 2
    width = 2 * n
    h = folded.ravel()
    p = planes[0].ravel()
    q = planes[1].ravel()
    for i in range(n):
        _split_run(h, (i if i <= half else n - i) * width, p, q, i * width, n)


@numba.njit(cache=True)
def pupil_window(screen, row0, col0, frac, rows, starts, stops, scale, out):
    """Piston-free phase on the pupil pixels of a screen window moved by the wind.

    The window's pixel ``(r, c)`` is the screen at row ``row0 + r`` and fractional
    column ``col0 + frac + c`` (linear interpolation, columns wrapping around), as
    :func:`curvao.atmosphere.phase_screens.screen_window`; times ``scale``; minus the mean over the
    pupil.

    Parameters
    ----------
    screen : float32 (rows, cols)
    row0, col0 : int
        First window row; integer part of the first window column (``0 <= col0 < cols``).
    frac : float
        Fractional part of the column offset, ``[0, 1)``.
    rows, starts, stops : int64 (n_run,)
        Pupil runs in window pixel coordinates (rows, column bounds), row-major.
    scale : float
        Phase scale (r0 and wavelength) [rad per screen unit].
    out : float32 (n_pupil,)
    """
    _window_values(screen, row0, col0, frac, rows, starts, stops, scale, out)
    _subtract(out, np.float32(_mean_block_sums(out)))


@numba.njit(cache=True)
def _window_values(screen, row0, col0, frac, rows, starts, stops, scale, out):
    nx = screen.shape[1]
    f = np.float32(frac)
    g = np.float32(scale)
    k = 0
    for q in range(rows.size):
        line = screen[row0 + rows[q]]
        a0 = col0 + starts[q]
        n = stops[q] - starts[q]
        seg = out[k : k + n]
        if a0 + n + 1 <= nx:
            left = line[a0 : a0 + n]
            right = line[a0 + 1 : a0 + n + 1]
            for c in range(n):
                seg[c] = (left[c] + f * (right[c] - left[c])) * g
        else:
            for c in range(n):
                lv = line[(a0 + c) % nx]
                seg[c] = (lv + f * (line[(a0 + c + 1) % nx] - lv)) * g
        k += n


@numba.njit(cache=True)
def _subtract(x, value):
    for k in range(x.size):
        x[k] -= value


def label_runs(labels: np.ndarray) -> tuple[np.ndarray, ...]:
    """Runs of equal non-negative labels along the rows of a 2-D label map.

    Returns
    -------
    rows, starts, stops, labels : ndarray of int64
        Pixel-column bounds: run ``k`` is ``labels[rows[k], starts[k]:stops[k]]``.
    """
    n_rows, n_cols = labels.shape
    padded = np.full((n_rows, n_cols + 2), -1, dtype=np.int64)
    padded[:, 1:-1] = labels
    change = padded[:, 1:] != padded[:, :-1]  # boundary before column c (c = 0..n_cols)
    rows, cols = np.nonzero(change)
    out_r, out_s, out_e, out_l = [], [], [], []
    for r in np.unique(rows):
        edges = cols[rows == r]
        for a, b in itertools.pairwise(edges):
            lab = labels[r, a]
            if lab >= 0:
                out_r.append(r)
                out_s.append(a)
                out_e.append(b)
                out_l.append(lab)
    return tuple(np.asarray(v, dtype=np.int64) for v in (out_r, out_s, out_e, out_l))
