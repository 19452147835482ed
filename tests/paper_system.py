"""Shared test helpers: the paper's system built once per process, test stores on disk."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from curvao.config import load_config
from curvao.system import System, make_system_dataset

REPO = Path(__file__).resolve().parents[1]


@lru_cache(maxsize=1)
def paper_config() -> dict:
    return load_config(REPO / "config" / "config.yaml")


@lru_cache(maxsize=1)
def paper_system() -> System:
    cfg = paper_config()
    return System.from_dataset(make_system_dataset(cfg), cfg)


def write_system_and_bank(cfg: dict, root: Path) -> System:
    """Build the system and the command-matrix bank of ``cfg`` into ``root`` (two stores)."""
    from curvao.bank import gather_bank, make_bank_entry
    from curvao.config import defocus_values
    from curvao.store import provenance, write_store

    ds = make_system_dataset(cfg)
    ds.attrs.update(provenance(cfg, "system"))
    write_store(ds, root / "system.zarr")
    system = System.from_dataset(ds, cfg)
    bank = gather_bank([make_bank_entry(system, cfg, float(d)) for d in defocus_values(cfg)])
    bank.attrs.update(provenance(cfg, "bank"))
    write_store(bank, root / "bank.zarr")
    return system
