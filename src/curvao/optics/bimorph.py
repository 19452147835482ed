"""Bimorph deformable mirror: influence functions and the stroke limit.

Physics
-------
A bimorph mirror bends where a voltage is applied across its piezo layer: the
voltage ``V_k`` on electrode ``k`` sets the local surface *curvature* (the
Laplacian of the surface height), not the height itself. The surface
``w(x, y)`` [m] obeys the Poisson equation

    lap w = c_V * sum_k V_k chi_k(x, y),

with ``chi_k`` the indicator of electrode ``k`` and ``c_V`` the Laplacian per
volt [1/m/V] (``dm.laplacian_per_volt``).

Electrodes are the curvature sensor's sub-aperture sectors (same rings and
sectors as :func:`curvao.optics.pupil.make_subaperture_map`). The innermost ring's
electrodes extend down to ``r = 0`` (over the central obstruction) and the
outermost ring's out to the mirror rim at ``rim_radius`` (``dm.outer_radius`` =
1.6 pupil radii), so the electrodes tile the whole mirror disc.

Boundary condition: the mirror is held at ``w = 0`` on the rim circle
``r = rim_radius`` (a pinned/clamped support well outside the pupil). Only the
height is imposed there; with this choice the parts of the outer-ring
electrodes lying outside the pupil act on the pupil through harmonic
(source-free) terms and set the radial surface slope at the pupil edge, which
is how a curvature system controls its edge slopes.

With all voltages equal the right-hand side is uniform over the disc and the
solution is the paraboloid ``w = c (r^2 - R_rim^2) / 4``: pure defocus over the
pupil.

Numerics
--------
The equation is discretised by the 5-point finite-difference Laplacian on the
pixels inside the rim disc. Near the rim the stencil uses the Shortley-Weller
form: where a neighbour lies outside the disc, the arm length is shortened to
the exact distance to the rim circle (along the grid line) and ``w = 0`` is
imposed there. This costs nothing extra (same sparsity) and removes the
staircase error of a pixelated rim: the scheme reproduces every quadratic
exactly, so the uniform-voltage paraboloid is obtained to rounding. Pixels
closer than ``1e-6`` pixel to the rim are treated as on the rim (``w = 0``).
The electrode boundaries remain pixelated (each pixel belongs to the electrode
that contains its centre), which is the resolution-limited part of the error
(first order in the pixel size near electrode edges; see ``tests/test_dm.py``).

The sparse matrix is factorised once (``scipy.sparse.linalg.splu``) and all
electrode right-hand sides are solved in one call.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from curvao.optics.pupil import make_subaperture_map

_RIM_TOLERANCE_PX = 1e-6
"""Pixels within this distance [pixels] of the rim circle count as on the rim."""


def _rim_laplacian(
    n: int, rim_px: float, shortley_weller: bool = True
) -> tuple[sp.csc_matrix, np.ndarray]:
    """Finite-difference Laplacian (pixel units) with ``w = 0`` on a circle.

    Parameters
    ----------
    n : int
        Grid size [pixels]; axis at pixel ``n // 2``.
    rim_px : float
        Rim radius [pixels].
    shortley_weller : bool
        If True, arms crossing the rim are shortened to the rim circle
        (Shortley-Weller); if False, the plain staircase scheme (``w = 0`` at the
        first pixel outside) is used.

    Returns
    -------
    matrix : scipy.sparse.csc_matrix, shape (m, m)
        Discrete Laplacian for unit pixel size (divide by ``dx**2``).
    inside : ndarray of bool, shape (n, n)
        Pixels that are unknowns, in the row-major order of the matrix.
    """
    c = np.arange(n) - n // 2
    yy, xx = np.meshgrid(c.astype(float), c.astype(float), indexing="ij")
    inside = np.hypot(yy, xx) < rim_px - _RIM_TOLERANCE_PX
    index = np.full((n, n), -1, dtype=np.int64)
    index[inside] = np.arange(np.count_nonzero(inside))
    iy, ix = np.nonzero(inside)
    y, x = yy[inside], xx[inside]
    rows, cols, vals = [], [], []
    diag = np.zeros(iy.size)
    # Each axis: arms +1 and -1 along that axis; u_ss ~ 2/(hp+hm) [(u+ - u)/hp + (u- - u)/hm].
    for axis in (0, 1):
        along, across = (y, x) if axis == 0 else (x, y)
        arms = {}
        neighbours = {}
        for step in (1, -1):
            jy, jx = (iy + step, ix) if axis == 0 else (iy, ix + step)
            valid = (jy >= 0) & (jy < n) & (jx >= 0) & (jx < n)
            nb = np.full(iy.size, -1, dtype=np.int64)
            nb[valid] = index[jy[valid], jx[valid]]
            h = np.ones(iy.size)
            out = nb < 0
            if shortley_weller:
                # distance along the grid line to the rim circle, in (0, 1]
                h[out] = np.sqrt(rim_px**2 - across[out] ** 2) - step * along[out]
                h = np.clip(h, _RIM_TOLERANCE_PX, 1.0)
            arms[step], neighbours[step] = h, nb
        hp, hm = arms[1], arms[-1]
        diag -= 2.0 / (hp * hm)
        for step, h_this in ((1, hp), (-1, hm)):
            nb = neighbours[step]
            coef = 2.0 / (h_this * (hp + hm))
            keep = nb >= 0
            rows.append(index[iy[keep], ix[keep]])
            cols.append(nb[keep])
            vals.append(coef[keep])
    m = iy.size
    rows.append(np.arange(m))
    cols.append(np.arange(m))
    vals.append(diag)
    matrix = sp.csc_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(m, m)
    )
    return matrix, inside


def _solve_electrodes(
    n: int,
    dx: float,
    rings: Sequence[int],
    r_inner: float,
    r_outer: float,
    rim_radius: float,
    laplacian_per_volt: float,
    shortley_weller: bool = True,
) -> np.ndarray:
    """Unit-voltage surfaces [m/V] of all electrodes on an ``n x n`` grid (no masking)."""
    rim_px = rim_radius / dx
    matrix, inside = _rim_laplacian(n, rim_px, shortley_weller)
    labels = make_subaperture_map(
        n, dx, rings, r_inner, r_outer, r_inner_collect=0.0, r_outer_collect=rim_radius
    )
    n_act = int(np.sum(rings))
    lab = labels[inside]
    if np.any(lab < 0):  # cannot happen for a consistent layout; guards the tiling
        raise RuntimeError("some mirror pixels belong to no electrode")
    rhs = np.zeros((lab.size, n_act))
    rhs[np.arange(lab.size), lab] = laplacian_per_volt * dx**2
    lu = spla.splu(matrix, permc_spec="MMD_AT_PLUS_A")
    sol = lu.solve(rhs)
    out = np.zeros((n_act, n, n))
    out[:, inside] = sol.T
    return out


def make_influence_functions(
    n_out: int,
    dx: float,
    rings: Sequence[int],
    r_inner: float,
    r_outer: float,
    rim_radius: float,
    laplacian_per_volt: float,
    pupil_mask: np.ndarray | None = None,
) -> np.ndarray:
    """Surface height of the bimorph mirror for one volt on each electrode.

    Solves ``lap w = c_V chi_k`` with ``w = 0`` on the rim circle for every
    electrode ``k`` (see the module docstring) on an internal grid holding the
    whole rim disc, then crops the result to ``n_out x n_out``.

    Parameters
    ----------
    n_out : int
        Output grid size [pixels] (paper: 237); grid convention of
        :mod:`curvao.optics.pupil` (axis at pixel ``n_out // 2``).
    dx : float
        Pixel size [m].
    rings : sequence of int
        Electrodes per ring, centre outwards (the sensor's sub-aperture layout).
    r_inner, r_outer : float
        Central-obstruction and outer pupil radii [m]; the ring boundaries are
        those of :func:`curvao.optics.pupil.ring_radii`.
    rim_radius : float
        Mirror rim radius [m] (``dm.outer_radius`` times the pupil radius); the
        outer ring reaches it and ``w = 0`` is held on it. Must exceed ``r_outer``.
    laplacian_per_volt : float
        Surface Laplacian per volt ``c_V`` [1/m/V].
    pupil_mask : ndarray of bool, shape (n_out, n_out), optional
        If given, every point outside it is set to zero (as the paper stores the
        influence functions).

    Returns
    -------
    ndarray of float64, shape (sum(rings), n_out, n_out)
        Surface heights [m/V], electrode order of
        :func:`curvao.optics.pupil.make_subaperture_map`.
    """
    if n_out < 1 or dx <= 0:
        raise ValueError("n_out must be >= 1 and dx > 0")
    if len(rings) == 0 or any(int(k) < 1 for k in rings):
        raise ValueError("rings must be a non-empty sequence of positive counts")
    if not 0 <= r_inner < r_outer < rim_radius:
        raise ValueError("need 0 <= r_inner < r_outer < rim_radius")
    if pupil_mask is not None and np.shape(pupil_mask) != (n_out, n_out):
        raise ValueError(f"pupil_mask must have shape ({n_out}, {n_out})")
    # Internal grid: the rim disc plus at least one pixel outside it on every side.
    half = int(np.floor(rim_radius / dx)) + 1
    n_int = max(n_out, 2 * half + 1)
    full = _solve_electrodes(n_int, dx, rings, r_inner, r_outer, rim_radius, laplacian_per_volt)
    o = n_int // 2 - n_out // 2
    out = np.ascontiguousarray(full[:, o : o + n_out, o : o + n_out])
    if pupil_mask is not None:
        out[:, ~np.asarray(pupil_mask, dtype=bool)] = 0.0
    return out


def voltage_limit(min_curvature_radius_m: float, laplacian_per_volt: float) -> float:
    """Largest allowed electrode voltage magnitude [V].

    A paraboloid ``w = a r^2`` has curvature radius ``rho = 1 / (2 a)`` and
    Laplacian ``4 a = 2 / rho``. Requiring that a uniform voltage bend the mirror
    no tighter than ``rho_min`` (the paper's minimal curvature radius, 13 m)
    gives ``|V| <= 2 / (rho_min c_V)``. The loop clips every voltage to plus or
    minus this value, which bounds the mirror stroke.

    Parameters
    ----------
    min_curvature_radius_m : float
        Minimal curvature radius of the mirror surface [m].
    laplacian_per_volt : float
        Surface Laplacian per volt ``c_V`` [1/m/V].

    Returns
    -------
    float
        Voltage limit [V] (153.8 V for 13 m and 1e-3 /m/V).
    """
    if min_curvature_radius_m <= 0 or laplacian_per_volt <= 0:
        raise ValueError("curvature radius and laplacian_per_volt must be positive")
    return 2.0 / (min_curvature_radius_m * laplacian_per_volt)


def surface_laplacian(w: np.ndarray, dx: float) -> np.ndarray:
    """5-point finite-difference Laplacian of a surface [1/m per unit of ``w``/m].

    Parameters
    ----------
    w : ndarray, shape (..., n, n)
        Surface heights on a grid with pixel size ``dx``.
    dx : float
        Pixel size [m].

    Returns
    -------
    ndarray, shape (..., n - 2, n - 2)
        Laplacian at the interior pixels; element ``[..., i, j]`` belongs to
        ``w[..., i + 1, j + 1]``, i.e. the result is on the grid
        ``crop(w, n - 2)`` (same axis convention).
    """
    w = np.asarray(w, dtype=float)
    c = w[..., 1:-1, 1:-1]
    return (
        w[..., 2:, 1:-1] + w[..., :-2, 1:-1] + w[..., 1:-1, 2:] + w[..., 1:-1, :-2] - 4.0 * c
    ) / dx**2
