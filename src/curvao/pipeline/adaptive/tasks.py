"""Running the Sec. 4 stages: the k3 loops and the scenario runs as tasks on the dask
client, each worker loading the system and bank once.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import xarray as xr

from curvao.config.settings import Settings
from curvao.pipeline.adaptive.k3 import make_k3_dataset, run_k3_loop
from curvao.pipeline.adaptive.loops import FITS_VARIABLES, adaptive_system
from curvao.pipeline.adaptive.scenarios import (
    MODES,
    Scenario,
    ScenarioPlan,
    expand_scenarios,
    plan_scenarios,
    run_scenario,
)
from curvao.pipeline.adaptive.store import make_adaptive_dataset
from curvao.pipeline.runner.cluster import scheduler_settings
from curvao.pipeline.runner.tasks import TaskRunner, WorkerInputs, fft_floor_seconds, worker_cached
from curvao.pipeline.sweep.fits import (
    reference_realization,
)
from curvao.pipeline.sweep.longexposure import image_grid_size
from curvao.pipeline.sweep.tasks import loop_summary
from curvao.store.schema import require
from curvao.store.zarr_io import open_store
from curvao.system import fresnel_grids

__all__ = [
    "describe_loops",
    "run_adaptive_stage",
    "run_k3_stage",
    "run_scenario_runs",
    "section4_inputs",
]

log = logging.getLogger("curvao.pipeline.adaptive.tasks")


# ---------------------------------------------------------------------------------------
# workers and drivers
# ---------------------------------------------------------------------------------------


def section4_inputs(system_path: str, bank_path: str, settings: Settings) -> WorkerInputs:
    """The Sec. 4 system (:func:`curvao.pipeline.adaptive.loops.adaptive_system`), its systems
    on the other realisations' screens, the bank and the sensors, kept in this process
    (:func:`curvao.pipeline.runner.tasks.worker_cached`).

    Parameters
    ----------
    system_path, bank_path : str
        The system and bank stores.
    settings : Settings
        The configuration. The kept inputs are those of equal settings (the whole of
        them, not only their hash: a derived settings object keeps its parent's hashes).
    """
    key = (str(system_path), str(bank_path), settings)
    return worker_cached(
        "section4",
        key,
        lambda: WorkerInputs.read(
            str(system_path),
            str(bank_path),
            settings,
            for_realization=lambda system, r: adaptive_system(system, realization=r),
            adapt=adaptive_system,
        ),
    )


def k3_task(
    system_path: str,
    bank_path: str,
    settings: Settings,
    seeing_arcsec: float,
    defocus: float,
    gain: float,
    realization: int = 0,
) -> tuple[int, float, dict[str, np.ndarray], float]:
    """Worker task: one k3 loop; returns (realization, seeing, series, seconds)."""
    t0 = time.perf_counter()
    ctx = section4_inputs(system_path, bank_path, settings)
    sensor, cmat = ctx.make(defocus)
    res = run_k3_loop(
        ctx.system_of(realization), cmat, seeing_arcsec, defocus, gain, sensor=sensor,
        realization=realization,
    )  # fmt: skip
    out = {
        "mirror_variance": res.mirror_variance,
        "strehl": res.strehl_series,
        # the sweep's criterion: final residual above divergence_ratio x open loop
        "diverged": loop_summary(res, settings.sweep.divergence_ratio)["diverged"],
    }
    return int(realization), seeing_arcsec, out, time.perf_counter() - t0


def scenario_task(
    system_path: str,
    bank_path: str,
    settings: Settings,
    scenario: Scenario,
    mode: str,
    plan: ScenarioPlan,
    k3: float,
    realization: int = 0,
) -> tuple[int, str, str, dict[str, np.ndarray], float]:
    """Worker task: one scenario run; returns (realization, name, mode, series, seconds)."""
    t0 = time.perf_counter()
    ctx = section4_inputs(system_path, bank_path, settings)
    out = run_scenario(
        ctx.system_of(realization), scenario, mode, plan, k3, ctx.make, ctx.bank_defocus,
        realization,
    )  # fmt: skip
    return int(realization), scenario.name, mode, out, time.perf_counter() - t0


def describe_loops(
    settings: Settings, loops: Sequence[tuple[float, int]], workers: int | None = None
) -> str:
    """One line: the number of loops, their iterations, the iterations per Fresnel grid
    and, given ``workers`` and recorded FFT plans, the FFT floor
    (:func:`curvao.pipeline.runner.tasks.fft_floor_seconds`, a lower bound of the stage's time).

    Parameters
    ----------
    settings : Settings
        The configuration (the grids of :func:`curvao.system.fresnel_grids`).
    loops : sequence of (defocus [m], iterations)
        One entry per loop; a defocus outside the bank counts as grid 0.
    workers : int, optional
        Processes running the loops side by side.
    """

    grids = fresnel_grids(settings)
    bank = np.array(sorted(grids))
    by_grid: dict[int, int] = {}
    for defocus, iterations in loops:
        near = np.flatnonzero(np.abs(bank - float(defocus)) < 1e-9)
        n = grids[float(bank[near[0]])] if near.size else 0
        by_grid[n] = by_grid.get(n, 0) + int(iterations)
    total = sum(by_grid.values())
    parts = ", ".join(f"{n} px: {it / 1e6:.3g} M" for n, it in sorted(by_grid.items()))
    line = f"{len(loops)} loops, {total / 1e6:.3g} M iterations; by Fresnel grid {parts}"
    floor = None if workers is None else fft_floor_seconds(by_grid, workers)
    if floor is not None:
        line += f"; FFT floor {floor / 3600:.2f} h on {workers} workers (a lower bound)"
    return line


def _open(path: str | os.PathLike) -> xr.Dataset:

    ds = open_store(Path(path))
    try:
        return ds.load()
    finally:
        ds.close()


def run_k3_stage(
    system_path: str | os.PathLike,
    bank_path: str | os.PathLike,
    fits_path: str | os.PathLike,
    settings: Settings,
    n_workers: int = 1,
    report: Callable[[str], None] | None = None,
) -> xr.Dataset:
    """The k3 loops of every realisation and every seeing of ``fits.zarr`` with a finite
    l0, and the k3 dataset."""
    report = report or log.info
    scheduler = scheduler_settings(settings)  # a bad TLS setting stops here
    fits = reference_realization(_open(fits_path))
    require(fits, fits_path, FITS_VARIABLES, ordered=False)
    s = np.asarray(fits["seeing"].values, dtype=float)
    l0 = np.asarray(fits["l0"].transpose("seeing").values, dtype=float)
    g0 = np.asarray(fits["g0"].transpose("seeing").values, dtype=float)
    n_real = settings.realizations.of("k3")
    order = [i for i in np.argsort(l0) if np.isfinite(l0[i]) and np.isfinite(g0[i])]
    tasks = [
        (str(system_path), str(bank_path), settings, float(s[i]), float(l0[i]), float(g0[i]), r)
        for r in range(n_real)  # realisation by realisation: a worker keeps few screens
        for i in order  # small defocus (large Fresnel grid) first
    ]
    n_it = settings.adaptive.k3.iterations
    report(
        f"k3: {len(order)} seeing values x {n_real} realisations: "
        + describe_loops(settings, [(t[4], n_it) for t in tasks], n_workers)
        + f"; Sec. 4 screen {list(settings.adaptive.screen_pixels)} px per realisation"
    )
    with TaskRunner(n_workers, scheduler) as runner:
        out = runner.map(
            k3_task,
            tasks,
            report,
            lambda r: f"k3 loop at {r[1]:.3f} arcsec, realisation {r[0]}",
        )
    ds = make_k3_dataset(fits, {(r[0], r[1]): r[2] for r in out}, settings, fits_path)
    bad = [
        f'{float(ds.seeing[i]):.3f}" (realisation {int(ds.realization[r])})'
        for r, i in zip(*np.nonzero(ds["diverged"].values), strict=True)
    ]
    if bad:
        report(
            f"k3: WARNING {len(bad)} loop(s) diverged and are left out of the k3 fit: "
            + ", ".join(bad)
            + " (see calibration.max_condition and docs/calibration.md)"
        )
    return ds


def run_scenario_runs(
    system_path: str | os.PathLike,
    bank_path: str | os.PathLike,
    fits_path: str | os.PathLike,
    k3_path: str | os.PathLike,
    settings: Settings,
    scenarios: Sequence[Scenario],
    n_workers: int = 1,
    report: Callable[[str], None] | None = None,
) -> tuple[dict, dict, dict[str, float]]:
    """Every scenario in both modes for every realisation of ``realizations.adaptive``.

    Returns
    -------
    plans : dict
        ``{(realization, name): ScenarioPlan}``; the initial defocus from a long
        exposure on the realisation's Sec. 4 screen.
    runs : dict
        ``{(realization, name, mode): run_scenario output}``.
    coefficients : dict
        ``k3``, ``k3_uncertainty``, ``k3_spread`` (of ``k3.zarr``; NaN spread for a
        store without it) and ``k2`` (of ``fits.zarr``).
    """

    report = report or log.info
    scheduler = scheduler_settings(settings)  # a bad TLS setting stops here
    fits = reference_realization(_open(fits_path))
    require(fits, fits_path, {**FITS_VARIABLES, "k2": ()}, ordered=False)
    k3ds = _open(k3_path)
    require(k3ds, k3_path, {"k3": (), "k3_uncertainty": ()})

    def scalar(ds: xr.Dataset, name: str) -> float:
        return float(np.asarray(ds[name].values).reshape(())) if name in ds else float("nan")

    coefficients = {
        "k3": scalar(k3ds, "k3"),
        "k3_uncertainty": scalar(k3ds, "k3_uncertainty"),
        "k3_spread": scalar(k3ds, "k3_spread"),
        "k2": scalar(fits, "k2"),
    }
    n_real = settings.realizations.of("adaptive")
    ctx = section4_inputs(str(system_path), str(bank_path), settings)
    im = settings.imaging
    initial = sorted({round(sc.initial_seeing, 9) for sc in scenarios})
    report(
        f"initial defocus: {n_real} realisations x {len(initial)} initial seeing values = "
        f"{n_real * len(initial)} long exposures of {im.exposure_iterations} frames on a "
        f"{image_grid_size(ctx.system.pupil, im.oversampling)} px pupil grid"
    )
    t0 = time.perf_counter()
    plans = {}
    for r in range(n_real):
        for name, p in plan_scenarios(ctx.system_of(r), scenarios, fits, ctx.bank_defocus).items():
            plans[(r, name)] = p
    for sc in scenarios:
        p = plans[(0, sc.name)]
        eq4 = ", ".join(f"{plans[(r, sc.name)].initial_defocus:.2f}" for r in range(n_real))
        report(
            f"{sc.name}: initial seeing {sc.initial_seeing:.3g} arcsec, theta50 {p.theta50:.3f} "
            f"arcsec (realisation 0), Eq. 4 defocus per realisation {eq4} m, gain {p.gain:g} "
            f"(g0 at {p.gain_seeing:.3g} arcsec)"
        )
    report(f"initial defocus of {len(scenarios)} runs in {time.perf_counter() - t0:.1f} s")
    tasks = [
        (str(system_path), str(bank_path), settings, sc, mode, plans[(r, sc.name)],
         coefficients["k3"], r)
        for r in range(n_real)  # realisation by realisation: a worker keeps few screens
        for sc in scenarios
        for mode in MODES
    ]  # fmt: skip
    per = settings.adaptive.iterations_per_seeing
    report(
        f"{len(scenarios)} scenario runs x {len(MODES)} modes x {n_real} realisations: "
        + describe_loops(
            settings, [(t[5].initial_defocus, len(t[3].steps) * per) for t in tasks], n_workers
        )
        + " (adjusted runs counted at their initial defocus)"
    )
    with TaskRunner(n_workers, scheduler) as runner:
        out = runner.map(
            scenario_task,
            tasks,
            report,
            lambda r: (
                f"{r[1]} ({r[2]}, realisation {r[0]}): final average Strehl "
                f"{r[3]['strehl_running'][-1]:.3f}"
            ),
        )
    return plans, {(r[0], r[1], r[2]): r[3] for r in out}, coefficients


def run_adaptive_stage(
    system_path: str | os.PathLike,
    bank_path: str | os.PathLike,
    fits_path: str | os.PathLike,
    k3_path: str | os.PathLike,
    settings: Settings,
    n_workers: int = 1,
    report: Callable[[str], None] | None = None,
) -> xr.Dataset:
    """Every scenario in both modes and every realisation, and the scenario dataset."""
    scenarios = expand_scenarios(settings)
    plans, runs, c = run_scenario_runs(
        system_path, bank_path, fits_path, k3_path, settings, scenarios, n_workers, report
    )
    return make_adaptive_dataset(
        scenarios, plans, runs, settings, c["k3"], c["k3_uncertainty"], c["k2"], c["k3_spread"]
    )
