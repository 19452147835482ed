"""Compiled kernels against NumPy, and the compiled sensor against the array-module path."""

from __future__ import annotations

import numpy as np
import pytest

from curvao.compute import kernels
from curvao.control.loop import strehl_on_axis
from paper_system import paper_system


def test_sincos_accuracy_up_to_the_limit():
    rng = np.random.default_rng(0)
    for scale in (1.0, 30.0, kernels.SINCOS_LIMIT):
        x = rng.uniform(-scale, scale, 100_000).astype(np.float32)
        s, c = np.empty_like(x), np.empty_like(x)
        kernels.sincos(x, s, c)
        x64 = x.astype(np.float64)
        assert np.abs(s - np.sin(x64)).max() < 3e-7
        assert np.abs(c - np.cos(x64)).max() < 3e-7
    assert kernels.max_abs(np.array([1.0, -7.5, 3.0], dtype=np.float32)) == 7.5


def test_label_runs_cover_each_label_once():
    labels = np.array([[-1, 0, 0, 1, -1], [2, 2, -1, -1, 1], [-1, -1, -1, -1, -1]])
    rows, starts, stops, lab = kernels.label_runs(labels)
    rebuilt = np.full(labels.shape, -1)
    for r, a, b, v in zip(rows, starts, stops, lab, strict=True):
        assert np.all(rebuilt[r, a:b] == -1)
        rebuilt[r, a:b] = v
    np.testing.assert_array_equal(rebuilt, labels)


def test_strehl_kernel_matches_numpy_and_falls_back_for_huge_phases():
    x = (np.random.default_rng(2).normal(size=30_000) * 20).astype(np.float32)
    ref = np.abs(np.exp(1j * x.astype(np.float64) * 0.42).mean()) ** 2
    assert strehl_on_axis(x, 0.42) == pytest.approx(ref, abs=1e-7)
    huge = x * np.float32(1e4)  # beyond SINCOS_LIMIT: NumPy's functions
    ref = np.abs(np.exp(1j * huge.astype(np.float64) * 0.42).mean()) ** 2
    assert strehl_on_axis(huge, 0.42) == pytest.approx(ref, abs=1e-3)


@pytest.mark.parametrize("defocus", [0.3, 1.0])
def test_compiled_sensor_equals_array_module_sensor(defocus):
    """The fused kernels and the NumPy/CuPy-style code give the same intensities, for
    ordinary and for diverged (1e6 rad) phases."""
    from curvao.wfs.curvature import make_curvature_sensor

    system = paper_system()
    g = system.geometry
    w = system.settings.wfs
    args = (system.pupil, g["dx"], w.wavelength_m, g["focal_length"], defocus)
    kw = dict(
        rings=g["rings"],
        r_inner_m=g["r_inner"],
        r_outer_m=g["r_outer"],
        outer_collection_radius=w.outer_collection_radius,
    )
    fast = make_curvature_sensor(*args, **kw)
    plain = make_curvature_sensor(*args, **kw, compiled=False)
    assert fast.compiled and not plain.compiled
    rng = np.random.default_rng(3)
    phase = rng.normal(size=(2, fast.n_pupil)) * np.array([[3.0], [1e6]])
    a, b = fast.intensities(phase), plain.intensities(phase)
    np.testing.assert_allclose(a, b, rtol=2e-5)
    flat = fast.intensities(np.zeros(fast.n_pupil))  # unaberrated: the light is collected
    assert flat.sum(axis=-1) == pytest.approx([fast.n_pupil] * 2, rel=0.01)
    # the paper's sensors take H from half its rows, with the same bits as from all of it
    assert fast._h_folded is not None
    fast._h_folded = None
    np.testing.assert_array_equal(fast.intensities(phase), a)


def test_pupil_window_matches_screen_window_path():
    """The compiled moving-screen phase equals the screen_window path (float64 screen),
    also across the screen's column edge."""
    import dataclasses

    from curvao.pipeline.runner.loop_runs import turbulence_sequence

    system = paper_system()
    slow_system = dataclasses.replace(system, screen=system.screen.astype(np.float64))
    nx = system.screen.shape[1]
    for start in (0.0, nx - 300.3):
        fast = turbulence_sequence(system, 0.8, start_px=start)
        slow = turbulence_sequence(slow_system, 0.8, start_px=start)
        for t in (0, 7, 500):
            a, b = fast(t), slow(t)
            assert a.dtype == np.float32
            np.testing.assert_allclose(a, b, atol=2e-5 * np.abs(b).max())
            assert abs(float(a.mean())) < 1e-4 * np.abs(b).max()


def test_mean_variance_removes_the_mean_before_squaring():
    """Two passes: a large mean (piston) does not swamp a small variance."""
    rng = np.random.default_rng(4)
    for mean, sd in ((0.0, 3.0), (100.0, 0.1), (-5e3, 2.0)):
        x = (mean + sd * rng.normal(size=37_380)).astype(np.float32)
        m, v = kernels.mean_variance(x)
        x64 = x.astype(np.float64)
        assert m == pytest.approx(x64.mean(), rel=1e-6, abs=1e-6)
        assert v == pytest.approx(x64.var(), rel=1e-5)


def test_residual_moments_match_numpy():
    rng = np.random.default_rng(5)
    turb = (rng.normal(size=10_001) * 4).astype(np.float32)
    mirror = (7.0 + rng.normal(size=10_001)).astype(np.float32)
    res = np.empty_like(turb)
    m_var, r_mean, r_var = kernels.residual_moments(turb, mirror, res)
    np.testing.assert_array_equal(res, turb + mirror)
    assert m_var == pytest.approx(mirror.astype(np.float64).var(), rel=1e-5)
    assert r_mean == pytest.approx(res.astype(np.float64).mean(), rel=1e-6)
    assert r_var == pytest.approx(res.astype(np.float64).var(), rel=1e-5)


def test_split_planes_equals_the_two_products():
    rng = np.random.default_rng(6)
    n = 48
    spec = (rng.normal(size=(n, n)) + 1j * rng.normal(size=(n, n))).astype(np.complex64)
    h = np.exp(1j * rng.uniform(0, 2 * np.pi, (n, n))).astype(np.complex64)
    planes = np.empty((2, n, n), dtype=np.complex64)
    planes[0] = spec
    kernels.split_planes(h.view(np.float32), planes.view(np.float32))
    np.testing.assert_allclose(planes[0], spec * h, rtol=0, atol=1e-6)
    np.testing.assert_allclose(planes[1], spec * np.conj(h), rtol=0, atol=1e-6)


@pytest.mark.parametrize("n", [48, 51])
def test_folded_split_is_the_full_split_bit_for_bit(n):
    """A transfer function of |f| is held exactly by its first n // 2 + 1 rows (even and
    odd grids, with the escape roll-off), and the folded split gives the same bits."""
    from curvao.wfs.fresnel import transfer_function

    rng = np.random.default_rng(8)
    h = transfer_function(n, 0.036, 0.7e-6, 3e5, taper_m=(0.5, 0.6))
    assert np.abs(h).min() == 0 < np.abs(h).max()  # the roll-off reaches zero inside the grid
    folded = kernels.fold_transfer(h)
    assert folded is not None and folded.shape == (n // 2 + 1, n)
    spec = (rng.normal(size=(n, n)) + 1j * rng.normal(size=(n, n))).astype(np.complex64)
    full = np.empty((2, n, n), dtype=np.complex64)
    halved = np.empty_like(full)
    full[0] = spec
    halved[0] = spec
    kernels.split_planes(h.view(np.float32), full.view(np.float32))
    kernels.split_planes_folded(folded.view(np.float32), halved.view(np.float32))
    np.testing.assert_array_equal(halved, full)


def test_fold_refuses_a_transfer_function_without_the_symmetry():
    rng = np.random.default_rng(9)
    h = np.exp(1j * rng.uniform(0, 2 * np.pi, (16, 16))).astype(np.complex64)
    assert kernels.fold_transfer(h) is None
    sym = np.ones((16, 16), dtype=np.complex64)
    assert kernels.fold_transfer(sym) is not None
    sym[3, 5] = 2  # one value off its mirror image (row 13)
    assert kernels.fold_transfer(sym) is None
    assert kernels.fold_transfer(sym.astype(np.complex128)) is None


def test_fused_field_equals_sincos_then_scatter():
    rng = np.random.default_rng(7)
    grid = np.full((9, 11), -1)
    grid[2:7, 3:9] = 0
    grid[4, 5] = -1  # a hole: two runs in one row
    runs = kernels.label_runs(grid)[:3]
    first = np.concatenate([[0], np.cumsum(runs[2] - runs[1])[:-1]]).astype(np.int64)
    ph = (rng.normal(size=int((grid == 0).sum())) * 50).astype(np.float32)
    s, c = np.empty_like(ph), np.empty_like(ph)
    kernels.sincos(ph, s, c)
    a = np.zeros((9, 11), dtype=np.complex64)
    b = np.zeros((9, 11), dtype=np.complex64)
    kernels.pupil_field(s, c, *runs, first, a.view(np.float32))
    kernels.pupil_field_sincos(ph, *runs, first, b.view(np.float32))
    np.testing.assert_array_equal(a, b)
    expect = np.zeros((9, 11), dtype=np.complex64)
    expect[grid == 0] = np.exp(1j * ph.astype(np.float64))
    np.testing.assert_allclose(a, expect, atol=3e-7)


@pytest.mark.parametrize("rows", [1, 2, 3, 4, 5, 10])
def test_mirror_phases_pads_rows_without_changing_them(rows):
    from curvao.control.loop import mirror_phases

    rng = np.random.default_rng(8)
    ppv = rng.normal(size=(80, 3001)).astype(np.float32)
    volts = rng.normal(size=(rows, 80))
    work = np.full((12, 3001), np.nan, dtype=np.float32)
    got = mirror_phases(volts, ppv, work)
    assert got.shape == (rows, 3001)
    np.testing.assert_allclose(got, volts @ ppv.astype(np.float64), rtol=1e-4, atol=1e-4)


def test_sensor_measure_with_a_phase_bound_equals_intensities():
    system = paper_system()
    sensor = system.sensor(0.6)
    phase = (np.random.default_rng(9).normal(size=sensor.n_pupil) * 2).astype(np.float32)
    out = np.empty((2, sensor.n_sub))
    sensor.measure(phase, out, phase_max=2 * float(np.abs(phase).max()))  # a bound
    np.testing.assert_array_equal(out, sensor.intensities(phase))
