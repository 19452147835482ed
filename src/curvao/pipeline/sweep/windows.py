"""The sweep's defocus windows: which defocus values a realisation > 0 runs.

The Sec. 3 sweep runs its full (seeing, defocus, gain) grid for realisation 0 only; every
other realisation runs, per seeing, only the defocus values within ``sweep_window`` grid
steps of realisation 0's best defocus, widened one step at a time while its own best
defocus lies on the window's edge (:func:`needed_defocus`). The optimum (l0, g0) of each
realisation is thus found on its own screen; the curves of Fig. 2 away from the optimum
come from realisation 0.

Realisations and their random streams: :mod:`curvao.seeds`.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "best_index",
    "needed_defocus",
]


def best_index(strehl: np.ndarray) -> int | None:
    """Defocus index of the highest finite Strehl of one seeing's (defocus, gain) array.

    Ties go to the smallest defocus, then the smallest gain (as
    :func:`curvao.pipeline.sweep.optimum.optimum`).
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
