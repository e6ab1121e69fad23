"""``seqinfo.ini``: the per-sequence metadata every MOTChallenge-style dataset ships."""

from __future__ import annotations

import configparser
import math
from dataclasses import dataclass
from pathlib import Path

from labelgen.errors import DataError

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
    missing = [key for key in REQUIRED_KEYS if key not in section]
    if missing:
        raise DataError(f"missing key(s) {', '.join(missing)} in [Sequence]", path)

    def number(key: str, kind: type, maximum: float = math.inf) -> int | float:
        raw = section[key].strip()
        try:
            value = float(raw)
        except ValueError:
            raise DataError(f"{key}={raw!r} is not a number", path) from None
        if kind is int and math.isfinite(value):
            if value != int(value):
                raise DataError(f"{key}={raw!r} is not a whole number", path)
            value = int(value)
        if not math.isfinite(value):
            raise DataError(f"{key}={raw!r} is not a finite number", path)
        if value <= 0:
            raise DataError(f"{key}={raw!r} must be positive", path)
        if value > maximum:
            raise DataError(f"{key}={raw!r} is too large (at most {maximum})", path)
        return value

    ext = section["imExt"].strip()
    return SeqInfo(
        name=section["name"].strip(),
        im_dir=section["imDir"].strip(),
        frame_rate=float(number("frameRate", float)),
        seq_length=int(number("seqLength", int, MAX_FRAMES)),
        width=int(number("imWidth", int, MAX_SIDE)),
        height=int(number("imHeight", int, MAX_SIDE)),
        im_ext=ext if ext.startswith(".") else "." + ext,
        path=path,
    )
