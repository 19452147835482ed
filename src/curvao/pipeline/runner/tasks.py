"""Running a stage's tasks, and what a worker process keeps between them.

The sweep and the Sec. 4 stages share both:

* :class:`TaskRunner` runs tasks on a dask client (a LocalCluster of spawned processes or
  the scheduler of :func:`curvao.pipeline.runner.cluster.scheduler_settings`) or, for one worker
  and no scheduler when the stage allows it, one after the other in this process. Results
  never depend on which: every task seeds its own random streams.
* :class:`WorkerInputs` holds the system and the command-matrix bank read once per
  worker process, the systems of other realisations (a few at a time) and the sensors and
  command matrices built so far; :func:`worker_cached` keeps one such value per kind and
  rebuilds it when the stores or the configuration change.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Hashable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
import xarray as xr

from curvao.control.bank import gather_bank, make_bank_entry, select_defocus
from curvao.pipeline.runner.cluster import make_client
from curvao.store.schema import load_system
from curvao.store.zarr_io import open_store, provenance, write_store
from curvao.system import System, make_system_dataset
from curvao.wfs.curvature import CurvatureSensor

if TYPE_CHECKING:
    from curvao.config.settings import Settings

__all__ = [
    "FFT_PLANS",
    "TaskRunner",
    "WorkerInputs",
    "clear_worker_cache",
    "eta_text",
    "fft_floor_seconds",
    "worker_cached",
    "write_system_and_bank",
]

#: Where the FFT-plans rule records each Fresnel grid's time per transform (relative to the
#: directory Snakemake runs in).
FFT_PLANS = Path("results/fft_plans.json")

T = TypeVar("T")

_KEPT: dict[str, tuple[Hashable, Any]] = {}


def worker_cached(kind: str, key: Hashable, build: Callable[[], T]) -> T:
    """The value ``build()`` made for ``key``, kept in this process between tasks.

    One value is kept per ``kind`` (e.g. ``"sweep"``, ``"section4"``); a new ``key`` (other
    stores or other settings) replaces it.
    """
    held = _KEPT.get(kind)
    if held is None or held[0] != key:
        _KEPT.pop(kind, None)
        _KEPT[kind] = (key, build())
    return _KEPT[kind][1]


def clear_worker_cache() -> None:
    """Forget every kept value (tests; a worker that must reread its stores)."""
    _KEPT.clear()


def fft_floor_seconds(
    iterations_by_grid: Mapping[int, int], workers: int, plans: str | Path = FFT_PLANS
) -> float | None:
    """Wall seconds the transforms alone of some loop iterations take on ``workers``.

    One iteration's transforms are timed per Fresnel grid by the FFT-plans rule
    (``transform_ms`` in ``results/fft_plans.json``); the loops themselves take longer
    (the sweep's log reports the ratio of every task), so this is a lower bound of a
    stage's cost.

    Parameters
    ----------
    iterations_by_grid : mapping
        ``{grid [px]: loop iterations}``.
    workers : int
        Processes running the loops side by side.
    plans : path
        The recorded FFT plans.

    Returns
    -------
    float or None
        None where the plans are not recorded, or lack one of the grids.
    """
    try:
        recorded = json.loads(Path(plans).read_text())["grids"]
        timing = {int(g["grid"]): float(g["transform_ms"]) for g in recorded}
    except (OSError, KeyError, ValueError, TypeError, AttributeError):
        return None
    if not all(int(n) in timing for n in iterations_by_grid):
        return None
    total = sum(timing[int(n)] * 1e-3 * it for n, it in iterations_by_grid.items())
    return total / max(int(workers), 1)


def eta_text(done: int, total: int, elapsed_s: float) -> str:
    """``", eta N s"`` for the tasks left, at the mean rate so far ("" when all are done)."""
    if done <= 0 or done >= total:
        return ""
    return f", eta {elapsed_s / done * (total - done):.0f} s"


class WorkerInputs:
    """The system and bank of a stage, read once, and what is built from them.

    Parameters
    ----------
    system : System
        The stage's system (realisation 0).
    bank : xarray.Dataset
        The command-matrix bank, loaded.
    for_realization : callable
        ``(system, realization) -> System``: the system on the screen of realisation
        ``r > 0``.
    """

    #: Systems of realisations > 0 kept at once (each holds its own screen).
    kept_screens = 4

    def __init__(
        self, system: System, bank: xr.Dataset, for_realization: Callable[[System, int], System]
    ):
        self.system = system
        self.bank = bank
        self.bank_defocus = [float(v) for v in bank["defocus"].values]
        self._for_realization = for_realization
        self._systems: dict[int, System] = {}
        self._made: dict[str, tuple[CurvatureSensor, np.ndarray]] = {}

    @classmethod
    def read(
        cls,
        system_path: str,
        bank_path: str,
        settings: Settings,
        for_realization: Callable[[System, int], System],
        adapt: Callable[[System], System] | None = None,
    ) -> WorkerInputs:
        """Read the stores (checked, :func:`curvao.store.schema.load_system`) with
        ``settings`` (:class:`curvao.config.settings.Settings`), then ``adapt`` the system
        (e.g. to the Sec. 4 settings).

        The stores are read in this thread (dask's synchronous scheduler): inside a dask
        worker ``.load()`` would otherwise send the chunk reads to the cluster as
        sub-tasks and wait for them from a task, a round trip per chunk that can stall a
        cluster whose threads are all waiting.
        """
        import dask

        with dask.config.set(scheduler="synchronous"):
            system = load_system(system_path, settings)
            bank = open_store(bank_path)
            try:
                loaded = bank.load()
            finally:
                bank.close()
        return cls(adapt(system) if adapt else system, loaded, for_realization)

    def system_of(self, realization: int) -> System:
        """The system on the screen of ``realization`` (realisation 0: :attr:`system`)."""
        r = int(realization)
        if r == 0:
            return self.system
        if r not in self._systems:
            if len(self._systems) >= self.kept_screens:
                self._systems.pop(next(iter(self._systems)))
            self._systems[r] = self._for_realization(self.system, r)
        return self._systems[r]

    def command_matrix(self, defocus: float) -> np.ndarray:
        """The bank's command matrix at ``defocus`` [m]."""
        return np.asarray(select_defocus(self.bank, float(defocus))["command_matrix"].values)

    def make(self, defocus: float) -> tuple[CurvatureSensor, np.ndarray]:
        """Sensor and command matrix at a bank defocus [m], built once."""
        key = f"{float(defocus):.6f}"
        if key not in self._made:
            self._made[key] = (self.system.sensor(float(defocus)), self.command_matrix(defocus))
        return self._made[key]


class _InProcess:
    """A task run in this process when its result is asked for (future-like)."""

    def __init__(self, fn: Callable, args: tuple, key: str):
        self.fn, self.args, self.key = fn, args, key
        self._done = False
        self._out: Any = None

    def result(self) -> Any:
        if not self._done:
            self._out = self.fn(*self.args)
            self._done = True
        return self._out

    def release(self) -> None:
        self.fn = self.args = None  # type: ignore[assignment]


class _InOrder:
    """``as_completed`` for in-process tasks: they run, and come back, in order."""

    def __init__(self, futures: Iterable[_InProcess]):
        self._queue = list(futures)

    def add(self, future: _InProcess) -> None:
        self._queue.append(future)

    def count(self) -> int:
        return len(self._queue)

    def __iter__(self):
        while self._queue:
            fut = self._queue.pop(0)
            fut.result()
            yield fut


class TaskRunner:
    """Tasks on a dask client, or in this process (a context manager).

    Parameters
    ----------
    n_workers : int
        Worker processes of the LocalCluster (ignored with a scheduler address).
    scheduler : tuple
        ``(address, security)`` of :func:`curvao.pipeline.runner.cluster.scheduler_settings`.
    in_process : bool
        Run the tasks in this process, in order, when ``n_workers <= 1`` and there is no
        scheduler address.
    """

    def __init__(self, n_workers: int, scheduler: tuple, in_process: bool = True):
        self.n_workers = int(n_workers)
        self.address, self.security = scheduler
        self.local = bool(in_process and self.n_workers <= 1 and not self.address)
        self.client = self.cluster = None
        self._n = 0

    def start(self) -> TaskRunner:
        """Connect to the scheduler or start the LocalCluster (nothing in process)."""
        if not self.local and self.client is None:
            self.client, self.cluster = make_client(self.n_workers, self.address, self.security)
        return self

    def close(self) -> None:
        """Close the client and the LocalCluster it started."""
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        self.client = self.cluster = None

    def __enter__(self) -> TaskRunner:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def submit(self, fn: Callable, *args, key: str | None = None):
        """``fn(*args)`` as a task; returns its future."""
        self._n += 1
        if self.local:
            return _InProcess(fn, args, key or f"{fn.__name__}-{self._n}")
        if key is None:
            return self.client.submit(fn, *args, pure=False)
        return self.client.submit(fn, *args, key=key, pure=False)

    def as_completed(self, futures: Iterable):
        """The futures as they finish (in process: in order); more can be ``add``-ed."""
        if self.local:
            return _InOrder(futures)
        from dask.distributed import as_completed

        return as_completed(list(futures))

    def map(
        self,
        fn: Callable,
        tasks: Sequence[tuple],
        report: Callable[[str], None],
        label: Callable[[Any], str],
    ) -> list:
        """``fn(*args)`` for every task, results in the order of ``tasks``; each result's
        last element is its seconds, reported with ``label(result)`` as it comes."""
        t0 = time.perf_counter()
        futures = [self.submit(fn, *args) for args in tasks]
        index = {f.key: i for i, f in enumerate(futures)}
        slots: list = [None] * len(tasks)
        for k, fut in enumerate(self.as_completed(futures), start=1):
            out = fut.result()
            slots[index[fut.key]] = out
            elapsed = time.perf_counter() - t0
            report(
                f"{label(out)} in {out[-1]:.1f} s; {k}/{len(tasks)} done, "
                f"elapsed {elapsed:.0f} s{eta_text(k, len(tasks), elapsed)}"
            )
        return slots


def write_system_and_bank(settings: Settings, root) -> System:
    """Build the system and every command matrix of ``settings`` into ``root`` (two stores).

    ``root/system.zarr`` and ``root/bank.zarr``, with provenance: what the ``system``
    and ``bank`` rules make, in one process (for tests and benchmarks).

    Returns
    -------
    System
    """
    root = Path(root)
    ds = make_system_dataset(settings)
    ds.attrs.update(provenance(settings, "system"))
    write_store(ds, root / "system.zarr")
    system = System.from_dataset(ds, settings)
    entries = [make_bank_entry(system, settings, d) for d in settings.bank.defocus_m]
    bank = gather_bank(entries)
    bank.attrs.update(provenance(settings, "bank"))
    write_store(bank, root / "bank.zarr")
    return system
