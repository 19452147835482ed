"""The headline table read from a run's stores (curvao.release.results_table).

Synthetic stores with known values: each number of the table is checked against the
value computed here by hand from the same arrays.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from curvao.config import load_settings
from curvao.release.results_table import headline_numbers, markdown_table, mean_spread
from curvao.store import provenance, write_store

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def settings():
    return load_settings(REPO / "config" / "config.yaml", REPO / "config" / "test.yaml")


def test_mean_spread_uses_the_finite_values_and_the_sample_deviation():
    assert mean_spread([0.5, 0.7, np.nan]) == "0.600 +- 0.141 (n = 2)"
    assert mean_spread([0.25]) == "0.250 (n = 1)"
    assert mean_spread([np.nan, np.nan]) == "-"


def _sweep(settings) -> xr.Dataset:
    seeing = np.array([0.2, 0.8])
    defocus = np.array([0.2, 0.6, 1.1])
    gain = np.array([0.3, 0.6])
    strehl = np.full((3, 2, 3, 2), np.nan)
    strehl[0, 0] = [[0.90, 0.94], [0.85, 0.88], [0.80, 0.82]]
    strehl[1, 0, 1] = [0.86, 0.84]  # realisation 1 ran l = 0.6 m only (its window)
    strehl[2, 0, 1] = [np.nan, 0.90]  # realisation 2: one gain not finished
    ds = xr.Dataset(
        {"strehl": (("realization", "seeing", "defocus", "gain"), strehl)},
        coords={"realization": [0, 1, 2], "seeing": seeing, "defocus": defocus, "gain": gain},
    )
    return ds.assign_attrs(provenance(settings, "sweep"))


def _fits(settings) -> xr.Dataset:
    ds = xr.Dataset(
        {
            "l0": (("realization", "seeing"), [[0.2, 0.6], [0.3, 0.7]]),
            "strehl_optimum": (("realization", "seeing"), [[0.9, 0.5], [0.92, 0.46]]),
            "k2": ((), 0.7),
            "k2_uncertainty": ((), 0.02),
            "k2_spread": ((), 0.05),
        },
        coords={"realization": [0, 1], "seeing": [0.2, 0.8]},
    )
    return ds.assign_attrs(provenance(settings, "fits"))


def test_headline_numbers_from_the_stores(settings, tmp_path):
    write_store(_sweep(settings), tmp_path / "sweep.zarr")
    write_store(_fits(settings), tmp_path / "fits.zarr")
    got = {h.key: h.curvao for h in headline_numbers(tmp_path)}
    # best gain of each realisation that ran the cell
    assert got["strehl_0.2_l0.2"] == "0.940 (n = 1)"
    best = np.array([0.88, 0.86, 0.90])
    assert got["strehl_0.2_l0.6"] == (f"{best.mean():.3f} +- {best.std(ddof=1):.3f} (n = 3)")
    assert got["strehl_0.2_l1.1"] == "0.820 (n = 1)"
    assert got["l0_0.2"] == "0.25 +- 0.07 (n = 2)"
    assert got["l0_1.4"] == "-"  # not a seeing of this run
    assert got["strehl_0.8_opt"] == "0.480 +- 0.028 (n = 2)"
    assert got["k2"] == "0.700 +- 0.020; spread 0.05 (n = 2)"
    assert got["k3"] == "-" and got["fig4"] == "-"  # no k3 or adaptive store
    table = markdown_table({"run": tmp_path, "again": tmp_path}).splitlines()
    assert table[0] == "| quantity | paper | run | again |"
    assert any(line.startswith("| k2 (Eq. 4)") and "0.68 +- 0.07" in line for line in table)


def test_a_value_off_the_quantitys_seeing_names_the_grid_seeing(settings, tmp_path):
    """0.8" midway between two grid seeing values: the lower is read, and named."""
    fits = xr.Dataset(
        {
            "l0": (("realization", "seeing"), [[0.2, 0.6, 0.7], [0.3, 0.7, 0.8]]),
            "strehl_optimum": (("realization", "seeing"), [[0.9, 0.5, 0.1], [0.92, 0.46, 0.1]]),
            "k2": ((), 0.7),
            "k2_uncertainty": ((), 0.02),
            "k2_spread": ((), 0.05),
        },
        coords={"realization": [0, 1], "seeing": [0.2, 0.7714, 0.8286]},
    )
    write_store(fits.assign_attrs(provenance(settings, "fits")), tmp_path / "fits.zarr")
    got = {h.key: h.curvao for h in headline_numbers(tmp_path)}
    assert got["strehl_0.8_opt"] == '0.480 +- 0.028 (n = 2) at 0.77"'
    assert got["l0_0.8"] == '0.65 +- 0.07 (n = 2) at 0.77"'
    assert got["l0_0.2"] == "0.25 +- 0.07 (n = 2)"  # on the grid: no seeing named
