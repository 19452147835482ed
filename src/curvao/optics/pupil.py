"""Pupil grid, annular pupil and the ring sub-apertures of the curvature sensor.

Grid convention (used by every module): on an ``n x n`` array with pixel size
``dx`` the optical axis sits on the centre of pixel ``n // 2`` in both axes, so
pixel ``i`` has coordinate ``(i - n // 2) * dx``. Grids of different sizes are
therefore concentric with an integer offset, ``n1 // 2 - n2 // 2``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def grid_coordinates(n: int, dx: float) -> tuple[np.ndarray, np.ndarray]:
    """Coordinates (y, x) [m] of an ``n x n`` grid with pixel size ``dx`` [m]."""
    c = (np.arange(n) - n // 2) * dx
    return np.meshgrid(c, c, indexing="ij")


def polar_coordinates(n: int, dx: float) -> tuple[np.ndarray, np.ndarray]:
    """Radius [m] and azimuth [rad, in (-pi, pi]] of every pixel of an ``n x n`` grid."""
    y, x = grid_coordinates(n, dx)
    return np.hypot(x, y), np.arctan2(y, x)


def make_annular_pupil(n: int, dx: float, diameter: float, obstruction: float) -> np.ndarray:
    """Annular pupil mask (pixel centres inside ``obstruction/2 <= r <= diameter/2``).

    Parameters
    ----------
    n : int
        Grid size [pixels].
    dx : float
        Pixel size [m].
    diameter, obstruction : float
        Outer and central-obstruction diameters [m].

    Returns
    -------
    ndarray of bool, shape (n, n)
    """
    r, _ = polar_coordinates(n, dx)
    return (r <= diameter / 2) & (r >= obstruction / 2)


def ring_radii(rings: Sequence[int], r_inner: float, r_outer: float) -> np.ndarray:
    """Boundaries of concentric rings giving every sub-aperture the same area.

    A ring holding ``n_k`` of the ``N = sum(rings)`` sub-apertures covers the
    fraction ``n_k / N`` of the annulus area, so the boundary radii obey
    ``r_k^2 = r_inner^2 + (r_outer^2 - r_inner^2) * sum_{j<k} n_j / N``.

    Returns
    -------
    ndarray, shape (len(rings) + 1,)
        Radii [m] from ``r_inner`` to ``r_outer``.
    """
    counts = np.asarray(rings, dtype=float)
    frac = np.concatenate([[0.0], np.cumsum(counts) / counts.sum()])
    return np.sqrt(r_inner**2 + (r_outer**2 - r_inner**2) * frac)


def near_square_rings(n_subapertures: int, r_inner: float, r_outer: float) -> list[int]:
    """Sub-apertures per ring for a layout of ``n_subapertures`` equal areas that are as
    close to square as rings allow.

    A ring of width ``w`` cut into ``n_k`` equal sectors of area ``A`` has sectors of
    radial size ``w`` and arc length ``A / w``; they are square when ``w = sqrt(A)``.
    So the rings all have about the width ``sqrt(A)``, with
    ``A = pi (r_outer^2 - r_inner^2) / n_subapertures``; their number is
    ``round((r_outer - r_inner) / sqrt(A))`` (at least 1), and each ring holds a share of
    the sub-apertures proportional to its mid radius (largest remainders rounded up, so
    the counts add up). For the paper's 80 sub-apertures on 7.9 m with a 1 m obstruction
    this gives its rings, 8, 16, 24 and 32.

    Parameters
    ----------
    n_subapertures : int
        Number of sub-apertures N (>= 1).
    r_inner, r_outer : float
        Radii of the central obstruction and of the pupil [m].

    Returns
    -------
    list of int
        Counts per ring, centre outwards, each >= 1, summing to ``n_subapertures``.
    """
    n = int(n_subapertures)
    if n < 1 or not 0 <= r_inner < r_outer:
        raise ValueError(
            f"need n_subapertures >= 1 and 0 <= r_inner < r_outer, got {n}, {r_inner}, {r_outer}"
        )
    side = np.sqrt(np.pi * (r_outer**2 - r_inner**2) / n)
    n_rings = int(min(n, max(1, round((r_outer - r_inner) / side))))
    width = (r_outer - r_inner) / n_rings
    mid = r_inner + width * (np.arange(n_rings) + 0.5)
    share = n * mid / mid.sum()
    counts = np.maximum(np.floor(share).astype(int), 1)
    while counts.sum() < n:  # largest remainders first
        counts[np.argmax(share - counts)] += 1
    while counts.sum() > n:  # only where a ring was raised to 1: take from the largest
        counts[np.argmax(counts - share)] -= 1
    return [int(c) for c in counts]


def smallest_subaperture(rings: Sequence[int], r_inner: float, r_outer: float) -> float:
    """Smallest dimension of the sub-apertures [m]: over the rings, the radial width and,
    for a ring cut into several sectors, the arc length at its mid radius.

    A ring of one sub-aperture (an annulus) has its width only.
    """
    radii = ring_radii(rings, r_inner, r_outer)
    sizes = []
    for k, count in enumerate(rings):
        width = radii[k + 1] - radii[k]
        sizes.append(width)
        if count > 1:
            sizes.append(np.pi * (radii[k] + radii[k + 1]) / count)
    return float(min(sizes))


def ring_offsets(rings: Sequence[int]) -> np.ndarray:
    """Azimuth of the first sector edge of each ring [rad].

    Odd rings (1, 3, ...) are rotated by half a sector, ``pi / n_k``, so that
    sector edges do not line up radially (a common layout for curvature systems).
    """
    # half of the sector width 2 pi / n
    return np.array([np.pi / n * (k % 2) for k, n in enumerate(rings)])


def make_subaperture_map(
    n: int,
    dx: float,
    rings: Sequence[int],
    r_inner: float,
    r_outer: float,
    r_inner_collect: float = 0.0,
    r_outer_collect: float | None = None,
) -> np.ndarray:
    """Label every pixel with the index of the sub-aperture that collects it.

    Sub-apertures are numbered ring by ring from the centre outwards and, within
    a ring, counter-clockwise from the ring's first sector edge. The sub-aperture
    boundaries follow :func:`ring_radii` (equal areas inside the pupil). Light
    falling outside the pupil is collected by the innermost ring down to
    ``r_inner_collect`` and by the outermost ring up to ``r_outer_collect``
    (YAO's convention extends the outer ring to 1.6 pupil radii).

    Parameters
    ----------
    n : int
        Grid size [pixels].
    dx : float
        Pixel size [m].
    rings : sequence of int
        Number of sub-apertures per ring, centre outwards.
    r_inner, r_outer : float
        Pupil radii [m] (central obstruction, outer edge).
    r_inner_collect : float
        Inner collection radius of the first ring [m].
    r_outer_collect : float or None
        Outer collection radius of the last ring [m]; ``None`` means ``r_outer``.

    Returns
    -------
    ndarray of int32, shape (n, n)
        Sub-aperture index, or -1 where no sub-aperture collects light.
    """
    if r_outer_collect is None:
        r_outer_collect = r_outer
    r, theta = polar_coordinates(n, dx)
    edges = ring_radii(rings, r_inner, r_outer).copy()
    edges[0] = r_inner_collect
    edges[-1] = r_outer_collect
    labels = np.full((n, n), -1, dtype=np.int32)
    offsets = ring_offsets(rings)
    first = 0
    for k, count in enumerate(rings):
        in_ring = (
            (r >= edges[k]) & (r < edges[k + 1])
            if k < len(rings) - 1
            else ((r >= edges[k]) & (r <= edges[k + 1]))
        )
        phase = np.mod(theta - offsets[k], 2 * np.pi)
        sector = np.minimum((phase / (2 * np.pi / count)).astype(np.int32), count - 1)
        labels[in_ring] = first + sector[in_ring]
        first += count
    return labels


def embed(small: np.ndarray, n: int) -> np.ndarray:
    """Place a centred ``m x m`` array (last two axes) into a zero ``n x n`` grid, ``n >= m``."""
    m = small.shape[-1]
    o = n // 2 - m // 2
    out = np.zeros((*small.shape[:-2], n, n), dtype=small.dtype)
    out[..., o : o + m, o : o + m] = small
    return out


def crop(big: np.ndarray, m: int) -> np.ndarray:
    """Centred ``m x m`` crop of the last two axes of ``big`` (inverse of :func:`embed`)."""
    n = big.shape[-1]
    o = n // 2 - m // 2
    return big[..., o : o + m, o : o + m]
