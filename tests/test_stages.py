"""The loop's stage clock: what it books, and that it leaves the loop's numbers alone."""

from __future__ import annotations

import time

import numpy as np
import pytest

from curvao.compute import lapclock
from curvao.compute.lapclock import STAGES, StageClock
from curvao.pipeline.runner.loop_runs import run_loop, run_loops
from paper_system import paper_bank_entry, paper_system

SENSOR_STAGES = {"field", "fft_forward", "split", "fft_inverse", "collect"}


def test_laps_book_the_time_since_the_previous_lap(monkeypatch):
    ticks = iter([10.0, 11.0, 13.0, 20.0, 26.0, 30.0])
    monkeypatch.setattr(lapclock.time, "perf_counter", lambda: next(ticks))
    clock = StageClock()  # 10
    clock.lap("mirror")  # 11: 1 s
    clock.lap("fft_forward")  # 13: 2 s
    clock.start()  # 20: the 7 s in between are booked to nothing
    clock.lap("mirror")  # 26: 6 s more
    clock.lap("custom")  # 30: 4 s
    assert clock.seconds == {"mirror": 7.0, "fft_forward": 2.0, "custom": 4.0}
    assert clock.total() == 13.0
    per = clock.per_iteration(2)
    assert list(per) == ["mirror", "fft_forward", "custom"]  # STAGES order, others last
    assert per["mirror"] == 3.5
    with pytest.raises(ValueError, match="iterations"):
        clock.per_iteration(0)
    clock.take_off("custom", 1.5)
    clock.take_off("fft_forward", 5.0)  # never below zero
    assert clock.seconds["custom"] == 2.5 and clock.seconds["fft_forward"] == 0.0


def test_stage_clock_books_every_stage_and_leaves_the_numbers_unchanged():
    """Compiled path with photon noise, one loop and a lockstep pair: the same bits with
    and without the clock; every stage booked, and no more than the loop's wall time."""
    system = paper_system()
    cm = paper_bank_entry(0.6)["command_matrix"].values
    sensor = system.sensor(0.6)
    kw = dict(iterations=30, sensor=sensor)
    plain = run_loop(system, cm, 0.8, 0.6, 0.5, **kw)
    clock = StageClock()
    t0 = time.perf_counter()
    timed = run_loop(system, cm, 0.8, 0.6, 0.5, clock=clock, **kw)
    wall = time.perf_counter() - t0
    np.testing.assert_array_equal(timed.strehl_series, plain.strehl_series)
    np.testing.assert_array_equal(timed.residual_rms, plain.residual_rms)
    np.testing.assert_array_equal(timed.mirror_variance, plain.mirror_variance)
    assert set(clock.seconds) == set(STAGES)
    assert all(s >= 0 for s in clock.seconds.values())
    assert 0 < clock.total() <= wall
    # the stages are told apart: two 400^2 transforms outlast the Strehl's one sum
    assert clock.seconds["fft_inverse"] > clock.seconds["strehl"]

    pair = run_loops(system, cm, 0.8, 0.6, [0.3, 0.6], **kw)
    clock = StageClock()
    pair_timed = run_loops(system, cm, 0.8, 0.6, [0.3, 0.6], clock=clock, **kw)
    for a, b in zip(pair, pair_timed, strict=True):
        np.testing.assert_array_equal(a.strehl_series, b.strehl_series)
        np.testing.assert_array_equal(a.residual_rms, b.residual_rms)
    assert set(clock.seconds) == set(STAGES)


def test_array_module_sensor_books_its_stages():
    """The NumPy/CuPy-style sensor books the same five stages, with the same result."""
    from curvao.wfs.curvature import make_curvature_sensor

    system = paper_system()
    g = system.geometry
    w = system.settings.wfs
    plain = make_curvature_sensor(
        system.pupil,
        g["dx"],
        w.wavelength_m,
        g["focal_length"],
        1.0,
        rings=g["rings"],
        r_inner_m=g["r_inner"],
        r_outer_m=g["r_outer"],
        outer_collection_radius=w.outer_collection_radius,
        compiled=False,
    )
    phase = np.random.default_rng(5).normal(size=(3, plain.n_pupil))
    clock = StageClock()
    timed = plain.intensities(phase, clock=clock)
    np.testing.assert_array_equal(timed, plain.intensities(phase))
    assert set(clock.seconds) == SENSOR_STAGES
