"""Reading MOT-format ``gt.txt``: ``frame,id,x,y,w,h,flag,class,visibility[,...]`` per line.

Fast path: numpy's C parser over the whole file. If it refuses the file, a line-by-line pass
finds the first bad line and reports it with its number, so the user gets ``gt.txt:17: ...``
rather than a parser traceback.

Columns: MOT16/17/20, DanceTrack and SportsMOT gt has 9; MOT15-style files add world
coordinates (10 columns, ``-1`` where unknown), which are ignored. A file with only 6-8 columns
(a det-style or truncated export) lacks the flag, class and/or visibility; :class:`Sequence`
refuses it unless asked (``BoxFilter(gt_columns=6)``, ``--gt-columns 6``), and then reads the
missing columns as 1. ``read_gt`` itself takes any file of at least ``min_columns`` columns.
"""

from __future__ import annotations

import io
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from labelgen.errors import DataError

MIN_COLUMNS = 6  # frame, id, x, y, w, h: the fewest a gt file can have at all
MOT_COLUMNS = 9  # frame, id, x, y, w, h, flag, class, visibility: MOT gt
COLUMN_NAMES = "frame,id,x,y,w,h,flag,class,visibility"
INT32_MAX = 2**31 - 1  # frame, track id and class are stored as int32
# What a cell may hold: a decimal number, nan or inf (ASCII only; Python's float() would also take
# '1_000' or non-ASCII digits, which numpy's parser refuses).
_NUMBER = re.compile(r"\s*[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|nan|inf|infinity)\s*", re.ASCII | re.IGNORECASE)
_LINE_BREAK = re.compile(r"\r\n|\r|\n")  # what an editor counts as a line break (not str.splitlines' \f, \x1c ...)


@dataclass
class GtTable:
    """Every row of a gt file, unfiltered. All arrays (R,); ``line`` is the 1-based line number."""

    path: Path
    frame: np.ndarray  # int64
    track_id: np.ndarray  # int64
    xywh: np.ndarray  # (R, 4) float64
    flag: np.ndarray  # int64
    cls: np.ndarray  # int64
    visibility: np.ndarray  # float64
    line: np.ndarray  # int64

    def __len__(self) -> int:
        return int(self.frame.shape[0])


def _lines(text: str) -> tuple[list[str], list[int]]:
    kept, numbers = [], []
    for number, line in enumerate(_LINE_BREAK.split(text), start=1):
        # Skip '#' comment lines as np.loadtxt does, so rows and line numbers stay aligned.
        if line.strip() and not line.lstrip().startswith("#"):
            kept.append(line)
            numbers.append(number)
    return kept, numbers


def too_few_columns(path: Path, line: str, number: int, got: int, min_columns: int) -> DataError:
    """The error for a line of ``got`` columns where ``min_columns`` are needed."""
    message = f"expected at least {min_columns} comma-separated columns ({COLUMN_NAMES}), got {got}: {line.strip()!r}"
    if MIN_COLUMNS <= got < min_columns:
        missing = COLUMN_NAMES.split(",")[got:MOT_COLUMNS]
        message += (
            f"; a {got}-column file (det-style or a truncated export) has no {'/'.join(missing)}: "
            f"pass --gt-columns {got} (BoxFilter(gt_columns={got})) to read the missing columns as 1"
        )
    return DataError(message, path, number)


def _diagnose(path: Path, lines: list[str], numbers: list[int], min_columns: int = MIN_COLUMNS) -> DataError | None:
    """The first line that the fast parser could not take, as a located error (None: every line is fine)."""
    expected = None
    for line, number in zip(lines, numbers):
        cells = line.split(",")
        # A short first line: the file's format; a short later line: an odd line out (below).
        if len(cells) < MIN_COLUMNS or (expected is None and len(cells) < min_columns):
            return too_few_columns(path, line, number, len(cells), min_columns)
        if expected is None:
            expected = len(cells)
        elif len(cells) != expected:
            return DataError(
                f"got {len(cells)} columns, expected {expected} like the first line: {line.strip()!r}", path, number
            )
        for index, cell in enumerate(cells):
            if not _NUMBER.fullmatch(cell):
                return DataError(f"column {index + 1} is not a number: {cell.strip()!r}", path, number)
    return None


def _parse_slowly(lines: list[str]) -> np.ndarray:
    """Every line through Python's float(), for the files numpy refuses although each cell is a number."""
    return np.array([[float(cell) for cell in line.split(",")] for line in lines], dtype=np.float64)


def read_gt(path: Path, min_columns: int = MIN_COLUMNS) -> GtTable:
    """Parse a gt file; an empty file gives an empty table (the caller reports it).

    ``min_columns``: the fewest columns a line may have (6 to 9); columns 7-9 that a file
    lacks are read as 1. Every error names the file and, for a bad line, its number.
    """
    path = Path(path)
    if not MIN_COLUMNS <= min_columns <= MOT_COLUMNS:
        raise ValueError(f"min_columns must be {MIN_COLUMNS} to {MOT_COLUMNS}, got {min_columns}")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"cannot read gt file: {exc}", path) from None
    lines, numbers = _lines(text)
    if not lines:
        empty_i = np.zeros(0, np.int64)
        return GtTable(path, empty_i, empty_i, np.zeros((0, 4)), empty_i, empty_i, np.zeros(0), empty_i)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            # comments=None: a '#' inside a data line is an error, not the silent end of the line
            values = np.loadtxt(io.StringIO("\n".join(lines)), delimiter=",", ndmin=2, dtype=np.float64, comments=None)
    except (ValueError, UserWarning):
        error = _diagnose(path, lines, numbers, min_columns)
        if error is not None:
            raise error from None
        values = _parse_slowly(lines)  # a safety net: numpy refused a file whose every cell is a number
    if values.shape[1] < min_columns:
        error = _diagnose(path, lines, numbers, min_columns)
        raise error if error is not None else too_few_columns(path, lines[0], numbers[0], values.shape[1], min_columns)
    if not np.all(np.isfinite(values)):
        row, col = np.argwhere(~np.isfinite(values))[0]
        raise DataError(f"column {col + 1} is not a finite number: {lines[row].strip()!r}", path, numbers[row])
    n, ncols = values.shape
    ones = np.ones(n)
    flag = values[:, 6] if ncols > 6 else ones
    cls = values[:, 7] if ncols > 7 else ones
    vis = values[:, 8] if ncols > 8 else ones
    for name, column in (("frame", values[:, 0]), ("track id", values[:, 1]), ("flag", flag), ("class", cls)):
        bad = np.flatnonzero(column != np.round(column))
        if bad.size:
            row = int(bad[0])
            hint = " (a detection file's confidence?)" if name == "flag" else ""
            raise DataError(f"{name} must be an integer{hint}: {lines[row].strip()!r}", path, numbers[row])
        bad = np.flatnonzero(np.abs(column) > INT32_MAX)
        if bad.size:
            row = int(bad[0])
            raise DataError(
                f"{name} {column[row]:.0f} is out of range (at most {INT32_MAX} in magnitude): {lines[row].strip()!r}",
                path,
                numbers[row],
            )
    return GtTable(
        path=path,
        frame=values[:, 0].astype(np.int64),
        track_id=values[:, 1].astype(np.int64),
        xywh=values[:, 2:6].copy(),
        flag=flag.astype(np.int64),
        cls=cls.astype(np.int64),
        visibility=vis.astype(np.float64),
        line=np.asarray(numbers, dtype=np.int64),
    )
