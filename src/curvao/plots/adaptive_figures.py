"""The paper's Sec. 4 figures (3 to 6), drawn from ``results/adaptive.zarr`` only.

Like :mod:`curvao.plots.sweep_figures`, every function builds a :class:`matplotlib.figure.Figure` on
the Agg canvas without :mod:`matplotlib.pyplot` and is pure (dataset in, figure out);
:func:`curvao.plots.sweep_figures.save_figure` writes the files.

* :func:`plot_fig3`: the seeing sequences the scenarios used, and the recorded seeing
  file(s) next to them when a scenario replays one (the paper's Fig. 3 shows DIMM and
  MASS recordings; no recording ships with curvao).
* :func:`plot_magnitude_scan`: not in the paper; from ``results/magnitude_scan.zarr``
  (:mod:`curvao.pipeline.adaptive.magnitude_scan`): left, the average Strehl gained by adjusting the
  defocus (adjusted - held) against the star photons per sub-aperture per frame (log
  axis), one curve per zero-point reading, each point labelled with its magnitude;
  right, the average Strehl of both modes. Error bars: +- one standard deviation over
  the realisations.
* :func:`plot_scenario_figure`: Figs. 4-6 for the scenario(s) whose ``figure``
  coordinate is 4, 5 or 6. Left: running-average Strehl at the imaging wavelength with
  the defocus adjusted (solid) and held at its initial value (dotted), seeing / 2 as
  circles. Right: the defocus in use, seeing as circles. One colour per star magnitude
  (Fig. 6: 5 black, 9 magenta, 11 blue, as in the paper). The paper's Fig. 6 has only
  the left panel; the right one is added to show what the controller did. With several
  realisations the lines are the mean over realisations and the shaded bands +- one
  standard deviation; the legend gives the final average Strehl as mean +- sd.

Units: seeing in arcsec at 0.5 um, defocus in m, time in s, as in the store.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import xarray as xr
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from curvao.plots.sweep_figures import format_plus_minus

__all__ = [
    "ADAPTIVE_VARIABLES",
    "MAGNITUDE_COLOURS",
    "description",
    "plot_fig3",
    "plot_magnitude_scan",
    "plot_scenario_figure",
]

#: Variables of ``adaptive.zarr`` the figures need.
ADAPTIVE_VARIABLES = (
    "seeing",
    "seeing_step",
    "defocus",
    "strehl_running",
    "strehl_final",
    "initial_defocus",
    "gain",
    "iterations",
)

#: Variables of ``magnitude_scan.zarr`` the scan figure needs.
SCAN_FIGURE_VARIABLES = (
    "strehl_gained_mean",
    "strehl_gained_spread",
    "strehl_final_mean",
    "strehl_final_spread",
    "photons_per_subaperture",
)
#: Colour and marker per zero-point reading in the scan figure.
ZERO_POINT_STYLE: dict[str, tuple[str, str]] = {
    "m2": ("tab:blue", "o"),
    "aperture": ("tab:red", "s"),
}
_ZERO_POINT_LABEL = {"m2": "zero point per m² (Table 1)", "aperture": "per aperture (YAO)"}

#: Line colour per star magnitude (paper Fig. 6); other magnitudes take the tab10 cycle.
MAGNITUDE_COLOURS: dict[float, str] = {5.0: "black", 9.0: "magenta", 11.0: "blue"}
_CYCLE = ("tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:cyan")
_PAPER_TITLES = {
    4: "seeing rising during the run",
    5: "seeing changing at random",
    6: "random seeing, star magnitudes",
}
_CIRCLE = {"marker": "o", "markersize": 3.5, "fillstyle": "none", "linestyle": "none", "lw": 0.6}


def _require(ds: xr.Dataset, names: Iterable[str], what: str) -> None:
    missing = [name for name in names if name not in ds.variables]
    if missing:
        raise ValueError(
            f"{what} lacks variable(s) {missing} (has: {sorted(str(v) for v in ds.variables)})"
        )


def _colour(magnitude: float, k: int) -> str:
    return MAGNITUDE_COLOURS.get(float(magnitude), _CYCLE[k % len(_CYCLE)])


def _with_realization(ds: xr.Dataset) -> xr.Dataset:
    """The store with a ``realization`` dimension (a store without one is one realisation)."""
    if "realization" in ds.dims:
        return ds
    return ds.expand_dims(realization=[0])


def _mean_sd(values: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Mean over axis 0 and the sample standard deviation (None for one realisation)."""
    values = np.asarray(values, dtype=float)
    mean = np.mean(values, axis=0)
    return mean, (np.std(values, axis=0, ddof=1) if values.shape[0] > 1 else None)


def _step_seconds(ds: xr.Dataset) -> float:
    return float(ds.attrs["iterations_per_seeing"]) / float(ds.attrs["rate_hz"])


def description(ds: xr.Dataset, name: str = "adaptive.zarr") -> str:
    """Provenance line of a store for the figure metadata."""
    a = ds.attrs
    return (
        f"{name}: curvao {a.get('curvao_version')}, config_hash {a.get('config_hash')}, "
        f"stage_hash {a.get('stage_hash')}, seed {a.get('seed')}, created {a.get('created_utc')}"
    )


def plot_fig3(ds: xr.Dataset) -> Figure:
    """Figure 3: the seeing sequences of the scenarios (and recorded files, if any).

    Left: the seeing of every step against time, one line per configured scenario
    (``base_scenario``; magnitudes of one scenario share the sequence). Right, only
    when the store holds recordings (``recording_time``, ``recording_seeing``): each
    recorded file's samples against time since its first sample, in minutes.

    Parameters
    ----------
    ds : xarray.Dataset
        ``results/adaptive.zarr``.

    Returns
    -------
    matplotlib.figure.Figure
    """
    _require(ds, ("seeing_step", "base_scenario"), "adaptive store")
    has_rec = "recording_seeing" in ds.variables and ds.sizes.get("recording", 0) > 0
    fig = Figure(figsize=(10.0 if has_rec else 6.4, 4.4), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2 if has_rec else 1, squeeze=False)[0]
    ax = axes[0]
    step_s = _step_seconds(ds)
    bases = [str(b) for b in ds["base_scenario"].values]
    seen: list[str] = []
    colours: dict[str, str] = {}
    for i, base in enumerate(bases):
        if base in seen:
            continue
        seen.append(base)
        steps = np.asarray(ds["seeing_step"].values[i], dtype=float)
        steps = steps[np.isfinite(steps)]
        t = np.arange(steps.size + 1) * step_s
        kind = str(ds["sequence"].values[i]) if "sequence" in ds.coords else ""
        label = f"{base} ({kind})" if kind else base
        colour = colours[base] = f"C{len(seen) - 1}"
        dash = ("-", "--", "-.", ":")[(len(seen) - 1) % 4]
        ax.stairs(steps, t, lw=1.8, label=label, baseline=None, color=colour, linestyle=dash)
        ax.plot(t[:-1] + step_s / 2, steps, "o", ms=3, color=colour)
    ax.set(
        xlabel="time since the loop start [s]",
        ylabel="seeing FWHM at 0.5 µm [arcsec]",
        ylim=(0.0, None),
    )
    title = f"Seeing sequences used ({step_s:g} s per step)"
    if ds.sizes.get("realization", 1) > 1:
        title += f",\nthe same in all {ds.sizes['realization']} realisations"
    ax.set_title(title, fontsize=11)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=9)
    if has_rec:
        ax_r = axes[1]
        for j, name in enumerate(ds["recording"].values):
            t = np.asarray(ds["recording_time"].values[j], dtype=float)
            s = np.asarray(ds["recording_seeing"].values[j], dtype=float)
            ok = np.isfinite(t) & np.isfinite(s)
            ax_r.plot(
                t[ok] / 60.0,
                s[ok],
                ".",
                ms=5,
                color=colours.get(str(name), f"C{j}"),
                label=f"{name}: {ok.sum()} samples",
            )
        ax_r.set(
            xlabel="time since the first sample [min]",
            ylabel="recorded seeing at 0.5 µm [arcsec]",
            ylim=(0.0, None),
        )
        ax_r.set_title("Recorded seeing file(s)", fontsize=11)
        ax_r.grid(True, alpha=0.3)
        ax_r.legend(fontsize=9)
    fig.suptitle("Seeing at 0.5 µm during the Sec. 4 runs (paper Fig. 3)", fontsize=11)
    return fig


def _scenario_indices(ds: xr.Dataset, figure: int) -> list[int]:
    if "figure" not in ds.coords:
        raise ValueError("adaptive store has no 'figure' coordinate")
    idx = [i for i, f in enumerate(np.asarray(ds["figure"].values)) if int(f) == int(figure)]
    if not idx:
        raise ValueError(
            f"no scenario of the adaptive store is marked for Figure {figure} "
            f"(set 'figure: {figure}' on a scenario of adaptive.scenarios)"
        )
    return idx


def plot_scenario_figure(ds: xr.Dataset, figure: int) -> Figure:
    """Figures 4, 5 or 6: Strehl and defocus against iteration, adjusted vs held.

    Parameters
    ----------
    ds : xarray.Dataset
        ``results/adaptive.zarr`` (see :data:`ADAPTIVE_VARIABLES`).
    figure : int
        Draw the scenario runs whose ``figure`` coordinate equals it.

    Returns
    -------
    matplotlib.figure.Figure
        Two axes (Strehl, defocus), legend below; x: iteration, top axis: time [s].
        Lines: mean over realisations; bands (several realisations): +- one sd.

    Raises
    ------
    ValueError
        If a variable is missing or no scenario is marked for ``figure``.
    """
    _require(ds, ADAPTIVE_VARIABLES, "adaptive store")
    ds = _with_realization(ds)
    n_real = ds.sizes["realization"]
    idx = _scenario_indices(ds, figure)
    modes = [str(m) for m in ds["mode"].values]
    if "adjusted" not in modes or "held" not in modes:
        raise ValueError(f"adaptive store has modes {modes}, expected 'adjusted' and 'held'")
    rate = float(ds.attrs["rate_hz"])
    # the legend below has one column per run (each ~4.2 in wide at font size 9)
    fig = Figure(figsize=(max(10.0, 4.2 * len(idx)), 4.8), layout="constrained")
    FigureCanvasAgg(fig)
    ax_s, ax_l = fig.subplots(1, 2)
    handles: list[Line2D] = []
    names = [str(n) for n in ds["scenario"].values]
    seeing_handle: Line2D | None = None
    for k, i in enumerate(idx):
        n = int(ds["iterations"].values[i])
        it = np.arange(n)
        mag = float(ds["magnitude"].values[i]) if "magnitude" in ds.coords else float("nan")
        colour = _colour(mag, k)
        tag = f"m = {mag:g}" if len(idx) > 1 else names[i]
        for mode, style in (("adjusted", "-"), ("held", ":")):
            run = ds.isel(scenario=i).sel(mode=mode).transpose("realization", ...)
            running, running_sd = _mean_sd(run["strehl_running"].values[:, :n])
            defocus, defocus_sd = _mean_sd(run["defocus"].values[:, :n])
            final, final_sd = _mean_sd(run["strehl_final"].values)
            average = f"{final:.2f}" if final_sd is None else format_plus_minus(final, final_sd)
            if mode == "adjusted":
                label = f"{tag}: adjusted, average {average}"
            else:
                held = np.unique(np.round(ds["initial_defocus"].isel(scenario=i).values, 6))
                at = f"{held[0]:.1f}" if held.size == 1 else f"{held.min():.1f}-{held.max():.1f}"
                label = f"{tag}: held at {at} m, average {average}"
            (h,) = ax_s.plot(it, running, style, color=colour, lw=1.8, label=label)
            ax_l.plot(it, defocus, style, color=colour, lw=1.4 if mode == "adjusted" else 1.8)
            for ax, mean, sd in ((ax_s, running, running_sd), (ax_l, defocus, defocus_sd)):
                if sd is not None:
                    ax.fill_between(it, mean - sd, mean + sd, color=colour, alpha=0.15, lw=0)
            handles.append(h)
        if seeing_handle is None:
            seeing_it = np.asarray(ds["seeing"].values[i][:n], dtype=float)
            every = max(1, n // 70)
            (seeing_handle,) = ax_s.plot(
                it[::every], seeing_it[::every] / 2, color="tab:gray", label="seeing / 2 [arcsec]",
                **_CIRCLE,
            )  # fmt: skip
            ax_l.plot(it[::every], seeing_it[::every], color="tab:gray", **_CIRCLE)
    if seeing_handle is not None and len(idx) == 1:  # several: one legend column per run
        handles.append(seeing_handle)
    wavelength = ds.attrs.get("science_wavelength_m")
    strehl_label = "Strehl ratio"
    if wavelength is not None:
        strehl_label += f" at {float(wavelength) * 1e6:.2f} µm"
    xlabel = f"iteration ({rate:g} Hz)"
    ax_s.set(xlabel=xlabel, ylabel=f"{strehl_label}, average since the start", ylim=(0.0, 1.0))
    ax_s.set_title("Average Strehl ratio (circles: seeing / 2 [arcsec])", fontsize=11)
    top = np.nanmax(
        np.r_[ds["defocus"].isel(scenario=idx).values.ravel(), ds["seeing"].values[idx].ravel()]
    )
    ax_l.set(
        xlabel=xlabel,
        ylabel="defocus distance l [m]",
        ylim=(0.0, 1.08 * float(top)),
    )
    ax_l.set_title("Defocus distance (circles: seeing [arcsec])", fontsize=11)
    for ax in (ax_s, ax_l):
        ax.grid(True, alpha=0.3)
        ax.secondary_xaxis("top", functions=(lambda i: i / rate, lambda t: t * rate)).set_xlabel(
            "time [s]"
        )
    k3 = ds.attrs.get("k3")
    parts = []
    if k3 is not None:
        text = f"k3 = {format_plus_minus(float(k3), float(ds.attrs.get('k3_uncertainty', 0)))}"
        spread = float(ds.attrs.get("k3_spread", float("nan")))
        if np.isfinite(spread):
            text += f" (sd {spread:.2g} over realisations)"
        parts.append(text)
    gains = sorted({float(ds["gain"].values[i]) for i in idx})
    parts.append("gain " + ", ".join(f"{g:g}" for g in gains))
    mags = (
        sorted({float(ds["magnitude"].values[i]) for i in idx}) if "magnitude" in ds.coords else []
    )
    if len(mags) == 1:
        parts.append(f"magnitude {mags[0]:g}")
    init = (
        sorted({float(ds["initial_seeing"].values[i]) for i in idx})
        if "initial_seeing" in ds.coords
        else []
    )
    if init:
        parts.append(
            "initial defocus from a long exposure at " + ", ".join(f'{s:g}"' for s in init)
        )
    if n_real > 1:
        parts.append(f"mean ± sd of {n_real} realisations")
    title = f"Paper Fig. {figure}: {_PAPER_TITLES.get(int(figure), 'scenario')}"
    lines = [title, "; ".join(parts[:3])] + (["; ".join(parts[3:])] if parts[3:] else [])
    fig.suptitle("\n".join(lines), fontsize=11)
    ncol = 2 if len(idx) == 1 else len(idx)
    fig.legend(handles=handles, loc="outside lower center", ncol=ncol, fontsize=9, frameon=False)
    return fig


def plot_magnitude_scan(ds: xr.Dataset) -> Figure:
    """The magnitude scan: Strehl gained by adjusting the defocus against the photon budget.

    Parameters
    ----------
    ds : xarray.Dataset
        ``results/magnitude_scan.zarr`` (see :data:`SCAN_FIGURE_VARIABLES`).

    Returns
    -------
    matplotlib.figure.Figure
        Left: ``strehl_gained_mean`` against ``photons_per_subaperture`` (log x), error
        bars ``strehl_gained_spread``, one curve per zero point, magnitudes labelled.
        Right: ``strehl_final_mean`` adjusted (solid) and held (dotted), error bars
        ``strehl_final_spread``.
    """
    _require(ds, SCAN_FIGURE_VARIABLES, "magnitude-scan store")
    n_real = ds.sizes.get("realization", 1)
    fig = Figure(figsize=(11.0, 4.8), layout="constrained")
    FigureCanvasAgg(fig)
    ax_g, ax_s = fig.subplots(1, 2)
    ax_g.axhline(0.0, color="tab:gray", lw=0.8)
    mags = np.asarray(ds["magnitude"].values, dtype=float)

    def bars(spread: np.ndarray) -> np.ndarray | None:
        return spread if np.isfinite(spread).any() else None

    for k, zp in enumerate(str(z) for z in ds["zero_point"].values):
        colour, marker = ZERO_POINT_STYLE.get(zp, (_CYCLE[k % len(_CYCLE)], "D"))
        one = ds.sel(zero_point=zp)
        x = np.asarray(one["photons_per_subaperture"].values, dtype=float)
        order = np.argsort(x)
        x = x[order]
        gained = np.asarray(one["strehl_gained_mean"].values, dtype=float)[order]
        spread = np.asarray(one["strehl_gained_spread"].values, dtype=float)[order]
        label = f"{_ZERO_POINT_LABEL.get(zp, zp)}"
        ax_g.errorbar(
            x, gained, yerr=bars(spread), color=colour, marker=marker, capsize=3, lw=1.4,
            label=label,
        )  # fmt: skip
        for xi, yi, m in zip(x, gained, mags[order], strict=True):
            ax_g.annotate(
                f"{m:g} mag", (xi, yi), xytext=(4, 5), textcoords="offset points", fontsize=8,
                color=colour,
            )  # fmt: skip
        for mode, style in (("adjusted", "-"), ("held", ":")):
            final = one.sel(mode=mode)
            ax_s.errorbar(
                x,
                np.asarray(final["strehl_final_mean"].values, dtype=float)[order],
                yerr=bars(np.asarray(final["strehl_final_spread"].values, dtype=float)[order]),
                color=colour, marker=marker, linestyle=style, capsize=3, lw=1.4,
                label=f"{zp}: {mode}",
            )  # fmt: skip
    rate = ds.attrs.get("rate_hz")
    xlabel = "star photons per sub-aperture per frame"
    if rate is not None:
        xlabel += f" ({float(rate):g} Hz, both images)"
    ax_g.set(xscale="log", xlabel=xlabel, ylabel="average Strehl, adjusted − held")
    ax_g.set_title("Strehl gained by adjusting the defocus (labels: magnitude)", fontsize=11)
    ax_s.set(xscale="log", xlabel=xlabel, ylabel="average Strehl over the run", ylim=(0, None))
    ax_s.set_title("Average Strehl, adjusted (solid) and held (dotted)", fontsize=11)
    for ax in (ax_g, ax_s):
        ax.grid(True, alpha=0.3, which="both")
        ax.legend(fontsize=9)
    wavelength = ds.attrs.get("science_wavelength_m")
    at = f" at {float(wavelength) * 1e6:.2f} µm" if wavelength is not None else ""
    bars_text = f"error bars ± sd over {n_real} realisations" if n_real > 1 else "1 realisation"
    k3 = ds.attrs.get("k3")
    k3_text = "" if k3 is None else f"; k3 = {float(k3):.3g}"
    fig.suptitle(
        f"Magnitude scan of scenario {ds.attrs.get('scenario', '?')!r}: Strehl{at}\n"
        f"{bars_text}{k3_text}",
        fontsize=11,
    )
    return fig
