"""The paper's system built once per test process (shared by several test modules)."""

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
