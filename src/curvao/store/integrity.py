"""Checksums of curvao stores: recorded when a store is written, verified when it is read.

:func:`curvao.store.zarr_io.write_store` records, in the store attribute ``curvao_checksums``
(:data:`CHECKSUMS_ATTR`), SHA-256 digests of

* every array's decoded values, with its data type and shape (``values``);
* every array's metadata as a reader takes it: dimensions, fill value, attributes such as
  ``units`` (``metadata``);
* each attribute of the store, provenance included (``attributes``);

and the size of every file of the store but its root ``zarr.json`` (``files``).

:func:`verify_store` reads and decodes every array and compares; :func:`quick_check`
compares the attributes and the file listing only (no array is read: a deleted or
truncated chunk, an edited attribute). Zarr reads a missing chunk as the fill value (NaN)
without complaint, so without these checks a damaged store gives wrong numbers silently.
:func:`check_store` raises :class:`StoreIntegrityError` with a message naming the store,
what differs and the command that rebuilds it. :func:`seal_store` records checksums in a
store written before curvao recorded them.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zarr
import zarr.errors

__all__ = [
    "CHECKSUMS_ATTR",
    "StoreIntegrityError",
    "Verification",
    "check_store",
    "is_work_store",
    "quick_check",
    "rebuild_hint",
    "record_checksums",
    "seal_store",
    "verify_store",
]

#: Store attribute holding the checksums.
CHECKSUMS_ATTR = "curvao_checksums"

_ALGORITHM = "sha256"

#: Files a store may gain after it is written: Snakemake's timestamp of a directory output.
_FOREIGN = (".snakemake_timestamp",)

#: Findings listed in a message (the others are counted).
_SHOWN = 8


def _canonical(value: Any) -> bytes:
    """A stable byte form of a JSON-like value (sorted keys, no spaces; NaN as ``NaN``)."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=str).encode()


def _digest(value: Any) -> str:
    return hashlib.new(_ALGORITHM, _canonical(value)).hexdigest()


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
    return _digest(
        {
            "dims": list(arr.metadata.dimension_names or ()),
            "fill_value": arr.metadata.fill_value,
            "attributes": arr.attrs.asdict(),
        }
    )


def _own_metadata_digest(path: Path, name: str) -> str | None:
    """:func:`_metadata_digest` of an array from its own metadata file, which a reader that
    skips the consolidated metadata (``xarray.open_zarr(..., consolidated=False)``) sees."""
    try:
        return _metadata_digest(zarr.open_array(str(path), path=name, mode="r"))
    except (zarr.errors.BaseZarrError, KeyError, ValueError, OSError):
        return None


def _open(path: Path) -> zarr.Group:
    try:
        return zarr.open_group(str(path), mode="r", use_consolidated=True)
    except (zarr.errors.BaseZarrError, KeyError, ValueError, OSError) as err:
        raise ValueError(
            f"{path} cannot be read as a Zarr store with consolidated metadata ({err}): it "
            f"is damaged, or not a store. {rebuild_hint(path)}"
        ) from err


def _store_attrs(group: zarr.Group) -> dict:
    return {k: v for k, v in group.attrs.asdict().items() if k != CHECKSUMS_ATTR}


def _files(path: Path) -> dict[str, int]:
    """Size [bytes] of every file of a store but its root ``zarr.json``, by relative path."""
    out = {}
    for root, _, names in os.walk(path):
        for name in names:
            rel = Path(root, name).relative_to(path).as_posix()
            if rel != "zarr.json" and name not in _FOREIGN:
                out[rel] = os.stat(os.path.join(root, name)).st_size
    return dict(sorted(out.items()))


def _checksums(path: Path) -> dict:
    """The checksums of the store at ``path`` as it is now (see the module docstring)."""
    group = _open(path)
    arrays = dict(sorted(group.arrays()))
    values = {}
    for name, arr in arrays.items():
        try:
            values[name] = _values_digest(arr)
        except Exception as err:  # a chunk the codecs cannot decode
            raise ValueError(f"{path}: variable {name!r} cannot be read ({_short(err)})") from err
    return {
        "algorithm": _ALGORITHM,
        "values": values,
        "metadata": {name: _metadata_digest(arr) for name, arr in arrays.items()},
        "attributes": {k: _digest(v) for k, v in sorted(_store_attrs(group).items())},
        "files": _files(path),
    }


def record_checksums(path: str | os.PathLike) -> None:
    """Compute the checksums of a complete store and record them in its attributes.

    :func:`curvao.store.zarr_io.write_store` calls this on the store it has just written, before
    renaming it into place. Only the root ``zarr.json`` (attributes and consolidated
    metadata) is rewritten.
    """
    path = Path(path)
    sums = _checksums(path)
    with warnings.catch_warnings():
        # consolidated metadata is deliberate (curvao.store)
        warnings.filterwarnings(
            "ignore", message="Consolidated metadata", category=zarr.errors.ZarrUserWarning
        )
        group = zarr.open_group(str(path), mode="r+", use_consolidated=False)
        group.attrs[CHECKSUMS_ATTR] = sums
        zarr.consolidate_metadata(str(path), zarr_format=3)


def is_work_store(path: str | os.PathLike) -> bool:
    """True for a store in a ``work`` folder (``results/work/``): a sweep's work store,
    written task by task, which records no checksums."""
    return "work" in Path(path).absolute().parent.parts


def rebuild_hint(path: str | os.PathLike) -> str:
    """How to get the store at ``path`` back (one sentence): a store of a published run
    (a directory with a ``ledger.json`` above it) from git; any other with the pipeline."""
    full = Path(path).absolute()
    if any((parent / "ledger.json").is_file() for parent in full.parents):
        return (
            f"It is a published store: restore it from git (git checkout -- {path}); "
            "snakemake does not rebuild it."
        )
    return (
        f"Rebuild it: snakemake -j2 --force {path} (with the --configfile/--config options "
        "of the run that made it), or delete it and run snakemake again."
    )


@dataclass(frozen=True)
class Verification:
    """What :func:`verify_store` or :func:`quick_check` found.

    Attributes
    ----------
    path : str
        The store, as given.
    status : str
        ``"ok"`` (every checksum matches), ``"damaged"`` (see ``problems``) or
        ``"unchecked"`` (the store records no checksums: written by curvao before it
        recorded them, or a sweep work store, which is written task by task).
    problems : tuple of str
        One sentence per finding (empty unless ``status`` is ``"damaged"``).
    damaged : tuple of str
        Variables whose values, files or metadata differ or cannot be read.
    checked : int
        Variables checked.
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
        if self.status == "unchecked" and is_work_store(self.path):
            return (
                f"{self.path} is a work store: written task by task, it records no checksums "
                "(its done flags say which tasks are finished)"
            )
        if self.status == "unchecked":
            head = (
                f"{self.path} has no checksums: it was written before curvao recorded them, "
                "so a missing chunk or an edited attribute would go unnoticed. If you trust "
                "it as it is, `curvao seal` records them."
            )
        else:
            shown = list(self.problems[:_SHOWN])
            if len(self.problems) > _SHOWN:
                shown.append(f"... and {len(self.problems) - _SHOWN} more")
            head = f"{self.path} is damaged:\n  " + "\n  ".join(shown)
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


def _recorded(path: str | os.PathLike) -> tuple[Path, zarr.Group, dict | None]:
    where = Path(path)
    if not where.exists():
        raise FileNotFoundError(f"curvao store not found: {path}")
    group = _open(where)
    recorded = group.attrs.asdict().get(CHECKSUMS_ATTR)
    if not isinstance(recorded, dict) or recorded.get("algorithm") != _ALGORITHM:
        recorded = None
    return where, group, recorded


def _attribute_problems(group: zarr.Group, recorded: dict) -> list[str]:
    want, have = recorded.get("attributes", {}), _store_attrs(group)
    problems = []
    for key in sorted(set(want) | set(have)):
        if key not in have:
            problems.append(f"attribute {key!r} was removed after the store was written")
        elif key not in want:
            problems.append(f"attribute {key!r} was added after the store was written")
        elif _digest(have[key]) != want[key]:
            now = _canonical(have[key]).decode()
            now = now if len(now) <= 60 else now[:57] + "..."
            problems.append(
                f"attribute {key!r} differs from the value recorded when the store was "
                f"written (now {now})"
            )
    return problems


def _file_problems(where: Path, recorded: dict) -> tuple[list[str], list[str]]:
    """Files missing, changed in size or added since the store was written: (problems,
    variables they belong to)."""
    problems, names = [], []
    if "files" not in recorded:
        return problems, names
    want, have = recorded["files"], _files(where)
    for rel in sorted(set(want) | set(have)):
        name, _, rest = rel.partition("/")
        if rel not in have:
            problems.append(f"variable {name!r}: file {rest} is missing")
        elif rel not in want:
            problems.append(f"variable {name!r}: file {rest} was added after the store was written")
        elif have[rel] != want[rel]:
            problems.append(
                f"variable {name!r}: file {rest} has {have[rel]} bytes, {want[rel]} when written"
            )
        else:
            continue
        names.append(name)
    return problems, names


def _verification(path, problems: list[str], damaged: list[str], checked: int) -> Verification:
    status = "damaged" if problems else "ok"
    return Verification(str(path), status, tuple(problems), tuple(dict.fromkeys(damaged)), checked)


def quick_check(path: str | os.PathLike) -> Verification:
    """Compare a store's attributes and file listing with its checksums, reading no array.

    Finds edited, added or removed attributes and missing, truncated or added files (a
    deleted chunk, a partial copy) in the time of a directory listing; a chunk changed in
    place at the same size needs :func:`verify_store`.

    Raises
    ------
    FileNotFoundError, ValueError
        As :func:`verify_store`.
    """
    where, group, recorded = _recorded(path)
    if recorded is None:
        return Verification(str(path), "unchecked")
    files, names = _file_problems(where, recorded)
    problems = _attribute_problems(group, recorded) + files
    return _verification(path, problems, names, len(recorded.get("values", {})))


def verify_store(path: str | os.PathLike) -> Verification:
    """Check a store against the checksums recorded when it was written.

    Every array is read in full and decoded: about the cost of loading the store (0.4-0.7 s
    for the paper's system store, 80 x 237 x 237 float32 influence functions, on a busy
    2-core machine; docs/integrity.md).

    Parameters
    ----------
    path : str or os.PathLike
        A store written by :func:`curvao.store.zarr_io.write_store`.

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
    where, group, recorded = _recorded(path)
    if recorded is None:
        return Verification(str(path), "unchecked")
    problems = _attribute_problems(group, recorded)
    files, damaged = _file_problems(where, recorded)
    problems += files
    # A variable with a missing or truncated file is not decoded: Blosc reads a chunk up to
    # the length its header records, past the end of a truncated one, so what it returns
    # (an error, or values from whatever memory follows) means nothing.
    unreadable = set(damaged)
    arrays = dict(group.arrays())
    want_values, want_meta = recorded.get("values", {}), recorded.get("metadata", {})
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
        if name in unreadable:
            continue
        try:
            values = _values_digest(arr)
        except Exception as err:  # a chunk the codecs cannot decode (truncated, overwritten)
            problems.append(f"variable {name!r}: a chunk cannot be decoded ({_short(err)})")
            damaged.append(name)
            continue
        if values != want_values[name] and name not in damaged:
            problems.append(
                f"variable {name!r}: its values differ from the checksum recorded when the "
                "store was written (a chunk was changed)"
            )
            damaged.append(name)
    return _verification(path, problems, damaged, len(want_values))


#: Stores this process found intact, with the file listing they had then.
_VERIFIED: dict[Path, tuple[tuple | None, Verification]] = {}


def _fingerprint(path: Path) -> tuple:
    """Name, size, modification time and inode of every file of a store."""
    out = []
    for root, _, files in os.walk(path):
        for name in files:
            st = os.stat(os.path.join(root, name))
            rel = os.path.relpath(os.path.join(root, name), path)
            out.append((rel, st.st_size, st.st_mtime_ns, st.st_ino))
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


def seal_store(path: str | os.PathLike) -> Verification:
    """Record checksums in a store written before curvao recorded them.

    This vouches for the store as it is now: every array must decode, but a chunk lost
    before sealing reads as the fill value and is sealed as such, so seal only stores you
    trust. The modification times of the store and of its root ``zarr.json`` are kept, so
    Snakemake does not take it for a new store and rerun what depends on it.

    Returns
    -------
    Verification
        Of the sealed store.

    Raises
    ------
    ValueError
        If the store already records checksums (a damaged store must be rebuilt) or an
        array cannot be decoded.
    """
    where, _, recorded = _recorded(path)
    if is_work_store(where):
        raise ValueError(f"{path} is a work store, written task by task: it is not sealed")
    if recorded is not None:
        raise ValueError(
            f"{path} already records checksums (`curvao show --verify {path}` checks them); "
            "a damaged store must be rebuilt, not sealed"
        )
    root = where / "zarr.json"
    times = [(p, os.stat(p)) for p in (root, where)]
    record_checksums(where)
    for p, st in times:
        os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns))
    return verify_store(path)
