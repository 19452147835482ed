"""Zarr stores: writing and reading, provenance, checksums, schemas and summaries."""

from curvao.store.integrity import (
    CHECKSUMS_ATTR,
    StoreIntegrityError,
    Verification,
    check_store,
    quick_check,
    rebuild_hint,
    seal_store,
    verify_store,
)
from curvao.store.zarr_io import PROVENANCE_KEYS, open_store, provenance, write_store

__all__ = [
    "CHECKSUMS_ATTR",
    "PROVENANCE_KEYS",
    "StoreIntegrityError",
    "Verification",
    "check_store",
    "open_store",
    "provenance",
    "quick_check",
    "rebuild_hint",
    "seal_store",
    "verify_store",
    "write_store",
]
