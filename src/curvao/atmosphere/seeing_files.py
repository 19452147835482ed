"""Recorded seeing files for the Sec. 4 runs: parsing (MKWC or CSV), missing values,
gaps and the regular time grid they are resampled to.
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
    "SEEING_LIMITS_ARCSEC",
    "SeeingFileError",
    "SeeingFileWarning",
    "read_seeing_file",
]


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
