"""Figures 3-6 from a synthetic adaptive store (schema of curvao.pipeline.adaptive.loops).

The store is built by :func:`curvao.pipeline.adaptive.store.make_adaptive_dataset` from made-up
series
(no loop is run; the numbers are not physics). The tests check that the figures draw
exactly the stored values with the paper's conventions (solid adjusted, dotted held,
circles for the seeing, the Fig. 6 magnitude colours), say which scenario is missing, and
that the figure rules write PNG and PDF from the store alone.
"""

from __future__ import annotations

import copy
import itertools
import subprocess
import sys
from pathlib import Path

import matplotlib.colors as mcolors
import numpy as np
import pytest
import xarray as xr

from curvao.config import load_config
from curvao.pipeline.adaptive import scenarios
from curvao.pipeline.adaptive import store as adaptive_store
from curvao.plots.adaptive_figures import plot_fig3, plot_scenario_figure
from curvao.plots.sweep_figures import format_plus_minus
from curvao.store import provenance, write_store
from paper_system import as_settings

REPO = Path(__file__).resolve().parents[1]
TEST_CONFIG = REPO / "config" / "test.yaml"


@pytest.fixture(scope="module")
def cfg() -> dict:
    return load_config(REPO / "config" / "config.yaml", TEST_CONFIG)


def synthetic_store(cfg: dict, recording: bool = False) -> xr.Dataset:
    """An adaptive store with made-up series for every configured scenario."""
    c = copy.deepcopy(cfg)
    settings = as_settings(c)
    runs_cfg = scenarios.expand_scenarios(settings)
    if recording:
        rec = ((0.0, 120.0, 240.0, 360.0), (0.5, 0.7, 0.6, 0.9))
        runs_cfg = [
            *runs_cfg,
            scenarios.Scenario("rec", "rec", 5.0, "file", (0.5, 0.7, 0.6), 0.5, None, rec),
        ]
    per = int(c["adaptive"]["iterations_per_seeing"])
    rng = np.random.default_rng(0)
    runs, plans = {}, {}
    for r, (k, sc) in itertools.product(range(c["realizations"]["adaptive"]), enumerate(runs_cfg)):
        n = len(sc.steps) * per
        plans[(r, sc.name)] = scenarios.ScenarioPlan(0.3, 0.4, 0.5, 0.47, 0.8)
        for j, mode in enumerate(scenarios.MODES):
            strehl = np.clip(0.6 - 0.2 * j + 0.05 * rng.standard_normal(n) - 0.02 * k, 0, 1)
            defocus = np.full(n, 0.5)
            if mode == "adjusted":
                defocus[n // (2 + r) :] = 1.0  # the realisations switch at different times
            runs[(r, sc.name, mode)] = {
                "seeing": np.repeat(sc.steps, per),
                "defocus": defocus,
                "strehl": strehl,
                "strehl_running": np.cumsum(strehl) / np.arange(1, n + 1),
                "mirror_variance": np.ones(n),
                "residual_rms": np.ones(n),
                "switches": int(mode == "adjusted"),
            }
    ds = adaptive_store.make_adaptive_dataset(
        runs_cfg, plans, runs, settings, 1.23, 0.08, 0.7, 0.05
    )
    ds.attrs.update(provenance(settings, "adaptive"))
    return ds


def _lines(ax):
    return [line for line in ax.get_lines() if line.get_label() and len(line.get_xdata()) > 1]


@pytest.mark.parametrize("number", [4, 5])
def test_scenario_figure_draws_the_stored_series(cfg, number):
    ds = synthetic_store(cfg)
    fig = plot_scenario_figure(ds, number)
    ax_s, ax_l = fig.axes[:2]
    i = int(np.flatnonzero(ds.figure.values == number)[0])
    run = ds.isel(scenario=i)
    assert run.sizes["realization"] == 2
    by_style = {line.get_linestyle(): line for line in ax_s.get_lines()}
    # lines: the mean over realisations; bands: +- one standard deviation
    mean = run.strehl_running.mean("realization")
    sd = run.strehl_running.std("realization", ddof=1)
    np.testing.assert_allclose(by_style["-"].get_ydata(), mean.sel(mode="adjusted").values)
    np.testing.assert_allclose(by_style[":"].get_ydata(), mean.sel(mode="held").values)
    bands = [c.get_paths()[0].vertices for c in ax_s.collections]
    assert len(bands) == 2
    for band, mode in zip(bands, ("adjusted", "held"), strict=True):
        top, bottom = (mean + sd).sel(mode=mode).values, (mean - sd).sel(mode=mode).values
        assert band[:, 1].max() == pytest.approx(top.max()) and band[:, 1].min() == pytest.approx(
            bottom.min()
        )
    circles = [line for line in ax_s.get_lines() if line.get_marker() == "o"]
    assert len(circles) == 1
    x = circles[0].get_xdata().astype(int)
    np.testing.assert_allclose(circles[0].get_ydata(), run.seeing.values[x] / 2)
    defocus = {line.get_linestyle(): line for line in ax_l.get_lines() if line.get_marker() != "o"}
    mean_l = run.defocus.mean("realization")
    np.testing.assert_allclose(defocus["-"].get_ydata(), mean_l.sel(mode="adjusted").values)
    np.testing.assert_allclose(defocus[":"].get_ydata(), mean_l.sel(mode="held").values)
    seeing_circles = [line for line in ax_l.get_lines() if line.get_marker() == "o"]
    np.testing.assert_allclose(seeing_circles[0].get_ydata(), run.seeing.values[x])
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    final = run.strehl_final.sel(mode="held").values
    assert any("adjusted" in t for t in labels)
    average = format_plus_minus(final.mean(), final.std(ddof=1))
    assert any(f"held at 0.5 m, average {average}" in t for t in labels), labels
    assert ax_s.get_ylim() == (0.0, 1.0)
    assert "k3 = 1.23 ± 0.08 (sd 0.05 over realisations)" in fig.get_suptitle()
    assert "mean ± sd of 2 realisations" in fig.get_suptitle()
    assert f"Fig. {number}" in fig.get_suptitle()


def test_fig6_colours_the_magnitudes(cfg):
    c = copy.deepcopy(cfg)
    c["adaptive"]["scenarios"]["faint"]["magnitudes"] = [5.0, 9.0, 11.0]
    ds = synthetic_store(c)
    fig = plot_scenario_figure(ds, 6)
    ax_s = fig.axes[0]
    colours = {}
    for line in ax_s.get_lines():
        if line.get_marker() != "o":
            colours.setdefault(mcolors.to_hex(line.get_color()), []).append(line)
    assert set(colours) == {
        mcolors.to_hex("black"),
        mcolors.to_hex("magenta"),
        mcolors.to_hex("blue"),
    }
    assert all(len(v) == 2 for v in colours.values())  # adjusted and held per magnitude
    blue = {line.get_linestyle(): line for line in colours[mcolors.to_hex("blue")]}
    run = ds.sel(scenario="faint_m11").mean("realization")
    np.testing.assert_allclose(blue["-"].get_ydata(), run.strehl_running.sel(mode="adjusted"))


def test_figures_refuse_incomplete_stores(cfg):
    ds = synthetic_store(cfg)
    with pytest.raises(ValueError, match="Figure 7"):
        plot_scenario_figure(ds, 7)
    with pytest.raises(ValueError, match="strehl_running"):
        plot_scenario_figure(ds.drop_vars("strehl_running"), 4)


def test_fig3_draws_the_sequences_and_the_recording(cfg):
    ds = synthetic_store(cfg)
    fig = plot_fig3(ds)
    assert len(fig.axes) == 1
    ax = fig.axes[0]
    step_s = cfg["adaptive"]["iterations_per_seeing"] / cfg["adaptive"]["rate_hz"]
    stairs = list(ax.patches)
    # one sequence per configured scenario (the magnitudes of one scenario share it)
    assert len(stairs) == len(cfg["adaptive"]["scenarios"])
    values, edges, _ = stairs[0].get_data()
    np.testing.assert_allclose(values, ds.sel(scenario="rising").seeing_step.values)
    np.testing.assert_allclose(edges, np.arange(4) * step_s)
    rec = synthetic_store(cfg, recording=True)
    fig = plot_fig3(rec)
    assert len(fig.axes) == 2
    (dots,) = fig.axes[1].get_lines()
    np.testing.assert_allclose(dots.get_xdata(), np.array([0.0, 120.0, 240.0, 360.0]) / 60)
    np.testing.assert_allclose(dots.get_ydata(), [0.5, 0.7, 0.6, 0.9])


def test_figure_rules_write_png_and_pdf_from_the_store(cfg, tmp_path):
    write_store(synthetic_store(cfg, recording=True), tmp_path / "results" / "adaptive.zarr")
    targets = [f"results/figures/fig{n}.png" for n in (3, 4, 5, 6)]
    cmd = [
        sys.executable, "-m", "snakemake", "-j2", "--snakefile", str(REPO / "Snakefile"),
        "--directory", str(tmp_path), *targets, "--allowed-rules", "section4_figure",
        "--configfile", str(TEST_CONFIG),
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for n in (3, 4, 5, 6):
        png = tmp_path / "results" / "figures" / f"fig{n}.png"
        pdf = png.with_suffix(".pdf")
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert pdf.read_bytes()[:5] == b"%PDF-"
        assert (tmp_path / "logs" / "figures" / f"fig{n}.log").is_file()


def test_one_caption_serves_each_sec4_figure(cfg):
    """The wildcard rule's caption template gives each figure its own text."""
    import types

    import jinja2

    text = (REPO / "workflow" / "report" / "section4_figure.rst").read_text()
    seen = set()
    for n in ("3", "4", "5", "6"):
        smk = types.SimpleNamespace(wildcards=types.SimpleNamespace(number=n), config=cfg)
        out = jinja2.Environment().from_string(text).render(snakemake=smk)
        assert f"(paper Fig. {n})" in out, n
        assert all(f"(paper Fig. {m})" not in out for m in "3456" if m != n), n
        seen.add(out)
    assert len(seen) == 4
