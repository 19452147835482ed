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
    from curvao.control.bank import write_system_and_bank as write

    return write(cfg, root)
