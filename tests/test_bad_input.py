"""Bad input is refused before any computation, and real seeing-monitor nights load.

Covers: the seeing-file policy for the irregularities of real DIMM/MASS nights (repeated
stamps, lines out of order, missing values, gaps, dates that do not advance at midnight,
comment encodings); seeing files and the screen file checked by ``validate_config``;
NaN and infinity in every numeric key; screens too short for their run; cross-key limits
of the read-out delay and the Sec. 4 windows.
"""

from __future__ import annotations

import copy
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from curvao import config as C
from curvao.atmosphere import seeing_files
from curvao.atmosphere.phase_screens import screen_window
from curvao.atmosphere.screen_files import load_screen
from curvao.atmosphere.seeing_files import SeeingFileError
from test_config import _error, _with

REPO = Path(__file__).resolve().parents[1]
DEFAULT = REPO / "config" / "config.yaml"
TEST = REPO / "config" / "test.yaml"
DATA = Path(__file__).parent / "data"

SeeingFileWarning = seeing_files.SeeingFileWarning


@pytest.fixture(scope="module")
def paper() -> dict:
    return C.load_config(DEFAULT)


@pytest.fixture(scope="module")
def small() -> dict:
    return C.load_config(DEFAULT, TEST)


def _refusal(cfg: dict) -> str:
    message = _error(cfg)
    assert "\n" not in message
    return message


def _warned(record, words: str) -> str:
    """The one recorded seeing-file warning containing ``words``."""
    found = [str(w.message) for w in record if words in str(w.message)]
    assert len(found) == 1, [str(w.message) for w in record]
    return found[0]


# ---------------------------------------------------------------------------------------
# seeing files: the irregularities of real nights are read, with a warning
# ---------------------------------------------------------------------------------------


def test_irregular_night_is_read_with_one_warning_per_irregularity():
    path = DATA / "mkwc_dimm_irregular.dat"
    with pytest.warns(SeeingFileWarning) as record:
        t, s = seeing_files.read_seeing_file(path)
    # from the file: 05:20:30 + 2 min steps; 05:26:30 twice (0.58, 0.62 -> mean 0.60);
    # 05:30:30 written after 05:32:30; 05:34:30 has no value; then 06:16:30 ...
    expected_t = [0, 120, 240, 360, 480, 600, 720, 960, 3360, 3480, 3600]
    expected_s = [0.52, 0.55, 0.49, 0.60, 0.66, 0.69, 0.71, 0.64, 0.80, 0.77, 0.75]
    np.testing.assert_allclose(t, expected_t, rtol=0, atol=1e-6)
    np.testing.assert_allclose(s, expected_s, rtol=0, atol=1e-12)
    assert all(issubclass(w.category, SeeingFileWarning) for w in record)
    assert len(record) == 4
    assert "lines 10, 11" in _warned(record, "repeated")
    assert "line 14" in _warned(record, "order")
    assert "line 15" in _warned(record, "no seeing value")
    assert "line 17" in _warned(record, "gap")
    for w in record:
        assert str(path) in str(w.message)


def test_repeated_stamp_deep_in_a_night_is_averaged(tmp_path):
    # a night with 01:26:30 twice (0.57" and 0.61") at lines 67 and 68
    lines = [f"2010 05 12 01 {m:02d} 30 0.50" for m in range(26)]
    lines += ["2010 05 12 01 26 30 0.57", "2010 05 12 01 26 30 0.61"]
    lines += [f"2010 05 12 01 {m:02d} 30 0.52" for m in range(27, 40)]
    path = tmp_path / "night.dat"
    path.write_text("#\n" * 40 + "\n".join(lines) + "\n")
    with pytest.warns(SeeingFileWarning, match=r"lines 67, 68") as record:
        t, s = seeing_files.read_seeing_file(path)
    assert len(record) == 1
    assert t.size == 40 and np.all(np.diff(t) == 60.0)
    assert s[26] == pytest.approx(0.59, abs=1e-12)


def test_several_repeats_and_triplicates(tmp_path):
    path = tmp_path / "d.dat"
    path.write_text(
        "2009 10 01 05 20 00 0.50\n2009 10 01 05 20 00 0.60\n2009 10 01 05 20 00 0.70\n"
        "2009 10 01 05 21 00 0.40\n2009 10 01 05 22 00 0.30\n2009 10 01 05 22 00 0.50\n"
    )
    with pytest.warns(SeeingFileWarning, match=r"lines 1, 2, 3, 5, 6"):
        t, s = seeing_files.read_seeing_file(path)
    np.testing.assert_allclose(t, [0.0, 60.0, 120.0])
    np.testing.assert_allclose(s, [0.6, 0.4, 0.4], rtol=0, atol=1e-12)


def test_missing_value_markers_are_skipped(tmp_path):
    markers = ["nan", "NaN", "---", "-", "NA", "n/a", "null"]
    lines = [f"2009 10 01 05 {2 * k:02d} 00 {m}" for k, m in enumerate(markers)]
    path = tmp_path / "d.dat"
    path.write_text("\n".join([*lines, "2009 10 01 05 30 00 0.70", "2009 10 01 05 32 00 x"]))
    with pytest.raises(SeeingFileError, match=r"line 9: seeing 'x' is not a number"):
        seeing_files.read_seeing_file(path)  # anything else is an error
    path.write_text("\n".join([*lines, "2009 10 01 05 30 00 0.70", "2009 10 01 05 31 00 0.8"]))
    with pytest.warns(SeeingFileWarning, match=r"7 sample\(s\) .* at lines 1, 2, 3, 4, 5, 6, 7,"):
        time_s, values = seeing_files.read_seeing_file(path)
    assert time_s.tolist() == [0.0, 60.0] and values.tolist() == [0.7, 0.8]


def test_csv_empty_cell_is_a_missing_value_and_unsorted_rows_are_sorted(tmp_path):
    path = tmp_path / "s.csv"
    path.write_text(
        "time,seeing\n2009-10-01T05:20:00,0.5\n2009-10-01T05:21:00,\n"
        "2009-10-01T05:23:00,0.7\n2009-10-01T05:22:00,0.6\n"
    )
    with pytest.warns(SeeingFileWarning) as record:
        t, s = seeing_files.read_seeing_file(path)
    np.testing.assert_allclose(t, [0.0, 120.0, 180.0])
    np.testing.assert_allclose(s, [0.5, 0.6, 0.7])
    assert "line 3" in _warned(record, "no seeing value")
    assert "line 5" in _warned(record, "order")


def test_a_file_of_missing_values_only_is_refused(tmp_path):
    path = tmp_path / "d.dat"
    path.write_text("2009 10 01 05 20 00 nan\n2009 10 01 05 22 00 ---\n")
    with pytest.raises(SeeingFileError, match="no seeing samples"), pytest.warns(SeeingFileWarning):
        seeing_files.read_seeing_file(path)


def test_date_not_advanced_at_midnight_is_a_day_later(tmp_path):
    # a log that keeps the evening's date after 00:00 UT
    path = tmp_path / "d.dat"
    path.write_text(
        "2009 10 31 23 58 00 0.50\n2009 10 31 23 59 30 0.55\n"
        "2009 10 31 00 01 00 0.60\n2009 10 31 00 02 30 0.65\n"
    )
    with pytest.warns(SeeingFileWarning, match=r"midnight.*line 3") as record:
        t, s = seeing_files.read_seeing_file(path)
    assert len(record) == 1
    np.testing.assert_allclose(t, [0.0, 90.0, 180.0, 270.0], rtol=0, atol=1e-6)
    np.testing.assert_allclose(s, [0.5, 0.55, 0.6, 0.65])


def test_seconds_of_day_wrapping_at_midnight(tmp_path):
    path = tmp_path / "s.csv"
    path.write_text("time_s,seeing\n86280,0.5\n86370,0.6\n60,0.7\n150,0.8\n")
    with pytest.warns(SeeingFileWarning, match=r"midnight.*line 4"):
        t, _ = seeing_files.read_seeing_file(path)
    np.testing.assert_allclose(t, [0.0, 90.0, 180.0, 270.0])


def test_a_sound_night_gives_no_warning(recwarn):
    seeing_files.read_seeing_file(DATA / "mkwc_dimm_sample.dat")  # crosses midnight and month end
    seeing_files.read_seeing_file(DATA / "seeing_sample.csv")
    assert not [w for w in recwarn if issubclass(w.category, SeeingFileWarning)]


# ---------------------------------------------------------------------------------------
# seeing files: values out of range and files that are not text are refused
# ---------------------------------------------------------------------------------------

_GOOD = "2009 10 01 05 20 00 0.50\n2009 10 01 05 22 00 0.60\n"


@pytest.mark.parametrize("value", ["50", "5.01", "1e-300", "0.001"])
def test_seeing_out_of_the_configured_range_names_file_and_line(tmp_path, value):
    path = tmp_path / "d.dat"
    path.write_text(_GOOD + f"2009 10 01 05 24 00 {value}\n")
    with pytest.raises(SeeingFileError) as info:
        seeing_files.read_seeing_file(path)
    assert str(info.value).startswith(f"{path}, line 3: ")
    assert "0.01" in str(info.value) and "5" in str(info.value)


def test_seeing_range_is_the_schema_range():
    lo, hi = seeing_files.SEEING_LIMITS_ARCSEC
    schema = C.load_schema()
    see = schema["properties"]["sweep"]["properties"]["seeing_arcsec"]["properties"]
    spec = schema["properties"]["adaptive"]["properties"]["scenarios"]["additionalProperties"]
    keys = ("start_arcsec", "stop_arcsec", "low_arcsec", "high_arcsec")
    for sub in (see["start"], see["stop"], *(spec["properties"][k] for k in keys)):
        assert (sub["minimum"], sub["maximum"]) == (lo, hi)


def test_utf16_file_names_file_and_line(tmp_path):
    path = tmp_path / "d.dat"
    path.write_bytes(_GOOD.encode("utf-16"))
    with pytest.raises(SeeingFileError, match=r"line 1: .*UTF-16") as info:
        seeing_files.read_seeing_file(path)
    assert str(path) in str(info.value)
    path.write_bytes(_GOOD.encode("utf-16-le"))  # no byte-order mark: NUL bytes
    with pytest.raises(SeeingFileError, match=r"line 1: .*(NUL|binary)"):
        seeing_files.read_seeing_file(path)


def test_binary_file_names_file_and_line(tmp_path):
    path = tmp_path / "d.dat"
    np.save(path.with_suffix(".npy"), np.ones(50))
    path.write_bytes(path.with_suffix(".npy").read_bytes())
    with pytest.raises(SeeingFileError, match=r"d\.dat, line 1: .*(binary|UTF-8)"):
        seeing_files.read_seeing_file(path)
    path.write_bytes(_GOOD.encode() + b"\x00\x01\x02\n")
    with pytest.raises(SeeingFileError, match=r"line 3: .*binary"):
        seeing_files.read_seeing_file(path)


def test_latin1_degree_sign_in_a_comment_is_accepted_but_not_in_data(tmp_path):
    path = tmp_path / "d.dat"
    path.write_bytes(b"# DIMM at 30\xb0 zenith distance\n" + _GOOD.encode())
    _, s = seeing_files.read_seeing_file(path)
    np.testing.assert_allclose(s, [0.5, 0.6])
    path.write_bytes(_GOOD.encode() + b"2009 10 01 05 24 00 0.5\xb0\n")
    with pytest.raises(SeeingFileError, match=r"line 3: .*UTF-8"):
        seeing_files.read_seeing_file(path)
    csv = tmp_path / "s.csv"
    csv.write_bytes(b"time,seeing (\xb0)\n0,0.5\n")
    with pytest.raises(SeeingFileError, match=r"s\.csv, line 1: .*UTF-8"):
        seeing_files.read_seeing_file(csv)


# ---------------------------------------------------------------------------------------
# seeing files in the configuration
# ---------------------------------------------------------------------------------------


def _file_scenario(small: dict, path, steps: int = 3, mode: str = "index") -> dict:
    spec = {
        "sequence": "file", "path": str(path), "format": "auto", "mode": mode,
        "steps": steps, "initial_seeing_arcsec": None, "magnitudes": [5.0], "figure": None,
    }  # fmt: skip
    return _with(small, {"adaptive": {"scenarios": {"recorded": spec}}})


def test_validation_reads_the_seeing_file(small, tmp_path):
    path = tmp_path / "dimm.dat"
    path.write_text(_GOOD + "2009 10 01 05 24 00 0.70\n")
    C.validate_config(_file_scenario(small, path))
    path.write_text(_GOOD + "2009 10 01 05 24 00 50\n")
    message = _refusal(_file_scenario(small, path))
    assert "adaptive.scenarios.recorded.path" in message
    assert f"{path}, line 3" in message
    path.write_bytes(b"\x93NUMPY\x01\x00v\x00{'descr': '<f8'}\x00\x00")
    message = _refusal(_file_scenario(small, path))
    assert f"{path}, line 1" in message


def test_validation_maps_the_recording_onto_the_steps(small, tmp_path):
    path = tmp_path / "dimm.dat"
    path.write_text(_GOOD)  # 2 samples, 120 s
    message = _refusal(_file_scenario(small, path, steps=3, mode="index"))
    assert "adaptive.scenarios.recorded" in message and "2 samples" in message
    # mode time: 3 steps of 40 iterations at 200 Hz need 0.4 s of recording
    path.write_text("2009 10 01 05 20 00 0.50\n2009 10 01 05 20 00.3 0.60\n")
    message = _refusal(_file_scenario(small, path, steps=3, mode="time"))
    assert "adaptive.scenarios.recorded" in message and "lasts 0.3 s" in message
    C.validate_config(_file_scenario(small, path, steps=2, mode="time"))


def test_relative_seeing_path_is_taken_from_the_working_directory(small, tmp_path, monkeypatch):
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "dimm.dat").write_text(_GOOD + "2009 10 01 05 24 00 0.70\n")
    cfg = _file_scenario(small, "data/dimm.dat")
    monkeypatch.chdir(tmp_path)
    C.validate_config(cfg)
    monkeypatch.chdir(REPO)
    message = _refusal(cfg)
    assert "adaptive.scenarios.recorded.path" in message and "does not exist" in message
    assert str(REPO) in message


def test_snakemake_dry_run_refuses_a_binary_seeing_file(tmp_path):
    (tmp_path / "data").mkdir()
    np.save(tmp_path / "data" / "dimm.npy", np.ones(100))
    (tmp_path / "data" / "dimm.npy").rename(tmp_path / "data" / "dimm.dat")
    extra = tmp_path / "recorded.yaml"
    spec = {
        "sequence": "file", "path": "data/dimm.dat", "format": "mkwc", "mode": "index",
        "steps": 3, "initial_seeing_arcsec": None, "magnitudes": [5.0], "figure": None,
    }  # fmt: skip
    extra.write_text(yaml.safe_dump({"adaptive": {"scenarios": {"recorded": spec}}}))
    cmd = [
        sys.executable, "-m", "snakemake", "-n", "--snakefile", str(REPO / "Snakefile"),
        "--directory", str(tmp_path), "--configfile", str(TEST), str(extra),
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180, check=False)
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0, out
    assert "adaptive.scenarios.recorded.path" in out and "dimm.dat, line 1" in out, out
    assert "Building DAG" not in out


# ---------------------------------------------------------------------------------------
# NaN and infinity in every numeric key
# ---------------------------------------------------------------------------------------


def _numeric_leaves(value, path=()):
    if isinstance(value, dict):
        for key, sub in value.items():
            yield from _numeric_leaves(sub, (*path, key))
    elif isinstance(value, list):
        for index, sub in enumerate(value):
            yield from _numeric_leaves(sub, (*path, index))
    elif isinstance(value, int | float) and not isinstance(value, bool):
        yield path


_DEFAULT_YAML = yaml.safe_load(DEFAULT.read_text(encoding="utf-8"))
_LEAVES = list(_numeric_leaves(_DEFAULT_YAML))


def _dotted(path) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else part)
    return out


def test_every_numeric_key_is_covered():
    # the keys of config.yaml with a number (list items included)
    assert len(_LEAVES) >= 60
    assert ("loop", "gain") in _LEAVES and ("wfs", "rings", 3) in _LEAVES


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize("path", _LEAVES, ids=[_dotted(p) for p in _LEAVES])
def test_non_finite_value_is_refused_naming_the_key(paper, path, bad):
    cfg = copy.deepcopy(paper)
    node = cfg
    for part in path[:-1]:
        node = node[part]
    node[path[-1]] = bad
    message = _refusal(cfg)
    assert message.startswith(f"config key '{_dotted(path)}': "), message
    assert "finite" in message


def test_nan_seeing_axis_and_gain_grid(paper):
    message = _refusal(_with(paper, {"sweep": {"seeing_arcsec": {"start": math.nan}}}))
    assert message.startswith("config key 'sweep.seeing_arcsec.start': .nan is not allowed")
    message = _refusal(_with(paper, {"atmosphere": {"wind_speed_m_s": math.inf}}))
    assert message.startswith("config key 'atmosphere.wind_speed_m_s': .inf is not allowed")


@pytest.mark.parametrize(
    ("update", "key"),
    [
        ({"bank": {"defocus_m": {"step": 1e-300}}}, "bank.defocus_m.step"),
        ({"bank": {"defocus_m": {"step": 5e-324}}}, "bank.defocus_m.step"),
        ({"sweep": {"gain": {"step": 1e-9}}}, "sweep.gain.step"),
        ({"sweep": {"seeing_arcsec": {"num": 10**12}}}, "sweep.seeing_arcsec.num"),
    ],
)
def test_grids_too_large_to_build_are_refused(paper, update, key):
    message = _refusal(_with(paper, update))
    assert message.startswith(f"config key '{key}'"), message
    assert str(C.MAX_GRID_VALUES) in message


# ---------------------------------------------------------------------------------------
# screens long enough for their run
# ---------------------------------------------------------------------------------------


def _sec3_columns(cfg: dict) -> int:
    """Columns the Sec. 3 run reads: the window's last frame plus its interpolation column."""
    dx = cfg["telescope"]["diameter_m"] / cfg["telescope"]["pupil_pixels"]
    step = cfg["atmosphere"]["wind_speed_m_s"] / (cfg["loop"]["rate_hz"] * dx)
    last = (cfg["loop"]["iterations"] - 1) * step
    return math.floor(last) + cfg["dm"]["influence_pixels"] + 1


@pytest.mark.parametrize(
    "update",
    [{"loop": {"iterations": 40000}}, {"atmosphere": {"screen_pixels": [256, 300]}}],
    ids=["40000-iterations", "300-columns"],
)
def test_sec3_screen_too_short_for_the_run_is_refused(paper, update):
    cfg = _with(paper, update)
    needed = _sec3_columns(cfg)
    assert needed > cfg["atmosphere"]["screen_pixels"][1]
    message = _refusal(cfg)
    assert message.startswith("config key 'atmosphere.screen_pixels[1]'"), message
    assert f">= {needed}" in message
    for key in ("loop.iterations", "loop.rate_hz", "atmosphere.wind_speed_m_s"):
        assert key in message


def test_sec3_limit_is_where_the_window_starts_to_wrap(paper):
    # A screen whose value is its column index: a window that wraps holds a drop.
    cfg = _with(paper, {"loop": {"iterations": 40000}})
    needed = _sec3_columns(cfg)
    dx = cfg["telescope"]["diameter_m"] / cfg["telescope"]["pupil_pixels"]
    last = (40000 - 1) * cfg["atmosphere"]["wind_speed_m_s"] / (1000.0 * dx)
    size = cfg["dm"]["influence_pixels"]
    for cols, wraps in ((needed, False), (needed - 1, True)):
        ramp = np.tile(np.arange(cols, dtype=float), (size, 1))
        window = screen_window(ramp, last, size)
        assert bool(np.any(np.diff(window[0]) < 0)) is wraps
        c = _with(cfg, {"atmosphere": {"screen_pixels": [256, cols]}})
        if wraps:
            _refusal(c)
        else:
            C.validate_config(c)


# ---------------------------------------------------------------------------------------
# the screen file, from its .npy header
# ---------------------------------------------------------------------------------------


def test_screen_file_with_realisations_is_refused(small, tmp_path):
    good = tmp_path / "screen.npy"
    np.save(good, np.zeros((64, 300), dtype=np.float32))
    message = _refusal(_with(small, {"atmosphere": {"screen_file": str(good)}}))
    assert "realizations.count" in message and "screen_file" in message


def test_screen_file_checked_from_its_header_and_data(small, tmp_path):
    small = _with(small, {"realizations": {"count": 1}})  # a file is one screen
    good = tmp_path / "screen.npy"
    np.save(good, np.zeros((64, 300), dtype=np.float32))
    C.validate_config(_with(small, {"atmosphere": {"screen_file": str(good)}}))

    def refused(name: str, content) -> str:
        path = tmp_path / name
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            np.save(path, content, allow_pickle=True)
        message = _refusal(_with(small, {"atmosphere": {"screen_file": str(path)}}))
        assert message.startswith("config key 'atmosphere.screen_file'"), message
        assert str(path) in message
        return message

    assert "does not exist" in _refusal(
        _with(small, {"atmosphere": {"screen_file": str(tmp_path / "none.npy")}})
    )
    assert "not a NumPy .npy file" in refused("text.npy", b"0.1 0.2 0.3\n")
    assert "not a NumPy .npy file" in refused("empty.npy", b"")
    assert "object" in refused("obj.npy", np.array([{"a": 1}], dtype=object))
    assert "complex" in refused("cplx.npy", np.zeros((64, 300), dtype=complex))
    assert "int64" in refused("int.npy", np.zeros((64, 300), dtype=np.int64))
    assert "1 dimension" in refused("flat.npy", np.zeros(64 * 300))
    assert "(32, 300)" in refused("small.npy", np.zeros((32, 300)))
    np.save(tmp_path / "cut.npy", np.zeros((64, 300)))
    data = (tmp_path / "cut.npy").read_bytes()
    assert "truncated" in refused("cut.npy", data[: len(data) // 2])
    # a file whose header is right and whose data is not: refused before any job too
    bad = np.zeros((64, 300))
    bad[10, 20] = np.nan
    assert "NaN or infinite" in refused("nan.npy", bad)


def test_screen_file_columns_set_the_run_length(small, tmp_path):
    # a wider file than screen_pixels carries a longer run (a file: one realisation)
    cfg = _with(small, {"loop": {"iterations": 20000}, "realizations": {"count": 1}})
    needed = _sec3_columns(cfg)
    assert needed > cfg["atmosphere"]["screen_pixels"][1]
    assert "atmosphere.screen_pixels[1]" in _refusal(cfg)
    wide = tmp_path / "wide.npy"
    np.save(wide, np.zeros((64, needed), dtype=np.float32))
    C.validate_config(_with(cfg, {"atmosphere": {"screen_file": str(wide)}}))
    np.save(wide, np.zeros((64, needed - 1), dtype=np.float32))
    message = _refusal(_with(cfg, {"atmosphere": {"screen_file": str(wide)}}))
    assert "atmosphere.screen_file" in message and f">= {needed}" in message


def test_load_screen_says_what_a_text_file_is(tmp_path):
    path = tmp_path / "text.npy"
    path.write_text("not an array")
    with pytest.raises(ValueError, match=r"not a NumPy \.npy file") as info:
        load_screen(path, (64, 200))
    assert "pickle" not in str(info.value)


# ---------------------------------------------------------------------------------------
# cross-key limits: delay, discard, Sec. 4 windows
# ---------------------------------------------------------------------------------------


def test_delay_must_be_below_the_kept_iterations(paper):
    message = _refusal(_with(paper, {"loop": {"delay_frames": 5000}}))
    assert message.startswith("config key 'loop.delay_frames': 5000 is not allowed"), message
    assert "2950" in message and "loop.discard_iterations" in message
    ok = {"loop": {"delay_frames": 2949}, "adaptive": {"k3": {"iterations": 3300}}}
    C.validate_config(_with(paper, ok))
    message = _refusal(_with(paper, {**ok, "loop": {"delay_frames": 2950}}))
    assert "'loop.delay_frames'" in message


@pytest.mark.parametrize(
    ("update", "key"),
    [
        ({"loop": {"delay_frames": 25}}, "adaptive.k3"),
        ({"loop": {"discard_iterations": 60}}, "adaptive.k3.iterations"),
        ({"adaptive": {"controller": {"start": 120, "window": 20}}}, "controller.start"),
        ({"adaptive": {"controller": {"window": 50, "start": 50}}}, "controller.window"),
    ],
)
def test_sec4_cross_key_limits(small, update, key):
    message = _refusal(_with(small, update))
    assert key in message, message


# ---------------------------------------------------------------------------------------
# One reader of the configuration: Snakemake's run reads it as curvao does
# ---------------------------------------------------------------------------------------


def _dry_run(tmp_path, *args):
    cmd = [
        sys.executable, "-m", "snakemake", "-n", "--snakefile", str(REPO / "Snakefile"),
        "--directory", str(tmp_path), *args,
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180, check=False)
    return proc.returncode, proc.stdout + proc.stderr


def test_snakemake_refuses_a_section_written_twice_in_one_configfile(tmp_path):
    """Snakemake's loader keeps the last of two ``loop:`` sections (the iterations of the
    first were lost); the run refuses the file, naming it, the key and the line."""
    twice = tmp_path / "twice.yaml"
    twice.write_text("loop:\n  iterations: 40\nseed: 3\nloop:\n  gain: 0.3\n")
    code, out = _dry_run(tmp_path, "--configfile", str(TEST), str(twice))
    assert code != 0, out
    assert str(twice) in out and "duplicate key 'loop'" in out and "line 4" in out, out
    assert "Building DAG" not in out


def test_snakemake_config_values_have_their_yaml_types(tmp_path):
    """``--config loop={iterations: 40}``: Snakemake hands the nested 40 over as a string;
    the run reads it as the integer 40, and a bad value is
    refused naming its key."""
    code, out = _dry_run(tmp_path, "--configfile", str(TEST), "--config", "loop={iterations: 40}")
    assert code == 0, out
    code, out = _dry_run(tmp_path, "--configfile", str(TEST), "--config", "loop={iterations: -4}")
    assert code != 0 and "'loop.iterations': -4 is not allowed" in out, out


def test_command_line_values_are_read_as_yaml_scalars():
    from curvao.config import command_line_values

    got = command_line_values(
        {"seed": 7, "loop": {"iterations": "40", "gain": "0.3"},
         "source": {"zero_point": "1.0e+13"}, "atmosphere": {"screen_file": "null"},
         "name": "a: b", "steps": ["0.2", "x"]}
    )  # fmt: skip
    assert got == {
        "seed": 7, "loop": {"iterations": 40, "gain": 0.3}, "source": {"zero_point": 1.0e13},
        "atmosphere": {"screen_file": None}, "name": "a: b", "steps": [0.2, "x"],
    }  # fmt: skip
