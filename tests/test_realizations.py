"""Realisations: seeds, independent screens, the sweep's defocus windows, and realisation 0
keeping the numbers of a single-realisation run."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from curvao import seeds
from curvao.config import load_config, parse_settings
from curvao.pipeline.sweep.store import finalize, merge_parts, part_hash, store_hash
from curvao.pipeline.sweep.tasks import run_sweep
from curvao.pipeline.sweep.windows import best_index, needed_defocus
from curvao.system import for_realization, make_system_dataset, sec3_screen
from paper_system import write_system_and_bank

REPO = Path(__file__).resolve().parents[1]


def test_stream_keys_keep_realisation_zero_and_separate_the_others():
    assert seeds.stream_key([7, 0], 0) == [7, 0]
    assert seeds.stream_key([7, 0], 3) == [7, 0, 3]
    draws = [np.random.default_rng(seeds.stream_seed([7, 0], r)).random(4) for r in range(3)]
    np.testing.assert_array_equal(draws[0], np.random.default_rng([7, 0]).random(4))
    assert not np.array_equal(draws[1], draws[2])
    with pytest.raises(ValueError):
        seeds.stream_key([7], -1)


def test_best_index_ties_and_nan():
    s = np.array([[0.1, np.nan], [0.3, 0.3], [0.2, 0.3]])
    assert best_index(s) == 1  # first of the tied maxima: smallest defocus, then gain
    assert best_index(np.full((2, 2), np.nan)) is None


def _plan(reference, n, half, strehl_curve):
    """Run the window planner to the end as the sweep does, one round of tasks at a time."""
    strehl = np.repeat(np.asarray(strehl_curve, float)[:, None], 2, axis=1)
    done = np.zeros(n, bool)
    while True:
        window = needed_defocus(reference, n, half, done, strehl)
        if done[window].all():
            return window
        done[window] = True


def test_window_grows_until_the_optimum_is_inside():
    n = 10
    peak_at_7 = -((np.arange(n) - 7.0) ** 2)
    # starts at 3 +- 2 = [1, 5]; the best of each window is on its upper edge until 8
    np.testing.assert_array_equal(_plan(3, n, 2, peak_at_7), np.arange(1, 9))
    # optimum inside the first window: no growth
    np.testing.assert_array_equal(_plan(7, n, 2, peak_at_7), np.arange(5, 10))
    # clipped at the grid's edges, and an optimum on the grid's edge stops the growth
    np.testing.assert_array_equal(_plan(0, n, 2, -np.arange(n)), np.arange(0, 3))
    np.testing.assert_array_equal(_plan(9, n, 1, np.arange(n)), np.arange(8, 10))


def test_window_depends_only_on_the_stored_values():
    """A run interrupted anywhere and resumed plans the windows an uninterrupted one does."""
    n, half = 12, 1
    curve = -np.abs(np.arange(n) - 9.0)
    strehl = np.repeat(curve[:, None], 3, axis=1)
    # the uninterrupted sequence of windows, each planned when the previous one is done
    windows, done = [], np.zeros(n, bool)
    while True:
        window = needed_defocus(4, n, half, done, strehl)
        windows.append(window)
        if done[window].all():
            break
        done[window] = True
    assert windows[-1][0] < 9 < windows[-1][-1]
    rng = np.random.default_rng(1)
    for k in range(len(windows) - 1):
        for _ in range(5):
            # interrupted within window k + 1: window k done and some of the next one
            done = np.zeros(n, bool)
            done[windows[k - 1] if k else []] = True
            extra = windows[k][~done[windows[k]]]
            done[rng.choice(extra, size=rng.integers(0, extra.size + 1), replace=False)] = True
            while True:
                window = needed_defocus(4, n, half, done, strehl)
                if done[window].all():
                    break
                done[window] = True
            np.testing.assert_array_equal(window, windows[-1])
            np.testing.assert_array_equal(np.flatnonzero(done), windows[-1])


def test_realisation_screens_are_independent_and_zero_is_the_system_screen():
    cfg = load_config(REPO / "config/config.yaml", REPO / "config/test.yaml")
    settings = parse_settings(cfg)
    ds = make_system_dataset(settings)
    dx = float(ds.attrs["pixel_size_m"])
    s0 = sec3_screen(settings, 0, dx).astype(np.float32)
    np.testing.assert_array_equal(s0, ds["screen"].values)
    s1, s2 = (sec3_screen(settings, r, dx) for r in (1, 2))

    def small_scales(s):  # mixed second difference: dominated by the pixel scale
        return np.diff(np.diff(s, axis=1), axis=0).ravel()

    for a, b in ((s0, s1), (s1, s2)):
        rho = np.corrcoef(small_scales(a), small_scales(b))[0, 1]
        # independent draws: |rho| ~ 1 / sqrt(pixels) = 0.008 here; 0.05 is six of those
        assert abs(rho) < 6 / np.sqrt(small_scales(a).size)
    # same small-scale statistics: over 20 seeds these variances scatter by 0.8 % (sd)
    d = [np.var(small_scales(s)) for s in (s0, s1, s2)]
    assert max(d) / min(d) < 1.05
    # (x.npy does not exist: the validation would stop it first)
    from_file = {**cfg, "atmosphere": {**cfg["atmosphere"], "screen_file": "x.npy"}}
    with pytest.raises(ValueError, match="screen_file"):
        sec3_screen(parse_settings(from_file, validate=False), 1, dx)


def test_part_identity():
    cfg = load_config(REPO / "config/config.yaml", REPO / "config/test.yaml")
    base = parse_settings(cfg)
    assert part_hash(base, 0) == base.stage_hash("sweep")
    more = parse_settings(
        {**cfg, "realizations": {**cfg["realizations"], "count": 5, "longexposure": 5}}
    )
    # realisation 0 and any given realisation do not depend on how many there are ...
    assert part_hash(more, 0) == part_hash(base, 0)
    assert part_hash(more, 1) == part_hash(base, 1) != part_hash(base, 0)
    # ... the whole store does, and realisations > 0 depend on the window
    assert store_hash(more) != store_hash(base)
    wider = parse_settings({**cfg, "realizations": {**cfg["realizations"], "sweep_window": 3}})
    assert part_hash(wider, 0) == part_hash(base, 0)
    assert part_hash(wider, 1) != part_hash(base, 1)


@pytest.fixture(scope="module")
def sweep_runs(tmp_path_factory):
    """One sweep of two realisations on a 4-defocus grid, and one of realisation 0 alone."""
    cfg = load_config(REPO / "config/config.yaml", REPO / "config/test.yaml")
    grid = {"start": 0.5, "stop": 2.0, "step": 0.5}
    cfg["bank"]["defocus_m"] = dict(grid)
    cfg["sweep"]["defocus_m"] = dict(grid)
    cfg["sweep"]["gain"] = {"start": 0.3, "stop": 0.3, "step": 0.3}
    cfg["realizations"].update(count=2, sweep_window=1, longexposure=2)
    settings = parse_settings(cfg)
    root = tmp_path_factory.mktemp("realizations")
    write_system_and_bank(settings, root)
    stores = (root / "system.zarr", root / "bank.zarr")
    run_sweep(*stores, settings, root / "w2.zarr", n_workers=2)
    two = finalize(root / "w2.zarr", root / "s2.zarr", settings).load()
    one_settings = parse_settings({**cfg, "realizations": {**cfg["realizations"], "count": 1}})
    run_sweep(*stores, one_settings, root / "w1.zarr", n_workers=1)
    one = finalize(root / "w1.zarr", root / "s1.zarr", one_settings).load()
    return settings, root, two, one


def test_realisation_zero_keeps_the_single_realisation_numbers(sweep_runs):
    _, _, two, one = sweep_runs
    assert one.sizes["realization"] == 1
    for name in ("strehl", "residual_rms", "turbulence_rms", "dm_phase_variance", "done"):
        np.testing.assert_array_equal(two[name].values[0], one[name].values[0], err_msg=name)
    assert two["done"].values[0].all()


def test_other_realisations_run_their_window_and_differ(sweep_runs):
    settings, _, two, _ = sweep_runs
    done = two["done"].values
    strehl = two["strehl"].values
    n_defocus = two.sizes["defocus"]
    for r in (1,):
        for i in range(two.sizes["seeing"]):
            ref = best_index(strehl[0, i])
            window = np.flatnonzero(done[r, i])
            # a contiguous window that holds realisation 0's optimum's neighbourhood
            assert window.size and np.all(np.diff(window) == 1)
            assert window[0] <= max(ref - 1, 0) and window[-1] >= min(ref + 1, n_defocus - 1)
            assert np.all(np.isnan(strehl[r, i][~done[r, i]]))
            best = best_index(strehl[r, i])
            assert best in (0, n_defocus - 1) or window[0] < best < window[-1]
    # independent screens and noise: realisation 1 differs from realisation 0
    both = done[0] & done[1]
    assert not np.array_equal(strehl[0][both], strehl[1][both])
    assert two.attrs["realizations"] == 2 and two.attrs["stage_hash"] == store_hash(settings)


def test_parts_and_a_legacy_realisation_zero_part_merge_to_the_whole(sweep_runs, tmp_path):
    settings, root, two, _ = sweep_runs
    stores = (root / "system.zarr", root / "bank.zarr")
    parts = []
    n_seeing = two.sizes["seeing"]
    for r in range(2):
        for i in range(n_seeing):
            work = tmp_path / f"w_{r}_{i}.zarr"
            reference = None
            if r > 0:
                reference = np.array([best_index(two["strehl"].values[0, i])])
            run_sweep(
                *stores, settings, work, seeing_indices=[i], realizations=[r], reference=reference
            )
            out = tmp_path / f"p_{r}_{i}.zarr"
            finalize(work, out, settings, reference=reference, part=True)
            parts.append(out)
    # realisation 0's part of seeing 0 as stores written before realisations existed:
    # dims (seeing, defocus, gain), no realization_indices
    from curvao.store import open_store, write_store

    new = open_store(parts[0]).load()
    legacy = new.isel(realization=0, drop=True)
    legacy.attrs.pop("realization_indices")
    write_store(legacy, tmp_path / "legacy.zarr")
    merged = merge_parts([tmp_path / "legacy.zarr", *parts[1:]], tmp_path / "m.zarr", settings)
    xr.testing.assert_identical(merged.load().drop_attrs(deep=False), two.drop_attrs(deep=False))
    with pytest.raises(ValueError, match="no part store holds"):
        merge_parts(parts[:-1], tmp_path / "m2.zarr", settings)


def test_for_realization_swaps_only_the_screen(sweep_runs):
    settings, root, _, _ = sweep_runs
    from curvao.store.schema import load_system

    system = load_system(root / "system.zarr", settings)
    assert for_realization(system, 0) is system
    other = for_realization(system, 2)
    assert other.pupil is system.pupil and other.influence_pupil is system.influence_pupil
    assert other.screen.dtype == np.float32 and not np.array_equal(other.screen, system.screen)
