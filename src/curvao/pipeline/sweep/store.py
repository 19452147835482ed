"""The Sec. 3 sweep's stores: the resumable work store, the final store and its parts.

All sweep stores have the variables of :data:`RESULT_VARIABLES` with dims
(realization, seeing, defocus, gain) and a ``done`` flag per task (realization, seeing,
defocus). A *work store* is created filled with NaN / False and filled task by task (data
first, flag last), so a reader may open it at any time. It covers all realisations and
seeing values of the sweep, or a *part*: the realisations and seeing indices recorded in
its ``realization_indices`` and ``seeing_indices`` attributes (Snakemake's
``sweep.split: seeing`` makes one part per realisation and seeing).

Which tasks a store needs (:func:`needed_tasks`): every defocus for realisation 0; for a
realisation > 0, the defocus window of :func:`curvao.pipeline.sweep.windows.needed_defocus` around
realisation 0's best defocus. A store is *complete* when every needed task is done; its
other tasks stay NaN with ``done`` False.

Identity: a part of realisation 0 carries the sweep's stage hash
(:meth:`curvao.config.settings.Settings.stage_hash`; it depends on nothing else); a part
of realisation ``r > 0`` :func:`part_hash` (also ``r`` and the window); the final store
:func:`store_hash` (also the number of realisations). Part stores of realisation 0
written before realisations existed (dims (seeing, defocus, gain), no
``realization_indices``) are read as realisation 0.
"""

from __future__ import annotations

import logging
import tempfile
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import xarray as xr

from curvao.config.hashing import config_hash
from curvao.config.settings import Settings
from curvao.pipeline.sweep import windows
from curvao.store.zarr_io import open_store, provenance, write_store

log = logging.getLogger("curvao.pipeline.sweep.tasks")

#: Variables of the sweep store with dims (realization, seeing, defocus, gain).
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
DIMS = ("realization", "seeing", "defocus", "gain")


# ---------------------------------------------------------------------------
# identity


def part_hash(settings: Settings, realization: int) -> str:
    """Identity of the sweep's tasks of one realisation (16 hex digits).

    Realisation 0: the sweep's stage hash (``settings.stage_hash("sweep")``). Realisation
    ``r > 0`` depends also on ``r`` and on ``realizations.sweep_window``.
    """
    base = settings.stage_hash("sweep")
    if int(realization) == 0:
        return base
    return config_hash(
        {
            "sweep": base,
            "realization": int(realization),
            "sweep_window": settings.realizations.sweep_window,
        }
    )


def store_hash(settings: Settings) -> str:
    """Identity of the complete sweep store: the sweep and its realisations."""
    return config_hash(
        {
            "sweep": settings.stage_hash("sweep"),
            "count": settings.realizations.count,
            "sweep_window": settings.realizations.sweep_window,
        }
    )


def _work_hash(settings: Settings, realizations: Sequence[int]) -> str:
    return config_hash({"parts": [part_hash(settings, r) for r in realizations]})


# ---------------------------------------------------------------------------
# which tasks are needed


def needed_tasks(
    done: np.ndarray,
    strehl: np.ndarray,
    realizations: Sequence[int],
    reference: np.ndarray | None,
    half_width: int,
) -> tuple[list[tuple[int, int, int]], np.ndarray]:
    """Tasks still to run, and which (realisation, seeing) rows wait for realisation 0.

    Parameters
    ----------
    done : ndarray of bool, shape (n_real, n_seeing, n_defocus)
        Done flags of a store whose realisations are ``realizations``.
    strehl : ndarray, shape (n_real, n_seeing, n_defocus, n_gain)
    realizations : sequence of int
        The store's realisation numbers.
    reference : ndarray of int or None, shape (n_seeing,)
        Realisation 0's best defocus index per seeing, -1 where not known yet. None: take
        it from the store's own realisation-0 rows (which must be there).
    half_width : int
        ``realizations.sweep_window``.

    Returns
    -------
    todo : list of (a, i, j)
        Store rows (realisation row ``a``, seeing row ``i``) and defocus ``j`` to run.
    waiting : ndarray of bool, shape (n_real, n_seeing)
        Rows that cannot be planned yet (realisation 0 unfinished at that seeing).
    """
    n_real, n_seeing, n_defocus = done.shape
    if reference is None:
        reference = reference_best(done, strehl, realizations)
    todo: list[tuple[int, int, int]] = []
    waiting = np.zeros((n_real, n_seeing), dtype=bool)
    for a, r in enumerate(realizations):
        for i in range(n_seeing):
            if r == 0:
                window = np.arange(n_defocus)
            elif reference[i] < 0:
                waiting[a, i] = True
                continue
            else:
                window = windows.needed_defocus(
                    int(reference[i]), n_defocus, half_width, done[a, i], strehl[a, i]
                )
            todo.extend((a, i, int(j)) for j in window if not done[a, i, j])
    return todo, waiting


def reference_best(done: np.ndarray, strehl: np.ndarray, realizations: Sequence[int]) -> np.ndarray:
    """Realisation 0's best defocus index per seeing (-1 where its row is unfinished)."""
    if 0 not in list(realizations):
        raise ValueError("the store has no realisation 0 rows; pass the reference")
    a = list(realizations).index(0)
    out = np.full(done.shape[1], -1, dtype=int)
    for i in range(done.shape[1]):
        if done[a, i].all():
            best = windows.best_index(strehl[a, i])
            out[i] = -1 if best is None else best
    return out


def reference_from_part(path: str | Path, settings: Settings, seeing_index: int) -> int:
    """Realisation 0's best defocus index at one seeing, from its finished part store."""
    ds = read_part(path, settings)
    if int(seeing_index) not in ds.attrs["seeing_indices"] or ds.attrs["realization_indices"] != [
        0
    ]:
        raise ValueError(f"{path}: not the realisation-0 part of seeing index {seeing_index}")
    row = ds.attrs["seeing_indices"].index(int(seeing_index))
    done = np.asarray(ds["done"].values[0, row], dtype=bool)
    if not done.all():
        raise ValueError(f"{path}: realisation-0 part with unfinished tasks")
    best = windows.best_index(np.asarray(ds["strehl"].values[0, row], dtype=float))
    if best is None:
        raise ValueError(f"{path}: no finite Strehl at seeing index {seeing_index}")
    return best


# ---------------------------------------------------------------------------
# datasets and work stores


def _coords(settings: Settings, realizations: Sequence[int]) -> dict:
    seeing, defocus, gains = settings.sweep.axes()
    return {
        "realization": (
            "realization",
            np.asarray(list(realizations), dtype=int),
            {"units": "1", "long_name": "independent realisation (phase screen and noise seeds)"},
        ),
        "seeing": ("seeing", seeing, {"units": "arcsec", "long_name": "seeing FWHM at 0.5 um"}),
        "defocus": (
            "defocus",
            defocus,
            {"units": "m", "long_name": "defocus distance l in the f/60 beam"},
        ),
        "gain": ("gain", gains, {"units": "1", "long_name": "integrator gain"}),
    }


def empty_sweep_dataset(
    settings: Settings, realizations: Sequence[int] | None = None
) -> xr.Dataset:
    """The sweep dataset of ``realizations`` (default: all) with fill values and
    ``done = False``."""
    if realizations is None:
        realizations = range(settings.realizations.count)
    realizations = [int(r) for r in realizations]
    seeing, defocus, gains = settings.sweep.axes()
    shape = (len(realizations), seeing.size, defocus.size, gains.size)
    data = {}
    for name, (units, long_name, dtype) in RESULT_VARIABLES.items():
        data[name] = (
            DIMS,
            np.full(shape, FILL[dtype], dtype=dtype),
            {"units": units, "long_name": long_name},
        )
    data["done"] = (
        DIMS[:3],
        np.zeros(shape[:3], dtype=bool),
        {
            "units": "1",
            "long_name": "task (all gains of a realisation, seeing and defocus) run; "
            "realisations > 0 run only a defocus window around the optimum, NaN elsewhere",
        },
    )
    data["task_digest"] = (
        DIMS[:3],
        np.zeros(shape[:3], dtype=np.uint64),
        {
            "units": "1",
            "long_name": "digest of a finished task's values (task_digest), 0 until it finishes",
        },
    )
    loop = settings.loop
    return xr.Dataset(
        data,
        coords=_coords(settings, realizations),
        attrs={
            "title": "curvao Sec. 3 sweep: closed loops over seeing x defocus x gain",
            "iterations": loop.iterations,
            "discard_iterations": loop.discard_iterations,
            "magnitude": settings.source.magnitude,
            "science_wavelength_m": loop.science_wavelength_m,
            "sensing_wavelength_m": settings.wfs.wavelength_m,
            "rate_hz": loop.rate_hz,
            "divergence_ratio": settings.sweep.divergence_ratio,
            "sweep_window": settings.realizations.sweep_window,
        },
    )


def _write_zarr(ds: xr.Dataset, path: Path, encoding: dict) -> None:
    import zarr.errors

    path.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        # consolidated metadata is deliberate (the project's one policy), see curvao.store
        warnings.filterwarnings(
            "ignore", message="Consolidated metadata", category=zarr.errors.ZarrUserWarning
        )
        ds.to_zarr(str(path), mode="w", consolidated=True, encoding=encoding, zarr_format=3)


def task_digest(result: dict[str, np.ndarray]) -> int:
    """First 8 bytes of the SHA-256 of one task's values, as stored (all gains of
    :data:`RESULT_VARIABLES`, each in its stored data type), as an unsigned integer; never 0."""
    import hashlib

    digest = hashlib.sha256()
    for name, (_, _, dtype) in RESULT_VARIABLES.items():
        digest.update(np.ascontiguousarray(np.asarray(result[name], dtype=dtype)).tobytes())
    return int.from_bytes(digest.digest()[:8], "little") or 1


def possible_result(result: dict[str, np.ndarray]) -> bool:
    """Values a loop can give: Strehl in [0, 1], rms and variance finite and >= 0."""
    strehl = np.asarray(result["strehl"], dtype=float)
    if not (np.all(np.isfinite(strehl)) and np.all((strehl >= 0) & (strehl <= 1 + 1e-9))):
        return False
    return all(
        np.all(np.isfinite(v)) and np.all(np.asarray(v) >= 0)
        for v in (result[n] for n in ("residual_rms", "turbulence_rms", "dm_phase_variance"))
    )


def damaged_tasks(path: str | Path) -> list[tuple[int, int, int]]:
    """The tasks of a work store marked done whose values are not those they finished with
    (their digest differs: a chunk changed, truncated or deleted) or are not a loop's
    (:func:`possible_result`), as (realisation, seeing, defocus) rows of the store."""
    import zarr

    group = zarr.open_group(str(path), mode="r")
    done = np.asarray(group["done"][...])
    recorded = np.asarray(group["task_digest"][...])
    values = {name: np.asarray(group[name][...]) for name in RESULT_VARIABLES}
    bad = []
    for a, i, j in zip(*np.nonzero(done), strict=True):
        result = {name: v[a, i, j] for name, v in values.items()}
        if int(recorded[a, i, j]) != task_digest(result) or not possible_result(result):
            bad.append((int(a), int(i), int(j)))
    return bad


def open_or_create_work_store(
    path: Path,
    settings: Settings,
    seeing_indices: Sequence[int] | None = None,
    realizations: Sequence[int] | None = None,
) -> np.ndarray:
    """Open the work store if it belongs to this configuration and part, else (re)create it.

    Parameters
    ----------
    path : Path
        The work store.
    settings : Settings
        The configuration.
    seeing_indices : sequence of int, optional
        Only these seeing values (ascending indices of the sweep's seeing axis). None: all.
    realizations : sequence of int, optional
        Only these realisations (ascending). None: all (``realizations.count``).

    Returns
    -------
    ndarray of bool, shape (n_real, n_seeing of the store, n_defocus)
        The ``done`` flags.
    """
    import zarr

    n_seeing = len(settings.sweep.seeing_arcsec)
    seeing_part = list(range(n_seeing)) if seeing_indices is None else list(seeing_indices)
    reals = list(range(settings.realizations.count)) if realizations is None else list(realizations)
    want = _work_hash(settings, reals)
    path = Path(path)
    if path.exists():
        try:
            group = zarr.open_group(str(path), mode="r")
            attrs = group.attrs.asdict()
            if (
                attrs.get("work_hash") == want
                and attrs.get("seeing_indices") == seeing_part
                and attrs.get("realization_indices") == reals
            ):
                if "task_digest" not in group:
                    raise ValueError("it records no task digests")
                bad = damaged_tasks(path)
                if bad:
                    shown = ", ".join(map(str, bad[:8])) + (" ..." if len(bad) > 8 else "")
                    log.warning(
                        "%s: %d finished task(s) no longer hold the values they finished with "
                        "(damaged chunks): %s; they run again",
                        path, len(bad), shown,
                    )  # fmt: skip
                    flags = zarr.open_group(str(path), mode="r+")["done"]
                    for a, i, j in bad:
                        flags[a, i, j] = False
                done = np.asarray(zarr.open_group(str(path), mode="r")["done"][...])
                log.info("resuming %s: %d tasks already done", path, done.sum())
                return done
            log.info("%s belongs to another configuration or part: starting afresh", path)
        except Exception as err:  # unreadable leftovers: start afresh
            log.info("%s unreadable (%s): starting afresh", path, err)
    ds = empty_sweep_dataset(settings, reals).isel(seeing=seeing_part)
    ds.attrs.update(provenance(settings, "sweep"))
    ds.attrs["stage_hash"] = part_hash(settings, reals[0]) if len(reals) == 1 else want
    ds.attrs.update(work_hash=want, seeing_indices=seeing_part, realization_indices=reals)
    n_gain = ds.sizes["gain"]
    encoding = {name: {"chunks": (1, 1, 1, n_gain)} for name in RESULT_VARIABLES}
    encoding["done"] = {"chunks": (1, 1, 1)}
    encoding["task_digest"] = {"chunks": (1, 1, 1)}
    _write_zarr(ds, path, encoding)
    return np.zeros((len(reals), ds.sizes["seeing"], ds.sizes["defocus"]), dtype=bool)


def read_state(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """``done`` (n_real, n_seeing, n_defocus) and ``strehl`` (..., n_gain) of a work store."""
    import zarr

    group = zarr.open_group(str(path), mode="r")
    return np.asarray(group["done"][...]), np.asarray(group["strehl"][...], dtype=float)


def write_task(path: Path, a: int, i: int, j: int, result: dict[str, np.ndarray]) -> None:
    """Write one task's values into its own chunks, their digest, then its ``done`` flag.

    ``a`` and ``i`` are the store's realisation and seeing rows. Values no loop can give
    (:func:`possible_result`) are refused.
    """
    import zarr

    if not possible_result(result):
        raise ValueError(
            f"{path}: task ({a}, {i}, {j}) gave values no loop can give "
            f"(Strehl {np.asarray(result['strehl']).tolist()}); not recorded"
        )
    group = zarr.open_group(str(path), mode="r+")
    for name in RESULT_VARIABLES:
        group[name][a, i, j, :] = result[name]
    group["task_digest"][a, i, j] = task_digest(result)
    group["done"][a, i, j] = True


def finalize(
    work_path: str | Path,
    out_path: str | Path,
    settings: Settings,
    reference: np.ndarray | None = None,
    part: bool = False,
) -> xr.Dataset:
    """Copy a complete work store into the final store, atomically, and return it.

    ``part``: write a part store (it keeps ``seeing_indices`` and ``realization_indices``
    for :func:`merge_parts`). ``reference`` as :func:`needed_tasks` (needed for a part of
    realisations > 0 only).
    """

    bad = damaged_tasks(work_path)
    if bad:
        raise RuntimeError(
            f"{work_path}: {len(bad)} finished task(s) no longer hold the values they finished "
            f"with (damaged chunks): {', '.join(map(str, bad[:8]))}; rerun: they are computed again"
        )
    ds = xr.open_zarr(str(work_path), consolidated=False).load()
    ds = ds.drop_vars("task_digest")
    reals = [int(r) for r in ds["realization"].values]
    todo, waiting = needed_tasks(
        ds["done"].values, ds["strehl"].values, reals, reference, settings.realizations.sweep_window
    )
    if todo or waiting.any():
        raise RuntimeError(
            f"{work_path}: {len(todo)} needed sweep tasks are not done"
            + (f" and {int(waiting.sum())} rows wait for realisation 0" if waiting.any() else "")
            + "; rerun to resume"
        )
    attrs = {k: ds.attrs[k] for k in ("stage_hash", "seeing_indices", "realization_indices")}
    whole = not part
    if whole and not (
        attrs["seeing_indices"] == list(range(len(settings.sweep.seeing_arcsec)))
        and attrs["realization_indices"] == list(range(settings.realizations.count))
    ):
        raise ValueError(f"{work_path}: a part of the sweep; finalize it with part=True")
    for key in ("work_hash", "seeing_indices", "realization_indices"):
        ds.attrs.pop(key, None)
    ds.attrs.update(provenance(settings, "sweep"))
    if whole:
        ds.attrs["stage_hash"] = store_hash(settings)
        ds.attrs["realizations"] = settings.realizations.count
    else:
        ds.attrs.update(attrs)
    write_store(ds, out_path)
    return open_store(out_path)


# ---------------------------------------------------------------------------
# parts


def part_labels(settings: Settings) -> list[str]:
    """File-name labels of the per-seeing parts: zero-padded seeing indices ("00", "01" ...)."""
    n_seeing = len(settings.sweep.seeing_arcsec)
    width = max(2, len(str(n_seeing - 1)))
    return [f"{i:0{width}d}" for i in range(n_seeing)]


def read_part(path: str | Path, settings: Settings) -> xr.Dataset:
    """Open a finished part store of this configuration's sweep, as dims :data:`DIMS`.

    A part of realisation 0 without a ``realization`` dimension (written before
    realisations existed) gets one. Raises ``ValueError`` naming the store if it belongs
    to another configuration or to more than one realisation.
    """

    ds = open_store(path).load()
    if ds.attrs.get("seeing_indices") is None:
        raise ValueError(f"{path}: a whole sweep store, not a part (no seeing_indices)")
    if "realization" not in ds.dims:
        if "realization_indices" in ds.attrs:
            raise ValueError(f"{path}: realization_indices without a realization dimension")
        ds = ds.expand_dims(realization=[0]).transpose(*DIMS[:3], ...)
        ds["done"] = ds["done"].transpose(*DIMS[:3])
        ds = ds.assign_coords(realization=_coords(settings, [0])["realization"])
        ds.attrs["realization_indices"] = [0]
    reals = [int(r) for r in ds.attrs.get("realization_indices", [])]
    if len(reals) != 1:
        raise ValueError(f"{path}: a part must hold one realisation, found {reals}")
    want = part_hash(settings, reals[0])
    if ds.attrs.get("stage") != "sweep" or ds.attrs.get("stage_hash") != want:
        raise ValueError(
            f"{path}: not a part of this configuration's sweep (realisation {reals[0]}: "
            f"stage_hash {ds.attrs.get('stage_hash')}, expected {want})"
        )
    seeing, defocus, gains = settings.sweep.axes()
    if not (
        np.array_equal(ds["seeing"].values, seeing[ds.attrs["seeing_indices"]])
        and np.array_equal(ds["defocus"].values, defocus)
        and np.array_equal(ds["gain"].values, gains)
    ):
        raise ValueError(f"{path}: coordinates differ from the configured sweep axes")
    return ds


def merge_parts(
    part_paths: Sequence[str | Path], out_path: str | Path, settings: Settings
) -> xr.Dataset:
    """Combine finished part stores into the sweep store a single run writes.

    Each part must come from this configuration's sweep (:func:`read_part`); together the
    parts must cover every (realisation, seeing) once, and every needed task of each must
    be done (realisations > 0 are checked against the merged realisation 0). The values
    are copied unchanged into a work store of the whole sweep, which is finalized as an
    unsplit run is (:func:`finalize`), so the result equals that run's store bit for bit.

    Parameters
    ----------
    part_paths : sequence of path
        Part stores (any order).
    out_path : path
        The sweep store to write (atomically).
    settings : Settings
        The configuration.

    Returns
    -------
    xarray.Dataset
        The merged store, opened lazily.
    """
    n_seeing = len(settings.sweep.seeing_arcsec)
    n_real = settings.realizations.count
    owner: dict[tuple[int, int], str] = {}
    parts = []
    for path in part_paths:
        ds = read_part(path, settings)
        r = ds.attrs["realization_indices"][0]
        if r >= n_real:
            raise ValueError(f"{path}: realisation {r}, but realizations.count is {n_real}")
        for i in ds.attrs["seeing_indices"]:
            if (r, i) in owner:
                raise ValueError(
                    f"realisation {r}, seeing[{i}] is in both {owner[(r, i)]} and {path}"
                )
            owner[(r, int(i))] = str(path)
        parts.append((r, ds))
    missing = sorted(set(np.ndindex(n_real, n_seeing)) - set(owner))
    if missing:
        raise ValueError(f"no part store holds (realisation, seeing index) {missing}")
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f".{out_path.name}.merge-", dir=out_path.parent) as d:
        work = Path(d) / "sweep.zarr"
        open_or_create_work_store(work, settings)
        for r, ds in parts:
            values = {name: ds[name].values[0] for name in RESULT_VARIABLES}
            done = ds["done"].values[0]
            for k, i in enumerate(ds.attrs["seeing_indices"]):
                for j in np.flatnonzero(done[k]):
                    write_task(work, r, int(i), int(j), {n: v[k, j] for n, v in values.items()})
            ds.close()
        return finalize(work, out_path, settings)
