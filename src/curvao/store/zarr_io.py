"""Zarr stores of the pipeline: writing, reading and provenance.

This is the I/O edge of curvao. Every data product is an :class:`xarray.Dataset` kept in a
Zarr (format 3) directory store with consolidated metadata. Stores carry provenance
attributes (package version, config hash, random seed, creation time) so that a reader can
tell which configuration produced them.

Writes are atomic: a store is written to a hidden temporary sibling directory and renamed
into place when complete, so a reader never sees a half-written store.

Stores are checked: :func:`write_store` records checksums of every array and attribute
(:mod:`curvao.store.integrity`) and :func:`open_store` verifies them before handing the store
out, so a missing or damaged chunk (which Zarr would read as the fill value, or fail to
decode) and an edited attribute stop the reader with a message naming the store, what
differs and how to rebuild it.

Zarr runs an asyncio event loop in a background thread; do not ``fork`` a process after
using this module (spawn subprocesses instead).
"""

from __future__ import annotations

import ctypes
import datetime as _dt
import os
import shutil
import uuid
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import xarray as xr
import zarr
import zarr.codecs
import zarr.errors

import curvao
from curvao.compute.fft import describe
from curvao.config.hashing import STAGE_SECTIONS
from curvao.store.integrity import (
    CHECKSUMS_ATTR,
    check_store,
    rebuild_hint,
    record_checksums,
)
from curvao.store.origin import source_identity

if TYPE_CHECKING:
    from curvao.config.settings import Settings

__all__ = ["PROVENANCE_KEYS", "open_store", "provenance", "write_store"]

#: Attributes every curvao store carries.
PROVENANCE_KEYS = ("curvao_version", "config_hash", "seed", "created_utc", "stage", "stage_hash")

#: The one consolidated-metadata policy of the project.
CONSOLIDATED = True

_ZARR_FORMAT = 3


def provenance(settings: Settings, stage: str = "all") -> dict:
    """Provenance attributes for a store produced from a configuration.

    Parameters
    ----------
    settings : Settings
        The configuration the product was computed from
        (:class:`curvao.config.settings.Settings`).
    stage : str
        Pipeline stage (a key of :data:`curvao.config.hashing.STAGE_SECTIONS`, or ``"all"``).

    Returns
    -------
    dict
        ``curvao_version`` (str), ``config_hash`` (str, :func:`curvao.config.hashing.config_hash`),
        ``seed`` (int, the master random seed) and ``created_utc`` (str, ISO 8601
        UTC time of the call), ``stage`` and ``stage_hash`` (hash of the configuration
        sections the stage depends on, :func:`curvao.config.hashing.stage_hash`); and
        ``fft_backend`` (str, :func:`curvao.compute.fft.describe`: results agree across back ends
        only to float32 rounding), ``git_commit``, ``package_tree`` and ``cpu_model``
        (:func:`curvao.store.origin.source_identity`), which older stores may lack; where
        the stage reads files the configuration names (a screen file, seeing files),
        ``input_files``: their paths and the SHA-256 of their content.
    """

    sections = {key.partition(".")[0] for key in STAGE_SECTIONS.get(stage, ())}
    files = {
        key: dict(entry)
        for key, entry in settings.input_files.items()
        if stage == "all" or key.partition(".")[0] in sections
    }
    return {
        **({"input_files": files} if files else {}),
        **source_identity(),
        "curvao_version": curvao.__version__,
        "config_hash": settings.config_hash,
        "seed": settings.seed,
        "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "stage": stage,
        "stage_hash": settings.stage_hash(stage),
        "fft_backend": describe(),
    }


def _compressor() -> zarr.codecs.BloscCodec:
    return zarr.codecs.BloscCodec(cname="zstd", clevel=3, shuffle="bitshuffle")


def _regular_chunks(chunks: tuple[int, ...]) -> bool:
    """True if a dask chunk tuple maps onto one Zarr chunk size (all equal, last smaller)."""
    return len(chunks) <= 1 or (len(set(chunks[:-1])) == 1 and chunks[-1] <= chunks[0])


def _json_attr(value: Any) -> Any:
    """Turn NumPy scalars and arrays in attributes into plain JSON-able Python objects."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, dict):
        return {k: _json_attr(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_attr(v) for v in value]
    return value


def _prepare(ds: xr.Dataset) -> tuple[xr.Dataset, dict[str, dict]]:
    """Copy ``ds`` with fresh encodings; return it and the encoding to write it with.

    Encodings inherited from a store the data was read from (chunks, codecs) are dropped, so
    that a dataset assembled from other stores writes cleanly. Numeric arrays are compressed
    with Blosc/zstd with bit shuffling. Dask-backed arrays with irregular chunks are rechunked
    to regular chunks (Zarr needs one chunk size per dimension).
    """
    out = ds.copy(deep=False)
    for var in out.variables.values():
        var.encoding = {}
    rechunk: dict[str, int] = {}
    for var in out.variables.values():
        if var.chunks is None:
            continue
        for dim, dim_chunks in zip(var.dims, var.chunks, strict=True):
            if not _regular_chunks(dim_chunks):
                rechunk[dim] = max(rechunk.get(dim, 0), max(dim_chunks))
    if rechunk:
        out = out.chunk(rechunk)
    out.attrs = _json_attr(dict(out.attrs))
    encoding: dict[str, dict] = {}
    for name, var in out.variables.items():
        var.attrs = _json_attr(dict(var.attrs))
        if var.dtype.kind in "biufc":
            encoding[str(name)] = {"compressors": [_compressor()]}
    return out, encoding


_AT_FDCWD = -100
_RENAME_EXCHANGE = 2


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two paths with Linux ``renameat2(RENAME_EXCHANGE)``.

    Returns False where the call is not available (other systems, old C libraries, file
    systems without support), leaving both paths untouched.
    """
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = [
        ctypes.c_int,
        ctypes.c_char_p,
        ctypes.c_int,
        ctypes.c_char_p,
        ctypes.c_uint,
    ]
    renameat2.restype = ctypes.c_int
    rc = renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    return rc == 0


def _move_into_place(tmp: Path, path: Path) -> None:
    """Rename the finished store ``tmp`` to ``path``, replacing what is there."""
    if not path.exists() and not path.is_symlink():
        os.rename(tmp, path)
        return
    if path.is_dir() and not path.is_symlink() and _exchange(tmp, path):
        shutil.rmtree(tmp)  # tmp now holds the old store
        return
    # Fallback: move the old store aside, then rename. Between the two renames a reader
    # finds no store (never a partial one).
    old = path.with_name(f".{path.name}.old-{uuid.uuid4().hex[:8]}")
    os.rename(path, old)
    try:
        os.rename(tmp, path)
    except BaseException:
        os.rename(old, path)
        raise
    if old.is_dir() and not old.is_symlink():
        shutil.rmtree(old)
    else:
        old.unlink()


def write_store(ds: xr.Dataset, path: str | os.PathLike) -> None:
    """Write a dataset to a Zarr v3 store with consolidated metadata, atomically.

    The dataset is written to a hidden temporary directory next to ``path`` and renamed into
    place once complete, replacing an existing store at ``path``. Parent directories are
    created as needed; ``path`` itself need not exist. Numeric arrays are compressed with
    Blosc (zstd, level 3, bit shuffle). The caller adds provenance to ``ds.attrs`` (see
    :func:`provenance`); this function does not alter the attributes except to turn NumPy
    scalars into plain numbers and to add the checksums (``curvao_checksums``), computed
    from the written store as a reader decodes it.

    Parameters
    ----------
    ds : xarray.Dataset
        Dataset to store (NumPy- or dask-backed). It is not modified.
    path : str or os.PathLike
        Target directory of the store, conventionally ending in ``.zarr``.
    """
    path = Path(path).absolute()
    path.parent.mkdir(parents=True, exist_ok=True)
    out, encoding = _prepare(ds)
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:8]}")
    try:
        with warnings.catch_warnings():
            # Zarr warns that consolidated metadata is not (yet) in the v3 specification;
            # curvao uses it deliberately (one metadata read per store).
            warnings.filterwarnings(
                "ignore", message="Consolidated metadata", category=zarr.errors.ZarrUserWarning
            )
            out.to_zarr(
                tmp,
                mode="w-",
                zarr_format=_ZARR_FORMAT,
                consolidated=CONSOLIDATED,
                encoding=encoding,
            )
            record_checksums(tmp)
        _move_into_place(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def open_store(path: str | os.PathLike, verify: bool = True) -> xr.Dataset:
    """Open a curvao Zarr store lazily (dask-backed) with its consolidated metadata.

    Parameters
    ----------
    path : str or os.PathLike
        Directory of the store.
    verify : bool
        Check the store against its checksums first (:func:`check_store`; reads every
        array once). Pass False only to look at a store that may be damaged.

    Returns
    -------
    xarray.Dataset
        Its attributes are the store's, less ``curvao_checksums``.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        If ``path`` is not a Zarr store with consolidated metadata, or lacks the provenance
        attributes of a curvao store.
    StoreIntegrityError
        (a ValueError) With ``verify``: if the store is damaged or records no checksums.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"curvao store not found: {path}")
    try:
        ds = xr.open_zarr(path, consolidated=CONSOLIDATED)
    except (zarr.errors.BaseZarrError, KeyError, ValueError, OSError) as err:
        raise ValueError(
            f"{path} cannot be read as a curvao store (no Zarr group with consolidated "
            f"metadata: {err}): it is damaged, or not a store. {rebuild_hint(path)}"
        ) from err
    missing = [key for key in PROVENANCE_KEYS if key not in ds.attrs]
    if missing:
        ds.close()
        raise ValueError(f"{path} is not a curvao store: missing provenance attribute(s) {missing}")
    if verify:
        try:
            check_store(path)
        except BaseException:
            ds.close()
            raise
    ds.attrs.pop(CHECKSUMS_ATTR, None)  # they describe the store, not the data read from it
    return ds
