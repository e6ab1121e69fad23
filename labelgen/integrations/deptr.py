"""Feeding a DepTR-MOT (D-FINE) trainer from ``deptr-mot`` shards instead of its online teachers.

The authors' trainer computes, per training step, a Video Depth Anything pass over the collated
clips and one SAM 2 call per gt box (``DFINE.forward``); a ``deptr-mot`` shard holds exactly
those results per clip (:mod:`labelgen.profiles.deptr_mot`). This module gives the trainer the
same inputs from the shards (docs/deptr_trainer.md says which lines of theirs to bypass):

* :class:`DeptrClipDataset`: one sample per training clip (L frames K apart), what their
  dataloader yields for it after their collate, plus the clip's offline depth targets and
  teacher features.
* :func:`collate`: a batch of B clips -> :class:`DeptrBatch` (images (B*T, 3, H, W), B*T
  targets, ``depths``, ``depth_fea``), the four things their criterion reads.
* :func:`phase_input`: which trainer input an epoch uses (their collate: 480x2048 before
  ``stop_epoch``, native after).
* :func:`alignment_loss_from_ready`: the cosine alignment loss on loss-ready maps, indexed as
  their criterion indexes ``depth_fea``.

Rows whose target is unusable (an empty mask, which the online path turns into a 0 target) are
kept with that 0 target, exactly as online; ``depth_valid`` (N,) bool = mask area > 0 marks them
for users who prefer to mask them out of the depth loss.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from labelgen.alignment import DEPTR_ALIGNMENT, cosine_alignment_loss
from labelgen.dataset import ShardIndex
from labelgen.errors import ConfigError, ShardError
from labelgen.mot.images import load_rgb
from labelgen.profiles.deptr_mot import PROFILE
from labelgen.profiles.deptr_trainer import check_input_name, trainer_boxes, trainer_frames
from labelgen.shard.reader import (
    ImageRoot, decode_feature, find_sequence_dir, open_shard, read_dataset, shard_image_size,
)

# Their ``depth_fea`` list: index i holds layer_{i+1}; the alignment loss reads indexes 1..3.
DEPTH_FEA_LAYERS = ("layer_1", "layer_2", "layer_3", "layer_4")
ALIGNED_LAYERS = tuple(DEPTR_ALIGNMENT)  # layer_2, layer_3, layer_4
# features= choice -> the trainer/<input>/ subgroup holding those maps
FEATURE_GROUPS = {"aligned": "aligned", "raw": "features"}
STOP_EPOCH = 72  # the authors' collate stop_epoch (dfine_hgnetv2_l_custom.yml)
BASE_INPUT = "480x2048"  # their collate base_size [480, 2048] (H, W)


def phase_input(epoch: int, stop_epoch: int = STOP_EPOCH, base: str = BASE_INPUT) -> str:
    """The trainer input of ``epoch``: ``base`` while ``epoch < stop_epoch`` (their collate resizes
    every frame to it; before the first ``set_epoch`` their epoch is -1), else ``"native"``."""
    check_input_name(base)
    return base if epoch < stop_epoch else "native"


@dataclass(frozen=True)
class _ClipIndex:
    """What the dataset keeps of one shard: its training-dataset index (:class:`labelgen.dataset.ShardIndex`)
    and the clip part at one trainer input; small, picklable, no open file."""

    shard: ShardIndex
    input_hw: tuple[int, int]  # (height, width) of the trainer input
    image_paths: tuple[str, ...]  # per frame row, resolved to the images' folder
    clip_rows: np.ndarray  # (C, L) int32
    first_image_id: int


class _OpenShard:
    """A shard opened (checked) in the reading process, with its small tables read once; every
    read failure is a ShardError naming the file and the dataset."""

    def __init__(self, path: Path, trainer_input: str) -> None:
        self.shard = open_shard(path)
        self.h5 = self.shard.h5
        self.group = self.shard.trainer(trainer_input).group
        inst = self.h5["instances"]
        self.box = read_dataset(inst, "box")
        self.cls = read_dataset(inst, "class").astype(np.int64)
        self.track_id = read_dataset(inst, "track_id").astype(np.int64)
        self.t_clip = read_dataset(self.group, "targets/clip")
        self.t_slot = read_dataset(self.group, "targets/slot")
        self.t_instance = read_dataset(self.group, "targets/instance")
        self.t_depth = read_dataset(self.group, "targets/depth").astype(np.float32)
        self.mask_area = read_dataset(self.group, "mask_area")

    def features(self, kind: str, name: str, rows: list[int]) -> np.ndarray:
        """(len(rows), C, h, w) float32 maps ``kind/name`` of frame rows ``rows``, decoded from
        whatever ``--feature-dtype`` stored."""
        return np.stack([decode_feature(self.group, f"{kind}/{name}", r) for r in rows])


class DeptrBatch(NamedTuple):
    """A collated batch of B clips of T frames, in their trainer's structures.

    ``images`` (B*T, 3, H, W) float32 in [0, 1] (None without images); ``targets``: B*T dicts,
    clip by clip; ``depths``: B*T tensors (N_i, 1) float32, the per-box targets their
    ``DFINE.forward`` returns 4th; ``depth_fea``: their 4-entry list (index i = layer_{i+1}),
    each (B*T, C, h, w) float32 or None where not loaded, or None without features.
    """

    images: torch.Tensor | None
    targets: list[dict[str, Any]]
    depths: list[torch.Tensor]
    depth_fea: list[torch.Tensor | None] | None

    def to(self, device: torch.device | str, non_blocking: bool = False) -> "DeptrBatch":
        """The batch with every tensor on ``device`` (strings stay as they are). A tensor held twice
        (``depths[i]`` is ``targets[i]["depth"]``) is moved once and stays shared."""
        moved: dict[int, torch.Tensor] = {}

        def move(value: Any) -> Any:
            if not isinstance(value, torch.Tensor):
                return value
            if id(value) not in moved:
                moved[id(value)] = value.to(device, non_blocking=non_blocking)
            return moved[id(value)]

        return DeptrBatch(
            move(self.images),
            [{k: move(v) for k, v in t.items()} for t in self.targets],
            [move(d) for d in self.depths],
            None if self.depth_fea is None else [move(f) for f in self.depth_fea],
        )


class DeptrClipDataset(Dataset):
    """The training clips of ``deptr-mot`` shards at one trainer input, as the DepTR-MOT trainer sees them.

    One sample per clip (every clip of every shard, in the order given), a dict:

    * ``images`` (with ``images=True``): (L, 3, H, W) float32 RGB in [0, 1] at the trainer input
      (H, W): value / 255, then their collate's bilinear resize (``align_corners=False``; none
      for ``native``). Images are read from ``image_root/<sequence>/`` (a split folder, or a
      mapping sequence -> folder), else from the shard's ``source`` folder.
    * ``targets``: L dicts, one per frame, as their collate leaves them (D-FINE format):
      ``boxes`` (N, 4) float32 cx, cy, w, h normalised to the trainer input, clamped to [0, 1];
      ``labels`` (N,) int64 gt class (their config uses raw category ids) or ``label_map[class]``;
      ``image_id`` (1,) int64, 1-based over every frame of the shards in the order given (the ids
      ``labelgen export-coco`` gives over the same list); ``area`` (N,) float32 w * h of the box
      in original pixels; ``iscrowd`` (N,) int64 zeros; ``orig_size`` (2,) int64 [width, height]
      of the original image; ``image_path`` str; ``boxes_fmt`` ``"cxcywh"``; and from the shard
      ``depth`` (N, 1) float32, this clip's and slot's target (their ``depths`` entry; 0 for an
      empty mask, as online), ``depth_valid`` (N,) bool mask area > 0, ``track_ids`` (N,) int64,
      ``frame`` (gt frame number) and ``frame_index`` (row in the shard).
    * ``features`` (unless ``features=None``): ``{layer: (L, C, h, w) float32}``; ``"aligned"``:
      loss-ready layer_2..layer_4 (48/96/192 channels at the detector map sizes, strides 8/16/32);
      ``"raw"``: the teacher maps as their VDA returns them, layer_2..layer_4 and layer_1 when every
      shard holds it.
    * ``sequence``, ``shard``, ``clip`` (clip number in its shard), ``frame_rows``, ``input_hw``.

    Each box of a frame keeps its row: boxes are not filtered (zero-area boxes never reach a
    shard). HDF5 files are opened lazily in each reading process (DataLoader workers included).
    """

    def __init__(
        self,
        shards: str | Path | Sequence[str | Path],
        trainer_input: str = BASE_INPUT,
        images: bool = True,
        image_root: ImageRoot = None,
        features: str | None = "aligned",
        label_map: Mapping[int, int] | None = None,
    ) -> None:
        paths = [shards] if isinstance(shards, (str, Path)) else list(shards)
        if not paths:
            raise ConfigError("DeptrClipDataset needs at least one shard")
        check_input_name(trainer_input)
        if features is not None and features not in FEATURE_GROUPS:
            raise ConfigError(f"unknown features {features!r}; choose 'aligned' (loss-ready), 'raw' or None")
        self.trainer_input = trainer_input
        self.images = images
        self.features = features
        self.label_map = None if label_map is None else {int(k): int(v) for k, v in label_map.items()}
        self.shards: list[_ClipIndex] = []
        stored: list[set[str]] = []
        first_id = 1
        for path in paths:
            index, names = self._read_index(Path(path), image_root, first_id)
            self.shards.append(index)
            stored.append(names)
            first_id += index.shard.num_frames
        required = ALIGNED_LAYERS
        optional = ("layer_1",) if features == "raw" else ()
        self.layers: tuple[str, ...] = () if features is None else tuple(
            name for name in DEPTH_FEA_LAYERS
            if name in required or (name in optional and all(name in s for s in stored))
        )
        rows = [(s, c) for s, idx in enumerate(self.shards) for c in range(idx.clip_rows.shape[0])]
        self._clips = np.asarray(rows, np.int64).reshape(-1, 2)  # (clips, 2): shard, clip number
        self._open: dict[int, _OpenShard] = {}
        self._pid: int | None = None

    def _read_index(self, path: Path, image_root: ImageRoot, first_id: int) -> tuple[_ClipIndex, set[str]]:
        """Check shard ``path`` against the options; its index and the feature names it stores."""
        with open_shard(path) as shard:
            if not shard.has_clips:
                raise ShardError(
                    f"{shard.path}: profile {shard.profile!r} has no training clips; DeptrClipDataset reads "
                    f"shards written with --profile {PROFILE}"
                )
            if self.trainer_input not in shard.trainer_inputs:
                raise ShardError(
                    f"{shard.path}: no trainer input {self.trainer_input!r} (has: {', '.join(shard.trainer_inputs) or 'none'}); "
                    f"label with --trainer-input {self.trainer_input} (e.g. 480x2048,native)"
                )
            trainer = shard.trainer(self.trainer_input)
            absent = [key for key in ("targets", "mask_area") if key not in trainer.group]
            if absent:
                raise ShardError(f"{shard.path}: trainer/{self.trainer_input} has no {' or '.join(absent)}")
            attrs = shard.attrs
            size = shard_image_size(attrs, shard.path)
            if self.trainer_input == "native" and trainer.input_hw != (size[1], size[0]):
                raise ShardError(f"{shard.path}: trainer input native is {trainer.input_hw}, the images are {size[1]}x{size[0]}")
            names: set[str] = set()
            if self.features is not None:
                names = set(trainer.feature_names(FEATURE_GROUPS[self.features]))
                missing = [n for n in ALIGNED_LAYERS if n not in names]
                if missing:
                    other = "raw" if self.features == "aligned" else "aligned"
                    raise ShardError(
                        f"{shard.path}: trainer input {self.trainer_input} has no {self.features} feature "
                        f"{', '.join(missing)} (has: {', '.join(sorted(names)) or 'none'}; feature_format "
                        f"{attrs.get('feature_format')!r}); use features={other!r} or relabel with --feature-format both"
                    )
            if self.label_map is not None:
                unmapped = sorted(set(np.unique(read_dataset(shard.h5, "instances/class")).tolist()) - set(self.label_map))
                if unmapped:
                    raise ConfigError(f"{shard.path}: class {unmapped[0]} is not in label_map (it maps {sorted(self.label_map)})")
            frames = shard.frames
            source = attrs.get("source")
            seq_dir = find_sequence_dir(shard.sequence, source, image_root)
            if self.images and seq_dir is None:
                raise ConfigError(
                    f"{shard.path}: cannot find the images of sequence {shard.sequence}: pass image_root "
                    f"(a folder containing {shard.sequence}/, or a mapping to the sequence folder)"
                )
            base = seq_dir if seq_dir is not None else Path(source) if source else Path(shard.sequence)
            index = _ClipIndex(
                ShardIndex.of(shard), input_hw=trainer.input_hw,
                image_paths=tuple(str(base / str(name)) for name in frames["image"]),
                clip_rows=shard.clip_rows, first_image_id=first_id,
            )
            return index, names

    def __len__(self) -> int:
        return int(self._clips.shape[0])

    def clip(self, index: int) -> tuple[int, int]:
        """(shard number, clip number in that shard) of sample ``index``."""
        shard, clip = (int(v) for v in self._clips[index])
        return shard, clip

    def __getitem__(self, index: int) -> dict[str, Any]:
        if not 0 <= index < len(self):
            raise IndexError(f"clip {index} out of range (dataset has {len(self)})")
        s, clip = self.clip(index)
        idx, opened = self.shards[s], self._shard(s)
        rows = [int(r) for r in idx.clip_rows[clip]]
        lo, hi = np.searchsorted(opened.t_clip, [clip, clip + 1])
        sample: dict[str, Any] = {
            "sequence": idx.shard.sequence,
            "shard": str(idx.shard.path),
            "clip": clip,
            "frame_rows": rows,
            "input_hw": idx.input_hw,
            "targets": [self._target(idx, opened, clip, slot, row, int(lo), int(hi)) for slot, row in enumerate(rows)],
        }
        if self.images:
            frames = np.stack([load_rgb(Path(idx.image_paths[r]), idx.shard.image_size) for r in rows])
            sample["images"] = torch.from_numpy(trainer_frames(frames, idx.input_hw))
        if self.layers:
            kind = FEATURE_GROUPS[self.features]
            sample["features"] = {name: torch.from_numpy(opened.features(kind, name, rows)) for name in self.layers}
        return sample

    def _target(self, idx: _ClipIndex, opened: _OpenShard, clip: int, slot: int, row: int, lo: int, hi: int) -> dict[str, Any]:
        """Frame ``row`` at ``slot`` of ``clip``: its D-FINE target dict with this clip's depth targets."""
        start, count = int(idx.shard.instance_start[row]), int(idx.shard.instance_count[row])
        at_slot = lo + np.flatnonzero(opened.t_slot[lo:hi] == slot)
        order = at_slot[np.argsort(opened.t_instance[at_slot], kind="stable")]
        if not np.array_equal(opened.t_instance[order], np.arange(start, start + count)):
            raise ShardError(
                f"{idx.shard.path}: trainer/{self.trainer_input}/targets of clip {clip} slot {slot} do not cover the "
                f"{count} boxes of frame {int(idx.shard.frame[row])} (instances {start}..{start + count - 1})"
            )
        box = opened.box[start:start + count]
        cxcywh, _ = trainer_boxes(box, idx.shard.image_size, idx.input_hw)
        labels = opened.cls[start:start + count]
        if self.label_map is not None:  # covers every class: checked in __init__
            labels = np.asarray([self.label_map[int(c)] for c in labels], np.int64)
        width, height = idx.shard.image_size
        return {
            "boxes": torch.from_numpy(cxcywh),
            "labels": torch.from_numpy(labels),
            "image_id": torch.tensor([idx.first_image_id + row], dtype=torch.int64),
            "area": torch.from_numpy((box[:, 2] * box[:, 3]).astype(np.float32)),
            "iscrowd": torch.zeros(count, dtype=torch.int64),
            "orig_size": torch.tensor([width, height], dtype=torch.int64),
            "image_path": idx.image_paths[row],
            "boxes_fmt": "cxcywh",
            "depth": torch.from_numpy(opened.t_depth[order][:, None]),
            "depth_valid": torch.from_numpy(opened.mask_area[start:start + count] > 0),
            "track_ids": torch.from_numpy(opened.track_id[start:start + count]),
            "frame": int(idx.shard.frame[row]),
            "frame_index": row,
        }

    def _shard(self, s: int) -> _OpenShard:
        """This process's open shard ``s`` (handles inherited through fork are never read)."""
        pid = os.getpid()
        if self._pid != pid:
            self._open = {}
            self._pid = pid
        opened = self._open.get(s)
        if opened is None:
            opened = self._open[s] = _OpenShard(self.shards[s].shard.path, self.trainer_input)
        return opened

    def close(self) -> None:
        """Close the shards this process opened."""
        if self._pid == os.getpid():
            for opened in self._open.values():
                opened.shard.close()
        self._open = {}

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_open"] = {}
        state["_pid"] = None
        return state


def collate(batch: Sequence[Mapping[str, Any]]) -> DeptrBatch:
    """B clip samples -> :class:`DeptrBatch`, flattened clip by clip as their collate does
    ([B, T] -> B*T). Every clip of a batch must have the same trainer input size and length."""
    if not batch:
        raise ValueError("collate needs at least one clip")
    sizes = {tuple(sample["input_hw"]) for sample in batch}
    lengths = {len(sample["targets"]) for sample in batch}
    if len(sizes) > 1 or len(lengths) > 1:
        shards = ", ".join(sorted({str(sample["shard"]) for sample in batch}))
        raise ConfigError(
            f"clips of one batch differ in input size {sorted(sizes)} or length {sorted(lengths)} ({shards}); "
            "their collate stacks them: batch sequences of one size (native input) and one clip length"
        )
    has_images = {"images" in sample for sample in batch}
    layer_sets = {tuple(sample.get("features", {})) for sample in batch}
    if len(has_images) > 1 or len(layer_sets) > 1:
        raise ConfigError("clips of one batch differ in whether they carry images or which features: use one dataset per loader")
    targets = [dict(target) for sample in batch for target in sample["targets"]]
    images = torch.cat([sample["images"] for sample in batch]) if has_images.pop() else None
    layers = layer_sets.pop()
    depth_fea = None
    if layers:
        depth_fea = [
            torch.cat([sample["features"][name] for sample in batch]) if name in layers else None for name in DEPTH_FEA_LAYERS
        ]
    return DeptrBatch(images, targets, [target["depth"] for target in targets], depth_fea)


def alignment_loss_from_ready(fea: Sequence[torch.Tensor], depth_fea: Sequence[torch.Tensor | None]) -> torch.Tensor:
    """Their alignment loss with loss-ready teacher maps: ``fea[i]`` (B*T, 256, h_i, w_i), the
    detector maps at strides 8/16/32, against ``depth_fea[i + 1]`` (B*T, 48/96/192, h_i, w_i), the
    :func:`collate` list of ``features="aligned"``. A scalar, the mean over the three scales of
    1 - mean cosine similarity (:func:`labelgen.alignment.cosine_alignment_loss`)."""
    if len(fea) < 3 or len(depth_fea) < 4:
        raise ValueError(f"expected 3 detector maps and the 4-entry depth_fea list, got {len(fea)} and {len(depth_fea)}")
    teacher = list(depth_fea[1:4])
    if any(t is None for t in teacher):
        raise ValueError("depth_fea[1..3] (layer_2..layer_4) are missing: load the dataset with features='aligned'")
    return cosine_alignment_loss(list(fea[:3]), teacher)
