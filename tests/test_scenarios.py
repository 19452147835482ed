"""Sec. 4 stages: k3 fit, seeing-scaled turbulence, scenario runs adjusted vs held, datasets.

The loops run on the tiny system of config/test.yaml (its numbers are not physics); the
checks are about what the stages compute from the loops: the k3 fit, the controller's
schedule as recorded in the store, the scaling of the turbulence with the seeing, the
Eq. 4 initial defocus, the dataset layout.
"""

from __future__ import annotations

import copy
import itertools
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from curvao import seeds
from curvao.atmosphere.seeing_files import SeeingFileError
from curvao.config import (
    ConfigError,
    defocus_values,
    load_config,
    required_screen_columns,
    sweep_axes,
    validate_config,
)
from curvao.config.settings import ScenarioSettings, Settings
from curvao.control.defocus_control import eq5_abscissa
from curvao.pipeline.adaptive import k3 as k3_calibration
from curvao.pipeline.adaptive import loops as section4
from curvao.pipeline.adaptive import scenarios
from curvao.pipeline.adaptive import tasks as section4_tasks
from curvao.pipeline.runner.loop_runs import turbulence_sequence
from curvao.store import open_store, provenance, write_store
from curvao.units import ARCSEC, seeing_to_r0
from paper_system import as_settings, write_system_and_bank

REPO = Path(__file__).resolve().parents[1]
TEST_CONFIG = REPO / "config" / "test.yaml"


@pytest.fixture(scope="module")
def cfg() -> dict:
    return load_config(REPO / "config" / "config.yaml", TEST_CONFIG)


@pytest.fixture(scope="module")
def settings(cfg) -> Settings:
    return as_settings(cfg)


def synthetic_fits(cfg: dict, l0=None, g0=None, k2: float = 0.7) -> xr.Dataset:
    """A fits store with made-up optima on the test sweep's seeing grid (not physics)."""
    seeing = sweep_axes(cfg)[0]
    l0 = np.linspace(0.5, 1.0, seeing.size) if l0 is None else np.asarray(l0, float)
    g0 = np.full(seeing.size, 0.3) if g0 is None else np.asarray(g0, float)
    ds = xr.Dataset(
        {
            "l0": ("seeing", l0, {"units": "m", "long_name": "optimal defocus"}),
            "g0": ("seeing", g0, {"units": "1", "long_name": "optimal gain"}),
            "k2": ((), k2, {"units": "1", "long_name": "Eq. 4 coefficient"}),
        },
        coords={"seeing": ("seeing", seeing, {"units": "arcsec", "long_name": "seeing"})},
    )
    ds.attrs.update(provenance(as_settings(cfg), "fits"))
    return ds


@pytest.fixture(scope="module")
def stores(cfg, tmp_path_factory):
    """System, bank and synthetic fits stores of the test configuration."""
    root = tmp_path_factory.mktemp("adaptive")
    system = write_system_and_bank(cfg, root)
    write_store(synthetic_fits(cfg), root / "fits.zarr")
    return root, system


# ---------------------------------------------------------------------------------------
# k3


def test_k3_fit_recovers_the_eq5_slope_of_synthetic_points():
    lam, ratio, n_sub = 0.7e-6, 60.0, 80
    l0 = np.linspace(0.2, 1.8, 22)
    # variances for which Eq. 5 with k3 = 1.2 gives exactly l0: sigma^(6/5) = l0 / (k3 c)
    c = lam * ratio**2 * np.sqrt(n_sub)
    var = (l0 / (1.2 * c)) ** (5 / 3)
    k3, err, x = k3_calibration.fit_k3(var, l0, lam, ratio, n_sub)
    assert k3 == pytest.approx(1.2, rel=1e-12)
    assert err == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(x, l0 / 1.2, rtol=1e-12)
    # noisy l0 (0.05 m): the slope comes back within its standard error's reach, and the
    # error is the residual scatter over sqrt(sum x^2)
    noisy = l0 + np.random.default_rng(1).normal(0, 0.05, l0.size)
    k3n, errn, x = k3_calibration.fit_k3(var, noisy, lam, ratio, n_sub)
    assert abs(k3n - 1.2) < 4 * errn
    assert errn == pytest.approx(0.05 / np.sqrt(np.sum(x**2)), rel=0.5)
    # a NaN point is left out
    k3m, _, _ = k3_calibration.fit_k3(np.r_[var, 1.0], np.r_[l0, np.nan], lam, ratio, n_sub)
    assert k3m == pytest.approx(1.2, rel=1e-12)


def test_variance_estimates_are_the_controllers_estimates():
    var = np.random.default_rng(0).uniform(1, 2, 500)
    real = k3_calibration.variance_estimates(var, 300, 100)
    assert real.size == 200  # the paper's 200 "realisations" of one loop
    direct = [var[t - 100 : t].mean() for t in range(300, 500)]
    np.testing.assert_allclose(real, direct, rtol=1e-12)
    with pytest.raises(ValueError):
        k3_calibration.variance_estimates(var, 50, 100)


def test_k3_dataset_from_synthetic_series(cfg, settings):
    k3cfg = cfg["adaptive"]["k3"]
    n = int(k3cfg["iterations"])
    l0 = np.array([0.5, np.nan])  # second seeing: no optimum (unfinished sweep)
    fits = synthetic_fits(cfg, l0=l0)
    c = float(cfg["wfs"]["wavelength_m"]) * 60.0**2 * np.sqrt(12)
    var_true = (0.5 / (1.3 * c)) ** (5 / 3)
    rng = np.random.default_rng(3)
    n_real = cfg["realizations"]["k3"]
    s0, s1 = (float(v) for v in fits.seeing)
    series = {
        (r, s0): {
            "mirror_variance": var_true * (1 + 0.01 * rng.standard_normal(n)),
            "strehl": np.full(n, 0.4),
        }
        for r in range(n_real)
    }
    # one finite point is not enough for a fit
    with pytest.raises(ValueError, match="at least 2"):
        k3_calibration.make_k3_dataset(fits, series, settings)
    with pytest.raises(ValueError, match="realisation 5"):
        k3_calibration.make_k3_dataset(fits, {(5, s0): series[(0, s0)]}, settings)
    fits2 = synthetic_fits(cfg, l0=[0.5, 1.0])
    var2 = (1.0 / (1.3 * c)) ** (5 / 3)
    for r in range(n_real):  # realisation r: variance var2 (1 + r / 10) at the second seeing
        series[(r, s1)] = {"mirror_variance": np.full(n, var2 * (1 + r / 10)), "strehl": np.ones(n)}
    ds = k3_calibration.make_k3_dataset(fits2, series, settings)
    assert float(ds.k3) == pytest.approx(1.3, rel=0.05)
    assert float(ds.k3_realization[0]) == pytest.approx(1.3, rel=0.01)
    assert ds.attrs["fit_points"] == 2
    assert ds["variance_estimates"].dims == ("realization", "seeing", "estimate")
    assert ds.sizes["estimate"] == n - int(k3cfg["start"])
    assert ds.sizes["realization"] == n_real
    assert float(ds.variance_std[0, 1]) < 1e-9 * var2 < float(ds.variance_std[0, 0])
    np.testing.assert_allclose(
        ds.eq5_abscissa.values, eq5_abscissa(ds.variance_mean.values, 0.7e-6, 60.0, 12)
    )
    # pooled: the mean of both realisations' estimates at the second seeing
    assert float(ds.variance_mean_pooled[1]) == pytest.approx(var2 * (1 + (n_real - 1) / 20))
    np.testing.assert_allclose(ds.k3_spread, np.std(ds.k3_realization.values, ddof=1), rtol=1e-12)
    for name, var in {**ds.data_vars, **ds.coords}.items():
        assert "units" in var.attrs and "long_name" in var.attrs, name


def test_k3_dataset_leaves_out_diverged_loops(cfg, settings):
    """A diverged k3 loop (the PUEO-like bank with its weak mode kept gave k3 = 0.017): its
    series is kept and flagged, every mean and fit leaves it out."""
    n = int(cfg["adaptive"]["k3"]["iterations"])
    n_real = cfg["realizations"]["k3"]
    assert n_real >= 2
    fits = synthetic_fits(cfg, l0=[0.5, 1.0])
    c = float(cfg["wfs"]["wavelength_m"]) * 60.0**2 * np.sqrt(12)
    s0, s1 = (float(v) for v in fits.seeing)
    var = {s0: (0.5 / (1.3 * c)) ** (5 / 3), s1: (1.0 / (1.3 * c)) ** (5 / 3)}
    series = {
        (r, s): {"mirror_variance": np.full(n, v), "strehl": np.full(n, 0.4)}
        for r in range(n_real)
        for s, v in var.items()
    }
    clean = k3_calibration.make_k3_dataset(fits, series, settings)
    assert not clean["diverged"].values.any() and clean.attrs["diverged_loops"] == 0
    # realisation 1 at the second seeing runs away: variance 1000x, Strehl ~0
    series[(1, s1)] = {
        "mirror_variance": np.full(n, 1000 * var[s1]),
        "strehl": np.full(n, 1e-3),
        "diverged": True,
    }
    ds = k3_calibration.make_k3_dataset(fits, series, settings)
    assert ds["diverged"].values.tolist()[1] == [False, True]
    assert ds.attrs["diverged_loops"] == 1
    np.testing.assert_allclose(float(ds.k3), float(clean.k3), rtol=1e-12)
    assert float(ds.k3) == pytest.approx(1.3, rel=1e-6)
    assert np.isnan(float(ds.variance_mean[1, 1]))
    assert float(ds.variance_mean_pooled[1]) == pytest.approx(var[s1], rel=1e-12)
    assert bool(ds.in_fit[1])
    np.testing.assert_allclose(ds["mirror_variance"].values[1, 1], 1000 * var[s1])  # kept
    # without the flag the same series drags k3 far down: the flag is what protects it
    series[(1, s1)].pop("diverged")
    unflagged = k3_calibration.make_k3_dataset(fits, series, settings)
    assert float(unflagged.k3) < 0.9 * float(clean.k3)


# ---------------------------------------------------------------------------------------
# turbulence and screen


def test_seeing_turbulence_rescales_the_same_window(cfg, stores):
    _, system = stores
    sys4 = section4.adaptive_system(system)
    seeing_it = np.r_[np.full(10, 0.5), np.full(10, 1.2)]
    phase = section4.seeing_turbulence(sys4, seeing_it)
    ref = turbulence_sequence(sys4, 0.5)  # constant seeing, the Sec. 3 code path
    for t in (0, 9):
        np.testing.assert_allclose(phase(t), ref(t), rtol=1e-6, atol=1e-6)
    # after the change: same window, variance scaled as r0^(-5/3) with r0 ~ 1 / seeing
    r0a, r0b = seeing_to_r0(np.array([0.5, 1.2]), sys4.sensing_wavelength)
    for t in (10, 19):
        ratio = np.var(phase(t)) / np.var(ref(t))
        assert ratio == pytest.approx((r0b / r0a) ** (-5 / 3), rel=1e-5)
        assert ratio == pytest.approx((1.2 / 0.5) ** (5 / 3), rel=1e-5)
    # the wind at the Sec. 4 rate: 2 m/s / 200 Hz per frame
    assert sys4.rate_hz == 200.0 and system.rate_hz == cfg["loop"]["rate_hz"] == 1000.0
    assert sys4.settings is system.settings  # the settings stay those of the configuration


def test_adaptive_screen_is_its_own_seeded_screen(cfg, settings, stores):
    from curvao.atmosphere.phase_screens import make_phase_screen

    _, system = stores
    a, b = section4.adaptive_screen(settings), section4.adaptive_screen(settings, 0)
    assert a.shape == tuple(cfg["adaptive"]["screen_pixels"]) and a.dtype == np.float32
    np.testing.assert_array_equal(a, b)
    # realisation 0: the generator of rng([seed, 1]) itself; realisation 1: rng([seed, 1, 1])
    atm = cfg["atmosphere"]
    for r, key in ((0, [cfg["seed"], 1]), (1, [cfg["seed"], 1, 1])):
        direct = make_phase_screen(
            a.shape, np.random.default_rng(key), subharmonics=atm["subharmonics"]
        ).astype(np.float32)
        np.testing.assert_array_equal(section4.adaptive_screen(settings, r), direct)
    assert not np.allclose(a, section4.adaptive_screen(settings, 1))
    other = section4.adaptive_screen(settings.model_copy(update={"seed": settings.seed + 1}))
    assert not np.allclose(a, other)
    assert section4.adaptive_system(system).screen.shape == a.shape
    np.testing.assert_array_equal(
        section4.adaptive_system(system, realization=1).screen,
        section4.adaptive_screen(settings, 1),
    )
    assert system.screen.shape == tuple(cfg["atmosphere"]["screen_pixels"])  # untouched


def test_noise_keys_of_realisation_0_are_the_single_run_keys():
    import zlib

    assert seeds.k3_loop_seed(7, 0.4, 0.5, 0.3).entropy == [7, 4, 400, 500, 300]
    assert seeds.k3_loop_seed(7, 0.4, 0.5, 0.3, 2).entropy == [7, 4, 400, 500, 300, 2]
    crc = [zlib.crc32(b"faint_m5"), zlib.crc32(b"held")]
    assert seeds.scenario_seed(7, "faint_m5", "held").entropy == [7, 3, *crc]
    assert seeds.scenario_seed(7, "faint_m5", "held", 1).entropy == [7, 3, *crc, 1]


def test_required_screen_columns_of_the_paper_run():
    paper = load_config(REPO / "config" / "config.yaml")
    # 13999 frames x 2 m/s / (200 Hz x 7.9/220 m) = 3898.45 px, + 237 px window + 1
    assert required_screen_columns(paper, 14000) == 3898 + 237 + 1
    assert paper["adaptive"]["screen_pixels"][1] >= 4136


# ---------------------------------------------------------------------------------------
# configuration and sequences


def test_scenarios_expand_per_magnitude_with_the_initial_step(cfg, settings):
    runs = scenarios.expand_scenarios(settings)
    names = [r.name for r in runs]
    assert names == ["rising", "random", "faint_m5", "faint_m11", "faint_aperture"]
    rising, random, faint5, faint11, aperture = runs
    assert aperture.zero_point_per == "aperture" and faint11.zero_point_per is None
    assert rising.steps == pytest.approx((0.4, 0.7, 1.0))
    assert random.steps[0] == 0.15 and faint5.steps[0] == 1.6
    # same seed offset: the same draws after the first step, reproducibly
    assert random.steps[1:] == faint5.steps[1:] == faint11.steps[1:]
    draws = np.random.default_rng([cfg["seed"], 2, 0]).uniform(0.1, 1.8, 3)
    np.testing.assert_allclose(random.steps[1:], draws[1:])
    assert (faint5.magnitude, faint11.magnitude) == (5.0, 11.0)
    assert all(0.1 <= s <= 1.8 for s in random.steps[1:])


def test_file_scenario_reads_and_maps_the_recording(cfg, settings, tmp_path):
    path = tmp_path / "dimm.dat"
    path.write_text(
        "# YYYY MM DD hh mm ss seeing\n"
        + "".join(f"2009 10 31 23 {2 * k:02d} 00 {0.3 + 0.1 * k:.2f}\n" for k in range(5))
    )
    raw = {
        "sequence": "file", "path": str(path), "format": "auto", "mode": "index",
        "steps": 4, "initial_seeing_arcsec": None, "magnitudes": [5.0], "figure": None,
    }  # fmt: skip
    spec = ScenarioSettings(
        name="rec", sequence="file", path=str(path), format="auto", mode="index",
        steps=4, initial_seeing_arcsec=None, magnitudes=(5.0,), figure=None,
    )  # fmt: skip
    steps, (t, s) = scenarios.scenario_steps(spec, settings)
    np.testing.assert_allclose(s, 0.3 + 0.1 * np.arange(5))
    np.testing.assert_allclose(steps, [0.3, 0.4, 0.5, 0.6])
    np.testing.assert_allclose(t, np.arange(5) * 120.0)
    c = copy.deepcopy(cfg)
    c["adaptive"]["scenarios"] = {"rec": {**raw, "initial_seeing_arcsec": 0.2}}
    parsed = as_settings(c)
    unset = {"initial_seeing_arcsec": None}
    assert parsed.adaptive.scenario("rec").model_copy(update=unset) == spec
    (run,) = scenarios.expand_scenarios(parsed)
    assert run.steps[0] == 0.2 and run.recording is not None and len(run.recording[0]) == 5
    path.write_text("2009 10 31 23 00 00 0.4\n2009 10 31 23 02 00 -0.1\n")
    with pytest.raises(SeeingFileError, match=r"dimm\.dat, line 2"):
        scenarios.scenario_steps(spec, settings)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda a: a["scenarios"]["rising"].update(low_arcsec=0.1), "rising.low_arcsec"),
        (lambda a: a["controller"].update(window=40), "controller.window"),
        (lambda a: a["k3"].update(start=60), "k3.start"),
        (lambda a: a.update(screen_pixels=[64, 56]), r"screen_pixels\[1\]"),
        (lambda a: a["scenarios"]["faint"].update(figure=5), "faint.figure"),
        (lambda a: a["scenarios"].update({"9bad": a["scenarios"]["rising"]}), "9bad"),
        (lambda a: a["scenarios"]["random"].update(low_arcsec=2.0), "random.low_arcsec"),
    ],
)
def test_cross_checks_name_the_key(cfg, change, message):
    c = copy.deepcopy(cfg)
    change(c["adaptive"])
    with pytest.raises(ConfigError, match=message):
        validate_config(c)


def test_gain_is_g0_at_the_sweep_seeing_closest_to_the_mean(cfg):
    fits = synthetic_fits(cfg, g0=[0.3, 0.6])  # seeing 0.4 and 1.0
    assert scenarios.scenario_gain(fits, 0.65) == (0.3, 0.4)
    assert scenarios.scenario_gain(fits, 0.75) == (0.6, 1.0)
    fits = synthetic_fits(cfg, g0=[0.3, np.nan])
    assert scenarios.scenario_gain(fits, 0.9) == (0.3, 0.4)


def test_initial_defocus_is_eq4_of_the_long_exposure_snapped(cfg, stores):
    _, system = stores
    sys4 = section4.adaptive_system(system)
    bank = [0.5, 1.0, 1.5]
    snapped, raw, theta = scenarios.initial_defocus(sys4, 1.0, 0.7, bank, (0.1, 3.0))
    d = 7.9
    by_hand = 0.7 * (1.65 / 0.7) ** 0.2 * (60 * d) ** 2 * np.sqrt(12) / d * theta * ARCSEC
    assert raw == pytest.approx(by_hand, rel=1e-9)
    assert snapped == bank[int(np.argmin(np.abs(np.array(bank) - raw)))]
    # the long-exposure image widens with the seeing
    _, raw2, theta2 = scenarios.initial_defocus(sys4, 1.6, 0.7, bank, (0.1, 3.0))
    assert theta2 > theta and raw2 > raw
    assert scenarios.initial_defocus(sys4, 1.0, 0.7, bank, (0.1, 0.6))[0] == 0.5


# ---------------------------------------------------------------------------------------
# the stages


@pytest.fixture(scope="module")
def stage_stores(cfg, settings, stores):
    root, _ = stores
    assert cfg["realizations"]["k3"] == cfg["realizations"]["adaptive"] == 2
    reports: list[str] = []
    k3 = section4_tasks.run_k3_stage(
        root / "system.zarr", root / "bank.zarr", root / "fits.zarr", settings,
        report=reports.append,
    )  # fmt: skip
    k3.attrs.update(provenance(settings, "k3"))
    write_store(k3, root / "k3.zarr")
    ad = section4_tasks.run_adaptive_stage(
        root / "system.zarr", root / "bank.zarr", root / "fits.zarr", root / "k3.zarr", settings,
        report=reports.append,
    )  # fmt: skip
    ad.attrs.update(provenance(settings, "adaptive"))
    write_store(ad, root / "adaptive.zarr")
    (root / "reports.txt").write_text("\n".join(reports))
    return root


def test_stages_log_their_cost_before_the_loops(cfg, settings, stage_stores):
    """Each stage says how many loops of how many iterations on which grids it will run."""
    from curvao.system import fresnel_grids

    lines = (stage_stores / "reports.txt").read_text().splitlines()
    grids = fresnel_grids(settings)
    n_k3 = cfg["adaptive"]["k3"]["iterations"]
    # k3: 2 seeing x 2 realisations at l0 = 0.5 and 1.0 m of the synthetic fits
    expected = section4_tasks.describe_loops(settings, [(0.5, n_k3), (1.0, n_k3)] * 2)
    assert lines[0].startswith("k3: 2 seeing values x 2 realisations: " + expected)
    assert expected == (
        f"4 loops, {4 * n_k3 / 1e6:.3g} M iterations; by Fresnel grid "
        f"{grids[0.5]} px: {4 * n_k3 / 1e6:.3g} M"
    )
    assert grids[0.5] == grids[1.0] == 128  # the test system's fixed grid
    assert section4_tasks.describe_loops(settings, [(0.75, 10)]).endswith(
        "0 px: 1e-05 M"
    )  # not in the bank
    cost = next(i for i, line in enumerate(lines) if line.startswith("5 scenario runs x 2 modes"))
    first_run = next(i for i, line in enumerate(lines) if "final average Strehl" in line)
    assert "20 loops, 0.0024 M iterations" in lines[cost] and cost < first_run
    assert lines.index(next(s for s in lines if s.startswith("initial defocus: 2 realis"))) < cost


def one_realization(cfg: dict, scenarios: tuple[str, ...] | None = None) -> dict:
    """``cfg`` with one realisation of each Sec. 4 stage (and only some scenarios)."""
    c = copy.deepcopy(cfg)
    c["realizations"].update(k3=1, adaptive=1)
    if scenarios is not None:
        c["adaptive"]["scenarios"] = {k: c["adaptive"]["scenarios"][k] for k in scenarios}
    return c


def test_k3_stage_store(cfg, stage_stores):
    ds = open_store(stage_stores / "k3.zarr").load()
    assert ds["mirror_variance"].dims == ("realization", "seeing", "iteration")
    assert ds.sizes["iteration"] == cfg["adaptive"]["k3"]["iterations"]
    assert ds.sizes["realization"] == 2
    assert np.all(np.isfinite(ds.variance_mean)) and np.all(ds.variance_mean > 0)
    assert np.isfinite(float(ds.k3)) and float(ds.k3) > 0
    # the realisations are different loops (own screen, own noise) at the same (l0, g0)
    assert not np.allclose(ds.mirror_variance[0], ds.mirror_variance[1])
    # the pooled k3, recomputed from the stored estimates: per seeing the mean of the
    # estimates of both realisations, its Eq. 5 abscissa, the slope through the origin
    est = ds.variance_estimates.transpose("seeing", "realization", "estimate").values
    pooled = est.reshape(est.shape[0], -1).mean(axis=1)
    c = cfg["wfs"]["wavelength_m"] * cfg["telescope"]["focal_ratio"] ** 2 * np.sqrt(12)
    x = c * pooled ** (6 / 10)  # sigma^(6/5) with sigma^2 the variance
    y = ds.l0.values
    k3 = np.sum(x * y) / np.sum(x * x)
    err = np.sqrt(np.sum((y - k3 * x) ** 2) / (y.size - 1) / np.sum(x * x))
    assert float(ds.k3) == pytest.approx(k3, rel=1e-12)
    assert float(ds.k3_uncertainty) == pytest.approx(err, rel=1e-9)
    np.testing.assert_allclose(ds.eq5_abscissa_pooled.values, x, rtol=1e-12)
    # each realisation's own k3, and their spread
    for r in range(2):
        xr_ = c * est[:, r].mean(axis=1) ** 0.6
        assert float(ds.k3_realization[r]) == pytest.approx(
            np.sum(xr_ * y) / np.sum(xr_**2), rel=1e-12
        )
    assert float(ds.k3_spread) == pytest.approx(np.std(ds.k3_realization.values, ddof=1))
    assert ds.attrs["stage"] == "k3"
    for name, var in {**ds.data_vars, **ds.coords}.items():
        assert "units" in var.attrs and "long_name" in var.attrs, name


def test_realisation_0_is_the_single_realisation_run(cfg, stores, stage_stores):
    """Realisation 0 of a two-realisation run is, bit for bit, the run with one."""
    root, _ = stores
    paths = [root / f"{n}.zarr" for n in ("system", "bank", "fits")]
    single = as_settings(one_realization(cfg, ("rising", "random")))
    k3_one = section4_tasks.run_k3_stage(*paths, single)
    k3_two = open_store(stage_stores / "k3.zarr").load()
    assert k3_one.sizes["realization"] == 1
    for name in ("mirror_variance", "strehl", "variance_estimates", "variance_mean"):
        np.testing.assert_array_equal(k3_one[name][0].values, k3_two[name][0].values)
    # the scenario runs, with the same k3 (the adjusted runs read it from k3.zarr)
    ad_one = section4_tasks.run_adaptive_stage(*paths, stage_stores / "k3.zarr", single)
    ad_two = open_store(stage_stores / "adaptive.zarr").load()
    assert ad_one.sizes["realization"] == 1
    for name in ("rising", "random"):
        one, two = ad_one.sel(scenario=name), ad_two.sel(scenario=name)
        for var in ("strehl", "defocus", "mirror_variance", "strehl_final", "initial_theta50"):
            np.testing.assert_array_equal(one[var][0].values, two[var][0].values, err_msg=var)
    assert np.isnan(ad_one.strehl_gained_spread).all()  # one realisation: no spread


def test_adjusted_and_held_runs_follow_the_schedule(cfg, stage_stores):
    ds = open_store(stage_stores / "adaptive.zarr").load()
    assert ds["defocus"].dims == ("realization", "scenario", "mode", "iteration")
    assert list(ds["mode"].values) == ["adjusted", "held"]
    ctl = cfg["adaptive"]["controller"]
    start, period = ctl["start"], ctl["period"]
    bank = defocus_values(cfg)
    n = 3 * cfg["adaptive"]["iterations_per_seeing"]
    assert ds.sizes["iteration"] == n and ds.sizes["realization"] == 2
    total_switches = 0
    for name, r in itertools.product(ds.scenario.values, range(2)):
        run = ds.sel(scenario=name).isel(realization=r)
        held = run.defocus.sel(mode="held").values
        assert np.all(held == float(run.initial_defocus))
        adj = run.defocus.sel(mode="adjusted").values
        assert adj[0] == float(run.initial_defocus)
        changes = np.flatnonzero(np.diff(adj)) + 1  # iterations from which a new defocus acts
        assert all(t >= start and (t - start) % period == 0 for t in changes), changes
        assert int(run.switches.sel(mode="adjusted")) == changes.size
        assert int(run.switches.sel(mode="held")) == 0
        assert all(np.any(np.abs(bank - d) < 1e-9) for d in np.unique(adj))
        total_switches += changes.size
        # seeing per iteration: the steps, iterations_per_seeing each
        per = cfg["adaptive"]["iterations_per_seeing"]
        np.testing.assert_array_equal(run.seeing.values, np.repeat(run.seeing_step.values, per))
        for mode in ("adjusted", "held"):
            s = run.strehl.sel(mode=mode).values
            np.testing.assert_allclose(
                run.strehl_running.sel(mode=mode).values, np.cumsum(s) / np.arange(1, n + 1)
            )
            assert float(run.strehl_final.sel(mode=mode)) == pytest.approx(s.mean())
        gained = run.strehl_final.sel(mode="adjusted") - run.strehl_final.sel(mode="held")
        assert float(run.strehl_gained) == pytest.approx(float(gained), abs=1e-15)
    assert total_switches > 0  # the controller acted somewhere
    # the realisations differ (own screen and noise), on the same seeing sequence
    assert not np.allclose(ds.strehl[0], ds.strehl[1])
    assert not np.allclose(ds.initial_theta50[0], ds.initial_theta50[1])
    # summaries over the realisations
    final = ds.strehl_final.values
    np.testing.assert_allclose(ds.strehl_final_mean, final.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(ds.strehl_final_spread, final.std(axis=0, ddof=1), rtol=1e-9)
    np.testing.assert_allclose(ds.strehl_gained_mean, ds.strehl_gained.mean("realization"))
    np.testing.assert_allclose(
        ds.strehl_gained_spread, ds.strehl_gained.std("realization", ddof=1), rtol=1e-9
    )
    assert set(ds.magnitude.values) == {5.0, 11.0}
    assert ds.attrs["k3"] == pytest.approx(float(open_store(stage_stores / "k3.zarr").k3))
    for name, var in {**ds.data_vars, **ds.coords}.items():
        assert "units" in var.attrs and "long_name" in var.attrs, name
    assert ds["seeing"].attrs["units"] == "arcsec" and ds["defocus"].attrs["units"] == "m"
    assert ds["time"].attrs["units"] == "s"


def test_scenario_runs_are_deterministic_and_worker_independent(settings, stores, stage_stores):
    root, _ = stores
    ref = open_store(stage_stores / "k3.zarr").load()
    again = section4_tasks.run_k3_stage(
        root / "system.zarr", root / "bank.zarr", root / "fits.zarr", settings, n_workers=2
    )
    np.testing.assert_array_equal(again.mirror_variance.values, ref.mirror_variance.values)
    paths = (str(root / "system.zarr"), str(root / "bank.zarr"))
    ctx = section4_tasks.section4_inputs(*paths, settings)
    (sc, *_) = scenarios.expand_scenarios(settings)
    plan = scenarios.ScenarioPlan(0.3, 0.4, 0.5, 0.45, 0.4)
    a = scenarios.run_scenario(ctx.system, sc, "adjusted", plan, 1.2, ctx.make, ctx.bank_defocus)
    b = scenarios.run_scenario(ctx.system, sc, "adjusted", plan, 1.2, ctx.make, ctx.bank_defocus)
    np.testing.assert_array_equal(a["strehl"], b["strehl"])
    np.testing.assert_array_equal(a["defocus"], b["defocus"])
    # the task of realisation 1 on its own is the stored one, whatever ran before it
    ad = open_store(stage_stores / "adaptive.zarr").load()
    sc = next(s for s in scenarios.expand_scenarios(settings) if s.name == "random")
    run = ad.sel(scenario="random").isel(realization=1)
    plan = scenarios.ScenarioPlan(
        float(run.gain), float(run.gain_seeing), float(run.initial_defocus),
        float(run.initial_defocus_eq4), float(run.initial_theta50),
    )  # fmt: skip
    args = (*paths, settings, sc, "held", plan)
    r, name, mode, out, _ = section4_tasks.scenario_task(*args, float(ad.attrs["k3"]), 1)
    assert (r, name, mode) == (1, "random", "held")
    np.testing.assert_array_equal(out["strehl"], run.strehl.sel(mode="held").values)


def test_snakemake_plans_the_sec4_targets(tmp_path):
    cmd = [
        sys.executable, "-m", "snakemake", "-n", "--snakefile", str(REPO / "Snakefile"),
        "--directory", str(tmp_path), "results/figures/fig6.png", "results/figures/fig3.png",
        "results/figures/magnitude_scan.png", "--configfile", str(TEST_CONFIG),
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    for rule in ("k3", "adaptive", "section4_figure", "fits", "sweep", "magnitude_scan"):
        assert f"rule {rule}:" in out or f"\n{rule} " in out, (rule, out)
    bad = tmp_path / "bad.yaml"
    bad.write_text("adaptive:\n  controller: {window: 40}\n")
    proc = subprocess.run(
        [*cmd, str(bad)], capture_output=True, text=True, timeout=120, check=False
    )
    assert proc.returncode != 0 and "adaptive.controller.window" in proc.stdout + proc.stderr


def test_per_scenario_zero_point_convention(cfg, stores, stage_stores):
    """A scenario may use YAO's per-aperture zero point: 1/area of Table 1's photons."""
    from curvao.system import photon_noise

    _, system = stores
    table = photon_noise(system, 11.0)
    yao = photon_noise(system, 11.0, "aperture")
    assert yao.star_photons == pytest.approx(table.star_photons / system.pupil_area)
    assert yao.sky_photons == pytest.approx(table.sky_photons / system.pupil_area)
    assert photon_noise(system, 11.0, None) == table == photon_noise(system, 11.0, "m2")
    ds = open_store(stage_stores / "adaptive.zarr").load()
    conv = dict(zip(ds["scenario"].values, ds["zero_point_per"].values, strict=True))
    assert conv["faint_aperture"] == "aperture" and conv["faint_m11"] == "m2"
