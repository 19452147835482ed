"""Zarr stores of the pipeline: writing, reading and provenance.

This is the I/O edge of curvao. Every data product is an :class:`xarray.Dataset` kept in a
Zarr (format 3) directory store with consolidated metadata. Stores carry provenance
attributes (package version, config hash, random seed, creation time) so that a reader can
tell which configuration produced them.

Writes are atomic: a store is written to a hidden temporary sibling directory and renamed
into place when complete, so a reader never sees a half-written store.

Stores are checked: :func:`write_store` records, in the attribute ``curvao_checksums``, a
SHA-256 digest of every array's decoded values (with its data type and shape), of every
array's metadata (dimensions, fill value, attributes) and of each attribute of the store.
:func:`open_store` verifies them before handing the store out, so a missing or damaged
chunk (which Zarr would read as the fill value, or fail to decode) and an edited attribute
stop the reader with a message naming the store, what differs and how to rebuild it
(:func:`verify_store` gives the findings without raising).

Zarr runs an asyncio event loop in a background thread; do not ``fork`` a process after
using this module (spawn subprocesses instead).
"""

from __future__ import annotations

import ctypes
import datetime as _dt
import hashlib
import json
import os
import shutil
import uuid
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
import zarr
import zarr.codecs
import zarr.errors

import curvao
from curvao.config import config_hash, stage_hash

__all__ = [
    "CHECKSUMS_ATTR",
    "PROVENANCE_KEYS",
    "StoreIntegrityError",
    "Verification",
    "check_store",
    "open_store",
    "provenance",
    "rebuild_hint",
    "verify_store",
    "write_store",
]

#: Attributes every curvao store carries.
PROVENANCE_KEYS = ("curvao_version", "config_hash", "seed", "created_utc", "stage", "stage_hash")

#: The one consolidated-metadata policy of the project.
CONSOLIDATED = True

_ZARR_FORMAT = 3

#: Store attribute holding the checksums written by :func:`write_store`.
CHECKSUMS_ATTR = "curvao_checksums"

_ALGORITHM = "sha256"


def provenance(cfg: dict, stage: str = "all") -> dict:
    """Provenance attributes for a store produced from a configuration.

    Parameters
    ----------
    cfg : dict
        The (merged) configuration the product was computed from.
    stage : str
        Pipeline stage (a key of :data:`curvao.config.STAGE_SECTIONS`, or ``"all"``).

    Returns
    -------
    dict
        ``curvao_version`` (str), ``config_hash`` (str, :func:`curvao.config.config_hash`),
        ``seed`` (int, the master random seed of ``cfg``) and ``created_utc`` (str, ISO 8601
        UTC time of the call), ``stage`` and ``stage_hash`` (hash of the configuration
        sections the stage depends on, :func:`curvao.config.stage_hash`); and
        ``fft_backend`` (str, :func:`curvao.fft.describe`: results agree across back ends
        only to float32 rounding), which older stores may lack.
    """
    from .fft import describe

    return {
        "curvao_version": curvao.__version__,
        "config_hash": config_hash(cfg),
        "seed": int(cfg["seed"]),
        "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "stage": stage,
        "stage_hash": stage_hash(cfg, stage),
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
            _seal(tmp)
        _move_into_place(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


# ---------------------------------------------------------------------------
# checksums


def _canonical(value: Any) -> bytes:
    """A stable byte form of a JSON-like value (sorted keys, no spaces; NaN as ``NaN``)."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=str).encode()


def _digest(*parts: bytes) -> str:
    h = hashlib.new(_ALGORITHM)
    for part in parts:
        h.update(part)
    return h.hexdigest()


def _values_digest(arr: zarr.Array) -> str:
    """Digest of an array's decoded values, data type and shape, read chunk row by row.

    Raises whatever the codecs raise for a chunk that cannot be decoded.
    """
    h = hashlib.new(_ALGORITHM)
    h.update(_canonical([str(arr.dtype), list(arr.shape)]))
    if arr.ndim == 0 or arr.shape[0] == 0:
        blocks = [np.asarray(arr[...])]
    else:
        step = max(int(arr.chunks[0]), 1)
        blocks = (np.asarray(arr[i : i + step]) for i in range(0, arr.shape[0], step))
    for block in blocks:
        if block.dtype.kind in "OT":  # variable-length strings
            h.update(_canonical([str(v) for v in block.ravel()]))
        else:
            h.update(np.ascontiguousarray(block).tobytes())
    return h.hexdigest()


def _metadata_digest(arr: zarr.Array) -> str:
    """Digest of what a reader takes from an array's metadata besides its values."""
    meta = {
        "dims": list(arr.metadata.dimension_names or ()),
        "fill_value": arr.metadata.fill_value,
        "attributes": arr.attrs.asdict(),
    }
    return _digest(_canonical(meta))


def _own_metadata_digest(path: Path, name: str) -> str | None:
    """:func:`_metadata_digest` of an array from its own metadata file, which a reader that
    skips the consolidated metadata (``xarray.open_zarr(..., consolidated=False)``) sees."""
    try:
        return _metadata_digest(zarr.open_array(str(path), path=name, mode="r"))
    except (zarr.errors.BaseZarrError, KeyError, ValueError, OSError):
        return None


def _open_consolidated(path: Path) -> zarr.Group:
    return zarr.open_group(str(path), mode="r", use_consolidated=True)


def _store_attrs(group: zarr.Group) -> dict:
    return {k: v for k, v in group.attrs.asdict().items() if k != CHECKSUMS_ATTR}


def _checksums(path: Path) -> dict:
    """The checksums of the store at ``path``, as :func:`write_store` records them."""
    group = _open_consolidated(path)
    arrays = dict(group.arrays())
    return {
        "algorithm": _ALGORITHM,
        "values": {name: _values_digest(a) for name, a in sorted(arrays.items())},
        "metadata": {name: _metadata_digest(a) for name, a in sorted(arrays.items())},
        "attributes": {k: _digest(_canonical(v)) for k, v in sorted(_store_attrs(group).items())},
    }


def _seal(path: Path) -> None:
    """Compute the checksums of the (complete, not yet renamed) store and record them."""
    sums = _checksums(path)
    with warnings.catch_warnings():
        warnings.filterwarnings(
            "ignore", message="Consolidated metadata", category=zarr.errors.ZarrUserWarning
        )
        group = zarr.open_group(str(path), mode="r+", use_consolidated=False)
        group.attrs[CHECKSUMS_ATTR] = sums
        zarr.consolidate_metadata(str(path), zarr_format=_ZARR_FORMAT)


def rebuild_hint(path: str | os.PathLike) -> str:
    """How to rebuild the store at ``path`` with the pipeline (one sentence)."""
    return (
        f"Rebuild it: snakemake -j2 --force {path} (with the --configfile/--config options "
        "of the run that made it), or delete it and run snakemake again."
    )


@dataclass(frozen=True)
class Verification:
    """What :func:`verify_store` found.

    Attributes
    ----------
    path : str
        The store, as given.
    status : str
        ``"ok"`` (every checksum matches), ``"damaged"`` (see ``problems``) or
        ``"unchecked"`` (the store records no checksums: written by curvao before it
        recorded them, or a sweep work store, which is written task by task).
    problems : tuple of str
        One sentence per finding (empty when ``status`` is ``"ok"``).
    damaged : tuple of str
        Variables whose values or metadata differ, or cannot be read.
    checked : int
        Variables whose values were checked.
    """

    path: str
    status: str
    problems: tuple[str, ...] = ()
    damaged: tuple[str, ...] = ()
    checked: int = 0

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def message(self) -> str:
        """A message for the user: the findings and how to rebuild the store."""
        if self.ok:
            return f"{self.path}: checksums of {self.checked} arrays and the attributes match"
        if self.status == "unchecked":
            head = (
                f"{self.path} has no checksums: it was written before curvao recorded them "
                "(or is a sweep work store), so a missing chunk or an edited attribute would "
                "go unnoticed."
            )
        else:
            head = f"{self.path} is damaged:\n  " + "\n  ".join(self.problems)
        return f"{head}\n{rebuild_hint(self.path)}"


class StoreIntegrityError(ValueError):
    """A store whose checksums do not match (or that has none) was opened for computation.

    Attributes
    ----------
    verification : Verification
    """

    def __init__(self, verification: Verification):
        super().__init__(verification.message())
        self.verification = verification


def _short(err: BaseException) -> str:
    text = str(err).strip().splitlines()[0] if str(err).strip() else ""
    text = text if len(text) <= 120 else text[:117] + "..."
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def verify_store(path: str | os.PathLike) -> Verification:
    """Check a store against the checksums recorded when it was written.

    Every array is read in full and decoded: about the cost of reading the store once
    (0.5-0.7 s for the paper's system store, 80 x 237 x 237 float32 influence functions,
    on a busy 2-core machine, where xarray takes 1.3-1.6 s to load it).

    Parameters
    ----------
    path : str or os.PathLike
        A store written by :func:`write_store`.

    Returns
    -------
    Verification

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        If ``path`` is not a Zarr group with consolidated metadata.
    """
    where = Path(path)
    if not where.exists():
        raise FileNotFoundError(f"curvao store not found: {path}")
    try:
        group = _open_consolidated(where)
    except (zarr.errors.BaseZarrError, KeyError, ValueError, OSError) as err:
        raise ValueError(f"{path} is not a Zarr store with consolidated metadata: {err}") from err
    recorded = group.attrs.asdict().get(CHECKSUMS_ATTR)
    if not isinstance(recorded, dict) or recorded.get("algorithm") != _ALGORITHM:
        return Verification(str(path), "unchecked")
    problems: list[str] = []
    damaged: list[str] = []
    want_attrs = recorded.get("attributes", {})
    have_attrs = _store_attrs(group)
    for key in sorted(set(want_attrs) | set(have_attrs)):
        if key not in have_attrs:
            problems.append(f"attribute {key!r} was removed after the store was written")
        elif key not in want_attrs:
            problems.append(f"attribute {key!r} was added after the store was written")
        elif _digest(_canonical(have_attrs[key])) != want_attrs[key]:
            problems.append(
                f"attribute {key!r} differs from the value recorded when the store was written "
                f"(now {_canonical(have_attrs[key]).decode()[:60]})"
            )
    arrays = dict(group.arrays())
    want_values = recorded.get("values", {})
    want_meta = recorded.get("metadata", {})
    for name in sorted(set(want_values) | set(arrays)):
        if name not in arrays:
            problems.append(f"variable {name!r} is missing")
            damaged.append(name)
            continue
        if name not in want_values:
            problems.append(f"variable {name!r} was added after the store was written")
            damaged.append(name)
            continue
        arr = arrays[name]
        if {_metadata_digest(arr), _own_metadata_digest(where, name)} != {want_meta.get(name)}:
            problems.append(
                f"variable {name!r}: its metadata (dimensions, fill value or attributes such "
                "as units) differ from those recorded when the store was written"
            )
            damaged.append(name)
        try:
            values = _values_digest(arr)
        except Exception as err:  # a chunk the codecs cannot decode (truncated, overwritten)
            problems.append(f"variable {name!r}: a chunk cannot be decoded ({_short(err)})")
            damaged.append(name)
            continue
        if values != want_values[name]:
            problems.append(
                f"variable {name!r}: its values differ from the checksum recorded when the "
                "store was written (a chunk is missing or was changed)"
            )
            if name not in damaged:
                damaged.append(name)
    status = "damaged" if problems else "ok"
    return Verification(str(path), status, tuple(problems), tuple(damaged), len(want_values))


#: Stores this process found intact, with the file listing they had then.
_VERIFIED: dict[Path, tuple[tuple | None, Verification]] = {}


def _fingerprint(path: Path) -> tuple:
    """Name, size, modification time and inode of every file of a store."""
    out = []
    for root, _, files in os.walk(path):
        for name in files:
            st = os.stat(os.path.join(root, name))
            out.append((os.path.relpath(os.path.join(root, name), path), st.st_size,
                        st.st_mtime_ns, st.st_ino))  # fmt: skip
    return tuple(sorted(out))


def check_store(path: str | os.PathLike) -> Verification:
    """:func:`verify_store`, raising unless every checksum matches.

    A store this process has already found intact is not read again while none of its
    files has changed (name, size, modification time), so a rule script that checks its
    inputs and then opens them pays for one check.

    Raises
    ------
    StoreIntegrityError
        If the store is damaged or records no checksums (the message names the store, what
        differs and the command that rebuilds it).
    """
    key = Path(path).absolute()
    files = _fingerprint(key) if key.is_dir() else None
    if key in _VERIFIED and _VERIFIED[key][0] == files:
        return _VERIFIED[key][1]
    found = verify_store(path)
    if not found.ok:
        _VERIFIED.pop(key, None)
        raise StoreIntegrityError(found)
    _VERIFIED[key] = (files, found)
    return found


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
            f"{path} is not a curvao store (no Zarr group with consolidated metadata): {err}"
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
