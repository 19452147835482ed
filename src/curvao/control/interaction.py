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


def command_matrix(imat: np.ndarray, max_condition: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Pseudo-inverse of the interaction matrix with a condition-number cap.

    The singular modes whose singular value lies within ``max_condition`` of the largest
    are inverted; the others are left out, as YAO's ``mat.condition`` does. The inverse
    then has condition number at most ``max_condition``, and no kept mode gets a command
    gain more than ``max_condition`` times the strongest mode's.

    Parameters
    ----------
    imat : ndarray, shape (n_sub, n_act)
        Interaction matrix [V^-1].
    max_condition : float
        Largest ratio ``s_max / s`` of a kept singular value ``s``, ``> 1``.

    Returns
    -------
    cmat : ndarray, shape (n_act, n_sub)
        Command matrix [V].
    singular_values : ndarray, shape (min(n_sub, n_act),)
        All singular values of ``imat``, descending [V^-1].
    n_kept : int
        Number of modes kept.
    """
    if not max_condition > 1:
        raise ValueError(f"max_condition must be > 1, not {max_condition}")
    u, sv, vt = np.linalg.svd(imat, full_matrices=False)
    keep = sv * max_condition >= sv[0]
    inv = np.zeros_like(sv)
    inv[keep] = 1.0 / sv[keep]
    cmat = (vt.T * inv) @ u.T
    return cmat, sv, int(keep.sum())
