"""The sweep's axes from the configuration: stepped value ranges, the defocus grid, and the
fixed-width labels that name the bank's entries.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import Any

import numpy as np

from curvao.config.messages import _not_allowed

__all__ = [
    "MAX_GRID_VALUES",
    "defocus_label",
    "defocus_values",
    "parse_defocus_label",
]

_LABEL_RE = re.compile(r"^-?\d+\.\d{3}$")

MAX_GRID_VALUES = 10_000
"""Most values a ``{start, stop, step}`` grid may have (the schema caps
``sweep.seeing_arcsec.num`` alike): far above any sweep that can run, far below a size
that would exhaust memory while the configuration is checked."""


def stepped_values(cfg: Mapping, key: str) -> np.ndarray:
    """Values ``start, start + step, ..., stop`` of a ``{start, stop, step}`` grid.

    Parameters
    ----------
    cfg : mapping
        Configuration.
    key : str
        Dotted key of the grid, e.g. ``"bank.defocus_m"``.

    Returns
    -------
    ndarray
        Stop included, rounded to 1e-9. The number of steps is
        ``round((stop - start) / step)``, so floating-point error in the ratio does not
        drop or add the last value.

    Raises
    ------
    ConfigError
        If ``start > stop``, ``stop - start`` is not a whole number of steps (to 1e-6
        of a step) or the grid would have more than :data:`MAX_GRID_VALUES` values.
    """
    grid: Any = cfg
    for part in key.split("."):
        grid = grid[part]
    start, stop, step = (float(grid[k]) for k in ("start", "stop", "step"))
    ratio = (stop - start) / step
    if not ratio < MAX_GRID_VALUES:  # also an infinite ratio
        raise _not_allowed(
            f"{key}.step",
            grid["step"],
            f"a step giving at most {MAX_GRID_VALUES} values from {key}.start to {key}.stop",
        )
    n = round(ratio)
    if n < 0:
        raise _not_allowed(f"{key}.start", grid["start"], f"<= {key}.stop = {grid['stop']!r}")
    if not math.isclose(ratio, n, rel_tol=0.0, abs_tol=1e-6):
        raise _not_allowed(
            f"{key}.stop",
            grid["stop"],
            f"{key}.start plus a whole number of {key}.step ({start!r} + n * {step!r})",
        )
    return np.round(start + np.arange(n + 1) * step, 9)


def defocus_values(cfg: Mapping) -> np.ndarray:
    """Defocus distances of the command-matrix bank [m] (see :func:`stepped_values`)."""
    return stepped_values(cfg, "bank.defocus_m")


def sweep_axes(cfg: Mapping) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Seeing [arcsec at 0.5 um], defocus [m] and gain values of the Sec. 3 sweep."""
    sw = cfg["sweep"]
    see = sw["seeing_arcsec"]
    if see["start"] > see["stop"]:
        raise _not_allowed(
            "sweep.seeing_arcsec.start",
            see["start"],
            f"<= sweep.seeing_arcsec.stop = {see['stop']!r}",
        )
    seeing = np.round(np.linspace(float(see["start"]), float(see["stop"]), int(see["num"])), 9)
    return seeing, stepped_values(cfg, "sweep.defocus_m"), stepped_values(cfg, "sweep.gain")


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
