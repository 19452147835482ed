"""What a stage says it will cost before it starts, and how long it has left as it goes."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from curvao.config import load_settings
from curvao.pipeline.adaptive import tasks as section4_tasks
from curvao.pipeline.runner.tasks import eta_text, fft_floor_seconds
from curvao.pipeline.sweep import tasks as sweep
from curvao.system import fresnel_grids

REPO = Path(__file__).resolve().parents[1]
CONFIGS = (REPO / "config" / "config.yaml", REPO / "config" / "test.yaml")


def _plans(path, timing_ms: dict[int, float]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    grids = [{"grid": n, "planning_s": 0.1, "transform_ms": t} for n, t in timing_ms.items()]
    path.write_text(json.dumps({"grids": grids}))


def test_fft_floor_is_the_recorded_transform_time_of_every_iteration(tmp_path):
    plans = tmp_path / "fft_plans.json"
    _plans(plans, {384: 1.5, 640: 6.0})
    # 2e5 iterations at 1.5 ms and 1e5 at 6 ms: 900 s of transforms, on 3 workers 300 s
    assert fft_floor_seconds({384: 200_000, 640: 100_000}, 3, plans) == pytest.approx(300.0)
    assert fft_floor_seconds({384: 10}, 0, plans) == pytest.approx(0.015)  # one worker at least
    assert fft_floor_seconds({512: 10}, 1, plans) is None  # a grid without a timing
    assert fft_floor_seconds({384: 10}, 1, tmp_path / "missing.json") is None
    plans.write_text("{not json")
    assert fft_floor_seconds({384: 10}, 1, plans) is None


def test_eta_is_the_mean_rate_so_far_times_the_tasks_left():
    assert eta_text(1, 4, 30.0) == ", eta 90 s"
    assert eta_text(3, 4, 30.0) == ", eta 10 s"
    assert eta_text(4, 4, 30.0) == "" and eta_text(0, 4, 0.0) == ""


def test_sweep_and_section4_lines_add_the_fft_floor_where_plans_are_recorded(tmp_path, monkeypatch):
    settings = load_settings(*CONFIGS)
    grids = fresnel_grids(settings)
    d = float(sorted(grids)[0])
    monkeypatch.chdir(tmp_path)
    without = section4_tasks.describe_loops(settings, [(d, 1000)] * 4, workers=2)
    assert "FFT floor" not in without
    _plans(tmp_path / "results" / "fft_plans.json", {n: 3.6 for n in set(grids.values())})
    line = section4_tasks.describe_loops(settings, [(d, 1000)] * 4, workers=2)
    assert line.startswith(without)
    # 4000 iterations x 3.6 ms / 2 workers = 7.2 s = 0.002 h
    assert line.endswith("; FFT floor 0.00 h on 2 workers (a lower bound)")
    big = section4_tasks.describe_loops(settings, [(d, 2_000_000)] * 4, workers=2)
    assert re.search(r"FFT floor 4\.00 h on 2 workers", big)
    assert "FFT floor" not in section4_tasks.describe_loops(settings, [(d, 10)])  # no workers
    tasks = [(0, 0, 0)] * 100
    cost = sweep.describe_cost(settings, tasks, 2)
    per_task = settings.loop.iterations * settings.sweep.axes()[2].size
    d0 = float(settings.sweep.axes()[1][0])
    floor_h = 100 * per_task * 3.6e-3 / 2 / 3600
    assert f"{grids[d0]} px: {100 * per_task / 1e6:.2f} M" in cost
    assert f"FFT floor {floor_h:.2f} h on 2 workers" in cost
