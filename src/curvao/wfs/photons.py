"""Photon noise of the curvature sensor: the photons per frame from the star magnitude and
zero point (:func:`photon_budget`; :func:`curvao.system.photon_noise` for a system), and
Poisson draws of the noisy signal (:func:`noisy_signal`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from curvao.wfs.curvature import normalised_difference

# ---------------------------------------------------------------------------
# photon noise


def photon_budget(
    magnitude: float,
    sky_magnitude: float,
    zero_point: float,
    zero_point_per: str,
    throughput: float,
    pupil_area_m2: float,
    n_sub: int,
    field_stop_arcsec: float,
    rate_hz: float,
) -> tuple[float, float]:
    """Mean photon numbers per frame: star (whole pupil, both planes) and sky (per sub-aperture,
    per plane).

    Parameters
    ----------
    magnitude, sky_magnitude : float
        Star magnitude and sky surface brightness [mag arcsec^-2].
    zero_point : float
        Photon flux of magnitude 0 [photons s^-1 per m^2 or per aperture].
    zero_point_per : {"m2", "aperture"}
        Whether ``zero_point`` is per square metre (paper, Table 1) or for the
        whole telescope aperture (YAO's convention).
    throughput : float
        Atmosphere + instrument transmission.
    pupil_area_m2 : float
        Collecting area [m^2].
    n_sub : int
        Number of (equal-area) sub-apertures.
    field_stop_arcsec : float
        Diameter of the field stop through which each sub-aperture sees the sky [arcsec].
    rate_hz : float
        Frame rate [Hz].

    Returns
    -------
    star : float
        Star photons per frame, summed over both defocused planes.
    sky : float
        Sky photons per frame per sub-aperture in each plane.
    """
    if zero_point_per == "m2":
        area = pupil_area_m2
    elif zero_point_per == "aperture":
        area = 1.0
    else:
        raise ValueError(f"zero_point_per must be 'm2' or 'aperture', got {zero_point_per!r}")
    star = zero_point * 10 ** (-0.4 * magnitude) * throughput * area / rate_hz
    solid_angle = np.pi * (field_stop_arcsec / 2) ** 2
    sky_total = zero_point * 10 ** (-0.4 * sky_magnitude) * throughput * area * solid_angle
    sky = sky_total / n_sub / rate_hz / 2.0
    return float(star), float(sky)


def noisy_signal(
    planes: np.ndarray,
    n_pupil: int,
    star_photons: float,
    sky_photons: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """Curvature signal from Poisson photon counts.

    Parameters
    ----------
    planes : ndarray, shape (..., 2, n_sub)
        Intensities from :meth:`CurvatureSensor.intensities` (the field carries
        ``n_pupil`` in total per plane).
    n_pupil : int
        Number of pupil pixels (normalisation of ``planes``).
    star_photons : float
        Star photons per frame over both planes (half go to each plane).
    sky_photons : float
        Sky photons per frame, per sub-aperture and plane.
    rng : numpy.random.Generator

    Returns
    -------
    ndarray, shape (..., n_sub)
    """
    expected = planes * (0.5 * star_photons / n_pupil) + sky_photons
    counts = rng.poisson(expected).astype(np.float64)
    return normalised_difference(counts)


@dataclass
class PhotonNoise:
    """Photon budget of the sensor (see :func:`curvao.wfs.photons.photon_budget`).

    Attributes
    ----------
    star_photons : float
        Star photons per frame over both planes.
    sky_photons : float
        Sky photons per frame per sub-aperture and plane.
    """

    star_photons: float
    sky_photons: float
