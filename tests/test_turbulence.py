"""Tests of curvao.atmosphere.phase_screens: phase-screen statistics, scaling, translation, loading.

Reference: the Kolmogorov phase structure function D(r) = 6.88 (r / r0)^(5/3) and the
von Karman one in closed form, D(r) = 2 sigma^2 [1 - 2^(1/6) / Gamma(5/6) x^(5/6)
K_(5/6)(x)], x = 2 pi r / L0, sigma^2 = 0.0863 (L0 / r0)^(5/3) (both independent of
the module's code).

Tolerances come from the measured screen-to-screen scatter. The structure function of
one Kolmogorov screen scatters a lot at large separations, because the few
lowest-frequency components (the tilt over the whole screen) carry much of it: on a
512 x 512 screen, averaging both axes, the standard deviation of D / theory is 0.15
at 2 px, 0.38 at 30 px and 0.76 at 220 px. With 600 screens the standard error of
the mean is 0.006 / 0.015 / 0.031, and the exact ensemble mean of the method is
2.2 % / 0.5 % / 3.6 % low there (Nyquist cut at 2 px, finite period at 220 px).
The tolerances 5 % (r <= 10 px), 10 % (30-60 px) and 15 % (110-220 px) are thus
>= 3.5 standard errors beyond the expected bias; three seeds tried gave ratios
0.94-1.02 at 220 px.
"""

from __future__ import annotations

from math import gamma, pi

import numpy as np
import pytest
from scipy import integrate, special

from curvao import units
from curvao.atmosphere.phase_screens import (
    _tilt_content_cell,
    _tilt_content_centre,
    make_phase_screen,
    phase_scale,
    screen_window,
    shift_per_frame,
    structure_function,
)
from curvao.atmosphere.screen_files import load_screen

KOLMOGOROV_D = 6.88  # D(r) = 6.88 (r / r0)^(5/3)

SEPS = np.array([2, 5, 10, 30, 60, 110, 160, 220])
TOLS = np.array([0.05, 0.05, 0.05, 0.10, 0.10, 0.15, 0.15, 0.15])


def kolmogorov(r, r0=1.0):
    return KOLMOGOROV_D * (np.asarray(r, dtype=float) / r0) ** (5.0 / 3.0)


def von_karman(r, outer_scale, r0=1.0):
    """Closed-form von Karman phase structure function [rad^2]."""
    x = 2 * pi * np.asarray(r, dtype=float) / outer_scale
    sigma2 = 0.0863 * (outer_scale / r0) ** (5.0 / 3.0)
    nu = 5.0 / 6.0
    return 2 * sigma2 * (1 - 2 ** (1 - nu) / gamma(nu) * x**nu * special.kv(nu, x))


def mean_structure_ratio(
    shape, n_screens, seed, subharmonics=3, seps=SEPS, axes=(0, 1), outer_scale_px=None
):
    """Mean over screens (and axes) of the measured D(r), and its standard error."""
    rng = np.random.default_rng(seed)
    d = np.empty((n_screens, len(seps)))
    for k in range(n_screens):
        s = make_phase_screen(shape, rng, subharmonics=subharmonics, outer_scale_px=outer_scale_px)
        d[k] = np.mean([structure_function(s, seps, axis=a) for a in axes], axis=0)
    return d.mean(axis=0), d.std(axis=0, ddof=1) / np.sqrt(n_screens)


@pytest.fixture(scope="module")
def kolmogorov_512():
    """D / theory from 600 screens of 512 x 512 with the default 3 subharmonic levels."""
    mean, sem = mean_structure_ratio((512, 512), 600, seed=1)
    return mean / kolmogorov(SEPS), sem / kolmogorov(SEPS)


def test_reference_von_karman_tends_to_kolmogorov():
    # Check of the test's own reference. For x << 1, 1 - 2^(1-nu)/Gamma(nu) x^nu K_nu(x)
    # -> Gamma(1-nu)/Gamma(1+nu) (x/2)^(2 nu), so D -> 2 sigma^2 Gamma(1/6)/Gamma(11/6)
    # (pi r / L0)^(5/3), which must be 6.88 r^(5/3).
    assert 2 * 0.0863 * gamma(1 / 6) / gamma(11 / 6) * pi ** (5 / 3) == pytest.approx(
        KOLMOGOROV_D, rel=1e-3
    )
    # Numerically: at r / L0 = 1e-6 the outer-scale correction is ~1.5 % (-(r/L0)^(1/3)).
    assert von_karman(1.0, 1e6) / kolmogorov(1.0) == pytest.approx(0.985, abs=0.005)


def test_kolmogorov_structure_function(kolmogorov_512):
    ratio, sem = kolmogorov_512
    print("D/theory", dict(zip(SEPS.tolist(), np.round(ratio, 3).tolist(), strict=True)))
    print("sem     ", dict(zip(SEPS.tolist(), np.round(sem, 3).tolist(), strict=True)))
    assert np.all(np.abs(ratio - 1) < TOLS), ratio
    # The tolerance is meaningful: each one is >= 3 standard errors wide.
    assert np.all(TOLS > 3 * sem)


def test_without_subharmonics_large_scales_are_missing(kolmogorov_512):
    ratio_sh, _ = kolmogorov_512
    mean, _ = mean_structure_ratio((512, 512), 40, seed=1, subharmonics=0)
    ratio = mean / kolmogorov(SEPS)
    print("no subharmonics: D/theory", np.round(ratio, 3))
    # The same check as above fails, clearly so at the tilt scale of the pupil.
    assert not np.all(np.abs(ratio - 1) < TOLS)
    assert ratio[SEPS == 220][0] < 0.5
    assert ratio[SEPS == 110][0] < 0.6
    assert np.all(ratio < ratio_sh)


def _disc_variances(n_screens: int, subharmonics: int, seed: int = 0):
    """Pupil variances of Kolmogorov screens over a 64 px disc, per (D/r0)^(5/3):
    piston removed, and piston and tip-tilt removed; one mean over 6 windows along a
    64 x 640 strip (the shape of the Sec. 4 screens) per screen."""
    d = 64
    yy, xx = np.mgrid[:d, :d] + 0.5
    disc = (yy - d / 2) ** 2 + (xx - d / 2) ** 2 <= (d / 2) ** 2
    y, x = yy[disc], xx[disc]
    plane = np.stack([np.ones_like(x), x - x.mean(), y - y.mean()], axis=1)
    fit = np.linalg.pinv(plane)
    rng = np.random.default_rng(seed)
    piston, tilt = [], []
    for _ in range(n_screens):
        screen = make_phase_screen((d, 10 * d), rng, subharmonics)
        windows = [screen[:, c : c + d][disc] for c in range(0, 9 * d + 1, 96)]
        piston.append(np.mean([np.var(w) for w in windows]))
        tilt.append(np.mean([np.var(w - plane @ (fit @ w)) for w in windows]))
    return np.array(piston) / d ** (5 / 3), np.array(tilt) / d ** (5 / 3)


@pytest.mark.slow
def test_pupil_variances_match_noll():
    """Noll (1976, JOSA 66, 207): over a disc of diameter D, Kolmogorov phase has variance
    1.0299 (D/r0)^(5/3) with the piston removed and 0.134 (D/r0)^(5/3) with piston and
    tip-tilt removed. The first is mostly tip-tilt, which the subharmonics carry (Eq. 5's
    k3 depends on it); it scatters by ~50 % per screen, the second by ~18 %.

    Measured on 300 screens, seeds 0-2: 1.015-1.075 +- 0.03 and 0.133-0.135 +- 0.0014;
    without subharmonics 0.59 and 0.133 (150 screens of seed 0: 0.93 +- 0.034, so fewer
    screens would make the tolerance tight). Tolerances: 300 screens, 12 % and 5 % (about
    4 standard errors), and without subharmonics (100 screens) the piston-removed check
    must fail.
    """
    piston, tilt = _disc_variances(300, 3)
    sem_p = piston.std(ddof=1) / np.sqrt(piston.size)
    sem_t = tilt.std(ddof=1) / np.sqrt(tilt.size)
    print(
        f"piston removed {piston.mean():.4f} +- {sem_p:.4f}; "
        f"tilt removed {tilt.mean():.4f} +- {sem_t:.4f}"
    )
    assert abs(piston.mean() / 1.0299 - 1) < 0.12
    assert abs(tilt.mean() / 0.134 - 1) < 0.05
    assert 0.12 > 2.5 * sem_p / 1.0299 and 0.05 > 2.5 * sem_t / 0.134
    plain, plain_tilt = _disc_variances(100, 0)
    print(
        f"no subharmonics: piston removed {plain.mean():.4f}, tilt removed {plain_tilt.mean():.4f}"
    )
    assert plain.mean() / 1.0299 < 0.75  # the tip-tilt a plain FFT screen misses
    assert abs(plain_tilt.mean() / 0.134 - 1) < 0.05  # the higher orders are there


def test_rows_of_a_wide_screen_are_not_periodic():
    # A 64 x 512 screen is cut from a 512 x 512 FFT period (decimated transform): the
    # vertical structure function keeps growing up to 60 px; a 64-row period would
    # bring D(60) down to D(4) (ratio ~0.01). Measured sem (300 screens): 0.02 at
    # 2-10 px, 0.04-0.06 at 20-60 px, mean within 2 % of theory.
    seps = np.array([2, 5, 10, 20, 40, 60])
    mean, sem = mean_structure_ratio((64, 512), 300, seed=3, seps=seps, axes=(0,))
    ratio = mean / kolmogorov(seps)
    print(
        "64x512 vertical D/theory", np.round(ratio, 3), "sem", np.round(sem / kolmogorov(seps), 3)
    )
    tols = np.array([0.10, 0.10, 0.15, 0.20, 0.20, 0.25])
    assert np.all(np.abs(ratio - 1) < tols)
    assert np.all(tols > 3 * sem / kolmogorov(seps))


def test_von_karman_matches_and_saturates_below_kolmogorov():
    # L0 = 32 px: low-frequency power is finite, scatter is small (sem < 1 % with
    # 30 screens); the method's exact mean is 1-5 % low at 2 px (Nyquist cut).
    outer = 32.0
    seps = np.array([2, 5, 10, 30, 60, 110])
    mean, sem = mean_structure_ratio((256, 256), 30, seed=4, seps=seps, outer_scale_px=outer)
    theory = von_karman(seps, outer)
    ratio = mean / theory
    print("von Karman D/theory", np.round(ratio, 3), "sem", np.round(sem / theory, 3))
    assert np.all(np.abs(ratio - 1) < 0.08)
    # Saturation at 2 sigma^2, far below Kolmogorov at large separations.
    assert mean[-1] < 0.01 * kolmogorov(110)
    assert mean[-1] / mean[-2] == pytest.approx(1.0, abs=0.1)  # Kolmogorov: 2.75
    assert mean[-1] == pytest.approx(2 * 0.0863 * outer ** (5 / 3), rel=0.08)


@pytest.mark.parametrize("shape", [(256, 2048), (256, 4096), (64, 256), (37, 101), (300, 120)])
def test_screen_shapes(shape):
    s = make_phase_screen(shape, np.random.default_rng(0))
    assert s.shape == shape and s.dtype == np.float64
    assert np.all(np.isfinite(s))
    assert abs(s.mean()) < 1e-9 * np.abs(s).max()  # piston removed


def test_determinism():
    a = make_phase_screen((64, 256), np.random.default_rng(42))
    b = make_phase_screen((64, 256), np.random.default_rng(42))
    c = make_phase_screen((64, 256), np.random.default_rng(43))
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


def test_invalid_arguments():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError):
        make_phase_screen((1, 64), rng)
    with pytest.raises(ValueError):
        make_phase_screen((64, 64), rng, subharmonics=-1)
    with pytest.raises(ValueError):
        make_phase_screen((64, 64), rng, outer_scale_px=0.0)


def test_low_frequency_weights_quadrature():
    # The tilt contents int W |f|^2 used for the low-frequency weights, against scipy.
    c = (24 / 5 * gamma(6 / 5)) ** (5 / 6) * gamma(11 / 6) ** 2 / (2 * pi ** (11 / 3))
    h = 1 / 2048 / 2
    for outer in (None, 500.0):
        a2 = 0.0 if outer is None else outer**-2

        def integrand(fy, fx, a2=a2):
            f2 = fx * fx + fy * fy
            return c * (f2 + a2) ** (-11 / 6) * f2

        for fy, fx in ((0.0, 2 * h), (2 * h, 2 * h)):
            ref = integrate.dblquad(integrand, fx - h, fx + h, fy - h, fy + h, epsrel=1e-10)[0]
            assert _tilt_content_cell(fy, fx, h, h, outer) == pytest.approx(ref, rel=1e-6)
    # Centred square, Kolmogorov: polar form 8 * 3 c int_0^(pi/4) (h / cos t)^(1/3) dt.
    ref = 24 * c * integrate.quad(lambda t: (h / np.cos(t)) ** (1 / 3), 0, pi / 4)[0]
    assert _tilt_content_centre(h, h, None) == pytest.approx(ref, rel=1e-6)


def test_phase_scale_law():
    dx = 7.9 / 220
    assert phase_scale(0.15, dx) == pytest.approx((dx / 0.15) ** (5 / 6))
    # D scales as r0^(-5/3): D in rad^2 = 6.88 (r dx / r0)^(5/3) for an r0 = 1 px screen.
    s = make_phase_screen((64, 256), np.random.default_rng(5))
    seps = np.array([1, 4, 16])
    d1 = structure_function(s * phase_scale(0.1, dx), seps)
    d2 = structure_function(s * phase_scale(0.2, dx), seps)
    assert np.allclose(d1 / d2, 2 ** (5 / 3))
    assert phase_scale(0.1, dx) ** 2 * kolmogorov(seps) == pytest.approx(kolmogorov(seps * dx, 0.1))
    # Same turbulence at two wavelengths: r0 ~ lambda^(6/5), so the phase ~ 1 / lambda.
    r0_a = units.seeing_to_r0(0.8, 0.7e-6)
    r0_b = units.seeing_to_r0(0.8, 1.65e-6)
    assert phase_scale(r0_a, dx) / phase_scale(r0_b, dx) == pytest.approx(1.65 / 0.7)
    with pytest.raises(ValueError):
        phase_scale(0.0, dx)


def test_shift_per_frame_paper():
    dx = 7.9 / 220
    v = shift_per_frame(2.0, 1000.0, dx)
    assert v == pytest.approx(0.0557, abs=5e-5)
    # Sec. 4: a 4096-column screen "allows for a maximum exposure-time of 70 s"
    # (minus the 237 px window) -> same ballpark from our shift.
    assert (4096 - 237) / v / 1000.0 == pytest.approx(70.0, abs=3.0)


@pytest.fixture(scope="module")
def small_screen():
    return make_phase_screen((64, 300), np.random.default_rng(7))


def test_window_integer_offsets_are_slices(small_screen):
    s = small_screen
    for off in (0, 1, 17, 300 - 41):
        assert np.array_equal(screen_window(s, off, 40), s[12:52, off : off + 40])
    assert np.array_equal(screen_window(s, 5.0, 40, row0=3), s[3:43, 5:45])
    assert np.array_equal(screen_window(s, 0, 64), s[:, :64])


def test_window_half_pixel_is_mean_of_neighbours(small_screen):
    s = small_screen
    w = screen_window(s, 10.5, 40)
    assert np.allclose(w, 0.5 * (s[12:52, 10:50] + s[12:52, 11:51]))
    w = screen_window(s, 10.25, 40)
    assert np.allclose(w, 0.75 * s[12:52, 10:50] + 0.25 * s[12:52, 11:51])


def test_window_wraps_around(small_screen):
    s = small_screen
    band = s[12:52]
    rolled = np.concatenate([band, band], axis=1)
    assert np.array_equal(screen_window(s, 280, 40), rolled[:, 280:320])
    assert np.allclose(screen_window(s, 299.5, 40), 0.5 * (rolled[:, 299:339] + rolled[:, 300:340]))
    assert np.array_equal(screen_window(s, -3, 40), rolled[:, 297:337])
    assert np.array_equal(screen_window(s, 300 + 7, 40), s[12:52, 7:47])


def test_window_errors(small_screen):
    with pytest.raises(ValueError):
        screen_window(small_screen, 0.0, 65)
    with pytest.raises(ValueError):
        screen_window(small_screen, 0.0, 40, row0=30)


def test_wrap_continuity_fft_part_only():
    # Without subharmonics the screen is periodic over its columns: the step across
    # the edge has the statistics of a 1-px step. With subharmonics it is not
    # continuous (documented): the step is of the order of the whole-screen tilt.
    rng = np.random.default_rng(8)
    edge, one_px, edge_sh = [], [], []
    for _ in range(20):
        s = make_phase_screen((128, 512), rng, subharmonics=0)
        edge.append(np.mean((s[:, 0] - s[:, -1]) ** 2))
        one_px.append(structure_function(s, np.array([1]))[0])
        s = make_phase_screen((128, 512), rng, subharmonics=3)
        edge_sh.append(np.mean((s[:, 0] - s[:, -1]) ** 2))
    assert np.mean(edge) / np.mean(one_px) == pytest.approx(1.0, abs=0.15)
    assert np.mean(edge_sh) > 100 * np.mean(one_px)


def test_structure_function_of_ramp():
    y, x = np.mgrid[0:20, 0:30].astype(float)
    phi = 0.3 * x + 2.0 * y
    assert np.allclose(structure_function(phi, np.array([0, 1, 7])), 0.09 * np.array([0, 1, 49]))
    assert np.allclose(structure_function(phi, np.array([3]), axis=0), [36.0])
    with pytest.raises(ValueError):
        structure_function(phi, np.array([30]))


def test_load_screen_roundtrip(tmp_path):
    s = make_phase_screen((64, 256), np.random.default_rng(9)).astype(np.float32)
    p = tmp_path / "screen.npy"
    np.save(p, s)
    out = load_screen(p, (64, 200))
    assert out.dtype == np.float64 and np.array_equal(out, s.astype(np.float64))


@pytest.mark.parametrize(
    ("content", "what"),
    [
        (np.zeros(300), "dimension"),
        (np.full((64, 256), np.nan), "NaN"),
        (np.zeros((32, 256)), "shape"),
        (np.zeros((64, 100)), "shape"),
        (np.zeros((64, 256), dtype=complex), "dtype"),
        (np.zeros((64, 256), dtype=int), "dtype"),
    ],
)
def test_load_screen_rejects(tmp_path, content, what):
    p = tmp_path / "bad.npy"
    np.save(p, content)
    with pytest.raises(ValueError, match=what) as err:
        load_screen(p, (64, 200))
    assert str(p) in str(err.value) and "2-D float array" in str(err.value)


def test_load_screen_missing_or_unreadable(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_screen(tmp_path / "nope.npy", (64, 200))
    p = tmp_path / "text.npy"
    p.write_text("not an array")
    with pytest.raises(ValueError, match=r"not a NumPy \.npy file \(it is text"):
        load_screen(p, (64, 200))
    p = tmp_path / "obj.npy"
    np.save(p, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(ValueError, match="Python objects"):
        load_screen(p, (64, 200))
