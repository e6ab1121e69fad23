"""``seqinfo.ini``: the per-sequence metadata every MOTChallenge-style dataset ships."""

from __future__ import annotations

import configparser
import math
import re
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Callable, Mapping

from labelgen.errors import DataError
from labelgen.mot.naming import unsafe_component

REQUIRED_KEYS = ("name", "imDir", "frameRate", "seqLength", "imWidth", "imHeight", "imExt")
MAX_SIDE = 1 << 20  # pixels: beyond any real camera (gigapixel panoramas are ~27k wide), within int32 maths
MAX_FRAMES = 2**31 - 1  # frame numbers are stored as int32


@dataclass(frozen=True)
class SeqInfo:
    """The ``[Sequence]`` section of ``seqinfo.ini``; sizes in pixels, rate in frames/s."""

    name: str
    im_dir: str
    frame_rate: float
    seq_length: int
    width: int
    height: int
    im_ext: str
    path: Path
    lines: Mapping[str, int] = field(default_factory=dict, compare=False)  # key -> 1-based line in the file

    def line(self, key: str) -> int | None:
        """The line of ``key`` in the file, for messages (None if unknown)."""
        return self.lines.get(key)


_KEY = re.compile(r"^\s*([^=:\s][^=:]*?)\s*[=:]")
_SECTION = re.compile(r"^\s*\[([^\]]*)\]")


def _key_lines(text: str) -> dict[str, int]:
    """The 1-based line of each key of the ``[Sequence]`` section (the first occurrence)."""
    lines: dict[str, int] = {}
    section = None
    for number, line in enumerate(text.splitlines(), start=1):
        head = _SECTION.match(line)
        if head:
            section = head.group(1).strip()
            continue
        key = _KEY.match(line)
        if section == "Sequence" and key and not line.lstrip().startswith(("#", ";")):
            lines.setdefault(key.group(1), number)
    return lines


def check_image_dir(im_dir: str) -> str | None:
    """Why ``imDir`` cannot name a folder inside the sequence folder, or None when it can: it must be
    a relative path without ``..`` (either separator), such as ``img1``."""
    if not im_dir:
        return "is empty"
    if PurePosixPath(im_dir).is_absolute() or PureWindowsPath(im_dir).is_absolute() or PureWindowsPath(im_dir).drive:
        return "is an absolute path"
    if ".." in PureWindowsPath(im_dir).parts or ".." in PurePosixPath(im_dir).parts:
        return "goes up with '..'"
    if any(ord(c) < 32 for c in im_dir):
        return "contains a control character"
    return None


def read_seqinfo(path: Path) -> SeqInfo:
    """Parse ``path``; a missing file, section or key, or a bad number, names the file."""
    path = Path(path)
    if not path.is_file():
        raise DataError("missing seqinfo.ini (a sequence folder needs one)", path)
    parser = configparser.ConfigParser(interpolation=None)
    parser.optionxform = str  # keys are case-sensitive camelCase
    try:
        text = path.read_text(encoding="utf-8-sig")
        parser.read_string(text, source=str(path))
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"cannot read seqinfo.ini: {exc}", path) from None
    except configparser.Error as exc:
        line = getattr(exc, "lineno", None)
        reason = exc.message.splitlines()[0]
        errors = getattr(exc, "errors", None)  # ParsingError: [(lineno, repr(line)), ...], no .lineno
        if line is None and errors:
            line, reason = errors[0][0], f"cannot parse {errors[0][1]}"
        raise DataError(f"not a valid ini file: {reason}", path, line) from None
    if not parser.has_section("Sequence"):
        raise DataError("no [Sequence] section", path)
    section = parser["Sequence"]
    lines = _key_lines(text)
    missing = [key for key in REQUIRED_KEYS if key not in section]
    if missing:
        raise DataError(f"missing key(s) {', '.join(missing)} in [Sequence]", path)

    def number(key: str, kind: type, maximum: float = math.inf) -> int | float:
        raw = section[key].strip()
        line = lines.get(key)
        try:
            value = float(raw)
        except ValueError:
            raise DataError(f"{key}={raw!r} is not a number", path, line) from None
        if kind is int and math.isfinite(value):
            if value != int(value):
                raise DataError(f"{key}={raw!r} is not a whole number", path, line)
            value = int(value)
        if not math.isfinite(value):
            raise DataError(f"{key}={raw!r} is not a finite number", path, line)
        if value <= 0:
            raise DataError(f"{key}={raw!r} must be positive", path, line)
        if value > maximum:
            raise DataError(f"{key}={raw!r} is too large (at most {maximum})", path, line)
        return value

    def path_part(key: str, check: Callable[[str], str | None], message: str) -> str:
        """The value of ``key``, or a DataError on its line: ``message`` with {value} and {reason}."""
        value = section[key].strip()
        reason = check(value)
        if reason is not None:
            raise DataError(message.format(value=f"{key}={value!r}", reason=reason), path, lines.get(key))
        return value

    name = path_part("name", lambda v: unsafe_component(v) if v else None,
                     "{value} is not a single safe file name: {reason} (shards are named after the sequence folder; "
                     "fix or remove the name)")
    im_dir = path_part("imDir", check_image_dir,
                       "{value} {reason}: it must name a folder inside the sequence folder (a relative path "
                       "without '..', such as img1)")
    ext = path_part("imExt", lambda v: unsafe_component(v.lstrip(".")) if v.lstrip(".") else "it is empty",
                    "{value} is not a file extension: {reason}")
    return SeqInfo(
        name=name,
        im_dir=im_dir,
        frame_rate=float(number("frameRate", float)),
        seq_length=int(number("seqLength", int, MAX_FRAMES)),
        width=int(number("imWidth", int, MAX_SIDE)),
        height=int(number("imHeight", int, MAX_SIDE)),
        im_ext=ext if ext.startswith(".") else "." + ext,
        path=path,
        lines=lines,
    )
