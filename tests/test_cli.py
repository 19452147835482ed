"""`curvao loop` on the tiny test system."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from curvao.cli import main

REPO = Path(__file__).resolve().parents[1]
CONFIGS = ["--config", str(REPO / "config/config.yaml"), "--config", str(REPO / "config/test.yaml")]


def test_loop_json(tmp_path, capsys):
    code = main(
        [
            "loop",
            "--seeing",
            "0.5",
            "--defocus",
            "0.5",
            "--gain",
            "0.5",
            "--iterations",
            "60",
            "--results",
            str(tmp_path),
            "--json",
            *CONFIGS,
        ]
    )
    assert code == 0
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    for key in ("strehl", "seeing", "defocus", "gain", "iterations"):
        assert key in out
    assert out["iterations"] == 60 and out["gain"] == 0.5
    assert 0.0 < out["strehl"] <= 1.0
    assert "building the system in memory" in captured.err
    assert not (tmp_path / "system.zarr").exists()  # the command never writes stores


def test_same_seed_same_strehl(tmp_path, capsys):
    args = [
        "loop",
        "--seeing",
        "0.8",
        "--defocus",
        "1.0",
        "--gain",
        "0.4",
        "--iterations",
        "40",
        "--results",
        str(tmp_path),
        "--json",
        "--quiet",
        "--seed",
        "3",
        *CONFIGS,
    ]
    main(args)
    a = json.loads(capsys.readouterr().out)["strehl"]
    main(args)
    b = json.loads(capsys.readouterr().out)["strehl"]
    assert a == b


def test_realization_is_the_sweeps_loop_on_that_screen(tmp_path, capsys):
    """``--realization 1`` runs the loop the sweep runs for realisation 1 (its screen and
    its noise stream): the same Strehl as :func:`run_loops` there, and not realisation 0's."""
    from curvao.config import load_settings
    from curvao.control.bank import make_bank_entry
    from curvao.pipeline.runner.loop_runs import run_loops
    from curvao.system import System, for_realization, make_system_dataset

    point = ["--seeing", "0.8", "--defocus", "1.0", "--gain", "0.4", "--iterations", "40"]
    args = ["loop", *point, "--results", str(tmp_path), "--json", "--quiet", *CONFIGS]
    strehl = {}
    for r in (0, 1):
        assert main([*args, "--realization", str(r)]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out["realization"] == r
        strehl[r] = out["strehl"]
    assert strehl[0] != strehl[1]

    settings = load_settings(
        REPO / "config/config.yaml",
        REPO / "config/test.yaml",
        overrides={"loop": {"gain": 0.4, "iterations": 40, "discard_iterations": 39}},
    )
    base = System.from_dataset(make_system_dataset(settings), settings)
    cmat = np.asarray(make_bank_entry(base, settings, 1.0)["command_matrix"].values)
    system = for_realization(base, 1)
    (res,) = run_loops(system, cmat, 0.8, 1.0, [0.4], realization=1)
    assert res.strehl == strehl[1]  # one code path: the same bits


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--gain", "2.5"], "loop.gain"),
        (["--gain", "0.5", "--magnitude", "-10"], "source.magnitude"),
        (["--gain", "0.5", "--seeing", "-1"], "--seeing"),
        (["--gain", "0.5", "--realization", "-1"], "--realization"),
    ],
)
def test_bad_arguments_are_refused(tmp_path, capsys, extra, message):
    args = ["loop", "--seeing", "0.5", "--defocus", "0.5", "--results", str(tmp_path), *CONFIGS]
    code = main(args + extra)
    assert code == 2
    assert message in capsys.readouterr().err


def test_console_script_is_installed():
    out = subprocess.run(
        [sys.executable, "-m", "curvao.cli", "--version"], capture_output=True, text=True
    )
    assert out.returncode == 0 and out.stdout.startswith("curvao ")
