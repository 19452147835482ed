"""Quick looks at a system and its loops: the pupil and its sub-apertures, an influence
function, a PSF, a slice of a sweep.

Each function draws on the axes it is given (e.g. from :func:`matplotlib.pyplot.subplots`
in a notebook) or, without one, on a new :class:`matplotlib.figure.Figure` (Agg canvas, no
global state); it returns the axes. Coordinates come from the arrays' own: metres on the
pupil, arcseconds on the sky.
"""

from __future__ import annotations

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure

__all__ = ["plot_influence_function", "plot_psf", "plot_pupil", "plot_sweep_slice"]


def _axes(ax: Axes | None, size: tuple[float, float] = (4.5, 4.0)) -> Axes:
    if ax is not None:
        return ax
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig.add_subplot()


def _extent(image: xr.DataArray) -> list[float]:
    x, y = image["x"].values, image["y"].values
    hx = (x[1] - x[0]) / 2 if x.size > 1 else 0.5
    hy = (y[1] - y[0]) / 2 if y.size > 1 else 0.5
    return [x[0] - hx, x[-1] + hx, y[0] - hy, y[-1] + hy]


def _label(coord: xr.DataArray, name: str) -> str:
    units = coord.attrs.get("units")
    return f"{name} [{units}]" if units else name


def plot_pupil(subapertures: xr.DataArray, ax: Axes | None = None) -> Axes:
    """The pupil with its sub-apertures, each labelled with its index (and electrode's).

    Parameters
    ----------
    subapertures : xarray.DataArray
        :func:`curvao.simulation.subaperture_image` of a system.
    """
    ax = _axes(ax)
    values = subapertures.values
    n_sub = int(np.nanmax(values)) + 1
    # neighbours in index order differ in colour: a cyclic map stepped by a coprime stride
    shuffled = np.where(np.isnan(values), np.nan, (values * 7) % n_sub)
    ax.imshow(shuffled, origin="lower", extent=_extent(subapertures), cmap="tab20",
              interpolation="nearest")  # fmt: skip
    yy, xx = np.meshgrid(subapertures["y"].values, subapertures["x"].values, indexing="ij")
    for k in range(n_sub):
        inside = values == k
        if inside.any():
            ax.text(xx[inside].mean(), yy[inside].mean(), str(k), ha="center", va="center",
                    fontsize=7)  # fmt: skip
    ax.set_xlabel(_label(subapertures["x"], "x"))
    ax.set_ylabel(_label(subapertures["y"], "y"))
    ax.set_title(f"pupil and its {n_sub} sub-apertures")
    ax.set_aspect("equal")
    return ax


def plot_influence_function(influence: xr.DataArray, ax: Axes | None = None) -> Axes:
    """One electrode's mirror surface per volt (:func:`curvao.simulation.influence_function`),
    in nm, um or mm per volt, whichever keeps the largest value between 1 and 1000."""
    ax = _axes(ax)
    peak = float(np.nanmax(np.abs(influence.values)))
    factor, unit = next(
        ((f, u) for f, u in ((1e9, "nm"), (1e6, "um"), (1e3, "mm")) if peak * f < 1e3),
        (1.0, "m"),
    )
    top = peak * factor
    im = ax.imshow(influence.values * factor, origin="lower", extent=_extent(influence),
                   cmap="RdBu_r", vmin=-top, vmax=top)  # fmt: skip
    ax.figure.colorbar(im, ax=ax, label=f"surface [{unit} V$^{{-1}}$]")
    ax.set_xlabel(_label(influence["x"], "x"))
    ax.set_ylabel(_label(influence["y"], "y"))
    ax.set_title(influence.attrs.get("long_name", "influence function"), fontsize=9)
    ax.set_aspect("equal")
    return ax


def plot_psf(psf: xr.DataArray, ax: Axes | None = None, field_arcsec: float = 1.0,
             dynamic_range: float = 1e5) -> Axes:  # fmt: skip
    """A PSF (:attr:`curvao.simulation.LoopOutcome.psf`) on a log scale.

    Parameters
    ----------
    psf : xarray.DataArray
        Relative to the diffraction-limited peak, coordinates in arcsec.
    field_arcsec : float
        Side of the field shown [arcsec], centred on the optical axis.
    dynamic_range : float
        Ratio of the brightest to the faintest level shown.
    """
    ax = _axes(ax)
    half = field_arcsec / 2
    cut = psf.sel(x=slice(-half, half), y=slice(-half, half))
    top = float(cut.max())
    im = ax.imshow(cut.values.clip(top / dynamic_range), origin="lower", extent=_extent(cut),
                   norm=LogNorm(vmin=top / dynamic_range, vmax=top), cmap="inferno")  # fmt: skip
    ax.figure.colorbar(im, ax=ax, label="intensity / diffraction-limited peak")
    ax.set_xlabel(_label(cut["x"], "x"))
    ax.set_ylabel(_label(cut["y"], "y"))
    wavelength = psf.attrs.get("wavelength_m")
    centre = float(psf.sel(x=0.0, y=0.0, method="nearest"))
    at = f" at {wavelength * 1e6:.2f} um" if wavelength else ""
    ax.set_title(f"long-exposure PSF{at}: peak {centre:.3f}", fontsize=9)
    ax.set_aspect("equal")
    return ax


def plot_sweep_slice(strehl: xr.DataArray, x: str = "defocus", ax: Axes | None = None) -> Axes:
    """Strehl along one coordinate of a sweep, one line per value of the other.

    Parameters
    ----------
    strehl : xarray.DataArray
        Two-dimensional: a sweep's ``strehl`` with every other coordinate selected or
        reduced, e.g. ``ds.strehl.max("gain")`` (the best gain at each point) of
        :func:`curvao.simulation.sweep` or ``results/sweep.zarr``.
    x : str
        The coordinate along the horizontal axis.
    """
    if strehl.ndim != 2 or x not in strehl.dims:
        raise ValueError(
            f"a sweep slice must be 2-D with '{x}' among its dimensions, got dims {strehl.dims}"
        )
    ax = _axes(ax, (5.0, 3.6))
    (other,) = [d for d in strehl.dims if d != x]
    units = strehl[other].attrs.get("units", "")
    for value in strehl[other].values:
        line = strehl.sel({other: value})
        ax.plot(strehl[x].values, line.values, marker="o", label=f"{other} {value:g} {units}")
    ax.set_xlabel(_label(strehl[x], strehl[x].attrs.get("long_name", x)))
    ax.set_ylabel(strehl.attrs.get("long_name", "Strehl"))
    ax.set_ylim(0, None)
    ax.legend(fontsize=8)
    return ax
