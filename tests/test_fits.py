"""Tests of curvao.pipeline.sweep.fits: optimum per seeing, constant-defocus curves, Eq. 4 and the
k2 fit.

The sweep datasets here are synthetic, with a known maximum: Strehl
``0.9 - (l - l_true)^2 - 0.1 (g - 0.5)^2`` on the sweep grid, so that the best defocus is
``l_true`` and the best gain 0.5 for every defocus, plus NaN cells (not computed).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from curvao import store
from curvao.config import Settings, load_settings
from curvao.control.bank import snap
from curvao.optics import seeing_limited
from curvao.pipeline.sweep.fits import eq4_abscissa, fit_through_origin, make_fits_dataset
from curvao.pipeline.sweep.optimum import constant_defocus_curves, optimum
from curvao.units import ARCSEC, seeing_to_r0

REPO = Path(__file__).resolve().parents[1]

SEEING = np.array([0.2, 0.4, 0.6, 0.8, 1.0])
DEFOCUS = np.round(np.arange(1, 19) * 0.1, 9)  # 0.1 .. 1.8 m
GAIN = np.round(np.arange(1, 11) * 0.1, 9)  # 0.1 .. 1.0
L_TRUE = np.array([0.2, 0.4, 0.5, 0.7, 0.9])


@pytest.fixture(scope="module")
def settings() -> Settings:
    return load_settings(REPO / "config" / "config.yaml")


def synthetic_sweep(l_true=L_TRUE, seeing=SEEING) -> xr.Dataset:
    d = DEFOCUS[None, :, None]
    g = GAIN[None, None, :]
    strehl = 0.9 - (d - np.asarray(l_true)[:, None, None]) ** 2 - 0.1 * (g - 0.5) ** 2
    strehl = np.array(strehl)
    strehl[0, 5:, :] = np.nan  # not computed (yet)
    strehl[2, :, 9] = np.nan
    strehl[1, 3, 4] = np.nan  # l = 0.4 m at g = 0.5, the true optimum of seeing 0.4
    return xr.Dataset(
        {"strehl": (("seeing", "defocus", "gain"), strehl, {"units": "1", "long_name": "S"})},
        coords={
            "seeing": ("seeing", seeing, {"units": "arcsec", "long_name": "seeing"}),
            "defocus": ("defocus", DEFOCUS, {"units": "m", "long_name": "defocus"}),
            "gain": ("gain", GAIN, {"units": "1", "long_name": "gain"}),
        },
    )


def synthetic_longexposure(theta50_arcsec, seeing=SEEING) -> xr.Dataset:
    return xr.Dataset(
        {"theta50": ("seeing", np.asarray(theta50_arcsec, float), {"units": "arcsec"})},
        coords={"seeing": ("seeing", seeing, {"units": "arcsec"})},
    )


# ------------------------------------------------------------------------------------------
# k2 fit
# ------------------------------------------------------------------------------------------


def test_fit_through_origin_recovers_slope_and_its_standard_error():
    rng = np.random.default_rng(11)
    x = np.linspace(0.3, 2.0, 22)
    k, sigma, trials = 0.68, 0.06, 4000
    fits = np.array(
        [fit_through_origin(x, k * x + rng.normal(0, sigma, x.size)) for _ in range(trials)]
    )
    slopes, errors = fits[:, 0], fits[:, 1]
    expected = sigma / np.sqrt(np.sum(x**2))  # analytic standard error of the slope
    # unbiased slope (to 4 standard errors of the mean of 4000 fits)
    assert abs(slopes.mean() - k) < 4 * expected / np.sqrt(trials)
    # the scatter of the fitted slopes is the analytic standard error (std of the std of
    # 4000 samples: 1.1 %) ...
    assert slopes.std(ddof=1) == pytest.approx(expected, rel=0.05)
    # ... and the standard error each fit reports from its own residuals estimates it
    # (E[s] = c4 sigma, c4 = 0.988 for 21 degrees of freedom)
    assert errors.mean() == pytest.approx(slopes.std(ddof=1), rel=0.05)
    # per fit, (slope - k) / error follows Student's t with 21 dof: median |t| = 0.686
    assert np.median(np.abs(slopes - k) / errors) == pytest.approx(0.686, rel=0.06)


def test_fit_through_origin_edge_cases():
    x = np.array([1.0, 2.0, 3.0, np.nan])
    y = np.array([2.0, 4.0, 6.0, 1.0])
    slope, err = fit_through_origin(x, y)
    assert slope == pytest.approx(2.0, rel=1e-15)
    assert err == pytest.approx(0.0, abs=1e-15)
    # by hand: sum xy = 1 + 6 + 2 = 9, sum x^2 = 1 + 4 + 4 = 9, k = 1
    slope, err = fit_through_origin([1.0, 2.0, 2.0], [1.0, 3.0, 1.0])
    assert slope == pytest.approx(1.0)
    # residuals 0, 1, -1: s^2 = 2 / 2, se = sqrt(1 / 9)
    assert err == pytest.approx(1.0 / 3.0)
    with pytest.raises(ValueError, match="at least 2"):
        fit_through_origin([1.0, np.nan], [1.0, 2.0])
    with pytest.raises(ValueError, match="zero"):
        fit_through_origin([0.0, 0.0], [1.0, 2.0])


# ------------------------------------------------------------------------------------------
# Eq. 4
# ------------------------------------------------------------------------------------------


def test_eq4_abscissa_hand_check_for_the_paper(settings):
    # (1.65 / 0.7)^(1/5) = 1.187072; f = 60 x 7.9 = 474 m; f^2 sqrt(80) / 7.9 = 254 375 m;
    # times 1 arcsec = 4.848137e-6 rad: 1.46395 m
    x1 = eq4_abscissa(ARCSEC, 1.65e-6, 0.7e-6, 474.0, 80, 7.9)
    assert x1 == pytest.approx(1.46395, rel=2e-5)
    # equal wavelengths: the factor is f^2 sqrt(N) / D alone; linear in theta50
    assert eq4_abscissa(2 * ARCSEC, 1e-6, 1e-6, 474.0, 80, 7.9) == pytest.approx(
        2 * 474.0**2 * np.sqrt(80) / 7.9 * ARCSEC
    )
    # at 0.8" seeing, theta50(1.65 um) = 0.734" (Kolmogorov, annular pupil): x ~ 1 m, and the
    # paper's k2 = 0.68 gives l0 ~ 0.7 m, inside the 0.6 .. 0.8 m where the loops peak
    theta = seeing_limited.kolmogorov_theta50(1.65e-6, float(seeing_to_r0(0.8, 1.65e-6)), 7.9, 1.0)
    assert theta / ARCSEC == pytest.approx(0.734, abs=0.002)
    x = eq4_abscissa(theta, 1.65e-6, 0.7e-6, 474.0, 80, 7.9)
    assert x == pytest.approx(1.075, abs=0.003)
    assert 0.68 * x == pytest.approx(0.73, abs=0.01)
    arr = eq4_abscissa(np.array([1.0, 2.0]) * ARCSEC, 1.65e-6, 0.7e-6, 474.0, 80, 7.9)
    np.testing.assert_allclose(arr, [x1, 2 * x1])


# ------------------------------------------------------------------------------------------
# optimum and constant-defocus curves
# ------------------------------------------------------------------------------------------


def test_snap():
    np.testing.assert_allclose(snap([0.04, 0.26, 0.5, 2.7], DEFOCUS), [0.1, 0.3, 0.5, 1.8])
    assert np.isnan(snap([np.nan], DEFOCUS)[0])


def test_optimum_finds_the_known_maximum_ignoring_nan():
    sweep = synthetic_sweep()
    opt = optimum(sweep)
    # seeing 0.4": the true optimum (0.4 m, 0.5) is NaN; the best finite cells are
    # (0.4 m, 0.4 or 0.6), strehl 0.9 - 0.001, and ties go to the smaller gain
    expected_l0 = L_TRUE.copy()
    expected_g0 = np.array([0.5, 0.4, 0.5, 0.5, 0.5])
    np.testing.assert_allclose(opt["l0"].values, expected_l0, atol=1e-12)
    np.testing.assert_allclose(opt["g0"].values, expected_g0, atol=1e-12)
    np.testing.assert_allclose(
        opt["strehl_optimum"].values, [0.9, 0.899, 0.9, 0.9, 0.9], atol=1e-12
    )
    for name in ("l0", "g0", "strehl_optimum"):
        assert opt[name].dims == ("seeing",) and "units" in opt[name].attrs

    # a seeing without any finite Strehl gives NaN, the others are unaffected
    sweep["strehl"][3] = np.nan
    opt = optimum(sweep)
    assert np.isnan(opt["l0"][3]) and np.isnan(opt["g0"][3]) and np.isnan(opt["strehl_optimum"][3])
    np.testing.assert_allclose(opt["l0"].values[[0, 1, 2, 4]], L_TRUE[[0, 1, 2, 4]])
    # dimension order of the input does not matter (selection by name)
    flipped = synthetic_sweep().transpose("gain", "seeing", "defocus")
    np.testing.assert_allclose(optimum(flipped)["l0"], L_TRUE)


def test_constant_defocus_curves():
    sweep = synthetic_sweep()
    l0 = np.array([0.4, 0.4, np.nan, 0.7, 1.0])  # NaN ignored: min 0.4, mean 0.625, max 1.0
    curves = constant_defocus_curves(sweep, l0)
    assert list(curves["policy"].values) == ["minimum", "mean", "maximum"]
    held = [0.4, 0.6, 1.0]
    np.testing.assert_allclose(curves["constant_defocus"].values, held, atol=1e-12)
    assert curves["strehl_constant"].dims == ("policy", "seeing")
    for p, d in enumerate(held):
        # best gain 0.5 at any defocus: Strehl 0.9 - (d - l_true)^2 (analytic) ...
        expected = 0.9 - (d - L_TRUE) ** 2
        gain = np.full(SEEING.size, 0.5)
        if d > 0.55:  # ... but seeing 0.2" was computed only up to l = 0.5 m
            expected[0] = gain[0] = np.nan
        if d == 0.4:  # ... and at 0.4" (l = 0.4 m, g = 0.5) is NaN: g = 0.4 gives 0.001 less
            expected[1] -= 0.001
            gain[1] = 0.4
        np.testing.assert_allclose(curves["strehl_constant"].values[p], expected, atol=1e-12)
        np.testing.assert_allclose(curves["gain_constant"].values[p], gain, atol=1e-12)
    with pytest.raises(ValueError, match="one value per seeing"):
        constant_defocus_curves(sweep, l0[:3])
    with pytest.raises(ValueError, match="no finite value"):
        constant_defocus_curves(sweep, np.full(SEEING.size, np.nan))


# ------------------------------------------------------------------------------------------
# the fits dataset
# ------------------------------------------------------------------------------------------


def _theta50_for(l_target, settings, k2):
    """theta50 [arcsec] whose Eq. 4 defocus is l_target for a given k2."""
    unit = eq4_abscissa(ARCSEC, 1.65e-6, 0.7e-6, 60 * 7.9, 80, 7.9)
    assert settings.telescope.focal_ratio == 60 and settings.wfs.n_subapertures == 80
    return np.asarray(l_target) / (k2 * unit)


def test_make_fits_dataset_on_a_consistent_synthetic_case(settings):
    # theta50 chosen so that l0 = 0.7 x abscissa exactly: k2 = 0.7 with zero error, the
    # Eq. 4 defocus is l0 and its Strehl the optimum (seeing 0.4": the NaN cell costs 0.001)
    sweep = synthetic_sweep()
    le = synthetic_longexposure(_theta50_for(L_TRUE, settings, 0.7))
    ds = make_fits_dataset(sweep, le, settings).isel(realization=0)
    assert float(ds["k2"]) == pytest.approx(0.7, rel=1e-12)
    assert float(ds["k2_uncertainty"]) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(ds["defocus_eq4"], L_TRUE, atol=1e-12)
    np.testing.assert_allclose(ds["strehl_eq4"], ds["strehl_optimum"], atol=1e-12)
    np.testing.assert_allclose(ds["eq4_abscissa"] * 0.7, L_TRUE, rtol=1e-12)
    assert ds["in_fit"].values.all()
    assert ds.attrs["fit_points"] == SEEING.size
    assert list(ds["policy"].values) == ["minimum", "mean", "maximum"]
    for name, var in {**ds.data_vars, **ds.coords}.items():
        assert "units" in var.attrs and "long_name" in var.attrs, name

    # noisy version: l0 snapped to the grid from a line of slope 0.6; one seeing not computed
    rng = np.random.default_rng(4)
    seeing = np.linspace(0.2, 1.4, 22)
    theta = 0.9 * seeing  # arcsec, roughly the 1.65 um long-exposure theta50
    x = eq4_abscissa(theta * ARCSEC, 1.65e-6, 0.7e-6, 474.0, 80, 7.9)
    l_true = snap(0.6 * x + rng.normal(0, 0.05, x.size), DEFOCUS)
    sweep = synthetic_sweep(l_true, seeing)
    sweep["strehl"][7] = np.nan
    ds = make_fits_dataset(sweep, synthetic_longexposure(theta, seeing), settings)
    ds = ds.isel(realization=0)
    edge = np.isclose(l_true, DEFOCUS[0]) | np.isclose(l_true, DEFOCUS[-1])
    assert edge.any()  # the smallest seeing's optimum falls on the grid's first value
    keep = (np.arange(22) != 7) & ~edge
    k_ref = np.sum(x[keep] * l_true[keep]) / np.sum(x[keep] ** 2)
    assert float(ds["k2"]) == pytest.approx(k_ref, rel=1e-12)
    assert float(ds["k2"]) == pytest.approx(0.6, abs=3 * float(ds["k2_uncertainty"]))
    assert not ds["in_fit"][7] and ds["in_fit"].sum() == keep.sum()
    np.testing.assert_array_equal(ds["at_grid_edge"].values, edge & (np.arange(22) != 7))
    np.testing.assert_allclose(ds["defocus_eq4"], snap(float(ds["k2"]) * x, DEFOCUS))
    assert np.isnan(ds["strehl_eq4"][7])


def test_an_optimum_on_the_edge_of_the_defocus_run_is_not_fitted(settings):
    """l0 on the first or last defocus run is a bound, not an optimum: flagged and left out
    of k2; where fewer than two interior points would remain, all are fitted and the store
    says so."""
    l_true = np.array([0.1, 0.4, 0.5, 0.7, 1.8])  # the first and last on the grid's ends
    theta = _theta50_for(np.array([0.3, 0.4, 0.5, 0.7, 1.0]), settings, 0.7)
    ds = make_fits_dataset(synthetic_sweep(l_true), synthetic_longexposure(theta), settings)
    one = ds.isel(realization=0)
    np.testing.assert_array_equal(one["at_grid_edge"], [True, False, False, False, True])
    np.testing.assert_array_equal(one["in_fit"], [False, True, True, True, False])
    assert float(one["k2"]) == pytest.approx(0.7, rel=1e-12)  # from the interior only
    assert ds.attrs["edge_points"] == 2 and ds.attrs["edge_points_fitted"] == 0
    # a window: the first and last defocus run at each seeing are its edges
    windowed = synthetic_sweep(l_true)
    windowed["strehl"][:, DEFOCUS > 1.0] = np.nan  # the sweep ran 0.1-1.0 m only
    assert make_fits_dataset(windowed, synthetic_longexposure(theta), settings)[
        "at_grid_edge"
    ].values[0].tolist() == [True, False, False, False, True]
    # every optimum on an edge: fitted all the same, and flagged
    edges = np.array([0.1, 0.1, 1.8, 1.8, 1.8])
    ds = make_fits_dataset(synthetic_sweep(edges), synthetic_longexposure(theta), settings)
    assert ds["in_fit"].values.all() and ds.attrs["edge_points_fitted"] == 1


def _write(ds: xr.Dataset, path: Path, settings: Settings, stage: str) -> xr.Dataset:
    ds = ds.copy()
    ds.attrs.update(store.provenance(settings, stage))
    store.write_store(ds, path)
    return store.open_store(path)


def test_malformed_input_stores_give_clear_errors(tmp_path, settings):
    sweep = synthetic_sweep()
    theta = _theta50_for(L_TRUE, settings, 0.7)
    good_le = _write(synthetic_longexposure(theta), tmp_path / "longexposure.zarr", settings, "all")

    missing = tmp_path / "sweep_missing.zarr"
    bad = _write(sweep.rename({"strehl": "strehl_ratio"}), missing, settings, "all")
    with pytest.raises(ValueError, match=r"sweep_missing\.zarr: variable 'strehl' is missing"):
        make_fits_dataset(bad, good_le, settings, sweep_path=missing)

    wrong = tmp_path / "sweep_dims.zarr"
    bad = _write(sweep.assign(strehl=sweep["strehl"].max("gain")), wrong, settings, "all")
    with pytest.raises(ValueError, match=r"sweep_dims\.zarr: variable 'strehl' has dims"):
        make_fits_dataset(bad, good_le, settings, sweep_path=wrong)

    le_path = tmp_path / "le_dims.zarr"
    bad_le = synthetic_longexposure(theta).rename({"seeing": "seeing_arcsec"})
    bad_le = _write(bad_le, le_path, settings, "all")
    with pytest.raises(ValueError, match=r"le_dims\.zarr: variable 'theta50' has dims"):
        make_fits_dataset(sweep, bad_le, settings, longexposure_path=le_path)

    shifted = _write(synthetic_longexposure(theta, SEEING + 0.01), tmp_path / "le_seeing.zarr",
                     settings, "all")  # fmt: skip
    with pytest.raises(ValueError, match=r"le_seeing\.zarr: seeing coordinate"):
        make_fits_dataset(sweep, shifted, settings, longexposure_path=tmp_path / "le_seeing.zarr")

    empty = sweep.copy(deep=True)
    empty["strehl"][1:] = np.nan
    with pytest.raises(ValueError, match="at least 2"):
        make_fits_dataset(empty, good_le, settings)


def test_realisations_are_fitted_each_and_k2_from_all(settings):
    """Two realisations with l0 on lines of slopes 0.6 and 0.8: each fit recovers its own
    slope, the pooled k2 is the least-squares slope through all points, and the spreads are
    the sample standard deviations over the two."""
    seeing = np.linspace(0.2, 1.4, 22)
    theta = 0.9 * seeing
    x = eq4_abscissa(theta * ARCSEC, 1.65e-6, 0.7e-6, 474.0, 80, 7.9)
    lines = [snap(k * x, DEFOCUS) for k in (0.6, 0.8)]
    sweep = xr.concat([synthetic_sweep(l0, seeing) for l0 in lines], dim="realization")
    sweep = sweep.assign_coords(realization=("realization", [0, 1]))
    # theta50 of three realisations (the long exposure may hold more than the sweep)
    le = xr.concat([synthetic_longexposure(theta, seeing)] * 3, dim="realization")
    le = le.assign_coords(realization=("realization", [0, 1, 2]))
    ds = make_fits_dataset(sweep, le, settings)
    assert ds.sizes["realization"] == 2 and ds["l0"].dims == ("realization", "seeing")
    for r, l0 in enumerate(lines):
        np.testing.assert_allclose(ds["l0"].isel(realization=r), l0)
        ref = np.sum(x * l0) / np.sum(x**2)
        assert float(ds["k2_realization"][r]) == pytest.approx(ref, rel=1e-12)
    both_x, both_l = np.r_[x, x], np.r_[lines[0], lines[1]]
    k, k_err = fit_through_origin(both_x, both_l)
    assert float(ds["k2"]) == pytest.approx(k, rel=1e-12)
    assert float(ds["k2_uncertainty"]) == pytest.approx(k_err, rel=1e-12)
    assert float(ds["k2_spread"]) == pytest.approx(np.std(ds["k2_realization"], ddof=1))
    np.testing.assert_allclose(ds["l0_mean"], (lines[0] + lines[1]) / 2)
    np.testing.assert_allclose(ds["l0_spread"], np.abs(lines[0] - lines[1]) / np.sqrt(2))
    assert ds.attrs["realizations"] == 2
    for name in ("k2", "k2_spread", "l0_mean", "l0_spread", "k2_realization"):
        assert "units" in ds[name].attrs and "long_name" in ds[name].attrs, name
    # a long exposure lacking a realisation of the sweep is refused, naming it
    with pytest.raises(ValueError, match=r"realisation\(s\) \[1\]"):
        make_fits_dataset(sweep, le.isel(realization=[0]), settings)
