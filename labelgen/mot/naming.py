"""Names that become paths, and the number an image's name gives its frame.

**One naming rule.** A sequence is named after its folder on disk (:func:`sequence_name`), never
after anything a file says: shards (``OUT/<folder>.h5``), their locks and temp files, COCO
``file_name``s, QA thumbnails and ``--sequences`` / ``--seqmap`` matching all use the folder's
name, so nothing read from a file can put a path outside ``--out``. ``seqinfo.ini``'s ``name``
is only compared with it (a different one is reported); one that is not a single safe path
component is an error naming the file and line (:mod:`labelgen.mot.seqinfo`).

**A frame's number is its own.** MOT numbering is the number in the image's file name
(:func:`number_images`): ``000042.jpg`` is frame 42 however many files sort before it. The
sequence's naming pattern is the shape most of its image names share (hidden files, such as
macOS ``._`` forks, never count) (digit runs as ``#``,
e.g. ``######.jpg``); the frame number is the digit run that varies between them. Files that do
not follow the pattern (``000001 (copy).jpg``, ``._000001.jpg``, ``Thumbs.db``) are left out and
listed; two images with one number are an error naming both. Names that start at 0
(QuadTrack, KITTI-style ``000000.jpg``) are numbered from 0: frame = number + 1. Only when no
image name carries a number at all is frame k the k-th image in sorted order.
"""

from __future__ import annotations

import re
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from labelgen.errors import DataError

INT32_MAX = 2**31 - 1  # frame numbers are stored as int32
#: Bytes a sequence name may have: its shard's temp file ``.<name>.h5.<pid>.partial`` must stay
#: within the 255 bytes most filesystems allow a file name.
MAX_NAME_BYTES = 200
_DIGITS = re.compile(r"\d+", re.ASCII)
LISTED = 5  # left-out file names quoted in a message


def unsafe_component(name: str) -> str | None:
    """Why ``name`` cannot be one path component (a file or folder name), or None when it can.

    A safe component is not empty, not ``.`` or ``..``, has no ``/``, ``\\``, NUL or other
    control character, no leading or trailing whitespace, and at most :data:`MAX_NAME_BYTES` bytes.
    """
    if not name:
        return "it is empty"
    if name in (".", ".."):
        return f"{name!r} names a folder, not a file"
    for bad, what in (("/", "'/'"), ("\\", "'\\'")):
        if bad in name:
            return f"it contains {what} (a path, not a name)"
    if any(ord(c) < 32 or ord(c) == 127 for c in name):
        return "it contains a control character"
    if name != name.strip():
        return "it starts or ends with whitespace"
    if len(name.encode("utf-8", "surrogateescape")) > MAX_NAME_BYTES:
        return f"it is longer than {MAX_NAME_BYTES} bytes"
    return None


def sequence_name(path: Path) -> str:
    """The name of the sequence folder ``path``: its own name on disk (``.`` resolved), checked by
    :func:`unsafe_component` (a DataError naming the folder otherwise)."""
    name = Path(path).resolve().name
    reason = unsafe_component(name)
    if reason is not None:
        raise DataError(f"the sequence folder's name {name!r} cannot name a shard: {reason}", path)
    return name


@dataclass(frozen=True)
class NumberedImages:
    """A sequence's images and their frame numbers (:func:`number_images`).

    ``paths`` (F,) sorted by frame; ``frames`` (F,) int64 gt frame numbers (1-based); ``numbering``
    ``"name"`` or ``"position"``; ``pattern`` the naming pattern shown to users (``######.jpg``);
    ``left_out`` entries of the folder that are not images of the sequence; ``unreadable`` images
    that match the pattern but cannot be read (path, reason); ``notes`` what a user should know
    about the numbering (logged, never an error).
    """

    paths: tuple[Path, ...]
    frames: np.ndarray
    numbering: str
    pattern: str
    left_out: tuple[str, ...] = ()
    unreadable: tuple[tuple[Path, str], ...] = ()
    notes: tuple[str, ...] = ()


def _shape(stem: str) -> str:
    return _DIGITS.sub("#", stem)


def _shown_pattern(stem: str, run: int, ext: str) -> str:
    """``stem`` with its frame-number run as one ``#`` per digit: ``000001`` -> ``######``."""
    parts = _DIGITS.split(stem)
    runs = _DIGITS.findall(stem)
    out = parts[0]
    for k, digits in enumerate(runs):
        out += ("#" * len(digits) if k == run else digits) + parts[k + 1]
    return out + ext


def listed(names: list[str] | tuple[str, ...], limit: int = LISTED) -> str:
    """``'a', 'b', 'c' and 4 more``: the first ``limit`` names quoted."""
    head = ", ".join(repr(n) for n in names[:limit])
    return head + (f" and {len(names) - limit} more" if len(names) > limit else "")


def number_images(image_dir: Path, ext: str) -> NumberedImages:
    """The images of ``image_dir`` with extension ``ext`` (case-insensitive) and their frame
    numbers, by the rule in the module docstring. Errors (DataError naming the folder or the
    files): no image at all, two images of one number, names that differ in more than one number,
    numbers beyond int32."""
    image_dir = Path(image_dir)
    try:
        entries = sorted(image_dir.iterdir(), key=lambda p: p.name)
    except OSError as exc:
        raise DataError(f"cannot list the image folder: {exc.strerror or exc}", image_dir) from None
    images: list[Path] = []
    left_out: list[str] = []
    unreadable: list[tuple[Path, str]] = []
    for entry in entries:
        if entry.name.startswith(".") or entry.suffix.lower() != ext.lower():  # hidden: ._ forks, .DS_Store
            left_out.append(entry.name + ("/" if entry.is_dir() else ""))
        elif entry.is_file():
            images.append(entry)
        elif entry.is_symlink() and not entry.exists():
            unreadable.append((entry, "broken symbolic link"))
        else:
            left_out.append(entry.name + ("/" if entry.is_dir() else ""))
    if not images:
        raise DataError(f"no {ext} images" + (f" (found only {listed(left_out)})" if left_out else ""), image_dir)
    numbered = [p for p in images if _DIGITS.search(p.stem)]
    if not numbered:
        paths = tuple(images)  # sorted by name
        note = (f"image names carry no frame numbers ({listed([p.name for p in images], 2)}): frame k is the k-th "
                "image in sorted order")
        return NumberedImages(paths, np.arange(1, len(paths) + 1, dtype=np.int64), "position", "(sorted names)",
                              tuple(sorted(left_out)), tuple(unreadable), (note,))
    shapes = Counter(_shape(p.stem) for p in numbered)
    best = max(shapes.items(), key=lambda item: (item[1], -len(item[0]), item[0]))[0]
    follow = [p for p in numbered if _shape(p.stem) == best]
    left_out = sorted(left_out + [p.name for p in images if _shape(p.stem) != best])
    runs = [_DIGITS.findall(p.stem) for p in follow]
    varying = [k for k in range(len(runs[0])) if len({r[k] for r in runs}) > 1]
    if len(varying) > 1:
        raise DataError(
            f"image names differ in more than one number ({listed([p.name for p in follow], 3)}): cannot tell which "
            "is the frame number",
            image_dir,
        )
    run = varying[0] if varying else len(runs[0]) - 1
    numbers = np.array([int(r[run]) for r in runs], dtype=np.int64)
    order = np.argsort(numbers, kind="stable")
    follow = [follow[k] for k in order]
    numbers = numbers[order]
    same = np.flatnonzero(numbers[1:] == numbers[:-1])
    if same.size:
        a, b = follow[int(same[0])], follow[int(same[0]) + 1]
        raise DataError(f"images {a.name!r} and {b.name!r} both have frame number {int(numbers[same[0]])}", image_dir)
    if numbers[-1] > INT32_MAX - 1:
        raise DataError(
            f"image names are numbers up to {numbers[-1]} (timestamps?), beyond the largest frame number "
            f"{INT32_MAX}: rename the images to their frame numbers",
            image_dir,
        )
    notes: list[str] = []
    frames = numbers
    if numbers[0] == 0:
        frames = numbers + 1
        notes.append(f"image numbers start at 0 ({follow[0].name}): frame = image number + 1")
    pattern = _shown_pattern(follow[0].stem, run, follow[0].suffix)
    return NumberedImages(tuple(follow), frames, "name", pattern, tuple(left_out), tuple(unreadable), tuple(notes))
