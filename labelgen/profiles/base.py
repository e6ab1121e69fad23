"""What a labelling profile is: its settings, the options it reads, and the label job's skeleton.

A profile is one frozen dataclass: its fields are its settings, declared with :func:`option` (the
command-line flag, the help, whether the field enters the configuration hash), so the settings,
their defaults, the options a profile reads and the CLI's flags are written once. The base class
owns the control flow of labelling one sequence (:meth:`Profile.label`: start the teacher, open
the shard, count the frames, record the finishing attributes, check the labels' health); a
profile fills the hooks: :meth:`Profile._label` writes the frames, :meth:`Profile.check_teachers`
refuses teachers it cannot run, :meth:`Profile.skip_reason` adds its own skip rules. A new
trainer's conventions are one module with one such class (found by :mod:`labelgen.profiles.registry`)
plus its section of the shard schema.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, ClassVar, Mapping

import numpy as np

from labelgen import __version__
from labelgen.errors import ConfigError
from labelgen.fingerprint import ATTRIBUTE as FINGERPRINT_ATTRIBUTE
from labelgen.mot import Sequence
from labelgen.profiles.registry import profile_class
from labelgen.shard.frames import FrameSink
from labelgen.shard.storage import Storage
from labelgen.shard.writer import ShardWriter
from teachers.base import DepthTeacher, Segmenter

#: Where a field's declaration lives in its metadata.
OPTION = "labelgen.option"


@dataclass(frozen=True)
class OptionSpec:
    """A profile field as an option: its flag, help text, and whether it changes the labels (hashed)."""

    flag: str
    help: str
    hashed: bool = True
    choices: tuple[str, ...] | None = None
    many: bool = False  # a comma-separated list on the command line (a tuple in Python)


def option(default: Any, flag: str, help: str, *, hashed: bool = True, choices: tuple[str, ...] | None = None,
           many: bool = False) -> Any:
    """A profile setting: a dataclass field with its default and its :class:`OptionSpec`."""
    return field(default=default, metadata={OPTION: OptionSpec(flag, help, hashed, choices, many)})


@dataclass(frozen=True)
class LabelTask:
    """One sequence to label into ``out_path`` with built teachers: what every profile's job needs."""

    seq: Sequence
    depth_teacher: DepthTeacher
    segmenter: Segmenter
    out_path: Path
    features: tuple[str, ...] = ()  # feature maps asked for (a profile may store others: stored_features)
    save_depth: bool = False
    storage: Storage = field(default_factory=Storage)
    config_hash: str = ""
    input_fingerprint: str = ""  # the labelgen.fingerprint text the shard records
    on_frame: Callable[[], None] | None = None  # called once per frame written (progress)
    decode_workers: int = 2
    overlap: bool = True


@dataclass(frozen=True)
class LabelOutcome:
    """What labelling one sequence gave: counts from the shard as written, and its health findings."""

    path: Path
    frames: int
    instances: int
    flagged: int  # labelgen.labels.count_flagged
    seconds: float
    warnings: tuple[str, ...] = ()  # labelgen.health findings: degenerate labels


@dataclass(frozen=True)
class Profile:
    """Base of every labelling profile (see the module docstring). Subclasses are frozen dataclasses
    whose fields are declared with :func:`option`."""

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""  # one line: what the profile is for (--help)
    why_not: ClassVar[str] = ""  # how it works, completing "--X is not read by --profile NAME (...)"
    #: Its shards label an empty mask with the placeholder 0 (the trainer's convention), not NaN:
    #: such labels are not usable (labelgen.health).
    empty_label_is_placeholder: ClassVar[bool] = False
    #: What its shards add to the common layout, in schemas/shard_v2.json's terms
    #: (``{"attributes": {...}, "groups": {...}, "datasets": {...}}``), checked by ``labelgen validate``
    #: as required in its shards; a plugin declares it here, the built-ins in the schema file itself.
    schema_section: ClassVar[dict[str, Any]] = {}

    def __post_init__(self) -> None:
        self.check()

    # -- declarations ------------------------------------------------------------------------------

    @classmethod
    def option_specs(cls) -> dict[str, tuple[dataclasses.Field, OptionSpec]]:
        """Field name -> (field, its OptionSpec), in declaration order."""
        return {f.name: (f, f.metadata[OPTION]) for f in dataclasses.fields(cls) if OPTION in f.metadata}

    def check(self) -> None:
        """A ConfigError for a setting outside its meaning (called on construction)."""

    def hash_payload(self) -> dict[str, Any]:
        """This profile's part of the configuration hash: its name and every hashed setting."""
        out: dict[str, Any] = {"profile": self.name}
        for name, (_, spec) in self.option_specs().items():
            if spec.hashed:
                value = getattr(self, name)
                out[name] = list(value) if isinstance(value, tuple) else value
        return out

    def stored_features(self, requested: tuple[str, ...], offered: Mapping[str, float]) -> tuple[str, ...]:
        """The feature maps a run stores, given those asked for and those the depth teacher offers."""
        return tuple(requested)

    def check_teachers(self, depth_teacher: DepthTeacher, segmenter: Segmenter) -> None:
        """A ConfigError, before any frame is read, for teachers this profile cannot run."""

    def skip_reason(self, seq: Sequence) -> str | None:
        """Why ``seq`` has nothing to label under this profile (None: label it). Base rules: no gt,
        no box left after the filters; a profile adds its own (calling this one first)."""
        if not seq.has_gt:
            return "no gt/gt.txt (test split?): labels need boxes"
        if seq.rows_kept == 0:
            dropped = ", ".join(f"{n} {why}" for why, n in seq.drops.counts.items())
            return f"no gt boxes left after filtering ({seq.rows_total} rows: {dropped or 'none'})"
        return None

    # -- the label job -------------------------------------------------------------------------------

    def label(self, task: LabelTask) -> LabelOutcome:
        """Label every frame of ``task.seq`` into ``task.out_path`` (a temp file, renamed when complete)."""
        started = time.perf_counter()
        depth_teacher, seq = task.depth_teacher, task.seq
        reason = self.skip_reason(seq)
        if reason is not None:
            raise ConfigError(f"{seq.name}: nothing to label under --profile {self.name}: {reason}")
        self.check_teachers(depth_teacher, task.segmenter)
        depth_teacher.begin_sequence(seq.teacher_info())  # before the provenance is read: it may record a fit
        with ShardWriter(task.out_path, seq.num_frames, **dataclasses.asdict(task.storage)) as writer:
            sink = FrameSink(writer, seq, task.on_frame)
            attrs = self._label(task, sink)
            if sink.frames != seq.num_frames:
                raise RuntimeError(f"profile {self.name} wrote {sink.frames} of {seq.num_frames} frames")
            writer.finish(
                common_attrs(task) | {"profile": self.name} | attrs | sink.norm.value_range(),
                depth_teacher.kind,
                sink.norm.constants(),
            )
        return LabelOutcome(
            task.out_path, seq.num_frames, sink.instances, sink.flagged, time.perf_counter() - started,
            tuple(label_warnings(task.out_path, self.empty_label_is_placeholder)),
        )

    def _label(self, task: LabelTask, sink: FrameSink) -> dict[str, Any]:
        """Write every frame of the sequence, in order, through ``sink`` (``sink.writer`` for the
        profile's own parts of the shard); returns the profile's root attributes."""
        raise NotImplementedError


def get_profile(profile: "str | Profile") -> "Profile":
    """A profile object: ``profile`` itself, or the profile called ``profile`` (built-in or plugin,
    :mod:`labelgen.profiles.registry`) with its defaults."""
    if isinstance(profile, Profile):
        return profile
    if not isinstance(profile, str):
        raise ConfigError(f"profile: expected a name or a Profile, got {type(profile).__name__}")
    cls = profile_class(profile)
    if not issubclass(cls, Profile):
        raise ConfigError(f"profile {profile!r}: {cls.__module__}:{cls.__qualname__} is not a labelgen.profiles.base.Profile")
    return cls()


def dataset_label(seq: Sequence) -> str:
    """``MOT17/train``: the dataset folder's name and the split (folder names on disk, ``.`` resolved)."""
    path = seq.path.resolve()
    root = path.parent.parent if seq.split else path.parent
    return f"{root.name}/{seq.split}" if seq.split else root.name


def common_attrs(task: LabelTask) -> dict[str, Any]:
    """The root attributes every profile records (schemas/shard_v2.md)."""
    seq = task.seq
    return {
        "sequence": seq.name,
        "source": str(seq.path.resolve()),
        "dataset": dataset_label(seq),
        "image_size": np.asarray(seq.size, np.int64),
        "teachers": {"depth": task.depth_teacher.provenance(), "segmenter": task.segmenter.provenance()},
        "labelgen_version": __version__,
        "config_hash": task.config_hash,
        FINGERPRINT_ATTRIBUTE: task.input_fingerprint,
    }


def label_warnings(path: Path, empty_is_placeholder: bool) -> list[str]:
    """What is degenerate about the labels of the shard just written (:mod:`labelgen.health`, the
    definition ``labelgen qa``'s default gates use): one line each, empty when healthy."""
    from labelgen.health import label_health, usable_labels
    from labelgen.shard.reader import open_shard

    with open_shard(path) as shard:
        inst = shard.instances
        usable = usable_labels(inst["depth"], inst["flags"], empty_is_placeholder=empty_is_placeholder)
        attrs = shard.attrs
        teacher_range = (attrs.get("teacher_depth_min"), attrs.get("teacher_depth_max"))
        health = label_health(inst["depth"], usable, inst["track_id"], teacher_range)
    return health.problems()


def check_choice(value: Any, spec: OptionSpec, owner: str) -> None:
    """A ConfigError naming ``spec.flag`` when ``value`` is not one of its choices."""
    if spec.choices is not None and value not in spec.choices:
        raise ConfigError(f"{spec.flag} {value!r}: choose from {', '.join(spec.choices)} (profile {owner})")
