"""The paper's figures, drawn from the pipeline's stores.

Figures are built on :class:`matplotlib.figure.Figure` objects with the Agg canvas, never
through :mod:`matplotlib.pyplot`, so that drawing a figure changes no global state and works
without a display. The plotting functions are pure (datasets in, figure out); only
:func:`save_figure` touches files.

Units: the stores hold SI values (defocus in m, wavelengths in m); seeing is in arcsec at
0.5 um, as in the stores. Wavelengths are shown in um on the figures.
"""

from __future__ import annotations

import math
import os
import uuid
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

__all__ = [
    "FIG2_FITS_VARIABLES",
    "POLICY_STYLES",
    "clipped_edges",
    "format_plus_minus",
    "plot_fig2",
    "save_figure",
]

#: Variables of ``fits.zarr`` that Figure 2 needs.
FIG2_FITS_VARIABLES = (
    "l0",
    "strehl_optimum",
    "constant_defocus",
    "strehl_constant",
    "k2",
    "k2_uncertainty",
    "defocus_eq4",
    "strehl_eq4",
)

#: Line style and colour of each constant-defocus policy (paper Fig. 2: dashed, dotted,
#: dash-dotted for the minimum, mean and maximum of l0).
POLICY_STYLES: dict[str, dict[str, str]] = {
    "minimum": {"linestyle": "--", "color": "tab:blue"},
    "mean": {"linestyle": ":", "color": "tab:green"},
    "maximum": {"linestyle": "-.", "color": "tab:orange"},
}

_OPTIMUM_STYLE = {
    "linestyle": "none",
    "marker": "^",
    "color": "black",
    "markersize": 7,
    "zorder": 3,
}
_EQ4_STYLE = {"linestyle": "-", "color": "tab:red", "linewidth": 2.0}


def format_plus_minus(value: float, uncertainty: float) -> str:
    """Format ``value +- uncertainty`` with the uncertainty rounded to one significant digit.

    Parameters
    ----------
    value, uncertainty : float
        Any unit; NaN gives ``"n/a"`` (value) or the value alone (uncertainty).

    Returns
    -------
    str
        E.g. ``"0.68 ± 0.07"``; ``"0.684"`` when the uncertainty is NaN or zero.
    """
    if not math.isfinite(value):
        return "n/a"
    if not math.isfinite(uncertainty) or uncertainty <= 0:
        return f"{value:.3g}"
    decimals = max(0, -math.floor(math.log10(uncertainty)))
    return f"{value:.{decimals}f} ± {uncertainty:.{decimals}f}"


def _require(ds: xr.Dataset, names: Iterable[str], what: str) -> None:
    missing = [name for name in names if name not in ds.variables]
    if missing:
        raise ValueError(
            f"{what} lacks variable(s) {missing} needed for Figure 2 "
            f"(has: {sorted(str(v) for v in ds.variables)})"
        )


def _scalar(ds: xr.Dataset, name: str) -> float:
    return float(np.asarray(ds[name].values, dtype=float).reshape(()))


def _um(text: str) -> str:
    return text.replace(" um", " µm")


def _axis_label(coord: xr.DataArray, fallback: str) -> str:
    long_name = _um(str(coord.attrs.get("long_name", fallback)))
    units = coord.attrs.get("units")
    return f"{long_name} [{units}]" if units else long_name


def _title(sweep: xr.Dataset) -> str:
    attrs = sweep.attrs
    parts = []
    if "magnitude" in attrs:
        parts.append(f"magnitude {float(attrs['magnitude']):g}")
    if "iterations" in attrs:
        loop = f"{int(attrs['iterations'])} iterations"
        if "rate_hz" in attrs:
            loop += f" at {float(attrs['rate_hz']):g} Hz"
        parts.append(loop)
    sizes = [sweep.sizes[d] for d in ("seeing", "defocus", "gain") if d in sweep.sizes]
    if len(sizes) == 3:
        parts.append(f"grid {sizes[0]} × {sizes[1]} × {sizes[2]} (seeing × l × g)")
    if "realization" in sweep.dims:
        parts.append(f"{sweep.sizes['realization']} realisations")
    title = "Defocus distance versus seeing (paper Fig. 2)"
    if parts:
        title += "\n" + ", ".join(parts)
    if "done" in sweep.variables:
        done_da = sweep["done"]
        if "realization" in done_da.dims:  # realisations > 0 run a window only
            done_da = done_da.sel(realization=0)
        done = np.asarray(done_da.values, dtype=bool)
        if done.size and not done.all():
            title += f"\nsweep incomplete: {done.sum()} of {done.size} (seeing, defocus) tasks done"
    return title


def plot_fig2(sweep: xr.Dataset, fits: xr.Dataset) -> Figure:
    """Figure 2 of the paper: Strehl ratio and defocus distance versus seeing.

    Left panel: long-exposure Strehl ratio at the science wavelength versus seeing. Right
    panel: defocus distance l versus seeing. Triangles: best defocus per seeing (``l0``,
    ``strehl_optimum``); with several realisations, their mean with error bars of one
    standard deviation over realisations (``l0_mean``, ``l0_spread``, ...), the curves
    being those of realisation 0, the one with the full grid. Dashed, dotted, dash-dotted:
    defocus held at the minimum, mean and maximum of l0 with the gain re-optimised per
    seeing (``strehl_constant``; the held distances ``constant_defocus`` are the horizontal
    lines on the right). Solid: defocus prescribed by Eq. 4 from the long-exposure image
    (``defocus_eq4``, ``strehl_eq4``), with k2 in the legend; a thin line on the right shows
    Eq. 4 before snapping to the grid (``defocus_eq4_unsnapped``, or ``k2 * eq4_abscissa``)
    when the store has it.

    Parameters
    ----------
    sweep : xarray.Dataset
        The sweep store (``results/sweep.zarr``): used for its attributes (magnitude,
        iterations, science wavelength), its axes and the ``done`` flags.
    fits : xarray.Dataset
        The fits store (``results/fits.zarr``) with the variables of
        :data:`FIG2_FITS_VARIABLES`. NaN values (unfinished sweep) leave gaps.

    Returns
    -------
    matplotlib.figure.Figure
        Two axes, 10 x 4.6 in, Agg canvas, constrained layout, legend below the panels.

    Raises
    ------
    ValueError
        If ``fits`` lacks a needed variable, has no ``policy`` values minimum/mean/maximum,
        or its seeing grid differs from the sweep's.
    """
    _require(fits, (*FIG2_FITS_VARIABLES, "seeing", "policy"), "fits store")
    spread = None
    if "realization" in fits.dims:
        n_real = fits.sizes["realization"]
        if n_real > 1 and all(f"{n}_spread" in fits for n in ("l0", "strehl_optimum")):
            spread = {n: (fits[f"{n}_mean"], fits[f"{n}_spread"]) for n in ("l0", "strehl_optimum")}
        fits = fits.sel(realization=0, drop=True)
    policies = [str(p) for p in np.asarray(fits["policy"].values)]
    absent = [p for p in POLICY_STYLES if p not in policies]
    if absent:
        raise ValueError(f"fits store has no policy {absent} (policies: {policies})")
    seeing = np.asarray(fits["seeing"].values, dtype=float)
    if "seeing" in sweep.coords:
        sweep_seeing = np.asarray(sweep["seeing"].values, dtype=float)
        if sweep_seeing.shape != seeing.shape or not np.allclose(sweep_seeing, seeing):
            raise ValueError(
                "fits and sweep stores disagree on the seeing grid "
                f"({seeing.size} values in fits, {sweep_seeing.size} in sweep): "
                "the fits store is stale, rebuild it from this sweep"
            )

    fig = Figure(figsize=(10.0, 4.6), layout="constrained")
    FigureCanvasAgg(fig)
    ax_s, ax_l = fig.subplots(1, 2)
    order = np.argsort(seeing)
    x = seeing[order]

    def values(name: str, **sel) -> np.ndarray:
        da = fits[name].sel(sel) if sel else fits[name]
        return np.asarray(da.transpose("seeing").values, dtype=float)[order]

    k2 = format_plus_minus(_scalar(fits, "k2"), _scalar(fits, "k2_uncertainty"))
    if "k2_spread" in fits and math.isfinite(_scalar(fits, "k2_spread")):
        k2 += f", sd {_scalar(fits, 'k2_spread'):.2g} over realisations"
    handles: list[Line2D] = []

    # Triangles: best defocus per seeing.
    if spread is None:
        (h,) = ax_s.plot(
            x, values("strehl_optimum"), label="best l and g per seeing (l0)", **_OPTIMUM_STYLE
        )
        ax_l.plot(x, values("l0"), **_OPTIMUM_STYLE)
    else:
        label = f"best l and g per seeing (l0): mean ± sd of {n_real} realisations"
        for ax, name in ((ax_s, "strehl_optimum"), (ax_l, "l0")):
            mean, sd = (
                np.asarray(v.transpose("seeing").values, float)[order] for v in spread[name]
            )
            h = ax.errorbar(x, mean, yerr=sd, capsize=3, label=label, **_OPTIMUM_STYLE)
    handles.append(h)

    # Constant defocus at the minimum / mean / maximum of l0, gain re-optimised.
    for policy, style in POLICY_STYLES.items():
        held = float(fits["constant_defocus"].sel(policy=policy).values)
        held_text = f"{held:.2f} m" if math.isfinite(held) else "n/a"
        label = f"l held at {policy} of l0 = {held_text}"
        (h,) = ax_s.plot(x, values("strehl_constant", policy=policy), label=label, lw=2, **style)
        ax_l.plot(x, np.full_like(x, held), lw=2, **style)
        handles.append(h)

    # Solid: defocus from the long-exposure image (Eq. 4).
    label = f"l from long-exposure image, Eq. 4 (k2 = {k2})"
    (h,) = ax_s.plot(x, values("strehl_eq4"), label=label, **_EQ4_STYLE)
    ax_l.plot(x, values("defocus_eq4"), **_EQ4_STYLE)
    handles.append(h)
    raw = None
    if "defocus_eq4_unsnapped" in fits.variables:
        raw = values("defocus_eq4_unsnapped")
    elif "eq4_abscissa" in fits.variables:
        raw = _scalar(fits, "k2") * values("eq4_abscissa")
    if raw is not None:
        (h,) = ax_l.plot(
            x, raw, color=_EQ4_STYLE["color"], lw=0.8, alpha=0.6, label="Eq. 4 before snapping"
        )
        handles.append(h)

    seeing_coord = fits["seeing"]
    xlabel = _axis_label(seeing_coord, "seeing FWHM at 0.5 um")
    if "units" not in seeing_coord.attrs:
        xlabel += " [arcsec]"
    wavelength = sweep.attrs.get("science_wavelength_m")
    strehl_label = "long-exposure Strehl ratio"
    if wavelength is not None:
        strehl_label += f" at {float(wavelength) * 1e6:.2f} µm"
    ax_s.set(xlabel=xlabel, ylabel=strehl_label, ylim=(0.0, 1.0))
    ax_s.set_title("Strehl ratio (gain optimised per seeing on every curve)", fontsize=11)
    defocus_label = "defocus distance l [m]"
    if "defocus" in sweep.coords:
        defocus_label = _axis_label(sweep["defocus"], "defocus distance l")
    ax_l.set(xlabel=xlabel, ylabel=defocus_label)
    ax_l.set_title("Defocus distance", fontsize=11)
    top = [np.nanmax(np.r_[values("l0"), values("defocus_eq4"), 0.0])]
    if "defocus" in sweep.coords and sweep.sizes.get("defocus", 0):
        top.append(float(np.max(sweep["defocus"].values)))
    ax_l.set_ylim(0.0, 1.05 * max(max(top), 1e-3))
    if x.size:
        pad = 0.03 * max(float(x[-1] - x[0]), 0.1)
        for ax in (ax_s, ax_l):
            ax.set_xlim(float(x[0]) - pad, float(x[-1]) + pad)
    for ax in (ax_s, ax_l):
        ax.grid(True, alpha=0.3)
    fig.legend(handles=handles, loc="outside lower center", ncol=2, fontsize=9, frameon=False)
    fig.suptitle(_title(sweep), fontsize=11)
    return fig


def _atomic_savefig(fig: Figure, path: Path, fmt: str, **kwargs) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:8]}")
    try:
        fig.savefig(tmp, format=fmt, **kwargs)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def save_figure(
    fig: Figure,
    png_path: str | os.PathLike,
    pdf_path: str | os.PathLike,
    metadata: Mapping[str, str] | None = None,
) -> None:
    """Write a figure as PNG (150 dpi) and PDF, each atomically (temporary file, rename).

    The saved area is the figure's drawn contents with a 0.1 in margin (``bbox_inches=
    "tight"``), so that a title or legend wider than the figure is never cut off: the
    file may be larger than the figure's nominal size.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure.
    png_path, pdf_path : str or os.PathLike
        Targets; parent directories are created.
    metadata : mapping, optional
        ``Title`` and ``Description`` texts (e.g. provenance of the stores drawn from),
        written into the PNG text chunks and the PDF document information (``Description``
        becomes the PDF ``Subject``). The PDF carries no creation date, so the same figure
        gives the same file.
    """
    meta = dict(metadata or {})
    png_meta = {k: meta[k] for k in ("Title", "Description") if k in meta}
    pdf_meta: dict[str, str | None] = {"CreationDate": None}
    if "Title" in meta:
        pdf_meta["Title"] = meta["Title"]
    if "Description" in meta:
        pdf_meta["Subject"] = meta["Description"]
    tight = {"bbox_inches": "tight", "pad_inches": 0.1}
    _atomic_savefig(fig, Path(png_path), "png", dpi=150, metadata=png_meta, **tight)
    _atomic_savefig(fig, Path(pdf_path), "pdf", metadata=pdf_meta, **tight)


def clipped_edges(image: np.ndarray, margin: int = 2) -> list[str]:
    """Sides of a rendered figure where something is drawn right at the edge.

    A title, legend or label cut off by the canvas leaves ink in the outermost pixels;
    a figure written by :func:`save_figure` has a blank margin on every side.

    Parameters
    ----------
    image : ndarray, shape (rows, columns, channels)
        The image, e.g. ``matplotlib.image.imread`` of a PNG (values in 0..1 or 0..255).
    margin : int
        Width of the border checked on each side [pixels].

    Returns
    -------
    list of str
        The sides (``"top"``, ``"bottom"``, ``"left"``, ``"right"``) whose border holds
        a pixel that differs from the image's top-left corner (the background).
    """
    img = np.asarray(image, dtype=float)
    if img.ndim == 2:
        img = img[..., None]
    background = img[0, 0]
    ink = np.any(np.abs(img - background) > 1e-3 * max(float(img.max()), 1.0), axis=-1)
    borders = {
        "top": ink[:margin, :],
        "bottom": ink[-margin:, :],
        "left": ink[:, :margin],
        "right": ink[:, -margin:],
    }
    return [side for side, border in borders.items() if border.any()]
