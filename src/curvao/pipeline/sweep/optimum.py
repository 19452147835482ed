"""The optimum of the Sec. 3 sweep: the best (defocus, gain) per seeing and the
constant-defocus curves of Fig. 2.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from curvao.control.bank import snap
from curvao.store.schema import require

__all__ = [
    "POLICIES",
    "SWEEP_VARIABLES",
    "constant_defocus_curves",
    "optimum",
]

#: Variables (and dims) the fits read from ``results/sweep.zarr``.
SWEEP_VARIABLES: dict[str, tuple[str, ...]] = {"strehl": ("seeing", "defocus", "gain")}
#: Constant-defocus policies, in the order of the ``policy`` coordinate.
POLICIES: tuple[str, ...] = ("minimum", "mean", "maximum")

_SEEING = {"units": "arcsec", "long_name": "seeing FWHM at 0.5 um"}


def _strehl_array(sweep: xr.Dataset) -> np.ndarray:
    return np.asarray(sweep["strehl"].transpose("seeing", "defocus", "gain").values, dtype=float)


def _masked_argmax(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Argmax over the last axis of the finite entries, and whether there was any.

    Returns
    -------
    index : ndarray of int
        Position of the first largest finite value (0 where there is none).
    found : ndarray of bool
    """
    finite = np.isfinite(values)
    idx = np.argmax(np.where(finite, values, -np.inf), axis=-1)
    return idx, finite.any(axis=-1)


def _best_gain(sweep: xr.Dataset, defocus: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Best finite Strehl over the gain, and that gain, at one defocus per seeing.

    ``defocus`` (seeing,) must hold sweep grid values or NaN.
    """
    strehl = _strehl_array(sweep)
    grid = np.asarray(sweep["defocus"].values, dtype=float)
    gains = np.asarray(sweep["gain"].values, dtype=float)
    d = np.asarray(defocus, dtype=float)
    ok = np.isfinite(d)
    j = np.argmin(np.abs(np.nan_to_num(d, nan=0.0)[:, None] - grid[None, :]), axis=1)
    rows = strehl[np.arange(strehl.shape[0]), j]  # (seeing, gain)
    k, found = _masked_argmax(rows)
    found &= ok
    best = np.where(found, rows[np.arange(rows.shape[0]), k], np.nan)
    return best, np.where(found, gains[k], np.nan)


def optimum(sweep: xr.Dataset) -> xr.Dataset:
    """Best (defocus, gain) per seeing: the highest finite Strehl of the sweep.

    Parameters
    ----------
    sweep : xarray.Dataset
        With ``strehl`` (seeing, defocus, gain) and those coordinates.

    Returns
    -------
    xarray.Dataset
        ``l0`` [m], ``g0`` [1], ``strehl_optimum`` [1], all (seeing); NaN for a seeing
        without any finite Strehl.
    """
    require(sweep, "sweep dataset", SWEEP_VARIABLES, ordered=False)
    strehl = _strehl_array(sweep)
    ns, nd, ng = strehl.shape
    idx, found = _masked_argmax(strehl.reshape(ns, nd * ng))
    defocus = np.asarray(sweep["defocus"].values, dtype=float)
    gains = np.asarray(sweep["gain"].values, dtype=float)
    best = strehl.reshape(ns, -1)[np.arange(ns), idx]
    seeing = sweep["seeing"]
    return xr.Dataset(
        {
            "l0": (
                "seeing",
                np.where(found, defocus[idx // ng], np.nan),
                {"units": "m", "long_name": "optimal defocus distance l0 (best sweep Strehl)"},
            ),
            "g0": (
                "seeing",
                np.where(found, gains[idx % ng], np.nan),
                {"units": "1", "long_name": "integrator gain at the optimum"},
            ),
            "strehl_optimum": (
                "seeing",
                np.where(found, best, np.nan),
                {"units": "1", "long_name": "long-exposure Strehl at the optimum (l0, g0)"},
            ),
        },
        coords={"seeing": ("seeing", seeing.values, dict(seeing.attrs) or dict(_SEEING))},
    )


def constant_defocus_curves(sweep: xr.Dataset, l0) -> xr.Dataset:
    """Strehl vs seeing for a defocus held at the minimum, mean and maximum of ``l0``.

    Parameters
    ----------
    sweep : xarray.Dataset
        With ``strehl`` (seeing, defocus, gain).
    l0 : array_like or xarray.DataArray, shape (seeing,)
        Optimal defocus per seeing [m] (:func:`optimum`); NaN entries are ignored.

    Returns
    -------
    xarray.Dataset
        ``constant_defocus`` (policy) [m]: min / mean / max of the finite ``l0``, each
        snapped to the nearest sweep defocus; ``strehl_constant`` (policy, seeing) [1]:
        the best finite Strehl over the gain at that defocus; ``gain_constant``
        (policy, seeing) [1]: that gain. Coordinate ``policy`` = minimum, mean, maximum.
    """
    require(sweep, "sweep dataset", SWEEP_VARIABLES, ordered=False)
    values = np.asarray(l0, dtype=float)
    if values.shape != (sweep.sizes["seeing"],):
        raise ValueError(f"l0 must have one value per seeing, got shape {values.shape}")
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        raise ValueError("l0 has no finite value: no constant defocus to hold")
    targets = np.array([finite.min(), finite.mean(), finite.max()])
    held = snap(targets, sweep["defocus"].values)
    ns = sweep.sizes["seeing"]
    strehl = np.empty((len(POLICIES), ns))
    gain = np.empty((len(POLICIES), ns))
    for p, d in enumerate(held):
        strehl[p], gain[p] = _best_gain(sweep, np.full(ns, d))
    seeing = sweep["seeing"]
    return xr.Dataset(
        {
            "constant_defocus": (
                "policy",
                held,
                {
                    "units": "m",
                    "long_name": "defocus held constant: min / mean / max of l0, snapped to "
                    "the sweep grid",
                },
            ),
            "strehl_constant": (
                ("policy", "seeing"),
                strehl,
                {
                    "units": "1",
                    "long_name": "long-exposure Strehl at the constant defocus, gain "
                    "re-optimised per seeing",
                },
            ),
            "gain_constant": (
                ("policy", "seeing"),
                gain,
                {"units": "1", "long_name": "best gain at the constant defocus"},
            ),
        },
        coords={
            "policy": (
                "policy",
                np.array(POLICIES, dtype=object),  # variable-length strings in Zarr v3
                {"units": "1", "long_name": "constant-defocus policy (statistic of l0)"},
            ),
            "seeing": ("seeing", seeing.values, dict(seeing.attrs) or dict(_SEEING)),
        },
    )
