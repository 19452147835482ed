"""Tests of curvao.store: Zarr round trip, atomic writes, provenance, clear errors."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import zarr.codecs

import curvao
from curvao import store
from curvao.config import config_hash, load_config, parse_settings
from curvao.store import zarr_io

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def cfg() -> dict:
    return load_config(REPO / "config" / "config.yaml", REPO / "config" / "test.yaml")


@pytest.fixture
def dataset(cfg) -> xr.Dataset:
    rng = np.random.default_rng(3)
    y = (np.arange(6) - 3) * 0.1
    x = (np.arange(5) - 2) * 0.1
    ds = xr.Dataset(
        {
            "influence": (
                ("actuator", "y", "x"),
                rng.normal(size=(4, 6, 5)),
                {"units": "m V-1", "long_name": "mirror influence function"},
            ),
            "pupil": (
                ("y", "x"),
                rng.random((6, 5)) > 0.5,
                {"units": "1", "long_name": "pupil mask"},
            ),
            "labels": (
                ("y", "x"),
                rng.integers(0, 9, (6, 5)).astype(np.int16),
                {"units": "1", "long_name": "sub-aperture index"},
            ),
            "field": (
                ("y", "x"),
                rng.normal(size=(6, 5)) + 1j * rng.normal(size=(6, 5)),
                {"units": "1", "long_name": "complex field"},
            ),
        },
        coords={
            "actuator": ("actuator", np.arange(4), {"units": "1", "long_name": "electrode"}),
            "y": ("y", y, {"units": "m", "long_name": "pupil y"}),
            "x": ("x", x, {"units": "m", "long_name": "pupil x"}),
        },
    )
    ds.attrs.update(store.provenance(parse_settings(cfg)))
    return ds


def _siblings(path: Path) -> list[str]:
    return sorted(p.name for p in path.parent.iterdir() if p.name != path.name)


def test_round_trip_keeps_values_coords_attrs(tmp_path, dataset):
    path = tmp_path / "nested" / "deeper" / "s.zarr"  # parents do not exist yet
    store.write_store(dataset, path)
    back = store.open_store(path)
    xr.testing.assert_identical(back.load(), dataset)
    for name, var in dataset.variables.items():
        assert back[name].dtype == var.dtype
        assert back[name].attrs == var.attrs
    for key in store.PROVENANCE_KEYS:
        assert back.attrs[key] == dataset.attrs[key]
    assert _siblings(path) == []  # no temporary directory left behind


def test_float_arrays_compressed_with_blosc_zstd(tmp_path, dataset):
    path = tmp_path / "s.zarr"
    store.write_store(dataset, path)
    back = store.open_store(path)
    for name in ("influence", "x", "y", "field"):
        (codec,) = back[name].encoding["compressors"]
        assert isinstance(codec, zarr.codecs.BloscCodec)
        assert codec.cname.value == "zstd"
        assert codec.clevel == 3
        assert codec.shuffle.value == "bitshuffle"


def test_metadata_is_consolidated(tmp_path, dataset):
    path = tmp_path / "s.zarr"
    store.write_store(dataset, path)
    group = zarr.open_group(path, mode="r")
    assert group.metadata.consolidated_metadata is not None
    assert set(group.metadata.consolidated_metadata.metadata) >= set(dataset.variables)


def test_write_does_not_modify_input(tmp_path, dataset):
    before = dataset.copy(deep=True)
    store.write_store(dataset, tmp_path / "s.zarr")
    xr.testing.assert_identical(dataset, before)


def test_overwrite_replaces_store(tmp_path, dataset):
    path = tmp_path / "s.zarr"
    store.write_store(dataset, path)
    other = dataset[["pupil"]].assign_attrs(dataset.attrs)
    store.write_store(other, path)
    back = store.open_store(path)
    assert set(back.data_vars) == {"pupil"}
    xr.testing.assert_identical(back.load(), other)
    assert _siblings(path) == []


def test_overwrite_without_atomic_exchange(tmp_path, dataset, monkeypatch):
    # Where renameat2(RENAME_EXCHANGE) is unavailable the store is moved aside instead.
    monkeypatch.setattr(zarr_io, "_exchange", lambda a, b: False)
    path = tmp_path / "s.zarr"
    store.write_store(dataset, path)
    other = (dataset * 2).assign_attrs(dataset.attrs)
    store.write_store(other, path)
    np.testing.assert_array_equal(
        store.open_store(path)["influence"], 2 * dataset["influence"].values
    )
    assert _siblings(path) == []


def test_exchange_swaps_or_leaves_untouched(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    (a / "from_a").touch()
    (b / "from_b").touch()
    swapped = zarr_io._exchange(a, b)
    if swapped:
        assert [p.name for p in a.iterdir()] == ["from_b"]
        assert [p.name for p in b.iterdir()] == ["from_a"]
    else:
        assert [p.name for p in a.iterdir()] == ["from_a"]
        assert [p.name for p in b.iterdir()] == ["from_b"]


def test_failed_write_keeps_old_store_and_cleans_up(tmp_path, dataset):
    path = tmp_path / "s.zarr"
    store.write_store(dataset, path)
    bad = dataset.assign_attrs(not_json={1, 2})  # a set cannot go into Zarr metadata
    with pytest.raises(TypeError):
        store.write_store(bad, path)
    xr.testing.assert_identical(store.open_store(path).load(), dataset)
    assert _siblings(path) == []


def test_rewrites_dataset_read_from_stores(tmp_path, dataset):
    # Data read back carries chunk/codec encodings; concatenating and rechunking such data
    # irregularly must still write.
    a, b = tmp_path / "a.zarr", tmp_path / "b.zarr"
    store.write_store(dataset, a)
    store.write_store(dataset.assign(influence=dataset.influence + 1), b)
    parts = [store.open_store(a), store.open_store(b)]
    joined = xr.concat(parts, dim="defocus").chunk({"y": (2, 3, 1)})
    joined = joined.assign_coords(defocus=("defocus", [0.5, 1.0], {"units": "m"}))
    store.write_store(joined, tmp_path / "joined.zarr")
    back = store.open_store(tmp_path / "joined.zarr").load()
    np.testing.assert_array_equal(back.influence.sel(defocus=0.5), dataset.influence)
    np.testing.assert_array_equal(back.influence.sel(defocus=1.0), dataset.influence + 1)
    assert back.defocus.attrs["units"] == "m"


def test_numpy_scalar_attrs_become_plain(tmp_path, dataset):
    ds = dataset.assign_attrs(poke_rad=np.float32(0.25), count=np.int64(3))
    store.write_store(ds, tmp_path / "s.zarr")
    back = store.open_store(tmp_path / "s.zarr")
    assert back.attrs["poke_rad"] == 0.25
    assert back.attrs["count"] == 3


def test_provenance(cfg):
    before = dt.datetime.now(dt.UTC).replace(microsecond=0)
    prov = store.provenance(parse_settings(cfg))
    after = dt.datetime.now(dt.UTC)
    assert set(prov) == {
        *store.PROVENANCE_KEYS,
        "fft_backend",
        "git_commit",
        "package_tree",
        "cpu_model",
    }
    assert prov["fft_backend"].startswith(("pyfftw", "scipy.fft"))
    # this test runs from a git checkout: the commit and the package's tree hash
    assert len(prov["git_commit"]) == 40 and prov["package_tree"][:40].isalnum()
    assert prov["cpu_model"]
    assert prov["curvao_version"] == curvao.__version__
    assert prov["config_hash"] == config_hash(cfg)
    assert prov["seed"] == cfg["seed"]
    created = dt.datetime.fromisoformat(prov["created_utc"])
    assert created.utcoffset() == dt.timedelta(0)
    assert before <= created <= after


def test_provenance_hash_follows_config(cfg):
    changed = parse_settings({**cfg, "seed": cfg["seed"] + 1})
    base = parse_settings(cfg)
    assert store.provenance(changed)["config_hash"] != store.provenance(base)["config_hash"]
    assert store.provenance(changed)["seed"] == cfg["seed"] + 1


def test_open_missing_path_names_it(tmp_path):
    path = tmp_path / "absent.zarr"
    with pytest.raises(FileNotFoundError, match=r"absent\.zarr"):
        store.open_store(path)


def test_open_non_store_directory_names_it(tmp_path):
    path = tmp_path / "plain_dir"
    path.mkdir()
    (path / "notes.txt").write_text("not a store")
    with pytest.raises(ValueError, match="plain_dir"):
        store.open_store(path)


def test_open_zarr_without_provenance_names_it(tmp_path, dataset):
    path = tmp_path / "foreign.zarr"
    bare = dataset.copy()
    bare.attrs = {}
    store.write_store(bare, path)
    with pytest.raises(ValueError, match=r"foreign\.zarr.*config_hash"):
        store.open_store(path)


def test_stage_hash_depends_only_on_the_stage_sections(cfg):
    base = parse_settings(cfg)
    looped = parse_settings({**cfg, "loop": {**cfg["loop"], "gain": 0.3}})
    assert (
        store.provenance(looped, "system")["stage_hash"]
        == store.provenance(base, "system")["stage_hash"]
    )
    assert store.provenance(looped, "all")["stage_hash"] != store.provenance(base)["stage_hash"]
    bent = parse_settings({**cfg, "dm": {**cfg["dm"], "laplacian_per_volt": 2e-3}})
    assert (
        store.provenance(bent, "system")["stage_hash"]
        != store.provenance(base, "system")["stage_hash"]
    )
    with pytest.raises(ValueError, match="unknown stage"):
        store.provenance(base, "nonsense")
