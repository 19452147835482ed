"""Compiled kernels against NumPy, and the compiled sensor against the array-module path."""

from __future__ import annotations

import numpy as np
import pytest

from curvao import kernels
from curvao.loop import strehl_on_axis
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
    from curvao.wfs import make_curvature_sensor

    system = paper_system()
    g = system.geometry
    w = system.cfg["wfs"]
    args = (system.pupil, g["dx"], float(w["wavelength_m"]), g["focal_length"], defocus)
    kw = dict(
        rings=g["rings"],
        r_inner_m=g["r_inner"],
        r_outer_m=g["r_outer"],
        outer_collection_radius=float(w["outer_collection_radius"]),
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


def test_pupil_window_matches_screen_window_path():
    """The compiled moving-screen phase equals the screen_window path (float64 screen),
    also across the screen's column edge."""
    import dataclasses

    from curvao.simulate import turbulence_sequence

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
