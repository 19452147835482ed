"""One's own instrument: the system file `curvao instrument` writes (grids scaled by Eq. 4),
its prediction of l0 against the published run, and the cost a dry run prints."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from curvao.cli import main
from curvao.config import load_config, load_settings
from curvao.config.sections.system import (
    MAX_SUBAPERTURE_AREA_ERROR,
    required_screen_columns,
    subaperture_area_error,
)
from curvao.pipeline.instrument.system_file import instrument_config, predicted_l0
from curvao.pipeline.sweep.tasks import planned_cost, task_cost
from curvao.store import open_store

REPO = Path(__file__).resolve().parents[1]
PUBLISHED = REPO / "published" / "paper"


@pytest.mark.parametrize(
    ("diameter", "obstruction", "n_sub", "rings"),
    [
        (3.6, 1.0, 36, None),
        (3.6, 1.1, 19, [1, 6, 12]),
        (8.2, 1.116, 60, None),
        (1.5, 0.4, 12, None),
    ],
)
def test_the_system_file_validates_and_holds_the_predicted_optimum(
    diameter, obstruction, n_sub, rings
):
    system = instrument_config(diameter, obstruction, n_sub, rings)
    cfg = load_config(system)  # validates, naming a key otherwise
    assert sum(cfg["wfs"]["rings"]) == n_sub
    tel = cfg["telescope"]
    error = subaperture_area_error(diameter, obstruction, tel["pupil_pixels"], cfg["wfs"]["rings"])
    assert error <= MAX_SUBAPERTURE_AREA_ERROR
    settings = load_settings(system)
    seeing, defocus, _ = settings.sweep.axes()
    # the sweep reaches past Eq. 4's optimum at the largest seeing, the bank holds the sweep
    assert defocus.max() >= 1.5 * predicted_l0(cfg, float(seeing.max())) * (1 - 1e-9)
    assert defocus.min() <= predicted_l0(cfg, float(seeing.min()))
    bank = np.asarray(settings.bank.defocus_m)
    assert all(np.isclose(bank, d).any() for d in defocus)
    assert cfg["atmosphere"]["screen_pixels"][1] >= required_screen_columns(
        cfg, cfg["loop"]["iterations"], cfg["loop"]["rate_hz"]
    )


def test_the_paper_system_gets_about_the_papers_grid():
    """From D, obstruction and N alone the paper's system gets a sweep to 1.8 m (the paper's
    0.1-1.8 m) and a bank to 4.5 m."""
    system = instrument_config(7.9, 1.0, 80)
    assert system["wfs"]["rings"] == [8, 16, 24, 32]
    assert system["sweep"]["defocus_m"]["stop"] == pytest.approx(1.8)


@pytest.mark.skipif(not (PUBLISHED / "fits.zarr").exists(), reason="no published run")
def test_predicted_l0_is_eq4_of_the_published_long_exposures():
    """The analytic theta50 (Kolmogorov OTF) through Eq. 4 with the published k2 gives the
    published Eq. 4 defocus, from simulated long exposures, within three standard errors of
    their mean theta50."""
    fits = open_store(PUBLISHED / "fits.zarr")
    cfg = load_config(PUBLISHED / "config.yaml")
    n = fits.sizes["realization"]
    for s in fits["seeing"].values:
        predicted = predicted_l0(cfg, float(s), float(fits["k2"]))
        simulated = float(fits["defocus_eq4_unsnapped"].sel(seeing=s).mean())
        spread = float(fits["theta50_spread"].sel(seeing=s) / fits["theta50_mean"].sel(seeing=s))
        assert abs(predicted / simulated - 1) < 3 * spread / np.sqrt(n), s


def test_curvao_instrument_writes_a_file_that_loads(tmp_path, capsys):
    out = tmp_path / "mine.yaml"
    args = ["instrument", "--diameter", "3.6", "--obstruction", "1.0", "--subapertures", "36"]
    assert main([*args, "-o", str(out)]) == 0
    assert "snakemake -n calibration" in capsys.readouterr().out
    assert yaml.safe_load(out.read_text()) == instrument_config(3.6, 1.0, 36)
    assert load_config(out)["wfs"]["rings"] == [7, 12, 17]
    assert main([*args, "-o", str(out)]) == 2  # no silent overwrite
    assert "--force" in capsys.readouterr().err
    assert main([*args, "--rings", "10", "10"]) == 2
    assert "sum to subapertures = 36" in capsys.readouterr().err


def test_planned_cost_counts_the_sweeps_loops():
    settings = load_settings(REPO / "config" / "test.yaml")
    seeing, defocus, gains = settings.sweep.axes()
    first = [(0, i, j) for i in range(seeing.size) for j in range(defocus.size)]
    total = sum(task_cost(settings, first).values())
    assert total == seeing.size * defocus.size * gains.size * settings.loop.iterations
    line = planned_cost(settings, 1)
    assert f"{settings.realizations.count} realisations of {seeing.size} seeing" in line


def test_a_dry_run_prints_the_cost(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "snakemake", "-n", "-s", str(REPO / "Snakefile"), "calibration",
         "--configfile", str(REPO / "config" / "test.yaml")],
        cwd=tmp_path, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert "curvao: the sweep:" in done.stderr + done.stdout
