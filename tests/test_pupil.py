"""Pupil grid, annular pupil and ring sub-apertures (paper layout, Table 1).

Pixel-count tolerances come from one bound, derived here once. A pixel is counted
in a region S when its centre lies in S. Let U be the union of the counted pixel
squares (side dx), so that ``N dx^2 = area(U)``. A point of U outside S is within
``w = dx / sqrt(2)`` (half a pixel diagonal) of S, and a point of S outside U lies in
a pixel whose centre is outside S, so it is within ``w`` of the complement. Hence
``|N dx^2 - area(S)|`` is at most the area of a one-sided band of width ``w`` along
the boundary, which by Steiner's formula is ``P w + pi w^2`` for a boundary of length
P (exact for convex pieces; the sub-apertures' only concave side is an arc of
radius >> dx). In pixels:

    |N - area(S) / dx^2| <= P / (sqrt(2) dx) + pi / 2.

The bound scales as dx relative to the area, which the convergence tests check.
"""

from __future__ import annotations

import numpy as np
import pytest

from curvao.optics import pupil

D = 7.9  # Table 1: telescope diameter [m]
OBS = 1.0  # Table 1: central obstruction [m]
N_PUPIL = 220  # Table 1: pixels across D
RINGS = [8, 16, 24, 32]
R_OUT, R_IN = D / 2, OBS / 2
COLLECT = 1.6 * R_OUT  # outer ring collects out to 1.6 R
N_SUB = sum(RINGS)


def _map_grid(n_pupil: int) -> tuple[int, float]:
    """Grid (size, pixel) holding the 1.6 R collection disc with a margin, as system.py."""
    dx = D / n_pupil
    return 2 * int(np.ceil(COLLECT / dx)) + 3, dx


def _band_bound_px(perimeter: np.ndarray | float, dx: float) -> np.ndarray | float:
    """Pixel-boundary bound of the module docstring [pixels]."""
    return perimeter / (np.sqrt(2.0) * dx) + np.pi / 2


def _subaperture_perimeters() -> np.ndarray:
    """Perimeter [m] of each analytic sub-aperture (annular wedge), in label order."""
    rr = pupil.ring_radii(RINGS, R_IN, R_OUT)
    return np.concatenate(
        [
            np.full(n, 2 * (rr[k + 1] - rr[k]) + 2 * np.pi / n * (rr[k] + rr[k + 1]))
            for k, n in enumerate(RINGS)
        ]
    )


def _count_errors(n_pupil: int) -> tuple[np.ndarray, float, float]:
    """(pixel count - analytic area / dx^2) per sub-aperture, area [px], dx."""
    n, dx = _map_grid(n_pupil)
    labels = pupil.make_subaperture_map(n, dx, RINGS, R_IN, R_OUT, 0.0, COLLECT)
    mask = pupil.make_annular_pupil(n, dx, D, OBS)
    counts = np.bincount(labels[mask], minlength=N_SUB)
    area_px = np.pi * (R_OUT**2 - R_IN**2) / N_SUB / dx**2
    return counts - area_px, area_px, dx


# --------------------------------------------------------------------------- ring radii


def test_ring_radii_give_equal_areas_exactly():
    rr = pupil.ring_radii(RINGS, R_IN, R_OUT)
    assert rr.shape == (len(RINGS) + 1,)
    assert rr[0] == pytest.approx(R_IN, rel=1e-15)
    assert rr[-1] == pytest.approx(R_OUT, rel=1e-15)
    assert np.all(np.diff(rr) > 0)
    per_sub = np.pi * (rr[1:] ** 2 - rr[:-1] ** 2) / np.asarray(RINGS)
    annulus_over_80 = np.pi * (R_OUT**2 - R_IN**2) / 80
    np.testing.assert_allclose(per_sub, annulus_over_80, rtol=1e-13)


def test_ring_radii_first_boundary_by_hand():
    # ring 0 holds 8/80 of the annulus: r1^2 = 0.5^2 + (3.95^2 - 0.5^2) / 10
    r1 = np.sqrt(0.25 + (15.6025 - 0.25) / 10)
    assert pupil.ring_radii(RINGS, R_IN, R_OUT)[1] == pytest.approx(r1, rel=1e-14)


# ------------------------------------------------------------------------- ring offsets


def test_ring_offsets_rotate_odd_rings_by_half_a_sector():
    off = pupil.ring_offsets(RINGS)
    half_sector = 0.5 * (2 * np.pi / np.asarray(RINGS))
    expected = np.where(np.arange(len(RINGS)) % 2 == 1, half_sector, 0.0)
    np.testing.assert_allclose(off, expected, rtol=0, atol=1e-15)
    # ring 1 (16 sectors of 22.5 deg) starts at 11.25 deg; ring 3 (32) at 5.625 deg
    assert np.degrees(off[1]) == pytest.approx(11.25, rel=1e-14)
    assert np.degrees(off[3]) == pytest.approx(5.625, rel=1e-14)


# -------------------------------------------------------------------- sub-aperture map


def test_map_labels_match_independent_polar_assignment():
    """Every pixel's label against an assignment written from the geometry alone.

    Ring k spans [rho_k, rho_{k+1}) with rho_0 = 0 and rho_4 = 1.6 R, sector s of ring k
    is centred at offset_k + (s + 1/2) 2 pi / n_k with offset_k = pi / n_k on odd rings.
    The sector is found as the nearest centre in angle. Pixels within 1e-9 (relative) of
    a boundary are left out (ties are a convention, not geometry).
    """
    n, dx = _map_grid(N_PUPIL)
    labels = pupil.make_subaperture_map(n, dx, RINGS, R_IN, R_OUT, 0.0, COLLECT)
    r, th = pupil.polar_coordinates(n, dx)
    rho = np.sqrt(R_IN**2 + (R_OUT**2 - R_IN**2) * np.array([0, 8, 24, 48, 80]) / 80)
    rho[0], rho[-1] = 0.0, COLLECT
    expected = np.full((n, n), -1)
    keep = np.ones((n, n), bool)
    first = 0
    for k, nk in enumerate(RINGS):
        width = 2 * np.pi / nk
        offset = np.pi / nk if k % 2 else 0.0
        in_ring = (r >= rho[k]) & (r < rho[k + 1])
        centres = offset + (np.arange(nk) + 0.5) * width
        dist = np.abs(np.angle(np.exp(1j * (th[..., None] - centres))))
        sector = np.argmin(dist, axis=-1)
        expected[in_ring] = first + sector[in_ring]
        near_edge = np.abs(dist.min(axis=-1) - width / 2) < 1e-9
        keep &= ~(in_ring & near_edge & (r > 0))
        first += nk
    for radius in rho[1:]:
        keep &= np.abs(r - radius) > 1e-9 * radius
    assert keep.sum() > 0.99 * keep.size
    np.testing.assert_array_equal(labels[keep], expected[keep])


def test_every_pupil_pixel_labelled_and_outside_collection_unlabelled():
    n, dx = _map_grid(N_PUPIL)
    labels = pupil.make_subaperture_map(n, dx, RINGS, R_IN, R_OUT, 0.0, COLLECT)
    assert labels.dtype == np.int32
    mask = pupil.make_annular_pupil(n, dx, D, OBS)
    r, _ = pupil.polar_coordinates(n, dx)
    in_pupil = labels[mask]
    assert in_pupil.min() == 0 and in_pupil.max() == N_SUB - 1
    assert np.unique(in_pupil).size == N_SUB
    assert np.all(labels[r > COLLECT] == -1)
    assert np.any(r > COLLECT)  # the grid does reach beyond the collection disc
    assert np.all(labels[r <= COLLECT] >= 0)


def test_outer_ring_collects_to_1p6_R_and_inner_ring_to_axis():
    n, dx = _map_grid(N_PUPIL)
    r, _ = pupil.polar_coordinates(n, dx)
    first_outer = N_SUB - RINGS[-1]
    labels = pupil.make_subaperture_map(n, dx, RINGS, R_IN, R_OUT, 0.0, COLLECT)
    beyond = (r > R_OUT) & (r <= COLLECT)
    assert np.all((labels[beyond] >= first_outer) & (labels[beyond] < N_SUB))
    # every one of the 32 outer sub-apertures reaches out to the collection edge
    rim = (r > COLLECT - 2 * dx) & (r <= COLLECT)
    assert np.unique(labels[rim]).size == RINGS[-1]
    hole = r < R_IN
    assert np.all((labels[hole] >= 0) & (labels[hole] < RINGS[0]))
    assert labels[n // 2, n // 2] >= 0  # the axis pixel itself

    # collection limited to the pupil when not asked for
    tight = pupil.make_subaperture_map(n, dx, RINGS, R_IN, R_OUT, R_IN, None)
    assert np.all(tight[r > R_OUT] == -1)
    assert np.all(tight[hole] == -1)
    mask = pupil.make_annular_pupil(n, dx, D, OBS)
    assert np.all(tight[mask] >= 0)
    np.testing.assert_array_equal(tight[mask], labels[mask])


def test_pixel_counts_match_equal_areas_within_boundary_bound():
    err, area_px, dx = _count_errors(N_PUPIL)
    assert area_px == pytest.approx(467.55, abs=0.01)  # 0.60289 m^2 / (3.591 cm)^2
    bound = _band_bound_px(_subaperture_perimeters(), dx)
    # measured (220 px): max |err| = 12.6 px of 467.6 px (2.7 %), rms 1.2 %;
    # bound ~ 63 px (P/dx ~ 87 px)
    # (radii that ignore the obstruction, r_k^2 = R^2 k/N, would put ~68 px less in each
    # ring-0 sub-aperture and break it)
    assert np.all(np.abs(err) <= bound), (np.abs(err).max(), bound.min())


def test_subaperture_area_error_shrinks_on_finer_grid():
    """Boundary error relative to the area scales as dx: halving dx should halve it.

    An error that does not come from pixelisation (wrong radii, wrong sectors) would
    not shrink; 0.75 separates the expected 0.5 from 1 with room for the erratic
    lattice fluctuations of a single grid (measured ratios: rms 0.47, max 0.53).
    """
    err1, a1, _ = _count_errors(N_PUPIL)
    err2, a2, dx2 = _count_errors(2 * N_PUPIL)
    rel1, rel2 = err1 / a1, err2 / a2
    rms1, rms2 = np.sqrt(np.mean(rel1**2)), np.sqrt(np.mean(rel2**2))
    assert rms2 < 0.75 * rms1, (rms1, rms2)
    assert np.abs(rel2).max() < 0.75 * np.abs(rel1).max()
    assert np.all(np.abs(err2) <= _band_bound_px(_subaperture_perimeters(), dx2))


# ---------------------------------------------------------------------- annular pupil


@pytest.mark.parametrize("n_pupil", [220, 440, 880])
def test_annular_pupil_pixel_count_within_boundary_bound(n_pupil):
    dx = D / n_pupil
    n = n_pupil + 8
    mask = pupil.make_annular_pupil(n, dx, D, OBS)
    area_px = np.pi * (R_OUT**2 - R_IN**2) / dx**2
    # both circles: one-sided band of the outer circle plus that of the hole (exact
    # Steiner areas, the pi w^2 terms cancel)
    bound = 2 * np.pi * (R_OUT + R_IN) / (np.sqrt(2) * dx)
    assert abs(mask.sum() - area_px) <= bound
    # forgetting the obstruction (pi * 13.9^2 = 609 px at 220 px) would break it
    assert np.pi * R_IN**2 / dx**2 > bound


def test_annular_pupil_area_converges_with_resolution():
    rel = []
    for n_pupil in [220, 440, 880]:
        dx = D / n_pupil
        mask = pupil.make_annular_pupil(n_pupil + 8, dx, D, OBS)
        rel.append(mask.sum() * dx**2 / (np.pi * (R_OUT**2 - R_IN**2)) - 1)
    rel = np.abs(rel)
    # measured: 6.5e-4, 2.5e-4, 2.5e-5 (boundary bound: 1.5e-2, 7.4e-3, 3.7e-3)
    assert np.all(np.diff(rel) < 0), rel
    assert rel[-1] < 1e-4


def test_annular_pupil_excludes_obstruction_and_outside():
    n, dx = 237, D / N_PUPIL
    mask = pupil.make_annular_pupil(n, dx, D, OBS)
    assert mask.dtype == bool
    r, _ = pupil.polar_coordinates(n, dx)
    assert not mask[r < R_IN].any()
    assert not mask[r > R_OUT].any()
    assert mask[(r > R_IN) & (r < R_OUT)].all()


def test_obstruction_is_28_pixels_across():
    dx = D / N_PUPIL
    assert round(OBS / dx) == 28  # Table 1: 1.0 m ; 28 pixels (27.85 px)
    n = 237  # Table 1: influence-function grid
    mask = pupil.make_annular_pupil(n, dx, D, OBS)
    r, _ = pupil.polar_coordinates(n, dx)
    hole = (r <= R_OUT) & ~mask
    # equivalent diameter of the hole: 601 px -> 27.66 px
    assert round(2 * np.sqrt(hole.sum() / np.pi)) == 28
    # along the axis row and column the hole spans 27 px: an odd count, since the
    # axis sits on a pixel centre and the edge at 13.9 px falls between centres
    for line in (hole[n // 2], hole[:, n // 2]):
        assert abs(line.sum() - 28) <= 1
        assert line.sum() == 2 * int(np.floor(R_IN / dx)) + 1


# ----------------------------------------------------------------- grids, embed, crop


@pytest.mark.parametrize("n", [7, 8])
def test_grid_coordinates_axis_on_pixel_n_over_2(n):
    dx = 0.3
    y, x = pupil.grid_coordinates(n, dx)
    assert x[0, n // 2] == 0.0 and y[n // 2, 0] == 0.0
    np.testing.assert_allclose(np.diff(x[0]), dx, rtol=1e-14)
    np.testing.assert_allclose(x[0, 0], -(n // 2) * dx, rtol=1e-14)
    r, th = pupil.polar_coordinates(n, dx)
    assert r[n // 2, n // 2] == 0.0
    assert th[n // 2, n // 2 + 1] == 0.0  # +x
    assert th[n // 2 + 1, n // 2] == pytest.approx(np.pi / 2)  # +y (first axis)


SIZES = [(5, 9), (5, 10), (6, 9), (6, 10), (7, 7), (8, 8)]


@pytest.mark.parametrize(("m", "n"), SIZES)
def test_embed_crop_round_trip_and_concentric(m, n):
    rng = np.random.default_rng(m * 100 + n)
    small = rng.normal(size=(3, m, m))
    big = pupil.embed(small, n)
    assert big.shape == (3, n, n)
    np.testing.assert_array_equal(pupil.crop(big, m), small)
    assert big.sum() == pytest.approx(small.sum(), rel=1e-12)  # rest is zero
    # the axis pixel m//2 lands on n//2
    delta = np.zeros((m, m))
    delta[m // 2, m // 2] = 1.0
    assert tuple(np.argwhere(pupil.embed(delta, n))[0]) == (n // 2, n // 2)
    # every pixel keeps its physical coordinate
    dx = 0.1
    ys, xs = pupil.grid_coordinates(m, dx)
    yb, xb = pupil.grid_coordinates(n, dx)
    np.testing.assert_allclose(pupil.crop(yb, m), ys, atol=1e-12)
    np.testing.assert_allclose(pupil.crop(xb, m), xs, atol=1e-12)


@pytest.mark.parametrize(("m", "n"), [(237, 355), (236, 356), (237, 356), (236, 355)])
def test_pupils_on_different_grids_are_concentric(m, n):
    dx = D / N_PUPIL
    small = pupil.make_annular_pupil(m, dx, D, OBS)
    big = pupil.make_annular_pupil(n, dx, D, OBS)
    assert small.sum() == big.sum()  # the pupil fits in both grids
    np.testing.assert_array_equal(pupil.crop(big, m), small)
    np.testing.assert_array_equal(pupil.embed(small, n), big)
