"""The two teacher interfaces (the records that cross them are in :mod:`teachers.records`, the
option declarations in :mod:`teachers.options`; both can be imported from here).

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
from pathlib import Path
from typing import Any, ClassVar, Mapping, Sequence

import numpy as np

from teachers.errors import ConfigError
from teachers.options import Option
from teachers.records import (  # noqa: F401 - the teacher contract's records, importable from here too
    DepthContract,
    DepthKind,
    DepthPrediction,
    FeatureMap,
    MaskSet,
    SegmentRequest,
    SequenceInfo,
    TrainerClip,
    WindowInput,
    place,
)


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
