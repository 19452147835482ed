"""Unit conversions: seeing <-> r0 and photons per frame, against hand arithmetic."""

from __future__ import annotations

import numpy as np
import pytest

from curvao import units
from curvao.wfs.photons import photon_budget

RAD_IN_ARCSEC = 206264.80624709636  # 648000 / pi, arcseconds per radian


def test_arcsec_constant():
    assert units.ARCSEC * RAD_IN_ARCSEC == pytest.approx(1.0, rel=1e-15)
    assert units.SEEING_WAVELENGTH == 0.5e-6


def test_one_arcsec_seeing_gives_r0_of_10_cm():
    # r0 = 0.98 lambda / theta = 0.98 * 0.5e-6 m * 206264.806 = 0.101070 m
    assert units.seeing_to_r0(1.0) == pytest.approx(0.1010698, rel=1e-6)
    # and r0 is inversely proportional to the seeing at the seeing wavelength
    assert units.seeing_to_r0(0.5) == pytest.approx(2 * 0.1010698, rel=1e-6)


def test_r0_scales_as_wavelength_to_six_fifths():
    r_ref = units.seeing_to_r0(0.8)
    r_1um = units.seeing_to_r0(0.8, wavelength=1.0e-6)
    assert r_1um / r_ref == pytest.approx(2.2973967, rel=1e-7)  # 2^(6/5)
    # Table 1 sensing wavelength: 0.8" -> 0.1263 m at 0.5 um, times 1.4^1.2 = 1.4974
    assert units.seeing_to_r0(0.8, wavelength=0.7e-6) == pytest.approx(0.189184, rel=1e-5)


@pytest.mark.parametrize("wavelength", [0.5e-6, 0.7e-6, 1.65e-6])
def test_r0_to_seeing_inverts_seeing_to_r0(wavelength):
    seeing = np.array([0.4, 0.8, 1.0, 1.6])
    r0 = units.seeing_to_r0(seeing, wavelength=wavelength)
    np.testing.assert_allclose(units.r0_to_seeing(r0, wavelength=wavelength), seeing, rtol=1e-14)
    # the other way round, starting from r0
    r0s = np.array([0.05, 0.1, 0.2])
    back = units.seeing_to_r0(units.r0_to_seeing(r0s, wavelength), wavelength)
    np.testing.assert_allclose(back, r0s, rtol=1e-14)


def test_r0_to_seeing_by_hand():
    # r0 = 0.2 m at 1.0 um is 0.2 / 2^1.2 = 0.087055 m at 0.5 um -> 0.98 * 0.5e-6 / 0.087055
    expected = 0.98 * 0.5e-6 / (0.2 / 2.2973967) * RAD_IN_ARCSEC
    assert units.r0_to_seeing(0.2, wavelength=1.0e-6) == pytest.approx(expected, rel=1e-7)
    assert expected == pytest.approx(1.161, abs=1e-3)


def test_array_inputs_keep_shape_and_match_scalars():
    seeing = np.array([[0.5, 1.0], [1.5, 2.0]])
    r0 = units.seeing_to_r0(seeing, 0.7e-6)
    assert r0.shape == seeing.shape
    np.testing.assert_allclose(
        r0, [[float(units.seeing_to_r0(s, 0.7e-6)) for s in row] for row in seeing], rtol=1e-15
    )
    assert units.seeing_to_r0([1.0, 2.0]).shape == (2,)  # lists are accepted
    assert units.r0_to_seeing(r0, 0.7e-6).shape == seeing.shape


def _star(magnitude, zero_point, throughput, area, rate_hz, per="m2"):
    """Star photons per frame of the photon budget the loops use."""
    star, _ = photon_budget(magnitude, 20.0, zero_point, per, throughput, area, 80, 4.0, rate_hz)
    return star


def test_photon_budget_table1():
    # Table 1: magnitude 5, zero point 1e13 photons m^-2 s^-1, throughput 0.25,
    # annulus D = 7.9 m, obstruction 1.0 m, 1000 Hz:
    #   1e13 * 10^-2 * 0.25 = 2.5e10 m^-2 s^-1
    #   area = pi (3.95^2 - 0.5^2) = pi * 15.3525 = 48.2313 m^2
    #   per second 1.20578e12, per 1 ms frame 1.20578e9
    area = np.pi * (3.95**2 - 0.5**2)
    assert area == pytest.approx(48.2313, rel=1e-6)
    assert _star(5.0, 1.0e13, 0.25, area, 1000.0) == pytest.approx(1.205783e9, rel=1e-6)
    # YAO's reading: the zero point per aperture, 2.5e10 / 1000 Hz = 2.5e7 per frame
    assert _star(5.0, 1.0e13, 0.25, area, 1000.0, "aperture") == pytest.approx(2.5e7, rel=1e-12)


def test_photon_budget_scalings():
    base = _star(5.0, 1.0e13, 0.25, 48.0, 1000.0)
    # 5 magnitudes fainter is exactly 100 times fewer photons; 2.5 mag is 10 times
    assert _star(10.0, 1.0e13, 0.25, 48.0, 1000.0) == pytest.approx(base / 100)
    assert _star(7.5, 1.0e13, 0.25, 48.0, 1000.0) == pytest.approx(base / 10)
    # half the frame rate doubles the exposure
    assert _star(5.0, 1.0e13, 0.25, 48.0, 500.0) == pytest.approx(2 * base)
    # linear in zero point, throughput and area
    assert _star(5.0, 2.0e13, 0.5, 24.0, 1000.0) == pytest.approx(2 * base)
    assert _star(0.0, 1.0e13, 1.0, 1.0, 1.0) == pytest.approx(1.0e13)
