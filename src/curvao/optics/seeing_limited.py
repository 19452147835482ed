"""Seeing-limited long exposures computed semi-analytically, without FFTs or phase screens.

:func:`kolmogorov_theta50` is an independent reference for the theta50 of a long-exposure
image through Kolmogorov turbulence: the telescope OTF of the annular pupil, computed
analytically from disc-overlap areas (:func:`annular_pupil_otf`), times the long-exposure
atmospheric OTF ``exp(-3.44 (lambda f / r0)^(5/3))``, turned into encircled energy by a
Hankel transform (:func:`kolmogorov_encircled_energy`). It checks the images of
:mod:`curvao.optics.focal_plane`.
"""

from __future__ import annotations

from itertools import pairwise

import numpy as np
from scipy.optimize import brentq
from scipy.special import j1

# ----------------------------------------------------------------------------------------------
# Semi-analytic long-exposure reference
# ----------------------------------------------------------------------------------------------


def _disc_overlap(a: float, b: float, d: np.ndarray) -> np.ndarray:
    """Area [m^2] common to two discs of radii ``a`` and ``b`` whose centres are ``d`` apart."""
    d = np.asarray(d, dtype=float)
    out = np.zeros_like(d)
    if a <= 0 or b <= 0:
        return out
    inner = d <= abs(a - b)
    out[inner] = np.pi * min(a, b) ** 2
    lens = (~inner) & (d < a + b)
    dl = d[lens]
    ca = np.clip((dl**2 + a**2 - b**2) / (2 * dl * a), -1.0, 1.0)
    cb = np.clip((dl**2 + b**2 - a**2) / (2 * dl * b), -1.0, 1.0)
    kite = (-dl + a + b) * (dl + a - b) * (dl - a + b) * (dl + a + b)
    out[lens] = a**2 * np.arccos(ca) + b**2 * np.arccos(cb) - 0.5 * np.sqrt(np.maximum(kite, 0))
    return out


def annular_pupil_otf(separation_m: np.ndarray, diameter_m: float, obstruction_m: float):
    """Diffraction OTF of a clear annular pupil, normalised to 1 at zero frequency.

    The OTF at spatial frequency ``f`` [cycles/rad] is the pupil autocorrelation
    at the pupil separation ``rho = wavelength * f``. Writing the annulus as a
    disc of radius ``R = D/2`` minus a disc of radius ``r = obstruction/2``, the
    autocorrelation is ``C(R, R) - 2 C(R, r) + C(r, r)``, where ``C(a, b)`` is the
    overlap area of two discs of radii a, b at distance rho (exact, no
    quadrature); it is divided by the annulus area ``pi (R^2 - r^2)``.

    Parameters
    ----------
    separation_m : array_like
        Pupil separation ``rho = wavelength * f`` [m].
    diameter_m, obstruction_m : float
        Outer and central-obstruction diameters [m].

    Returns
    -------
    ndarray
        OTF values (dimensionless, 0..1), zero for ``rho >= D``.
    """
    big, small = 0.5 * diameter_m, 0.5 * obstruction_m
    rho = np.abs(np.asarray(separation_m, dtype=float))
    auto = (
        _disc_overlap(big, big, rho)
        - 2.0 * _disc_overlap(big, small, rho)
        + _disc_overlap(small, small, rho)
    )
    return auto / (np.pi * (big**2 - small**2))


def _otf_quadrature(wavelength_m, r0_m, diameter_m, obstruction_m, theta_max_rad):
    """Gauss-Legendre nodes f [cycles/rad] and weights*OTF for the Hankel integral."""
    f_cut = diameter_m / wavelength_m
    if np.isfinite(r0_m):  # the atmospheric OTF is below 1e-16 beyond 4.2 r0 / lambda
        f_cut = min(f_cut, 4.2 * r0_m / wavelength_m)
    big, small = 0.5 * diameter_m, 0.5 * obstruction_m
    # kinks of the overlap areas, in separation rho: 2r, R - r, R + r, 2R
    rho_breaks = np.array([0.0, 2 * small, big - small, big + small, 2 * big])
    edges = np.unique(np.clip(rho_breaks / wavelength_m, 0.0, f_cut))
    nodes, weights = [], []
    for f0, f1 in pairwise(edges):
        if f1 - f0 <= 0:
            continue
        n_osc = (f1 - f0) * theta_max_rad  # periods of J1(2 pi f theta) in this segment
        n = int(64 + 24 * np.ceil(n_osc))
        x, w = np.polynomial.legendre.leggauss(n)
        nodes.append(0.5 * (f1 - f0) * x + 0.5 * (f1 + f0))
        weights.append(0.5 * (f1 - f0) * w)
    f = np.concatenate(nodes)
    w = np.concatenate(weights)
    otf = annular_pupil_otf(wavelength_m * f, diameter_m, obstruction_m)
    if np.isfinite(r0_m):
        otf = otf * np.exp(-3.44 * (wavelength_m * f / r0_m) ** (5.0 / 3.0))
    return f, w * otf


def kolmogorov_encircled_energy(
    radius_rad: np.ndarray,
    wavelength_m: float,
    r0_m: float,
    diameter_m: float,
    obstruction_m: float = 0.0,
) -> np.ndarray:
    """Long-exposure encircled energy through Kolmogorov turbulence (semi-analytic).

    ``EE(theta) = 2 pi theta * integral_0^{D/lambda} OTF(f) J1(2 pi f theta) df``
    with ``OTF(f) = T(lambda f) * exp(-3.44 (lambda f / r0)^(5/3))``: ``T`` the
    annular-pupil OTF (:func:`annular_pupil_otf`) and the second factor the
    long-exposure atmospheric OTF for an infinite outer scale (tip-tilt
    included). The integral is done by Gauss-Legendre quadrature split at the
    OTF's kinks, with the node count following the number of Bessel periods.

    Parameters
    ----------
    radius_rad : array_like
        Circle radii [rad].
    wavelength_m : float
        Imaging wavelength [m].
    r0_m : float
        Fried parameter at ``wavelength_m`` [m]; ``np.inf`` for no turbulence.
    diameter_m, obstruction_m : float
        Outer and central-obstruction diameters [m].

    Returns
    -------
    ndarray, shape of ``radius_rad``
        Encircled-energy fraction.
    """
    theta = np.asarray(radius_rad, dtype=float)
    f, wt = _otf_quadrature(
        wavelength_m, r0_m, diameter_m, obstruction_m, float(np.max(theta, initial=0.0))
    )
    t = theta.ravel()
    ee = 2 * np.pi * t * (j1(2 * np.pi * np.outer(t, f)) @ wt)
    return ee.reshape(theta.shape)


def kolmogorov_theta50(
    wavelength_m: float,
    r0_m: float,
    diameter_m: float,
    obstruction_m: float = 0.0,
) -> float:
    """Semi-analytic theta50 [rad, a diameter] of a long-exposure Kolmogorov image.

    Root of ``EE = 0.5`` of :func:`kolmogorov_encircled_energy` by Brent's
    method, times two. With ``r0_m = np.inf`` it is the diffraction-limited
    value of the annular pupil.

    Parameters
    ----------
    wavelength_m : float
        Imaging wavelength [m].
    r0_m : float
        Fried parameter at ``wavelength_m`` [m] (``np.inf``: no turbulence).
    diameter_m, obstruction_m : float
        Outer and central-obstruction diameters [m].

    Returns
    -------
    float
        theta50 [rad].
    """
    scale = wavelength_m / min(diameter_m, r0_m)
    hi = 2.0 * scale
    while kolmogorov_encircled_energy(hi, wavelength_m, r0_m, diameter_m, obstruction_m) < 0.5:
        hi *= 2.0
    f, wt = _otf_quadrature(wavelength_m, r0_m, diameter_m, obstruction_m, hi)

    def g(t: float) -> float:
        return 2 * np.pi * t * float(j1(2 * np.pi * f * t) @ wt) - 0.5

    return 2.0 * brentq(g, 1e-6 * scale, hi, xtol=1e-14 * scale, rtol=1e-13)
