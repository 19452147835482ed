"""Shared test helpers: the paper's system built once per process, test stores on disk."""

from __future__ import annotations

from collections.abc import Mapping
from functools import lru_cache
from pathlib import Path

from curvao.config import load_config
from curvao.config.settings import Settings, parse_settings
from curvao.system import System, make_system_dataset

REPO = Path(__file__).resolve().parents[1]


@lru_cache(maxsize=1)
def paper_config() -> dict:
    """The default configuration as a mapping (copy it before changing a key)."""
    return load_config(REPO / "config" / "config.yaml")


@lru_cache(maxsize=1)
def paper_settings() -> Settings:
    """The default configuration's settings."""
    return parse_settings(paper_config(), validate=False)


def as_settings(cfg: Mapping | Settings) -> Settings:
    """``cfg`` parsed (and validated) into settings, or the settings themselves."""
    return cfg if isinstance(cfg, Settings) else parse_settings(cfg)


@lru_cache(maxsize=1)
def paper_system() -> System:
    settings = paper_settings()
    return System.from_dataset(make_system_dataset(settings), settings)


def write_system_and_bank(cfg: Mapping | Settings, root: Path) -> System:
    """Build the system and the command-matrix bank of ``cfg`` into ``root`` (two stores)."""
    from curvao.pipeline.runner.tasks import write_system_and_bank as write

    return write(as_settings(cfg), root)


@lru_cache(maxsize=8)
def _paper_bank_entry(defocus_m: float):
    from curvao.control.bank import make_bank_entry

    return make_bank_entry(paper_system(), paper_settings(), defocus_m)


def paper_bank_entry(defocus_m: float):
    """The default configuration's bank entry at ``defocus_m`` (calibrated once per
    process; each call returns a copy)."""
    return _paper_bank_entry(float(defocus_m)).copy(deep=True)
