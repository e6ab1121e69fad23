"""Reading MOT-format ``gt.txt``: ``frame,id,x,y,w,h[,flag,class,visibility,...]`` per line.

Fast path: numpy's C parser over the whole file. If it refuses the file, a line-by-line pass
finds the first bad line and reports it with its number, so the user gets ``gt.txt:17: ...``
rather than a parser traceback.
"""

from __future__ import annotations

import io
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from labelgen.errors import DataError

MIN_COLUMNS = 6  # frame, id, x, y, w, h; flag, class and visibility default to 1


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
    for number, line in enumerate(text.splitlines(), start=1):
        # Skip '#' comment lines as np.loadtxt does, so rows and line numbers stay aligned.
        if line.strip() and not line.lstrip().startswith("#"):
            kept.append(line)
            numbers.append(number)
    return kept, numbers


def _diagnose(path: Path, lines: list[str], numbers: list[int]) -> DataError:
    """The first line that the fast parser could not take, as a located error."""
    expected = None
    for line, number in zip(lines, numbers):
        cells = [c.strip() for c in line.split(",")]
        if len(cells) < MIN_COLUMNS:
            return DataError(
                f"expected at least {MIN_COLUMNS} comma-separated columns "
                f"(frame,id,x,y,w,h,flag,class,visibility), got {len(cells)}: {line.strip()!r}",
                path,
                number,
            )
        if expected is None:
            expected = len(cells)
        elif len(cells) != expected:
            return DataError(
                f"got {len(cells)} columns, expected {expected} like the first line: {line.strip()!r}", path, number
            )
        for index, cell in enumerate(cells):
            try:
                float(cell)
            except ValueError:
                return DataError(f"column {index + 1} is not a number: {cell!r}", path, number)
    return DataError("could not parse the file", path)


def read_gt(path: Path) -> GtTable:
    """Parse a gt file; an empty file gives an empty table (the caller reports it)."""
    path = Path(path)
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
            values = np.loadtxt(io.StringIO("\n".join(lines)), delimiter=",", ndmin=2, dtype=np.float64)
    except (ValueError, UserWarning):
        raise _diagnose(path, lines, numbers) from None
    if values.shape[1] < MIN_COLUMNS:
        raise _diagnose(path, lines, numbers)
    if not np.all(np.isfinite(values)):
        row, col = np.argwhere(~np.isfinite(values))[0]
        raise DataError(f"column {col + 1} is not a finite number: {lines[row].strip()!r}", path, numbers[row])
    frame_f, id_f = values[:, 0], values[:, 1]
    for name, column in (("frame", frame_f), ("track id", id_f)):
        bad = np.flatnonzero(column != np.round(column))
        if bad.size:
            row = int(bad[0])
            raise DataError(f"{name} must be an integer: {lines[row].strip()!r}", path, numbers[row])
    n = values.shape[0]
    ones = np.ones(n)
    flag = values[:, 6] if values.shape[1] > 6 else ones
    cls = values[:, 7] if values.shape[1] > 7 else ones
    vis = values[:, 8] if values.shape[1] > 8 else ones
    return GtTable(
        path=path,
        frame=frame_f.astype(np.int64),
        track_id=id_f.astype(np.int64),
        xywh=values[:, 2:6].copy(),
        flag=flag.astype(np.int64),
        cls=cls.astype(np.int64),
        visibility=vis.astype(np.float64),
        line=np.asarray(numbers, dtype=np.int64),
    )
