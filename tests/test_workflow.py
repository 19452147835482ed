"""Rule-level test of the pipeline: run Snakemake on config/test.yaml in a scratch directory.

This is the guard of the pipeline's stages (system, bank, sweep, long exposure, fits,
Fig. 2): it runs in the default test run (no marker
deselects it). It checks the data products a user opens with ``xarray.open_zarr``: variables,
dimensions, physical coordinates, ``units``/``long_name`` attributes and provenance; that an
invalid configuration stops Snakemake before any job; and that a second run has nothing to do.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from conftest import snakemake_report
from curvao.config import config_hash, defocus_label, defocus_values, load_config, sweep_axes

REPO = Path(__file__).resolve().parents[1]
TEST_CONFIG = REPO / "config" / "test.yaml"
PROVENANCE = ("curvao_version", "config_hash", "seed", "created_utc")


def _snakemake(
    workdir: Path, *configfiles: Path, timeout: float = 600
) -> subprocess.CompletedProcess:
    cmd = [
        sys.executable, "-m", "snakemake", "-j2",
        "--snakefile", str(REPO / "Snakefile"),
        "--directory", str(workdir),
        "--configfile", *(str(p) for p in configfiles),
    ]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)


_report = snakemake_report


@pytest.fixture(scope="module")
def cfg() -> dict:
    return load_config(REPO / "config" / "config.yaml", TEST_CONFIG)


@pytest.fixture(scope="module")
def run_dir(test_config_run) -> Path:
    return test_config_run


def _check_conventions(ds: xr.Dataset, cfg: dict) -> None:
    for name, coord in ds.coords.items():
        assert "units" in coord.attrs, f"coordinate {name!r} has no 'units'"
    for name, var in ds.data_vars.items():
        assert "units" in var.attrs, f"variable {name!r} has no 'units'"
        assert "long_name" in var.attrs, f"variable {name!r} has no 'long_name'"
    for key in PROVENANCE:
        assert key in ds.attrs, f"provenance attribute {key!r} missing"
    # The stores record the configuration given on the command line (config.yaml + test.yaml).
    assert ds.attrs["config_hash"] == config_hash(cfg)
    assert ds.attrs["seed"] == cfg["seed"]


def test_system_store(run_dir, cfg):
    ds = xr.open_zarr(run_dir / "results" / "system.zarr", consolidated=True)
    assert {"pupil", "subaperture_map"} <= set(ds.data_vars)
    assert any(set(v.dims) == {"actuator", "y", "x"} for v in ds.data_vars.values()), (
        "no influence-function variable with dims (actuator, y, x)"
    )
    for dim in ("y", "x"):
        assert ds[dim].attrs["units"] == "m"
    _check_conventions(ds, cfg)


def test_bank_store(run_dir, cfg):
    ds = xr.open_zarr(run_dir / "results" / "bank.zarr", consolidated=True)
    assert set(ds["interaction_matrix"].dims) == {"defocus", "signal", "actuator"}
    assert set(ds["command_matrix"].dims) == {"defocus", "actuator", "signal"}
    assert set(ds["singular_values"].dims) == {"defocus", "mode"}
    assert ds["defocus"].attrs["units"] == "m"
    np.testing.assert_allclose(ds["defocus"].values, defocus_values(cfg), rtol=0, atol=1e-12)
    system = xr.open_zarr(run_dir / "results" / "system.zarr", consolidated=True)
    assert ds.sizes["actuator"] == system.sizes["actuator"]
    _check_conventions(ds, cfg)


def test_sweep_store(run_dir, cfg):
    ds = xr.open_zarr(run_dir / "results" / "sweep.zarr", consolidated=True)
    seeing, defocus, gain = sweep_axes(cfg)
    dims = ("realization", "seeing", "defocus", "gain")
    for name in ("strehl", "residual_rms", "turbulence_rms", "dm_phase_variance", "diverged"):
        assert ds[name].dims == dims, name
    assert ds.sizes["realization"] == cfg["realizations"]["count"] > 1
    np.testing.assert_allclose(ds["seeing"].values, seeing)
    np.testing.assert_allclose(ds["defocus"].values, defocus)
    np.testing.assert_allclose(ds["gain"].values, gain)
    assert ds["seeing"].attrs["units"] == "arcsec" and ds["defocus"].attrs["units"] == "m"
    assert bool(ds["done"].sel(realization=0).all())
    done = ds["done"].values
    strehl = ds["strehl"].values
    assert np.all(np.isfinite(strehl[done])) and np.all((strehl[done] > 0) & (strehl[done] <= 1))
    assert np.all(np.isnan(strehl[~done]))
    assert ds.attrs["stage"] == "sweep"
    _check_conventions(ds, cfg)
    assert (run_dir / "logs" / "sweep.log").is_file()


def test_longexposure_and_fits_stores(run_dir, cfg):
    le = xr.open_zarr(run_dir / "results" / "longexposure.zarr", consolidated=True)
    assert le["theta50"].dims == ("realization", "seeing")
    assert le["theta50"].attrs["units"] == "arcsec"
    assert le["image"].dims[0] == "seeing"
    assert np.all(np.diff(le["theta50"].values, axis=1) > 0)  # worse seeing, wider image
    _check_conventions(le, cfg)
    fits = xr.open_zarr(run_dir / "results" / "fits.zarr", consolidated=True)
    for name in ("l0", "g0", "strehl_optimum", "eq4_abscissa", "defocus_eq4", "strehl_eq4"):
        assert fits[name].dims == ("realization", "seeing"), name
    assert fits["strehl_constant"].dims == ("realization", "policy", "seeing")
    for name in ("l0_mean", "l0_spread", "strehl_optimum_mean", "strehl_optimum_spread"):
        assert fits[name].dims == ("seeing",), name
    assert np.isfinite(float(fits["k2"])) and float(fits["k2"]) > 0
    assert np.isfinite(float(fits["k2_spread"]))
    sweep = xr.open_zarr(run_dir / "results" / "sweep.zarr", consolidated=True)
    # the optimum is the sweep's maximum over defocus and gain, per realisation
    np.testing.assert_allclose(
        fits["strehl_optimum"].values, sweep["strehl"].max(["defocus", "gain"]).values
    )
    _check_conventions(fits, cfg)


def test_figure_2_files(run_dir):
    png = run_dir / "results" / "figures" / "fig2.png"
    pdf = run_dir / "results" / "figures" / "fig2.pdf"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert pdf.read_bytes()[:5] == b"%PDF-"


def test_section_4_stores_and_figures(run_dir, cfg):
    k3 = xr.open_zarr(run_dir / "results" / "k3.zarr", consolidated=True)
    assert np.isfinite(float(k3["k3"])) and float(k3["k3"]) > 0
    assert k3.sizes["realization"] == cfg["realizations"]["k3"]
    assert k3["mirror_variance"].dims == ("realization", "seeing", "iteration")
    assert np.isfinite(k3["k3_realization"].values).all() and np.isfinite(float(k3["k3_spread"]))
    _check_conventions(k3, cfg)
    ad = xr.open_zarr(run_dir / "results" / "adaptive.zarr", consolidated=True)
    assert {"realization", "scenario", "mode", "iteration"} <= set(ad.dims)
    assert ad.sizes["realization"] == cfg["realizations"]["adaptive"]
    assert ad["strehl"].dims == ("realization", "scenario", "mode", "iteration")
    assert list(ad["mode"].values) == ["adjusted", "held"]
    assert ad["strehl_final_spread"].dims == ("scenario", "mode")
    assert np.isfinite(ad["strehl_gained_spread"].values).all()
    assert ad.attrs["k3"] == float(k3["k3"])  # the pooled k3 drives the adjusted runs
    _check_conventions(ad, cfg)
    for n in (3, 4, 5, 6):
        png = run_dir / "results" / "figures" / f"fig{n}.png"
        if n == 3 or png.exists():
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png


def test_calibration_store_table_and_summary(run_dir, cfg):
    """The instrument-calibration target's products, made by the default run too."""
    ds = xr.open_zarr(run_dir / "results" / "calibration.zarr", consolidated=True)
    fits = xr.open_zarr(run_dir / "results" / "fits.zarr", consolidated=True)
    k3 = xr.open_zarr(run_dir / "results" / "k3.zarr", consolidated=True)
    assert float(ds["k2"]) == float(fits["k2"]) and float(ds["k3"]) == float(k3["k3"])
    np.testing.assert_array_equal(ds["seeing"].values, fits["seeing"].values)
    assert ds.attrs["n_subapertures"] == sum(cfg["wfs"]["rings"])
    _check_conventions(ds, cfg)
    table = (run_dir / "results" / "calibration" / "l0_table.csv").read_text().splitlines()
    rows = [line for line in table if not line.startswith("#")]
    assert rows[0].split(",")[0] == "seeing_arcsec" and len(rows) == 1 + ds.sizes["seeing"]
    summary = (run_dir / "results" / "calibration" / "summary.md").read_text()
    assert summary.startswith("# Instrument calibration") and "k3 (Eq. 5)" in summary


def test_magnitude_scan_store_and_figure(run_dir, cfg):
    ds = xr.open_zarr(run_dir / "results" / "magnitude_scan.zarr", consolidated=True)
    scan = cfg["magnitude_scan"]
    assert list(ds["zero_point"].values) == scan["zero_points"]
    assert list(ds["magnitude"].values) == scan["magnitudes"]
    assert ds["strehl_gained"].dims == ("realization", "zero_point", "magnitude")
    assert ds["photons_per_subaperture"].dims == ("zero_point", "magnitude")
    assert np.isfinite(ds["strehl_gained_spread"].values).all()
    _check_conventions(ds, cfg)
    png = run_dir / "results" / "figures" / "magnitude_scan.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (run_dir / "logs" / "magnitude_scan.log").is_file()


def test_bank_entries_and_logs(run_dir, cfg):
    for value in defocus_values(cfg):
        label = defocus_label(value)
        entry = run_dir / "results" / "bank" / f"defocus_{label}.zarr"
        ds = xr.open_zarr(entry, consolidated=True)
        assert "defocus" not in ds.dims
        assert (run_dir / "logs" / "bank" / f"defocus_{label}.log").is_file()
    assert (run_dir / "logs" / "system.log").is_file()
    assert (run_dir / "logs" / "bank.log").is_file()


def test_fft_plans_cover_every_bank_grid(run_dir):
    """The plans job ran first, alone, for exactly the grids the bank's sensors use."""
    import json

    doc = json.loads((run_dir / "results" / "fft_plans.json").read_text())
    bank = xr.open_zarr(run_dir / "results" / "bank.zarr", consolidated=True)
    assert sorted(r["grid"] for r in doc["grids"]) == sorted(
        set(int(n) for n in bank["fresnel_grid"].values)
    )
    assert all(r["transform_ms"] > 0 for r in doc["grids"])
    log = (run_dir / ".snakemake" / "log").glob("*.snakemake.log")
    text = min(log, key=lambda p: p.stat().st_mtime).read_text()  # the first run
    # Snakemake announces each job as "rule NAME:"; the plans come before any bank entry
    assert text.index("rule fft_plans:") < text.index("rule bank_entry:")


def test_rerun_has_nothing_to_do(run_dir):
    proc = _snakemake(run_dir, TEST_CONFIG, timeout=120)
    assert proc.returncode == 0, _report(proc)
    assert "Nothing to be done" in proc.stdout + proc.stderr, _report(proc)


def test_the_report_captions_the_runs_own_configuration(run_dir):
    """``snakemake --report`` with the run's configuration collects its figures; without it
    the captions would quote the default configuration's values, and it is refused, naming
    the stores made with the other one."""
    base = [
        sys.executable, "-m", "snakemake", "--cores", "2", "--snakefile", str(REPO / "Snakefile"),
        "--directory", str(run_dir),
    ]  # fmt: skip
    report = run_dir / "report.html"
    proc = subprocess.run(
        [*base, "--report", str(report), "--configfile", str(TEST_CONFIG)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, _report(proc)
    assert report.stat().st_size > 0
    proc = subprocess.run(
        [*base, "--report", str(run_dir / "other.html")],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode != 0, _report(proc)
    assert "another configuration" in proc.stderr and "fits.zarr" in proc.stderr, _report(proc)
    assert not (run_dir / "other.html").exists()


def test_invalid_config_fails_before_any_job(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("loop:\n  not_a_real_key: 3\n")
    proc = _snakemake(tmp_path, TEST_CONFIG, bad, timeout=120)
    output = proc.stdout + proc.stderr
    assert proc.returncode != 0, _report(proc)
    assert "loop.not_a_real_key" in output, _report(proc)
    assert not (tmp_path / "results").exists()
    assert "Building DAG" not in output


def test_every_store_output_is_kept_while_its_job_runs():
    """A directory output without ``update()`` is deleted by Snakemake before its job runs,
    so a forced rerun that fails loses the finished store (docs/integrity.md); every
    store output of every rule file is flagged."""
    bare = []
    for smk in sorted((REPO / "workflow" / "rules").glob("*.smk")):
        for number, line in enumerate(smk.read_text().splitlines(), start=1):
            if "directory(" in line and "update(directory(" not in line:
                bare.append(f"{smk.name}:{number}: {line.strip()}")
    assert not bare, "store outputs without update(): " + "; ".join(bare)


def test_snakemake_lint_reports_only_the_per_rule_environments(tmp_path):
    """``snakemake --lint`` is clean apart from its advice to give each rule a conda
    environment or container, which does not apply to a pip-installed package whose
    environment every rule shares (docs/contributing.md)."""
    cmd = [
        sys.executable, "-m", "snakemake", "--lint", "-j1",
        "--snakefile", str(REPO / "Snakefile"), "--directory", str(tmp_path),
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    titles = {
        line.strip()
        for line in (proc.stdout + proc.stderr).splitlines()
        if line.strip().startswith("* ")
    }
    assert titles, _report(proc)  # the linter ran and reported the one advice below
    assert titles == {"* Specify a conda environment or container for each rule.:"}, titles
