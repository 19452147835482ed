"""The published copy of a run's bulky arrays, rounded to a stated precision."""

from __future__ import annotations

import json

import numpy as np
import pytest
import xarray as xr

from curvao.release import compact
from curvao.store import open_store, write_store
from curvao.store.integrity import verify_store

ATTRS = {
    "curvao_version": "test",
    "config_hash": "abc",
    "seed": 1,
    "created_utc": "2026-01-01T00:00:00+00:00",
    "stage": "adaptive",
    "stage_hash": "def",
}


def _adaptive(rng, n=4000) -> xr.Dataset:
    strehl = rng.uniform(0.05, 0.9, (2, 3, n))
    strehl[0, 0, 7] = np.nan  # a loop that stopped
    ds = xr.Dataset(
        {
            "strehl": (("realization", "scenario", "iteration"), strehl, {"units": "1"}),
            "mirror_variance": (
                ("realization", "scenario", "iteration"),
                rng.lognormal(0.0, 2.0, (2, 3, n)),
            ),
            "defocus": (("realization", "scenario", "iteration"), np.full((2, 3, n), 0.3)),
            "strehl_final": (("realization", "scenario"), strehl[..., -1]),
        },
        coords={
            "realization": np.arange(2),
            "scenario": np.arange(3),
            "iteration": np.arange(n),
            "time": ("iteration", np.arange(n) / 200.0),
        },
        attrs=ATTRS,
    )
    return ds.chunk({"realization": 1, "scenario": 3, "iteration": n})


@pytest.mark.parametrize("bits", [1, 7, 12, 16, 22])
def test_rounding_error_is_within_half_a_unit_of_the_last_kept_bit(bits):
    rng = np.random.default_rng(bits)
    values = np.concatenate(
        [rng.lognormal(0.0, 8.0, 20000), -rng.lognormal(0.0, 8.0, 20000)]
    ).astype(np.float32)
    rounded = compact.round_mantissa(values, bits)
    assert rounded.dtype == np.float32
    rel = np.abs(rounded.astype(np.float64) - values) / np.abs(values)
    assert rel.max() <= 2.0 ** -(bits + 1)
    # round to nearest, not truncation: the errors have no sign of their own
    signed = (rounded.astype(np.float64) - values) / np.abs(values)
    assert abs(np.mean(signed)) < 0.05 * 2.0 ** -(bits + 1)
    # only `bits` mantissa bits remain, and a second rounding changes nothing
    low = rounded.view(np.uint32) & np.uint32((1 << (23 - bits)) - 1)
    assert not low.any()
    assert np.array_equal(compact.round_mantissa(rounded, bits), rounded)


def test_rounding_keeps_zeros_infinities_nan_and_exact_values():
    values = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 0.5, 1.0, 3.0, -0.75])
    rounded = compact.round_mantissa(values, 4)
    assert np.array_equal(rounded, values.astype(np.float32), equal_nan=True)
    assert np.signbit(rounded[1])
    assert compact.round_mantissa(np.float32([1.0 + 2**-23]), 23)[0] == np.float32(1.0 + 2**-23)
    for bad in (0, 24, -1):
        with pytest.raises(ValueError, match="mantissa bits must be 1 to 23"):
            compact.round_mantissa(values, bad)


def test_compact_store_rounds_only_the_named_series_and_stays_verifiable(tmp_path):
    ds = _adaptive(np.random.default_rng(3))
    path = tmp_path / "adaptive.zarr"
    write_store(ds, path)
    before = compact._file_bytes(path)
    assert compact.compact_store(path) is True
    out = open_store(path)  # verifies the checksums recorded afresh
    assert verify_store(path).ok
    for name in ("strehl", "mirror_variance"):
        ref = ds[name].values
        got = out[name].values
        assert got.dtype == np.float32
        assert out[name].attrs["rounded_mantissa_bits"] == 16
        assert out[name].attrs["rounded_from_dtype"] == "float64"
        assert np.array_equal(np.isnan(got), np.isnan(ref))
        ok = np.isfinite(ref)
        rel = np.abs(got[ok] - ref[ok]) / np.abs(ref[ok])
        assert rel.max() <= 2.0**-17 + 2.0**-24  # the kept bits, plus float32's own rounding
    assert out["strehl"].chunks == ds["strehl"].chunks
    # what is not named is kept bit for bit, and so are the provenance and the units
    for name in ("defocus", "strehl_final", "time"):
        assert out[name].dtype == ds[name].dtype
        assert np.array_equal(out[name].values, ds[name].values)
    assert out["strehl"].attrs["units"] == "1"
    assert {k: out.attrs[k] for k in ATTRS} == ATTRS
    assert out.attrs["published_rounding"] == {"mirror_variance": 16, "strehl": 16}
    assert compact._file_bytes(path) < 0.5 * before
    # a second pass leaves the store alone
    mtime = (path / "zarr.json").stat().st_mtime_ns
    assert compact.compact_store(path) is False
    assert (path / "zarr.json").stat().st_mtime_ns == mtime


def test_a_store_rounded_more_coarsely_before_is_refused(tmp_path):
    path = tmp_path / "adaptive.zarr"
    write_store(_adaptive(np.random.default_rng(4), n=50), path)
    compact.compact_store(path, {"strehl": 12})
    with pytest.raises(ValueError, match="rounded to 12 mantissa bits already"):
        compact.compact_store(path, {"strehl": 16})
    # rounding further is allowed; the origin dtype stays on record
    assert compact.compact_store(path, {"strehl": 8}) is True
    out = open_store(path)
    assert out["strehl"].attrs["rounded_mantissa_bits"] == 8
    assert out["strehl"].attrs["rounded_from_dtype"] == "float64"
    low = out["strehl"].values.view(np.uint32) & np.uint32((1 << 15) - 1)
    assert not low.any()
    with pytest.raises(ValueError, match="only floating-point"):
        compact.compact_dataset(xr.Dataset({"n": ("i", np.arange(3))}), {"n": 8})


def test_compact_run_notes_the_rounding_in_ledger_and_manifest(tmp_path):
    dest = tmp_path / "run"
    dest.mkdir()
    write_store(_adaptive(np.random.default_rng(5), n=100), dest / "adaptive.zarr")
    fits = xr.Dataset({"k2": ((), 0.5)}, attrs={**ATTRS, "stage": "fits"})
    write_store(fits, dest / "fits.zarr")
    (dest / "ledger.json").write_text(json.dumps({"adaptive.zarr": {"wall_s": 1.0}}))
    (dest / "manifest.json").write_text(json.dumps({"package_tree": "t"}))
    assert compact.compact_run(dest) == ["adaptive.zarr"]
    ledger = json.loads((dest / "ledger.json").read_text())
    assert ledger["adaptive.zarr"]["rounded_mantissa_bits"] == compact.ROUNDING["adaptive"]
    assert ledger["adaptive.zarr"]["wall_s"] == 1.0
    manifest = json.loads((dest / "manifest.json").read_text())
    assert manifest["package_tree"] == "t"
    assert manifest["published_rounding"] == {
        "adaptive.zarr": {"mirror_variance": 16, "strehl": 16}
    }
    sizes = compact.run_bytes(dest)
    assert manifest["published_bytes"] == sizes["total"] - sizes["manifest.json"]
    assert compact.compact_run(dest) == []
    assert open_store(dest / "fits.zarr")["k2"].dtype == np.float64


def test_the_command_reports_sizes_and_fails_over_the_budget(tmp_path, capsys, monkeypatch):
    dest = tmp_path / "run"
    dest.mkdir()
    (dest / "blob.bin").write_bytes(b"x" * 1000)
    assert compact.main([str(dest), "--check"]) == 0
    monkeypatch.setattr(compact, "BUDGET_BYTES", 999)
    assert compact.main([str(dest), "--check"]) == 1
    assert "over" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        compact.main([str(tmp_path / "missing")])
