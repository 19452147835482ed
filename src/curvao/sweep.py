"""The Sec. 3 sweep: one closed loop per (seeing, defocus, gain), run as dask tasks.

Work is split into one task per (seeing, defocus): the task builds the sensor
once and runs the loops of every gain. Results go into a *work store* (a Zarr
store filled with NaN and a ``done`` flag per task) as tasks finish, each task
into its own chunks, data first and the flag last. Restarting the sweep reopens
the work store, keeps every task whose flag is set, and runs only the others:
because every loop draws its noise from a seed derived from the master seed and
its own (seeing, defocus, gain), the result does not depend on which tasks ran
before an interruption, on their order, or on the number of workers. When all
tasks are done the work store is copied into the final product atomically.

A reader may open the work store at any time (``xarray.open_zarr``): values
where ``done`` is False are the fill value NaN.
"""

from __future__ import annotations

import logging
import os
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import xarray as xr

from .bank import select_defocus
from .config import config_hash, stage_hash, sweep_axes
from .simulate import run_loop
from .system import System

log = logging.getLogger("curvao.sweep")

#: Variables of the sweep store with dims (seeing, defocus, gain).
RESULT_VARIABLES: dict[str, tuple[str, str, str]] = {
    "strehl": ("1", "long-exposure Strehl at the imaging wavelength", "float64"),
    "residual_rms": (
        "rad",
        "residual phase rms at the sensing wavelength, mean over kept iterations",
        "float64",
    ),
    "turbulence_rms": (
        "rad",
        "uncorrected phase rms at the sensing wavelength, mean over kept iterations",
        "float64",
    ),
    "dm_phase_variance": (
        "rad2",
        "mirror phase (2 k I V) spatial variance at the sensing wavelength, mean over kept "
        "iterations",
        "float64",
    ),
    "diverged": (
        "1",
        "loop diverged: final residual rms above sweep.divergence_ratio x open-loop rms, or "
        "stopped early (sweep.abort_ratio)",
        "bool",
    ),
}
FILL = {"float64": np.nan, "bool": False}


def loop_summary(res, divergence_ratio: float) -> dict[str, float | bool]:
    """Reduce a :class:`curvao.loop.LoopResult` to the sweep's per-loop numbers."""
    aborted = getattr(res, "aborted_at", None)
    n = res.residual_rms.size if aborted is None else aborted
    kept = slice(min(res.discard, n - 1), n)
    tail = slice(max(kept.start, n - max(1, n // 10)), n)
    final_res = float(np.mean(res.residual_rms[tail]))
    final_turb = float(np.mean(res.turbulence_rms[tail]))
    return {
        "strehl": float(res.strehl),
        "residual_rms": float(np.mean(res.residual_rms[kept])),
        "turbulence_rms": float(np.mean(res.turbulence_rms[kept])),
        "dm_phase_variance": float(np.mean(res.mirror_variance[kept])),
        "diverged": bool(
            aborted is not None
            or not np.isfinite(final_res)
            or final_res > divergence_ratio * final_turb
        ),
    }


def run_task(
    system: System, cmat: np.ndarray, seeing: float, defocus: float, gains: np.ndarray
) -> dict[str, np.ndarray]:
    """All gains of one (seeing, defocus): arrays of shape (n_gain,) per variable."""
    sensor = system.sensor(defocus)
    ratio = float(system.cfg["sweep"]["divergence_ratio"])
    abort = system.cfg["sweep"].get("abort_ratio")
    rows = []
    for g in gains:
        res = run_loop(
            system,
            cmat,
            seeing,
            defocus,
            float(g),
            sensor=sensor,
            keep_voltages=False,
            abort_ratio=None if abort is None else float(abort),
        )
        rows.append(loop_summary(res, ratio))
    return {k: np.array([r[k] for r in rows]) for k in RESULT_VARIABLES}


# ---------------------------------------------------------------------------
# worker side: inputs loaded once per worker process


_INPUTS: dict[tuple[str, str, str], tuple[System, xr.Dataset]] = {}


def _worker_inputs(system_path: str, bank_path: str, cfg: dict) -> tuple[System, xr.Dataset]:
    """System and bank, read from the stores once per worker process and configuration."""
    from .store import open_store

    key = (system_path, bank_path, config_hash(cfg))
    if key not in _INPUTS:
        _INPUTS.clear()
        system = System.from_dataset(open_store(system_path).load(), cfg)
        _INPUTS[key] = (system, open_store(bank_path).load())
    return _INPUTS[key]


def worker_task(
    system_path: str, bank_path: str, cfg: dict, i: int, j: int
) -> tuple[int, int, dict[str, np.ndarray], float]:
    """Dask task: run task (i, j) from the stores; returns (i, j, results, seconds)."""
    t0 = time.perf_counter()
    system, bank = _worker_inputs(system_path, bank_path, cfg)
    seeing, defocus, gains = sweep_axes(cfg)
    cmat = np.asarray(select_defocus(bank, float(defocus[j]))["command_matrix"].values)
    out = run_task(system, cmat, float(seeing[i]), float(defocus[j]), gains)
    return i, j, out, time.perf_counter() - t0


# ---------------------------------------------------------------------------
# the work store


def _coords(cfg: dict) -> dict:
    seeing, defocus, gains = sweep_axes(cfg)
    return {
        "seeing": ("seeing", seeing, {"units": "arcsec", "long_name": "seeing FWHM at 0.5 um"}),
        "defocus": (
            "defocus",
            defocus,
            {"units": "m", "long_name": "defocus distance l in the f/60 beam"},
        ),
        "gain": ("gain", gains, {"units": "1", "long_name": "integrator gain"}),
    }


def empty_sweep_dataset(cfg: dict) -> xr.Dataset:
    """The sweep dataset filled with fill values (NaN / False) and ``done = False``."""
    seeing, defocus, gains = sweep_axes(cfg)
    shape = (seeing.size, defocus.size, gains.size)
    data = {}
    for name, (units, long_name, dtype) in RESULT_VARIABLES.items():
        data[name] = (
            ("seeing", "defocus", "gain"),
            np.full(shape, FILL[dtype], dtype=dtype),
            {"units": units, "long_name": long_name},
        )
    data["done"] = (
        ("seeing", "defocus"),
        np.zeros(shape[:2], dtype=bool),
        {"units": "1", "long_name": "task (all gains of a seeing and defocus) finished"},
    )
    loop = cfg["loop"]
    return xr.Dataset(
        data,
        coords=_coords(cfg),
        attrs={
            "title": "curvao Sec. 3 sweep: closed loops over seeing x defocus x gain",
            "iterations": int(loop["iterations"]),
            "discard_iterations": int(loop["discard_iterations"]),
            "magnitude": float(cfg["source"]["magnitude"]),
            "science_wavelength_m": float(loop["science_wavelength_m"]),
            "sensing_wavelength_m": float(cfg["wfs"]["wavelength_m"]),
            "rate_hz": float(loop["rate_hz"]),
            "divergence_ratio": float(cfg["sweep"]["divergence_ratio"]),
        },
    )


def open_or_create_work_store(path: Path, cfg: dict) -> xr.Dataset:
    """Open the work store if it belongs to this configuration, else (re)create it.

    Returns the ``done`` flags as a loaded dataset.
    """
    import zarr
    import zarr.errors

    from .store import provenance

    want = stage_hash(cfg, "sweep")
    if path.exists():
        try:
            group = zarr.open_group(str(path), mode="r")
            if group.attrs.get("stage_hash") == want:
                done = np.asarray(group["done"][...])
                log.info("resuming %s: %d of %d tasks already done", path, done.sum(), done.size)
                return done
            log.info("%s belongs to another configuration: starting afresh", path)
        except Exception as err:  # unreadable leftovers: start afresh
            log.info("%s unreadable (%s): starting afresh", path, err)
    ds = empty_sweep_dataset(cfg)
    ds.attrs.update(provenance(cfg, "sweep"))
    n_gain = ds.sizes["gain"]
    encoding = {name: {"chunks": (1, 1, n_gain)} for name in RESULT_VARIABLES}
    encoding["done"] = {"chunks": (1, 1)}
    path.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        # consolidated metadata is deliberate (the project's one policy), see curvao.store
        warnings.filterwarnings(
            "ignore", message="Consolidated metadata", category=zarr.errors.ZarrUserWarning
        )
        ds.to_zarr(str(path), mode="w", consolidated=True, encoding=encoding, zarr_format=3)
    return np.zeros((ds.sizes["seeing"], ds.sizes["defocus"]), dtype=bool)


def write_task(path: Path, i: int, j: int, result: dict[str, np.ndarray]) -> None:
    """Write one task's values into its own chunks, then set its ``done`` flag."""
    import zarr

    group = zarr.open_group(str(path), mode="r+")
    for name in RESULT_VARIABLES:
        group[name][i, j, :] = result[name]
    group["done"][i, j] = True


# ---------------------------------------------------------------------------
# driver


def _client(n_workers: int, address: str | None):
    from dask.distributed import Client, LocalCluster

    # keep the sweep's own progress readable: the scheduler's chatter stays out of the log
    for name in list(logging.root.manager.loggerDict):
        if name.startswith("distributed"):
            logging.getLogger(name).setLevel(logging.WARNING)
    address = address or os.environ.get("DASK_SCHEDULER_ADDRESS")
    if address:
        log.info("using the dask scheduler at %s", address)
        return Client(address), None
    cluster = LocalCluster(
        n_workers=n_workers,
        threads_per_worker=1,
        processes=True,
        # ":0": any free port. With None distributed still binds its HTTP routes to
        # 8787 and warns when a second sweep (another Snakemake job) holds it.
        dashboard_address=":0",
        silence_logs=logging.WARNING,
    )
    return Client(cluster), cluster


def task_order(cfg: dict, todo: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Expensive tasks (small defocus: large Fresnel grid) first, for load balance."""
    _, defocus, _ = sweep_axes(cfg)
    return sorted(todo, key=lambda ij: (defocus[ij[1]], ij[0]))


def run_sweep(
    system_path: str | Path,
    bank_path: str | Path,
    cfg: dict,
    work_path: str | Path,
    n_workers: int = 1,
    max_tasks: int | None = None,
    report: Callable[[str], None] | None = None,
) -> np.ndarray:
    """Run (or resume) the sweep into the work store.

    Parameters
    ----------
    system_path, bank_path : path
        The system and bank stores.
    cfg : dict
        Validated configuration.
    work_path : path
        Work store (created or resumed).
    n_workers : int
        Worker processes of the LocalCluster (ignored with a scheduler address).
    max_tasks : int, optional
        Stop after this many new tasks (used to test resuming).
    report : callable, optional
        Receives progress lines.

    Returns
    -------
    ndarray of bool, shape (n_seeing, n_defocus)
        The ``done`` flags at the end.
    """
    work_path = Path(work_path)
    report = report or log.info
    done = open_or_create_work_store(work_path, cfg)
    todo = task_order(cfg, [(int(i), int(j)) for i, j in zip(*np.nonzero(~done), strict=True)])
    if max_tasks is not None:
        todo = todo[:max_tasks]
    total = done.size
    report(
        f"sweep: {int(done.sum())}/{total} tasks done, {len(todo)} to run on {n_workers} workers"
    )
    if not todo:
        return done
    from dask.distributed import as_completed

    client, cluster = _client(n_workers, cfg["sweep"].get("scheduler_address"))
    try:
        futures = [
            client.submit(
                worker_task,
                str(system_path),
                str(bank_path),
                cfg,
                i,
                j,
                key=f"curvao-sweep-{i}-{j}-{stage_hash(cfg, 'sweep')}",
                pure=False,
            )
            for i, j in todo
        ]
        t0 = time.perf_counter()
        finished = 0
        for fut in as_completed(futures):
            i, j, result, seconds = fut.result()
            write_task(work_path, i, j, result)
            done[i, j] = True
            finished += 1
            elapsed = time.perf_counter() - t0
            eta = elapsed / finished * (len(todo) - finished)
            report(
                f"sweep: task seeing[{i}] defocus[{j}] in {seconds:.1f} s; "
                f"{int(done.sum())}/{total} done, elapsed {elapsed:.0f} s, eta {eta:.0f} s"
            )
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return done


def finalize(work_path: str | Path, out_path: str | Path, cfg: dict) -> xr.Dataset:
    """Copy a complete work store into the final sweep store (atomic) and return it."""
    from .store import open_store, provenance, write_store

    ds = xr.open_zarr(str(work_path), consolidated=False).load()
    if not bool(ds["done"].all()):
        missing = int((~ds["done"]).sum())
        raise RuntimeError(f"{work_path}: {missing} sweep tasks are not done; rerun to resume")
    ds.attrs.update(provenance(cfg, "sweep"))
    write_store(ds, out_path)
    return open_store(out_path)
