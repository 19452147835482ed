"""The defocus-independent part of the AO system, built once: pupil, sub-apertures,
bimorph influence functions and the normalised phase screen.

:func:`make_system_dataset` turns the settings (:class:`curvao.config.settings.Settings`) into an
:class:`xarray.Dataset` (stored as ``results/system.zarr``);
:class:`System` is the in-memory view used by the calibration and the loop.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import xarray as xr

from curvao.atmosphere import phase_screens, screen_files
from curvao.compute.backend import array_module
from curvao.config.settings import Settings
from curvao.optics import bimorph
from curvao.optics.pupil import make_annular_pupil, make_subaperture_map, smallest_subaperture
from curvao.seeds import stream_key
from curvao.wfs.curvature import CurvatureSensor, make_curvature_sensor
from curvao.wfs.fresnel import sensor_grid_size
from curvao.wfs.photons import PhotonNoise, photon_budget


def _geometry(settings: Settings) -> dict:
    tel = settings.telescope
    diameter = tel.diameter_m
    return {
        "diameter": diameter,
        "dx": diameter / tel.pupil_pixels,
        "r_outer": diameter / 2,
        "r_inner": tel.obstruction_m / 2,
        "focal_length": tel.focal_ratio * diameter,
        "n_if": settings.dm.influence_pixels,
        "rings": list(settings.wfs.rings),
    }


def fresnel_grids(settings: Settings) -> dict[float, int]:
    """Fresnel grid [pixels] of the sensor at every defocus of the bank [m].

    The same sizes :meth:`System.sensor` builds, from the settings alone (the
    workflow plans their FFTs before the bank is made).
    """
    g = _geometry(settings)
    w = settings.wfs
    smallest = smallest_subaperture(g["rings"], g["r_inner"], g["r_outer"])
    return {
        float(d): sensor_grid_size(
            g["dx"],
            w.wavelength_m,
            g["focal_length"],
            float(d),
            g["r_outer"],
            w.outer_collection_radius,
            grid=w.grid,
            minimum=g["n_if"],
            subaperture_m=smallest,
        )
        for d in settings.bank.defocus_values()
    }


def sec3_screen(settings: Settings, realization: int, dx: float) -> np.ndarray:
    """The generated Sec. 3 phase screen of one realisation [rad for r0 = 1 pixel].

    Drawn from ``rng(stream_key([seed, 0], realization))`` (:mod:`curvao.seeds`),
    ``atmosphere.screen_pixels`` (rows, columns), with the configured subharmonics and
    outer scale. Realisation 0 is the screen of ``results/system.zarr``. A configured
    ``atmosphere.screen_file`` is one screen only, so it has no other realisations.

    Parameters
    ----------
    settings : Settings
        The configuration.
    realization : int
        Realisation number (>= 0).
    dx : float
        Pupil pixel size [m] (for the outer scale in pixels).
    """
    atm = settings.atmosphere
    if atm.screen_file and int(realization) > 0:
        raise ValueError(
            "atmosphere.screen_file gives one screen only: realisations > 0 need generated "
            "screens (set realizations.count to 1, or screen_file to null)"
        )
    rng = np.random.default_rng(stream_key([settings.seed, 0], realization))
    l0 = atm.outer_scale_m
    return phase_screens.make_phase_screen(
        atm.screen_pixels,
        rng,
        subharmonics=atm.subharmonics,
        outer_scale_px=None if l0 is None else l0 / dx,
    )


def for_realization(system: System, realization: int) -> System:
    """``system`` with the Sec. 3 screen of ``realization`` (:func:`sec3_screen`).

    Realisation 0 is ``system`` itself (the stored screen of ``results/system.zarr``).
    """
    if int(realization) == 0:
        return system
    screen = sec3_screen(system.settings, int(realization), system.dx)
    return dataclasses.replace(system, screen=screen.astype(np.float32))


def _attrs(units: str, long_name: str, **extra) -> dict:
    return {"units": units, "long_name": long_name, **extra}


def make_system_dataset(settings: Settings) -> xr.Dataset:
    """Build the system dataset from the settings.

    Parameters
    ----------
    settings : Settings
        The configuration (see ``config/config.yaml``).

    Returns
    -------
    xarray.Dataset
        ``pupil`` (y, x), ``subaperture_map`` (sa_y, sa_x), ``influence``
        (actuator, y, x) [m V^-1], ``subaperture_area`` (actuator) [m^2] and
        ``screen`` (screen_y, screen_x) [rad for r0 = 1 pixel].
    """
    g = _geometry(settings)
    dx, n_if = g["dx"], g["n_if"]
    pupil = make_annular_pupil(n_if, dx, g["diameter"], 2 * g["r_inner"])
    r_collect = settings.wfs.outer_collection_radius * g["r_outer"]
    n_sa = 2 * int(np.ceil(r_collect / dx)) + 3
    sa_map = make_subaperture_map(n_sa, dx, g["rings"], g["r_inner"], g["r_outer"], 0.0, r_collect)
    rim = settings.dm.outer_radius * g["r_outer"]
    influence = bimorph.make_influence_functions(
        n_if,
        dx,
        g["rings"],
        g["r_inner"],
        g["r_outer"],
        rim,
        settings.dm.laplacian_per_volt,
        pupil_mask=pupil,
    )
    n_act = influence.shape[0]
    # sub-aperture areas inside the pupil, on the pupil grid
    sa_on_pupil_grid = make_subaperture_map(
        n_if, dx, g["rings"], g["r_inner"], g["r_outer"], 0.0, r_collect
    )
    sa_in_pupil = sa_on_pupil_grid[pupil]
    areas = np.bincount(sa_in_pupil, minlength=n_act).astype(float) * dx**2

    atm = settings.atmosphere
    shape = atm.screen_pixels
    if atm.screen_file:
        screen = screen_files.load_screen(atm.screen_file, shape)
        screen_source = f"file {atm.screen_file}"
    else:
        screen = sec3_screen(settings, 0, dx)
        screen_source = "generated (FFT + subharmonics)"

    c_if = (np.arange(n_if) - n_if // 2) * dx
    c_sa = (np.arange(n_sa) - n_sa // 2) * dx
    ds = xr.Dataset(
        {
            "pupil": (("y", "x"), pupil, _attrs("1", "pupil transmission (annular)")),
            "subaperture_map": (
                ("sa_y", "sa_x"),
                sa_map.astype(np.int32),
                _attrs(
                    "1",
                    "index of the sub-aperture collecting each point (pupil coordinates); -1: none",
                ),
            ),
            "influence": (
                ("actuator", "y", "x"),
                influence.astype(np.float32),
                _attrs("m V-1", "bimorph mirror surface height per volt (zero outside the pupil)"),
            ),
            "subaperture_area": (
                ("actuator",),
                areas,
                _attrs("m2", "area of each sub-aperture inside the pupil"),
            ),
            "screen": (
                ("screen_y", "screen_x"),
                screen.astype(np.float32),
                _attrs(
                    "rad",
                    "Kolmogorov phase screen normalised to r0 = 1 pixel",
                    source=screen_source,
                ),
            ),
        },
        coords={
            "y": ("y", c_if, _attrs("m", "pupil-plane y")),
            "x": ("x", c_if, _attrs("m", "pupil-plane x")),
            "sa_y": ("sa_y", c_sa, _attrs("m", "pupil-plane y of the sub-aperture map")),
            "sa_x": ("sa_x", c_sa, _attrs("m", "pupil-plane x of the sub-aperture map")),
            "actuator": (
                "actuator",
                np.arange(n_act),
                _attrs("1", "actuator (electrode) = sub-aperture index, centre outwards"),
            ),
            "screen_y": (
                "screen_y",
                np.arange(shape[0]) * dx,
                _attrs("m", "phase-screen y (across the wind)"),
            ),
            "screen_x": (
                "screen_x",
                np.arange(shape[1]) * dx,
                _attrs("m", "phase-screen x (along the wind)"),
            ),
        },
        attrs={
            "title": "curvao system: pupil, sub-apertures, bimorph influence functions, screen",
            "pixel_size_m": dx,
            "diameter_m": g["diameter"],
            "obstruction_m": 2 * g["r_inner"],
            "focal_length_m": g["focal_length"],
            "rings": g["rings"],
        },
    )
    return ds


@dataclass
class System:
    """In-memory view of the system used by the calibration and the loop.

    Attributes
    ----------
    settings : Settings
        The configuration.
    pupil : ndarray of bool, shape (n_if, n_if)
    influence_pupil : ndarray of float32, shape (n_act, n_pupil)
        Influence functions on the pupil pixels [m V^-1].
    screen : ndarray of float32, shape (rows, cols)
        Normalised phase screen [rad for r0 = 1 pixel].
    rate_hz : float
        Frame rate of the loops run on this system [Hz]: it sets the wind's step per
        frame and the photons per frame. ``loop.rate_hz`` for the Sec. 3 sweep;
        the Sec. 4 system runs at ``adaptive.rate_hz``
        (:func:`curvao.pipeline.adaptive.loops.adaptive_system`).
    device : str
        ``"cpu"`` or ``"gpu"``.
    """

    settings: Settings
    pupil: np.ndarray
    influence_pupil: np.ndarray
    screen: np.ndarray
    rate_hz: float
    device: str = "cpu"

    @classmethod
    def from_dataset(
        cls,
        ds: xr.Dataset,
        settings: Settings,
        device: str = "cpu",
        rate_hz: float | None = None,
    ) -> System:
        """Build from a system dataset (see :func:`make_system_dataset`).

        ``rate_hz`` is the frame rate [Hz] (default ``loop.rate_hz``). ``device="gpu"``
        puts the sensors' and loops' arrays on a GPU with CuPy
        (:mod:`curvao.compute.backend`); the default is the CPU.
        """
        array_module(device)  # fail here, with the install hint, if it is not available
        pupil = np.asarray(ds["pupil"].values, dtype=bool)
        infl = np.asarray(ds["influence"].values, dtype=np.float32)
        return cls(
            settings=settings,
            pupil=pupil,
            influence_pupil=np.ascontiguousarray(infl[:, pupil]),
            screen=np.asarray(ds["screen"].values, dtype=np.float32),
            rate_hz=settings.loop.rate_hz if rate_hz is None else float(rate_hz),
            device=device,
        )

    @cached_property
    def geometry(self) -> dict:
        """Derived geometry: pixel size, radii, focal length [m], rings."""
        return _geometry(self.settings)

    @property
    def dx(self) -> float:
        """Pupil pixel size [m]."""
        return self.geometry["dx"]

    @property
    def n_act(self) -> int:
        """Number of actuators."""
        return int(self.influence_pupil.shape[0])

    @property
    def sensing_wavelength(self) -> float:
        """Sensing wavelength [m]."""
        return self.settings.wfs.wavelength_m

    @property
    def science_wavelength(self) -> float:
        """Imaging (Strehl) wavelength [m]."""
        return self.settings.loop.science_wavelength_m

    @property
    def pupil_area(self) -> float:
        """Area of the annular pupil [m^2] (analytic, not pixel count)."""
        g = self.geometry
        return float(np.pi * (g["r_outer"] ** 2 - g["r_inner"] ** 2))

    def phase_per_volt(self) -> np.ndarray:
        """Sensing-wavelength phase per volt on the pupil pixels, ``2 k I`` [rad V^-1].

        The factor 2 is the reflection on the mirror (paper: phi = 2 I V).
        """
        k = 2 * np.pi / self.sensing_wavelength
        return (2 * k) * self.influence_pupil

    def voltage_limit(self) -> float:
        """Largest command [V] of the mirror's stroke limit
        (:func:`curvao.optics.bimorph.voltage_limit`
        of ``dm.min_curvature_radius_m`` and ``dm.laplacian_per_volt``)."""
        dm = self.settings.dm
        return bimorph.voltage_limit(dm.min_curvature_radius_m, dm.laplacian_per_volt)

    def sensor(self, defocus_m: float) -> CurvatureSensor:
        """The curvature sensor for one defocus distance [m]."""
        g = self.geometry
        w = self.settings.wfs
        return make_curvature_sensor(
            self.pupil,
            g["dx"],
            w.wavelength_m,
            g["focal_length"],
            float(defocus_m),
            g["rings"],
            g["r_inner"],
            g["r_outer"],
            w.outer_collection_radius,
            grid=w.grid,
            xp=array_module(self.device),
        )


def photon_noise(
    system: System, magnitude: float | None = None, zero_point_per: str | None = None
) -> PhotonNoise | None:
    """Photon budget of ``system`` from its settings (``None`` if photon noise is off).

    Parameters
    ----------
    system : curvao.system.System
        The system (its ``source`` settings, pupil area, sub-apertures, field stop, and
        its frame rate ``system.rate_hz``).
    magnitude : float, optional
        Star magnitude; default ``source.magnitude``.
    zero_point_per : {"m2", "aperture"}, optional
        Reading of the zero point; default ``source.zero_point_per``.
    """
    src = system.settings.source
    if not src.photon_noise:
        return None
    star, sky = photon_budget(
        float(src.magnitude if magnitude is None else magnitude),
        src.sky_magnitude,
        src.zero_point,
        str(src.zero_point_per if zero_point_per is None else zero_point_per),
        src.throughput,
        system.pupil_area,
        system.n_act,
        system.settings.wfs.field_stop_arcsec,
        system.rate_hz,
    )
    return PhotonNoise(star, sky)
