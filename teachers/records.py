"""The records that cross the teacher interfaces (:mod:`teachers.base`): what a teacher is given
(a window of frames, a trainer clip, a sequence, a segment request) and what it returns (depth
with feature maps, masks), each checked on construction (shapes, dtypes: :mod:`teachers.checks`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any, ClassVar, Mapping, Sequence

import numpy as np

from teachers.checks import check_array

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
class _FrameClip:
    """Frames handed to a depth teacher in one call: T images and their paths and frame numbers."""

    _IMAGES: ClassVar[tuple[tuple[str | int | None, ...], Any]]  # (shape with "T", dtype) of ``images``

    images: np.ndarray
    image_paths: Sequence[Path]
    frames: Sequence[int]
    sequence_dir: Path

    def __post_init__(self) -> None:
        dims: dict[str, int] = {}
        name = type(self).__name__
        check_array(f"{name}.images", self.images, *self._IMAGES, dims)
        if len(self.image_paths) != dims["T"] or len(self.frames) != dims["T"]:
            raise ValueError(
                f"{name}: expected {dims['T']} image_paths and frames, "
                f"got {len(self.image_paths)} and {len(self.frames)}"
            )


@dataclass
class WindowInput(_FrameClip):
    """A window of T consecutive frames of one sequence.

    ``images`` is (T, H, W, 3) uint8 RGB; ``image_paths`` and ``frames`` (gt frame numbers)
    have T entries. ``sequence_dir`` lets file-based teachers find their per-frame files.
    ``images`` is a read-only view of the engine's frame ring, valid during the call only: a
    teacher that keeps pixels past its return copies them.
    """

    _IMAGES = (("T", None, None, 3), np.uint8)


@dataclass
class TrainerClip(_FrameClip):
    """A clip of T frames exactly as a detector trainer feeds them to its depth teacher.

    ``images`` is (T, 3, H, W) float32 RGB in [0, 1]: the trainer's input frames, already
    resized to its input size (H, W), not normalised. ``frames`` (gt frame numbers),
    ``image_paths`` have T entries. Used by the ``deptr-mot`` profile
    (:meth:`DepthTeacher.predict_trainer_clip`).
    """

    _IMAGES = (("T", 3, None, None), np.float32)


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
