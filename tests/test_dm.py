"""Tests of the bimorph-mirror influence functions (src/curvao/bimorph.py).

Independent references used here:
- the exact paraboloid ``c (r^2 - R_rim^2) / 4`` for equal voltages;
- the exact radially symmetric solution for a whole ring of electrodes (continuum annulus);
- the continuum Green's function of the disc, summed over an electrode's pixels;
- the analytic curvature radius of a paraboloid for the voltage limit.

Measured (2-core CPU, this repository):
- paraboloid, relative rms error over the pupil: Shortley-Weller rim 4e-15 (64 px pupil) and
  4e-14 (128 px), i.e. rounding; plain staircase rim 1.9e-2 (64 px), 8.7e-3 (128 px),
  4.3e-3 (256 px): first order, hence the Shortley-Weller rim;
- single electrode against the Green's-function sum: 8e-4 (48 px), 2e-4 (96 px), 5e-5
  (192 px): second order;
- paper size (220 px pupil, 237 px output, rim 176 px, 97k unknowns): 1.5 s build,
  rank 80, condition number 255 over the annular pupil.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from curvao.optics import bimorph, pupil

D = 7.9
R = D / 2
R_IN = 0.5
RINGS = [8, 16, 24, 32]
RIM = 1.6 * R
C_V = 1.0e-3
CONFIG = Path(__file__).resolve().parents[1] / "config" / "config.yaml"


def _layout(npx: int) -> tuple[int, float]:
    """Output size (odd, a few pixels beyond the pupil) and pixel size for an npx pupil."""
    return npx + 5, D / npx


def _ifs(npx: int, mask: bool = False) -> np.ndarray:
    n, dx = _layout(npx)
    pm = pupil.make_annular_pupil(n, dx, D, 2 * R_IN) if mask else None
    return bimorph.make_influence_functions(n, dx, RINGS, R_IN, R, RIM, C_V, pupil_mask=pm)


@pytest.fixture(scope="module")
def small() -> np.ndarray:
    return _ifs(64)


def _rel_rms(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b**2)))


def _ring_exact(r: np.ndarray, a: float, b: float, rim: float, c: float) -> np.ndarray:
    """Exact w(r) for lap w = c on a < r < b (0 elsewhere), w(rim) = 0, regular at 0."""
    rs = np.maximum(r, 1e-300)
    w_b = -c * (b**2 - a**2) / 2 * np.log(rim / b)
    w_out = -c * (b**2 - a**2) / 2 * np.log(rim / rs)
    w_mid = w_b - c / 2 * ((b**2 - rs**2) / 2 - a**2 * np.log(b / rs))
    w_in = w_b - c / 2 * ((b**2 - a**2) / 2 - (a**2 * np.log(b / a) if a > 0 else 0.0))
    return np.where(r >= b, w_out, np.where(r >= a, w_mid, w_in))


def _green_sum(z_eval: np.ndarray, z_src: np.ndarray, q: float, rim: float) -> np.ndarray:
    """sum_src q G(z, z_src) with G the Dirichlet Green's function of the disc |z| < rim."""
    out = np.empty(z_eval.size)
    for i in range(0, z_eval.size, 2048):
        ze = z_eval[i : i + 2048, None]
        g = np.log(np.abs((ze - z_src[None]) * rim / (rim**2 - ze * np.conj(z_src[None]))))
        out[i : i + 2048] = g.sum(axis=1) * q / (2 * np.pi)
    return out


# --------------------------------------------------------------------------- paraboloid


@pytest.mark.parametrize("npx", [48, 96])
def test_uniform_voltage_gives_exact_paraboloid(npx):
    # The Shortley-Weller scheme is exact for quadratics, so only rounding remains
    # (measured 4e-15 .. 1e-13); 1e-10 leaves room for the LU solve's rounding.
    n, dx = _layout(npx)
    ifs = _ifs(npx)
    r, _ = pupil.polar_coordinates(n, dx)
    m = pupil.make_annular_pupil(n, dx, D, 2 * R_IN)
    ref = C_V * (r**2 - RIM**2) / 4
    assert _rel_rms(ifs.sum(axis=0)[m], ref[m]) < 1e-10


def test_staircase_rim_error_is_first_order():
    # Without the rim correction the pixelated rim perturbs the paraboloid; the error
    # must halve when the pixel size halves (measured 1.9e-2 -> 8.7e-3, ratio 2.2).
    errs = []
    for npx in (64, 128):
        dx = D / npx
        n = 2 * int(np.floor(RIM / dx)) + 3
        ifs = bimorph._solve_electrodes(n, dx, RINGS, R_IN, R, RIM, C_V, shortley_weller=False)
        r, _ = pupil.polar_coordinates(n, dx)
        m = pupil.make_annular_pupil(n, dx, D, 2 * R_IN)
        errs.append(_rel_rms(ifs.sum(axis=0)[m], (C_V * (r**2 - RIM**2) / 4)[m]))
    assert errs[0] > 1e-3  # the staircase error is real, so the correction matters
    assert 1.5 < errs[0] / errs[1] < 3.0


# --------------------------------------------------------------------------- single electrodes


def test_single_electrodes_match_green_function_second_order():
    # w_k = sum over electrode-k pixels of c dx^2 G(x, x_p), G the disc's Dirichlet Green's
    # function: same pixelated electrode, no finite differences. The 5-point scheme's error is
    # O(dx^2); bound it by (dx/R)^2 and require the second-order drop (ratio ~4) on refining.
    probes = [0, 8, 24, 48]  # one electrode per ring
    errs = {}
    for npx in (48, 96):
        n, dx = _layout(npx)
        ifs = _ifs(npx)
        nb = 2 * int(np.floor(RIM / dx)) + 3
        lab_big = pupil.make_subaperture_map(nb, dx, RINGS, R_IN, R, 0.0, RIM)
        yb, xb = pupil.grid_coordinates(nb, dx)
        zb = xb + 1j * yb
        y, x = pupil.grid_coordinates(n, dx)
        z = x + 1j * y
        m = pupil.make_annular_pupil(n, dx, D, 2 * R_IN)
        lab = pupil.crop(lab_big, n)
        errs[npx] = []
        for k in probes:
            ev = m & (lab != k)  # off the electrode: the point-source sum is smooth there
            src = (lab_big == k) & (np.abs(zb) < RIM)
            ref = _green_sum(z[ev], zb[src], C_V * dx**2, RIM)
            err = _rel_rms(ifs[k][ev], ref)
            assert err < (dx / R) ** 2, (npx, k, err)
            errs[npx].append(err)
    ratio = np.array(errs[48]) / np.array(errs[96])
    assert np.all((ratio > 3.0) & (ratio < 5.5)), ratio


def test_ring_sums_match_continuum_annulus():
    # Summing a ring's electrodes gives lap w = c on a pixelated annulus; against the exact
    # continuum annulus the error is the pixelation of the ring edges, O(dx/R).
    worst = []
    for npx in (48, 96):
        n, dx = _layout(npx)
        ifs = _ifs(npx)
        r, _ = pupil.polar_coordinates(n, dx)
        m = pupil.make_annular_pupil(n, dx, D, 2 * R_IN)
        edges = pupil.ring_radii(RINGS, R_IN, R).copy()
        edges[0], edges[-1] = 0.0, RIM
        first, errs = 0, []
        for k, count in enumerate(RINGS):
            w = ifs[first : first + count].sum(axis=0)
            first += count
            ref = _ring_exact(r, edges[k], edges[k + 1], RIM, C_V)
            errs.append(_rel_rms(w[m], ref[m]))
        assert max(errs) < dx / R, (npx, errs)
        worst.append(max(errs))
    assert worst[1] < worst[0]


def test_fd_laplacian_equals_voltage_pattern(small):
    # Any voltage pattern (linearity): the 5-point Laplacian of sum V_k w_k equals
    # c sum V_k chi_k at every output pixel (the output grid lies well inside the rim,
    # so every stencil there is the regular one). Includes a single electrode alone.
    n, dx = _layout(64)
    lab = pupil.crop(pupil.make_subaperture_map(n + 2, dx, RINGS, R_IN, R, 0.0, RIM), n - 2)
    rng = np.random.default_rng(1)
    for volts in (np.eye(80)[30], rng.standard_normal(80)):
        w = np.tensordot(volts, small, axes=1)
        lap = bimorph.surface_laplacian(w, dx)
        expected = C_V * volts[lab]
        assert np.max(np.abs(lap - expected)) < 1e-9 * C_V * np.max(np.abs(volts))
    # single electrode: c_V inside it, 0 elsewhere
    lap = bimorph.surface_laplacian(small[30], dx)
    assert np.allclose(lap[lab == 30], C_V, rtol=1e-9, atol=0)
    assert np.max(np.abs(lap[lab != 30])) < 1e-9 * C_V


def test_influence_functions_linear_in_c(small):
    n, dx = _layout(64)
    twice = bimorph.make_influence_functions(n, dx, RINGS, R_IN, R, RIM, 2 * C_V)
    assert np.allclose(twice, 2 * small, rtol=1e-12, atol=0)


def test_pupil_mask_zeroes_outside(small):
    n, dx = _layout(64)
    m = pupil.make_annular_pupil(n, dx, D, 2 * R_IN)
    masked = _ifs(64, mask=True)
    assert np.all(masked[:, ~m] == 0.0)
    assert np.array_equal(masked[:, m], small[:, m])
    assert np.all(np.abs(small[:, ~m]).max(axis=1) > 0)  # the mask did remove something


def test_outer_ring_controls_edge_slope(small):
    # Outer-ring electrodes reach 1.6 R: the surface dent each one makes has its bottom
    # outside the pupil, so at the pupil edge, at the electrode's azimuth, the surface
    # slopes down outwards; the 32 edge-slope profiles are independent (azimuthal control).
    n, dx = _layout(64)
    r, th = pupil.polar_coordinates(n, dx)
    y, x = pupil.grid_coordinates(n, dx)
    edge = (r <= R) & (r > R - 1.5 * dx)
    outer = small[48:]
    gy, gx = np.gradient(outer, dx, axis=(1, 2))
    slope = ((gx * x + gy * y) / np.where(r > 0, r, 1.0))[:, edge]
    # ring sum: exact radial slope F(r)/r of the annulus solution, r3 < r < R
    r3 = pupil.ring_radii(RINGS, R_IN, R)[3]
    exact = C_V * (r[edge] ** 2 - r3**2) / (2 * r[edge])
    # central differences over ~R/32 pixels on a curved surface: O(dx/R) error
    assert np.max(np.abs(slope.sum(axis=0) / exact - 1)) < dx / R
    # each electrode: strongest (negative) edge slope within a sector of its own azimuth
    width = 2 * np.pi / 32
    centre = pupil.ring_offsets(RINGS)[3] + (np.arange(32) + 0.5) * width
    at_min = th[edge][np.argmin(slope, axis=1)]
    assert np.all(np.abs(np.angle(np.exp(1j * (at_min - centre)))) < width)
    assert np.all(slope.min(axis=1) < 0)
    assert np.linalg.matrix_rank(slope) == 32


def test_rotation_by_quarter_turn_permutes_electrodes(small):
    # All ring counts are multiples of 4: a 90 degree rotation maps electrode j of a ring to
    # j + count/4. The only pixel whose label breaks this is the axis pixel (r = 0, in
    # electrode 0); electrodes not involving it must rotate exactly.
    n, dx = _layout(64)
    first = np.concatenate([[0], np.cumsum(RINGS)])
    perm = np.concatenate([first[i] + (np.arange(c) + c // 4) % c for i, c in enumerate(RINGS)])
    lab = pupil.make_subaperture_map(n, dx, RINGS, R_IN, R, 0.0, RIM)
    bad = np.rot90(lab) != perm[lab]
    assert np.argwhere(bad).tolist() == [[n // 2, n // 2]]
    touched = {0, int(perm[0])}
    inv = np.argsort(perm)
    for k in range(80):
        if k in touched or inv[k] in touched:
            continue
        assert np.allclose(
            np.rot90(small[k]), small[inv[k]], rtol=0, atol=1e-12 * np.abs(small[k]).max()
        )


# --------------------------------------------------------------------------- helpers


def test_surface_laplacian_of_quadratic():
    n, dx = 21, 0.1
    y, x = pupil.grid_coordinates(n, dx)
    w = 3.0 * x**2 - 0.5 * y**2 + 2.0 * x * y + x
    lap = bimorph.surface_laplacian(np.stack([w, 2 * w]), dx)
    assert lap.shape == (2, n - 2, n - 2)
    assert np.allclose(lap[0], 5.0, rtol=1e-10)
    assert np.allclose(lap[1], 10.0, rtol=1e-10)


def test_voltage_limit_gives_min_curvature_radius():
    vmax = bimorph.voltage_limit(13.0, 1e-3)
    assert vmax == pytest.approx(2 / 13e-3)  # 153.8 V
    # independent check: all electrodes at vmax, fit w = a r^2 + b over the pupil,
    # curvature radius 1 / (2a) must be the 13 m minimum
    n, dx = _layout(48)
    w = vmax * bimorph.make_influence_functions(n, dx, RINGS, R_IN, R, RIM, 1e-3).sum(axis=0)
    r, _ = pupil.polar_coordinates(n, dx)
    m = pupil.make_annular_pupil(n, dx, D, 2 * R_IN)
    a, _ = np.linalg.lstsq(np.stack([r[m] ** 2, np.ones(m.sum())], 1), w[m], rcond=None)[0]
    assert 1 / (2 * a) == pytest.approx(13.0, rel=1e-9)


def test_input_validation():
    with pytest.raises(ValueError):
        bimorph.make_influence_functions(11, 0.1, RINGS, 0.1, 0.5, 0.4, C_V)
    with pytest.raises(ValueError):
        bimorph.make_influence_functions(11, 0.1, RINGS, 0.1, 0.5, 0.8, C_V, np.ones((5, 5), bool))
    with pytest.raises(ValueError):
        bimorph.voltage_limit(0.0, C_V)


# --------------------------------------------------------------------------- paper size


def test_paper_size_influence_functions():
    cfg = yaml.safe_load(CONFIG.read_text())
    tel, dmc, wfs = cfg["telescope"], cfg["dm"], cfg["wfs"]
    dx = tel["diameter_m"] / tel["pupil_pixels"]
    r_out, r_in = tel["diameter_m"] / 2, tel["obstruction_m"] / 2
    n = dmc["influence_pixels"]
    mask = pupil.make_annular_pupil(n, dx, tel["diameter_m"], tel["obstruction_m"])
    t0 = time.perf_counter()
    ifs = bimorph.make_influence_functions(
        n,
        dx,
        wfs["rings"],
        r_in,
        r_out,
        dmc["outer_radius"] * r_out,
        dmc["laplacian_per_volt"],
        pupil_mask=mask,
    )
    elapsed = time.perf_counter() - t0  # measured 1.5 s
    assert elapsed < 30.0
    assert ifs.shape == (sum(wfs["rings"]), n, n) and ifs.dtype == np.float64
    assert np.all(ifs[:, ~mask] == 0.0)
    r, _ = pupil.polar_coordinates(n, dx)
    rim = dmc["outer_radius"] * r_out
    ref = dmc["laplacian_per_volt"] * (r**2 - rim**2) / 4
    assert _rel_rms(ifs.sum(axis=0)[mask], ref[mask]) < 1e-10
    # independence over the pupil: the 80 influence functions are far from degenerate
    # (measured condition number 255, against ~1e7 for float32 rounding)
    sv = np.linalg.svd(ifs[:, mask].T, compute_uv=False)
    assert np.linalg.matrix_rank(ifs[:, mask].T) == 80
    assert sv[0] / sv[-1] < 1e3
