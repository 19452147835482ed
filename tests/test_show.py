"""``curvao show`` and curvao.store.show.summarize on synthetic stores written with write_store."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from curvao import store
from curvao.cli import main
from curvao.config import Settings, load_settings
from curvao.store.show import format_variable, summarize
from test_figures import synthetic_fits, synthetic_sweep

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def settings() -> Settings:
    return load_settings(REPO / "config" / "config.yaml", REPO / "config" / "test.yaml")


@pytest.fixture(scope="module")
def paths(settings, tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("stores")
    sweep = synthetic_sweep(settings)
    fits = synthetic_fits(sweep, k2=0.7123, k2_unc=0.0456)
    unfinished = sweep.copy(deep=True)
    unfinished["done"][3:, :] = False
    unfinished["strehl"][3:] = np.nan
    unfinished["residual_rms"][:] = np.nan

    seeing = sweep["seeing"]
    theta = np.linspace(0.15, 0.9, seeing.size)
    longexp = xr.Dataset(
        {
            "theta50": ("seeing", theta, {"units": "arcsec", "long_name": "theta50"}),
            "theta50_reference": ("seeing", 1.02 * theta, {"units": "arcsec",
                                                          "long_name": "Kolmogorov theta50"}),
            "image": (("seeing", "image_y", "image_x"),
                      np.full((seeing.size, 8, 8), 1 / 64, np.float32),
                      {"units": "1", "long_name": "long-exposure image"}),
        },
        coords={
            "seeing": seeing,
            "image_y": ("image_y", (np.arange(8) - 4) * 0.01, {"units": "arcsec",
                                                               "long_name": "image y"}),
            "image_x": ("image_x", (np.arange(8) - 4) * 0.01, {"units": "arcsec",
                                                               "long_name": "image x"}),
        },
        attrs=store.provenance(settings, "all"),
    )  # fmt: skip
    defocus = np.round(np.arange(1, 5) * 0.1, 9)
    bank = xr.Dataset(
        {
            "modes_kept": ("defocus", np.array([78, 79, 79, 79]), {"units": "1",
                                                                    "long_name": "modes kept"}),
            "singular_values": (("defocus", "mode"), np.ones((4, 80)), {"units": "V-1",
                                                                         "long_name": "sv"}),
        },
        coords={"defocus": ("defocus", defocus, {"units": "m", "long_name": "defocus"})},
        attrs=store.provenance(settings, "bank"),
    )  # fmt: skip
    out = {}
    for name, ds in (
        ("sweep", sweep),
        ("unfinished", unfinished),
        ("fits", fits),
        ("longexposure", longexp),
        ("bank", bank),
    ):
        out[name] = root / f"{name}.zarr"
        store.write_store(ds, out[name])
    return out


def _summary(path: Path) -> str:
    ds = store.open_store(path)
    try:
        return summarize(ds, str(path))
    finally:
        ds.close()


def test_summary_of_fits(paths):
    text = _summary(paths["fits"])
    assert text.startswith(str(paths["fits"]))
    fits = store.open_store(paths["fits"]).load()
    for key in ("curvao_version", "config_hash", "stage_hash", "seed", "created_utc"):
        assert f"{key} {fits.attrs[key]}" in text.replace("\n  ", " ")
    # dimensions with sizes, units and ranges
    assert re.search(r"seeing\s+7\s+\[arcsec\]\s+0\.2 \.\. 1\.4, step 0\.2", text), text
    assert re.search(r"policy\s+3\s+\[1\]\s+minimum, mean, maximum", text), text
    # every variable with dims and units
    for name, var in fits.data_vars.items():
        dims = f"({', '.join(var.dims)})"
        assert re.search(rf"{name}\s+{re.escape(dims)}\s+\w+\s+\[{var.attrs['units']}\]", text)
    assert "k2 = 0.7123 +- 0.0456" in text
    # l0 per seeing, as stored
    l0 = fits["l0"].values
    for s, value in zip(fits.seeing.values, l0, strict=True):
        assert re.search(rf"\n\s+{s:.4g}\s+{value:.4g}\s", text), (s, value, text)
    lo, hi = fits["strehl_optimum"].values.min(), fits["strehl_optimum"].values.max()
    assert f"{lo:.4g} .. {hi:.4g}" in text


def test_summary_of_unfinished_sweep(paths):
    text = _summary(paths["unfinished"])
    sweep = store.open_store(paths["unfinished"]).load()
    done = sweep["done"].values
    assert f"{done.sum()} of {done.size} True" in text
    assert f"sweep done: {done.sum()} of {done.size} (seeing, defocus) tasks" in text
    strehl = sweep["strehl"].values
    n_nan = int(np.isnan(strehl).sum())
    finite = strehl[np.isfinite(strehl)]
    assert f"{finite.min():.4g} .. {finite.max():.4g}  ({n_nan} of {strehl.size} NaN)" in text
    assert "all NaN (not computed yet)" in text  # residual_rms
    diverged = sweep["diverged"].values
    assert f"diverged loops: {diverged.sum()} of {diverged.size}" in text
    # best point per seeing: done rows give the argmax, unfinished rows a dash
    i = 1
    j, k = np.unravel_index(np.nanargmax(strehl[i]), strehl.shape[1:])
    row = [sweep.seeing.values[i], strehl[i, j, k], sweep.defocus.values[j], sweep.gain.values[k]]
    pattern = r"\n\s+" + r"\s+".join(re.escape(f"{v:.4g}") for v in row) + r"\n"
    assert re.search(pattern, text), text
    assert re.search(r"\n\s+1\.4\s+-\s+-\s+-", text), text


def test_summary_of_longexposure_and_bank(paths):
    text = _summary(paths["longexposure"])
    ds = store.open_store(paths["longexposure"]).load()
    assert "theta50 [arcsec]" in text
    for s, t in zip(ds.seeing.values, ds.theta50.values, strict=True):
        assert re.search(rf"\n\s+{s:.4g}\s+{t:.4g}\s", text), (s, t)
    assert re.search(r"image_y\s+8\s+\[arcsec\]", text)
    text = _summary(paths["bank"])
    assert "modes kept per defocus: 0.1 m: 78, 0.2 m: 79, 0.3 m: 79, 0.4 m: 79" in text
    assert re.search(r"mode\s+80\s+\(no coordinate", text), text


def test_format_variable(paths):
    ds = store.open_store(paths["fits"])
    text = format_variable(ds, "l0")
    assert text.startswith("l0 (seeing) float64 [m]")
    for value in ds["l0"].values:
        assert f"{value:.1f}" in text
    assert "value: 0.7123" in format_variable(ds, "k2")
    with pytest.raises(KeyError, match=r"no variable 'nope'.*l0"):
        format_variable(ds, "nope")
    sweep = store.open_store(paths["sweep"])
    big = format_variable(sweep, "strehl", full_size=100)
    assert f"({sweep.strehl.size} values; slice it in Python" in big
    assert "..." in big  # abbreviated
    full = format_variable(sweep, "done")
    assert full.count("True") == sweep.done.size + 1  # every value printed (+ the range line)


def test_cli_show(paths, capsys):
    assert main(["show", str(paths["fits"])]) == 0
    out = capsys.readouterr().out
    assert "k2 = 0.7123 +- 0.0456" in out and "[arcsec]" in out
    assert main(["show", str(paths["fits"]), "--var", "constant_defocus"]) == 0
    assert "minimum" in capsys.readouterr().out
    assert main(["show", str(paths["fits"]), "--var", "nope"]) == 2
    assert "no variable 'nope'" in capsys.readouterr().err


def test_cli_show_errors(tmp_path, capsys):
    assert main(["show", str(tmp_path / "missing.zarr")]) == 2
    assert "not found" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["show", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err
    assert "cannot be read as a curvao store" in err and "snakemake -j2 --force" in err
    plain = tmp_path / "plain.zarr"
    xr.Dataset({"a": ("x", np.arange(3.0))}).to_zarr(plain, zarr_format=3, consolidated=False)
    assert main(["show", str(plain)]) == 2
    assert "cannot be read as a curvao store" in capsys.readouterr().err
    # an empty store of a published run: the way back is git, not snakemake
    run = tmp_path / "run"
    (run / "fits.zarr").mkdir(parents=True)
    (run / "ledger.json").write_text("{}")
    assert main(["show", str(run / "fits.zarr")]) == 2
    assert f"git checkout -- {run / 'fits.zarr'}" in capsys.readouterr().err


def test_cli_show_exit_status(paths, tmp_path):
    cmd = [sys.executable, "-m", "curvao.cli", "show"]
    ok = subprocess.run([*cmd, str(paths["bank"])], capture_output=True, text=True, check=False)
    assert ok.returncode == 0 and "modes kept per defocus" in ok.stdout, ok.stderr
    bad = subprocess.run([*cmd, str(tmp_path / "x")], capture_output=True, text=True, check=False)
    assert bad.returncode == 2 and "curvao store not found" in bad.stderr
