"""The Python interface (curvao.simulation and the top-level names) on the tiny test
system: its loops are the pipeline's, its PSF is an independent computation of the same
Strehl, its configuration merges onto the packaged defaults."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

import curvao
from curvao.config import DEFAULT_CONFIG, ConfigError, load_config
from curvao.control.bank import make_bank_entry
from curvao.pipeline.runner.loop_runs import run_loop
from curvao.plots import plot_influence_function, plot_psf, plot_pupil, plot_sweep_slice

REPO = Path(__file__).resolve().parents[1]
TEST_CONFIG = REPO / "config" / "test.yaml"


@pytest.fixture(scope="module")
def system():
    return curvao.build_system(TEST_CONFIG)


@pytest.fixture(scope="module")
def loop(system):
    return curvao.closed_loop(system, seeing_arcsec=0.4, defocus_m=0.5, gain=0.3, psf_frames=None)


def test_defaults_are_package_data_and_the_clone_shows_them():
    assert DEFAULT_CONFIG.is_file()
    assert DEFAULT_CONFIG.parent == Path(curvao.config.__file__).resolve().parent
    assert (REPO / "config" / "config.yaml").resolve() == DEFAULT_CONFIG


def test_a_file_names_only_what_differs(tmp_path):
    mine = tmp_path / "mine.yaml"
    mine.write_text("loop:\n  gain: 0.3\n")
    cfg = load_config(mine)
    assert cfg["loop"]["gain"] == 0.3
    defaults = load_config()
    assert cfg["seed"] == defaults["seed"]
    assert cfg["loop"]["iterations"] == defaults["loop"]["iterations"]
    # files and mappings merge in the order given; the default file changes nothing
    both = load_config(DEFAULT_CONFIG, mine, {"loop": {"gain": 0.7}})
    assert both["loop"]["gain"] == 0.7


def test_a_bad_key_is_named_before_anything_is_built():
    with pytest.raises(ConfigError, match=r"telescope\.diameter_m"):
        curvao.build_system({"telescope": {"diameter_m": -1}})
    with pytest.raises(ConfigError, match=r"YAML file .* or a mapping"):
        load_config(3.6)


def test_closed_loop_is_the_pipelines_loop(system, loop):
    cmat = make_bank_entry(system, system.settings, 0.5)["command_matrix"].values
    res = run_loop(system, cmat, 0.4, 0.5, 0.3, keep_voltages=False)
    assert loop.strehl == res.strehl
    np.testing.assert_array_equal(loop.series["strehl"].values, res.strehl_series)
    assert loop.series["time"].attrs["units"] == "s"
    assert loop.series.sizes["time"] == system.settings.loop.iterations


def test_psf_on_axis_is_the_loops_strehl(loop):
    """The PSF (one FFT per frame) on its axis is the mean of |<exp(i phi)>|^2, which the loop
    sums directly: two computations of the long-exposure Strehl."""
    psf = loop.psf
    assert psf.attrs["frames"] == loop.series.sizes["time"] - loop.discard
    axis = float(psf.sel(x=0.0, y=0.0))
    assert axis == pytest.approx(loop.strehl, rel=1e-5)
    assert 0.05 < loop.strehl < 0.95  # a partly corrected image, not a trivial one
    # pixel scale: lambda / (n_fft dx) in arcsec
    assert psf.x.attrs["units"] == "arcsec"


def test_psf_of_a_flat_wavefront_peaks_at_one(system):
    """Weak turbulence (seeing 0.001") and no noise: the PSF is the diffraction-limited one,
    whose peak the normalisation sets to 1."""
    calm = curvao.closed_loop(system, 0.001, 0.5, 0.3, iterations=30, psf_frames=5)
    assert float(calm.psf.max()) == pytest.approx(1.0, abs=1e-3)
    assert calm.strehl == pytest.approx(1.0, abs=1e-3)


def test_residual_phase_is_the_last_iteration(loop):
    phase = loop.residual_phase.values
    inside = ~np.isnan(phase)
    assert np.std(phase[inside]) == pytest.approx(float(loop.series.residual_rms[-1]), rel=1e-4)
    assert abs(np.mean(phase[inside])) < 1e-5 * np.std(phase[inside])  # piston removed
    assert loop.residual_phase.attrs["units"] == "rad"


def test_sweep_points_are_closed_loops(system, loop):
    ds = curvao.sweep(system, [0.4, 1.0], [0.5], [0.3, 0.6])
    assert ds["strehl"].dims == ("seeing", "defocus", "gain")
    assert float(ds.strehl.sel(seeing=0.4, defocus=0.5, gain=0.3)) == loop.strehl
    assert ds.seeing.attrs["units"] == "arcsec"


def test_a_bank_is_used_at_its_own_defocus_only(system):
    bank = curvao.command_matrices(system, [0.5])
    assert bank.sizes["defocus"] == 1
    with pytest.raises(ValueError, match=r"no command matrix at l = 1\.0 m"):
        curvao.closed_loop(system, 0.4, 1.0, 0.3, calibration=bank, iterations=30)


def test_pupil_views(system):
    labels = curvao.subaperture_image(system)
    assert np.nanmax(labels.values) + 1 == sum(system.settings.wfs.rings)
    assert int(curvao.pupil_image(system).sum()) == int(system.pupil.sum())
    # every sub-aperture keeps its equal share of the pupil area (within the 5 % the
    # configuration's validation demands)
    counts = np.bincount(labels.values[~np.isnan(labels.values)].astype(int))
    assert np.ptp(counts) / counts.mean() < 0.1
    with pytest.raises(IndexError, match="actuator 99"):
        curvao.influence_function(system, 99)


def test_plot_helpers_draw(system, loop):
    ds = curvao.sweep(system, [0.4, 1.0], [0.5, 1.0], [0.3])
    assert "12 sub-apertures" in plot_pupil(curvao.subaperture_image(system)).get_title()
    assert "PSF at 1.65 um" in plot_psf(loop.psf).get_title()
    ax = plot_influence_function(curvao.influence_function(system, 3))
    assert "electrode 3" in ax.get_title()
    assert len(plot_sweep_slice(ds.strehl.isel(gain=0)).get_lines()) == 2
    with pytest.raises(ValueError, match="2-D"):
        plot_sweep_slice(ds.strehl)


def test_curvao_config_prints_the_defaults_and_merges(tmp_path, capsys):
    from curvao.cli import main

    assert main(["config"]) == 0
    assert capsys.readouterr().out == DEFAULT_CONFIG.read_text()
    mine = tmp_path / "mine.yaml"
    mine.write_text("seed: 7\n")
    assert main(["config", str(mine)]) == 0
    merged = yaml.safe_load(capsys.readouterr().out)
    assert merged == load_config(mine)
    mine.write_text("loop: {gain: -1}\n")
    assert main(["config", str(mine)]) == 2
    assert "loop.gain" in capsys.readouterr().err
