"""Seeing sequences: schedules, random draws, seeing-file reader, resampling onto steps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from curvao.atmosphere import seeing_files, seeing_sequences
from curvao.atmosphere.seeing_files import SeeingFileError

DATA = Path(__file__).parent / "data"


# --------------------------------------------------------------------------------------
# schedules
# --------------------------------------------------------------------------------------


def test_rising_default_is_fig4_choice_14_steps_from_02_to_14():
    values = seeing_sequences.rising_sequence()
    assert values.shape == (14,)
    # 70 s at 200 Hz, a change every 1000 iterations -> 14 steps of 5 s
    assert seeing_sequences.PAPER_N_STEPS * seeing_sequences.PAPER_STEP_S == 70.0
    assert seeing_sequences.PAPER_ITERATIONS_PER_STEP / 200.0 == seeing_sequences.PAPER_STEP_S
    expected = [0.2 + k * 1.2 / 13 for k in range(14)]
    np.testing.assert_allclose(values, expected, rtol=0, atol=1e-14)
    assert values[0] == 0.2 and values[-1] == pytest.approx(1.4, abs=1e-14)
    np.testing.assert_allclose(np.diff(values), 0.0923077, atol=1e-7)


def test_rising_other_ranges_and_one_step():
    np.testing.assert_allclose(seeing_sequences.rising_sequence(1.0, 0.5, 3), [1.0, 0.75, 0.5])
    np.testing.assert_array_equal(seeing_sequences.rising_sequence(0.7, 1.2, 1), [0.7])


def test_stepped_sequence_literal_caption_reading():
    values = seeing_sequences.stepped_sequence()
    assert values.shape == (14,)
    np.testing.assert_allclose(values, [0.2 + 0.05 * k for k in range(14)], atol=1e-14)
    assert values[-1] == pytest.approx(0.85, abs=1e-14)  # cannot reach 1.4"
    np.testing.assert_allclose(seeing_sequences.stepped_sequence(1.0, -0.25, 3), [1.0, 0.75, 0.5])


@pytest.mark.parametrize(
    "call",
    [
        lambda: seeing_sequences.rising_sequence(0.0, 1.4, 14),
        lambda: seeing_sequences.rising_sequence(0.2, -1.0, 14),
        lambda: seeing_sequences.rising_sequence(0.2, 1.4, 0),
        lambda: seeing_sequences.rising_sequence(0.2, 1.4, 2.5),
        lambda: seeing_sequences.stepped_sequence(0.2, -0.05, 5),  # reaches 0
        lambda: seeing_sequences.stepped_sequence(0.2, float("nan"), 5),
        lambda: seeing_sequences.random_sequence(5, 0.5, 0.4, rng=1),
        lambda: seeing_sequences.random_sequence(5, -0.1, 1.8, rng=1),
        lambda: seeing_sequences.random_sequence(5, 0.1, 1.8, rng=1, initial_arcsec=0.0),
        lambda: seeing_sequences.random_sequence(0, 0.1, 1.8, rng=1),
    ],
)
def test_bad_schedule_arguments_raise(call):
    with pytest.raises(ValueError):
        call()


# --------------------------------------------------------------------------------------
# random sequence
# --------------------------------------------------------------------------------------


def test_random_sequence_seeded_and_in_range():
    a = seeing_sequences.random_sequence(14, 0.1, 1.8, rng=12345)
    b = seeing_sequences.random_sequence(14, 0.1, 1.8, rng=np.random.default_rng(12345))
    c = seeing_sequences.random_sequence(14, 0.1, 1.8, rng=12346)
    assert a.shape == (14,)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.all((a >= 0.1) & (a <= 1.8))
    assert len(np.unique(a)) == 14  # continuous draws, no repeats


def test_random_sequence_is_uniform_over_the_interval():
    values = seeing_sequences.random_sequence(40000, 0.1, 1.8, rng=7)
    assert values.min() >= 0.1 and values.max() <= 1.8
    # uniform on [0.1, 1.8]: mean 0.95, sd 1.7/sqrt(12) = 0.4907; mean error sd 0.0025
    assert values.mean() == pytest.approx(0.95, abs=0.01)
    assert values.std() == pytest.approx(1.7 / np.sqrt(12), abs=0.01)
    # each tenth of the interval holds a tenth of the draws (binomial sd 0.0015)
    counts, _ = np.histogram(values, bins=10, range=(0.1, 1.8))
    np.testing.assert_allclose(counts / values.size, 0.1, atol=0.008)
    assert values.min() < 0.1 + 0.001 and values.max() > 1.8 - 0.001


def test_random_sequence_initial_value_replaces_only_the_first_step():
    free = seeing_sequences.random_sequence(14, 0.1, 1.8, rng=3)
    fixed = seeing_sequences.random_sequence(14, 0.1, 1.8, rng=3, initial_arcsec=0.15)
    assert fixed[0] == 0.15
    np.testing.assert_array_equal(fixed[1:], free[1:])


# --------------------------------------------------------------------------------------
# seeing files: good samples
# --------------------------------------------------------------------------------------


def test_mkwc_sample_file():
    path = DATA / "mkwc_dimm_sample.dat"
    assert len(path.read_text().splitlines()) == 30
    t, s = seeing_files.read_seeing_file(path)
    # the sample: 23:30:00 on 31 Oct 2009 + 120 s * k, k = 0..26 without k = 10,
    # crossing midnight and the month end; seeing 0.40 + 0.02 k
    k = np.array([i for i in range(27) if i != 10])
    np.testing.assert_allclose(t, 120.0 * k, rtol=0, atol=1e-6)
    np.testing.assert_allclose(s, 0.40 + 0.02 * k, rtol=0, atol=1e-12)
    assert t.dtype == float and s.dtype == float
    # the same with the format named explicitly
    t2, s2 = seeing_files.read_seeing_file(str(path), fmt="dimm")
    np.testing.assert_array_equal(t2, t)
    np.testing.assert_array_equal(s2, s)


def test_mkwc_comments_blank_lines_and_fractional_seconds(tmp_path):
    path = tmp_path / "mass.txt"
    path.write_text(
        "\n# MASS seeing\n   \n2012 02 28 23 59 59.5 0.31\n  # indented comment\n"
        "2012 02 29 00 00 01 0.29\n\t2012\t03\t01\t00\t00\t01\t0.5\n"
    )
    t, s = seeing_files.read_seeing_file(path)
    # 2012 is a leap year: 29 Feb exists, 1 Mar 00:00:01 is 86400 s after 29 Feb
    np.testing.assert_allclose(t, [0.0, 1.5, 1.5 + 86400.0], rtol=0, atol=1e-6)
    np.testing.assert_allclose(s, [0.31, 0.29, 0.5])


def test_csv_sample_with_iso_timestamps():
    t, s = seeing_files.read_seeing_file(DATA / "seeing_sample.csv")
    # 23:58:00, 23:59:30, 00:01:00, 00:05:15, 00:06:15 -> 0, 90, 180, 435, 495 s
    np.testing.assert_allclose(t, [0.0, 90.0, 180.0, 435.0, 495.0], rtol=0, atol=1e-6)
    np.testing.assert_allclose(s, [0.62, 0.70, 0.55, 1.05, 0.90])
    # another column chosen by its exact header name
    _, mass = seeing_files.read_seeing_file(DATA / "seeing_sample.csv", seeing_column="MASS_arcsec")
    np.testing.assert_allclose(mass, [0.41, 0.45, 0.38, 0.80, 0.66])


def test_csv_with_seconds_and_other_headers(tmp_path):
    path = tmp_path / "run.txt"  # no .csv suffix: detected by the comma
    path.write_text("Seeing [arcsec], Time (s), note\n0.5, 100, a\n0.6, 105.5, b\n0.8, 130, c\n")
    t, s = seeing_files.read_seeing_file(path)
    np.testing.assert_allclose(t, [0.0, 5.5, 30.0])
    np.testing.assert_allclose(s, [0.5, 0.6, 0.8])


@pytest.mark.parametrize("time_header", ["time", "TIME_S", "t", "datetime", "UTC", "time_sec"])
def test_csv_time_header_names(tmp_path, time_header):
    path = tmp_path / "s.csv"
    path.write_text(f"{time_header},seeing_arcsec\n0,1.0\n2,1.1\n")
    t, s = seeing_files.read_seeing_file(path)
    np.testing.assert_allclose(t, [0.0, 2.0])
    np.testing.assert_allclose(s, [1.0, 1.1])


def test_csv_iso_timestamps_with_offsets_and_spaces(tmp_path):
    path = tmp_path / "s.csv"
    path.write_text(
        "time,seeing\n"
        "2009-11-01 00:30:00,0.7\n"  # no offset: UTC
        "2009-11-01T10:31:00+10:00,0.8\n"  # 00:31 UTC
        "2009-10-31T14:32:30-10:00,0.9\n"  # HST: 00:32:30 UTC
    )
    t, _ = seeing_files.read_seeing_file(path)
    np.testing.assert_allclose(t, [0.0, 60.0, 150.0], rtol=0, atol=1e-6)


def test_single_sample_file(tmp_path):
    path = tmp_path / "one.dat"
    path.write_text("2009 10 01 05 23 45 0.55\n")
    t, s = seeing_files.read_seeing_file(path)
    np.testing.assert_array_equal(t, [0.0])
    np.testing.assert_array_equal(s, [0.55])


# --------------------------------------------------------------------------------------
# seeing files: malformed
# --------------------------------------------------------------------------------------

_GOOD = "2009 10 01 05 20 00 0.50\n2009 10 01 05 22 00 0.60\n"
_HEAD = "# header comment\n\n"  # two lines before the good ones: good lines are 3 and 4


@pytest.mark.parametrize(
    ("bad_line", "words"),
    [
        ("2009 10 01 05 24 00", "7 fields"),
        ("2009 10 01 05 24 00 0.5 0.4", "7 fields"),
        ("2009 10 01 05 24 00 abc", "not a number"),
        ("2009 10 01 05 24 00 0.5e", "not a number"),
        ("2009 1O 01 05 24 00 0.5", "not an integer"),
        ("2009 10 01 05 24.5 00 0.5", "not an integer"),
        ("2009 10 01 05 24 xx 0.5", "not a number"),
        ("2009 10 01 05 24 00 0", "not positive"),
        ("2009 10 01 05 24 00 -0.3", "not positive"),
        ("2009 10 01 05 24 00 inf", "not a finite"),
        ("2009 02 30 05 24 00 0.5", "impossible date"),
        ("2009 13 01 05 24 00 0.5", "impossible date"),
        ("2009 10 01 24 24 00 0.5", "impossible date"),
        ("2009 10 01 05 60 00 0.5", "impossible date"),
        ("2009 10 01 05 24 60 0.5", "impossible second"),
    ],
)
def test_mkwc_malformed_line_names_file_and_line(tmp_path, bad_line, words):
    path = tmp_path / "dimm_bad.dat"
    # the bad line is line 5, followed by a good later line
    path.write_text(_HEAD + _GOOD + bad_line + "\n2009 10 01 05 40 00 0.7\n")
    with pytest.raises(SeeingFileError) as info:
        seeing_files.read_seeing_file(path)
    assert isinstance(info.value, ValueError)
    assert info.value.line == 5
    assert info.value.path == str(path)
    message = str(info.value)
    assert message.startswith(f"{path}, line 5: ")
    assert words in message


def test_unsorted_line_is_the_later_one_and_is_sorted_into_place(tmp_path):
    path = tmp_path / "d.dat"
    path.write_text(
        "2009 10 01 05 20 00 0.5\n#\n2009 10 01 05 30 00 0.6\n2009 10 01 05 25 00 0.7\n"
    )
    with pytest.warns(seeing_files.SeeingFileWarning, match=r"out of time order at line 4, sorted"):
        t, s = seeing_files.read_seeing_file(path)
    np.testing.assert_allclose(t, [0.0, 300.0, 600.0])
    np.testing.assert_allclose(s, [0.5, 0.7, 0.6])


@pytest.mark.parametrize(
    ("text", "line"),
    [("", 1), ("\n\n", 2), ("# only\n# comments\n\n", 3)],
)
def test_empty_files(tmp_path, text, line):
    path = tmp_path / "empty.dat"
    path.write_text(text)
    with pytest.raises(SeeingFileError) as info:
        seeing_files.read_seeing_file(path)
    assert str(info.value).startswith(f"{path}, line {line}: ")
    assert "empty" in str(info.value)


_CSV_HEAD = "# comment\ntime,seeing\n2009-10-01T05:20:00,0.5\n"  # data starts at line 3


@pytest.mark.parametrize(
    ("rows", "line", "words"),
    [
        ("2009-10-01T05:21:00,0.5,9\n", 4, "expected 2 fields"),
        ("2009-10-01T05:21:00\n", 4, "expected 2 fields"),
        ("2009-10-01T05:21:00,fast\n", 4, "not a number"),
        ("2009-10-01T05:21:00,-1\n", 4, "not positive"),
        ("2009-10-01T05:21:00,0.5\n\n2009-02-29T05:21:00,0.5\n", 6, "ISO 8601"),
        ("2009-10-01T25:00:00,0.5\n", 4, "ISO 8601"),
        ("1200.0,0.5\n", 4, "ISO 8601"),
    ],
)
def test_csv_malformed_rows(tmp_path, rows, line, words):
    path = tmp_path / "bad.csv"
    path.write_text(_CSV_HEAD + rows)
    with pytest.raises(SeeingFileError) as info:
        seeing_files.read_seeing_file(path)
    assert str(info.value).startswith(f"{path}, line {line}: ")
    assert words in str(info.value)


def test_csv_seconds_then_timestamp_is_an_error(tmp_path):
    path = tmp_path / "mixed.csv"
    path.write_text("time_s,seeing\n0,0.5\n5,0.6\n2009-10-01T05:20:00,0.5\n")
    with pytest.raises(SeeingFileError, match=r", line 4: time .* not a number"):
        seeing_files.read_seeing_file(path)


@pytest.mark.parametrize(
    ("text", "line", "words"),
    [
        ("# c\ntime,fwhm\n0,0.5\n", 2, "no seeing column"),
        ("date,seeing\n0,0.5\n", 1, "no time column"),
        ("time,seeing,seeing_arcsec\n0,0.5,0.5\n", 1, "more than one seeing column"),
        ("time,seeing\n# nothing\n", 2, "no seeing samples"),
    ],
)
def test_csv_bad_header_or_no_rows(tmp_path, text, line, words):
    path = tmp_path / "h.csv"
    path.write_text(text)
    with pytest.raises(SeeingFileError) as info:
        seeing_files.read_seeing_file(path)
    assert str(info.value).startswith(f"{path}, line {line}: ")
    assert words in str(info.value)


def test_named_column_missing_and_unknown_format(tmp_path):
    path = tmp_path / "h.csv"
    path.write_text("time,seeing\n0,0.5\n")
    with pytest.raises(SeeingFileError, match=r"line 1: .*no seeing column named 'dimm'"):
        seeing_files.read_seeing_file(path, seeing_column="dimm")
    with pytest.raises(ValueError, match="unknown seeing-file format"):
        seeing_files.read_seeing_file(path, fmt="fits")


# --------------------------------------------------------------------------------------
# resampling onto steps
# --------------------------------------------------------------------------------------

_T = np.array([0.0, 7.0, 12.0, 30.0])
_S = np.array([0.5, 0.9, 1.3, 0.7])


def test_resample_time_mode_previous_sample_hold():
    # step starts 0, 5, 10, 15, 20, 25, 30 s; last sample at or before each start
    got = seeing_sequences.resample_to_steps(_T, _S, n_steps=7, step_s=5.0, mode="time")
    np.testing.assert_array_equal(got, [0.5, 0.5, 0.9, 1.3, 1.3, 1.3, 0.7])
    # a sample exactly at a step start is already in force
    got = seeing_sequences.resample_to_steps(_T, _S, n_steps=3, step_s=6.0)
    np.testing.assert_array_equal(got, [0.5, 0.5, 1.3])  # starts 0, 6, 12
    # the origin of the recording's clock does not matter
    got = seeing_sequences.resample_to_steps(_T + 1.0e9, _S, n_steps=7, step_s=5.0)
    np.testing.assert_array_equal(got, [0.5, 0.5, 0.9, 1.3, 1.3, 1.3, 0.7])


def test_resample_time_mode_short_recording_is_an_error():
    # 8 steps of 5 s: the last one starts at 35 s, the recording ends at 30 s
    with pytest.raises(ValueError, match="shorter"):
        seeing_sequences.resample_to_steps(_T, _S, n_steps=8, step_s=5.0, mode="time")
    # a single sample covers exactly one step
    np.testing.assert_array_equal(seeing_sequences.resample_to_steps([0.0], [0.8], 1, 5.0), [0.8])
    with pytest.raises(ValueError, match="shorter"):
        seeing_sequences.resample_to_steps([0.0], [0.8], 2, 5.0)


def test_resample_index_mode_ignores_the_clock():
    got = seeing_sequences.resample_to_steps(_T, _S, n_steps=3, step_s=5.0, mode="index")
    np.testing.assert_array_equal(got, [0.5, 0.9, 1.3])
    got = seeing_sequences.resample_to_steps(_T * 1000.0, _S, n_steps=4, step_s=5.0, mode="index")
    np.testing.assert_array_equal(got, _S)
    with pytest.raises(ValueError, match="fewer than the 5 steps"):
        seeing_sequences.resample_to_steps(_T, _S, n_steps=5, mode="index")


def test_resample_sample_file_both_modes():
    t, s = seeing_files.read_seeing_file(DATA / "mkwc_dimm_sample.dat")
    # real time: a 70 s run lies inside the first 2-minute sample
    steps = seeing_sequences.resample_to_steps(t, s, 14, 5.0, "time")
    np.testing.assert_array_equal(steps, [0.40] * 14)
    # 10-minute steps: starts 0, 600, ..., 3000 s -> samples k = 0, 5, 9 (k = 10 is missing),
    # 15, 20, 25
    got = seeing_sequences.resample_to_steps(t, s, 6, 600.0, "time")
    np.testing.assert_allclose(got, 0.40 + 0.02 * np.array([0, 5, 9, 15, 20, 25]), atol=1e-12)
    # compressed: one recorded sample per step
    got = seeing_sequences.resample_to_steps(t, s, 14, 5.0, "index")
    np.testing.assert_allclose(got, 0.40 + 0.02 * np.array([*range(10), 11, 12, 13, 14]))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"time_s": [0.0, 5.0, 5.0], "seeing_arcsec": [1.0, 1.0, 1.0]},
        {"time_s": [0.0, 5.0, 4.0], "seeing_arcsec": [1.0, 1.0, 1.0]},
        {"time_s": [0.0, 5.0], "seeing_arcsec": [1.0, 0.0]},
        {"time_s": [0.0, 5.0], "seeing_arcsec": [1.0]},
        {"time_s": [], "seeing_arcsec": []},
        {"time_s": [0.0, 5.0], "seeing_arcsec": [1.0, 1.0], "mode": "linear"},
        {"time_s": [0.0, 5.0], "seeing_arcsec": [1.0, 1.0], "step_s": 0.0},
    ],
)
def test_resample_bad_input(kwargs):
    kwargs = {"n_steps": 1, **kwargs}
    with pytest.raises(ValueError):
        seeing_sequences.resample_to_steps(**kwargs)


# --------------------------------------------------------------------------------------
# per-iteration seeing
# --------------------------------------------------------------------------------------


def test_step_seeing_piecewise_constant():
    got = seeing_sequences.step_seeing([1.0, 2.0, 3.0], iterations_per_step=4, n_iterations=10)
    np.testing.assert_array_equal(got, [1, 1, 1, 1, 2, 2, 2, 2, 3, 3])
    assert seeing_sequences.step_seeing([1.0], 5, 0).shape == (0,)
    with pytest.raises(ValueError, match="need 4 steps"):
        seeing_sequences.step_seeing([1.0, 2.0, 3.0], 4, 13)
    with pytest.raises(ValueError):
        seeing_sequences.step_seeing([1.0, 2.0], 0, 1)
    with pytest.raises(ValueError):
        seeing_sequences.step_seeing([], 10, 0)


def test_step_seeing_on_the_paper_schedule():
    steps = seeing_sequences.rising_sequence()
    per_iteration = seeing_sequences.step_seeing(
        steps, seeing_sequences.PAPER_ITERATIONS_PER_STEP, 14000
    )
    assert per_iteration.shape == (14000,)
    changes = np.flatnonzero(np.diff(per_iteration)) + 1
    np.testing.assert_array_equal(changes, 1000 * np.arange(1, 14))
    np.testing.assert_array_equal(per_iteration[::1000], steps)
    np.testing.assert_array_equal(per_iteration[999::1000], steps)
