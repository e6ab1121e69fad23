"""The ``deptr-mot`` profile: the supervision the DepTR-MOT training code computes online, offline.

What the authors' trainer does (tests/data/parity/deptr/SPEC.md, with file:line) and what this
module reproduces, step by step:

1. **Clips** (:mod:`labelgen.clips`): L frames K apart (defaults 4 and 2), one clip per start
   position; each clip is one depth-teacher call, so a frame's depth depends on its clip.
2. **Trainer input** (:func:`trainer_frames`): frames as float32 RGB in [0, 1], resized to the
   trainer's input size with bilinear ``align_corners=False`` (no antialias, aspect not kept);
   ``native`` leaves them as they are. The authors train epochs 0-71 at 480x2048 and 72-79 at
   native size, so both are written by default, each in its own ``trainer/<input>`` group.
3. **Depth** (:meth:`teachers.base.DepthTeacher.predict_trainer_clip`): VDA on the clip as the
   trainer calls it (no normalisation, sides rounded to multiples of 14), depth ``y`` at the
   trainer input size; features layer_2..layer_4 per frame.
4. **Masks**: the segmenter is prompted per frame with every box in trainer-input pixels
   (:func:`trainer_boxes`: clamped, scaled, normalised cxcywh, back to pixels) and returns
   full-frame masks at the trainer input size; no overlap resolution.
5. **Targets**: per (clip, slot, box) ``sum(mask * y) / (sum(mask) + 1e-6)``; an empty mask
   gives 0, as online. Stored per clip; features per frame, raw or loss-ready
   (:mod:`labelgen.alignment`).

The per-frame ``instances`` table is still written, for inspection and the generic consumers:
its ``depth`` is the same formula over the mean of the frame's clip depths at the first trainer
input (= the mean of the frame's clip targets), with median and histogram over the same pixels
(see schemas/shard_v2.md).
"""

from __future__ import annotations

import re
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np

from labelgen.alignment import DEPTR_ALIGNMENT, loss_ready_for_input
from labelgen.clips import last_clip_of_row, plan_training_clips
from labelgen.errors import ConfigError
from labelgen.labels import (
    FLAG_CLIPPED,
    FLAG_EMPTY_MASK,
    FLAG_SEGMENTER_FALLBACK,
    QUANTILES,
    InstanceLabels,
    count_flagged,
    median_of_sorted,
    NormSampler,
    norm_sample,
    quantiles_of_sorted,
)
from labelgen.mot import Sequence as MotSequence
from labelgen.profiles.base import Profile
from labelgen.shard.writer import ShardWriter
from labelgen.windows import FrameCache
from teachers.base import DepthTeacher, MaskSet, SegmentRequest, Segmenter, TrainerClip

if TYPE_CHECKING:
    from labelgen.pipeline import RunConfig

PROFILE = "deptr-mot"
DEFAULT_INPUTS = ("480x2048", "native")
DEFAULT_FEATURES = ("layer_2", "layer_3", "layer_4")
FEATURE_FORMATS = ("loss-ready", "raw", "both")
TARGET_EPS = 1e-6  # the authors' denominator guard
_SIZE = re.compile(r"^(\d+)x(\d+)$")
#: The largest trainer input: each side, and the pixels of a frame (a 4-frame clip at 16.8 MP is
#: already ~0.8 GB of float32 input before the teacher runs).
MAX_INPUT_SIDE = 8192
MAX_INPUT_PIXELS = 4096 * 4096


class DeptrMotProfile(Profile):
    name = PROFILE
    summary = "exactly what the DepTR-MOT training code computes online, per training clip"
    reads = frozenset({"clip_length", "clip_interval", "trainer_inputs", "feature_format"})
    why_not = "it runs one teacher call per training clip of --clip-length frames --clip-interval apart"

    def check(self, config: "RunConfig") -> None:
        config.deptr_settings()  # checks its options now, before any teacher loads

    def stored_features(self, config: "RunConfig") -> tuple[str, ...]:
        return config.deptr_settings().features


@dataclass(frozen=True)
class TrainerInput:
    """One trainer input size: ``name`` ("480x2048" = H x W, or "native") and its (H, W) for a sequence."""

    name: str
    height: int
    width: int

    @property
    def hw(self) -> tuple[int, int]:
        return self.height, self.width


def check_input_name(name: str) -> str:
    """``native`` or ``HxW`` (height x width, as the authors' ``base_size: [480, 2048]``), else ConfigError."""
    match = _SIZE.match(name)
    if name != "native" and (match is None or min(int(match[1]), int(match[2])) < 1):
        raise ConfigError(f"trainer input {name!r}: expected HxW in pixels (e.g. 480x2048) or 'native'")
    if match is not None:
        height, width = int(match[1]), int(match[2])
        if max(height, width) > MAX_INPUT_SIDE or height * width > MAX_INPUT_PIXELS:
            raise ConfigError(
                f"trainer input {name!r} is too large: at most {MAX_INPUT_SIDE} pixels a side and "
                f"{MAX_INPUT_PIXELS / 1e6:.1f} MP (the authors train at 480x2048 and native 1080x1920)"
            )
    return name


def resolve_input(name: str, image_size: tuple[int, int]) -> TrainerInput:
    """The trainer input ``name`` for frames of ``image_size`` = (width, height)."""
    check_input_name(name)
    if name == "native":
        return TrainerInput(name, image_size[1], image_size[0])
    height, width = (int(v) for v in name.split("x"))
    return TrainerInput(name, height, width)


def trainer_frames(images: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """(T, H, W, 3) uint8 RGB -> (T, 3, h, w) float32 in [0, 1] at ``hw``: value / 255, then the
    collate's bilinear resize (``align_corners=False``, no antialias) if the size differs."""
    import torch
    import torch.nn.functional as F

    tensor = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float().div(255)
    if tuple(tensor.shape[-2:]) != tuple(hw):
        tensor = F.interpolate(tensor, size=hw, mode="bilinear", align_corners=False)
    return tensor.numpy()


def trainer_boxes(xywh: np.ndarray, image_size: tuple[int, int], hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """gt boxes (N, 4) x, y, w, h in image pixels -> (cxcywh normalised to the trainer input and
    clamped to [0, 1], prompt boxes x0, y0, x1, y1 in trainer-input pixels), both (N, 4) float32.

    As the authors' collate and segmenter prompt do: xyxy clamped to the image, scaled by
    (w / W, h / H), to cxcywh divided by (w, h), clamped; the prompt is that box back in pixels.
    """
    width, height = image_size
    out_h, out_w = hw
    box = xywh.astype(np.float32)
    xyxy = np.concatenate([box[:, :2], box[:, :2] + box[:, 2:]], axis=1)
    xyxy[:, 0::2] = np.clip(xyxy[:, 0::2], 0, width)
    xyxy[:, 1::2] = np.clip(xyxy[:, 1::2], 0, height)
    if (out_h, out_w) != (height, width):
        xyxy[:, 0::2] *= np.float32(out_w / width)
        xyxy[:, 1::2] *= np.float32(out_h / height)
    size = np.array([out_w, out_h, out_w, out_h], np.float32)
    cxcywh = np.concatenate([(xyxy[:, :2] + xyxy[:, 2:]) / 2, xyxy[:, 2:] - xyxy[:, :2]], axis=1) / size
    cxcywh = np.clip(cxcywh, 0, 1).astype(np.float32)
    prompt = np.concatenate([cxcywh[:, :2] - cxcywh[:, 2:] / 2, cxcywh[:, :2] + cxcywh[:, 2:] / 2], axis=1) * size
    return cxcywh, prompt.astype(np.float32)


@dataclass
class FrameMasks:
    """A frame's full-frame masks at one trainer input, kept as crops to each mask's bounding box."""

    slices: list[tuple[slice, slice] | None]  # None = empty mask
    crops: list[np.ndarray]
    area: np.ndarray  # (N,) int32
    fallback: np.ndarray  # (N,) bool

    @classmethod
    def from_masks(cls, masks: MaskSet) -> "FrameMasks":
        slices: list[tuple[slice, slice] | None] = []
        crops, area = [], []
        for mask in masks.masks:
            rows = np.flatnonzero(mask.any(axis=1))
            if rows.size == 0:
                slices.append(None)
                crops.append(np.zeros((0, 0), bool))
                area.append(0)
                continue
            cols = np.flatnonzero(mask.any(axis=0))
            window = (slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1))
            crop = mask[window]
            slices.append(window)
            crops.append(crop)
            area.append(int(np.count_nonzero(crop)))
        return cls(slices, crops, np.asarray(area, np.int32), masks.fallback.astype(bool))

    def targets(self, depth: np.ndarray) -> np.ndarray:
        """(N,) float32 ``sum(mask * depth) / (sum(mask) + 1e-6)`` for depth (H, W); 0 for empty masks."""
        out = np.zeros(len(self.crops), np.float32)
        for i, (window, crop) in enumerate(zip(self.slices, self.crops)):
            if window is not None:
                total = depth[window][crop].sum(dtype=np.float64)
                out[i] = total / (float(self.area[i]) + TARGET_EPS)
        return out

    def labels(self, depth: np.ndarray, clipped: np.ndarray) -> InstanceLabels:
        """The instance-table labels over the same pixels: the target, median and quantiles; an
        empty mask keeps the trainer's 0 target, with NaN median/quantiles and the empty flag."""
        n = len(self.crops)
        median = np.full(n, np.nan, np.float32)
        quantiles = np.full((n, QUANTILES), np.nan, np.float32)
        flags = np.zeros(n, np.uint8)
        flags[self.fallback] |= FLAG_SEGMENTER_FALLBACK
        flags[clipped] |= FLAG_CLIPPED
        for i, (window, crop) in enumerate(zip(self.slices, self.crops)):
            if window is None:
                flags[i] |= FLAG_EMPTY_MASK
                continue
            values = np.sort(depth[window][crop])
            median[i] = median_of_sorted(values)
            quantiles[i] = quantiles_of_sorted(values)
        return InstanceLabels(self.targets(depth), median, self.area.copy(), quantiles, flags)


@dataclass
class _RowState:
    """What a frame row keeps at one trainer input while its clips run."""

    masks: FrameMasks
    depth_sum: np.ndarray | None = None  # (H, W) float32, first input only
    clips: int = 0


@dataclass
class DeptrSettings:
    """The profile's own settings (the rest comes from :class:`labelgen.pipeline.RunConfig`)."""

    clip_length: int = 4
    clip_interval: int = 2
    inputs: tuple[str, ...] = DEFAULT_INPUTS
    feature_format: str = "loss-ready"
    features: tuple[str, ...] = DEFAULT_FEATURES
    save_depth: bool = False

    def __post_init__(self) -> None:
        if not self.inputs:
            raise ConfigError("the deptr-mot profile needs at least one trainer input (e.g. 480x2048, native)")
        for name in self.inputs:
            check_input_name(name)
        if len(set(self.inputs)) != len(self.inputs):
            raise ConfigError(f"trainer inputs repeat: {', '.join(self.inputs)}")
        if self.feature_format not in FEATURE_FORMATS:
            raise ConfigError(f"unknown feature format {self.feature_format!r}; choose from {', '.join(FEATURE_FORMATS)}")
        if self.feature_format != "raw":
            unaligned = [f for f in self.features if f not in DEPTR_ALIGNMENT]
            if unaligned:
                raise ConfigError(
                    f"feature(s) {', '.join(unaligned)} have no loss-ready form (the alignment loss uses "
                    f"{', '.join(DEPTR_ALIGNMENT)}); use --feature-format raw to store them"
                )
        plan_training_clips(0, self.clip_length, self.clip_interval)  # checks the numbers

    @property
    def span(self) -> int:
        """Frames from a clip's first to its last frame, minus one: (L - 1) K."""
        return (self.clip_length - 1) * self.clip_interval


def check_teachers(depth_teacher: DepthTeacher, segmenter: Segmenter, settings: DeptrSettings) -> None:
    """A ConfigError, before any frame is read, for teachers the profile cannot run. (The features
    asked for are checked against the teacher's contract by its predict_trainer_clip.)"""
    if not depth_teacher.supports_trainer_clips:
        raise ConfigError(
            f"depth teacher '{depth_teacher.name}' does not support the deptr-mot profile "
            "(it has no predict_trainer_clip: the trainer's own preprocessing of its input frames)"
        )
    if segmenter.uses_depth:
        raise ConfigError(
            f"segmenter '{segmenter.name}' reads the frame's depth, which in the deptr-mot profile depends on the clip; "
            "use a segmenter that does not (sam2, edgetam, file, box, ellipse, grabcut)"
        )


def label_sequence(
    seq: MotSequence,
    depth_teacher: DepthTeacher,
    segmenter: Segmenter,
    settings: DeptrSettings,
    out_path: Path,
    attrs: dict,
    storage: tuple[str, str, str] = ("gzip", "none", "float16"),
    on_frame: Callable[[], None] | None = None,
    decode_workers: int = 2,
) -> tuple[int, int]:
    """Write the deptr-mot shard of ``seq`` to ``out_path``; returns (instances, flagged).

    ``attrs`` are the root attributes the caller records (config hash, source, ...); ``storage``
    is (depth compression, feature compression, feature dtype).
    """
    check_teachers(depth_teacher, segmenter, settings)
    num_frames = seq.num_frames
    clips = plan_training_clips(num_frames, settings.clip_length, settings.clip_interval)
    if not clips:
        raise ConfigError(
            f"{seq.name}: {num_frames} frames hold no clip of {settings.clip_length} frames "
            f"{settings.clip_interval} apart (needs more than {settings.span})"
        )
    inputs = [resolve_input(name, seq.size) for name in settings.inputs]
    last_clip = last_clip_of_row(clips, num_frames)
    counts = np.array([len(seq.frame_at(r).boxes) for r in range(num_frames)], np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    cache = FrameCache(lambda i: seq.frame_at(i).load_image(), capacity=settings.span + 2 * settings.clip_length, workers=decode_workers)
    states: list[dict[int, _RowState]] = [{} for _ in inputs]
    done_rows: set[int] = set()
    next_row = 0
    samples = NormSampler()
    instances = flagged = 0
    with ShardWriter(out_path, num_frames, *storage) as writer, closing(cache):
        writer.set_clips(np.asarray([c.rows for c in clips], np.int32))
        groups = [writer.trainer_input(inp.name, inp.hw) for inp in inputs]
        for position, clip in enumerate(clips):
            if position + 1 < len(clips):
                cache.prefetch(clips[position + 1].rows)
            images = np.stack([cache.get(r) for r in clip.rows])
            frames = [seq.frame_at(r) for r in clip.rows]
            for k, (inp, group) in enumerate(zip(inputs, groups)):
                batch = trainer_frames(images, inp.hw)
                prediction = depth_teacher.predict_trainer_clip(
                    TrainerClip(batch, [f.image_path for f in frames], [f.frame for f in frames], seq.path),
                    settings.features,
                )  # (T, H, W) of the clip, the declared kind and features: checked by predict_trainer_clip
                for slot, row in enumerate(clip.rows):
                    state = states[k].get(row)
                    if state is None:
                        state = states[k][row] = _RowState(
                            _segment(segmenter, seq, row, batch[slot], inp)
                        )
                        for name in settings.features:
                            fmap = prediction.features[name]
                            _write_feature(group, settings.feature_format, name, row, fmap.data[slot], fmap.stride, inp.hw)
                    depth = prediction.depth[slot]
                    group.add_targets(clip.number, slot, starts[row], state.masks.targets(depth))
                    if settings.save_depth:
                        group.add_clip_depth(clip.number, slot, depth)
                    if k == 0:
                        state.depth_sum = depth.copy() if state.depth_sum is None else state.depth_sum + depth
                        state.clips += 1
            done_rows.update(r for r in clip.rows if last_clip[r] == clip.number)
            while next_row in done_rows:
                frame = seq.frame_at(next_row)
                first = states[0].pop(next_row)
                mean_depth = first.depth_sum / np.float32(first.clips)
                labels = first.masks.labels(mean_depth, frame.boxes.clipped)
                samples.add(norm_sample(mean_depth, depth_teacher.kind))
                for k, group in enumerate(groups):
                    masks = first.masks if k == 0 else states[k].pop(next_row).masks
                    group.add_mask_area(next_row, masks.area)
                writer.add_frame(frame.frame, str(frame.image_path.relative_to(seq.path)), frame.boxes, labels)
                instances += len(frame.boxes)
                flagged += count_flagged(labels.flags)
                done_rows.discard(next_row)
                next_row += 1
                if on_frame is not None:
                    on_frame()
        writer.finish(
            attrs | {
                "profile": PROFILE,
                "window": settings.clip_length,
                "stride": 1,
                "clip_length": settings.clip_length,
                "clip_interval": settings.clip_interval,
                "trainer_inputs": list(settings.inputs),
                "feature_format": settings.feature_format,
                "window_scale": np.zeros(0, np.float64),
                "window_shift": np.zeros(0, np.float64),
            } | samples.value_range(),
            depth_teacher.kind,
            samples.constants(),
        )
    return instances, flagged


def _segment(segmenter: Segmenter, seq: MotSequence, row: int, frame01: np.ndarray, inp: TrainerInput) -> FrameMasks:
    """Full-frame masks at the trainer input for every box of frame ``row``, prompted as the trainer does."""
    frame = seq.frame_at(row)
    boxes = frame.boxes
    if len(boxes) == 0:
        return FrameMasks([], [], np.zeros(0, np.int32), np.zeros(0, bool))
    _, prompt = trainer_boxes(boxes.xywh, seq.size, inp.hw)
    height, width = inp.hw
    image = np.clip(np.rint(frame01.transpose(1, 2, 0) * 255), 0, 255).astype(np.uint8)
    request = SegmentRequest(
        image=image,
        boxes=np.concatenate([prompt[:, :2], prompt[:, 2:] - prompt[:, :2]], axis=1).astype(np.float32),
        regions=np.tile(np.array([0, 0, width, height], np.int32), (len(boxes), 1)),
        track_ids=boxes.track_id,
        image_path=frame.image_path,
        sequence_dir=seq.path,
        source_size=None if (width, height) == tuple(seq.size) else tuple(seq.size),
    )
    return FrameMasks.from_masks(segmenter.segment(request))  # checked against the request by Segmenter.segment


def _write_feature(group, feature_format: str, name: str, row: int, data: np.ndarray, stride: float, hw: tuple[int, int]) -> None:
    """Store frame ``row``'s map ``name`` (C, h, w): raw, loss-ready (resampled for the alignment
    loss at trainer input ``hw``, in float32 before the float16 cast), or both."""
    import torch

    if feature_format in ("raw", "both"):
        group.add_feature(row, name, data, stride)
    if feature_format in ("loss-ready", "both"):
        ready = loss_ready_for_input(name, torch.from_numpy(data.astype(np.float32))[None], hw)[0].numpy()
        detector_stride, _ = DEPTR_ALIGNMENT[name]
        group.add_aligned(row, name, ready, detector_stride, data.shape[0])
