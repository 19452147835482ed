"""Interaction and command matrices of the curvature AO system."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def interaction_matrix(
    signal: Callable[[np.ndarray], np.ndarray],
    phase_per_volt: np.ndarray,
    poke_rad: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Interaction matrix by push-pull pokes of every actuator through the sensor.

    Parameters
    ----------
    signal : callable
        Noise-free sensor: phase on the pupil pixels, shape (..., n_pupil)
        [rad], to signal, shape (..., n_sub).
    phase_per_volt : ndarray, shape (n_act, n_pupil)
        Phase produced by one volt on each actuator [rad V^-1].
    poke_rad : float
        Peak phase of each poke [rad]; the poke voltage of actuator ``k`` is
        ``poke_rad / max|phase_per_volt[k]|``.

    Returns
    -------
    imat : ndarray, shape (n_sub, n_act)
        ``d signal / d V`` [V^-1], from ``(s(+v) - s(-v)) / (2 v)``.
    poke_volts : ndarray, shape (n_act,)
        Voltages used [V].
    """
    peak = np.abs(phase_per_volt).max(axis=1)
    if np.any(peak <= 0):
        raise ValueError("an actuator has no effect inside the pupil; it cannot be calibrated")
    volts = poke_rad / peak
    pokes = phase_per_volt * volts[:, None]
    s_plus = signal(pokes)
    s_minus = signal(-pokes)
    imat = ((s_plus - s_minus) / (2.0 * volts[:, None])).T
    return imat, volts


def command_matrix(imat: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Filtered pseudo-inverse of the interaction matrix.

    Singular values below ``threshold`` times the largest are discarded.

    Parameters
    ----------
    imat : ndarray, shape (n_sub, n_act)
        Interaction matrix [V^-1].
    threshold : float
        Relative singular-value threshold, ``0 < threshold < 1``.

    Returns
    -------
    cmat : ndarray, shape (n_act, n_sub)
        Command matrix [V].
    singular_values : ndarray, shape (min(n_sub, n_act),)
        All singular values of ``imat``, descending [V^-1].
    n_kept : int
        Number of modes kept.
    """
    u, sv, vt = np.linalg.svd(imat, full_matrices=False)
    keep = sv > threshold * sv[0]
    inv = np.zeros_like(sv)
    inv[keep] = 1.0 / sv[keep]
    cmat = (vt.T * inv) @ u.T
    return cmat, sv, int(keep.sum())


#: A kept mode whose singular value lies this many times below the next kept one is
#: reported by :func:`isolated_weak_mode` (the sensor hardly sees it).
WEAK_MODE_GAP = 10.0


def isolated_weak_mode(singular_values: np.ndarray, n_kept: int) -> str | None:
    """Describe the weakest kept mode when it stands alone far below the others.

    A curvature sensor and a bimorph mirror can leave one mode almost unsensed; kept in
    the inverse, its command gain is ``s_max / s_weak`` times that of the strongest mode,
    and it can make the loop diverge on some screens. This checks only the weakest kept
    mode: it is reported when its singular value is more than :data:`WEAK_MODE_GAP` times
    below the next kept one.

    Parameters
    ----------
    singular_values : ndarray
        Singular values, descending (:func:`command_matrix`).
    n_kept : int
        Modes kept.

    Returns
    -------
    str or None
        A sentence naming the mode, its singular value relative to the largest and a
        threshold that would filter it (``calibration.svd_threshold``); ``None`` when there
        is no such mode.
    """
    sv = np.asarray(singular_values, dtype=float)
    if n_kept < 2 or sv[0] <= 0:
        return None
    weak, next_ = sv[n_kept - 1], sv[n_kept - 2]
    if weak * WEAK_MODE_GAP >= next_:
        return None
    rel, rel_next = weak / sv[0], next_ / sv[0]
    return (
        f"mode {n_kept - 1} is kept at {rel:.2g} of the largest singular value, "
        f"{next_ / weak:.0f} times below the next ({rel_next:.2g}): the sensor hardly sees it "
        f"and its command gain is {1 / rel:.0f} times the strongest mode's; a "
        f"calibration.svd_threshold between {rel:.2g} and {rel_next:.2g} filters it"
    )
