"""The two teacher interfaces, and the records that cross them.

A *depth teacher* turns a window of consecutive frames into depth maps (and optionally
dense feature maps); a *segmenter* turns one frame and its boxes into one mask per box.
Adapters subclass :class:`DepthTeacher` or :class:`Segmenter`, declare their options, and
are registered by name in :mod:`teachers.registry`.

The contract, declared once. A depth teacher declares what it returns as class attributes
(``kind``, ``feature_strides``, ``max_window``, ``required_window``, ``aligns_windows``,
``frames_are_independent``); :meth:`DepthTeacher.resolve` turns them, for given options, into a
:class:`DepthContract` without building the teacher (an adapter whose contract depends on its
options, such as VDA's ``metric`` and ``mode``, overrides ``resolve``; it never assigns these
attributes in ``__init__``). A built teacher holds ``self.contract`` and the same values as
attributes, set in one place, :meth:`DepthTeacher.__init__`. Whatever needs a teacher's kind,
windows or features before building it calls ``cls.resolve(options)``.

Validation once, here. :meth:`DepthTeacher.predict`, :meth:`DepthTeacher.predict_trainer_clip`,
:meth:`Segmenter.segment` and :meth:`Segmenter.segment_many` are template methods: they check the
request against the contract (unknown features, window length) before the adapter's
``_predict`` / ``_predict_trainer_clip`` / ``_segment`` / ``_segment_many`` (or their
``_on_device`` forms) runs, and its result after (one map per frame, the declared kind, exactly the features asked at their declared
strides; one mask per box on its region). Adapters implement only the underscore methods and
repeat none of these checks.

Lazy imports, one rule. An *adapter module* (the module :mod:`teachers.registry` names) holds
the declarations and the glue and imports neither torch nor transformers nor its own model
modules at module level, so that importing it to list teachers and resolve options stays light.
*Model modules* (:mod:`teachers.depth.vda.model`, :mod:`teachers.segment.repvit_model`, the
VDA inference helpers) import torch at the top and define their classes at top level, importable
and picklable by name. The adapter imports the model code inside the function that builds the
model (its ``__init__``, or a ``_load()`` it calls); a method that handles tensors imports torch
itself where it is used. There is no module ``__getattr__``, no class built inside a function,
and no module kept on an instance (``self._torch``).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any, Callable, ClassVar, Mapping, Sequence

import numpy as np

from teachers.checks import check_array
from teachers.errors import ConfigError


class DepthKind(str, Enum):
    """What a depth map's numbers mean."""

    METRIC = "metric"  # metres, larger = farther
    RELATIVE_DISPARITY = "relative_disparity"  # affine-invariant inverse depth, larger = nearer
    PSEUDO = "pseudo"  # a monotone stand-in for depth, larger = farther, no unit

    @property
    def nearer_is_larger(self) -> bool:
        return self is DepthKind.RELATIVE_DISPARITY

    @property
    def is_relative(self) -> bool:
        """Relative kinds are only defined up to scale and shift, so windows get aligned."""
        return self is DepthKind.RELATIVE_DISPARITY


@dataclass(frozen=True)
class DepthContract:
    """What a depth teacher returns for given options, known without building it
    (:meth:`DepthTeacher.resolve`).

    ``kind``: what its depth maps mean. ``features``: the feature maps it can return, name ->
    stride in network-input pixels. ``max_window``: the most frames one call accepts.
    ``required_window``: the (window, stride) it insists on, or None. ``aligns_windows``: it
    returns every window already on one consistent scale (it keeps its own cross-window state),
    so the engine fits no scale and shift and the latest window wins. ``frames_are_independent``:
    a frame's depth depends on that frame alone (no temporal model).
    """

    kind: DepthKind
    features: Mapping[str, float] = field(default_factory=dict)
    max_window: int = 10_000
    required_window: tuple[int, int] | None = None
    aligns_windows: bool = False
    frames_are_independent: bool = False

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "kind", DepthKind(self.kind))
        set_(self, "features", {str(name): float(stride) for name, stride in dict(self.features).items()})
        bad = [name for name, stride in self.features.items() if not stride > 0]
        if bad:
            raise ValueError(f"DepthContract.features: strides must be positive, got {bad}")
        set_(self, "max_window", int(self.max_window))
        if self.max_window < 1:
            raise ValueError(f"DepthContract.max_window: expected >= 1, got {self.max_window}")
        if self.required_window is not None:
            window, stride = (int(v) for v in self.required_window)
            if not 1 <= stride <= window <= self.max_window:
                raise ValueError(
                    f"DepthContract.required_window: expected (window, stride) with 1 <= stride <= window <= "
                    f"max_window={self.max_window}, got {self.required_window!r}"
                )
            set_(self, "required_window", (window, stride))
        set_(self, "aligns_windows", bool(self.aligns_windows))
        set_(self, "frames_are_independent", bool(self.frames_are_independent))


_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off")


def _number_text(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else repr(float(value))


@dataclass(frozen=True)
class Option:
    """One ``key=value`` option of a teacher spec, with what a valid value is.

    ``type`` is str, int, float, bool or Path. ``default`` is used when the option is not given;
    ``None`` as a default means "not set" (the adapter decides, e.g. ``file`` depth's ``scale``)
    unless ``required`` is set, in which case construction refuses a teacher without it.
    Numbers are checked against ``min``/``max`` (inclusive unless ``min_exclusive``/
    ``max_exclusive``), strings against ``choices``; ``check`` is any further predicate on the
    typed value, ``check_text`` what it demands (completing "must be ..."). Every refused value
    is a ConfigError ``teacher 'NAME': option KEY=VALUE must be ...``.
    """

    type: type  # str, int, float, bool or Path
    default: Any
    help: str
    choices: tuple[str, ...] | None = None
    min: float | None = None
    max: float | None = None
    min_exclusive: bool = False
    max_exclusive: bool = False
    check: Callable[[Any], bool] | None = None
    check_text: str = ""
    required: bool = False
    # False for options that change speed or memory only (batch sizes): they stay out of the run's
    # config_hash, so changing them does not redo shards.
    affects_labels: bool = True

    @property
    def placeholder(self) -> str:
        """How a value is named in messages: PATH, INT, FLOAT, BOOL, STR."""
        return "PATH" if self.type is Path else self.type.__name__.upper()

    def constraint(self) -> str:
        """What a valid value is, completing "must be ...", or "" when any value of the type is."""
        parts = []
        if self.choices is not None:
            parts.append(f"one of {', '.join(self.choices)}")
        if self.min is not None and self.max is not None:
            left, right = "(" if self.min_exclusive else "[", ")" if self.max_exclusive else "]"
            parts.append(f"in {left}{_number_text(self.min)}, {_number_text(self.max)}{right}")
        elif self.min is not None:
            parts.append(f"{'>' if self.min_exclusive else '>='} {_number_text(self.min)}")
        elif self.max is not None:
            parts.append(f"{'<' if self.max_exclusive else '<='} {_number_text(self.max)}")
        if self.check is not None and self.check_text:
            parts.append(self.check_text)
        return " and ".join(parts)

    def _refuse(self, key: str, shown: str, owner: str, must: str) -> Exception:

        return ConfigError(f"teacher '{owner}': option {key}={shown} must be {must}")

    def parse(self, key: str, raw: str, owner: str) -> Any:
        """A spec's raw string -> the typed, checked value."""
        return self.coerce(key, raw, owner)

    def coerce(self, key: str, value: Any, owner: str) -> Any:
        """A given value (a spec's string, or a Python value passed to the constructor) -> the
        typed value, checked against the declared range/choices/predicate."""
        import numbers
        import os

        raw_string = isinstance(value, str)
        shown = repr(value)
        if value is None:
            if self.default is None:  # "not set" (a required option is checked by Teacher.check_options)
                return None
            raise self._refuse(key, "None", owner, self._type_text())
        if self.type is bool:
            if isinstance(value, (bool, np.bool_)):
                typed: Any = bool(value)
            elif raw_string and value.strip().lower() in _TRUE + _FALSE:
                typed = value.strip().lower() in _TRUE
            else:
                raise self._refuse(key, shown, owner, self._type_text())
        elif self.type is int:
            typed = None
            if raw_string:
                try:
                    typed = int(value.strip())
                except ValueError:
                    pass
            elif isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_)):
                typed = int(value)
            elif isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)) and float(value).is_integer():
                typed = int(value)
            if typed is None:
                raise self._refuse(key, shown, owner, self._type_text())
            shown = value.strip() if raw_string else str(value)
        elif self.type is float:
            typed = None
            if raw_string:
                try:
                    typed = float(value.strip())
                except ValueError:
                    pass
            elif isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)):
                typed = float(value)
            if typed is None:
                raise self._refuse(key, shown, owner, self._type_text())
            shown = value.strip() if raw_string else str(value)
            if not np.isfinite(typed):
                raise self._refuse(key, shown, owner, "a finite number")
        elif self.type is Path:
            if not isinstance(value, (str, os.PathLike)):
                raise self._refuse(key, shown, owner, self._type_text())
            typed = Path(value).expanduser()
            shown = str(typed)
        elif self.type is str:
            if not raw_string:
                raise self._refuse(key, shown, owner, self._type_text())
            typed = value
        else:  # an adapter's own type: its constructor parses the string
            try:
                typed = value if isinstance(value, self.type) else self.type(value)
            except (TypeError, ValueError):
                raise self._refuse(key, shown, owner, self._type_text()) from None
        self._check_value(key, typed, shown, owner)
        return typed

    def _type_text(self) -> str:
        return {
            bool: "true or false (also 1/0, yes/no, on/off)",
            int: "a whole number",
            float: "a number",
            Path: "a path",
            str: "a string",
        }.get(self.type, f"a {self.type.__name__}")

    def _check_value(self, key: str, value: Any, shown: str, owner: str) -> None:
        ok = True
        if self.choices is not None and value not in self.choices:
            ok = False
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if self.min is not None and not (value > self.min if self.min_exclusive else value >= self.min):
                ok = False
            if self.max is not None and not (value < self.max if self.max_exclusive else value <= self.max):
                ok = False
        if ok and self.check is not None and not self.check(value):
            ok = False
        if not ok:
            raise self._refuse(key, shown, owner, self.constraint() or "valid")


@dataclass
class FeatureMap:
    """Dense teacher features for every frame of a window.

    ``data`` is (T, C, h, w) float32 or float16 (a host array, or a tensor on the teacher's
    device when the caller asked it to keep its outputs there); ``stride`` is the network-input
    pixels per feature cell (a float: ViT/DPT maps have strides such as 3.5 = 14 / 4).
    """

    data: Any
    stride: float

    def __post_init__(self) -> None:
        check_array("FeatureMap.data", self.data, ("T", "C", "h", "w"), (np.float32, np.float16), tensor=True)
        if not float(self.stride) > 0:
            raise ValueError(f"FeatureMap.stride: expected a positive number, got {self.stride!r}")


@dataclass
class WindowInput:
    """A window of T consecutive frames of one sequence.

    ``images`` is (T, H, W, 3) uint8 RGB; ``image_paths`` and ``frames`` (gt frame numbers)
    have T entries. ``sequence_dir`` lets file-based teachers find their per-frame files.
    ``images`` is a read-only view of the engine's frame ring, valid during the call only: a
    teacher that keeps pixels past its return copies them.
    """

    images: np.ndarray
    image_paths: Sequence[Path]
    frames: Sequence[int]
    sequence_dir: Path

    def __post_init__(self) -> None:
        dims: dict[str, int] = {}
        check_array("WindowInput.images", self.images, ("T", None, None, 3), np.uint8, dims)
        if len(self.image_paths) != dims["T"] or len(self.frames) != dims["T"]:
            raise ValueError(
                f"WindowInput: expected {dims['T']} image_paths and frames, "
                f"got {len(self.image_paths)} and {len(self.frames)}"
            )


@dataclass
class TrainerClip:
    """A clip of T frames exactly as a detector trainer feeds them to its depth teacher.

    ``images`` is (T, 3, H, W) float32 RGB in [0, 1]: the trainer's input frames, already
    resized to its input size (H, W), not normalised. ``frames`` (gt frame numbers),
    ``image_paths`` have T entries. Used by the ``deptr-mot`` profile
    (:meth:`DepthTeacher.predict_trainer_clip`).
    """

    images: np.ndarray
    image_paths: Sequence[Path]
    frames: Sequence[int]
    sequence_dir: Path

    def __post_init__(self) -> None:
        dims: dict[str, int] = {}
        check_array("TrainerClip.images", self.images, ("T", 3, None, None), np.float32, dims)
        if len(self.image_paths) != dims["T"] or len(self.frames) != dims["T"]:
            raise ValueError(
                f"TrainerClip: expected {dims['T']} image_paths and frames, "
                f"got {len(self.image_paths)} and {len(self.frames)}"
            )


@dataclass(frozen=True)
class SequenceInfo:
    """What a teacher may know about a sequence before its first frame (:meth:`DepthTeacher.begin_sequence`).

    ``path``: the sequence folder. ``image_size``: (width, height) in pixels. Every kept gt box of
    the sequence, all frames together: ``boxes`` (N, 4) float32 x, y, w, h in image pixels (after
    clipping to the image), ``clipped`` (N,) bool (the box was cut at the image border),
    ``visibility`` (N,) float32 (MOT's gt visibility, -1 where the gt has none).
    """

    path: Path
    image_size: tuple[int, int]
    boxes: np.ndarray
    clipped: np.ndarray
    visibility: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", Path(self.path))
        size = tuple(self.image_size)
        if len(size) != 2 or not all(isinstance(v, (int, np.integer)) and v >= 1 for v in size):
            raise ValueError(
                f"SequenceInfo.image_size: expected (width, height) of whole numbers >= 1, got {self.image_size!r}"
            )
        object.__setattr__(self, "image_size", (int(size[0]), int(size[1])))
        dims: dict[str, int] = {}
        check_array("SequenceInfo.boxes", self.boxes, ("N", 4), np.float32, dims)
        check_array("SequenceInfo.clipped", self.clipped, ("N",), np.bool_, dims)
        check_array("SequenceInfo.visibility", self.visibility, ("N",), np.float32, dims)

    def __len__(self) -> int:
        return int(self.boxes.shape[0])


@dataclass
class DepthPrediction:
    """What a depth teacher returns for a window.

    ``depth`` is (T, h, w) float32 in the units of ``kind``; ``features`` maps a feature
    name to its :class:`FeatureMap` (only the names that were asked for). Host arrays, or, from
    ``predict(..., keep_on_device=True)``, tensors on the teacher's device (an adapter that
    cannot keep them there returns host arrays: callers take either). The arrays are the
    caller's once returned: the engine keeps views of them until their frames are written, so
    a teacher must not reuse or change them afterwards.
    """

    depth: Any
    kind: DepthKind
    features: dict[str, FeatureMap] = field(default_factory=dict)

    def __post_init__(self) -> None:
        dims: dict[str, int] = {}
        check_array("DepthPrediction.depth", self.depth, ("T", None, None), np.float32, dims, tensor=True)
        self.kind = DepthKind(self.kind)
        for name, fmap in self.features.items():
            if fmap.data.shape[0] != dims["T"]:
                raise ValueError(
                    f"DepthPrediction.features[{name!r}]: expected {dims['T']} frames, got {fmap.data.shape[0]}"
                )


@dataclass
class SegmentRequest:
    """One frame and its boxes, for a segmenter.

    ``image`` (H, W, 3) uint8 RGB. ``boxes`` (N, 4) float32 x, y, w, h in image pixels, already
    clipped to the image. ``regions`` (N, 4) int32 x0, y0, x1, y1: the integer pixel region of
    each box (half-open), the grid every returned mask is cropped to. ``depth`` is the frame's
    final depth map resized to (H, W) float32, or None; ``depth_kind`` says how to read it.
    ``image`` is a view of the engine's frame ring, valid during the call only.
    """

    image: np.ndarray
    boxes: np.ndarray
    regions: np.ndarray
    track_ids: np.ndarray
    image_path: Path
    sequence_dir: Path
    depth: np.ndarray | None = None
    depth_kind: DepthKind | None = None
    # (width, height) of the frame on disk when ``image`` is that frame resized (e.g. to a
    # trainer's input size); None when ``image`` is the frame itself. File-based segmenters read
    # masks at this size and resize them (nearest) to ``image``'s size.
    source_size: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        dims: dict[str, int] = {}
        check_array("SegmentRequest.image", self.image, ("H", "W", 3), np.uint8, dims)
        if self.source_size is not None and (len(self.source_size) != 2 or min(self.source_size) < 1):
            raise ValueError(f"SegmentRequest.source_size: expected (width, height) >= 1, got {self.source_size!r}")
        check_array("SegmentRequest.boxes", self.boxes, ("N", 4), np.float32, dims)
        check_array("SegmentRequest.regions", self.regions, ("N", 4), np.int32, dims)
        check_array("SegmentRequest.track_ids", self.track_ids, ("N",), np.int32, dims)
        if self.depth is not None:
            check_array("SegmentRequest.depth", self.depth, ("H", "W"), np.float32, dims)

    def __len__(self) -> int:
        return int(self.boxes.shape[0])

    def region_of(self, i: int) -> tuple[int, int, int, int]:
        x0, y0, x1, y1 = (int(v) for v in self.regions[i])
        return x0, y0, x1, y1

    def box_region(self, i: int) -> tuple[int, int, int, int]:
        """The pixel region box ``i`` itself covers (columns floor(x) <= c < ceil(x + w), same for
        rows), clipped to the image. Equals ``region_of(i)`` unless the caller asked for larger
        regions (e.g. full-frame masks), which box-based segmenters then fill with :func:`place`."""
        height, width = self.image.shape[:2]
        x, y, w, h = (float(v) for v in self.boxes[i])
        x0, y0 = max(0, int(np.floor(x))), max(0, int(np.floor(y)))
        x1, y1 = min(width, int(np.ceil(x + w))), min(height, int(np.ceil(y + h)))
        return x0, y0, max(x0, x1), max(y0, y1)


@dataclass
class MaskSet:
    """One boolean mask per box, each cropped to that box's region.

    ``masks[i]`` has shape (y1 - y0, x1 - x0) of ``regions[i]``: a host bool array, or, from
    ``segment_many(..., keep_on_device=True)``, a bool tensor on the segmenter's device.
    ``fallback`` (N,) bool (host) marks masks for which the segmenter used a fallback (e.g.
    GrabCut collapsed to an ellipse). Cropping keeps memory proportional to the boxes, not to
    N full frames.
    """

    masks: list[Any]
    fallback: np.ndarray

    @classmethod
    def empty_flags(cls, masks: list[np.ndarray]) -> "MaskSet":
        return cls(masks=masks, fallback=np.zeros(len(masks), dtype=bool))

    def check_against(self, request: SegmentRequest) -> None:
        check_array("MaskSet.fallback", self.fallback, (len(request),), np.bool_)
        if len(self.masks) != len(request):
            raise ValueError(f"MaskSet: expected {len(request)} masks, got {len(self.masks)}")
        for i, mask in enumerate(self.masks):
            x0, y0, x1, y1 = request.region_of(i)
            check_array(f"MaskSet.masks[{i}]", mask, (y1 - y0, x1 - x0), np.bool_, tensor=True)


def place(mask: np.ndarray, source: tuple[int, int, int, int], target: tuple[int, int, int, int]) -> np.ndarray:
    """``mask`` over region ``source`` (x0, y0, x1, y1) re-cut to region ``target``: the part
    inside ``target`` kept, pixels of ``target`` outside ``source`` False."""
    if source == target:
        return mask
    sx0, sy0, sx1, sy1 = source
    tx0, ty0, tx1, ty1 = target
    out = np.zeros((ty1 - ty0, tx1 - tx0), bool)
    ix0, iy0, ix1, iy1 = max(sx0, tx0), max(sy0, ty0), min(sx1, tx1), min(sy1, ty1)
    if ix1 > ix0 and iy1 > iy0:
        out[iy0 - ty0 : iy1 - ty0, ix0 - tx0 : ix1 - tx0] = mask[iy0 - sy0 : iy1 - sy0, ix0 - sx0 : ix1 - sx0]
    return out


class Teacher:
    """What both interfaces share: a name, options, provenance."""

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    stand_in: ClassVar[bool] = False  # True for CPU stand-ins that are not the paper's models
    options: ClassVar[Mapping[str, Option]] = {}
    # The model folder (or checkpoint file) a built teacher loaded, or None: set by the adapter's
    # __init__, hashed once (sha256_dir / sha256_file) for its provenance (checkpoint_hashes).
    model_dir: Path | None = None

    def __init__(self, device: str = "cpu", **options: Any) -> None:
        """Every teacher's options pass here: unknown keys refused, defaults applied, values
        typed and checked against their :class:`Option` (so an adapter built directly, not
        through the registry, gets the same checks). ``self.config`` holds the result."""
        self.device = device
        self.config = self.check_options(options)

    @classmethod
    def check_options(cls, given: Mapping[str, Any], require: bool = True) -> dict[str, Any]:
        """``given`` (spec strings or Python values) -> every option, typed, checked, defaulted.

        ``require=False`` skips the check that required options are set (the registry resolves
        specs at config time, before a teacher is built, e.g. to hash the run configuration).
        """

        owner = cls.name or cls.__name__
        unknown = sorted(set(given) - set(cls.options))
        if unknown:
            known = ", ".join(cls.options) or "none"
            raise ConfigError(f"teacher '{owner}': unknown option(s) {', '.join(unknown)}; known: {known}")
        config: dict[str, Any] = {}
        for key, opt in cls.options.items():
            value = opt.coerce(key, given[key], owner) if key in given else opt.default
            if value is None and opt.required and require:
                raise ConfigError(f"teacher '{owner}': option {key}={opt.placeholder} is required ({opt.help})")
            config[key] = value
        return config

    def provenance(self) -> dict[str, Any]:
        """JSON-able record of what produced the labels (stored in the shard): the name, whether it
        is a stand-in, the options, the class by module path (which plugin, if one) and the
        checkpoints' SHA-256."""
        config = {k: (str(v) if isinstance(v, Path) else v) for k, v in self.config.items()}
        cls = type(self)
        record: dict[str, Any] = {
            "name": self.name, "stand_in": self.stand_in, "options": config, "class": f"{cls.__module__}:{cls.__qualname__}",
        }
        hashes = self.checkpoint_hashes()
        if hashes:
            record["checkpoints"] = hashes
        return record

    def checkpoint_hashes(self) -> dict[str, str]:
        """SHA-256 of each checkpoint file or model folder this teacher loaded, by path: by default
        of ``model_dir`` when it is set (computed on first use, then cached)."""
        path = self.model_dir
        if path is None:
            return {}
        cached = self.__dict__.get("_model_hash")
        if cached is None or cached[0] != path:
            cached = (path, sha256_dir(path) if Path(path).is_dir() else sha256_file(path))
            self._model_hash = cached
        return {str(path): cached[1]}

    @classmethod
    def input_paths(cls, options: Mapping[str, Any], sequence_dir: Path | None = None) -> dict[str, tuple[str, Path]]:
        """What this teacher reads besides the frames, found from its options without loading it
        (for each shard's input fingerprint, :mod:`labelgen.fingerprint`).

        Maps an option key to ``("model", path)``, a checkpoint file or model folder (hashed), or
        ``("sequence", path)``, a file or folder inside the sequence folder such as the ``file``
        teachers' maps (fingerprinted by names, sizes and modification times). By default: a
        ``Path`` option is a checkpoint; a free-text ``str`` option naming a path that exists
        inside ``sequence_dir`` is a per-sequence input, one naming a model folder (with
        ``config.json``) is a model. Override it when a teacher reads files otherwise.
        """
        found: dict[str, tuple[str, Path]] = {}
        for key, opt in cls.options.items():
            value = options.get(key, opt.default)
            if value is None or str(value) == "" or getattr(opt, "choices", None) or opt.type not in (str, Path):
                continue
            path = Path(str(value)).expanduser()
            if opt.type is Path:
                found[key] = ("model", path)
            elif sequence_dir is not None and (Path(sequence_dir) / path).exists():
                found[key] = ("sequence", Path(sequence_dir) / path)
            elif (path / "config.json").is_file():
                found[key] = ("model", path)
        return found


class DepthTeacher(Teacher):
    """Window of frames in, depth maps (and optional feature maps) out.

    The class attributes below are the declarations (and defaults) :meth:`resolve` builds the
    :class:`DepthContract` from; an adapter overrides ``resolve`` where they depend on its options.
    Adapters implement :meth:`_predict` (and, for the deptr-mot profile, :meth:`_predict_trainer_clip`);
    callers use :meth:`predict` / :meth:`predict_trainer_clip`, which check both sides of the call.
    """

    kind: DepthKind = DepthKind.PSEUDO
    max_window: int = 10_000  # the largest window (T) one call accepts
    feature_strides: Mapping[str, float] = {}  # features this teacher can return, with strides
    # A teacher that keeps its own cross-window state (e.g. VDA's official long-video mode)
    # returns every window already on one consistent scale: the engine then fits no scale and
    # shift, and for a frame covered by several windows keeps the latest window's value.
    aligns_windows: bool = False
    # (window, stride) the teacher insists on, or None. With aligns_windows the engine then steps
    # windows at 0, S, 2S, ... and pads the last one by repeating the last frame.
    required_window: tuple[int, int] | None = None
    # True when a frame's depth depends on that frame alone (no temporal model): such a teacher
    # serves the deptr-mot profile through _predict() on the trainer's frames.
    frames_are_independent: bool = False

    contract: DepthContract
    # The record of the sequence being labelled, set by begin_sequence (None: not given).
    sequence: SequenceInfo | None = None

    def __init__(self, device: str = "cpu", **options: Any) -> None:
        """Options checked by :class:`Teacher`; then the contract for them, the one place that sets
        the instance's kind, features, window needs and ``frames_are_independent``."""
        super().__init__(device, **options)
        contract = self.contract = type(self).resolve(self.config)
        self.kind = contract.kind
        self.feature_strides = dict(contract.features)
        self.max_window = contract.max_window
        self.required_window = contract.required_window
        self.aligns_windows = contract.aligns_windows
        self.frames_are_independent = contract.frames_are_independent

    @classmethod
    def resolve(cls, options: Mapping[str, Any]) -> DepthContract:
        """The :class:`DepthContract` of this teacher for ``options`` (as :meth:`check_options`
        returns them, also with ``require=False``), without building it.

        By default the class-level declarations. An override reads the options (and at most small
        files such as a model folder's config.json): it imports neither torch nor transformers.
        """
        return DepthContract(
            kind=cls.kind,
            features=dict(cls.feature_strides),
            max_window=cls.max_window,
            required_window=cls.required_window,
            aligns_windows=cls.aligns_windows,
            frames_are_independent=cls.frames_are_independent,
        )

    def begin_sequence(self, info: SequenceInfo | None = None) -> None:
        """Start a sequence: keep ``info`` as ``self.sequence``, then call :meth:`start_sequence`.

        The pipeline calls this before each sequence's first frame (window or clip). An adapter
        that needs the sequence's gt boxes (or its size) reads ``self.sequence`` in its
        ``start_sequence()`` hook, where None means they were not given (e.g. a teacher used
        directly); it overrides that hook, not this method.
        """
        if info is not None and not isinstance(info, SequenceInfo):
            raise TypeError(f"begin_sequence: expected a SequenceInfo or None, got {type(info).__name__}")
        self.sequence = info
        self.start_sequence()

    def start_sequence(self) -> None:
        """Reset any per-sequence state; called by :meth:`begin_sequence` before the first window of
        each sequence (``self.sequence`` already set). Callable directly, as before."""

    # -- the calls: checked here, computed by the adapter ---------------------------------------

    def predict(
        self, window: WindowInput, features: Sequence[str] = (), *, keep_on_device: bool = False
    ) -> DepthPrediction:
        """Depth maps (T, h, w) for the window's T frames, in the units of ``kind``, and the feature
        maps named in ``features``.

        Checks the features against the contract and the window's length against ``max_window``
        and ``required_window`` (ConfigErrors) before the adapter's :meth:`_predict` runs, and its
        prediction after (one map per frame, the contract's kind, exactly the features asked, at
        their declared strides). ``keep_on_device``: the adapter's :meth:`_predict_on_device`
        instead, whose depth and features may be tensors on the teacher's device (nothing copied
        back: the caller's labels are computed there).
        """
        names = self._check_request(len(window.images), features, "window")
        prediction = self._predict_on_device(window, names) if keep_on_device else self._predict(window, names)
        return self._check_prediction(prediction, len(window.images), names)

    def predict_trainer_clip(self, clip: TrainerClip, features: Sequence[str] = ()) -> DepthPrediction:
        """Depth (T, H, W) at the clip's input size, computed the way the DepTR-MOT trainer runs
        this teacher online (the ``deptr-mot`` profile), with the same checks as :meth:`predict`
        (a clip is not a labelling window: ``required_window`` does not apply) and depth of the
        clip's (H, W)."""
        names = self._check_request(len(clip.images), features, "clip")
        prediction = self._predict_trainer_clip(clip, names)
        return self._check_prediction(prediction, len(clip.images), names, tuple(clip.images.shape[2:]))

    @property
    def supports_trainer_clips(self) -> bool:
        """Whether :meth:`predict_trainer_clip` can run: the adapter implements the trainer's own
        preprocessing, or its frames are independent (the default runs :meth:`_predict`)."""
        own = type(self)._predict_trainer_clip is not DepthTeacher._predict_trainer_clip
        return own or self.contract.frames_are_independent

    def _predict(self, window: WindowInput, features: tuple[str, ...]) -> DepthPrediction:
        """The adapter's prediction for a window already checked against the contract (``features``
        are names it offers, without repeats)."""
        raise NotImplementedError

    def _predict_on_device(self, window: WindowInput, features: tuple[str, ...]) -> DepthPrediction:
        """:meth:`_predict` with the depth and features left where they were computed (tensors on
        the teacher's device); by default :meth:`_predict` itself (host arrays)."""
        return self._predict(window, features)

    def _predict_trainer_clip(self, clip: TrainerClip, features: tuple[str, ...]) -> DepthPrediction:
        """The adapter's trainer-clip prediction (checked by :meth:`predict_trainer_clip`).

        A real teacher implements the trainer's own preprocessing. By default, for a teacher whose
        depth of a frame depends on that frame alone (``frames_are_independent``, the stand-ins):
        :meth:`_predict` on the clip's frames (as uint8), each map resized bilinearly to (H, W).
        """
        if not self.contract.frames_are_independent:
            raise ConfigError(
                f"depth teacher '{self.name}' does not support the deptr-mot profile "
                "(it needs predict_trainer_clip: the trainer's own preprocessing of its input frames)"
            )
        import cv2

        images = np.clip(np.rint(clip.images.transpose(0, 2, 3, 1) * 255), 0, 255).astype(np.uint8)
        prediction = self._predict(WindowInput(images, clip.image_paths, clip.frames, clip.sequence_dir), features)
        height, width = images.shape[1:3]
        depth = np.stack([
            d if d.shape == (height, width) else cv2.resize(d, (width, height), interpolation=cv2.INTER_LINEAR)
            for d in prediction.depth
        ])
        return DepthPrediction(depth, prediction.kind, prediction.features)

    def _check_request(self, frames: int, features: Sequence[str], what: str) -> tuple[str, ...]:
        """``features`` without repeats, after a ConfigError for a feature the contract lacks or a
        ``what`` ("window" or "clip") of ``frames`` frames the teacher does not accept."""
        contract = self.contract
        if isinstance(features, str):
            features = (features,)
        names = tuple(dict.fromkeys(features))
        unknown = [name for name in names if name not in contract.features]
        if unknown:
            raise ConfigError(
                f"depth teacher '{self.name}' offers no feature {', '.join(unknown)}; "
                f"it offers: {', '.join(contract.features) or 'none'}"
            )
        if frames > contract.max_window:
            raise ConfigError(
                f"depth teacher '{self.name}': a {what} has at most {contract.max_window} frames, got {frames}"
            )
        if what == "window" and contract.required_window is not None and frames != contract.required_window[0]:
            raise ConfigError(
                f"depth teacher '{self.name}' in this mode needs windows of exactly {contract.required_window[0]} "
                f"frames (required_window), got {frames}"
            )
        return names

    def _check_prediction(
        self, prediction: DepthPrediction, frames: int, features: tuple[str, ...], size: tuple[int, ...] | None = None
    ) -> DepthPrediction:
        """``prediction`` after a ConfigError naming the teacher for anything it returned against
        its contract: not a DepthPrediction, another number of maps than ``frames`` (or maps of
        another ``size``), another kind, other features than ``features``, another stride."""
        who = f"depth teacher '{self.name}'"
        if not isinstance(prediction, DepthPrediction):
            raise ConfigError(f"{who} returned a {type(prediction).__name__}, not a DepthPrediction")
        contract = self.contract
        got = prediction.depth.shape[0]
        if got != frames:
            raise ConfigError(f"{who} returned {got} depth maps for {frames} frames")
        if size is not None and tuple(prediction.depth.shape[1:]) != tuple(size):
            raise ConfigError(
                f"{who} returned depth {tuple(prediction.depth.shape)} for a clip {(frames, *size)}"
            )
        if prediction.kind is not contract.kind:
            raise ConfigError(f"{who} returned kind {prediction.kind.value}, declared {contract.kind.value}")
        missing = [name for name in features if name not in prediction.features]
        extra = [name for name in prediction.features if name not in features]
        if missing or extra:
            parts = [f"no feature {', '.join(missing)}"] if missing else []
            parts += [f"feature(s) {', '.join(extra)} it was not asked for"] if extra else []
            raise ConfigError(
                f"{who} returned {' and '.join(parts)} (asked for: {', '.join(features) or 'none'})"
            )
        for name in features:
            stride, declared = float(prediction.features[name].stride), contract.features[name]
            if not math.isclose(stride, declared, rel_tol=1e-6):
                raise ConfigError(f"{who} returned feature {name} at stride {stride:g}, declared {declared:g}")
        return prediction


class Segmenter(Teacher):
    """One frame and its boxes in, one mask per box out.

    Adapters implement :meth:`_segment` (and may implement :meth:`_segment_many` to batch frames);
    callers use :meth:`segment` / :meth:`segment_many`, which check both sides of the call.
    """

    uses_depth: ClassVar[bool] = False  # True if _segment() reads request.depth

    def segment(self, request: SegmentRequest) -> MaskSet:
        """One mask per box of ``request``, each over that box's region (checked here after the
        adapter's :meth:`_segment`)."""
        self._check_request(request)
        return self._check_masks(self._segment(request), request)

    def segment_many(self, requests: Sequence[SegmentRequest], *, keep_on_device: bool = False) -> list[MaskSet]:
        """:meth:`segment` of each request (an adapter may batch them in :meth:`_segment_many`),
        with the same checks. ``keep_on_device``: the adapter's :meth:`_segment_many_on_device`,
        whose masks may be bool tensors on the segmenter's device."""
        requests = list(requests)
        for request in requests:
            self._check_request(request)
        segment = self._segment_many_on_device if keep_on_device else self._segment_many
        results = list(segment(requests))
        if len(results) != len(requests):
            raise ConfigError(f"segmenter '{self.name}' returned {len(results)} mask sets for {len(requests)} frames")
        return [self._check_masks(masks, request) for masks, request in zip(results, requests)]

    def _segment(self, request: SegmentRequest) -> MaskSet:
        """The adapter's masks for one request (checked by :meth:`segment`)."""
        raise NotImplementedError

    def _segment_many(self, requests: list[SegmentRequest]) -> list[MaskSet]:
        """The adapter's masks for several requests: by default :meth:`_segment` of each."""
        return [self._segment(request) for request in requests]

    def _segment_many_on_device(self, requests: list[SegmentRequest]) -> list[MaskSet]:
        """:meth:`_segment_many` with the masks left on the segmenter's device (bool tensors); by
        default :meth:`_segment_many` itself (host arrays)."""
        return self._segment_many(requests)

    def _check_request(self, request: SegmentRequest) -> None:
        if self.uses_depth and (request.depth is None or request.depth_kind is None):
            raise ConfigError(f"segmenter '{self.name}' needs the depth teacher's map; none was given")

    def _check_masks(self, masks: MaskSet, request: SegmentRequest) -> MaskSet:
        if not isinstance(masks, MaskSet):
            raise ConfigError(f"segmenter '{self.name}' returned a {type(masks).__name__}, not a MaskSet")
        try:
            masks.check_against(request)
        except ValueError as exc:
            raise ConfigError(f"segmenter '{self.name}' returned masks that do not fit the request: {exc}") from None
        return masks


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file, read in chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while block := handle.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def sha256_dir(path: Path) -> str:
    """One SHA-256 over a model directory: relative names and contents of its files, sorted."""
    digest = hashlib.sha256()
    for file in sorted(p for p in Path(path).rglob("*") if p.is_file()):
        digest.update(str(file.relative_to(path)).encode())
        digest.update(bytes.fromhex(sha256_file(file)))
    return digest.hexdigest()
