"""The Fig. 6 magnitude scan: configuration, photon budget, the store, its figure.

The loops run on the tiny system of config/test.yaml (its numbers are not physics); the
checks are about what the stage computes: which runs, the photon budget against Table 1
arithmetic, the (zero_point, magnitude) layout of the runs, the summaries over
realisations, and that the figure draws the stored values.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from curvao.config import ConfigError, load_config, validate_config
from curvao.config.settings import Settings, parse_settings
from curvao.pipeline.adaptive import magnitude_scan as M
from curvao.pipeline.adaptive import scenarios
from curvao.pipeline.adaptive import tasks as section4_tasks
from curvao.plots.adaptive_figures import plot_magnitude_scan
from curvao.store import open_store, provenance, write_store
from paper_system import as_settings, paper_settings, write_system_and_bank
from test_scenarios import synthetic_fits

REPO = Path(__file__).resolve().parents[1]
TEST_CONFIG = REPO / "config" / "test.yaml"


@pytest.fixture(scope="module")
def cfg() -> dict:
    return load_config(REPO / "config" / "config.yaml", TEST_CONFIG)


@pytest.fixture(scope="module")
def settings(cfg) -> Settings:
    return as_settings(cfg)


def _with_scan(cfg: dict, **scan) -> dict:
    c = copy.deepcopy(cfg)
    c["magnitude_scan"] = scan if scan else None
    return c


@pytest.mark.parametrize(
    ("scan", "message"),
    [
        ({"scenario": "nope", "magnitudes": [5.0], "zero_points": ["m2"]}, "scenario"),
        ({"scenario": "faint", "magnitudes": [], "zero_points": ["m2"]}, "magnitudes"),
        ({"scenario": "faint", "magnitudes": [5.0], "zero_points": ["m3"]}, "zero_points"),
        ({"scenario": "faint", "magnitudes": [5.0, 5.0], "zero_points": ["m2"]}, "magnitudes"),
        ({"scenario": "faint", "magnitudes": [float("nan")], "zero_points": ["m2"]}, "finite"),
        ({"scenario": "faint", "magnitudes": [5.0], "zero_point": ["m2"]}, "zero_point"),
    ],
)
def test_bad_scan_settings_name_the_key(cfg, scan, message):
    c = _with_scan(cfg, **scan)
    with pytest.raises(ConfigError, match=message) as info:
        validate_config(c)
        M.check_magnitude_scan(parse_settings(c, validate=False))
    assert "magnitude_scan" in str(info.value)


def test_scan_needs_photon_noise_and_may_be_off(cfg):
    c = copy.deepcopy(cfg)
    c["source"]["photon_noise"] = False
    with pytest.raises(ConfigError, match="photon_noise"):
        M.check_magnitude_scan(as_settings(c))
    off = as_settings(_with_scan(cfg))
    assert off.magnitude_scan is None
    M.check_magnitude_scan(off)
    with pytest.raises(ConfigError, match="null"):
        M.scan_scenarios(off)


def test_scan_runs_are_the_scenario_at_each_magnitude_and_zero_point(cfg, settings):
    runs = M.scan_scenarios(settings)
    (faint, *_) = (s for s in scenarios.expand_scenarios(settings) if s.base == "faint")
    scan = cfg["magnitude_scan"]
    assert [(s.zero_point_per, s.magnitude) for s in runs] == [
        (z, float(m)) for z in scan["zero_points"] for m in scan["magnitudes"]
    ]
    assert len({s.name for s in runs}) == len(runs)  # each its own noise seed
    assert all(s.name.startswith("faint_scan_") and s.figure is None for s in runs)
    assert all(s.steps == faint.steps and s.initial_seeing == 1.6 for s in runs)


def test_photon_budget_is_table_1_arithmetic():
    """Star photons per sub-aperture per 200 Hz frame: F0 10^(-0.4 m) T A / rate / N."""
    from curvao.system import System

    paper = paper_settings()
    n = paper.wfs.n_subapertures  # 80 sub-apertures, one actuator each
    assert (n, paper.adaptive.rate_hz, paper.loop.rate_hz) == (80, 200.0, 1000.0)
    sys4 = System(
        settings=paper, pupil=np.ones((2, 2), bool),
        influence_pupil=np.zeros((n, 4), np.float32), screen=np.zeros((2, 2), np.float32),
        rate_hz=paper.adaptive.rate_hz,
    )  # fmt: skip
    r_out, r_in = 7.9 / 2, paper.telescope.obstruction_m / 2
    area = np.pi * (r_out**2 - r_in**2)
    for m in (5.0, 11.0, 15.0):
        m2, sky_m2 = M.photons_per_subaperture(sys4, m, "m2")
        ap, sky_ap = M.photons_per_subaperture(sys4, m, "aperture")
        assert m2 == pytest.approx(1e13 * 10 ** (-0.4 * m) * 0.25 * area / 200 / n, rel=1e-12)
        assert ap == pytest.approx(m2 / area, rel=1e-12)  # per aperture: 1/area of it
    # magnitude 11 per aperture: 1e13 x 10^-4.4 x 0.25 / 200 Hz = 5.0e5 per frame, 6.2e3 per
    # sub-aperture; magnitude 18: ~10
    assert 6.2e3 < M.photons_per_subaperture(sys4, 11.0, "aperture")[0] < 6.25e3
    assert 9 < M.photons_per_subaperture(sys4, 18.0, "aperture")[0] < 11
    # sky: 20 mag arcsec^-2 over the field stop, per sub-aperture and image
    stop = paper.wfs.field_stop_arcsec
    sky = 1e13 * 1e-8 * 0.25 * area * np.pi * (stop / 2) ** 2 / n / 200 / 2
    assert sky_m2 == pytest.approx(sky, rel=1e-12) and sky_ap == pytest.approx(sky / area)


@pytest.fixture(scope="module")
def scan_store(cfg, settings, tmp_path_factory):
    """The scan of config/test.yaml on a synthetic fits and k3 store."""
    root = tmp_path_factory.mktemp("scan")
    write_system_and_bank(cfg, root)
    write_store(synthetic_fits(cfg), root / "fits.zarr")
    k3 = xr.Dataset(
        {
            "k3": ((), 1.2, {"units": "1", "long_name": "Eq. 5 coefficient"}),
            "k3_uncertainty": ((), 0.1, {"units": "1", "long_name": "its error"}),
        },
        attrs=provenance(settings, "k3"),
    )
    write_store(k3, root / "k3.zarr")
    paths = [root / f"{n}.zarr" for n in ("system", "bank", "fits", "k3")]
    ds = M.run_magnitude_scan_stage(*paths, settings)
    ds.attrs.update(provenance(settings, "magnitude_scan"))
    write_store(ds, root / "magnitude_scan.zarr")
    return root


def test_scan_store(cfg, settings, scan_store):
    ds = open_store(scan_store / "magnitude_scan.zarr").load()
    scan = cfg["magnitude_scan"]
    n_real = cfg["realizations"]["adaptive"]
    assert ds["strehl_running"].dims == (
        "realization", "zero_point", "magnitude", "mode", "iteration",
    )  # fmt: skip
    assert list(ds.zero_point.values) == scan["zero_points"]
    assert list(ds.magnitude.values) == scan["magnitudes"]
    assert ds.sizes["realization"] == n_real
    final = ds.strehl_final
    gained = final.sel(mode="adjusted") - final.sel(mode="held")
    np.testing.assert_allclose(ds.strehl_gained, gained, rtol=0, atol=1e-15)
    np.testing.assert_allclose(ds.strehl_gained_mean, gained.mean("realization"), rtol=1e-12)
    np.testing.assert_allclose(
        ds.strehl_gained_spread, gained.std("realization", ddof=1), rtol=1e-9
    )
    np.testing.assert_allclose(ds.strehl_final_spread, final.std("realization", ddof=1), rtol=1e-9)
    # the photon coordinate is the loop's own budget; fainter: fewer photons
    paths = (str(scan_store / "system.zarr"), str(scan_store / "bank.zarr"))
    system = section4_tasks.section4_inputs(*paths, settings).system
    for z, m in [(z, m) for z in scan["zero_points"] for m in scan["magnitudes"]]:
        expected = M.photons_per_subaperture(system, m, z)[0]
        assert float(ds.photons_per_subaperture.sel(zero_point=z, magnitude=m)) == expected
    assert np.all(np.diff(ds.photons_per_subaperture.values, axis=1) < 0)
    # every run is where its name says: the stored series of (aperture, 15 mag) in
    # realisation 1 is that run's, re-run on its own
    run = ds.sel(zero_point="aperture", magnitude=15.0).isel(realization=1)
    assert str(run.run.values) == "faint_scan_aperture_m15"
    (sc,) = (s for s in M.scan_scenarios(settings) if s.name == str(run.run.values))
    plan = scenarios.ScenarioPlan(
        float(ds.gain), float(ds.gain_seeing), float(run.initial_defocus),
        float(run.initial_defocus_eq4), float(run.initial_theta50),
    )  # fmt: skip
    args = (str(scan_store / "system.zarr"), str(scan_store / "bank.zarr"), settings, sc)
    *_, out, _ = section4_tasks.scenario_task(*args, "adjusted", plan, 1.2, 1)
    np.testing.assert_array_equal(out["strehl_running"], run.strehl_running.sel(mode="adjusted"))
    np.testing.assert_array_equal(out["defocus"], run.defocus.sel(mode="adjusted"))
    assert ds.attrs["stage"] == "magnitude_scan" and ds.attrs["k3"] == 1.2
    for name, var in {**ds.data_vars, **ds.coords}.items():
        assert "units" in var.attrs and "long_name" in var.attrs, name


def test_scan_figure_draws_the_stored_gain(cfg, scan_store):
    ds = open_store(scan_store / "magnitude_scan.zarr").load()
    fig = plot_magnitude_scan(ds)
    ax_g, ax_s = fig.axes[:2]
    assert ax_g.get_xscale() == "log" and ax_s.get_xscale() == "log"
    curves = [c for c in ax_g.containers]  # one errorbar per zero point
    assert len(curves) == ds.sizes["zero_point"]
    for container, z in zip(curves, ds.zero_point.values, strict=True):
        one = ds.sel(zero_point=z)
        order = np.argsort(one.photons_per_subaperture.values)
        line = container.lines[0]
        np.testing.assert_allclose(line.get_xdata(), one.photons_per_subaperture.values[order])
        np.testing.assert_allclose(line.get_ydata(), one.strehl_gained_mean.values[order])
        (bars,) = container.lines[2]
        spans = np.array([seg[:, 1] for seg in bars.get_segments()])
        np.testing.assert_allclose(
            (spans[:, 1] - spans[:, 0]) / 2, one.strehl_gained_spread.values[order]
        )
    labels = {t.get_text() for t in ax_g.texts}
    assert labels == {f"{m:g} mag" for m in ds.magnitude.values}
    assert "2 realisations" in fig.get_suptitle()
