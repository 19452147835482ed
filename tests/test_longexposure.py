"""Tests of curvao.pipeline.sweep.longexposure: long-exposure images before the loop and their
theta50.

Measured here (configured seed), theta50 / theta50_reference (semi-analytic Kolmogorov):

* tiny test system (config/test.yaml: 48 px pupil, 64 x 256 screen, 20 frames), seeing
  0.4" and 1.0": 0.853 and 0.878. One short screen is a single sample of the large-scale
  tilt: eight independent screens give 0.85 .. 1.21 (sd ~0.12), hence the loose bound.
* the same pupil with a 64 x 4096 screen and 400 frames (78 pupil crossings): 0.911 and
  0.902; seeds 0..5 give 0.94 .. 1.00 at 0.4" and 0.92 .. 0.97 at 1.0". The tilt of the
  largest scales still varies from screen to screen, and a deficit of a few per cent grows
  with the seeing: at 1.0" r0(1.65 um) is only 2.6 pixels of 16 cm, and a pixelated screen
  scatters no light beyond half the 2" field (no power beyond its Nyquist frequency).
* paper system (config/config.yaml, measured outside the tests): 0.926 / 0.969 / 0.964 at
  0.2" / 0.829" / 1.4"; eight screens scatter by sd 0.15 (notes in
  src/curvao/pipeline/sweep/longexposure.py).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.fft

from curvao import store
from curvao.config import Settings, load_settings
from curvao.optics import focal_plane
from curvao.optics.pupil import make_annular_pupil
from curvao.pipeline.sweep.longexposure import (
    _TiltMeter,
    describe_cost,
    exposure_offsets,
    image_grid_size,
    make_longexposure_dataset,
    recentre,
)
from curvao.store.schema import load_system, require
from curvao.system import System, make_system_dataset
from curvao.units import ARCSEC

REPO = Path(__file__).resolve().parents[1]
CONFIGS = (REPO / "config" / "config.yaml", REPO / "config" / "test.yaml")


@pytest.fixture(scope="module")
def settings() -> Settings:
    return load_settings(*CONFIGS)


@pytest.fixture(scope="module")
def system_ds(settings):
    return make_system_dataset(settings)


@pytest.fixture(scope="module")
def longexp(settings, system_ds):
    return make_longexposure_dataset(System.from_dataset(system_ds, settings), settings)


def test_exposure_offsets_span_the_screen_without_wrapping():
    off = exposure_offsets(2048, 237, 500)
    assert off.dtype.kind == "i" and off.size == 500
    assert off[0] == 0 and off[-1] == 2048 - 237
    assert np.all(np.diff(off) >= 3) and np.all(np.diff(off) <= 4)  # 1811 / 499 = 3.63
    assert exposure_offsets(2048, 237, 1).tolist() == [0]
    with pytest.raises(ValueError, match="shorter"):
        exposure_offsets(100, 237, 10)


def test_image_grid_of_the_paper_pupil():
    # 220 px pupil on the 237 grid: pixels -110 .. 110 from the axis (221 px); 2 x 221 = 442
    # and 444 = 4 x 3 x 37, 446 = 2 x 223 are slow FFT sizes, 448 = 2^6 x 7 is fast.
    pupil = make_annular_pupil(237, 7.9 / 220, 7.9, 1.0)
    m = image_grid_size(pupil, 2.0)
    assert m == 224
    assert scipy.fft.next_fast_len(2 * m) == 2 * m


def test_recentre_equals_removing_the_tilt_from_the_phases():
    """Shifting the image by the tilt equals computing it from the untilted phases."""
    n, dx, lam = 40, 0.2, 1.65e-6
    pupil = make_annular_pupil(n, dx, 7.9, 1.0)
    rng = np.random.default_rng(1)
    k = np.fft.fftfreq(n) * n
    keep = np.hypot(k[:, None], k[None, :]) <= 4
    base = np.array(
        [np.fft.ifft2(np.where(keep, rng.normal(size=(n, n)), 0)).real * n * 0.8 for _ in range(5)]
    )
    x = (np.arange(n) - n // 2) * dx
    slope = (0.7, -0.45)  # d phase / dx, d phase / dy [rad/m]
    tilt = slope[0] * x[None, :] + slope[1] * x[:, None]
    img0 = focal_plane.long_exposure_image(base, pupil)
    img1 = focal_plane.long_exposure_image(base + tilt, pupil)
    scale = focal_plane.image_pixel_scale(lam, dx, img0.shape[0])
    # imaging convention: a phase rising along +x moves the image by lam / (2 pi) dphi/dx
    shift_px = tuple(lam / (2 * np.pi) * np.array(slope) / scale)
    assert np.abs(img1 - img0).max() > 0.1 * img0.max()  # the tilt does move the image
    # exact but for the complex64 FFTs of the images (relative rounding ~1e-7)
    np.testing.assert_allclose(recentre(img1, shift_px), img0, atol=1e-6 * img0.max())
    # the tilt meter reads the slope back from phases on the pupil pixels
    meter = _TiltMeter(pupil, dx)
    np.testing.assert_allclose(meter((base[0] + tilt)[pupil] - base[0][pupil]), slope, rtol=1e-9)


def test_the_stage_states_its_cost_in_exposures_and_transforms(longexp, settings, system_ds):
    system = System.from_dataset(system_ds, settings)
    n_real = longexp.sizes["realization"]
    n_seeing = longexp.sizes["seeing"]
    frames = settings.imaging.exposure_iterations
    line = describe_cost(settings, system.pupil)
    assert line.startswith(
        f"longexposure: {n_real} realisations x {n_seeing} seeing values = "
        f"{n_real * n_seeing} long exposures of {frames} frames, each frame one "
        f"{longexp.sizes['image_x']} px image FFT"
    )
    assert f"({n_real * n_seeing * frames / 1e6:.3g} M transforms" in line


def test_longexposure_dataset_schema(longexp, settings):
    ds = longexp
    seeing = settings.sweep.axes()[0]
    np.testing.assert_allclose(ds["seeing"].values, seeing)
    assert ds["image"].dims == ("seeing", "image_y", "image_x")
    assert ds["image"].dtype == np.float32
    n_fft = ds.sizes["image_x"]
    assert ds.sizes["image_y"] == n_fft == ds.attrs["fft_size"]
    # the full field sums to 1 (unit energy, by Parseval), up to float32 rounding
    np.testing.assert_allclose(ds["image"].sum(("image_y", "image_x")).values, 1.0, atol=1e-5)
    # axis at pixel n // 2, pixel = lambda / (n_fft dx) in arcsec
    dx = settings.telescope.diameter_m / settings.telescope.pupil_pixels
    scale = settings.loop.science_wavelength_m / (n_fft * dx) / ARCSEC
    assert ds["image_x"].values[n_fft // 2] == 0.0
    assert ds["image_x"].values[1] - ds["image_x"].values[0] == pytest.approx(scale, rel=1e-12)
    for name in ("theta50", "theta50_centred", "pointing_x", "pointing_y"):
        assert ds[name].dims == ("realization", "seeing") and ds[name].attrs["units"] == "arcsec"
    assert ds.sizes["realization"] == settings.realizations.longexposure
    assert ds["theta50_reference"].dims == ("seeing",)
    for name, var in {**ds.data_vars, **ds.coords}.items():
        assert "units" in var.attrs and "long_name" in var.attrs, name
    # the frames span the whole screen: (256 - 52) columns of 16.5 cm
    assert ds.attrs["frame_offset_last_px"] == 256 - 52
    assert ds.attrs["screen_span_m"] == pytest.approx((256 - 52) * dx)


def test_theta50_grows_with_seeing_and_follows_kolmogorov(longexp):
    t50 = longexp["theta50"].sel(realization=0).values
    ref = longexp["theta50_reference"].values
    assert np.all(np.diff(t50) > 0)
    assert np.all(np.diff(ref) > 0)
    # measured 0.853 and 0.878; one short screen scatters by sd ~0.12 (module notes)
    ratio = t50 / ref
    assert np.all((ratio > 0.8) & (ratio < 1.25)), ratio
    # realisation 1 has its own screen: another sample of the same statistics
    other = longexp["theta50"].sel(realization=1).values
    assert not np.array_equal(other, t50)
    assert np.all(np.diff(other) > 0)
    assert np.all((other / ref > 0.7) & (other / ref < 1.4)), other / ref
    # theta50 is recomputed independently from the stored image (float32) with the pixel
    # method: it must agree with the exact Fourier value to well under a pixel
    img = longexp["image"].isel(seeing=-1).values.astype(float)
    scale = longexp.attrs["pixel_scale_arcsec"] * ARCSEC
    t_pix = focal_plane.theta50(img, scale, method="pixel") / ARCSEC
    assert t_pix == pytest.approx(t50[-1], rel=0.01)


def test_theta50_on_a_long_screen_matches_kolmogorov():
    """78 pupil crossings average the tilt down: the ensemble value within a few per cent."""
    settings = load_settings(
        *CONFIGS,
        overrides={
            "atmosphere": {"screen_pixels": [64, 4096]},
            "imaging": {"exposure_iterations": 400},
        },
    )
    system = System.from_dataset(make_system_dataset(settings), settings)
    ds = make_longexposure_dataset(system, settings, realizations=1).isel(realization=0)
    ratio = (ds["theta50"] / ds["theta50_reference"]).values
    # measured 0.911 and 0.902 (other screens, seeds 0..5: 0.94 .. 1.00 at 0.4", 0.92 .. 0.97
    # at 1.0"); against 0.853 and 0.878 with the 256-column screen of the test config
    assert np.all((ratio > 0.85) & (ratio < 1.1)), ratio
    # the mean tilt of 78 crossings points the image close to the axis: re-centring on it
    # changes theta50 by little (< 0.03 % measured), unlike on one short screen
    assert np.hypot(ds["pointing_x"], ds["pointing_y"]).max() < 0.1 * ds["theta50"].min()
    np.testing.assert_allclose(ds["theta50_centred"], ds["theta50"], rtol=0.03)


def test_load_system_rejects_malformed_stores(tmp_path, settings, system_ds):
    good = system_ds.copy()
    good.attrs.update(store.provenance(settings, "system"))
    path = tmp_path / "system.zarr"
    store.write_store(good, path)
    system = load_system(path, settings)
    assert system.screen.shape == settings.atmosphere.screen_pixels

    missing = tmp_path / "missing.zarr"
    store.write_store(good.drop_vars("screen"), missing)
    with pytest.raises(ValueError, match=r"missing\.zarr.*'screen' is missing"):
        load_system(missing, settings)

    wrong = tmp_path / "wrong.zarr"
    bad = good.assign(pupil=good["pupil"].transpose("x", "y"))
    store.write_store(bad, wrong)
    with pytest.raises(ValueError, match=r"wrong\.zarr: variable 'pupil' has dims \('x', 'y'\)"):
        load_system(wrong, settings)


def test_require_needs_coordinates(system_ds):
    ds = system_ds.drop_vars("screen_x")
    with pytest.raises(ValueError, match="no 'screen_x' coordinate"):
        require(ds, "somewhere.zarr", {"screen": ("screen_y", "screen_x")})
