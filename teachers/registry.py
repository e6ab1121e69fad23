"""The one registry of teacher adapters, and the ``NAME:key=value,...`` spec syntax.

Each entry names the module that holds the adapter, so importing this registry imports no
model code; adapter modules themselves import torch/transformers lazily.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

from teachers.errors import ConfigError
from teachers.base import DepthTeacher, Segmenter, Teacher

DEPTH = "depth"
SEGMENTER = "segmenter"


@dataclass(frozen=True)
class Entry:
    name: str
    role: str  # DEPTH or SEGMENTER
    target: str  # "module:Class"

    def load_class(self) -> type[Teacher]:
        module_name, class_name = self.target.split(":")
        return getattr(importlib.import_module(module_name), class_name)


_ENTRIES: dict[tuple[str, str], Entry] = {}


def register(role: str, name: str, target: str) -> None:
    """Register an adapter class (given as ``"module:Class"``) under ``name`` for ``role``."""
    if role not in (DEPTH, SEGMENTER):
        raise ValueError(f"role must be {DEPTH!r} or {SEGMENTER!r}, got {role!r}")
    _ENTRIES[(role, name)] = Entry(name, role, target)


# Depth teachers
register(DEPTH, "file", "teachers.depth.file:FileDepth")
register(DEPTH, "groundplane", "teachers.depth.groundplane:GroundPlaneDepth")
register(DEPTH, "vda", "teachers.depth.vda.adapter:VideoDepthAnythingTeacher")
register(DEPTH, "depth-anything-v2", "teachers.depth.depth_anything_v2:DepthAnythingV2Teacher")
register(DEPTH, "hf-depth", "teachers.depth.hf_depth:HfDepthTeacher")
# Segmenters
register(SEGMENTER, "box", "teachers.segment.simple:BoxSegmenter")
register(SEGMENTER, "ellipse", "teachers.segment.simple:EllipseSegmenter")
register(SEGMENTER, "grabcut", "teachers.segment.grabcut:GrabCutSegmenter")
register(SEGMENTER, "occluder", "teachers.segment.occluder:OccluderSegmenter")
register(SEGMENTER, "file", "teachers.segment.file:FileSegmenter")
register(SEGMENTER, "sam2", "teachers.segment.sam2:Sam2Segmenter")
register(SEGMENTER, "edgetam", "teachers.segment.sam2:EdgeTamSegmenter")


def entries(role: str | None = None) -> list[Entry]:
    return [e for (r, _), e in sorted(_ENTRIES.items()) if role is None or r == role]


def names(role: str) -> list[str]:
    return [e.name for e in entries(role)]


def parse_spec(spec: str) -> tuple[str, dict[str, str]]:
    """Split ``NAME`` or ``NAME:key=value,key=value`` into the name and raw option strings."""
    name, _, rest = spec.strip().partition(":")
    if not name:
        raise ConfigError(f"empty teacher spec {spec!r}: expected NAME or NAME:key=value,...")
    raw: dict[str, str] = {}
    if rest:
        for item in rest.split(","):
            key, eq, value = item.partition("=")
            if not eq or not key.strip():
                raise ConfigError(f"teacher spec {spec!r}: expected key=value, got {item!r}")
            raw[key.strip()] = value.strip()
    return name, raw


def resolve(role: str, spec: str) -> tuple[type[Teacher], dict[str, Any]]:
    """The adapter class for a spec, with its options parsed, typed and defaulted."""
    name, raw = parse_spec(spec)
    entry = _ENTRIES.get((role, name))
    if entry is None:
        raise ConfigError(f"unknown {role} teacher {name!r}; known: {', '.join(names(role))}")
    cls = entry.load_class()
    # The strings are parsed and checked (type, range, choices) by the class's own declarations,
    # the same code that checks a teacher built directly; required options are checked when the
    # teacher is built.
    return cls, cls.check_options(raw, require=False)


def build(role: str, spec: str, device: str = "cpu") -> Teacher:
    """Instantiate the teacher a spec names (loads its model, if it has one)."""
    cls, options = resolve(role, spec)
    teacher = cls(device=device, **options)
    expected = DepthTeacher if role == DEPTH else Segmenter
    if not isinstance(teacher, expected):
        raise TypeError(f"{cls.__name__} is registered as a {role} teacher but is not a {expected.__name__}")
    return teacher


def build_depth(spec: str, device: str = "cpu") -> DepthTeacher:
    return build(DEPTH, spec, device)  # type: ignore[return-value]


def build_segmenter(spec: str, device: str = "cpu") -> Segmenter:
    return build(SEGMENTER, spec, device)  # type: ignore[return-value]


# labelgen's own synthetic sequences (labelgen.synthetic) say so in their seqinfo.ini:
#     [labelgen]
#     synthetic = true
# configparser ignores the extra section everywhere else, so the marker survives copies of the
# folder and costs real datasets nothing.
SYNTHETIC_SECTION = "labelgen"
SYNTHETIC_KEY = "synthetic"


def is_synthetic(sequence_dir: Path | str) -> bool:
    """True when ``sequence_dir``'s seqinfo.ini carries labelgen's synthetic-data marker."""
    import configparser

    parser = configparser.ConfigParser(interpolation=None)
    try:
        parser.read_string(Path(sequence_dir, "seqinfo.ini").read_text(encoding="utf-8-sig"))
        return parser.getboolean(SYNTHETIC_SECTION, SYNTHETIC_KEY, fallback=False)
    except (OSError, UnicodeDecodeError, ValueError, configparser.Error):
        return False


def stand_in_warning(
    depth_teacher: Teacher | type[Teacher],
    segmenter: Teacher | type[Teacher],
    sequences: Iterable[Any] = (),
) -> str | None:
    """The line to log when a run labels real data with stand-in teachers, or None.

    ``sequences`` are the sequences to label (``Sequence`` objects or their folders): None when
    no teacher is a stand-in, or when every sequence is labelgen's synthetic data (see
    :func:`is_synthetic`), where stand-ins are the point. Without sequences, stand-ins warn.
    """
    stand_ins = [
        f"{role} '{teacher.name}'"
        for role, teacher in (("depth", depth_teacher), ("segmenter", segmenter))
        if getattr(teacher, "stand_in", False)
    ]
    if not stand_ins:
        return None
    dirs = [Path(getattr(seq, "path", seq)) for seq in sequences]
    if dirs and all(is_synthetic(d) for d in dirs):
        return None
    real = {
        role: ", ".join(e.name for e in entries(role) if not e.load_class().stand_in) for role in (DEPTH, SEGMENTER)
    }
    return (
        f"stand-in teacher(s) {' and '.join(stand_ins)}: these labels are CPU approximations, not the "
        "paper's teachers' labels (fine to test a pipeline, not to train on); real teachers: "
        f"--depth {real[DEPTH] or 'none'}, --segmenter {real[SEGMENTER] or 'none'}"
    )
