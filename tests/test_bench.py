"""``python -m curvao.bench`` still runs, and its baseline computes the same physics."""

from __future__ import annotations

import json

import numpy as np
import pytest

from curvao import bench
from curvao.compute.fft import FFTProbe
from curvao.pipeline.runner.loop_runs import run_loop, run_loops
from paper_system import paper_bank_entry, paper_system


def test_bench_loop_keys_and_baseline_agreement(tmp_path, capsys):
    out = tmp_path / "bench.json"
    argv = ["--json", "--iterations", "20", "--baseline-iterations", "5"]
    assert bench.main([*argv, "--sweep-iterations", "0", "--output", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(out.read_text())
    for key in ("iter_per_s", "fft_seconds_per_iter", "lockstep_loop_iter_per_s", "peak_rss_mb"):
        assert printed[key] > 0, key
    assert printed["overhead_ratio"] > 1.0  # the FFTs are part of the iteration
    lo, hi = printed["fft_seconds_per_iter_range"]
    assert 0 < lo <= printed["fft_seconds_per_iter"] <= hi
    assert printed["lockstep_fft_seconds_per_iter"] > 0
    # the floor counts only the transforms as the loop meets them and the mirror product
    floor = (
        printed["fft_in_loop_ratio"]
        + printed["mirror_seconds_alone"] / printed["fft_seconds_per_iter"]
    )
    assert printed["overhead_floor_ratio"] == pytest.approx(floor)
    assert 0 < printed["mirror_seconds_alone"] < 1.0
    # noise-free, the plain NumPy loop and curvao's give the same Strehl series
    assert printed["baseline_max_strehl_difference"] < 1e-5


def test_mirror_seconds_alone_times_the_loops_product(monkeypatch):
    """It times :func:`curvao.control.loop.mirror_phases` on the given matrix, cast to
    float32, and returns the median. The product is replaced by one of known duration (a
    sleep proportional to the pupil pixels): timing the real product made the test depend
    on the machine's load (with other processes busy, OpenBLAS's threads made a 20 times
    larger product take as long, 8 ms, as the small one)."""
    import time

    from curvao.control import loop

    seen = []

    def product(volts, ppv, out):
        seen.append((ppv.dtype, ppv.shape, volts.shape))
        time.sleep(ppv.shape[1] * 5e-8)  # 1 ms per 20 000 pixels
        return out

    monkeypatch.setattr(loop, "mirror_phases", product)
    small = np.zeros((80, 20_000))
    large = np.zeros((80, 400_000))
    t_small = bench.mirror_seconds_alone(small, repeats=5)
    t_large = bench.mirror_seconds_alone(large, repeats=5)
    assert {dtype for dtype, _, _ in seen} == {np.dtype(np.float32)}
    assert {shape for _, shape, _ in seen} == {small.shape, large.shape}
    assert all(volts == (1, 80) for _, _, volts in seen)
    assert len(seen) == 2 * (5 + 1)  # one warm-up call each
    assert 1e-3 <= t_small < 20e-3 <= t_large


def test_fft_probe_leaves_the_loops_numbers_unchanged():
    """Bursts of FFT timing between iterations (photon noise, compiled path, one loop and
    a lockstep pair) leave every Strehl and rms value bit for bit as without them."""
    system = paper_system()
    cm = paper_bank_entry(0.6)["command_matrix"].values
    sensor = system.sensor(0.6)
    kw = dict(iterations=30, sensor=sensor)
    plain = run_loop(system, cm, 0.8, 0.6, 0.5, **kw)
    probe = FFTProbe(sensor.fft_engine, every=7, repeats=2)
    probed = run_loop(system, cm, 0.8, 0.6, 0.5, progress=probe, **kw)
    assert len(probe.samples) == 4 and probe.spent > 0  # after iterations 7, 14, 21, 28
    np.testing.assert_array_equal(probed.strehl_series, plain.strehl_series)
    np.testing.assert_array_equal(probed.residual_rms, plain.residual_rms)
    lo, hi = probe.spread()
    assert 0 < lo <= probe.seconds() <= hi
    pair = run_loops(system, cm, 0.8, 0.6, [0.3, 0.6], **kw)
    probe = FFTProbe(sensor.fft_engine, every=10, repeats=2)
    pair_probed = run_loops(system, cm, 0.8, 0.6, [0.3, 0.6], progress=probe, **kw)
    assert len(probe.samples) == 3
    for a, b in zip(pair, pair_probed, strict=True):
        np.testing.assert_array_equal(a.strehl_series, b.strehl_series)
        np.testing.assert_array_equal(a.mirror_variance, b.mirror_variance)


def test_fft_probe_refuses_bad_settings():
    with pytest.raises(ValueError, match="every"):
        FFTProbe(None, every=0)
    with pytest.raises(RuntimeError, match="no burst"):
        FFTProbe(None).seconds()
