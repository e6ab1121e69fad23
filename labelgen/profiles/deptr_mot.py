"""The ``deptr-mot`` profile: the supervision the DepTR-MOT training code computes online, offline.

What the authors' trainer does (tests/data/parity/deptr/SPEC.md, with file:line) and what this
module reproduces, step by step:

1. **Clips** (:mod:`labelgen.clips`): L frames K apart (defaults 4 and 2), one clip per start
   position; each clip is one depth-teacher call, so a frame's depth depends on its clip.
2. **Trainer input** (:func:`labelgen.profiles.deptr_trainer.trainer_frames`): frames as float32 RGB in [0, 1], resized to the
   trainer's input size with bilinear ``align_corners=False`` (no antialias, aspect not kept);
   ``native`` leaves them as they are. The authors train epochs 0-71 at 480x2048 and 72-79 at
   native size, so both are written by default, each in its own ``trainer/<input>`` group.
3. **Depth** (:meth:`teachers.base.DepthTeacher.predict_trainer_clip`): VDA on the clip as the
   trainer calls it (no normalisation, sides rounded to multiples of 14), depth ``y`` at the
   trainer input size; features layer_2..layer_4 per frame.
4. **Masks**: the segmenter is prompted per frame with every box in trainer-input pixels
   (:func:`labelgen.profiles.deptr_trainer.trainer_boxes`: clamped, scaled, normalised cxcywh, back to pixels) and returns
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

from contextlib import closing
from dataclasses import dataclass
from typing import Any, ClassVar, Mapping

import numpy as np

from labelgen.alignment import DEPTR_ALIGNMENT, loss_ready_for_input
from labelgen.clips import DEFAULT_INTERVAL, DEFAULT_LENGTH, last_clip_of_row, plan_training_clips
from labelgen.errors import ConfigError
from labelgen.labels import norm_sample
from labelgen.mot import Sequence as MotSequence
from labelgen.profiles.base import LabelTask, Profile, check_choice, option
from labelgen.profiles.deptr_trainer import (
    DEFAULT_INPUTS, FrameMasks, TrainerInput, check_input_name, resolve_input, trainer_boxes, trainer_frames,
)
from labelgen.shard.frames import FrameSink
from labelgen.mot.images import FrameCache
from teachers.base import DepthTeacher, SegmentRequest, Segmenter, TrainerClip

PROFILE = "deptr-mot"
#: The alignment loss's maps: what is stored when --features is not given (those the teacher offers).
DEFAULT_FEATURES = tuple(DEPTR_ALIGNMENT)
FEATURE_FORMATS = ("loss-ready", "raw", "both")
#: What shards of this profile were hashed with before its settings were its own: the default
#: profile's window settings at their defaults (kept so that their config_hash stays).
_LEGACY_HASH = {"window": 8, "stride": 4, "keep_overlaps": False}


@dataclass(frozen=True)
class DeptrMotProfile(Profile):
    """One teacher call per training clip, exactly as the DepTR-MOT trainer runs its teachers online."""

    name: ClassVar[str] = PROFILE
    summary: ClassVar[str] = "exactly what the DepTR-MOT training code computes online, per training clip"
    why_not: ClassVar[str] = "it runs one teacher call per training clip of --clip-length frames --clip-interval apart"
    empty_label_is_placeholder: ClassVar[bool] = True  # an empty mask's target is 0, as online

    clip_length: int = option(DEFAULT_LENGTH, "--clip-length", "Frames per training clip (L, the trainer's window_len).")
    clip_interval: int = option(DEFAULT_INTERVAL, "--clip-interval",
                                "Frame positions between a clip's frames (K, window_interval).")
    trainer_inputs: tuple[str, ...] = option(
        DEFAULT_INPUTS, "--trainer-input",
        "Comma-separated trainer input sizes, HxW or 'native' (the authors train epochs 0-71 at 480x2048, 72-79 native).",
        many=True,
    )
    feature_format: str = option(
        "loss-ready", "--feature-format",
        "Store features resampled for the alignment loss (loss-ready, ~2.6x smaller at 480x2048), raw, or both.",
        choices=FEATURE_FORMATS,
    )

    def check(self) -> None:
        if not self.trainer_inputs:
            raise ConfigError("the deptr-mot profile needs at least one trainer input (e.g. 480x2048, native)")
        for input_name in self.trainer_inputs:
            check_input_name(input_name)
        if len(set(self.trainer_inputs)) != len(self.trainer_inputs):
            raise ConfigError(f"trainer inputs repeat: {', '.join(self.trainer_inputs)}")
        check_choice(self.feature_format, self.option_specs()["feature_format"][1], self.name)
        plan_training_clips(0, self.clip_length, self.clip_interval)  # checks the numbers

    @property
    def span(self) -> int:
        """Frames from a clip's first to its last frame, minus one: (L - 1) K."""
        return (self.clip_length - 1) * self.clip_interval

    def hash_payload(self) -> dict[str, Any]:
        return super().hash_payload() | _LEGACY_HASH

    def stored_features(self, requested: tuple[str, ...], offered: Mapping[str, float]) -> tuple[str, ...]:
        """``requested``, else the alignment loss's maps (layer_2..layer_4) the teacher offers (none for
        the stand-ins); a map without a loss-ready form is refused unless stored raw."""
        features = tuple(requested) or tuple(f for f in DEFAULT_FEATURES if f in offered)
        if self.feature_format != "raw":
            unaligned = [f for f in features if f not in DEPTR_ALIGNMENT]
            if unaligned:
                raise ConfigError(
                    f"feature(s) {', '.join(unaligned)} have no loss-ready form (the alignment loss uses "
                    f"{', '.join(DEPTR_ALIGNMENT)}); use --feature-format raw to store them"
                )
        return features

    def check_teachers(self, depth_teacher: DepthTeacher, segmenter: Segmenter) -> None:
        if not depth_teacher.supports_trainer_clips:
            raise ConfigError(
                f"depth teacher '{depth_teacher.name}' does not support the deptr-mot profile "
                "(it has no predict_trainer_clip: the trainer's own preprocessing of its input frames)"
            )
        if segmenter.uses_depth:
            raise ConfigError(
                f"segmenter '{segmenter.name}' reads the frame's depth, which in the deptr-mot profile depends on the "
                "clip; use a segmenter that does not (sam2, edgetam, file, box, ellipse, grabcut)"
            )

    def skip_reason(self, seq: MotSequence) -> str | None:
        reason = super().skip_reason(seq)
        if reason is None and not plan_training_clips(seq.num_frames, self.clip_length, self.clip_interval):
            reason = (f"{seq.num_frames} frames hold no clip of {self.clip_length} frames {self.clip_interval} apart "
                      f"(needs more than {self.span}; the trainer samples none either)")
        return reason

    def _label(self, task: LabelTask, sink: FrameSink) -> dict[str, Any]:
        _Clips(self, task, sink).run()
        return {
            "window": self.clip_length,
            "stride": 1,
            "clip_length": self.clip_length,
            "clip_interval": self.clip_interval,
            "trainer_inputs": list(self.trainer_inputs),
            "feature_format": self.feature_format,
            "window_scale": np.zeros(0, np.float64),
            "window_shift": np.zeros(0, np.float64),
        }


@dataclass
class _RowState:
    """What a frame row keeps at one trainer input while its clips run."""

    masks: FrameMasks
    depth_sum: np.ndarray | None = None  # (H, W) float32, first input only
    clips: int = 0


class _Clips:
    """The clip loop of one sequence: each clip through the teacher at every trainer input; a frame
    row's masks and features once (its first clip), its targets in every clip, its instance labels
    once its last clip is done."""

    def __init__(self, profile: DeptrMotProfile, task: LabelTask, sink: FrameSink) -> None:
        self.profile, self.task, self.sink, self.seq = profile, task, sink, task.seq
        num_frames = self.seq.num_frames
        self.clips = plan_training_clips(num_frames, profile.clip_length, profile.clip_interval)
        self.inputs = [resolve_input(name, self.seq.size) for name in profile.trainer_inputs]
        self.last_clip = last_clip_of_row(self.clips, num_frames)
        counts = np.array([len(self.seq.frame_at(r).boxes) for r in range(num_frames)], np.int64)
        self.starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        self.states: list[dict[int, _RowState]] = [{} for _ in self.inputs]
        self.done_rows: set[int] = set()
        self.next_row = 0

    def run(self) -> None:
        profile, seq, writer = self.profile, self.seq, self.sink.writer
        cache = FrameCache(lambda i: seq.frame_at(i).load_image(), capacity=profile.span + 2 * profile.clip_length,
                           workers=self.task.decode_workers)
        with closing(cache):
            writer.set_clips(np.asarray([c.rows for c in self.clips], np.int32))
            groups = [writer.trainer_input(inp.name, inp.hw) for inp in self.inputs]
            for position, clip in enumerate(self.clips):
                if position + 1 < len(self.clips):
                    cache.prefetch(self.clips[position + 1].rows)
                images = np.stack([cache.get(r) for r in clip.rows])
                for k, (inp, group) in enumerate(zip(self.inputs, groups)):
                    self._clip_at_input(clip, images, k, inp, group)
                self.done_rows.update(r for r in clip.rows if self.last_clip[r] == clip.number)
                self._finish_rows(groups)

    def _clip_at_input(self, clip: Any, images: np.ndarray, k: int, inp: TrainerInput, group: Any) -> None:
        task, seq, features = self.task, self.seq, self.task.features
        frames = [seq.frame_at(r) for r in clip.rows]
        batch = trainer_frames(images, inp.hw)
        prediction = task.depth_teacher.predict_trainer_clip(
            TrainerClip(batch, [f.image_path for f in frames], [f.frame for f in frames], seq.path), features,
        )  # (T, H, W) of the clip, the declared kind and features: checked by predict_trainer_clip
        for slot, row in enumerate(clip.rows):
            state = self.states[k].get(row)
            if state is None:
                state = self.states[k][row] = _RowState(_segment(task.segmenter, seq, row, batch[slot], inp))
                for name in features:
                    fmap = prediction.features[name]
                    _write_feature(group, self.profile.feature_format, name, row, fmap.data[slot], fmap.stride, inp.hw)
            depth = prediction.depth[slot]
            group.add_targets(clip.number, slot, self.starts[row], state.masks.targets(depth))
            if task.save_depth:
                group.add_clip_depth(clip.number, slot, depth)
            if k == 0:
                state.depth_sum = depth.copy() if state.depth_sum is None else state.depth_sum + depth
                state.clips += 1

    def _finish_rows(self, groups: list[Any]) -> None:
        """The rows whose last clip is done, in order: their instance labels (over the mean of their clip
        depths at the first input) and their mask areas at every input."""
        kind = self.task.depth_teacher.kind
        while self.next_row in self.done_rows:
            row = self.next_row
            frame = self.seq.frame_at(row)
            first = self.states[0].pop(row)
            mean_depth = first.depth_sum / np.float32(first.clips)
            for k, group in enumerate(groups):
                masks = first.masks if k == 0 else self.states[k].pop(row).masks
                group.add_mask_area(row, masks.area)
            self.sink.add_frame(frame, first.masks.labels(mean_depth, frame.boxes.clipped), norm_sample(mean_depth, kind))
            self.done_rows.discard(row)
            self.next_row += 1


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
