"""Switching between command matrices of the bank during one loop (Sec. 4).

The in-loop defocus adjustment swaps the (sensor, command matrix) pair while the
integrator keeps its voltages. That is safe only if no entry leaves on the mirror a
command that the entry switched to cannot correct. The paper's system at 0.2" seeing is
driven through the two ends of the bank, 0.1 m -> 3.0 m -> 0.1 m, on the turbulence and
photon-noise stream of loops held at 0.1 m and at 3.0 m.
"""

from __future__ import annotations

import numpy as np

from curvao.control.loop import run_closed_loop
from curvao.pipeline.runner.loop_runs import turbulence_sequence
from curvao.system import photon_noise
from paper_system import paper_bank_entry, paper_system

SEGMENT = 150  # iterations at each defocus (0.15 s at the sweep's 1 kHz)
ENDS = (0.1, 3.0)  # the bank's shortest and longest defocus [m]


def test_a_loop_switched_through_the_bank_matches_the_held_loops():
    """0.2", g = 0.5. Mean Strehl over the second half of each segment, measured: held at
    0.1 m 0.934 / 0.939 / 0.939, held at 3.0 m 0.774 / 0.819 / 0.770 (the sensor is less
    sensitive there), switched 0.1 -> 3.0 -> 0.1 m 0.934 / 0.821 / 0.938, and 3.0 -> 0.1
    -> 3.0 m ends at 0.770: each segment within 0.002 of the loop held at its defocus.
    Tolerance 0.01, five times that; the 0.1 m matrix at a condition cap of 1000 broke the
    loop (Strehl < 0.1)."""
    system = paper_system()
    sensors = {l_m: system.sensor(l_m) for l_m in ENDS}
    cmats = {l_m: paper_bank_entry(l_m)["command_matrix"].values for l_m in ENDS}

    def schedule(order):
        def controller(t, _variance):
            if t and t % SEGMENT == 0:
                return sensors[order[t // SEGMENT]], cmats[order[t // SEGMENT]]
            return None

        return controller

    def segment_strehl(order):
        res = run_closed_loop(
            sensors[order[0]],
            cmats[order[0]],
            system.phase_per_volt(),
            turbulence_sequence(system, 0.2),
            0.5,
            len(order) * SEGMENT,
            wavelength_ratio=system.sensing_wavelength / system.science_wavelength,
            noise=photon_noise(system),
            rng=np.random.default_rng(1),
            controller=schedule(order),
            keep_voltages=False,
        )
        series = res.strehl_series.reshape(len(order), SEGMENT)
        return series[:, SEGMENT // 2 :].mean(axis=1)

    held_short = segment_strehl((0.1, 0.1, 0.1))
    held_long = segment_strehl((3.0, 3.0, 3.0))
    switched = segment_strehl((0.1, 3.0, 0.1))
    assert held_short.min() > 0.9 and held_long.min() > 0.7
    assert held_short[1] - held_long[1] > 0.05  # the two entries differ: the test can see a switch
    np.testing.assert_allclose(switched, [held_short[0], held_long[1], held_short[2]], atol=0.01)
