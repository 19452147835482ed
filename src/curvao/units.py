"""Unit conversions at the edges of the library.

Seeing is quoted (as in the paper) as the FWHM of a long-exposure seeing disc at
0.5 um, in arcseconds. Inside the library the turbulence strength is the Fried
parameter r0 in metres at a stated wavelength.
"""

from __future__ import annotations

import numpy as np

ARCSEC = np.pi / (180.0 * 3600.0)
"""One arcsecond in radians."""

SEEING_WAVELENGTH = 0.5e-6
"""Wavelength at which seeing values are quoted [m]."""


def seeing_to_r0(seeing_arcsec, wavelength: float = SEEING_WAVELENGTH):
    """Fried parameter at ``wavelength`` for a seeing quoted at 0.5 um.

    Parameters
    ----------
    seeing_arcsec : float or array_like
        Seeing FWHM at 0.5 um [arcsec]; uses FWHM = 0.98 lambda / r0.
    wavelength : float
        Wavelength at which r0 is wanted [m].

    Returns
    -------
    r0 : float or ndarray
        Fried parameter [m] at ``wavelength`` (scaled as lambda^(6/5)).
    """
    seeing = np.asarray(seeing_arcsec, dtype=float)
    r0_ref = 0.98 * SEEING_WAVELENGTH / (seeing * ARCSEC)
    return r0_ref * (wavelength / SEEING_WAVELENGTH) ** 1.2


def r0_to_seeing(r0, wavelength: float = SEEING_WAVELENGTH):
    """Seeing at 0.5 um [arcsec] for a Fried parameter ``r0`` [m] given at ``wavelength`` [m]."""
    r0_ref = np.asarray(r0, dtype=float) * (SEEING_WAVELENGTH / wavelength) ** 1.2
    return 0.98 * SEEING_WAVELENGTH / r0_ref / ARCSEC
