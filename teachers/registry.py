"""The one registry of teacher adapters, and the ``NAME:key=value,...`` spec syntax.

Each entry names the module that holds the adapter, so importing this registry imports no
model code; adapter modules themselves import torch/transformers lazily.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from labelgen.errors import ConfigError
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
register(DEPTH, "file", "teachers.depth_file:FileDepth")
register(DEPTH, "groundplane", "teachers.groundplane:GroundPlaneDepth")
register(DEPTH, "vda", "teachers.vda.adapter:VideoDepthAnythingTeacher")
register(DEPTH, "depth-anything-v2", "teachers.depth_anything_v2:DepthAnythingV2Teacher")
# Segmenters
register(SEGMENTER, "box", "teachers.seg_simple:BoxSegmenter")
register(SEGMENTER, "ellipse", "teachers.seg_simple:EllipseSegmenter")
register(SEGMENTER, "grabcut", "teachers.grabcut:GrabCutSegmenter")
register(SEGMENTER, "occluder", "teachers.occluder:OccluderSegmenter")
register(SEGMENTER, "file", "teachers.seg_file:FileSegmenter")
register(SEGMENTER, "sam2", "teachers.sam2:Sam2Segmenter")
register(SEGMENTER, "edgetam", "teachers.sam2:EdgeTamSegmenter")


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
    unknown = sorted(set(raw) - set(cls.options))
    if unknown:
        known = ", ".join(cls.options) or "none"
        raise ConfigError(f"teacher '{name}': unknown option(s) {', '.join(unknown)}; known: {known}")
    options = {key: opt.default for key, opt in cls.options.items()}
    for key, value in raw.items():
        options[key] = cls.options[key].parse(key, value, name)
    return cls, options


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
