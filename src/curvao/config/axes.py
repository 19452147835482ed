"""The sweep's axes from a configuration mapping (expanded as the model expands them), and
the fixed-width labels that name the bank's entries.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any

import numpy as np

from curvao.config.sections.base import MAX_GRID_VALUES, Section
from curvao.config.sections.base import stepped_values as range_values
from curvao.config.sections.loop import BankSettings
from curvao.config.sections.sweep import SweepSettings

__all__ = [
    "MAX_GRID_VALUES",
    "defocus_label",
    "defocus_values",
    "parse_defocus_label",
]

_LABEL_RE = re.compile(r"^-?\d+\.\d{3}$")


def _expanded(model: type[Section], key: str, value: Any) -> np.ndarray:
    """A range of a configuration mapping expanded by the field of its section's model
    (:class:`curvao.config.sections.base.SteppedRange`, ``CountedRange``)."""
    marker = next(m for m in model.model_fields[key].metadata if hasattr(m, "expand"))
    return np.asarray(marker.expand(value, f"{model.key}.{key}"), dtype=float)


def stepped_values(cfg: Mapping, key: str) -> np.ndarray:
    """Values of the ``{start, stop, step}`` range at the dotted ``key`` of a
    configuration mapping (:func:`curvao.config.sections.base.stepped_values`)."""
    grid: Any = cfg
    for part in key.split("."):
        grid = grid[part]
    return range_values(grid, key)


def defocus_values(cfg: Mapping) -> np.ndarray:
    """Defocus distances of the command-matrix bank [m] of a configuration mapping."""
    return _expanded(BankSettings, "defocus_m", cfg["bank"]["defocus_m"])


def sweep_axes(cfg: Mapping) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Seeing [arcsec at 0.5 um], defocus [m] and gain values of the Sec. 3 sweep of a
    configuration mapping."""
    sweep = cfg["sweep"]
    return tuple(
        _expanded(SweepSettings, key, sweep[key]) for key in ("seeing_arcsec", "defocus_m", "gain")
    )


def defocus_label(defocus_m: float) -> str:
    """Stable text label of a defocus distance for file and group names.

    Parameters
    ----------
    defocus_m : float
        Defocus distance [m].

    Returns
    -------
    str
        The distance in metres with three decimals, e.g. ``"0.600"``.
    """
    return f"{float(defocus_m):.3f}"


def parse_defocus_label(label: str) -> float:
    """Inverse of :func:`defocus_label`: the defocus distance [m] of a label like ``"0.600"``."""
    if not isinstance(label, str) or not _LABEL_RE.fullmatch(label):
        raise ValueError(f"not a defocus label (metres with three decimals): {label!r}")
    return round(float(label), 3)
