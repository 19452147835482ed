"""What a stage requires of the stores it reads: variables with their dimensions, and the
stored system loaded back into a :class:`curvao.system.System`.
"""

from __future__ import annotations

import os
from pathlib import Path

import xarray as xr

from curvao.config.settings import Settings
from curvao.store.zarr_io import open_store
from curvao.system import System

#: Variables (and their dims) :func:`load_system` needs in a system store.
SYSTEM_VARIABLES: dict[str, tuple[str, ...]] = {
    "pupil": ("y", "x"),
    "influence": ("actuator", "y", "x"),
    "screen": ("screen_y", "screen_x"),
}


def require(
    ds: xr.Dataset,
    path: str | os.PathLike,
    variables: dict[str, tuple[str, ...]],
    ordered: bool = True,
) -> None:
    """Check that a dataset holds the variables a stage reads, with the right dimensions.

    Parameters
    ----------
    ds : xarray.Dataset
        The opened store.
    path : str or path-like
        Where ``ds`` came from (used in the error message only).
    variables : dict
        ``{name: dims}``: each ``name`` must be a data variable of ``ds`` whose
        dimensions are exactly ``dims``, and each of those dimensions must have a
        coordinate.
    ordered : bool
        Require the dimensions in the order given (for code that uses ``.values``);
        False accepts any order (for code that selects by dimension name).

    Raises
    ------
    ValueError
        Naming the store path, the variable and what was expected and found.
    """
    for name, dims in variables.items():
        if name not in ds.data_vars:
            raise ValueError(
                f"{path}: variable {name!r} is missing (expected dims {tuple(dims)}; "
                f"found variables {sorted(map(str, ds.data_vars))})"
            )
        found = tuple(map(str, ds[name].dims))
        same = found == tuple(dims) if ordered else sorted(found) == sorted(dims)
        if not same:
            order = "" if ordered else " (in any order)"
            raise ValueError(
                f"{path}: variable {name!r} has dims {found}, expected {tuple(dims)}{order}"
            )
        for dim in dims:
            if dim not in ds.coords:
                raise ValueError(
                    f"{path}: variable {name!r} has dimension {dim!r} but the store has no "
                    f"{dim!r} coordinate"
                )


def load_system(path: str | os.PathLike, settings: Settings) -> System:
    """Open a system store, check it (:data:`SYSTEM_VARIABLES`) and build the :class:`System`.

    Parameters
    ----------
    path : str or path-like
        ``results/system.zarr``.
    settings : Settings
        The configuration.
    """

    ds = open_store(Path(path))
    try:
        require(ds, path, SYSTEM_VARIABLES)
        return System.from_dataset(ds.load(), settings)
    finally:
        ds.close()
