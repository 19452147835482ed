"""Tests of curvao.optics.focal_plane against analytic diffraction results and independent
computations.

Measured when these tests were written (2-core machine):
* Airy theta50 (unobstructed 220-px pupil, oversampling 2, Fourier EE): +4.5e-4 relative to
  the analytic value for the nominal D; this is the pupil pixelisation (pixel-count area
  -9.0e-4 low, theta50 ~ area^(-1/2)): against the Airy value of the equal-area disc the
  residual is < 1e-5. The pixel-square EE method is +10.6 % off at oversampling 2 and +2.2 % at
  oversampling 4 (why "fourier" is the default).
* Annular 220-px pupil vs kolmogorov_theta50(r0 = inf): +2.4e-4.
* Kolmogorov long exposure, 48-px pupil, D/r0 = 8, 1000 exact-covariance screens:
  simulated / semi-analytic theta50 = 0.999, 0.994, 1.010 for seeds 0, 1, 2.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.fft
from scipy.integrate import quad
from scipy.optimize import brentq
from scipy.special import j0, j1

from curvao.optics import focal_plane, seeing_limited
from curvao.optics.pupil import crop, make_annular_pupil

WAVELENGTH = 1.65e-6  # imaging wavelength of Table 1 [m]
D = 7.9  # telescope diameter [m]
OBS = 1.0  # central obstruction [m]


def airy_theta50(wavelength: float, diameter: float) -> float:
    """Analytic theta50 diameter [rad] of a clear circular pupil from EE = 1 - J0^2 - J1^2."""
    v50 = brentq(lambda v: 1.0 - j0(v) ** 2 - j1(v) ** 2 - 0.5, 0.5, 3.0, xtol=1e-14)
    return 2.0 * v50 * wavelength / (np.pi * diameter)


def kolmogorov_screens(pupil: np.ndarray, r0_px: float, count: int, rng) -> np.ndarray:
    """Exact Kolmogorov phases on the pupil pixels from the structure function (no FFT).

    The piston-removed covariance ``-J D J / 2`` (``D_ij = 6.88 (r_ij / r0)^(5/3)``, ``J`` the
    centring matrix) plus an arbitrary piston variance is positive definite; its Cholesky
    factor colours white noise. Tip-tilt and all other modes have their exact statistics,
    independently of curvao.atmosphere.phase_screens.
    """
    yy, xx = np.nonzero(pupil)
    sep = np.hypot(yy[:, None] - yy[None, :], xx[:, None] - xx[None, :])
    dsf = 6.88 * (sep / r0_px) ** (5.0 / 3.0)
    cov = -0.5 * (dsf - dsf.mean(0)[None, :] - dsf.mean(1)[:, None] + dsf.mean()) + 1.0
    chol = np.linalg.cholesky(cov)
    phases = np.zeros((count, *pupil.shape))
    phases[:, yy, xx] = (chol @ rng.standard_normal((yy.size, count))).T
    return phases


@pytest.fixture(scope="module")
def pupil220():
    n = 220
    return make_annular_pupil(n, D / n, D, OBS), D / n


def test_fft_size_and_pixel_scale():
    assert focal_plane.fft_size(220, 2.0) == 440
    assert focal_plane.fft_size(101, 2.0) == 202
    assert focal_plane.fft_size(101, 1.5) == 152  # ceil(151.5) = 152, already even
    assert focal_plane.fft_size(100, 1.51) == 152  # ceil(151) = 151 -> 152
    # Nyquist: an image pixel is half of lambda / D when the grid spans D
    assert focal_plane.image_pixel_scale(1e-6, 0.01, 200) == pytest.approx(
        0.5 * 1e-6 / (100 * 0.01)
    )
    with pytest.raises(ValueError):
        focal_plane.fft_size(64, 0.5)


@pytest.mark.parametrize("n", [64, 220])
def test_airy_theta50(n):
    dx = D / n
    pupil = make_annular_pupil(n, dx, D, 0.0)
    img = focal_plane.psf(np.zeros((n, n)), pupil, oversampling=2.0)
    scale = focal_plane.image_pixel_scale(WAVELENGTH, dx, img.shape[0])
    t50 = focal_plane.theta50(img, scale)
    # pixelisation: the pixel-count area differs from pi D^2 / 4; theta50 scales as area^-1/2
    d_equal_area = np.sqrt(4.0 * pupil.sum() / np.pi) * dx
    area_error = pupil.sum() / (np.pi * n**2 / 4) - 1.0
    assert abs(t50 / airy_theta50(WAVELENGTH, D) - 1.0) < 0.6 * abs(area_error) + 1e-5
    assert t50 / airy_theta50(WAVELENGTH, d_equal_area) == pytest.approx(1.0, abs=3e-5)


def test_airy_pixel_method_converges_with_sampling():
    n = 64
    pupil = make_annular_pupil(n, D / n, D, 0.0)
    ref = airy_theta50(WAVELENGTH, D)
    errors = []
    for oversampling in (2.0, 4.0, 8.0):
        img = focal_plane.psf(np.zeros((n, n)), pupil, oversampling)
        scale = focal_plane.image_pixel_scale(WAVELENGTH, D / n, img.shape[0])
        errors.append(abs(focal_plane.theta50(img, scale, method="pixel") / ref - 1.0))
    # piecewise-constant pixels blur the core: error ~ (pixel / theta50)^2
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 0.01
    assert errors[0] / errors[1] == pytest.approx(4.0, rel=0.25)


def test_annular_diffraction_theta50(pupil220):
    pupil, dx = pupil220
    img = focal_plane.psf(np.zeros(pupil.shape), pupil)
    t50 = focal_plane.theta50(img, focal_plane.image_pixel_scale(WAVELENGTH, dx, img.shape[0]))
    ref = seeing_limited.kolmogorov_theta50(WAVELENGTH, np.inf, D, OBS)
    assert t50 / ref == pytest.approx(1.0, abs=1e-3)
    # the obstruction moves light into the rings: theta50 larger than the clear pupil's
    assert ref > 1.01 * airy_theta50(WAVELENGTH, D)


def test_semi_analytic_reduces_to_airy():
    theta = np.linspace(0.02, 6.0, 40) * WAVELENGTH / D
    v = np.pi * D * theta / WAVELENGTH
    ee = seeing_limited.kolmogorov_encircled_energy(theta, WAVELENGTH, np.inf, D, 0.0)
    np.testing.assert_allclose(ee, 1.0 - j0(v) ** 2 - j1(v) ** 2, atol=1e-9)
    assert seeing_limited.kolmogorov_theta50(WAVELENGTH, np.inf, D, 0.0) == pytest.approx(
        airy_theta50(WAVELENGTH, D), rel=1e-9
    )


def test_semi_analytic_quadrature_against_adaptive_quad():
    r0 = 0.3  # D / r0 = 26, about the paper's worst seeing at 1.65 um
    theta = np.array([0.3, 1.0, 3.0]) * WAVELENGTH / r0

    def otf(f):
        tel = seeing_limited.annular_pupil_otf(np.array([WAVELENGTH * f]), D, OBS)[0]
        return tel * np.exp(-3.44 * (WAVELENGTH * f / r0) ** (5 / 3))

    f_max = 5 * r0 / WAVELENGTH
    ref = [
        2 * np.pi * t * quad(lambda f, t=t: otf(f) * j1(2 * np.pi * f * t), 0, f_max, limit=500)[0]
        for t in theta
    ]
    got = seeing_limited.kolmogorov_encircled_energy(theta, WAVELENGTH, r0, D, OBS)
    np.testing.assert_allclose(got, ref, atol=1e-7)


def test_semi_analytic_seeing_fwhm():
    """For D >> r0 the long-exposure FWHM is 0.976 lambda / r0 (the units.py seeing convention)."""
    r0 = D / 500
    scale = WAVELENGTH / r0
    h = 1e-4 * scale

    def profile(t):  # PSF(theta) = EE'(theta) / (2 pi theta), up to a constant
        ee = seeing_limited.kolmogorov_encircled_energy(
            np.array([t - h, t + h]), WAVELENGTH, r0, D, OBS
        )
        return (ee[1] - ee[0]) / (2 * h) / (2 * np.pi * t)

    peak = seeing_limited.kolmogorov_encircled_energy(np.array(h), WAVELENGTH, r0, D, OBS) / (
        np.pi * h**2
    )
    half = brentq(lambda t: profile(t) - 0.5 * peak, 0.2 * scale, 0.8 * scale, xtol=1e-6 * scale)
    assert 2 * half / scale == pytest.approx(0.976, rel=0.01)


def test_annular_otf_against_numerical_autocorrelation():
    n = 400
    dx = D / 380  # D spans 380 px
    pupil = make_annular_pupil(n, dx, D, OBS).astype(float)
    big = np.zeros((2 * n, 2 * n))
    big[:n, :n] = pupil
    spec = scipy.fft.fft2(big)
    auto = scipy.fft.ifft2(np.abs(spec) ** 2).real / pupil.sum()
    lags = np.array([0, 20, 60, 120, 200, 300, 370, 385])
    got = seeing_limited.annular_pupil_otf(lags * dx, D, OBS)
    np.testing.assert_allclose(auto[0, lags], got, atol=6e-3)
    assert seeing_limited.annular_pupil_otf(np.array([0.0]), D, OBS)[0] == pytest.approx(1.0)
    assert seeing_limited.annular_pupil_otf(np.array([D, 1.2 * D]), D, OBS) == pytest.approx(
        [0.0, 0.0]
    )


def test_flat_phase_peak_is_strehl_one(pupil220):
    pupil, _ = pupil220
    img = focal_plane.psf(np.zeros(pupil.shape), pupil)
    n_fft = img.shape[0]
    c = n_fft // 2
    assert np.unravel_index(np.argmax(img), img.shape) == (c, c)
    assert img[c, c] == pytest.approx(pupil.sum() ** 2 / (n_fft**2 * pupil.sum()), rel=1e-5)
    # a grey (apodised) pupil: peak = (sum P)^2 / (n_fft^2 sum P^2)
    r = np.hypot(*np.meshgrid(np.arange(64) - 32, np.arange(64) - 32, indexing="ij"))
    grey = np.clip(1.0 - r / 32, 0, None)
    g = focal_plane.psf(np.zeros((64, 64)), grey)
    assert g[64, 64] == pytest.approx(grey.sum() ** 2 / (128**2 * (grey**2).sum()), rel=1e-5)


def test_tilt_moves_psf_by_expected_pixels(pupil220):
    pupil, dx = pupil220
    n = pupil.shape[0]
    n_fft = focal_plane.fft_size(n, 2.0)
    shift = (3, -5)  # image pixels (rows, columns)
    y, x = np.meshgrid(np.arange(n) * dx, np.arange(n) * dx, indexing="ij")
    scale = focal_plane.image_pixel_scale(WAVELENGTH, dx, n_fft)
    # a wavefront tilt of (ty, tx) rad is phi = 2 pi (ty y + tx x) / lambda
    phase = 2 * np.pi * (shift[0] * scale * y + shift[1] * scale * x) / WAVELENGTH
    flat = focal_plane.psf(np.zeros((n, n)), pupil)
    tilted = focal_plane.psf(phase, pupil)
    c = n_fft // 2
    assert np.unravel_index(np.argmax(tilted), tilted.shape) == (c + shift[0], c + shift[1])
    np.testing.assert_allclose(tilted, np.roll(flat, shift, axis=(0, 1)), atol=1e-6 * flat.max())


def test_parseval_and_batch(pupil220):
    pupil, _ = pupil220
    rng = np.random.default_rng(3)
    phases = rng.normal(scale=3.0, size=(3, *pupil.shape))
    imgs = focal_plane.psf(phases, pupil)
    np.testing.assert_allclose(imgs.sum(axis=(-2, -1)), 1.0, atol=1e-5)
    np.testing.assert_allclose(imgs[1], focal_plane.psf(phases[1], pupil), rtol=1e-6, atol=1e-12)
    cropped = focal_plane.psf(phases, pupil, n_image=101)
    assert cropped.shape == (3, 101, 101)
    np.testing.assert_array_equal(cropped, crop(imgs, 101))


def test_long_exposure_matches_mean_psf_for_arrays_and_iterables():
    n = 48
    pupil = make_annular_pupil(n, D / n, D, OBS)
    rng = np.random.default_rng(4)
    phases = rng.normal(size=(7, n, n))
    mean = focal_plane.psf(phases, pupil).mean(axis=0)
    np.testing.assert_allclose(
        focal_plane.long_exposure_image(phases, pupil, batch=3), mean, atol=1e-9
    )
    gen = (p for p in phases)
    np.testing.assert_allclose(
        focal_plane.long_exposure_image(gen, pupil, batch=2), mean, atol=1e-9
    )
    with pytest.raises(ValueError):
        focal_plane.long_exposure_image(iter([]), pupil)


@pytest.mark.parametrize("method", ["fourier", "pixel"])
def test_encircled_energy_monotone_to_one(pupil220, method):
    pupil, dx = pupil220
    n = pupil.shape[0]
    rng = np.random.default_rng(5)
    # a smooth random phase (Fourier modes up to 10 cycles per pupil, ~1.5 rad rms per mode)
    k = np.fft.fftfreq(n) * n
    keep = np.hypot(k[:, None], k[None, :]) <= 10
    modes = rng.normal(size=(n, n)) + 1j * rng.normal(size=(n, n))
    phase = np.fft.ifft2(np.where(keep, modes, 0)).real * n * 1.5
    img = focal_plane.psf(phase, pupil)
    scale = focal_plane.image_pixel_scale(WAVELENGTH, dx, img.shape[0])
    half = img.shape[0] // 2
    radii = np.linspace(0.0, half, 80) * scale
    ee = focal_plane.encircled_energy(img, scale, radii, method=method)
    assert ee[0] == 0.0
    assert np.all(np.diff(ee) >= -1e-9)
    assert 0.995 < ee[-1] <= 1.0 + 1e-9  # only the corners beyond the inscribed circle remain
    if method == "pixel":  # beyond the corners every pixel is wholly inside
        corner = np.hypot(half + 0.5, half + 0.5) * scale
        assert focal_plane.encircled_energy(img, scale, np.array([corner]), method="pixel")[0] == (
            pytest.approx(1.0, abs=1e-12)
        )


def test_pixel_method_exact_for_uniform_image():
    # a uniform image: EE is the disc area over the image area whatever the pixel grid
    img = np.ones((64, 64))
    radii = np.array([0.3, 1.0, 2.7, 10.25, 31.0])
    ee = focal_plane.encircled_energy(img, 1.0, radii, method="pixel")
    np.testing.assert_allclose(ee, np.pi * radii**2 / img.size, rtol=1e-12)


def test_methods_agree_on_a_well_sampled_image():
    n = 48
    pupil = make_annular_pupil(n, D / n, D, OBS)
    rng = np.random.default_rng(6)
    img = focal_plane.long_exposure_image(kolmogorov_screens(pupil, n / 12, 100, rng), pupil, 4.0)
    scale = focal_plane.image_pixel_scale(WAVELENGTH, D / n, img.shape[0])
    t_f = focal_plane.theta50(img, scale, method="fourier")
    t_p = focal_plane.theta50(img, scale, method="pixel")
    assert t_p / t_f == pytest.approx(1.0, abs=5e-3)


def test_kolmogorov_long_exposure_theta50():
    """Mean PSF over independent Kolmogorov phases vs the semi-analytic OTF theta50."""
    n, d_over_r0, count = 48, 8.0, 1000
    dx = D / n
    r0_px = n / d_over_r0
    pupil = make_annular_pupil(n, dx, D, OBS)
    phases = kolmogorov_screens(pupil, r0_px, count, np.random.default_rng(0))
    img = focal_plane.long_exposure_image(phases, pupil)
    t50 = focal_plane.theta50(img, focal_plane.image_pixel_scale(WAVELENGTH, dx, img.shape[0]))
    ref = seeing_limited.kolmogorov_theta50(WAVELENGTH, r0_px * dx, D, OBS)
    # statistical scatter of 1000 screens is about 1 % (seeds 0, 1, 2: 0.999, 0.994, 1.010)
    assert t50 / ref == pytest.approx(1.0, abs=0.04)
    # and turbulence matters: the long exposure is far wider than the diffraction limit
    assert t50 > 4 * seeing_limited.kolmogorov_theta50(WAVELENGTH, np.inf, D, OBS)
