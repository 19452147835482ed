"""Figure 2 from synthetic sweep and fits stores (schema of notes/stores.md).

The synthetic stores follow the schema of the Sec. 3 stages but their numbers are made up
(a smooth Strehl surface with a seeing-dependent best defocus); the tests check that the
figure draws exactly the stored values, with the paper's line styles, labels with units and
a legend naming the four kinds of curves, and that unfinished (NaN) values do not break it.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest
import xarray as xr
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from curvao import store
from curvao.config import Settings, load_settings
from curvao.plots.sweep_figures import (
    FIG2_FITS_VARIABLES,
    clipped_edges,
    format_plus_minus,
    plot_fig2,
    save_figure,
)

REPO = Path(__file__).resolve().parents[1]

SEEING = {"units": "arcsec", "long_name": "seeing FWHM at 0.5 um"}
DEFOCUS = {"units": "m", "long_name": "defocus distance l in the f/60 beam"}
GAIN = {"units": "1", "long_name": "integrator gain"}


@pytest.fixture(scope="module")
def settings() -> Settings:
    return load_settings(REPO / "config" / "config.yaml", REPO / "config" / "test.yaml")


def synthetic_sweep(settings: Settings, n_seeing: int = 7) -> xr.Dataset:
    """A sweep store with a made-up smooth Strehl surface (not physics)."""
    seeing = np.round(np.linspace(0.2, 1.4, n_seeing), 9)
    defocus = np.round(np.arange(1, 19) * 0.1, 9)
    gain = np.round(np.arange(1, 11) * 0.1, 9)
    s, lv, g = np.meshgrid(seeing, defocus, gain, indexing="ij")
    best_l = 0.15 + 0.7 * (s - 0.2)
    strehl = np.exp(-0.9 * s ** (5 / 3)) * np.exp(-(((lv - best_l) / 0.6) ** 2))
    strehl *= 1.0 - 0.2 * (g - 0.5) ** 2
    ds = xr.Dataset(
        {
            "strehl": (("seeing", "defocus", "gain"), strehl, {
                "units": "1", "long_name": "long-exposure Strehl ratio at 1.65 um"}),
            "residual_rms": (("seeing", "defocus", "gain"), 1.0 - strehl, {
                "units": "rad", "long_name": "residual phase rms at the sensing wavelength"}),
            "diverged": (("seeing", "defocus", "gain"), strehl < 0.05, {
                "units": "1", "long_name": "loop diverged"}),
            "done": (("seeing", "defocus"), np.ones(s.shape[:2], bool), {
                "units": "1", "long_name": "task finished and written"}),
        },
        coords={
            "seeing": ("seeing", seeing, SEEING),
            "defocus": ("defocus", defocus, DEFOCUS),
            "gain": ("gain", gain, GAIN),
        },
    )  # fmt: skip
    ds.attrs.update(store.provenance(settings, "all"))
    ds.attrs.update(
        iterations=3000,
        discard_iterations=50,
        magnitude=5.0,
        science_wavelength_m=1.65e-6,
        sensing_wavelength_m=0.7e-6,
        rate_hz=1000.0,
    )
    return ds


def synthetic_fits(sweep: xr.Dataset, k2: float = 0.68, k2_unc: float = 0.07) -> xr.Dataset:
    """A fits store computed from a sweep by direct search (independent of
    curvao.pipeline.sweep.fits)."""
    strehl = sweep["strehl"].values
    defocus = sweep["defocus"].values
    gain = sweep["gain"].values
    n_s = strehl.shape[0]
    flat = strehl.reshape(n_s, -1)
    best = np.argmax(flat, axis=1)
    i_l, i_g = np.unravel_index(best, strehl.shape[1:])
    l0 = defocus[i_l]
    held = np.array([l0.min(), l0.mean(), l0.max()])
    held = defocus[np.abs(defocus[None, :] - held[:, None]).argmin(axis=1)]
    j_held = [int(np.flatnonzero(defocus == h)[0]) for h in held]
    strehl_constant = np.array([strehl[:, j, :].max(axis=1) for j in j_held])
    abscissa = l0 / k2 * (1 + 0.05 * np.sin(np.arange(n_s)))
    eq4 = defocus[np.abs(defocus[None, :] - k2 * abscissa[:, None]).argmin(axis=1)]
    j_eq4 = [int(np.flatnonzero(defocus == v)[0]) for v in eq4]
    strehl_eq4 = np.array([strehl[i, j, :].max() for i, j in enumerate(j_eq4)])
    one = {"units": "1"}
    ds = xr.Dataset(
        {
            "l0": ("seeing", l0, {"units": "m", "long_name": "best defocus distance"}),
            "g0": ("seeing", gain[i_g], {**one, "long_name": "best gain"}),
            "strehl_optimum": ("seeing", flat.max(axis=1), {**one, "long_name": "Strehl at l0"}),
            "constant_defocus": ("policy", held, {"units": "m", "long_name": "held defocus"}),
            "strehl_constant": (("policy", "seeing"), strehl_constant, {
                **one, "long_name": "Strehl at the held defocus, best gain"}),
            "eq4_abscissa": ("seeing", abscissa, {"units": "m", "long_name": "Eq. 4 abscissa"}),
            "k2": ((), k2, {**one, "long_name": "Eq. 4 coefficient k2"}),
            "k2_uncertainty": ((), k2_unc, {**one, "long_name": "uncertainty of k2"}),
            "defocus_eq4": ("seeing", eq4, {"units": "m", "long_name": "defocus from Eq. 4"}),
            "strehl_eq4": ("seeing", strehl_eq4, {**one, "long_name": "Strehl at Eq. 4 l"}),
        },
        coords={
            "seeing": ("seeing", sweep["seeing"].values, SEEING),
            "policy": ("policy", np.array(["minimum", "mean", "maximum"], object), {
                "units": "1", "long_name": "constant-defocus policy"}),
        },
    )  # fmt: skip
    ds.attrs.update({k: sweep.attrs[k] for k in store.PROVENANCE_KEYS})
    return ds


@pytest.fixture
def stores(settings):
    sweep = synthetic_sweep(settings)
    return sweep, synthetic_fits(sweep)


def _line_by_label(fig, start: str):
    for handle in fig.legends[0].legend_handles:
        if handle.get_label().startswith(start):
            return handle
    raise AssertionError(f"no legend entry starting with {start!r}")


def test_two_panels_labels_with_units_and_legend(stores):
    sweep, fits = stores
    fig = plot_fig2(sweep, fits)
    axes = fig.get_axes()
    assert len(axes) == 2
    for ax in axes:
        assert "[arcsec]" in ax.get_xlabel() and "0.5 µm" in ax.get_xlabel()
    assert "Strehl" in axes[0].get_ylabel() and "1.65 µm" in axes[0].get_ylabel()
    assert axes[1].get_ylabel().endswith("[m]")
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any(lab.startswith("best l and g per seeing") for lab in labels)
    for policy in ("minimum", "mean", "maximum"):
        assert any(f"held at {policy}" in lab for lab in labels), labels
    assert any("Eq. 4" in lab and "k2 = 0.68 ± 0.07" in lab for lab in labels), labels
    # held distances in the legend are the stored ones
    for policy, held in zip(fits.policy.values, fits.constant_defocus.values, strict=True):
        assert any(f"held at {policy} of l0 = {held:.2f} m" in lab for lab in labels), labels


def test_paper_line_styles(stores):
    sweep, fits = stores
    fig = plot_fig2(sweep, fits)
    assert _line_by_label(fig, "best l").get_marker() == "^"
    assert _line_by_label(fig, "best l").get_linestyle() == "None"
    assert _line_by_label(fig, "l held at minimum").get_linestyle() == "--"
    assert _line_by_label(fig, "l held at mean").get_linestyle() == ":"
    assert _line_by_label(fig, "l held at maximum").get_linestyle() == "-."
    assert _line_by_label(fig, "l from long-exposure").get_linestyle() == "-"


def test_curves_are_the_stored_values(stores):
    sweep, fits = stores
    fig = plot_fig2(sweep, fits)
    ax_s, ax_l = fig.get_axes()
    x = fits.seeing.values

    def has(ax, y, linestyle, marker="None"):
        return any(
            np.allclose(line.get_xdata(), x, equal_nan=True)
            and np.allclose(line.get_ydata(), y, equal_nan=True)
            and line.get_linestyle() == linestyle
            and line.get_marker() == marker
            for line in ax.get_lines()
        )

    assert has(ax_s, fits.strehl_optimum.values, "None", "^")
    assert has(ax_l, fits.l0.values, "None", "^")
    assert has(ax_s, fits.strehl_eq4.values, "-")
    assert has(ax_l, fits.defocus_eq4.values, "-")
    assert has(ax_l, fits.k2.values * fits.eq4_abscissa.values, "-")
    for policy, style in (("minimum", "--"), ("mean", ":"), ("maximum", "-.")):
        sel = fits.sel(policy=policy)
        assert has(ax_s, sel.strehl_constant.values, style)
        assert has(ax_l, np.full(x.shape, float(sel.constant_defocus)), style)
    assert not has(ax_s, fits.strehl_optimum.values, "--")  # the check can fail
    # defocus axis covers the swept grid, Strehl axis the unit interval
    assert ax_l.get_ylim()[1] >= sweep.defocus.values.max()
    assert ax_s.get_ylim() == (0.0, 1.0)


def test_save_png_and_pdf(stores, tmp_path):
    fig = plot_fig2(*stores)
    png, pdf = tmp_path / "figs" / "fig2.png", tmp_path / "figs" / "fig2.pdf"
    meta = {"Title": "Fig. 2", "Description": "config abc"}
    save_figure(fig, png, pdf, metadata=meta)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert pdf.read_bytes()[:5] == b"%PDF-"
    assert png.stat().st_size > 20_000 and pdf.stat().st_size > 5_000
    image = plt.imread(png)
    rows, cols = image.shape[:2]  # 150 dpi, the figure's drawn area plus a 0.1 in margin
    assert 0.8 * 4.6 * 150 < rows < 1.3 * 4.6 * 150 and 0.8 * 1500 < cols < 1.3 * 1500
    assert clipped_edges(image) == []
    assert sorted(p.name for p in png.parent.iterdir()) == ["fig2.pdf", "fig2.png"]
    assert b"config abc" in png.read_bytes() and b"config abc" in pdf.read_bytes()
    save_figure(fig, tmp_path / "again.png", tmp_path / "again.pdf", metadata=meta)
    assert (tmp_path / "again.pdf").read_bytes() == pdf.read_bytes()  # no creation date


def test_no_pyplot_state(stores):
    before = plt.get_fignums()
    plot_fig2(*stores)
    assert plt.get_fignums() == before


def test_unfinished_sweep_nan(stores, tmp_path):
    sweep, fits = stores
    sweep = sweep.copy(deep=True)
    fits = fits.copy(deep=True)
    sweep["done"][4:, :] = False
    for name in ("strehl_optimum", "l0", "strehl_eq4", "defocus_eq4", "eq4_abscissa"):
        fits[name][4:] = np.nan
    fits["strehl_constant"][:, 4:] = np.nan
    fits["constant_defocus"][2] = np.nan
    fits["k2_uncertainty"] = fits["k2_uncertainty"] * np.nan
    fig = plot_fig2(sweep, fits)
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any("held at maximum of l0 = n/a" in lab for lab in labels), labels
    assert any("k2 = 0.68)" in lab for lab in labels), labels
    assert "sweep incomplete" in fig.get_suptitle()
    save_figure(fig, tmp_path / "a.png", tmp_path / "a.pdf")
    assert (tmp_path / "a.png").stat().st_size > 0


def test_all_nan(stores, tmp_path):
    sweep, fits = stores
    fits = fits.copy(deep=True)
    for name in FIG2_FITS_VARIABLES:
        fits[name] = fits[name] * np.nan
    sweep = sweep.copy(deep=True)
    sweep["done"][:] = False
    fig = plot_fig2(sweep, fits)
    assert len(fig.legends[0].get_texts()) >= 5
    save_figure(fig, tmp_path / "a.png", tmp_path / "a.pdf")
    assert (tmp_path / "a.pdf").stat().st_size > 0


def test_missing_variable_is_a_clear_error(stores):
    sweep, fits = stores
    with pytest.raises(ValueError, match=r"fits store lacks variable\(s\) \['strehl_eq4'\]"):
        plot_fig2(sweep, fits.drop_vars("strehl_eq4"))


def test_mismatched_seeing_grid_is_a_clear_error(settings, stores):
    _, fits = stores
    with pytest.raises(ValueError, match="disagree on the seeing grid"):
        plot_fig2(synthetic_sweep(settings, n_seeing=5), fits)


@pytest.mark.parametrize(
    ("value", "unc", "text"),
    [(0.68, 0.07, "0.68 ± 0.07"), (0.6812, 0.012, "0.68 ± 0.01"), (12.3, 2.0, "12 ± 2"),
     (0.684, float("nan"), "0.684"), (float("nan"), 0.1, "n/a")],
)  # fmt: skip
def test_format_plus_minus(value, unc, text):
    assert format_plus_minus(value, unc) == text


def test_fig2_rule(stores, tmp_path):
    """The rule reads the stores and writes both files (only rule fig2 may run)."""
    sweep, fits = stores
    store.write_store(sweep, tmp_path / "results" / "sweep.zarr")
    store.write_store(fits, tmp_path / "results" / "fits.zarr")
    cmd = [
        sys.executable, "-m", "snakemake", "results/figures/fig2.png", "-j1",
        "--allowed-rules", "fig2", "--snakefile", str(REPO / "Snakefile"),
        "--directory", str(tmp_path), "--configfile", str(REPO / "config" / "test.yaml"),
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    png = tmp_path / "results" / "figures" / "fig2.png"
    pdf = tmp_path / "results" / "figures" / "fig2.pdf"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert pdf.read_bytes()[:5] == b"%PDF-"


def test_clipped_edges_finds_a_cut_title(tmp_path):
    fig = Figure(figsize=(3.0, 2.0))
    FigureCanvasAgg(fig)
    fig.subplots().plot([0, 1], [0, 1])
    fig.suptitle("a title much wider than this small figure can hold, cut on both sides")
    fig.savefig(tmp_path / "cut.png", dpi=50)
    assert {"left", "right"} <= set(clipped_edges(plt.imread(tmp_path / "cut.png")))
    save_figure(fig, tmp_path / "whole.png", tmp_path / "whole.pdf")
    assert clipped_edges(plt.imread(tmp_path / "whole.png")) == []
