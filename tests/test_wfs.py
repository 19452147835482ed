"""Curvature sensor against the geometric-optics limit, a finer grid, and photon statistics."""

from __future__ import annotations

import numpy as np
import pytest

from curvao.atmosphere.phase_screens import make_phase_screen, phase_scale
from curvao.optics.pupil import make_annular_pupil, ring_offsets, ring_radii
from curvao.units import seeing_to_r0
from curvao.wfs.curvature import make_curvature_sensor
from curvao.wfs.fresnel import escape_taper, fresnel_grid_size, transfer_function
from curvao.wfs.photons import noisy_signal, photon_budget

D = 7.9
OBS = 1.0
NPUP = 220
DX = D / NPUP
NIF = 237
LAM = 0.7e-6
F = 60 * D
RINGS = [8, 16, 24, 32]
R_IN, R_OUT = OBS / 2, D / 2
COLLECT = 1.6


@pytest.fixture(scope="module")
def pupil() -> np.ndarray:
    return make_annular_pupil(NIF, DX, D, OBS)


def sensor(pupil, defocus, grid="auto", **kw):
    return make_curvature_sensor(
        pupil, DX, LAM, F, defocus, RINGS, R_IN, R_OUT, COLLECT, grid=grid, **kw
    )


def pupil_xy(pupil):
    c = (np.arange(NIF) - NIF // 2) * DX
    y, x = np.meshgrid(c, c, indexing="ij")
    return x[pupil], y[pupil]


# A smooth test aberration (polynomial: defocus, astigmatism, coma, trefoil-like
# terms) with analytic gradient, in units of radians for x, y in metres.
COEF = {"r2": 0.05, "xy": 0.03, "x3": 0.004, "x2y": -0.006, "y3": 0.002, "x": 0.05}


def poly_phase(x, y):
    c = COEF
    return (
        c["r2"] * (x**2 + y**2)
        + c["xy"] * x * y
        + c["x3"] * x**3
        + c["x2y"] * x**2 * y
        + c["y3"] * y**3
        + c["x"] * x
    )


def poly_gradient(x, y):
    c = COEF
    gx = 2 * c["r2"] * x + c["xy"] * y + 3 * c["x3"] * x**2 + 2 * c["x2y"] * x * y + c["x"]
    gy = 2 * c["r2"] * y + c["xy"] * x + c["x2y"] * x**2 + 3 * c["y3"] * y**2
    return gx, gy


def geometric_signal(defocus: float, scale: float) -> np.ndarray:
    """Geometric-optics signal of ``scale * poly_phase`` from boundary integrals.

    Transport of intensity: I(+-z) = P -+ (z/k) div(P grad phi), so for the
    collection zone W_k (pupil coordinates) the signal is
    s_k = -(z/k) F_k / A_k with F_k the flux of grad(phi) through the part of
    the boundary of W_k lying inside the pupil and A_k the pupil area in W_k.
    The flux through the boundary pieces inside the pupil is the Laplacian
    term plus (where W_k contains a pupil edge) the edge-slope term.
    Computed with Gauss-Legendre quadrature along arcs and radial segments,
    independently of the sensor's grids and FFTs.
    """
    z = F * (F - defocus) / defocus
    k = 2 * np.pi / LAM
    edges = ring_radii(RINGS, R_IN, R_OUT).copy()
    edges[0], edges[-1] = 0.0, COLLECT * R_OUT
    offsets = ring_offsets(RINGS)
    area = np.pi * (R_OUT**2 - R_IN**2) / sum(RINGS)
    gl_x, gl_w = np.polynomial.legendre.leggauss(64)

    def quad(a, b, fn):
        t = 0.5 * (b - a) * gl_x + 0.5 * (a + b)
        return 0.5 * (b - a) * np.sum(gl_w * fn(t))

    def grad_polar(r, th):
        x, y = r * np.cos(th), r * np.sin(th)
        gx, gy = poly_gradient(x, y)
        return scale * (gx * np.cos(th) + gy * np.sin(th)), scale * (
            -gx * np.sin(th) + gy * np.cos(th)
        )

    out = []
    for j, count in enumerate(RINGS):
        lo, hi = edges[j], edges[j + 1]
        r_a, r_b = max(lo, R_IN), min(hi, R_OUT)  # radial extent inside the pupil
        for s in range(count):
            ta = offsets[j] + 2 * np.pi * s / count
            tb = ta + 2 * np.pi / count
            flux = 0.0
            if R_IN < hi < R_OUT:  # outer arc inside the pupil
                flux += quad(ta, tb, lambda th, r=hi: grad_polar(r, th)[0] * r)
            if R_IN < lo < R_OUT:  # inner arc inside the pupil
                flux -= quad(ta, tb, lambda th, r=lo: grad_polar(r, th)[0] * r)
            flux += quad(r_a, r_b, lambda r, th=tb: grad_polar(r, th)[1])
            flux -= quad(r_a, r_b, lambda r, th=ta: grad_polar(r, th)[1])
            out.append(-(z / k) * flux / area)
    return np.array(out)


@pytest.mark.parametrize("defocus", [2.0, 3.0])
def test_geometric_optics_limit(pupil, defocus):
    """At large l the signal is the Laplacian inside and the radial slope at the edges."""
    x, y = pupil_xy(pupil)
    unit = geometric_signal(defocus, 1.0)
    scale = 0.05 / np.abs(unit).max()  # small signals: linear regime
    expected = unit * scale
    s = sensor(pupil, defocus)
    measured = s.signal(scale * poly_phase(x, y))
    err = np.linalg.norm(measured - expected) / np.linalg.norm(expected)
    # measured: 1.7 % at l = 3 m, 4.3 % at 2 m, 3.4 % at 1.5 m (pixelised edges,
    # dx/R = 0.9 %, and the edge diffraction, width sqrt(lambda z) = 0.23-0.28 m,
    # reaching the ring boundaries). The expected values carry the factor z, so
    # the two distances also check the l-dependence of the sensitivity. Closer to
    # focus the diffraction is no longer negligible (15 % at 1 m, 27 % at 0.6 m):
    # that is the physics of Eq. 1's validity condition, not a numerical error.
    assert err < 0.06, err
    # the edge rings carry the slope term: it is not a small correction
    outer = slice(sum(RINGS[:-1]), None)
    assert np.abs(expected[outer]).max() > 2 * np.abs(expected[8:48]).max()


def test_flat_wavefront_gives_zero_signal_and_conserves_energy(pupil):
    s = sensor(pupil, 0.6)
    planes = s.intensities(np.zeros(s.n_pupil))
    np.testing.assert_allclose(planes[0], planes[1], rtol=1e-5)
    # light lost outside the 1.6 R collection disc: a fraction of a percent
    collected = planes.sum(axis=-1) / s.n_pupil
    assert np.all(collected <= 1 + 1e-5) and np.all(collected > 0.99)


@pytest.fixture(scope="module")
def strong_turbulence(pupil) -> np.ndarray:
    rng = np.random.default_rng(7)
    screen = make_phase_screen((256, 512), rng, subharmonics=3)
    r0 = seeing_to_r0(1.4, LAM)  # the worst seeing of the paper's sweep
    win = screen[:NIF, :NIF] * phase_scale(r0, DX)
    return win[pupil]


@pytest.fixture(scope="module")
def high_passed_turbulence(pupil) -> np.ndarray:
    """1.4" turbulence less its 15 px running mean: a closed-loop-like residual."""
    from scipy.ndimage import uniform_filter

    rng = np.random.default_rng(7)
    screen = make_phase_screen((256, 512), rng, subharmonics=3)
    win = screen[:NIF, :NIF] * phase_scale(seeing_to_r0(1.4, LAM), DX)
    return (win - uniform_filter(win, 15))[pupil]


def relative_change(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


@pytest.mark.parametrize("defocus", [0.1, 0.2, 0.3, 0.4, 0.6, 1.0, 1.8, 3.0])
def test_automatic_grid_is_converged(pupil, strong_turbulence, high_passed_turbulence, defocus):
    """The automatic grid agrees at 1.4" seeing with a 1.5x larger grid that keeps all light.

    The reference has no escape roll-off and 1.5 times the grid the rule would pick
    without one, so both the grid and the roll-off are checked.
    """
    s = sensor(pupil, defocus)
    bare = sensor(pupil, defocus, taper=None)
    ref = sensor(pupil, defocus, grid=int(1.5 * bare.n), taper=None)
    for name, phase in [("raw", strong_turbulence), ("high-passed", high_passed_turbulence)]:
        err = relative_change(s.signal(phase), ref.signal(phase))
        print(f"l = {defocus} m, {name}: {s.n} px vs {ref.n} px untapered: {err:.1e}")
        assert err < 2e-3, (s.n, name, err)


def test_small_grid_is_not_converged_at_small_defocus(pupil, strong_turbulence):
    """The convergence check can fail: 512 px aliases at l = 0.1 m (needs ~1220 px)."""
    a = sensor(pupil, 0.1, grid=512).signal(strong_turbulence)
    b = sensor(pupil, 0.1, grid=1024).signal(strong_turbulence)
    assert relative_change(a, b) > 0.05


def test_escape_roll_off_is_what_lets_the_grid_shrink(pupil, strong_turbulence):
    """At l = 0.1 m the 640 px grid is converged only with the roll-off (960 px without)."""
    ref = sensor(pupil, 0.1, grid=1440, taper=None).signal(strong_turbulence)
    assert sensor(pupil, 0.1).n == 640
    assert sensor(pupil, 0.1, taper=None).n == 960
    tapered = sensor(pupil, 0.1, grid=640).signal(strong_turbulence)
    bare = sensor(pupil, 0.1, grid=640, taper=None).signal(strong_turbulence)
    assert relative_change(tapered, ref) < 2e-3
    assert relative_change(bare, ref) > 1e-2


def test_escape_taper_profile():
    """The transfer function keeps |H| = 1 up to d0, 1/2 halfway, 0 beyond d1."""
    n, dx, lam, z = 256, 0.03, 0.7e-6, 2.0e6
    d0, d1 = escape_taper(3.0, 5.0, 0.25)
    assert (d0, d1) == (8.0, 10.0)
    f = np.fft.fftfreq(n, d=dx)
    d = lam * z * np.hypot(f[:, None], f[None, :])
    h = transfer_function(n, dx, lam, z, (d0, d1))
    plain = transfer_function(n, dx, lam, z)
    np.testing.assert_array_equal(h[d <= d0], plain[d <= d0])
    assert np.all(h[d >= d1] == 0)
    mid = np.abs(d - 9.0) < 0.05
    expected = 0.5 * (1 + np.cos(np.pi * (d[mid] - 8) / 2))
    np.testing.assert_allclose(np.abs(h[mid]), expected, atol=1e-6)
    assert escape_taper(3.0, 5.0, None) is None
    with pytest.raises(ValueError, match="taper width"):
        escape_taper(3.0, 5.0, 0.0)


def test_grid_rule_holds_only_the_light_kept():
    """With a largest kept displacement the grid shrinks to R + R_c + d_max."""
    dx, lam, z, r, rc = 0.0359, 0.7e-6, 2.246e6, 3.95, 6.32
    full = fresnel_grid_size(dx, lam, z, r, rc)
    kept = fresnel_grid_size(dx, lam, z, r, rc, max_shift_m=1.2 * (r + rc))
    assert full >= (r + rc) / dx + lam * z / (2 * dx**2)
    assert kept >= 2.2 * (r + rc) / dx > kept - 64
    assert kept < full
    # a cap beyond the Nyquist displacement changes nothing
    assert fresnel_grid_size(dx, lam, z, r, rc, max_shift_m=1e3) == full


def test_transfer_function_propagates_a_gaussian_beam():
    """Free-space spreading of a Gaussian beam matches w(z) = w0 sqrt(1 + (z/zR)^2)."""
    n, dx, lam = 256, 0.02, 0.7e-6
    w0 = 0.3
    c = (np.arange(n) - n // 2) * dx
    y, x = np.meshgrid(c, c, indexing="ij")
    u0 = np.exp(-(x**2 + y**2) / w0**2)
    zr = np.pi * w0**2 / lam
    z = 0.8 * zr
    u = np.fft.ifft2(np.fft.fft2(u0) * transfer_function(n, dx, lam, z))
    inten = np.abs(u) ** 2
    w2 = 2 * np.sum(inten * (x**2 + y**2)) / np.sum(inten)  # |u|^2 ~ exp(-2 r^2/w^2): <r^2> = w^2/2
    assert np.sqrt(w2) == pytest.approx(w0 * np.sqrt(1 + (z / zr) ** 2), rel=1e-3)


def test_photon_budget_follows_table_one():
    area = np.pi * (R_OUT**2 - R_IN**2)
    star, sky = photon_budget(5.0, 20.0, 1e13, "m2", 0.25, area, 80, 4.0, 1000.0)
    assert star == pytest.approx(1e13 * 1e-2 * 0.25 * area / 1000)
    assert sky == pytest.approx(1e13 * 1e-8 * 0.25 * area * np.pi * 4.0 / 80 / 1000 / 2)
    star_ap, _ = photon_budget(5.0, 20.0, 1e13, "aperture", 0.25, area, 80, 4.0, 1000.0)
    assert star / star_ap == pytest.approx(area)
    with pytest.raises(ValueError, match="zero_point_per"):
        photon_budget(5.0, 20.0, 1e13, "cm2", 0.25, area, 80, 4.0, 1000.0)


def test_photon_noise_variance_matches_photon_count(pupil):
    """Var(s) = 1 / (photons in the sub-aperture over both planes), s = (a-b)/(a+b)."""
    s = sensor(pupil, 0.6)
    planes = s.intensities(np.zeros(s.n_pupil))
    star = 2.0e4  # YAO-like budget: ~250 photons per sub-aperture
    rng = np.random.default_rng(3)
    draws = np.stack([noisy_signal(planes, s.n_pupil, star, 0.0, rng) for _ in range(4000)])
    per_sub = planes.sum(axis=0) * star / 2 / s.n_pupil  # photons over both planes
    ratio = draws.var(axis=0) * per_sub
    # 4000 draws: the variance of a variance estimate is ~ 2/4000 -> 2.2 % per
    # sub-aperture; the mean over 80 sub-apertures is good to ~0.3 %
    assert np.mean(ratio) == pytest.approx(1.0, abs=0.02)
    assert np.all(np.abs(ratio - 1) < 0.12)
    assert np.abs(draws.mean(axis=0)).max() < 5 / np.sqrt(per_sub.min() * 4000)


def test_sensor_grid_size_is_the_grid_the_sensor_gets(pupil):
    """The configuration-only grid (used to plan FFTs ahead) equals the sensor's grid."""
    from curvao.wfs.fresnel import sensor_grid_size

    for defocus in (0.1, 0.25, 0.6, 2.0):
        n = sensor_grid_size(DX, LAM, F, defocus, R_OUT, COLLECT, minimum=NIF)
        assert n == sensor(pupil, defocus).n
    assert sensor_grid_size(DX, LAM, F, 0.6, R_OUT, COLLECT, grid=420, minimum=NIF) == 420
    with pytest.raises(ValueError, match="collection disc"):
        sensor_grid_size(DX, LAM, F, 0.6, R_OUT, COLLECT, grid=300, minimum=NIF)
