"""FFT engines: FFTW against scipy.fft, kept wisdom, determinism across processes."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from curvao.compute import fft


@pytest.mark.parametrize("backend", ["fftw", "scipy"])
@pytest.mark.parametrize("n", [96, 120])
def test_engine_matches_numpy_fft(backend, n):
    rng = np.random.default_rng(3)
    eng = fft.FresnelFFT(n, backend=backend)
    x = (rng.standard_normal((n, n)) + 1j * rng.standard_normal((n, n))).astype(np.complex64)
    eng.field[...] = x
    spec = eng.forward().copy()
    ref = np.fft.fft2(x.astype(np.complex128))
    assert np.abs(spec - ref).max() < 1e-5 * np.abs(ref).max()
    assert np.array_equal(eng.planes[0], spec)  # the spectrum lands in the first plane
    y = rng.standard_normal((2, n, n)) + 1j * rng.standard_normal((2, n, n))
    eng.planes[...] = y
    back = eng.inverse()
    ref_inv = np.fft.ifft2(y, axes=(1, 2)) * n * n  # the engine does not normalise
    assert np.abs(back - ref_inv).max() < 1e-5 * np.abs(ref_inv).max()


def test_backend_names(monkeypatch):
    monkeypatch.setenv("CURVAO_FFT", "scipy")
    assert fft.backend_name() == "scipy"
    assert fft.FresnelFFT(64).backend == "scipy"
    monkeypatch.setenv("CURVAO_FFT", "mkl")
    with pytest.raises(ValueError, match=r"CURVAO_FFT='mkl'.*auto, fftw, scipy"):
        fft.backend_name()
    monkeypatch.setenv("CURVAO_FFT", "auto")
    monkeypatch.setenv("CURVAO_FFTW_PLANNER", "quick")
    with pytest.raises(ValueError, match="CURVAO_FFTW_PLANNER='quick'"):
        fft.FresnelFFT(64, backend="fftw")


def test_wisdom_is_written_and_malformed_file_is_named(tmp_path, monkeypatch):
    path = tmp_path / "w.json"
    monkeypatch.setenv("CURVAO_FFTW_WISDOM", str(path))
    fft.FresnelFFT(72, backend="fftw")
    doc = json.loads(path.read_text())
    assert doc["machine"] == fft.machine_key() and len(doc["wisdom"]) == 3
    path.write_text("{not json")
    with pytest.raises(ValueError, match=r"w\.json is malformed"):
        fft.FresnelFFT(80, backend="fftw")


_CHILD = """
import hashlib, sys
import numpy as np
from curvao.compute.fft import FresnelFFT
n = int(sys.argv[1])
eng = FresnelFFT(n, backend="fftw")
rng = np.random.default_rng(0)
eng.field[...] = np.exp(1j * rng.standard_normal((n, n)))
s = eng.forward()
eng.planes[1] = s * s
print(hashlib.sha256(eng.inverse().tobytes()).hexdigest())
"""


def test_processes_sharing_wisdom_give_identical_bits(tmp_path):
    """Plans are timed (FFTW_MEASURE), but a second process reuses the first one's."""
    env = {
        "CURVAO_FFTW_WISDOM": str(tmp_path / "w.json"),
        "CURVAO_FFTW_PLANNER": "measure",
        "PATH": "/usr/bin:/bin",
    }
    run = [sys.executable, "-c", _CHILD, "150"]
    first = subprocess.run(run, env=env, capture_output=True, text=True, check=True)
    second = subprocess.run(run, env=env, capture_output=True, text=True, check=True)
    assert first.stdout.strip() == second.stdout.strip() != ""


def test_scipy_and_fftw_sensors_agree(monkeypatch):
    """The same fields through both engines: signals equal to float32 rounding."""
    from curvao.wfs.curvature import make_curvature_sensor

    m, dx = 64, 0.125
    yy, xx = np.indices((m, m)) - m // 2
    pupil = np.hypot(xx, yy) * dx <= 3.95
    kw = dict(
        dx_m=dx,
        wavelength_m=0.5e-6,
        focal_length_m=7.9 * 14,
        defocus_m=0.6,
        rings=(8, 16),
        r_inner_m=0.6,
        r_outer_m=3.95,
        outer_collection_radius=1.6,
    )
    phase = np.random.default_rng(1).standard_normal((3, int(pupil.sum())))
    monkeypatch.setenv("CURVAO_FFT", "fftw")
    a = make_curvature_sensor(pupil, **kw).signal(phase)
    monkeypatch.setenv("CURVAO_FFT", "scipy")
    b = make_curvature_sensor(pupil, **kw).signal(phase)
    assert np.abs(a).max() > 1e-3
    assert np.abs(a - b).max() < 1e-5


@pytest.mark.parametrize("backend", ["scipy", "fftw"])
def test_plan_grids_plans_each_size_once_and_times_it(backend, tmp_path, monkeypatch):
    if backend == "fftw":
        pytest.importorskip("pyfftw")
    monkeypatch.setenv("CURVAO_FFT", backend)
    monkeypatch.setenv("CURVAO_FFTW_WISDOM", str(tmp_path / "wisdom.json"))
    monkeypatch.setenv("CURVAO_FFTW_PLANNER", "measure")
    records = fft.plan_grids([64, 48, 64], repeats=3)
    assert [r["grid"] for r in records] == [48, 64]
    assert all(r["transform_ms"] > 0 and r["planning_s"] >= 0 for r in records)
    if backend == "fftw":
        # the plans are kept: the wisdom file holds them, and a second call plans nothing new
        before = (tmp_path / "wisdom.json").read_text()
        fft.plan_grids([64, 48], repeats=1)
        assert (tmp_path / "wisdom.json").read_text() == before


@pytest.mark.parametrize("backend", ["scipy", "fftw"])
def test_timing_an_engine_between_measurements_changes_nothing(backend, monkeypatch):
    """time_iteration leaves the field zero, so a sensor measures the same bits after it."""
    if backend == "fftw":
        pytest.importorskip("pyfftw")
    from curvao.wfs.curvature import make_curvature_sensor

    monkeypatch.setenv("CURVAO_FFT", backend)
    m, dx = 64, 0.125
    yy, xx = np.indices((m, m)) - m // 2
    pupil = np.hypot(xx, yy) * dx <= 3.95
    s = make_curvature_sensor(pupil, dx, 0.5e-6, 7.9 * 14, 0.6, (8, 16), 0.6, 3.95, 1.6)
    phase = np.random.default_rng(2).standard_normal(int(pupil.sum())).astype(np.float32)
    before = np.empty((2, s.n_sub))
    after = np.empty((2, s.n_sub))
    s.measure(phase, before)
    seconds = s.fft_engine.time_iteration(repeats=3, warmup=1)
    assert seconds > 0
    assert not s.fft_engine.field.any()
    s.measure(phase, after)
    np.testing.assert_array_equal(after, before)
    with pytest.raises(ValueError, match="repeats"):
        s.fft_engine.time_iteration(repeats=0)
