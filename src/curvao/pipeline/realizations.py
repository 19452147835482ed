"""Independent realisations: their seeds, their screens and the sweep's defocus windows.

A result that depends on the phase screen (the Strehl of a loop, theta50 of a long
exposure, k3) is a random variable: between two Kolmogorov screens of the same seeing the
same loop moves by ~0.08 in Strehl. curvao therefore repeats each stage over ``R``
independent *realisations* and stores them along a ``realization`` dimension.

Realisation ``r`` has its own phase screens and photon-noise streams, all derived from the
master ``seed``: the random-number key of a stream is its key for realisation 0 followed
by ``r`` where ``r > 0`` (:func:`stream_key`). Realisation 0 therefore keeps the numbers of
a single-realisation run, bit for bit. The keys of realisation 0, after the master seed:

=============================  ==========================================================
stream                         key
=============================  ==========================================================
Sec. 3 phase screen            ``[seed, 0]`` (:func:`curvao.system.sec3_screen`)
Sec. 4 phase screen            ``[seed, 1]`` (:func:`curvao.pipeline.section4.adaptive_screen`)
random seeing sequences        ``[seed, 2, seed_offset]``
scenario-run photon noise      ``[seed, 3, crc32(run name), crc32(mode)]`` (:func:`scenario_seed`)
k3-loop photon noise           ``[seed, 4, seeing, defocus, gain]`` (:func:`k3_loop_seed`)
sweep-loop photon noise        ``[seed, seeing, defocus, gain]`` (:func:`loop_seed`)
=============================  ==========================================================

Seeing [arcsec], defocus [m] and gain enter as integers, ``round(1000 x value)``.

The Sec. 3 sweep runs its full (seeing, defocus, gain) grid for realisation 0 only; every
other realisation runs, per seeing, only the defocus values within ``sweep_window`` grid
steps of realisation 0's best defocus, widened one step at a time while its own best
defocus lies on the window's edge (:func:`needed_defocus`). The optimum (l0, g0) of each
realisation is thus found on its own screen; the curves of Fig. 2 away from the optimum
come from realisation 0.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from curvao.config.settings import Settings

__all__ = [
    "best_index",
    "count",
    "k3_loop_seed",
    "loop_seed",
    "needed_defocus",
    "scenario_seed",
    "stream_key",
    "stream_seed",
    "sweep_window",
]


def count(settings: Settings, stage: str = "sweep") -> int:
    """Number of realisations of a stage.

    Parameters
    ----------
    settings : Settings
        The configuration (section ``realizations``).
    stage : {"sweep", "longexposure", "k3", "adaptive"}
        ``sweep`` (also the fits) reads ``realizations.count``; the others their own key
        (the long exposure holds at least the sweep's realisations, see the schema).
    """
    return settings.realizations.of(stage)


def sweep_window(settings: Settings) -> int:
    """Half-width of the sweep's defocus window for realisations > 0 [grid steps]."""
    return settings.realizations.sweep_window


def stream_key(key: Sequence[int], realization: int) -> list[int]:
    """Random-number key of a stream in realisation ``realization``.

    ``key`` is the stream's key in realisation 0 (e.g. ``[seed, 0]`` for the Sec. 3
    screen); realisation ``r > 0`` appends ``r``, so realisation 0 keeps its numbers.
    """
    r = int(realization)
    if r < 0:
        raise ValueError(f"realisation must be >= 0, got {r}")
    return [int(k) for k in key] + ([r] if r > 0 else [])


def stream_seed(key: Sequence[int], realization: int) -> np.random.SeedSequence:
    """:class:`numpy.random.SeedSequence` of :func:`stream_key`."""
    return np.random.SeedSequence(stream_key(key, realization))


def _milli(*values: float) -> list[int]:
    return [round(float(v) * 1000) for v in values]


def loop_seed(
    seed: int, seeing: float, defocus: float, gain: float, realization: int = 0
) -> np.random.SeedSequence:
    """Photon-noise seed of one sweep loop (seeing [arcsec], defocus [m], gain)."""
    return stream_seed([int(seed), *_milli(seeing, defocus, gain)], realization)


def k3_loop_seed(
    seed: int, seeing: float, defocus: float, gain: float, realization: int = 0
) -> np.random.SeedSequence:
    """Photon-noise seed of one k3 loop (seeing [arcsec], defocus [m], gain)."""
    return stream_seed([int(seed), 4, *_milli(seeing, defocus, gain)], realization)


def scenario_seed(seed: int, name: str, mode: str, realization: int = 0) -> np.random.SeedSequence:
    """Photon-noise seed of one Sec. 4 scenario run (run name, mode)."""
    key = [int(seed), 3, zlib.crc32(name.encode()), zlib.crc32(mode.encode())]
    return stream_seed(key, realization)


def best_index(strehl: np.ndarray) -> int | None:
    """Defocus index of the highest finite Strehl of one seeing's (defocus, gain) array.

    Ties go to the smallest defocus, then the smallest gain (as
    :func:`curvao.pipeline.sweep_optimum.optimum`).
    None if no value is finite.
    """
    values = np.asarray(strehl, dtype=float)
    finite = np.isfinite(values)
    if not finite.any():
        return None
    flat = int(np.argmax(np.where(finite, values, -np.inf)))
    return flat // values.shape[1]


def needed_defocus(
    reference_best: int, n_defocus: int, half_width: int, done: np.ndarray, strehl: np.ndarray
) -> np.ndarray:
    """Defocus indices a realisation > 0 needs at one seeing, given what it has run.

    The window starts at ``reference_best +- half_width`` (clipped to the grid). While the
    realisation's best defocus among the finished indices of the window lies on an edge
    of the window that is not the grid's edge, the window grows by one index on that
    side. The loop stops at the first window with an unfinished index (those are the
    tasks to run next); the result only depends on stored values, so a resumed run
    needs exactly the indices an uninterrupted one does.

    Parameters
    ----------
    reference_best : int
        Realisation 0's best defocus index at this seeing.
    n_defocus : int
        Defocus values of the sweep grid.
    half_width : int
        ``realizations.sweep_window``.
    done : ndarray of bool, shape (n_defocus,)
        Tasks of this realisation and seeing already run.
    strehl : ndarray, shape (n_defocus, n_gain)
        Their Strehl (anything where not done).

    Returns
    -------
    ndarray of int
        The window's indices, ascending. The realisation's row is complete when all are
        done.
    """
    lo = max(0, int(reference_best) - int(half_width))
    hi = min(n_defocus - 1, int(reference_best) + int(half_width))
    done = np.asarray(done, dtype=bool)
    while True:
        window = np.arange(lo, hi + 1)
        if not done[window].all():
            return window
        masked = np.full_like(np.asarray(strehl, dtype=float), np.nan)
        masked[window] = np.asarray(strehl, dtype=float)[window]
        best = best_index(masked)
        if best is None:
            return window
        grown = False
        if best == lo and lo > 0:
            lo -= 1
            grown = True
        if best == hi and hi < n_defocus - 1:
            hi += 1
            grown = True
        if not grown:
            return window
