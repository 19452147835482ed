"""``python -m curvao.bench`` still runs, and its baseline computes the same physics."""

from __future__ import annotations

import json

from curvao import bench


def test_bench_loop_keys_and_baseline_agreement(tmp_path, capsys):
    out = tmp_path / "bench.json"
    argv = ["--json", "--iterations", "20", "--baseline-iterations", "5"]
    assert bench.main([*argv, "--sweep-iterations", "0", "--output", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(out.read_text())
    for key in ("iter_per_s", "fft_seconds_per_iter", "lockstep_loop_iter_per_s", "peak_rss_mb"):
        assert printed[key] > 0, key
    assert printed["overhead_ratio"] > 1.0  # the FFTs are part of the iteration
    # noise-free, the plain NumPy loop and curvao's give the same Strehl series
    assert printed["baseline_max_strehl_difference"] < 1e-5
