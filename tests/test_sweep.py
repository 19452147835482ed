"""Sweep: per-loop summary, resumable work store, determinism across workers and restarts."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import xarray as xr

from curvao.compute.lapclock import STAGES
from curvao.config import load_config, parse_settings
from curvao.pipeline.runner.cluster import scheduler_address
from curvao.pipeline.sweep.store import (
    RESULT_VARIABLES,
    finalize,
    open_or_create_work_store,
    write_task,
)
from curvao.pipeline.sweep.tasks import loop_summary, run_sweep, stage_shares
from paper_system import as_settings, paper_settings, write_system_and_bank

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    """The tiny test configuration (a mapping, to derive others from), and the directory
    of its system and bank stores."""
    cfg = load_config(REPO / "config/config.yaml", REPO / "config/test.yaml")
    root = tmp_path_factory.mktemp("sweep")
    write_system_and_bank(cfg, root)
    return cfg, root


def fake_result(res_rms, turb_rms, discard=2):
    n = len(res_rms)
    return SimpleNamespace(
        strehl=0.5,
        residual_rms=np.asarray(res_rms, float),
        turbulence_rms=np.asarray(turb_rms, float),
        mirror_variance=np.ones(n),
        discard=discard,
    )


def test_divergence_criterion_uses_the_last_tenth():
    turb = np.full(100, 2.0)
    calm = loop_summary(fake_result(np.r_[np.full(90, 5.0), np.full(10, 0.5)], turb), 1.0)
    assert not calm["diverged"]
    runaway = loop_summary(fake_result(np.r_[np.full(90, 0.5), np.full(10, 2.5)], turb), 1.0)
    assert runaway["diverged"]
    assert loop_summary(fake_result(np.r_[np.full(99, 0.5), np.nan], turb), 1.0)["diverged"]
    assert runaway["dm_phase_variance"] == 1.0


def plausible_task(settings, strehl: float = 0.5) -> dict[str, np.ndarray]:
    """One task's values of the shape and kind a loop gives (all gains)."""
    n_gain = settings.sweep.axes()[2].size
    result = {name: np.full(n_gain, 0.5) for name in RESULT_VARIABLES}
    result["diverged"] = np.zeros(n_gain, dtype=bool)
    result["strehl"] = np.full(n_gain, strehl)
    return result


def run_full(cfg, root, work, **kw):
    return run_sweep(root / "system.zarr", root / "bank.zarr", as_settings(cfg), work, **kw)


def test_interrupted_sweep_resumes_to_the_uninterrupted_result(stores, tmp_path):
    cfg, root = stores
    settings = as_settings(cfg)
    n_seeing, n_defocus, _ = (a.size for a in settings.sweep.axes())
    # reference: one uninterrupted run on two workers
    ref_work = tmp_path / "ref.zarr"
    assert run_full(cfg, root, ref_work, n_workers=2).all()
    ref = finalize(ref_work, tmp_path / "ref_final.zarr", settings).load()

    # interrupted after 2 tasks on one worker
    work = tmp_path / "work.zarr"
    done = run_full(cfg, root, work, n_workers=1, max_tasks=2)
    assert done.sum() == 2
    # a reader mid-run sees finished values or NaN, and the done flags
    partial = xr.open_zarr(work).load()
    finished = partial["done"].values
    assert finished.sum() == 2
    assert np.all(np.isfinite(partial["strehl"].values[finished]))
    assert np.all(np.isnan(partial["strehl"].values[~finished]))
    with pytest.raises(RuntimeError, match="not done"):
        finalize(work, tmp_path / "early.zarr", settings)

    # the restart runs only the missing tasks
    lines = []
    done = run_full(cfg, root, work, n_workers=1, report=lines.append)
    total = int(ref["done"].sum())
    np.testing.assert_array_equal(done, ref["done"].values)
    # only realisation 0's remaining tasks are ready; the others are planned as its rows end
    assert f"{n_seeing * n_defocus - 2} ready to run" in lines[0]
    assert lines[1].startswith("sweep: estimated cost: ") and "loop iterations" in lines[1]
    # each task's time against its transforms timed beside it, and the run's total
    assert all("x its FFTs alone" in line for line in lines[2:-2])
    assert f"sweep: {total - 2} tasks ran" in lines[-2]
    # and where the loops' time went, stage by stage, the shares adding up to 100 %
    assert lines[-1].startswith("sweep: the loops' time by stage: ")
    parts = [part.split() for part in lines[-1].split(": ", 2)[2].split(", ")]
    assert sorted(name for name, _, _ in parts) == sorted(STAGES)
    # each share is rounded to 0.1 %, so their sum lies within 0.05 % per stage of 100 %
    total = sum(float(share) for _, share, _ in parts)
    assert total == pytest.approx(100, abs=0.05 * len(parts) + 1e-9)
    result = finalize(work, tmp_path / "final.zarr", settings).load()
    for name in ("strehl", "residual_rms", "turbulence_rms", "dm_phase_variance", "diverged"):
        np.testing.assert_array_equal(result[name].values, ref[name].values, err_msg=name)
    assert result["strehl"].attrs["units"] == "1"
    assert result["seeing"].attrs["units"] == "arcsec"


def test_work_store_of_another_configuration_is_replaced(stores, tmp_path):
    cfg, _ = stores
    settings = as_settings(cfg)
    work = tmp_path / "w.zarr"
    open_or_create_work_store(work, settings)
    write_task(work, 0, 0, 0, plausible_task(settings))
    assert open_or_create_work_store(work, settings).sum() == 1  # same config: kept
    other = as_settings({**cfg, "loop": {**cfg["loop"], "iterations": 150}})
    assert open_or_create_work_store(work, other).sum() == 0  # other config: afresh


def test_scheduler_address_from_config_then_environment(monkeypatch):
    base = paper_settings()

    def settings(address):
        return base.model_copy(
            update={"sweep": base.sweep.model_copy(update={"scheduler_address": address})}
        )

    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    assert scheduler_address(settings(None)) is None
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", "tcp://10.0.0.1:8786")
    assert scheduler_address(settings(None)) == "tcp://10.0.0.1:8786"
    assert scheduler_address(settings("tcp://127.0.0.1:8786")) == "tcp://127.0.0.1:8786"


def test_failed_tasks_are_reported_and_the_others_kept(stores, tmp_path, monkeypatch):
    cfg, root = stores
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    # a third defocus that the bank lacks: its tasks fail in select_defocus (KeyError);
    # the configuration's checks would refuse it, so the settings are copied unchecked
    good = parse_settings(cfg, validate=False)
    sweep = good.sweep.model_copy(update={"defocus_m": (0.5, 1.0, 1.5)})
    bad = good.model_copy(update={"sweep": sweep})
    n_seeing = len(bad.sweep.seeing_arcsec)
    work = tmp_path / "w.zarr"
    lines = []
    with pytest.raises(RuntimeError, match=f"{n_seeing} sweep tasks failed") as info:
        run_full(bad, root, work, n_workers=1, report=lines.append)
    assert "not in the bank" in str(info.value)
    assert sum("failed (KeyError" in line for line in lines) == n_seeing
    done = xr.open_zarr(work)["done"].values
    # realisation 0's rows stay unfinished, so the window of realisation 1 is never planned
    np.testing.assert_array_equal(done[0], [[True, True, False]] * n_seeing)
    assert not done[1:].any()


def test_part_runs_cover_their_seeing_rows_only(stores, tmp_path, monkeypatch):
    cfg, root = stores
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    settings = as_settings(cfg)
    seeing, defocus, _ = settings.sweep.axes()
    work = tmp_path / "part.zarr"
    done = run_full(cfg, root, work, n_workers=1, seeing_indices=[1], realizations=[0])
    assert done.shape == (1, 1, defocus.size) and done.all()
    part = xr.open_zarr(work)
    assert part.attrs["seeing_indices"] == [1]
    assert part.attrs["realization_indices"] == [0]
    np.testing.assert_array_equal(part["seeing"].values, seeing[[1]])
    # a work store of another part is not resumed
    assert open_or_create_work_store(work, settings, [0]).sum() == 0
    with pytest.raises(ValueError, match="ascending"):
        run_full(cfg, root, tmp_path / "x.zarr", seeing_indices=[len(seeing)])


def test_stage_shares_rank_the_stages():
    assert stage_shares({"mirror": 1.0, "fft_inverse": 3.0}) == "fft_inverse 75.0 %, mirror 25.0 %"
    assert stage_shares({}) == "nothing booked"


def _chunk_of(work: Path, name: str, a: int, i: int, j: int) -> Path:
    return work / name / "c" / str(a) / str(i) / str(j) / "0"


@pytest.mark.parametrize("fault", ["deleted chunk", "changed value"])
def test_a_damaged_finished_task_is_computed_again_not_sealed(stores, tmp_path, fault):
    """A finished task whose chunk is deleted (it reads as NaN) or whose value is changed
    no longer matches the digest recorded when it finished: sealing refuses it, and
    resuming computes it again, to the values of an undamaged run."""
    import zarr

    cfg, root = stores
    settings = as_settings(cfg)
    work = tmp_path / "work.zarr"
    assert run_full(cfg, root, work, n_workers=1).all()
    ref = xr.open_zarr(work).load()
    a, i, j = 0, 0, 1
    if fault == "deleted chunk":
        _chunk_of(work, "strehl", a, i, j).unlink()
    else:
        strehl = zarr.open_group(str(work), mode="r+")["strehl"]
        strehl[a, i, j, 0] = float(strehl[a, i, j, 0]) * 0.5  # still a possible Strehl
    with pytest.raises(RuntimeError, match=r"1 finished task\(s\) no longer hold"):
        finalize(work, tmp_path / "sealed.zarr", settings)
    assert not (tmp_path / "sealed.zarr").exists()
    lines: list[str] = []
    done = run_full(cfg, root, work, n_workers=1, report=lines.append)
    assert done.all()
    assert any("1 ready to run" in line for line in lines), lines  # only the damaged one
    again = xr.open_zarr(work).load()
    np.testing.assert_array_equal(again["strehl"].values, ref["strehl"].values)
    final = finalize(work, tmp_path / "sealed.zarr", settings)
    assert "task_digest" not in final


def test_a_task_with_values_no_loop_gives_is_not_recorded(stores, tmp_path):
    cfg, _ = stores
    settings = as_settings(cfg)
    work = tmp_path / "work.zarr"
    open_or_create_work_store(work, settings)
    for strehl in (np.nan, 1.5, -0.1):
        with pytest.raises(ValueError, match="values no loop can give"):
            write_task(work, 0, 0, 0, plausible_task(settings, strehl))
    assert not xr.open_zarr(work)["done"].values.any()
