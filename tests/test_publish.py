"""A run kept part by part in a run directory: archive, resume on a fresh working directory,
the one-physics check, the manifest, and the replay of published loops."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from curvao.release import publish
from curvao.release.replay import replay_k3, replay_sweep, verify
from curvao.store import open_store, write_store

REPO = Path(__file__).resolve().parents[1]


def _ledger(dest: Path, entries: dict) -> None:
    dest.mkdir(parents=True, exist_ok=True)
    (dest / "ledger.json").write_text(json.dumps(entries))


def test_one_physics_refuses_mixed_or_uncommitted_trees(tmp_path):
    one = {"package_tree": "a" * 40, "git_commit": "1"}
    _ledger(tmp_path, {"parts/sweep/x.zarr": one, "parts/sweep/y.zarr": {**one, "git_commit": "2"}})
    # two commits with one package tree: one physics
    assert publish.check_one_physics(tmp_path, "a" * 40) == "a" * 40
    with pytest.raises(ValueError, match="more than one package tree") as info:
        publish.check_one_physics(tmp_path, "b" * 40)
    assert "(the running code)" in str(info.value)
    _ledger(tmp_path, {"parts/sweep/x.zarr": one, "parts/sweep/y.zarr": {"package_tree": "c"}})
    with pytest.raises(ValueError, match=r"parts/sweep/y\.zarr"):
        publish.check_one_physics(tmp_path)
    modified = {"package_tree": "a" * 40 + "+modified"}
    _ledger(tmp_path, {"parts/sweep/x.zarr": modified})
    with pytest.raises(ValueError, match="uncommitted"):
        publish.check_one_physics(tmp_path)
    assert publish.check_one_physics(tmp_path, allow_modified=True).endswith("+modified")


@pytest.fixture(scope="module")
def kept_run(kept_test_run):
    return kept_test_run


@pytest.mark.slow
def test_stores_are_archived_and_a_fresh_workdir_resumes_from_them(kept_run):
    root, dest = kept_run
    from curvao.config import load_settings

    settings = load_settings(REPO / "config" / "config.yaml", dest / "config.yaml")
    targets = publish.part_targets(settings)
    finals = publish.final_targets(settings)
    ledger = json.loads((dest / "ledger.json").read_text())
    assert sorted(ledger) == sorted(
        [str(Path("parts") / Path(t).relative_to("results")) for t in targets]
        + [str(Path(t).relative_to("results")) for t in finals]
    )
    for entry in ledger.values():
        assert entry["wall_s"] > 0 and entry["cpu_model"] and entry["git_commit"]
    assert (dest / "fftw-wisdom.json").is_file()
    manifest = json.loads((dest / "manifest.json").read_text())
    assert manifest["stores"] == sorted(Path(t).name for t in finals)
    # the bulky arrays of the published copies are rounded (curvao.release.compact), and
    # the rounding is on record in the stores, the ledger and the manifest
    from curvao.release.compact import ROUNDING

    for name in ("adaptive.zarr", "longexposure.zarr"):
        rules = ROUNDING[name.removesuffix(".zarr")]
        ds = open_store(dest / name)
        rounded = {v: b for v, b in rules.items() if v in ds.data_vars}
        assert rounded and ds.attrs["published_rounding"] == rounded
        assert all(ds[v].attrs["rounded_mantissa_bits"] == b for v, b in rounded.items())
        assert ledger[name]["rounded_mantissa_bits"] == rules
        assert manifest["published_rounding"][name] == rounded
    assert "published_rounding" not in open_store(dest / "k3.zarr").attrs
    assert manifest["published_bytes"] > 0
    # a fresh working directory (as on another machine): every kept store comes from the
    # archive, and no job but the rebuilt inputs' and the figures' runs
    publish.run(dest, root / "work2", allow_modified=True)
    for target in [*targets, *finals]:
        assert (root / "work2" / target).is_dir()
        rel = Path(target).relative_to("results").with_suffix(".tsv")
        assert not (root / "work2" / "logs" / "benchmarks" / rel).exists(), target
    assert json.loads((dest / "ledger.json").read_text()) == ledger


def _tiny_store(path: Path, value: float = 0.5) -> None:
    import xarray as xr

    path.parent.mkdir(parents=True, exist_ok=True)
    ds = xr.Dataset({"strehl": ("seeing", np.full(3, value), {"units": "1", "long_name": "S"})})
    write_store(ds, path)


def _flip_a_value(store: Path) -> None:
    """Change one array value in place (the checksums no longer match)."""
    import zarr

    group = zarr.open_group(str(store), mode="r+")
    name = next(n for n, a in group.arrays() if a.dtype.kind == "f" and a.size)
    array = group[name]
    index = (0,) * array.ndim
    array[index] = float(array[index]) + 0.25


def test_a_damaged_kept_store_is_not_restored(tmp_path):
    dest, work = tmp_path / "dest", tmp_path / "work"
    keys = ["parts/sweep/realization_0/seeing_0.zarr", "parts/sweep/realization_0/seeing_1.zarr"]
    for key in keys:
        _tiny_store(dest / key)
    _ledger(dest, {key: {} for key in keys})
    _flip_a_value(dest / keys[1])
    with pytest.raises(ValueError, match=r"seeing_1\.zarr.*git checkout"):
        publish.restore(dest, work)
    assert not (work / "results/sweep/realization_0/seeing_1.zarr").exists()


@pytest.fixture(scope="module")
def published_copy(tmp_path_factory) -> Path:
    source = REPO / "published" / "paper"
    if not (source / "ledger.json").exists():
        pytest.skip("no published run")
    copy = tmp_path_factory.mktemp("published") / "paper"
    shutil.copytree(source, copy)
    return copy


def test_the_published_run_is_whole(published_copy, capsys):
    assert publish.check_run(published_copy) == []
    assert publish.main([str(published_copy), "--check"]) == 0
    assert "whole" in capsys.readouterr().out


@pytest.mark.parametrize(
    "fault", ["part deleted", "store not in the ledger", "value altered", "manifest stale"]
)
def test_the_run_check_names_what_is_wrong(published_copy, tmp_path, fault, capsys):
    run = tmp_path / "paper"
    shutil.copytree(published_copy, run)
    part = next(iter(sorted((run / "parts").rglob("seeing_*.zarr"))))
    if fault == "part deleted":
        shutil.rmtree(part)
        expected = f"{part}: in ledger.json but missing"
    elif fault == "store not in the ledger":
        shutil.copytree(part, part.with_name("seeing_99.zarr"))
        expected = "seeing_99.zarr: not in ledger.json"
    elif fault == "value altered":
        _flip_a_value(run / "fits.zarr")
        expected = "fits.zarr"
    else:
        shutil.rmtree(run / "magnitude_scan.zarr")
        ledger = json.loads((run / "ledger.json").read_text())
        del ledger["magnitude_scan.zarr"]
        (run / "ledger.json").write_text(json.dumps(ledger))
        expected = "manifest.json: lists the stores"
    problems = publish.check_run(run)
    assert len(problems) == 1 and expected in problems[0], problems
    assert publish.main([str(run), "--check"]) == 1
    assert expected in capsys.readouterr().err


def test_restore_makes_each_store_newer_than_the_ones_before(tmp_path):
    dest, work = tmp_path / "dest", tmp_path / "work"
    keys = ["parts/sweep/realization_0/seeing_0.zarr", "sweep.zarr", "fits.zarr", "k3.zarr"]
    for key in keys:
        _tiny_store(dest / key)
    _ledger(dest, {key: {} for key in reversed(keys)})
    restored = publish.restore(dest, work)
    # parts first, then the final stores in the order they are made
    assert restored == ["results/" + k.removeprefix("parts/") for k in keys]
    stamps = [(work / r / "zarr.json").stat().st_mtime for r in restored]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    assert publish.restore(dest, work) == []


@pytest.mark.slow
def test_replay_reproduces_published_loops_and_catches_an_altered_value(kept_run, tmp_path):
    _, dest = kept_run
    from curvao.config import load_settings
    from curvao.pipeline.sweep.store import merge_parts

    settings = load_settings(REPO / "config" / "config.yaml", dest / "config.yaml")
    parts = [
        dest / "parts" / Path(t).relative_to("results") for t in publish.part_targets(settings)
    ]
    run_dir = tmp_path / "published"
    run_dir.mkdir()
    shutil.copy2(dest / "config.yaml", run_dir / "config.yaml")
    shutil.copy2(dest / "fftw-wisdom.json", run_dir / "fftw-wisdom.json")
    sweep = merge_parts(parts, run_dir / "sweep.zarr", settings).load()
    loops, _ = replay_sweep(run_dir, tasks=2, gains_per_task=4, seed=3)
    assert len(loops) == 2 * min(4, sweep.sizes["gain"])
    # the same code on the same machine: every loop bit for bit
    assert "bit for bit" in verify(loops, exact=True)
    # one published value altered by one part in 10^4: the replay fails, naming the loop
    first = loops[0]
    altered = sweep.copy(deep=True)
    a = list(altered["realization"].values).index(first.realization)
    i = int(np.argmin(np.abs(altered["seeing"].values - first.seeing)))
    j = int(np.argmin(np.abs(altered["defocus"].values - first.defocus)))
    k = int(np.argmin(np.abs(altered["gain"].values - first.gain)))
    altered["strehl"].values[a, i, j, k] *= 1 + 1e-4
    write_store(altered, tmp_path / "altered.zarr")
    again, _ = replay_sweep(
        run_dir, tasks=2, gains_per_task=4, seed=3, sweep=tmp_path / "altered.zarr"
    )
    with pytest.raises(AssertionError, match=r"1 of \d+ replayed loops differ"):
        verify(again, exact=True)
    # an alteration below the cross-machine tolerance passes only the tolerant check ...
    verify(again, exact=False)
    # ... and one above it fails both
    altered["strehl"].values[a, i, j, k] *= 1 + 1e-2
    write_store(altered, tmp_path / "altered2.zarr")
    third, _ = replay_sweep(
        run_dir, tasks=2, gains_per_task=4, seed=3, sweep=tmp_path / "altered2.zarr"
    )
    with pytest.raises(AssertionError, match="relative"):
        verify(third, exact=False)


@pytest.mark.slow
def test_replay_of_a_k3_loop_is_exact_and_catches_an_altered_value(kept_run, tmp_path):
    _, dest = kept_run
    run_dir = tmp_path / "published"
    run_dir.mkdir()
    for name in ("config.yaml", "fftw-wisdom.json"):
        shutil.copy2(dest / name, run_dir / name)
    shutil.copytree(dest / "k3.zarr", run_dir / "k3.zarr")
    loops, _ = replay_k3(run_dir, seed=5)
    assert len(loops) == 1 and len(loops[0].replayed["strehl"]) > 0
    assert "bit for bit" in verify(loops, exact=True)
    # one value of the published series altered by one part in 10^6: the replay fails
    lp = loops[0]
    k3 = open_store(run_dir / "k3.zarr").load()
    a = list(k3["realization"].values).index(lp.realization)
    i = int(np.argmin(np.abs(k3["seeing"].values - lp.seeing)))
    k3["mirror_variance"].values[a, i, -1] *= 1 + 1e-6
    write_store(k3, tmp_path / "altered.zarr")
    again, _ = replay_k3(run_dir, seed=5, k3=tmp_path / "altered.zarr")
    with pytest.raises(AssertionError, match=r"(?s)1 of 1 replayed loops differ.*k3 loop"):
        verify(again, exact=True)
    verify(again, exact=False)


def test_a_missing_or_unreadable_ledger_beside_kept_stores_stops_the_run(tmp_path, capsys):
    """Without its ledger a run directory's stores would be remade over (13.9 h at paper
    scale) or trusted unchecked; the publish tool stops first, naming the ledger."""
    dest = tmp_path / "run"
    (dest / "parts" / "sweep" / "realization_0" / "seeing_00.zarr").mkdir(parents=True)
    (dest / "config.yaml").write_text("sweep:\n  split: seeing\n")
    with pytest.raises(ValueError, match=r"ledger\.json: missing, but .* holds 1 stores"):
        publish.check_one_physics(dest)
    assert publish.main([str(dest), "--workdir", str(tmp_path / "work")]) == 2
    assert "ledger.json: missing" in capsys.readouterr().err
    assert not (tmp_path / "work").exists()  # stopped before any job
    (dest / "ledger.json").write_text("{not json")
    with pytest.raises(ValueError, match="cannot be read"):
        publish.check_one_physics(dest)
    (dest / "ledger.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="not a ledger"):
        publish.check_one_physics(dest)
    empty = tmp_path / "new"
    empty.mkdir()
    assert publish.check_one_physics(empty, "a" * 40) == "a" * 40  # a new run: no ledger yet
