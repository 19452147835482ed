"""The published paper-scale run (published/paper) replayed with the code at hand.

A few loops of the published sweep (or, until it is merged, of one published sweep part),
picked at random among the cheapest Fresnel grid on every run, are recomputed from the
published configuration and compared with the published values, and so is one loop of the
published k3 stage: bit for bit where the code (package tree), the kind of CPU and the FFT
plans are those of the run, else within :data:`curvao.release.replay.CROSS_MACHINE_RTOL`.
Each test is skipped until the run directory holds a store it replays.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from curvao.release.replay import replay_k3, replay_sweep, verify

RUN = Path(__file__).resolve().parents[1] / "published" / "paper"


@pytest.mark.slow
def test_published_sweep_replays():
    """The merged sweep once it is published; until then, one published part at random
    (one task: a part holds one seeing value)."""
    if (RUN / "sweep.zarr").exists():
        loops, exact = replay_sweep(RUN, tasks=2, gains_per_task=4)
    else:
        parts = sorted((RUN / "parts" / "sweep").glob("realization_*/seeing_*.zarr"))
        if not parts:
            pytest.skip(f"no published sweep or sweep part yet ({RUN}; see docs/publishing.md)")
        part = parts[np.random.default_rng().integers(len(parts))]
        print(f"replaying {part.relative_to(RUN)}")
        loops, exact = replay_sweep(RUN, tasks=1, gains_per_task=4, sweep=part)
    print(verify(loops, exact))


@pytest.mark.slow
def test_published_k3_loop_replays():
    if not (RUN / "k3.zarr").exists():
        pytest.skip(f"no published k3 stage yet ({RUN / 'k3.zarr'}; see docs/publishing.md)")
    loops, exact = replay_k3(RUN)
    print(verify(loops, exact))
