"""COCO *compressed* run-length encoding of binary masks (the ``counts`` string of MOTS and COCO).

Format, as this module implements it:

* The mask (H, W) is read in **column-major** order (down the first column, then the next),
  giving H*W pixels.
* It is cut into runs of equal value, **alternating, starting with background** (0). The
  first count is 0 when the first pixel is foreground; the counts sum to H*W.
* Each count with 0-based index ``i > 2`` (the fourth one on) is replaced by its difference to
  the count two before it (``counts[i] - counts[i - 2]``, which can be negative); the first
  three are stored as they are.
* Each resulting integer is written as a little-endian sequence of 5-bit groups, one ASCII
  character per group: ``chr(48 + group | 0x20)`` while more groups follow, ``chr(48 + group)``
  for the last one. Bit 0x10 of the last group is the sign: a value ends when the remaining
  bits are all 0 (bit 0x10 clear) or all 1 (bit 0x10 set, the value is sign-extended).

So every character lies in ``'0'`` (48) .. ``'o'`` (111). An all-background 2x2 mask is ``"4"``
(one run of 4), an all-foreground one ``"04"`` (runs 0 and 4).
"""

from __future__ import annotations

import numpy as np

_OFFSET = 48
_MAX_CHARS = 12  # 60 bits: far beyond any real count, and safe in int64


class RleError(ValueError):
    """A counts string that does not parse, or does not fit the stated mask size."""


def string_to_counts(counts: str) -> np.ndarray:
    """The run lengths (int64) that a compressed counts string encodes."""
    if not isinstance(counts, str):
        raise RleError(f"RLE counts must be a string, got {type(counts).__name__}")
    try:
        raw = counts.encode("ascii")
    except UnicodeEncodeError:
        raise RleError("RLE counts contain non-ASCII characters") from None
    if not raw:
        raise RleError("RLE counts are empty")
    codes = np.frombuffer(raw, np.uint8).astype(np.int64) - _OFFSET
    bad = np.flatnonzero((codes < 0) | (codes > 63))
    if bad.size:
        pos = int(bad[0])
        raise RleError(f"RLE character {counts[pos]!r} at position {pos} is outside '0'..'o'")
    last = (codes & 0x20) == 0  # no continuation bit: the last character of a value
    if not last[-1]:
        raise RleError("RLE counts end in the middle of a value (last character has its continuation bit set)")
    ends = np.flatnonzero(last)
    starts = np.concatenate([[0], ends[:-1] + 1])
    lengths = ends - starts + 1
    if lengths.max() > _MAX_CHARS:
        raise RleError(f"RLE value of {int(lengths.max())} characters is too large")
    value_of = np.repeat(np.arange(ends.size), lengths)
    shift = 5 * (np.arange(codes.size) - starts[value_of])
    values = np.add.reduceat((codes & 0x1F) << shift, starts)
    negative = (codes[ends] & 0x10) != 0
    values[negative] -= np.int64(1) << (5 * lengths[negative])  # sign extension
    run = values.copy()
    run[1::2] = np.cumsum(values[1::2])  # undo the differences to the count two before (i > 2)
    run[2::2] = np.cumsum(values[2::2])
    if np.any(run < 0):
        i = int(np.flatnonzero(run < 0)[0])
        raise RleError(f"RLE count {i} is negative ({int(run[i])})")
    return run


def counts_to_string(runs) -> str:
    """The compressed counts string of a sequence of run lengths (background run first)."""
    runs = np.asarray(runs, dtype=np.int64).ravel()
    if runs.size and runs.min() < 0:
        raise RleError("run lengths must not be negative")
    values = runs.copy()
    values[3:] -= runs[1:-2]
    out: list[str] = []
    for x in values.tolist():
        while True:
            group = x & 0x1F
            x >>= 5  # arithmetic shift: negative values tend to -1
            more = x != -1 if group & 0x10 else x != 0
            out.append(chr(_OFFSET + (group | 0x20 if more else group)))
            if not more:
                break
    return "".join(out)


def mask_to_runs(mask: np.ndarray) -> np.ndarray:
    """Column-major run lengths of a 2-D mask, starting with a (possibly empty) background run."""
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"mask must be 2-D (H, W), got shape {mask.shape}")
    flat = mask.astype(bool).ravel(order="F")
    if flat.size == 0:
        return np.zeros(1, np.int64)
    change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    runs = np.diff(bounds)
    if flat[0]:
        runs = np.concatenate([[0], runs])
    return runs.astype(np.int64)


def encode_rle(mask: np.ndarray) -> str:
    """The COCO compressed counts string of a 2-D mask (bool, or numbers: nonzero = foreground)."""
    return counts_to_string(mask_to_runs(mask))


def decode_rle(counts: str, height: int, width: int) -> np.ndarray:
    """The (height, width) bool mask of a COCO compressed counts string.

    Raises :class:`RleError` (a ValueError) when the string does not parse or its runs do not
    add up to ``height * width``.
    """
    height, width = int(height), int(width)
    if height < 0 or width < 0:
        raise RleError(f"mask size must not be negative, got {height}x{width} (h x w)")
    runs = string_to_counts(counts)
    total = int(runs.sum())
    if total != height * width:
        raise RleError(f"RLE decodes to {total} pixels, expected h*w = {height}*{width} = {height * width}")
    values = (np.arange(runs.size) % 2).astype(bool)
    flat = np.repeat(values, runs)
    return flat.reshape((width, height)).T.copy()
