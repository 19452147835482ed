"""`curvao loop` on the tiny test system."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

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


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--gain", "2.5"], "loop.gain"),
        (["--gain", "0.5", "--magnitude", "-10"], "source.magnitude"),
        (["--gain", "0.5", "--seeing", "-1"], "--seeing"),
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
