"""Command-matrix bank: one interaction / command matrix per defocus distance."""

from __future__ import annotations

import numpy as np
import xarray as xr

from curvao.config.settings import Settings
from curvao.control.interaction import command_matrix, interaction_matrix
from curvao.system import System


def make_bank_entry(
    system: xr.Dataset | System, settings: Settings, defocus_m: float
) -> xr.Dataset:
    """Calibrate the system at one defocus distance.

    Parameters
    ----------
    system : xarray.Dataset or System
        The system (see :func:`curvao.system.make_system_dataset`).
    settings : Settings
        The configuration.
    defocus_m : float
        Defocus distance ``l`` in the f/F beam [m].

    Returns
    -------
    xarray.Dataset
        ``interaction_matrix`` (signal, actuator) [V^-1], ``command_matrix``
        (actuator, signal) [V], ``singular_values`` (mode) [V^-1],
        ``modes_kept``, ``condition_number`` (of the inverted modes, at most
        ``calibration.max_condition``), ``poke_voltage`` (actuator) [V], ``fresnel_grid`` [pixels],
        ``propagation_distance`` [m]; scalar coordinate ``defocus`` [m].
    """
    sys_ = system if isinstance(system, System) else System.from_dataset(system, settings)
    sensor = sys_.sensor(defocus_m)
    cal = settings.calibration
    imat, volts = interaction_matrix(sensor.signal, sys_.phase_per_volt(), cal.poke_rad)
    cmat, sv, kept = command_matrix(imat, cal.max_condition)
    n_sub, n_act = imat.shape
    condition = float(sv[0] / sv[kept - 1])
    return xr.Dataset(
        {
            "interaction_matrix": (
                ("signal", "actuator"),
                imat,
                {"units": "V-1", "long_name": "curvature signal per volt (push-pull, noise-free)"},
            ),
            "command_matrix": (
                ("actuator", "signal"),
                cmat,
                {"units": "V", "long_name": "filtered pseudo-inverse of the interaction matrix"},
            ),
            "singular_values": (
                ("mode",),
                sv,
                {"units": "V-1", "long_name": "singular values of the interaction matrix"},
            ),
            "modes_kept": ((), kept, {"units": "1", "long_name": "modes kept in the inverse"}),
            "condition_number": (
                (),
                condition,
                {
                    "units": "1",
                    "long_name": "largest over smallest singular value of the modes kept",
                },
            ),
            "poke_voltage": (
                ("actuator",),
                volts,
                {"units": "V", "long_name": "calibration push amplitude"},
            ),
            "fresnel_grid": (
                (),
                sensor.n,
                {"units": "pixel", "long_name": "Fresnel propagation grid size"},
            ),
            "propagation_distance": (
                (),
                sensor.z_m,
                {"units": "m", "long_name": "pupil-space Fresnel distance z = f (f - l) / l"},
            ),
        },
        coords={
            "defocus": (
                (),
                float(defocus_m),
                {"units": "m", "long_name": "defocus distance l in the f/60 beam"},
            ),
            "signal": ("signal", np.arange(n_sub), {"units": "1", "long_name": "sub-aperture"}),
            "actuator": ("actuator", np.arange(n_act), {"units": "1", "long_name": "actuator"}),
            "mode": ("mode", np.arange(sv.size), {"units": "1", "long_name": "singular mode"}),
        },
        attrs={
            "title": "curvao command-matrix bank entry",
            "max_condition": cal.max_condition,
            "poke_rad": cal.poke_rad,
        },
    )


def gather_bank(entries: list[xr.Dataset]) -> xr.Dataset:
    """Stack bank entries along a ``defocus`` dimension, sorted by defocus [m]."""
    if not entries:
        raise ValueError("no bank entries to gather")
    entries = sorted(entries, key=lambda e: float(e["defocus"]))
    bank = xr.concat(entries, dim="defocus", combine_attrs="drop_conflicts")
    bank["defocus"].attrs.update(units="m", long_name="defocus distance l in the f/60 beam")
    bank.attrs["title"] = "curvao command-matrix bank"
    return bank


def snap(values, grid, bounds: tuple[float, float] | None = None) -> np.ndarray:
    """Nearest grid value of each value (ties to the smaller one); NaN stays NaN.

    Parameters
    ----------
    values : array_like
        Values to snap, e.g. defocus distances [m].
    grid : array_like
        Allowed values, increasing (the bank's or the sweep's defocus values [m]).
    bounds : (float, float), optional
        Only the grid values within ``[low, high]`` (to 1e-9) are allowed.

    Returns
    -------
    ndarray of float, shape of ``values``

    Raises
    ------
    ValueError
        If no grid value lies within ``bounds``.
    """
    v = np.asarray(values, dtype=float)
    g = np.asarray(grid, dtype=float)
    if bounds is not None:
        kept = g[(g >= bounds[0] - 1e-9) & (g <= bounds[1] + 1e-9)]
        if kept.size == 0:
            raise ValueError(f"no bank defocus within {tuple(bounds)} m (bank: {g.tolist()})")
        g = kept
    idx = np.argmin(np.abs(np.nan_to_num(v, nan=0.0)[..., None] - g), axis=-1)
    return np.where(np.isnan(v), np.nan, g[idx])


def select_defocus(bank: xr.Dataset, defocus_m: float, tol: float = 1e-6) -> xr.Dataset:
    """The bank entry at ``defocus_m`` [m]; ``KeyError`` listing the bank if absent."""
    values = np.asarray(bank["defocus"].values, dtype=float)
    hit = np.flatnonzero(np.abs(values - defocus_m) < tol)
    if hit.size == 0:
        raise KeyError(
            f"defocus {defocus_m} m is not in the bank (has {np.round(values, 3).tolist()})"
        )
    return bank.isel(defocus=int(hit[0]))
