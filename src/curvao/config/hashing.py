"""Hashes of the configuration: of the whole, and of the sections each pipeline stage
depends on (so that Snakemake reruns exactly the stages whose inputs changed).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "config_hash",
    "file_digest",
    "named_files",
]


# ---------------------------------------------------------------------------------------
# Helpers for stages that use the configuration
# ---------------------------------------------------------------------------------------


def _json_default(value: Any):
    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"config value of type {type(value).__name__} cannot be hashed")


def config_hash(cfg: Mapping) -> str:
    """Short content hash of a configuration.

    Parameters
    ----------
    cfg : mapping
        Configuration; key order does not matter.

    Returns
    -------
    str
        First 16 hex digits of the SHA-256 of the canonical JSON (sorted keys, compact
        separators). Note that ``1`` and ``1.0`` hash differently.
    """
    text = json.dumps(
        cfg, sort_keys=True, separators=(",", ":"), ensure_ascii=True, default=_json_default
    )
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


#: Configuration sections each stage's products depend on. A stage is rerun (and a
#: stored product reused) according to the hash of these sections only, so changing,
#: e.g., the sweep grid does not rebuild the influence functions.
_SYSTEM = ("seed", "telescope", "wfs", "dm", "atmosphere")
_BANK = (*_SYSTEM, "calibration", "bank")
_SWEEP = (*_BANK, "source", "loop", "sweep")
_SWEEP_REALIZATIONS = ("realizations.count", "realizations.sweep_window")
_SEC4 = (*_SWEEP, "imaging", "adaptive", *_SWEEP_REALIZATIONS)
STAGE_SECTIONS: dict[str, tuple[str, ...]] = {
    "system": _SYSTEM,
    "calibration": (*_SYSTEM, "calibration"),
    "bank": _BANK,
    # the tasks of realisation 0 (their part stores); the whole store: curvao.pipeline.sweep.store
    "sweep": _SWEEP,
    "longexposure": (*_SYSTEM, "loop", "imaging", "sweep", "realizations.longexposure"),
    "fits": (*_SWEEP, "imaging", *_SWEEP_REALIZATIONS, "realizations.longexposure"),
    "k3": (*_SWEEP, "imaging", "adaptive", *_SWEEP_REALIZATIONS, "realizations.k3"),
    "adaptive": (*_SWEEP, "imaging", "adaptive", *_SWEEP_REALIZATIONS, "realizations.adaptive"),
    "magnitude_scan": (*_SEC4, "realizations.adaptive", "magnitude_scan"),
    # the instrument's calibration summary (results/calibration.zarr): the sweep, fits and k3
    "instrument_calibration": (
        *_SWEEP,
        "imaging",
        "adaptive",
        *_SWEEP_REALIZATIONS,
        "realizations.longexposure",
        "realizations.k3",
    ),
}


#: Keys that never change a product (where to compute, defaults of other commands).
HASH_IGNORED: tuple[str, ...] = (
    "sweep.scheduler_address",
    "sweep.security",
    "sweep.split",
    "loop.gain",
)


def named_files(cfg: Mapping) -> dict[str, str]:
    """The files a configuration names, by dotted key: ``atmosphere.screen_file`` and the
    ``path`` of every recorded seeing sequence (``adaptive.scenarios.NAME.path``)."""
    found: dict[str, str] = {}
    atm = cfg.get("atmosphere")
    if isinstance(atm, Mapping) and atm.get("screen_file"):
        found["atmosphere.screen_file"] = str(atm["screen_file"])
    adaptive = cfg.get("adaptive")
    scenarios = adaptive.get("scenarios") if isinstance(adaptive, Mapping) else None
    for name, spec in (scenarios or {}).items():
        if isinstance(spec, Mapping) and spec.get("sequence") == "file" and spec.get("path"):
            found[f"adaptive.scenarios.{name}.path"] = str(spec["path"])
    return found


_DIGESTS: dict[tuple[str, int, int], str] = {}


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file's content (64 hex digits), relative paths from the current
    directory (where the jobs read them); ``"unreadable"`` if it cannot be read (the
    validation names such a file first). Kept per (path, size, modification time)."""
    full = Path(path).resolve()
    try:
        stat = full.stat()
        key = (str(full), stat.st_size, stat.st_mtime_ns)
        if key not in _DIGESTS:
            digest = hashlib.sha256()
            with full.open("rb") as handle:
                for block in iter(lambda: handle.read(1 << 20), b""):
                    digest.update(block)
            _DIGESTS[key] = digest.hexdigest()
        return _DIGESTS[key]
    except OSError:
        return "unreadable"


def stage_hash(cfg: Mapping, stage: str) -> str:
    """Hash of the configuration sections a pipeline stage depends on.

    Parameters
    ----------
    cfg : mapping
        Configuration.
    stage : str
        A key of :data:`STAGE_SECTIONS`, or ``"all"`` for the whole configuration.

    Returns
    -------
    str
        16 hex digits (see :func:`config_hash`). The files the stage's sections name
        (:func:`named_files`) enter by their content (:func:`file_digest`): another screen
        or seeing file under the same name gives another hash.
    """
    if stage == "all":
        files = named_files(cfg)
        if not files:
            return config_hash(cfg)
        return config_hash({**cfg, "files": {k: file_digest(v) for k, v in files.items()}})
    try:
        sections = STAGE_SECTIONS[stage]
    except KeyError:
        raise ValueError(
            f"unknown stage {stage!r} (known: {', '.join(STAGE_SECTIONS)}, all)"
        ) from None
    picked: dict[str, Any] = {}
    for key in sections:
        section, _, sub = key.partition(".")
        if section not in cfg:
            continue
        if not sub:
            picked[section] = cfg[section]
        elif isinstance(cfg[section], Mapping) and sub in cfg[section]:
            picked.setdefault(section, {})[sub] = cfg[section][sub]
    for dotted in HASH_IGNORED:
        section, key = dotted.split(".")
        if section in picked and isinstance(picked[section], Mapping):
            picked[section] = {k: v for k, v in picked[section].items() if k != key}
    files = {
        key: file_digest(path)
        for key, path in named_files(cfg).items()
        if key.partition(".")[0] in picked
    }
    if files:
        picked["files"] = files
    return config_hash(picked)
