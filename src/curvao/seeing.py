"""Seeing sequences for the Sec. 4 runs (Figs. 3-6): schedules, random draws, recorded files.

During a Sec. 4 run the phase screen is rescaled to a new seeing value every *step*
(1000 iterations at 200 Hz, i.e. 5 s; a 70 s run has 14 steps). This module builds the
sequence of per-step seeing values and expands it to one value per iteration. It does not
touch the screen itself.

All seeing values are the FWHM at 0.5 um in arcseconds (the paper's convention, see
:mod:`curvao.units`); times are in seconds.

Sources of a sequence
---------------------
- :func:`rising_sequence` / :func:`stepped_sequence`: the rising schedule of Fig. 4.
- :func:`random_sequence`: seeing drawn uniformly at random (Figs. 5 and 6), seeded.
- :func:`read_seeing_file` + :func:`resample_to_steps`: a recorded seeing file (Fig. 3),
  either the Mauna Kea Weather Center DIMM/MASS text format or a CSV file.

The Fig. 4 schedule (a choice)
------------------------------
The paper is not self-consistent here. Its Fig. 4 caption says the seeing "is incremented
by 0.05'' every 1000th iteration" during a 70 s sequence, at 200 Hz: that is 14 steps,
spanning 0.2'' .. 0.2'' + 13 x 0.05'' = 0.85''. Its text says the seeing "increases
continuously from 0.2'' to 1.4''", and Table 1 gives [0.2'', 1.4''] for Sec. 4. Two of
the three statements agree on the range, and the discussion of Fig. 4 (the held defocus
breaks down, the adjusted loop ends near Strehl 0.45, which Fig. 2 places near 1.0''-1.4'')
needs the larger one. The default is therefore :func:`rising_sequence` with 14 steps evenly
spaced from 0.2'' to 1.4'' inclusive (increment 1.2''/13 = 0.0923''). The literal caption
reading is available as ``stepped_sequence(0.2, 0.05, 14)``.
"""

from __future__ import annotations

import csv
import datetime as _dt
import math
import os
import re
import warnings
from collections.abc import Sequence

import numpy as np

__all__ = [
    "MISSING_MARKERS",
    "PAPER_ITERATIONS_PER_STEP",
    "PAPER_N_STEPS",
    "PAPER_STEP_S",
    "SEEING_LIMITS_ARCSEC",
    "SeeingFileError",
    "SeeingFileWarning",
    "random_sequence",
    "read_seeing_file",
    "resample_to_steps",
    "rising_sequence",
    "step_seeing",
    "stepped_sequence",
]

PAPER_ITERATIONS_PER_STEP = 1000
"""Iterations between two seeing changes in Sec. 4."""

PAPER_STEP_S = 5.0
"""Duration of one seeing step in Sec. 4 [s]: 1000 iterations at 200 Hz."""

PAPER_N_STEPS = 14
"""Seeing steps in a 70 s Sec. 4 sequence (70 s / 5 s)."""


# --------------------------------------------------------------------------------------
# schedules and random draws
# --------------------------------------------------------------------------------------


def _check_n_steps(n_steps: int) -> int:
    if isinstance(n_steps, bool) or int(n_steps) != n_steps or n_steps < 1:
        raise ValueError(f"n_steps must be a positive integer, got {n_steps!r}")
    return int(n_steps)


def _check_positive(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be a finite positive seeing [arcsec], got {value!r}")
    return value


def rising_sequence(
    start_arcsec: float = 0.2, stop_arcsec: float = 1.4, n_steps: int = PAPER_N_STEPS
) -> np.ndarray:
    """Seeing rising linearly from ``start_arcsec`` to ``stop_arcsec`` in ``n_steps`` steps.

    This is the default Fig. 4 schedule (see the module docstring for why): with the
    defaults, 14 values from 0.2'' to 1.4'' inclusive, 1.2''/13 = 0.0923'' apart.

    Parameters
    ----------
    start_arcsec, stop_arcsec : float
        Seeing of the first and of the last step [arcsec at 0.5 um], both > 0. The
        sequence may also fall (``stop < start``).
    n_steps : int
        Number of steps (>= 1; with 1 step the sequence is ``[start_arcsec]``).

    Returns
    -------
    ndarray, shape (n_steps,)
        Seeing per step [arcsec].
    """
    n = _check_n_steps(n_steps)
    start = _check_positive("start_arcsec", start_arcsec)
    stop = _check_positive("stop_arcsec", stop_arcsec)
    if n == 1:
        return np.array([start])
    return np.linspace(start, stop, n)


def stepped_sequence(
    start_arcsec: float = 0.2, increment_arcsec: float = 0.05, n_steps: int = PAPER_N_STEPS
) -> np.ndarray:
    """Seeing ``start + k * increment`` for step ``k = 0 .. n_steps - 1``.

    With the defaults this is the literal reading of the Fig. 4 caption ("incremented by
    0.05'' every 1000th iteration" over 14 steps): 0.2'' .. 0.85''.

    Parameters
    ----------
    start_arcsec : float
        Seeing of the first step [arcsec at 0.5 um], > 0.
    increment_arcsec : float
        Change from one step to the next [arcsec]; may be negative as long as every value
        stays positive.
    n_steps : int
        Number of steps (>= 1).

    Returns
    -------
    ndarray, shape (n_steps,)
        Seeing per step [arcsec].
    """
    n = _check_n_steps(n_steps)
    start = _check_positive("start_arcsec", start_arcsec)
    increment = float(increment_arcsec)
    if not math.isfinite(increment):
        raise ValueError(f"increment_arcsec must be finite, got {increment_arcsec!r}")
    values = start + increment * np.arange(n)
    if np.any(values <= 0.0):
        raise ValueError(
            f"stepped_sequence({start}, {increment}, {n}) reaches a non-positive seeing "
            f"({values.min():.4g} arcsec)"
        )
    return values


def random_sequence(
    n_steps: int,
    low_arcsec: float = 0.1,
    high_arcsec: float = 1.8,
    rng: int | np.random.Generator | None = None,
    initial_arcsec: float | None = None,
) -> np.ndarray:
    """Seeing drawn independently and uniformly in ``[low, high)`` for every step.

    Figs. 5 and 6 use 0.1'' .. 1.8'' (Table 1, right column). The draws are made for all
    ``n_steps`` steps and then, if ``initial_arcsec`` is given, the first value is replaced
    by it; so for the same seed the steps after the first are the same with and without a
    fixed initial value (Fig. 5 starts at 0.15'').

    Parameters
    ----------
    n_steps : int
        Number of steps (>= 1).
    low_arcsec, high_arcsec : float
        Bounds of the uniform distribution [arcsec at 0.5 um], ``0 < low <= high``.
    rng : int, numpy.random.Generator or None
        Seed or generator (passed to :func:`numpy.random.default_rng`). An int seed gives a
        reproducible sequence; ``None`` gives a fresh, unreproducible one.
    initial_arcsec : float, optional
        Fixed seeing of the first step [arcsec], > 0 (it need not lie in ``[low, high]``).

    Returns
    -------
    ndarray, shape (n_steps,)
        Seeing per step [arcsec].
    """
    n = _check_n_steps(n_steps)
    low = _check_positive("low_arcsec", low_arcsec)
    high = _check_positive("high_arcsec", high_arcsec)
    if high < low:
        raise ValueError(f"high_arcsec ({high}) must not be below low_arcsec ({low})")
    generator = np.random.default_rng(rng)
    values = generator.uniform(low, high, size=n)
    if initial_arcsec is not None:
        values[0] = _check_positive("initial_arcsec", initial_arcsec)
    return values


# --------------------------------------------------------------------------------------
# recorded seeing files
# --------------------------------------------------------------------------------------


SEEING_LIMITS_ARCSEC = (0.01, 5.0)
"""Seeing range curvao simulates [arcsec at 0.5 um], both ends included.

These are the bounds of every seeing key of the configuration schema, and a recorded
value outside them is refused. 0.01'' (r0 = 10 m at 0.5 um, larger than the 7.9 m
pupil) is far below the best seeing any site records; 5'' is far above a usable night.
"""

MISSING_MARKERS = frozenset({"", "nan", "na", "n/a", "null", "none", "-", "--", "---"})
"""Seeing fields that mean "no measurement" (compared lower-case): such a sample is
skipped with a warning. ``""`` is an empty CSV cell."""

_DAY_S = 86400.0
_GAP_FACTOR = 10.0


class SeeingFileError(ValueError):
    """A seeing file that cannot be read; the message names the file and the line.

    Attributes
    ----------
    path : str
        The file.
    line : int
        1-based line number of the offending line (for an empty file: its number of lines,
        at least 1).
    """

    def __init__(self, path: str | os.PathLike, line: int, message: str):
        self.path = os.fspath(path)
        self.line = int(line)
        super().__init__(f"{self.path}, line {self.line}: {message}")


class SeeingFileWarning(UserWarning):
    """An irregularity of a seeing file that :func:`read_seeing_file` repairs.

    Repeated time stamps, lines out of time order, samples without a value, gaps and
    dates that do not advance at midnight; the message names the file and the lines.
    """


_TIME_NAMES = frozenset({"time", "t", "timestamp", "datetime", "date_time", "utc", "ut"})
_SEEING_NAMES = frozenset({"seeing"})
_UNIT_SUFFIXES = ("_arcsec", "_sec", "_utc", "_ut", "_s")


def _normalise_header(name: str) -> str:
    """Lower-case column name without a unit: 'Seeing (arcsec)' -> 'seeing', 'time_s' -> 'time'."""
    text = re.sub(r"[\(\[].*?[\)\]]", "", name).strip().lower()
    text = re.sub(r"[\s\-]+", "_", text).strip("_")
    for suffix in _UNIT_SUFFIXES:
        if text.endswith(suffix) and len(text) > len(suffix):
            text = text[: -len(suffix)]
            break
    return text


def _decode(path, number: int, line: bytes) -> str:
    """One line of a seeing file as text: UTF-8 (ASCII), a comment in any encoding."""
    nul = line.find(b"\x00")
    if nul >= 0:
        raise SeeingFileError(
            path,
            number,
            f"NUL byte at column {nul + 1}: binary data or UTF-16 text, not a seeing text "
            "file (save it as UTF-8 or ASCII text)",
        )
    try:
        return line.decode("utf-8")
    except UnicodeDecodeError as exc:
        if line.lstrip().startswith(b"#"):
            return line.decode("utf-8", errors="replace")  # comments are never read
        raise SeeingFileError(
            path,
            number,
            f"byte 0x{line[exc.start]:02x} at column {exc.start + 1} is not UTF-8 text "
            "(binary data, or text in another encoding such as Latin-1: save the file as "
            "UTF-8)",
        ) from None


def _data_lines(path: str | os.PathLike) -> tuple[list[tuple[int, str]], int]:
    """Non-blank, non-comment lines as (1-based line number, text), and the line count."""
    with open(path, "rb") as handle:
        data = handle.read()
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise SeeingFileError(
            path, 1, "UTF-16 text (a UTF-16 byte-order mark); save the file as UTF-8 or ASCII"
        )
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]  # UTF-8 byte-order mark
    raw = data.splitlines()
    kept = []
    for number, line in enumerate(raw, start=1):
        stripped = _decode(path, number, line).strip()
        if stripped and not stripped.startswith("#"):
            kept.append((number, stripped))
    return kept, len(raw)


def _parse_seeing(path, number: int, text: str) -> float | None:
    """A seeing field [arcsec], or None for a missing-value marker."""
    if text.strip().lower() in MISSING_MARKERS:
        return None
    try:
        value = float(text)
    except ValueError:
        raise SeeingFileError(path, number, f"seeing {text!r} is not a number") from None
    if not math.isfinite(value):
        raise SeeingFileError(path, number, f"seeing {text!r} is not a finite number")
    if value <= 0.0:
        raise SeeingFileError(path, number, f"seeing {value!r} arcsec is not positive")
    lo, hi = SEEING_LIMITS_ARCSEC
    if not lo <= value <= hi:
        raise SeeingFileError(
            path,
            number,
            f"seeing {value!r} arcsec is outside {lo:g} .. {hi:g} arcsec, the seeing range "
            "curvao simulates (that of the configuration's seeing keys)",
        )
    return value


def _parse_int(path, number: int, label: str, text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise SeeingFileError(path, number, f"{label} {text!r} is not an integer") from None


#: Parsed samples: line numbers, times [s], seeing [arcsec] (None: missing), and the
#: calendar day each time was written on (None: unknown), for the midnight rule.
_Samples = tuple[list[int], list[float], list[float | None], list[object]]


def _read_mkwc(path, lines: list[tuple[int, str]]) -> _Samples:
    """Lines 'YYYY MM DD hh mm ss seeing' -> samples, times in seconds since 1970."""
    epoch = _dt.datetime(1970, 1, 1)
    numbers, times, values, days = [], [], [], []
    for number, text in lines:
        fields = text.split()
        if len(fields) != 7:
            raise SeeingFileError(
                path,
                number,
                f"expected 7 fields 'YYYY MM DD hh mm ss seeing_arcsec', found {len(fields)}",
            )
        year, month, day, hour, minute = (
            _parse_int(path, number, label, field)
            for label, field in zip(
                ("year", "month", "day", "hour", "minute"), fields[:5], strict=True
            )
        )
        try:
            second = float(fields[5])
        except ValueError:
            raise SeeingFileError(path, number, f"second {fields[5]!r} is not a number") from None
        if not (0.0 <= second < 60.0):
            raise SeeingFileError(path, number, f"impossible second {fields[5]!r}")
        try:
            stamp = _dt.datetime(year, month, day, hour, minute)
        except ValueError as exc:
            raise SeeingFileError(
                path, number, f"impossible date/time {' '.join(fields[:6])!r} ({exc})"
            ) from None
        numbers.append(number)
        times.append((stamp - epoch).total_seconds() + second)
        values.append(_parse_seeing(path, number, fields[6]))
        days.append((year, month, day))
    return numbers, times, values, days


def _find_column(path, number: int, header: list[str], wanted: str | None, names, what: str):
    if wanted is not None:
        matches = [i for i, name in enumerate(header) if name.strip().lower() == wanted.lower()]
    else:
        matches = [i for i, name in enumerate(header) if _normalise_header(name) in names]
    if len(matches) == 1:
        return matches[0]
    found = "no" if not matches else "more than one"
    hint = f"named {wanted!r}" if wanted is not None else f"like {sorted(names)}"
    raise SeeingFileError(path, number, f"header {header!r} has {found} {what} column {hint}")


def _parse_time(path, number: int, text: str, numeric: bool) -> tuple[float, object]:
    """A CSV time cell -> (seconds, day written), from plain seconds or ISO 8601.

    ISO 8601 times are seconds since 1970 UTC and their day is the date as written;
    plain seconds below one day are taken as seconds of the day (day ``"sod"``).
    """
    if numeric:
        try:
            value = float(text)
        except ValueError:
            raise SeeingFileError(
                path,
                number,
                f"time {text!r} is not a number (the first row gave times in seconds)",
            ) from None
        if not math.isfinite(value):
            raise SeeingFileError(path, number, f"time {text!r} is not finite")
        return value, ("sod" if 0.0 <= value < _DAY_S else None)
    try:
        stamp = _dt.datetime.fromisoformat(text)
    except ValueError:
        raise SeeingFileError(
            path, number, f"time {text!r} is not a valid ISO 8601 timestamp"
        ) from None
    day = stamp.date()
    if stamp.tzinfo is None:
        stamp = stamp.replace(tzinfo=_dt.UTC)
    return stamp.timestamp(), day


def _read_csv(
    path, lines: list[tuple[int, str]], time_column: str | None, seeing_column: str | None
) -> _Samples:
    header_number, header_text = lines[0]
    header = next(csv.reader([header_text]))
    i_time = _find_column(path, header_number, header, time_column, _TIME_NAMES, "time")
    i_seeing = _find_column(path, header_number, header, seeing_column, _SEEING_NAMES, "seeing")
    numbers, times, values, days = [], [], [], []
    numeric: bool | None = None
    for number, text in lines[1:]:
        row = next(csv.reader([text]))
        if len(row) != len(header):
            raise SeeingFileError(
                path, number, f"expected {len(header)} fields as in the header, found {len(row)}"
            )
        cell = row[i_time].strip()
        if numeric is None:
            try:
                float(cell)
                numeric = True
            except ValueError:
                numeric = False
        time_s, day = _parse_time(path, number, cell, numeric)
        numbers.append(number)
        times.append(time_s)
        values.append(_parse_seeing(path, number, row[i_seeing].strip()))
        days.append(day)
    return numbers, times, values, days


def _lines(numbers: Sequence[int], limit: int = 10) -> str:
    """'line 5', 'lines 5, 9' or 'lines 5, 9, ... and 12 more'."""
    shown = ", ".join(str(n) for n in numbers[:limit])
    more = f" and {len(numbers) - limit} more" if len(numbers) > limit else ""
    return f"line{'s' if len(numbers) > 1 else ''} {shown}{more}"


def _warn(path, message: str) -> None:
    warnings.warn(f"{os.fspath(path)}: {message}", SeeingFileWarning, stacklevel=4)


def _regularise(path, n_lines: int, samples: _Samples) -> tuple[np.ndarray, np.ndarray]:
    """Times and seeing, strictly increasing in time, after the repairs of the policy."""
    numbers, raw_times, raw_values, days = samples
    times = list(raw_times)
    offset, wrapped = 0.0, []
    for k in range(1, len(times)):
        if days[k] is None or days[k] != days[k - 1]:
            offset = 0.0
        elif raw_times[k] + offset < times[k - 1] - _DAY_S / 2:
            offset += _DAY_S
            wrapped.append(numbers[k])
        times[k] = raw_times[k] + offset
    if wrapped:
        _warn(
            path,
            "the clock passes midnight without the date advancing (a time more than 12 h "
            f"before the previous one on the same date) at {_lines(wrapped)}; a day is added",
        )
    missing = [numbers[k] for k, v in enumerate(raw_values) if v is None]
    if missing:
        _warn(path, f"{len(missing)} sample(s) with no seeing value at {_lines(missing)}, skipped")
    kept = [k for k, v in enumerate(raw_values) if v is not None]
    if not kept:
        raise SeeingFileError(
            path, max(n_lines, 1), "no seeing samples (no sample has a seeing value)"
        )
    latest, late = -math.inf, []
    for k in kept:
        if times[k] < latest:
            late.append(numbers[k])
        latest = max(latest, times[k])
    if late:
        _warn(path, f"{len(late)} line(s) out of time order at {_lines(late)}, sorted into place")
    kept.sort(key=lambda k: times[k])  # stable: a repeated stamp keeps its lines' order
    t_out, s_out, first_line, repeated = [], [], [], []
    start = 0
    while start < len(kept):
        stop = start + 1
        while stop < len(kept) and times[kept[stop]] == times[kept[start]]:
            stop += 1
        group = kept[start:stop]
        t_out.append(times[group[0]])
        s_out.append(math.fsum(raw_values[k] for k in group) / len(group))
        first_line.append(min(numbers[k] for k in group))
        if len(group) > 1:
            repeated.extend(sorted(numbers[k] for k in group))
        start = stop
    if repeated:
        _warn(
            path,
            f"time stamps repeated at {_lines(repeated)}; the values of one stamp are averaged",
        )
    t = np.asarray(t_out, dtype=float)
    if t.size >= 3:
        dt = np.diff(t)
        median = float(np.median(dt))
        big = np.flatnonzero(dt > _GAP_FACTOR * median)
        if big.size:
            where = ", ".join(f"{dt[i]:g} s before line {first_line[i + 1]}" for i in big[:10])
            _warn(
                path,
                f"{big.size} gap(s) longer than {_GAP_FACTOR:g} times the median interval "
                f"({median:g} s): {where}; mode 'time' holds the last value through a gap",
            )
    return t - t[0], np.asarray(s_out, dtype=float)


def read_seeing_file(
    path: str | os.PathLike,
    fmt: str = "auto",
    *,
    time_column: str | None = None,
    seeing_column: str | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Read a recorded seeing sequence.

    Two formats are accepted; in both, blank lines and lines whose first non-blank
    character is ``#`` are skipped (they still count for line numbers). The file must be
    UTF-8 (or ASCII) text; a comment may hold bytes of another encoding (e.g. a Latin-1
    degree sign), as comments are never read.

    ``"mkwc"``
        The Mauna Kea Weather Center DIMM and MASS text format: one sample per line,
        whitespace-separated ``YYYY MM DD hh mm ss seeing_arcsec`` (exactly 7 fields; the
        seconds may carry a fraction). The date is taken as written (UT for MKWC files).
    ``"csv"``
        Comma-separated, first (non-comment) line a header, one sample per line, every row
        with as many fields as the header. The time column is found by its header name,
        case-insensitive, after removing a unit in brackets or parentheses and one suffix
        among ``_s _sec _utc _ut _arcsec``: ``time``, ``t``, ``timestamp``, ``datetime``,
        ``date_time``, ``utc``, ``ut`` (so ``Time (s)``, ``time_s`` or ``timestamp_utc``
        work). The seeing column likewise: ``seeing`` (``seeing_arcsec``,
        ``Seeing [arcsec]``). Other columns are ignored. ``time_column`` /
        ``seeing_column`` pick columns by their exact header text instead (e.g. a
        ``mass`` column). Times are either all numbers (seconds, any origin) or all
        ISO 8601 timestamps as read by :meth:`datetime.datetime.fromisoformat`
        (``2009-10-01T05:23:45``, ``2009-10-01 05:23:45Z``, with or without an offset;
        no offset means UTC); the first data row decides which.

    ``"auto"`` picks ``"csv"`` for a ``.csv`` file name or when the first non-comment line
    contains a comma, ``"mkwc"`` otherwise.

    Irregularities of real monitor files are repaired, each with one
    :class:`SeeingFileWarning` naming the lines:

    - a seeing field that is a missing-value marker (:data:`MISSING_MARKERS`: ``nan``,
      ``---``, an empty CSV cell, ...): the sample is skipped;
    - a time more than 12 h before the previous sample's with the same date written (a
      log that keeps the evening's date after midnight; for times in plain seconds, below
      86400 s, seconds of the day): a day is added from that line on, until the date
      written changes;
    - lines out of time order: sorted (stable);
    - samples with the same time stamp: replaced by one sample, the mean of their values
      (the monitor measured twice within its time resolution; neither value is preferred,
      and the mean keeps both measurements);
    - gaps longer than 10 times the median interval (clouds, a closed dome): kept as they
      are, reported because ``resample_to_steps(mode="time")`` holds the value before the
      gap through it.

    Parameters
    ----------
    path : str or path-like
        The file.
    fmt : {"auto", "mkwc", "csv"}
        File format (``"dimm"`` and ``"mass"`` are accepted as aliases of ``"mkwc"``).
    time_column, seeing_column : str, optional
        CSV only: exact header names of the columns to use.

    Returns
    -------
    time_s : ndarray, shape (n,)
        Time of each sample since the first one [s], strictly increasing; ``time_s[0] == 0``.
    seeing_arcsec : ndarray, shape (n,)
        Seeing of each sample [arcsec at 0.5 um, as recorded].

    Raises
    ------
    SeeingFileError
        (a ``ValueError``) whose message starts ``"<path>, line <n>: "``, for a file that
        is not UTF-8 text (binary data, UTF-16, a non-UTF-8 byte outside a comment), a
        line with the wrong number of fields or a non-numeric value, a seeing that is not
        finite or outside :data:`SEEING_LIMITS_ARCSEC`, an impossible date or time, a CSV
        header without a usable time or seeing column, or a file without any sample with
        a value (reported at its last line).
    OSError
        If the file cannot be opened.
    """
    key = fmt.lower()
    if key in ("dimm", "mass"):
        key = "mkwc"
    if key not in ("auto", "mkwc", "csv"):
        raise ValueError(f"unknown seeing-file format {fmt!r} (use 'auto', 'mkwc' or 'csv')")
    lines, n_lines = _data_lines(path)
    if not lines:
        raise SeeingFileError(path, max(n_lines, 1), "no seeing samples (empty file)")
    if key == "auto":
        is_csv = os.fspath(path).lower().endswith(".csv") or "," in lines[0][1]
        key = "csv" if is_csv else "mkwc"
    if key == "csv":
        samples = _read_csv(path, lines, time_column, seeing_column)
        if not samples[0]:
            raise SeeingFileError(
                path, max(n_lines, 1), "no seeing samples after the header (empty file)"
            )
    else:
        samples = _read_mkwc(path, lines)
    return _regularise(path, n_lines, samples)


# --------------------------------------------------------------------------------------
# mapping onto the simulation's steps
# --------------------------------------------------------------------------------------


def resample_to_steps(
    time_s: Sequence[float] | np.ndarray,
    seeing_arcsec: Sequence[float] | np.ndarray,
    n_steps: int = PAPER_N_STEPS,
    step_s: float = PAPER_STEP_S,
    mode: str = "time",
) -> np.ndarray:
    """Map a recorded seeing sequence onto the simulation's seeing steps.

    ``mode="time"``
        Real-time replay: step ``k`` starts at ``t_k = time_s[0] + k * step_s`` (the
        recording's clock runs 1:1 with the simulation's) and takes the recorded value in
        force then, i.e. the last sample with ``time_s <= t_k`` (previous-sample hold; no
        interpolation, no averaging). The recording must reach the start of the last step,
        ``(n_steps - 1) * step_s <= time_s[-1] - time_s[0]``; a shorter recording is an
        error (it is not repeated or extended, so a replay never invents seeing). With
        monitors sampling every ~2 min and 5 s steps, a 70 s run usually sees one or two
        recorded values: use ``"index"`` to see a night's variations.
    ``mode="index"``
        Compressed replay: step ``k`` takes sample ``k``, ignoring the clock (a night of
        DIMM samples becomes one value per 5 s step). Needs at least ``n_steps`` samples;
        later samples are unused.

    Parameters
    ----------
    time_s : array_like, shape (n,)
        Sample times [s], strictly increasing (any origin), as from :func:`read_seeing_file`.
    seeing_arcsec : array_like, shape (n,)
        Seeing of each sample [arcsec], > 0.
    n_steps : int
        Number of simulation steps (>= 1).
    step_s : float
        Duration of one step [s] (1000 iterations / 200 Hz = 5 s in the paper); used by
        ``"time"`` only.
    mode : {"time", "index"}
        See above.

    Returns
    -------
    ndarray, shape (n_steps,)
        Seeing per step [arcsec].
    """
    n = _check_n_steps(n_steps)
    t = np.asarray(time_s, dtype=float)
    s = np.asarray(seeing_arcsec, dtype=float)
    if t.ndim != 1 or s.shape != t.shape or t.size == 0:
        raise ValueError(
            f"time_s and seeing_arcsec must be non-empty 1-D arrays of one length, got shapes "
            f"{t.shape} and {s.shape}"
        )
    if not (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0.0)):
        raise ValueError("time_s must be finite and strictly increasing")
    if not (np.all(np.isfinite(s)) and np.all(s > 0.0)):
        raise ValueError("seeing_arcsec must be finite and positive")
    if mode == "index":
        if t.size < n:
            raise ValueError(
                f"the recording has {t.size} samples, fewer than the {n} steps asked for "
                f"(mode='index' takes one sample per step)"
            )
        return s[:n].copy()
    if mode != "time":
        raise ValueError(f"mode must be 'time' or 'index', got {mode!r}")
    step = float(step_s)
    if not (math.isfinite(step) and step > 0.0):
        raise ValueError(f"step_s must be a positive duration [s], got {step_s!r}")
    starts = t[0] + step * np.arange(n)
    span = t[-1] - t[0]
    if starts[-1] - t[0] > span * (1.0 + 1e-12):
        raise ValueError(
            f"the recording lasts {span:g} s, shorter than the {starts[-1] - t[0]:g} s up to "
            f"the start of the last of {n} steps of {step:g} s (mode='time' replays it 1:1 "
            f"and does not repeat it; use mode='index', fewer steps or a longer recording)"
        )
    index = np.searchsorted(t, starts, side="right") - 1
    return s[index]


def step_seeing(
    sequence: Sequence[float] | np.ndarray, iterations_per_step: int, n_iterations: int
) -> np.ndarray:
    """Seeing for every loop iteration from the per-step sequence (piecewise constant).

    Iteration ``i`` (0-based) gets ``sequence[i // iterations_per_step]``.

    Parameters
    ----------
    sequence : array_like, shape (n_steps,)
        Seeing per step [arcsec].
    iterations_per_step : int
        Iterations per step (1000 in the paper), >= 1.
    n_iterations : int
        Number of iterations wanted, ``0 <= n_iterations <= n_steps * iterations_per_step``.

    Returns
    -------
    ndarray, shape (n_iterations,)
        Seeing per iteration [arcsec].
    """
    seq = np.asarray(sequence, dtype=float)
    if seq.ndim != 1 or seq.size == 0:
        raise ValueError(f"sequence must be a non-empty 1-D array, got shape {seq.shape}")
    per = iterations_per_step
    if isinstance(per, bool) or int(per) != per or per < 1:
        raise ValueError(f"iterations_per_step must be a positive integer, got {per!r}")
    if isinstance(n_iterations, bool) or int(n_iterations) != n_iterations or n_iterations < 0:
        raise ValueError(f"n_iterations must be a non-negative integer, got {n_iterations!r}")
    per, total = int(per), int(n_iterations)
    if total > seq.size * per:
        raise ValueError(
            f"{total} iterations need {math.ceil(total / per)} steps of {per} iterations, "
            f"the sequence has {seq.size}"
        )
    return seq[np.arange(total) // per]
